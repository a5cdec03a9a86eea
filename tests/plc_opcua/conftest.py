"""Fixtures for the OPC UA tests: a loop thread for shared peers and test-time PKI.

Starting an asyncua server costs about a second of CPU, so servers that many tests
share live in a module-scoped event loop of their own thread; each test talks to
them over real loopback sockets from its own loop. Keys are made once per session
with the cryptography package; no private key is committed.
"""

from __future__ import annotations

import socket

import pytest
from opcua_parts import Identity, LoopThread, Pki

from appliance.commands.make_cert import create_certificate


@pytest.fixture(scope="module")
def peer():
    lt = LoopThread()
    yield lt
    lt.stop()


@pytest.fixture(scope="session")
def pki(tmp_path_factory) -> Pki:
    root = tmp_path_factory.mktemp("pki")
    made = {}
    for name in ("appliance", "plc", "stranger"):
        uri = f"urn:carrier-appliance:test:{name}"
        cert, key = create_certificate(uri, f"test {name}", ["localhost", socket.gethostname()], ["127.0.0.1"], days=30)
        (root / name).mkdir()
        cert_path, key_path = root / name / f"{name}.der", root / name / f"{name}.key.pem"
        cert_path.write_bytes(cert)
        key_path.write_bytes(key)
        made[name] = Identity(uri, cert_path, key_path)
    return Pki(root, **made)
