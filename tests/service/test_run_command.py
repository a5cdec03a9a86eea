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
    from plugins.plc.modbus import ModbusPlcClient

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


class OutputLines:
    """Collects a subprocess's output lines as they come (a thread reads the pipe)."""

    def __init__(self, proc: subprocess.Popen) -> None:
        import threading

        self.lines: list[str] = []
        self._new = threading.Condition()
        self._thread = threading.Thread(target=self._read, args=(proc,), name="output-reader")
        self._thread.start()

    def _read(self, proc: subprocess.Popen) -> None:
        for line in proc.stdout:
            with self._new:
                self.lines.append(line.rstrip("\n"))
                self._new.notify_all()
        with self._new:
            self._new.notify_all()

    def wait_for(self, text: str, timeout_s: float = 60.0) -> str:
        deadline = time.monotonic() + timeout_s
        with self._new:
            while True:
                found = [line for line in self.lines if text in line]
                if found:
                    return found[-1]
                if not self._thread.is_alive() or time.monotonic() > deadline:
                    raise AssertionError(f"no line with {text!r} within {timeout_s} s:\n" + "\n".join(self.lines))
                self._new.wait(0.2)

    def join(self) -> str:
        self._thread.join(30)
        return "\n".join(self.lines)


@pytest.mark.skipif(not DEFAULT_MODEL_PATH.exists(), reason="the shipped landmark model is not in the tree yet")
@pytest.mark.parametrize("camera", ["dataset", "realsense-playback"])
def test_sigterm_while_the_camera_does_not_open_stops_within_5_s_and_clears_ready(tmp_path, camera):
    if camera == "dataset":
        (tmp_path / "empty-set").mkdir()
        section = f"{{plugin: dataset, options: {{path: {tmp_path / 'empty-set'}}}}}"
    else:
        (tmp_path / "junk.db3").write_bytes(b"not a ROS2 bag at all")
        section = f"{{plugin: realsense-playback, options: {{path: {tmp_path / 'junk.db3'}, ground_truth: false}}}}"
    config = tmp_path / "appliance.yaml"
    config.write_text(f"camera: {section}\n"
                      f"plc: {{options: {{role: server, host: 127.0.0.1, port: {free_loopback_port()}}}}}\n"
                      f"timeouts: {{camera_open_timeout_ms: 60000}}\n"
                      f"diagnostics: {{state_dir: {tmp_path}}}\n")
    notify = NotifyReceiver()
    proc = _start(config, notify)
    output = OutputLines(proc)
    try:
        notify.wait_for("STATUS", "starting: waiting for the camera", 90)
        output.wait_for("reconnecting with backoff", 60)  # the camera failed to open and is being retried
        sent = time.monotonic()
        proc.send_signal(signal.SIGTERM)
        rc = proc.wait(20)
        took_s = time.monotonic() - sent
    finally:
        if proc.poll() is None:
            proc.kill()
        out = output.join()
        notify.close()
    assert rc == 0, out
    assert took_s <= 5.0, f"SIGTERM to exit took {took_s:.1f} s\n{out}"
    assert "start-up cancelled" in out and "shutting down: leaving READY clear in the PLC" in out, out
    assert not any("READY" in m for m in notify.messages)


def test_an_images_folder_that_cannot_be_made_is_one_line_not_tracebacks(tmp_path):
    config = tmp_path / "appliance.yaml"
    config.write_text(f"plc: {{options: {{role: server, host: 127.0.0.1, port: {free_loopback_port()}}}}}\n"
                      "diagnostics: {state_dir: /proc/carrier, images: {enabled: true}}\n")
    notify = NotifyReceiver()
    try:
        proc = _start(config, notify)
        out, _ = proc.communicate(timeout=60)
    finally:
        notify.close()
    assert proc.returncode == 2, out
    assert "Traceback" not in out, out
    errors = [line for line in out.splitlines() if "error:" in line]
    assert errors == ["carrier-appliance run: error: diagnostic images cannot be kept in /proc/carrier/images: "
                      "No such file or directory (/proc/carrier)"], out


def _flip_bytes(path: Path) -> None:
    data = bytearray(path.read_bytes())
    for offset in range(4096, 4096 + 200):
        data[offset] ^= 0xFF
    path.write_bytes(bytes(data))


@pytest.mark.skipif(not DEFAULT_MODEL_PATH.exists(), reason="the shipped landmark model is not in the tree yet")
async def test_sighup_reloads_the_model_and_a_bad_file_keeps_the_loaded_one_with_the_plc_link_up(tmp_path):
    import shutil

    from plugins.plc.modbus import ModbusPlcClient

    model = tmp_path / "model" / DEFAULT_MODEL_PATH.name
    model.parent.mkdir()
    shutil.copy(DEFAULT_MODEL_PATH, model)
    shutil.copy(DEFAULT_MODEL_PATH.with_suffix(".json"), model.with_suffix(".json"))
    good = model.read_bytes()
    port = free_loopback_port()
    config = tmp_path / "appliance.yaml"
    config.write_text("camera: {plugin: synthetic, options: {fps: 5, carrier_types: [euro_pallet],"
                      " start_depth_mm: 2100, end_depth_mm: 1900}}\n"
                      f"detector: {{model_path: {model}}}\n"
                      f"plc: {{options: {{role: server, host: 127.0.0.1, port: {port}}}}}\n"
                      f"diagnostics: {{state_dir: {tmp_path}}}\n")
    notify = NotifyReceiver()
    proc = _start(config, notify)
    output = OutputLines(proc)
    try:
        await asyncio.to_thread(notify.wait_for, "READY", "1", 90)
        plc = ModbusPlcClient({"role": "server", "host": "127.0.0.1", "port": port})
        await plc.open()
        try:
            async def answered(request_id: int):
                await plc.write_request(RequestBlock(ControlBits.REQUEST, request_id, 1, 2000.0, 0.0, 0.0,
                                                     request_id))
                for _ in range(500):
                    block = await plc.read_response()
                    if block.status & StatusBits.DONE and block.response_id == request_id:
                        await plc.write_request(RequestBlock(0, request_id, 1, 2000.0, 0.0, 0.0, request_id))
                        return block
                    await asyncio.sleep(0.02)
                raise AssertionError(f"request {request_id} not answered; last {block}")

            first = await answered(1)
            _flip_bytes(model)
            proc.send_signal(signal.SIGHUP)
            line = await asyncio.to_thread(output.wait_for, "model reload failed", 60)
            assert "keeping the loaded model" in line and "sha256" in line and str(model) in line
            second = await answered(2)
            assert second.status & StatusBits.READY and second.heartbeat != first.heartbeat
            model.write_bytes(good)
            proc.send_signal(signal.SIGHUP)
            line = await asyncio.to_thread(output.wait_for, "landmark model reloaded", 60)
            assert str(model) in line
            third = await answered(3)
            assert third.status & StatusBits.READY
        finally:
            await plc.close()
        proc.send_signal(signal.SIGTERM)
        rc = await asyncio.to_thread(proc.wait, 20)
    finally:
        if proc.poll() is None:
            proc.kill()
        out = await asyncio.to_thread(output.join)
        notify.close()
    assert rc == 0, out
    assert sum("model reload failed" in line for line in out.splitlines()) == 1, out
    assert "Traceback" not in out, out


async def test_signals_during_a_continuous_request_reload_keeps_it_going_and_sigterm_ends_it_cleanly(tmp_path):
    from plugins.plc.modbus import ModbusPlcServer

    # the appliance is the PLC's client, so the PLC's registers outlive the appliance and show its last write
    plc = ModbusPlcServer({"role": "client", "host": "127.0.0.1", "port": 0})
    await plc.open()
    config = tmp_path / "appliance.yaml"
    config.write_text("camera: {plugin: synthetic, options: {fps: 5, carrier_types: [euro_pallet],"
                      " start_depth_mm: 2100, end_depth_mm: 1900}}\n"
                      f"plc: {{options: {{role: client, host: 127.0.0.1, port: {plc.port}, poll_period_ms: 5}}}}\n"
                      f"diagnostics: {{state_dir: {tmp_path}}}\n")
    notify = NotifyReceiver()
    proc = _start(config, notify)
    output = OutputLines(proc)
    heartbeat = 0

    async def results(count: int) -> list:
        """The next ``count`` continuous results, the PLC's heartbeat advancing meanwhile."""
        nonlocal heartbeat
        seen, last_seq = [], (await plc.read_response()).result_seq
        for _ in range(1500):
            heartbeat += 1
            await plc.write_request(RequestBlock(ControlBits.REQUEST | ControlBits.CONTINUOUS, 9, 1,
                                                 2000.0, 0.0, 0.0, heartbeat))
            block = await plc.read_response()
            if block.result_seq != last_seq and block.response_id == 9:
                seen.append(block)
                last_seq = block.result_seq
                if len(seen) == count:
                    return seen
            await asyncio.sleep(0.02)
        raise AssertionError(f"only {len(seen)} continuous results; last {block}")

    try:
        await asyncio.to_thread(notify.wait_for, "READY", "1", 90)
        before = await results(2)
        proc.send_signal(signal.SIGHUP)
        await asyncio.to_thread(output.wait_for, "landmark model reloaded", 60)
        after = await results(3)  # the same continuous request goes on after the reload
        assert all(b.status & StatusBits.READY for b in before + after), before + after
        started = time.monotonic()
        proc.send_signal(signal.SIGTERM)
        rc = await asyncio.to_thread(proc.wait, 20)
        stopped_in_s = time.monotonic() - started
        final = await plc.read_response()
    finally:
        if proc.poll() is None:
            proc.kill()
        out = await asyncio.to_thread(output.join)
        notify.close()
        await plc.close()
    assert rc == 0 and stopped_in_s <= 5.0, out
    assert not final.status & StatusBits.READY, final
    assert "Traceback" not in out, out
