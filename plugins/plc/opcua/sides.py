"""The PLC's end of an OPC UA exchange, for the PLC simulator, bench-plc and tests.

- appliance role ``server`` -> ``OpcUaClientSide``: an asyncua client writing the
  request variables of the appliance's address space (and able to call ``Detect``);
- appliance role ``client`` -> ``OpcUaServerSide``: an asyncua server hosting the
  variables at the configured NodeIds, as a PLC would.

Both take the same ``Options`` model as the link; certificate, key, trust folder
and login then are the simulated PLC's own.
"""

from __future__ import annotations

import asyncio
import logging
import math
from urllib.parse import urlparse

from asyncua import Client, Server, ua
from asyncua.common.callback import CallbackType

from appliance.errors import InitialisationError, OperationError
from appliance.plc.link import REQUEST_FIELDS, RESPONSE_FIELDS, RequestBlock, ResponseBlock
from appliance.plc.plc_side import PlcSide
from plugins.plc.opcua.address import (BLOCK_OF, FIELD_TYPES, REQUEST_WRITE_ORDER, NodeIdSpec,
                                       build_address_space, default_identifier, from_value, parse_node_id,
                                       to_variant)
from plugins.plc.opcua.client_role import close_client, describe, new_client
from plugins.plc.opcua.options import Options
from plugins.plc.opcua.server_role import new_server, start_server

_log = logging.getLogger(__name__)

SIDE_PUBLISHING_MS = 2.0  # the simulated PLC hears of a response this soon (a real one polls in its cycle)


def _response_from(values: list[object]) -> ResponseBlock:
    fields = {}
    for name, value in zip(RESPONSE_FIELDS, values):
        try:
            fields[name] = from_value(name, value)
        except ValueError:
            fields[name] = math.nan if name in FIELD_TYPES and FIELD_TYPES[name] is ua.VariantType.Float else 0
    return ResponseBlock(**fields)


class OpcUaClientSide(PlcSide):
    """A PLC that is an OPC UA client of the appliance (appliance role ``server``).

    It subscribes to the Response variables, so ``next_response`` returns as soon as
    the appliance has written (publishing interval ``SIDE_PUBLISHING_MS``), with the
    block as of that publish (one publish carries every change made before it; after
    a timeout it reads the block instead).
    """

    def __init__(self, options: Options) -> None:
        super().__init__(options)
        self._client: Client | None = None
        self._nodes: dict[str, ua.NodeId] = {}
        self._detect: tuple[ua.NodeId, ua.NodeId] | None = None
        self._changed = asyncio.Event()
        self._names: dict[ua.NodeId, str] = {}
        self._mirror: dict[str, object] = {}
        self._batch: dict[str, object] = {}

    async def open(self) -> None:
        if self._client is not None:
            return
        client = await new_client(self.options, name="carrier-appliance PLC simulator")
        try:
            await asyncio.wait_for(client.connect(), self.options.io_timeout_ms / 1000 * 2)
        except Exception as exc:
            client.disconnect_socket()
            raise InitialisationError(f"PLC simulator cannot connect to {self.options.effective_endpoint}: "
                                      f"{describe(exc)}") from exc
        try:
            namespaces = await client.get_namespace_array()
            ns = namespaces.index(self.options.namespace_uri)
        except ValueError as exc:
            await close_client(client, 1.0)
            raise InitialisationError(f"the server has no namespace {self.options.namespace_uri!r}") from exc
        self._nodes = {n: ua.NodeId(default_identifier(BLOCK_OF[n], n), ns) for n in REQUEST_FIELDS + RESPONSE_FIELDS}
        self._detect = (ua.NodeId("CarrierDetection", ns), ua.NodeId("CarrierDetection.Detect", ns))
        self._names = {self._nodes[n]: n for n in RESPONSE_FIELDS}
        self._mirror.clear()
        try:
            params = ua.CreateSubscriptionParameters(
                RequestedPublishingInterval=SIDE_PUBLISHING_MS, RequestedMaxKeepAliveCount=250,
                RequestedLifetimeCount=30000, MaxNotificationsPerPublish=0, PublishingEnabled=True, Priority=0)
            timeout_s = self.options.io_timeout_ms / 1000
            sub = await asyncio.wait_for(client.create_subscription(params, self), timeout_s)
            await asyncio.wait_for(sub.subscribe_data_change(
                [client.get_node(self._nodes[n]) for n in RESPONSE_FIELDS], queuesize=1), timeout_s)
        except Exception as exc:
            await close_client(client, 1.0)
            raise InitialisationError(f"PLC simulator cannot subscribe to the response: {describe(exc)}") from exc
        self._client = client

    def datachange_notification(self, node: object, val: object, data: object) -> None:
        name = self._names.get(node.nodeid)  # type: ignore[attr-defined]
        if name is None:
            return
        if not self._batch:  # the notifications of one publish are delivered back to back
            asyncio.get_running_loop().call_soon(self._flush)
        self._batch[name] = val

    def status_change_notification(self, status: ua.StatusChangeNotification) -> None:
        # The appliance went away (e.g. it stopped first); reads now report the failure.
        _log.info("PLC simulator: response subscription status %s", status.Status)
        self._mirror.clear()
        self._changed.set()

    def _flush(self) -> None:
        self._mirror.update(self._batch)
        self._batch.clear()
        self._changed.set()

    async def next_response(self, timeout_s: float) -> ResponseBlock:
        try:
            await asyncio.wait_for(self._changed.wait(), max(timeout_s, 0.0))
        except asyncio.TimeoutError:
            return await self.read_response()
        self._changed.clear()
        if len(self._mirror) == len(RESPONSE_FIELDS):
            return _response_from([self._mirror[n] for n in RESPONSE_FIELDS])
        return await self.read_response()

    async def close(self) -> None:
        client, self._client = self._client, None
        if client is not None:
            await close_client(client, self.options.io_timeout_ms / 1000)

    def _require(self) -> Client:
        if self._client is None:
            raise OperationError("PLC simulator is not connected")
        return self._client

    async def write_request(self, block: RequestBlock) -> None:
        names = list(REQUEST_WRITE_ORDER)
        dvs = [ua.DataValue(to_variant(n, getattr(block, n), FIELD_TYPES[n]), StatusCode=None) for n in names]
        await self.write_raw(names, dvs)

    async def write_raw(self, names: list[str], datavalues: list[ua.DataValue]) -> None:
        """One Write call of the given request fields; the server's refusal raises OperationError."""
        client = self._require()
        try:
            results = await asyncio.wait_for(client.uaclient.write_attributes(
                [self._nodes[n] for n in names], datavalues, ua.AttributeIds.Value), self.options.io_timeout_ms / 1000)
        except (asyncio.TimeoutError, OSError, ConnectionError, ua.UaError) as exc:
            raise OperationError(f"request write failed: {describe(exc)}") from exc
        refused = [f"{n} ({r.name})" for n, r in zip(names, results) if not r.is_good()]
        if refused:
            raise OperationError(f"the appliance refused the write of {', '.join(refused)}")

    async def read_response(self) -> ResponseBlock:
        client = self._require()
        try:
            dvs = await asyncio.wait_for(client.uaclient.read_attributes(
                [self._nodes[n] for n in RESPONSE_FIELDS], ua.AttributeIds.Value), self.options.io_timeout_ms / 1000)
        except (asyncio.TimeoutError, OSError, ConnectionError, ua.UaError) as exc:
            raise OperationError(f"response read failed: {describe(exc)}") from exc
        return _response_from([dv.Value.Value if dv.Value is not None else None for dv in dvs])

    async def call_detect(self, carrier_type: int, expected_depth: float, expected_offset: float,
                          expected_yaw: float) -> tuple[int, bool, float, float, float, float]:
        """Call ``CarrierDetection.Detect``; returns (result_code, valid, depth, offset, yaw, confidence)."""
        client = self._require()
        assert self._detect is not None
        request = ua.CallMethodRequest(
            ObjectId=self._detect[0], MethodId=self._detect[1],
            InputArguments=[ua.Variant(carrier_type, ua.VariantType.UInt16),
                            ua.Variant(expected_depth, ua.VariantType.Float),
                            ua.Variant(expected_offset, ua.VariantType.Float),
                            ua.Variant(expected_yaw, ua.VariantType.Float)])
        try:
            (result,) = await asyncio.wait_for(client.uaclient.call([request]), self.options.detect_timeout_ms / 1000 + 2)
        except (asyncio.TimeoutError, OSError, ConnectionError, ua.UaError) as exc:
            raise OperationError(f"Detect call failed: {describe(exc)}") from exc
        if not result.StatusCode.is_good():
            raise OperationError(f"Detect refused: {result.StatusCode.name}")
        out = [v.Value for v in result.OutputArguments]
        return int(out[0]), bool(out[1]), float(out[2]), float(out[3]), float(out[4]), float(out[5])


class OpcUaServerSide(PlcSide):
    """A PLC that hosts the variables (appliance role ``client``).

    Restartable (``close()`` then ``open()`` serves the same port again, as a PLC
    that reboots); ``extra_namespaces`` registered before ours renumber its index,
    as a PLC download may. ``next_response`` returns as soon as a client writes.
    """

    def __init__(self, options: Options, extra_namespaces: int = 0) -> None:
        super().__init__(options)
        self.server: Server | None = None
        self.extra_namespaces = extra_namespaces
        self._nodes: dict[str, ua.NodeId] = {}
        self._port: int | None = None
        self._changed = asyncio.Event()

    @property
    def port(self) -> int:
        """The port served (resolves port 0 of the configured endpoint)."""
        if self._port is not None:
            return self._port
        return urlparse(self.options.effective_endpoint).port or 4840

    async def open(self) -> None:
        if self.server is not None:
            return
        endpoint = self.options.effective_endpoint
        if self._port is not None:
            parts = urlparse(endpoint)
            endpoint = parts._replace(netloc=f"{parts.hostname}:{self._port}").geturl()
        server = await new_server(self.options, "carrier-appliance PLC simulator", endpoint)
        for i in range(self.extra_namespaces):
            await server.register_namespace(f"urn:carrier-appliance:plc-sim:extra{i}")
        specs: dict[str, NodeIdSpec] = {n: parse_node_id(self.options.node_id_for(BLOCK_OF[n], n))
                                        for n in REQUEST_FIELDS + RESPONSE_FIELDS}
        space = await build_address_space(server, self.options.namespace_uri, response_writable=True,
                                          node_ids=specs)
        self._nodes = {**space.request, **space.response}
        self._response_ids = set(space.response.values())
        server.subscribe_server_callback(CallbackType.PostWrite, self._on_write)
        await start_server(server, self.options)
        self.server = server
        assert server.bserver is not None
        self._port = server.bserver.port
        _log.info("PLC simulator serving OPC UA on %s (port %d)", endpoint, self._port)

    async def _on_write(self, event: object, _dispatcher: object) -> None:
        params = event.request_params  # type: ignore[attr-defined]
        if any(item.NodeId in self._response_ids for item in params.NodesToWrite):
            self._changed.set()

    async def next_response(self, timeout_s: float) -> ResponseBlock:
        try:
            await asyncio.wait_for(self._changed.wait(), max(timeout_s, 0.0))
        except asyncio.TimeoutError:
            pass
        self._changed.clear()
        return await self.read_response()

    async def close(self) -> None:
        server, self.server = self.server, None
        if server is not None:
            try:
                await asyncio.wait_for(server.stop(), self.options.io_timeout_ms / 1000 * 2)
            except asyncio.TimeoutError:
                _log.warning("PLC simulator server did not stop in time")

    def node_id(self, field: str) -> ua.NodeId:
        return self._nodes[field]

    async def write_request(self, block: RequestBlock) -> None:
        if self.server is None:
            raise OperationError("PLC simulator server is not running")
        for name in REQUEST_WRITE_ORDER:
            await self.server.write_attribute_value(
                self._nodes[name], ua.DataValue(to_variant(name, getattr(block, name), FIELD_TYPES[name])))

    async def read_response(self) -> ResponseBlock:
        if self.server is None:
            raise OperationError("PLC simulator server is not running")
        values = []
        for name in RESPONSE_FIELDS:
            dv = self.server.read_attribute_value(self._nodes[name])
            values.append(dv.Value.Value if dv.Value is not None else None)
        return _response_from(values)


def plc_side(role: str, options: Options | dict | None = None) -> PlcSide:
    """The PLC's end for an appliance in ``role`` (``server`` or ``client``)."""
    if not isinstance(options, Options):
        options = Options.model_validate({"role": role, **(options or {})})
    if role == "server":
        return OpcUaClientSide(options)
    if role == "client":
        return OpcUaServerSide(options)
    raise ValueError(f"OPC UA roles are 'server' and 'client', not {role!r}")
