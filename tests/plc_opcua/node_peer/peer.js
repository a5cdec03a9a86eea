// An independent OPC UA peer (node-opcua) for the interoperability tests.
//   node peer.js client <endpoint> <cert.pem> <key.pem> <pki dir> <user> <password>
//       a PLC that is a client of the appliance: SignAndEncrypt + user login, writes a request,
//       waits for DONE, reads the response, calls Detect, tries a wrongly typed write.
//   node peer.js server <port> <cert.pem> <key.pem> <pki dir>
//       a PLC hosting the CarrierDetection variables; on "go" from stdin writes a request and
//       waits until the appliance answers it.
// Prints one JSON line per result; the Python test checks them.
"use strict";
const opcua = require("node-opcua");
const { DataType, AttributeIds, MessageSecurityMode, SecurityPolicy, UserTokenType, StatusCodes } = opcua;

const NS = "urn:carrier-appliance";
const REQUEST = { control: "UInt16", request_id: "UInt16", carrier_type: "UInt16", expected_depth: "Float",
  expected_offset: "Float", expected_yaw: "Float", plc_heartbeat: "UInt16" };
const RESPONSE = { status: "UInt16", response_id: "UInt16", result_code: "UInt16", heartbeat: "UInt16",
  depth: "Float", offset: "Float", yaw: "Float", confidence: "Float", result_seq: "UInt16",
  processing_ms: "UInt16", frame_age_ms: "UInt16" };
const say = (obj) => process.stdout.write(JSON.stringify(obj) + "\n");
const sleep = (ms) => new Promise((r) => setTimeout(r, ms));

function manager(root) {
  return new opcua.OPCUACertificateManager({ rootFolder: root, automaticallyAcceptUnknownCertificate: true });
}

async function asClient([endpoint, cert, key, pki, user, password]) {
  const client = opcua.OPCUAClient.create({
    applicationName: "node-opcua test PLC", applicationUri: "urn:carrier-appliance:test:node-peer",
    securityMode: MessageSecurityMode.SignAndEncrypt, securityPolicy: SecurityPolicy.Basic256Sha256,
    certificateFile: cert, privateKeyFile: key, clientCertificateManager: manager(pki),
    endpointMustExist: false, connectionStrategy: { maxRetry: 0 }, requestedSessionTimeout: 20000,
  });
  await client.connect(endpoint);
  const session = await client.createSession({ type: UserTokenType.UserName, userName: user, password });
  const nsArray = await session.readNamespaceArray();
  const ns = nsArray.indexOf(NS);
  const id = (block, field) => `ns=${ns};s=CarrierDetection.${block}.${field}`;
  const request = { request_id: 77, carrier_type: 2, expected_depth: 1750.5, expected_offset: -12.25,
    expected_yaw: 2.5, plc_heartbeat: 1, control: 1 };
  const writes = Object.entries(request).map(([f, v]) => ({ nodeId: id("Request", f), attributeId: AttributeIds.Value,
    value: { value: { dataType: DataType[REQUEST[f]], value: v } } }));
  const codes = await session.write(writes);
  say({ step: "write", codes: codes.map((c) => c.name) });
  let response = null;
  const deadline = Date.now() + 8000;
  while (Date.now() < deadline) {
    const fields = Object.keys(RESPONSE);
    const dvs = await session.read(fields.map((f) => ({ nodeId: id("Response", f), attributeId: AttributeIds.Value })));
    const block = Object.fromEntries(fields.map((f, i) => [f, dvs[i].value.value]));
    if ((block.status & 4) && block.response_id === 77) { response = block; break; }
    await sleep(5);
  }
  say({ step: "response", response });
  const result = await session.call({ objectId: `ns=${ns};s=CarrierDetection`, methodId: `ns=${ns};s=CarrierDetection.Detect`,
    inputArguments: [{ dataType: DataType.UInt16, value: 3 }, { dataType: DataType.Float, value: 1000 },
      { dataType: DataType.Float, value: 5 }, { dataType: DataType.Float, value: -1 }] });
  say({ step: "detect", status: result.statusCode.name, outputs: result.outputArguments.map((v) => v.value) });
  const bad = await session.write({ nodeId: id("Request", "expected_depth"), attributeId: AttributeIds.Value,
    value: { value: { dataType: DataType.Double, value: 1.0 } } });
  const readonly = await session.write({ nodeId: id("Response", "depth"), attributeId: AttributeIds.Value,
    value: { value: { dataType: DataType.Float, value: 1.0 } } });
  say({ step: "refusals", wrong_type: bad.name, response_write: readonly.name });
  await session.close();
  await client.disconnect();
}

async function asServer([port, cert, key, pki]) {
  const server = new opcua.OPCUAServer({
    port: Number(port), hostname: "127.0.0.1", resourcePath: "/", certificateFile: cert, privateKeyFile: key,
    serverCertificateManager: manager(pki), securityModes: [MessageSecurityMode.None],
    securityPolicies: [SecurityPolicy.None], allowAnonymous: true,
    serverInfo: { applicationUri: "urn:carrier-appliance:test:node-peer", applicationName: { text: "node-opcua test PLC" } },
  });
  await server.initialize();
  const space = server.engine.addressSpace;
  const ns = space.registerNamespace(NS);
  const root = ns.addObject({ organizedBy: space.rootFolder.objects, browseName: "CarrierDetection", nodeId: "s=CarrierDetection" });
  const vars = {};
  for (const [block, fields] of [["Request", REQUEST], ["Response", RESPONSE]]) {
    const obj = ns.addObject({ componentOf: root, browseName: block, nodeId: `s=CarrierDetection.${block}` });
    for (const [f, type] of Object.entries(fields)) {
      vars[f] = ns.addVariable({ componentOf: obj, browseName: f, nodeId: `s=CarrierDetection.${block}.${f}`,
        dataType: type, value: { dataType: DataType[type], value: type === "Float" ? NaN : 0 },
        accessLevel: "CurrentRead | CurrentWrite", userAccessLevel: "CurrentRead | CurrentWrite" });
    }
  }
  await server.start();
  say({ step: "ready", port: server.endpoints[0].port });
  const lines = require("readline").createInterface({ input: process.stdin });
  for await (const line of lines) {
    if (line.trim() === "go") {
      const request = { request_id: 5, carrier_type: 1, expected_depth: 2100.25, expected_offset: 30.5,
        expected_yaw: -4.0, plc_heartbeat: 3, control: 1 };
      for (const [f, v] of Object.entries(request)) {
        vars[f].setValueFromSource({ dataType: DataType[REQUEST[f]], value: v });
      }
      let response = null;
      const deadline = Date.now() + 8000;
      while (Date.now() < deadline) {
        const block = Object.fromEntries(Object.keys(RESPONSE).map((f) => [f, vars[f].readValue().value.value]));
        if ((block.status & 4) && block.response_id === 5) { response = block; break; }
        await sleep(5);
      }
      const dv = vars.depth.readValue();
      say({ step: "response", response, depth_type: DataType[dv.value.dataType] });
    } else if (line.trim() === "stop") {
      break;
    }
  }
  await server.shutdown(0);
}

const [mode, ...args] = process.argv.slice(2);
(mode === "client" ? asClient(args) : asServer(args)).then(() => process.exit(0), (err) => {
  say({ step: "error", error: String(err && err.message || err) });
  process.exit(1);
});
