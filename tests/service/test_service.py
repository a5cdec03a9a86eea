"""The service end to end over real loopback Modbus: single shot, continuous, faults, shutdown."""

from __future__ import annotations

import asyncio
import math

import pytest

from appliance.domain import Pose, ResultCode
from appliance.plc.link import StatusBits

from service_parts import STAND_IN_DELTA, PatternCamera, StandInPipeline, make_config, ready, running_service


async def test_single_shot_request_gets_a_pose_from_a_frame_after_it(known_type):
    pipeline = StandInPipeline()
    async with running_service(pipeline=pipeline) as (service, plc, _):
        block = await plc.single_shot(known_type, Pose(1500.0, 50.0, 2.0))
        assert block.result_code == ResultCode.OK
        assert block.status & StatusBits.VALID and block.status & StatusBits.READY
        assert block.depth == pytest.approx(1500.0 + STAND_IN_DELTA.depth_mm)
        assert block.offset == pytest.approx(50.0 + STAND_IN_DELTA.offset_mm)
        assert block.yaw == pytest.approx(2.0 + STAND_IN_DELTA.yaw_deg)
        assert 0 < block.processing_ms < 5000  # 0.1 ms units: capture to result written
        assert service.stats.requests_total == 1
        status = service.status()
        assert status["ready"] and status["plc"]["connected"] and status["camera"]["streaming"]
        assert status["last_results"][0]["code"] == "OK"


async def test_bad_and_unknown_requests_are_answered_at_once(known_type):
    async with running_service() as (service, plc, _):
        block = await plc.single_shot(known_type, Pose(math.nan, 0.0, 0.0))
        assert block.result_code == ResultCode.BAD_REQUEST and not block.status & StatusBits.VALID
        assert math.isnan(block.depth)
        block = await plc.single_shot(60000, Pose(1500.0, 0.0, 0.0))
        assert block.result_code == ResultCode.UNKNOWN_CARRIER_TYPE
        block = await plc.single_shot(known_type, Pose(1500.0, 0.0, 0.0))
        assert block.result_code == ResultCode.OK


async def test_continuous_mode_follows_the_camera_rate_without_queueing(known_type):
    pipeline = StandInPipeline()
    async with running_service(pipeline=pipeline, camera=PatternCamera()) as (service, plc, _):
        await plc.request(known_type, Pose(1500.0, 0.0, 0.0), continuous=True)
        first = await plc.wait(lambda b: b.status & StatusBits.DONE and b.result_code == ResultCode.OK)
        await asyncio.sleep(0.5)
        await plc.beat()
        await asyncio.sleep(0.5)
        await plc.beat()
        last = await plc.side.read_response()
        updates = (last.result_seq - first.result_seq) & 0xFFFF
        # 30 fps for about a second: one result per new frame, never more than frames.
        assert 20 <= updates <= 33, updates
        assert last.status & StatusBits.DONE and last.status & StatusBits.VALID
        assert last.frame_age_ms < 40  # newest frame: no backlog
        frames = pipeline.frames[-updates:]
        assert len(set(frames)) == len(frames)  # each frame used at most once
        await plc.clear()
        await plc.wait(lambda b: not b.status & StatusBits.DONE)


async def test_camera_unplugged_clears_ready_answers_camera_fault_and_recovers(known_type):
    camera = PatternCamera()
    async with running_service(camera=camera) as (service, plc, _):
        camera.unplugged.set()
        block = await plc.wait(lambda b: not ready(b) and b.status & StatusBits.FAULT)
        block = await plc.single_shot(known_type, Pose(1500.0, 0.0, 0.0))
        assert block.result_code == ResultCode.CAMERA_FAULT and not block.status & StatusBits.VALID
        assert service.status()["camera"]["streaming"] is False
        camera.unplugged.clear()
        await plc.wait(ready)
        block = await plc.single_shot(known_type, Pose(1500.0, 0.0, 0.0))
        assert block.result_code == ResultCode.OK and block.status & StatusBits.VALID
        assert camera.opens >= 2 and service.hub.faults == 1


async def test_failing_pipeline_answers_internal_error_then_recovers(known_type):
    pipeline = StandInPipeline()
    async with running_service(pipeline=pipeline) as (service, plc, _):
        pipeline.fail = True
        for _ in range(3):
            block = await plc.single_shot(known_type, Pose(1500.0, 0.0, 0.0))
            assert block.result_code == ResultCode.INTERNAL_ERROR
        await plc.wait(lambda b: not ready(b))
        block = await plc.single_shot(known_type, Pose(1500.0, 0.0, 0.0))
        assert block.result_code == ResultCode.INTERNAL_ERROR
        pipeline.fail = False
        await plc.wait(ready, timeout_s=10)
        block = await plc.single_shot(known_type, Pose(1500.0, 0.0, 0.0))
        assert block.result_code == ResultCode.OK


async def test_plc_restart_mid_run_leaves_the_service_answering(known_type):
    async with running_service() as (service, plc, _):
        assert (await plc.single_shot(known_type, Pose(1500.0, 0.0, 0.0))).result_code == ResultCode.OK
        port = plc.side.port
        await plc.side.close()  # the PLC goes away ...
        await asyncio.sleep(0.3)
        assert not service.link.connected
        from plugins.plc.modbus import ModbusPlcServer

        plc.side = ModbusPlcServer({"role": "client", "host": "127.0.0.1", "port": port})
        await plc.side.open()  # ... and comes back on the same port
        await plc.wait(ready, timeout_s=10)
        block = await plc.single_shot(known_type, Pose(1600.0, 0.0, 0.0))
        assert block.result_code == ResultCode.OK and block.depth == pytest.approx(1603.0)


async def test_stop_leaves_ready_clear_and_no_request_half_answered(known_type):
    pipeline = StandInPipeline()
    pipeline.delay_s = 0.2  # the request is in flight when the stop comes
    async with running_service(pipeline=pipeline) as (service, plc, task):
        rid = await plc.request(known_type, Pose(1500.0, 0.0, 0.0))
        await plc.wait(lambda b: b.status & StatusBits.BUSY)
        service.stop()
        await asyncio.wait_for(task, 10)
        block = await plc.side.read_response()
        assert not block.status & (StatusBits.READY | StatusBits.BUSY | StatusBits.VALID)
        assert block.response_id == rid and block.result_code == ResultCode.INTERNAL_ERROR
        assert math.isnan(block.depth) and pipeline.closed


async def test_requests_are_logged_beside_a_recording_once_per_request(tmp_path, known_type):
    from appliance.recording import RequestLog, read_request_log

    log = RequestLog(tmp_path / "site.db3")
    try:
        async with running_service(request_log=log) as (service, plc, _):
            await plc.single_shot(known_type, Pose(1500.0, 10.0, 1.0))
            await plc.request(known_type, Pose(1600.0, 0.0, 0.0), continuous=True)
            await plc.wait(lambda b: b.status & StatusBits.DONE and b.response_id == 2)
            await asyncio.sleep(0.3)  # several continuous results: still one line
            await plc.clear()
            await plc.wait(lambda b: not b.status & StatusBits.DONE)
    finally:
        log.close()
    lines = read_request_log(tmp_path / "site.db3")
    assert [(r["request_id"], r["continuous"]) for r in lines] == [(1, False), (2, True)]
    assert lines[0]["expected"]["offset_mm"] == pytest.approx(10.0)


async def test_a_recording_camera_gets_the_requests_logged_beside_its_recording(tmp_path, known_type):
    from appliance.recording import RequestLog, read_request_log

    camera = PatternCamera()
    camera.request_log = RequestLog(tmp_path / "live.db3")  # as a camera that records would expose it
    try:
        async with running_service(camera=camera) as (service, plc, _):
            await plc.single_shot(known_type, Pose(1500.0, 0.0, 0.0))
    finally:
        camera.request_log.close()
    assert [r["request_id"] for r in read_request_log(tmp_path / "live.db3")] == [1]


async def test_killing_and_restarting_the_plc_simulator_process_leaves_the_service_answering(known_type):
    """`carrier-appliance plc-sim` as the PLC (a Modbus server: appliance role client), killed mid-run."""
    import os
    import signal
    import sys

    from appliance.loopback import free_loopback_port
    from appliance.service import Service
    from plugins.plc.modbus import ModbusLink

    port = free_loopback_port()
    link = ModbusLink({"role": "client", "host": "127.0.0.1", "port": port, "poll_period_ms": 5,
                       "reconnect_min_ms": 20, "reconnect_max_ms": 200})
    service = Service(make_config(), camera=PatternCamera(), pipeline=StandInPipeline(), link=link)
    task = asyncio.create_task(service.run())
    sim = [sys.executable, "-m", "appliance.cli", "plc-sim", "--protocol", "modbus", "--role", "client",
           "--host", "127.0.0.1", "--port", str(port), "--carrier-type", str(known_type), "--expected", "1500,0,0"]
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    try:
        first = await asyncio.create_subprocess_exec(*sim, "--requests", "1000", env=env,
                                                     stdout=asyncio.subprocess.PIPE, stderr=asyncio.subprocess.STDOUT)
        for _ in range(500):  # mid-run: requests are being answered
            if service.stats.requests_total >= 3:
                break
            await asyncio.sleep(0.02)
        assert service.stats.requests_total >= 3
        first.send_signal(signal.SIGKILL)
        await first.communicate()
        for _ in range(200):
            if not service.link.connected:
                break
            await asyncio.sleep(0.02)
        assert not service.link.connected
        answered = service.stats.results_by_code["OK"]
        second = await asyncio.create_subprocess_exec(*sim, "--requests", "3", env=env,
                                                      stdout=asyncio.subprocess.PIPE,
                                                      stderr=asyncio.subprocess.STDOUT)
        out, _ = await asyncio.wait_for(second.communicate(), 60)
        assert second.returncode == 0, out.decode()
        assert service.stats.results_by_code["OK"] >= answered + 3
    finally:
        service.stop()
        await asyncio.wait_for(task, 10)


async def test_systemd_gets_ready_status_watchdog_and_stopping(known_type):
    import socket
    import uuid

    from appliance.systemd_notify import SystemdNotifier, socket_address

    address = f"@carrier-appliance-test-{uuid.uuid4().hex}"
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    sock.bind(socket_address(address))
    sock.setblocking(False)
    notifier = SystemdNotifier(environ={"NOTIFY_SOCKET": address, "WATCHDOG_USEC": "400000"})
    loop = asyncio.get_running_loop()

    async def next_with(key: str) -> dict[str, str]:
        while True:
            data = await asyncio.wait_for(loop.sock_recv(sock, 4096), 15)
            msg = dict(line.split("=", 1) for line in data.decode().split("\n"))
            if key in msg:
                return msg

    try:
        async with running_service(notifier=notifier) as (service, plc, task):
            ready = await next_with("READY")
            assert ready["STATUS"].startswith("ready: PLC modbus connected, camera pattern streaming")
            for _ in range(2):  # fed every 0.2 s while the PLC loop runs
                assert (await next_with("WATCHDOG"))["WATCHDOG"] == "1"
            service.stop()
            assert (await next_with("STOPPING"))["STOPPING"] == "1"
    finally:
        sock.close()


async def test_playback_camera_lost_and_reopened_mid_run(tmp_path, known_type):
    """The real librealsense playback camera: frames stop (as when a USB camera drops), the service answers
    CAMERA_FAULT with READY clear, closes it, reopens it and answers again."""
    import threading

    import numpy as np

    from appliance.errors import OperationError
    from appliance.recording import write_approach_recording
    from appliance.synth.generator import approach_sequence
    from plugins.cameras.realsense_playback import Options, RealSensePlaybackCamera

    path = tmp_path / "short.db3"
    samples = approach_sequence(np.random.default_rng(1), "euro_pallet", 6, 30.0, resolution=(320, 240),
                                start_depth_mm=2100.0, end_depth_mm=1900.0)
    await asyncio.to_thread(write_approach_recording, path, samples, 30)

    class DroppingPlayback(RealSensePlaybackCamera):
        dropped = threading.Event()
        opens = 0

        async def open(self) -> None:
            if self.dropped.is_set():
                raise OperationError("camera not found")
            self.opens += 1
            await super().open()

        def _grab(self, timeout_s: float):
            if self.dropped.is_set():
                raise OperationError("device disconnected")
            return super()._grab(timeout_s)

    camera = DroppingPlayback(Options(path=path))
    async with running_service(camera=camera) as (service, plc, _):
        assert (await plc.single_shot(known_type, Pose(2000.0, 0.0, 0.0))).result_code == ResultCode.OK
        camera.dropped.set()
        await plc.wait(lambda b: not ready(b))
        block = await plc.single_shot(known_type, Pose(2000.0, 0.0, 0.0))
        assert block.result_code == ResultCode.CAMERA_FAULT
        camera.dropped.clear()
        await plc.wait(ready)
        assert (await plc.single_shot(known_type, Pose(2000.0, 0.0, 0.0))).result_code == ResultCode.OK
        assert camera.opens == 2


async def test_a_request_not_answered_in_time_gets_timeout_and_the_next_one_is_served(known_type):
    pipeline = StandInPipeline()
    async with running_service(pipeline=pipeline) as (service, plc, _):
        pipeline.delay_s = 0.8  # beyond the default request timeout of 500 ms
        block = await plc.single_shot(known_type, Pose(1500.0, 0.0, 0.0))
        assert block.result_code == ResultCode.TIMEOUT and not block.status & StatusBits.VALID
        pipeline.delay_s = 0.002
        block = await plc.single_shot(known_type, Pose(1500.0, 0.0, 0.0))
        assert block.result_code == ResultCode.OK
        assert service.stats.results_by_code["TIMEOUT"] == 1  # answered by the handshake, still counted
        assert ready(block)


async def test_the_start_names_every_pose_and_validity_setting_a_site_changed(caplog):
    config = make_config()
    validity = config.validity.model_copy(update={"uncertainty_sigmas": 3.5})
    config = config.model_copy(update={"validity": validity})
    with caplog.at_level("INFO", logger="appliance.service"):
        async with running_service(config=config):
            pass
    changed = [r.getMessage() for r in caplog.records if "differs from its default" in r.getMessage()]
    assert "setting differs from its default: validity.uncertainty_sigmas: 3.5 (default 3.0)" in changed
    # the test configuration is a calibrated camera's (service_parts.make_config); nothing else differs
    default_pose = type(config.pose)()
    assert len(changed) == 1 + sum(v != getattr(default_pose, k) for k, v in config.pose)


async def test_an_uncalibrated_camera_is_one_warning_that_nothing_can_be_valid(caplog):
    config = make_config()
    uncalibrated = config.model_copy(update={"pose": type(config.pose)()})
    for cfg, warned in ((uncalibrated, 1), (config, 0)):
        caplog.clear()
        with caplog.at_level("WARNING", logger="appliance.service"):
            async with running_service(config=cfg):
                pass
        lines = [r for r in caplog.records if "depth scale is not calibrated" in r.getMessage()]
        assert len(lines) == warned and all(r.levelname == "WARNING" for r in lines)
