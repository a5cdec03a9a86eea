"""``carrier-appliance run`` as systemd runs it: a subprocess, $NOTIFY_SOCKET, SIGTERM."""

from __future__ import annotations

import asyncio
import os
import signal
import socket
import subprocess
import sys
import time
import uuid
from pathlib import Path

import pytest

from appliance.config import DEFAULT_MODEL_PATH
from appliance.loopback import free_loopback_port
from appliance.plc.link import ControlBits, RequestBlock, StatusBits
from appliance.systemd_notify import socket_address

CLI = [sys.executable, "-m", "appliance.cli"]


class NotifyReceiver:
    def __init__(self) -> None:
        self.address = f"@carrier-appliance-test-{uuid.uuid4().hex}"
        self.sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
        self.sock.bind(socket_address(self.address))
        self.sock.settimeout(0.2)
        self.messages: list[dict[str, str]] = []

    def wait_for(self, key: str, value: str | None = None, timeout_s: float = 60.0) -> dict[str, str]:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            try:
                data = self.sock.recv(4096)
            except TimeoutError:
                continue
            msg = dict(line.split("=", 1) for line in data.decode().split("\n"))
            self.messages.append(msg)
            if key in msg and (value is None or msg[key] == value):
                return msg
        raise AssertionError(f"no {key}={value} within {timeout_s} s; got {self.messages}")

    def close(self) -> None:
        self.sock.close()


def _start(config: Path, notify: NotifyReceiver, **env: str) -> subprocess.Popen:
    environ = dict(os.environ, NOTIFY_SOCKET=notify.address, PYTHONUNBUFFERED="1", **env)
    return subprocess.Popen([*CLI, "run", "--config", str(config)], env=environ, stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True)


def test_start_up_failure_names_the_cause_and_never_reports_ready(tmp_path):
    config = tmp_path / "appliance.yaml"
    config.write_text(f"detector: {{model_path: {tmp_path / 'missing.onnx'}}}\n"
                      f"plc: {{options: {{role: server, host: 127.0.0.1, port: {free_loopback_port()}}}}}\n"
                      f"diagnostics: {{state_dir: {tmp_path}}}\n")
    notify = NotifyReceiver()
    try:
        proc = _start(config, notify)
        out, _ = proc.communicate(timeout=60)
        assert proc.returncode == 2, out
        assert "missing.onnx" in out
        assert not any("READY" in m for m in notify.messages)
    finally:
        notify.close()


@pytest.mark.skipif(not DEFAULT_MODEL_PATH.exists(), reason="the shipped landmark model is not in the tree yet")
async def test_run_reports_ready_feeds_the_watchdog_answers_and_stops_on_sigterm(tmp_path):
    from plugins.plc.modbus_plc import ModbusPlcClient

    port = free_loopback_port()
    config = tmp_path / "appliance.yaml"
    config.write_text("camera: {plugin: synthetic, options: {fps: 5, carrier_types: [euro_pallet],"
                      " start_depth_mm: 2100, end_depth_mm: 1900}}\n"
                      f"plc: {{options: {{role: server, host: 127.0.0.1, port: {port}}}}}\n"
                      f"diagnostics: {{state_dir: {tmp_path}}}\n")
    notify = NotifyReceiver()
    proc = _start(config, notify, WATCHDOG_USEC="1000000")
    try:
        await asyncio.to_thread(notify.wait_for, "READY", "1", 90)
        await asyncio.to_thread(notify.wait_for, "WATCHDOG", "1", 5)
        plc = ModbusPlcClient({"role": "server", "host": "127.0.0.1", "port": port})
        await plc.open()
        try:
            await plc.write_request(RequestBlock(ControlBits.REQUEST, 1, 1, 2000.0, 0.0, 0.0, 1))
            for _ in range(200):
                block = await plc.read_response()
                if block.status & StatusBits.DONE and block.response_id == 1:
                    break
                await asyncio.sleep(0.02)
            assert block.status & StatusBits.DONE and block.status & StatusBits.READY, block
            proc.send_signal(signal.SIGTERM)
            await asyncio.to_thread(notify.wait_for, "STOPPING", "1", 10)
            rc = await asyncio.to_thread(proc.wait, 20)
            assert rc == 0
        finally:
            await plc.close()
    finally:
        if proc.poll() is None:
            proc.kill()
        out = proc.communicate(timeout=10)[0]
        notify.close()
    assert "SIGTERM received" in out, out
