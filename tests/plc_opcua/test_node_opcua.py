"""Interoperability with an independent OPC UA stack: npm's node-opcua as the PLC, both roles.

The test installs node-opcua (pinned) into a cache folder the first time (outside the
repository, $CARRIER_APPLIANCE_CACHE or ~/.cache/carrier-appliance) and skips with the
reason when node/npm or the registry is not available.
"""

from __future__ import annotations

import asyncio
import json
import os
import shutil
import subprocess
from pathlib import Path

import pytest
from cryptography import x509
from cryptography.hazmat.primitives import serialization
from opcua_parts import PASSWORD, free_port

from appliance.commands.make_cert import create_certificate
from appliance.domain import DetectionResult, Pose, ResultCode
from appliance.plc.link import RequestBlock, ResponseBlock, StatusBits
from plugins.plc.opcua import OpcUaLink, Options

pytestmark = pytest.mark.timeout(120)

NODE_OPCUA_VERSION = "2.186.4"
PEER_JS = Path(__file__).with_name("node_peer") / "peer.js"


@pytest.fixture(scope="session")
def node_opcua() -> Path:
    """The folder whose node_modules holds node-opcua (installed on first use)."""
    node, npm = shutil.which("node"), shutil.which("npm")
    if node is None or npm is None:
        pytest.skip("node-opcua interoperability: node/npm not installed")
    cache = Path(os.environ.get("CARRIER_APPLIANCE_CACHE", Path.home() / ".cache" / "carrier-appliance"))
    folder = cache / "node-opcua"
    marker = folder / "node_modules" / "node-opcua" / "package.json"
    if marker.is_file() and json.loads(marker.read_text()).get("version") == NODE_OPCUA_VERSION:
        return folder
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "package.json").write_text('{"name": "carrier-appliance-opcua-peer", "private": true}\n')
    try:
        done = subprocess.run([npm, "install", "--no-audit", "--no-fund", "--loglevel=error",
                               f"node-opcua@{NODE_OPCUA_VERSION}"], cwd=folder, capture_output=True, text=True,
                              timeout=300)
    except subprocess.TimeoutExpired:
        pytest.skip("node-opcua interoperability: npm install took longer than 300 s")
    if done.returncode != 0 or not marker.is_file():
        pytest.skip(f"node-opcua interoperability: npm install failed: {done.stderr.strip()[-300:]}")
    return folder


@pytest.fixture(scope="session")
def node_identity(tmp_path_factory):
    """Certificate and key (PEM) of the node-opcua peer, and its PKI folder."""
    root = tmp_path_factory.mktemp("node-peer")
    der, key = create_certificate("urn:carrier-appliance:test:node-peer", "node-opcua test PLC", ["localhost"],
                                  ["127.0.0.1"], days=30)
    cert = x509.load_der_x509_certificate(der)
    (root / "peer.der").write_bytes(der)
    (root / "peer.pem").write_bytes(cert.public_bytes(serialization.Encoding.PEM))
    (root / "peer.key.pem").write_bytes(key)
    return root


async def start_peer(node_opcua: Path, *args: str) -> asyncio.subprocess.Process:
    env = {**os.environ, "NODE_PATH": str(node_opcua / "node_modules")}
    return await asyncio.create_subprocess_exec(
        shutil.which("node"), str(PEER_JS), *args, stdin=asyncio.subprocess.PIPE, stdout=asyncio.subprocess.PIPE,
        stderr=asyncio.subprocess.PIPE, env=env, cwd=node_opcua)


async def read_step(proc: asyncio.subprocess.Process, timeout_s: float = 40.0) -> dict:
    while True:
        line = await asyncio.wait_for(proc.stdout.readline(), timeout_s)
        if not line:
            err = (await proc.stderr.read()).decode(errors="replace")[-800:]
            raise AssertionError(f"node peer ended early: {err}")
        try:
            step = json.loads(line)
        except json.JSONDecodeError:
            continue  # node-opcua prints banners of its own
        assert step.get("step") != "error", step
        return step


async def finish(proc: asyncio.subprocess.Process) -> None:
    if proc.returncode is None:
        try:
            await asyncio.wait_for(proc.wait(), 15)
        except asyncio.TimeoutError:
            proc.kill()
            await proc.wait()


async def test_node_opcua_plc_as_client_of_the_appliance_with_sign_and_encrypt(peer, secure_appliance, node_opcua,
                                                                                node_identity):
    link = secure_appliance
    trusted = link.options.trust_dir / "node-peer.der"
    shutil.copy(node_identity / "peer.der", trusted)  # the engineer trusts the PLC's certificate

    async def detect(request):
        return DetectionResult(ResultCode.OK, Pose(request.expected.depth_mm + 1, request.expected.offset_mm,
                                                   request.expected.yaw_deg), confidence=0.5)

    async def serve() -> RequestBlock:
        while True:
            block = await link.next_request(1.0)
            if block.control & 1 and block.request_id == 77:
                await link.write_response(ResponseBlock(
                    status=StatusBits.READY | StatusBits.DONE | StatusBits.VALID, response_id=77, depth=1751.5,
                    offset=-12.0, yaw=2.75, confidence=0.8125, result_seq=1))
                return block

    link.set_detect_handler(detect)
    proc = await start_peer(node_opcua, "client", link.options.effective_endpoint, str(node_identity / "peer.pem"),
                            str(node_identity / "peer.key.pem"), str(node_identity / "pki-client"), "plc-user",
                            PASSWORD)
    try:
        serving = asyncio.ensure_future(peer.call(serve(), 60))
        assert (await read_step(proc))["codes"] == ["Good"] * 7
        block = await serving
        assert block == RequestBlock(control=1, request_id=77, carrier_type=2, expected_depth=1750.5,
                                     expected_offset=-12.25, expected_yaw=2.5, plc_heartbeat=1)
        response = (await read_step(proc))["response"]
        assert response["response_id"] == 77 and response["depth"] == 1751.5 and response["confidence"] == 0.8125
        detect_step = await read_step(proc)
        assert detect_step["status"] == "Good" and detect_step["outputs"][:3] == [0, True, 1001.0]
        refusals = await read_step(proc)
        assert refusals == {"step": "refusals", "wrong_type": "BadTypeMismatch",
                            "response_write": "BadUserAccessDenied"}
    finally:
        await finish(proc)
        link.set_detect_handler(None)
        trusted.unlink()


async def test_appliance_as_client_of_a_node_opcua_plc(node_opcua, node_identity):
    proc = await start_peer(node_opcua, "server", str(free_port()), str(node_identity / "peer.pem"),
                            str(node_identity / "peer.key.pem"), str(node_identity / "pki-server"))
    try:
        ready = await read_step(proc)
        options = Options(role="client", endpoint=f"opc.tcp://127.0.0.1:{ready['port']}", io_timeout_ms=3000)
        async with OpcUaLink(options) as link:
            assert await link.wait_connected(20.0)
            await link.next_request(0.0)
            proc.stdin.write(b"go\n")
            await proc.stdin.drain()
            block = await link.next_request(5.0)
            while not (block.control & 1 and block.request_id == 5):
                block = await link.next_request(5.0)
            assert (block.carrier_type, block.expected_depth, block.expected_offset) == (1, 2100.25, 30.5)
            await link.write_response(ResponseBlock(status=StatusBits.READY | StatusBits.DONE | StatusBits.VALID,
                                                    response_id=5, depth=2101.5, offset=30.0, yaw=-4.25,
                                                    confidence=0.75, result_seq=1))
            answer = await read_step(proc)
            assert answer["response"]["depth"] == 2101.5 and answer["response"]["result_seq"] == 1
            assert answer["depth_type"] == "Float"  # written in the node's own type, accepted by node-opcua
            proc.stdin.write(b"stop\n")
            await proc.stdin.drain()
    finally:
        await finish(proc)
