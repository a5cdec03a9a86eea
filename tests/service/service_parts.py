"""Service test parts (imported by the tests of this folder): real Modbus over loopback, a real camera source, and a stand-in pipeline.

The stand-in pipeline subclasses the real contract (appliance.pipeline.PerceptionPipeline)
and keeps its defaults (no hints, no model hash, no raw poses, so the tracker stays off): it
answers OK with the expected pose offset by a fixed amount (so a test can tell it ran), can be
told to fail, and records which frames it saw.
"""

from __future__ import annotations

import asyncio
import dataclasses
import contextlib
import threading
import time
from typing import ClassVar

import numpy as np
import pytest
from pydantic import BaseModel, ConfigDict

from appliance.camera import CameraSource
from appliance.domain import DetectionRequest, DetectionResult, Pose, ResultCode, RGBDFrame
from appliance.errors import OperationError
from appliance.geometry import CameraIntrinsics
from appliance.pipeline import PerceptionPipeline, Trace
from appliance.plc.link import ControlBits, RequestBlock, ResponseBlock, StatusBits
from appliance.service import Service
from plugins.plc.modbus import ModbusLink, ModbusPlcServer

STAND_IN_DELTA = Pose(3.0, -2.0, 0.5)


class StandInPipeline(PerceptionPipeline):
    def __init__(self) -> None:
        self.fail = False
        self.frames: list[int] = []
        self.opened = self.closed = False
        self.delay_s = 0.002

    async def open(self) -> None:
        self.opened = True

    async def close(self) -> None:
        self.closed = True

    def process_traced(self, frame: RGBDFrame, request: DetectionRequest, vehicle_from_camera=None,
                       hint=None) -> Trace:
        if self.fail:
            raise RuntimeError("stand-in pipeline told to fail")
        time.sleep(self.delay_s)
        self.frames.append(frame.frame_number)
        e = request.expected
        pose = Pose(e.depth_mm + STAND_IN_DELTA.depth_mm, e.offset_mm + STAND_IN_DELTA.offset_mm,
                    e.yaw_deg + STAND_IN_DELTA.yaw_deg)
        return Trace(DetectionResult(ResultCode.OK, pose, 0.9, stage_ms={"landmarks": 1.0, "pose": 1.0}))


class _PatternOptions(BaseModel):
    model_config = ConfigDict(frozen=True, extra="forbid")
    fps: float = 30.0


class PatternCamera(CameraSource):
    """A small paced source with fault injection (stands for a camera being unplugged)."""

    key: ClassVar[str] = "pattern"

    def __init__(self, options: _PatternOptions | None = None) -> None:
        super().__init__(options or _PatternOptions())
        self.unplugged = threading.Event()
        self.depth_value = 1500  # 0: a blind depth camera (colour still fine)
        self.opens = 0
        self._n = 0
        self._next_due = 0.0
        self._intr = CameraIntrinsics(64, 48, 40.0, 40.0, 31.5, 23.5)

    async def open(self) -> None:
        if self.unplugged.is_set():
            raise OperationError("pattern camera unplugged")
        self.opens += 1

    async def close(self) -> None:
        pass

    def _grab(self, timeout_s: float) -> RGBDFrame:
        if self.unplugged.is_set():
            raise OperationError("pattern camera unplugged")
        now = time.monotonic()
        due = max(self._next_due, now)
        if due - now > timeout_s:
            time.sleep(timeout_s)
            raise OperationError("no frame in time")
        time.sleep(due - now)
        self._next_due = due + 1.0 / self.options.fps
        self._n += 1
        return RGBDFrame(np.zeros((48, 64, 3), np.uint8), np.full((48, 64), self.depth_value, np.uint16), self._intr,
                         timestamp_s=time.monotonic(), frame_number=self._n)


def make_config(**diagnostics):
    # The camera object is passed to the service directly; the section only has to validate.
    import tempfile
    from pathlib import Path

    from appliance.config import load_config

    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp, "appliance.yaml")
        Path(tmp, "unused.db3").write_bytes(b"")  # a configured recording must exist; it is never opened
        # The synthetic camera draws no depth bias: a camera whose depth scale was calibrated on site (the
        # built-in pose.depth_scale_sigma is an uncalibrated D455's, which refuses every result).
        path.write_text("camera: {plugin: realsense-playback, options: {path: unused.db3}}\n"
                        "pose: {depth_scale_sigma: 0.0015, disparity_offset_sigma_px: 0}\n")
        cfg = load_config(path)
    if diagnostics:
        cfg = cfg.model_copy(update={"diagnostics": cfg.diagnostics.model_copy(update=diagnostics)})
    t = cfg.timeouts.model_copy(update={"camera_frame_timeout_ms": 1000, "camera_open_timeout_ms": 2000})
    return cfg.model_copy(update={"timeouts": t})


class Plc:
    """The PLC's end: a real pymodbus server the appliance (client role) polls and writes."""

    def __init__(self, side: ModbusPlcServer) -> None:
        self.side = side
        self.request_id = 0
        self.heartbeat = 0
        self.last = RequestBlock()

    async def wait(self, predicate, timeout_s: float = 15.0) -> ResponseBlock:
        deadline = time.monotonic() + timeout_s
        while True:
            block = await self.side.next_response(0.05)
            if predicate(block):
                return block
            if time.monotonic() > deadline:
                raise AssertionError(f"PLC waited {timeout_s} s in vain; last response {block}")

    async def request(self, carrier_type: int, expected: Pose, *, continuous: bool = False) -> int:
        self.request_id = self.request_id % 65535 + 1
        control = ControlBits.REQUEST | (ControlBits.CONTINUOUS if continuous else 0)
        await self._write(RequestBlock(control, self.request_id, carrier_type, expected.depth_mm,
                                       expected.offset_mm, expected.yaw_deg, self.heartbeat))
        return self.request_id

    async def _write(self, block: RequestBlock) -> None:
        self.last = block
        await self.side.write_request(block)

    async def beat(self) -> None:
        self.heartbeat = (self.heartbeat + 1) & 0xFFFF
        await self._write(dataclasses.replace(self.last, plc_heartbeat=self.heartbeat))

    async def clear(self) -> None:
        await self._write(dataclasses.replace(self.last, control=0))

    async def single_shot(self, carrier_type: int, expected: Pose, timeout_s: float = 15.0) -> ResponseBlock:
        rid = await self.request(carrier_type, expected)
        block = await self.wait(lambda b: b.status & StatusBits.DONE and b.response_id == rid, timeout_s)
        await self.clear()
        await self.wait(lambda b: not b.status & StatusBits.DONE, timeout_s)
        return block


def ready(block: ResponseBlock) -> bool:
    return bool(block.status & StatusBits.READY)


@contextlib.asynccontextmanager
async def running_service(camera=None, pipeline=None, config=None, plc_port: int = 0, **kwargs):
    """A service (Modbus client role, polling every 2 ms) against a real PLC-side Modbus server."""
    side = ModbusPlcServer({"role": "client", "host": "127.0.0.1", "port": plc_port})
    await side.open()
    link = ModbusLink({"role": "client", "host": "127.0.0.1", "port": side.port, "poll_period_ms": 2,
                       "reconnect_min_ms": 20, "reconnect_max_ms": 200})
    service = Service(config or make_config(), camera=camera or PatternCamera(),
                      pipeline=pipeline or StandInPipeline(), link=link, **kwargs)
    task = asyncio.create_task(service.run(), name="service-under-test")
    plc = Plc(side)
    try:
        await plc.wait(ready, timeout_s=30)
        yield service, plc, task
    finally:
        service.stop()
        try:
            async with asyncio.timeout(10):
                await task
        finally:
            await side.close()



def small_synthetic_camera(fps: float = 5.0):
    """The real synthetic camera plugin at the D455's 640x480, slow enough for a 2-core test machine
    (at 320x240 the pose checks rightly refuse most frames: too few pixels on the face)."""
    from plugins.cameras.synthetic import Options, SyntheticCamera

    return SyntheticCamera(Options(carrier_types=["euro_pallet"], fps=fps, frames_per_approach=40,
                                   start_depth_mm=2100.0, end_depth_mm=1900.0))


def ground_truth_pipeline(config, camera):
    """The real Pipeline (pose, validity) with the detector replaced by the camera's ground-truth corners."""
    from appliance.catalogue import load_catalogue
    from appliance.pipeline import Pipeline
    from appliance.pose.oracle import OracleLandmarkDetector

    class FrameTruth(OracleLandmarkDetector):
        def detect(self, frame, carrier, expected, vehicle_from_camera):
            gt = camera.ground_truth_for(frame.frame_number)
            self.set_truth(None if gt is None else gt.landmarks_px, frame.frame_number)
            return super().detect(frame, carrier, expected, vehicle_from_camera)

    return Pipeline(load_catalogue(config.catalogue_dir), FrameTruth(), config.pose, config.validity,
                    config.envelope)


def _plain_frames(frames: int, fps: int):
    from appliance.geometry import CameraMounting

    intr = CameraIntrinsics(64, 48, 40.0, 40.0, 31.5, 23.5)
    v2c = CameraMounting(z_mm=500.0).vehicle_from_camera()
    return v2c, [RGBDFrame(np.full((48, 64, 3), k % 256, np.uint8), np.full((48, 64), 1500, np.uint16), intr,
                           1.0, k / fps, k) for k in range(frames)]


def write_plain_recording(path, frames: int, fps: int = 15):
    """A real .db3 of ``frames`` small frames (a plane at 1.5 m, no carrier) through librealsense."""
    from types import SimpleNamespace

    from appliance.recording import write_approach_recording

    v2c, plain = _plain_frames(frames, fps)
    write_approach_recording(path, [SimpleNamespace(frame=f, vehicle_from_camera=v2c, carriers=[], request=None,
                                                    landmarks_px=None) for f in plain], fps=fps)
    return path


def write_plain_dataset(root, frames: int):
    """A BOP-layout dataset folder of ``frames`` such frames, in one scene of split ``test``."""
    from appliance.catalogue import load_catalogue
    from appliance.dataset import DatasetWriter

    v2c, plain = _plain_frames(frames, 15)
    with DatasetWriter(root, load_catalogue()) as w:
        for k, frame in enumerate(plain):
            w.add("test", 0, k, frame, v2c, [], None)
    return root
