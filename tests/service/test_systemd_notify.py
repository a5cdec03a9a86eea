"""The notify protocol against real AF_UNIX datagram sockets, path and abstract addresses."""

from __future__ import annotations

import os
import socket
import uuid

import pytest

from appliance.systemd_notify import SystemdNotifier, socket_address


def _receiver(address: str) -> socket.socket:
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    sock.bind(socket_address(address))
    sock.settimeout(2.0)
    return sock


def _fields(datagram: bytes) -> dict[str, str]:
    return dict(line.split("=", 1) for line in datagram.decode().split("\n"))


@pytest.fixture(params=["path", "abstract"])
def notify_address(request, tmp_path):
    if request.param == "path":
        address = str(tmp_path / "notify.sock")
    else:
        address = f"@carrier-appliance-test-{uuid.uuid4().hex}"
    sock = _receiver(address)
    yield address, sock
    sock.close()


def test_ready_status_watchdog_stopping_arrive_as_datagrams(notify_address):
    address, sock = notify_address
    notifier = SystemdNotifier(environ={"NOTIFY_SOCKET": address})
    try:
        assert notifier.enabled
        assert notifier.ready("ready: modbus client, camera synthetic")
        assert _fields(sock.recv(4096)) == {"READY": "1", "STATUS": "ready: modbus client, camera synthetic"}
        assert notifier.watchdog()
        assert sock.recv(4096) == b"WATCHDOG=1"
        notifier.status("camera down\nretrying")  # a newline would start a new assignment
        assert _fields(sock.recv(4096)) == {"STATUS": "camera down retrying"}
        notifier.extend_timeout(30, "loading model")
        assert _fields(sock.recv(4096)) == {"EXTEND_TIMEOUT_USEC": "30000000", "STATUS": "loading model"}
        notifier.stopping()
        assert _fields(sock.recv(4096))["STOPPING"] == "1"
    finally:
        notifier.close()
        notifier.close()  # safe twice


def test_without_notify_socket_nothing_is_sent():
    notifier = SystemdNotifier(environ={})
    assert not notifier.enabled
    assert notifier.ready("x") is False
    assert notifier.watchdog_interval_s is None


def test_missing_socket_is_logged_once_and_recovers(tmp_path, caplog):
    address = str(tmp_path / "later.sock")
    notifier = SystemdNotifier(environ={"NOTIFY_SOCKET": address})
    try:
        with caplog.at_level("INFO", logger="appliance.systemd_notify"):
            assert notifier.watchdog() is False
            assert notifier.watchdog() is False
            sock = _receiver(address)
            try:
                assert notifier.watchdog() is True
                assert sock.recv(64) == b"WATCHDOG=1"
            finally:
                sock.close()
        messages = [r.getMessage() for r in caplog.records]
        assert sum("cannot notify systemd" in m for m in messages) == 1
        assert sum("works again" in m for m in messages) == 1
    finally:
        notifier.close()


def test_watchdog_interval_is_half_of_watchdog_usec_for_this_pid():
    env = {"NOTIFY_SOCKET": "@x", "WATCHDOG_USEC": "10000000", "WATCHDOG_PID": str(os.getpid())}
    assert SystemdNotifier(environ=env).watchdog_interval_s == pytest.approx(5.0)
    other = dict(env, WATCHDOG_PID=str(os.getpid() + 1))
    assert SystemdNotifier(environ=other).watchdog_interval_s is None
    assert SystemdNotifier(environ=dict(env, WATCHDOG_USEC="soon")).watchdog_interval_s is None


def test_relative_notify_socket_is_refused():
    assert not SystemdNotifier(environ={"NOTIFY_SOCKET": "relative.sock"}).enabled
