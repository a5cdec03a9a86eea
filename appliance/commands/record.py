"""``carrier-appliance record``: save what the live D455 sees as a ``.db3``, with the PLC requests beside it.

librealsense's own recorder runs on the live pipeline
(``rs.config.enable_record_to_file``), so the file holds the raw depth and
colour streams with the device's calibration, and the accelerometer's stream
when the camera has one (a D455 has); ``realsense-playback`` aligns depth to
colour when it replays it and reads gravity from the accel stream. Requests seen while recording go to
``<name>.requests.jsonl`` through ``LiveRecording.request_log.log(request,
time.monotonic())``, which the service can call from its request handler.
"""

from __future__ import annotations

import argparse
import logging
import math
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from pydantic import ValidationError

from appliance.errors import ConfigError, InitialisationError, OperationError
from appliance.recording import RequestLog, check_db3_path, requests_path

log = logging.getLogger(__name__)


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("output", type=Path, help="recording to write; must end in .db3 (replaced if it exists)")
    p.add_argument("--seconds", type=float, default=0.0,
                   help="stop after this many seconds (default 0: until Ctrl-C)")
    p.add_argument("--config", type=Path, default=None, metavar="FILE",
                   help="take serial, resolution and fps from this configuration's camera options "
                        "(when its camera plugin is realsense)")
    p.add_argument("--serial", default=None, help="camera serial number (default: the first RealSense found)")
    defaults = _live_options()()
    p.add_argument("--width-px", type=int, default=None, help=f"stream width, pixels (default {defaults.width_px})")
    p.add_argument("--height-px", type=int, default=None,
                   help=f"stream height, pixels (default {defaults.height_px})")
    p.add_argument("--fps", type=int, default=None, help=f"frames per second (default {defaults.fps})")


def _live_options() -> type:
    """The in-tree RealSense plugin's options model (``record`` drives librealsense itself): its
    defaults and checks are ``record``'s, so a recording is made in the mode the service streams."""
    from plugins.cameras.realsense import Options

    return Options


@dataclass(frozen=True, slots=True)
class RecordingSummary:
    path: Path
    frames: int
    seconds: float
    requests: int


class LiveRecording:
    """A live pipeline recording to a .db3, with a request log beside it.

    ``start()`` fails with InitialisationError naming the problem (no device,
    wrong serial, unsupported mode) and leaves no files behind.
    """

    def __init__(self, path: Path | str, serial: str | None = None, width_px: int | None = None,
                 height_px: int | None = None, fps: int | None = None) -> None:
        """Stream settings left out are the live camera plugin's defaults."""
        self.path = check_db3_path(path)
        d = _live_options()()
        self.serial = serial
        self.width_px = d.width_px if width_px is None else width_px
        self.height_px = d.height_px if height_px is None else height_px
        self.fps = d.fps if fps is None else fps
        self.request_log: RequestLog | None = None
        self._pipe: Any = None
        self._rs: Any = None
        self.frames = 0
        self.started_s = 0.0
        self.accel_fps: int | None = None  # the accelerometer's rate in the recording, None: not recorded

    def start(self) -> None:
        import pyrealsense2 as rs

        from plugins.cameras._imu import slowest_accel_fps  # the live camera's choice of accel rate

        self._rs = rs
        device = self._device()
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.path.unlink(missing_ok=True)
        cfg = rs.config()
        if self.serial:
            cfg.enable_device(self.serial)
        cfg.enable_stream(rs.stream.depth, self.width_px, self.height_px, rs.format.z16, self.fps)
        cfg.enable_stream(rs.stream.color, self.width_px, self.height_px, rs.format.rgb8, self.fps)
        self.accel_fps = slowest_accel_fps(rs, device)
        if self.accel_fps is not None:  # so that a replay can check the floor against gravity too
            cfg.enable_stream(rs.stream.accel, rs.format.motion_xyz32f, self.accel_fps)
        cfg.enable_record_to_file(str(self.path))
        pipe = rs.pipeline()
        try:
            pipe.start(cfg)
        except RuntimeError as exc:
            self.path.unlink(missing_ok=True)
            raise InitialisationError(f"cannot record {self.width_px}x{self.height_px} @ {self.fps} fps: {exc}") from exc
        self._pipe = pipe
        self.started_s = time.monotonic()
        self.request_log = RequestLog(self.path, self.started_s)

    def _device(self) -> Any:
        rs = self._rs
        devices = list(rs.context().query_devices())
        serials = [d.get_info(rs.camera_info.serial_number) for d in devices]
        if not serials:
            raise InitialisationError("no RealSense device found: connect the D455 (USB 3) and check "
                                      "`rs-enumerate-devices` or dmesg")
        if self.serial and self.serial not in serials:
            raise InitialisationError(f"no RealSense device with serial {self.serial} found "
                                      f"(connected: {', '.join(serials)})")
        return devices[serials.index(self.serial)] if self.serial else devices[0]

    def wait_frame(self, timeout_s: float = 1.0) -> bool:
        """Drive the pipeline (it records what it delivers); False when no video frame came in time
        (a frameset of accel samples alone is not a frame)."""
        deadline = time.monotonic() + timeout_s
        while (remaining_ms := int((deadline - time.monotonic()) * 1000)) > 0:
            ok, fs = self._pipe.try_wait_for_frames(remaining_ms)
            if not ok:
                return False
            if fs.get_depth_frame():
                self.frames += 1
                return True
        return False

    def stop(self) -> RecordingSummary:
        pipe, self._pipe = self._pipe, None
        if pipe is not None:
            try:
                pipe.stop()
            except RuntimeError as exc:
                raise OperationError(f"{self.path}: stopping the recording failed: {exc}") from exc
        requests = 0
        if self.request_log is not None:
            self.request_log.close()
            requests = self.request_log.count
        return RecordingSummary(self.path, self.frames, time.monotonic() - self.started_s, requests)


def _camera_args(args: argparse.Namespace) -> dict[str, Any]:
    opts: dict[str, Any] = {}
    if args.config is not None:
        from appliance.config import load_config

        cfg = load_config(args.config)
        if cfg.camera.plugin != "realsense":
            raise ConfigError(f"{args.config}: camera.plugin is {cfg.camera.plugin!r}; `record` needs the live "
                              f"camera (realsense) — drop --config or give the options on the command line")
        o = cfg.camera.options
        opts = {"serial": o.serial, "width_px": o.width_px, "height_px": o.height_px, "fps": o.fps}
    for key in ("serial", "width_px", "height_px", "fps"):
        if getattr(args, key) is not None:
            opts[key] = getattr(args, key)
    # The live camera's own option model checks the values (ranges, types).
    model = _live_options()
    try:
        valid = model(**opts)
    except ValidationError as exc:
        problems = [f"{'.'.join(str(p) for p in e['loc'])}: {e['msg']}" for e in exc.errors()]
        raise ConfigError("camera options: " + "; ".join(problems), problems) from exc
    return {"serial": valid.serial, "width_px": valid.width_px, "height_px": valid.height_px, "fps": valid.fps}


def run(args: argparse.Namespace) -> int:
    if not (args.seconds >= 0 and math.isfinite(args.seconds)):  # nan would never stop
        raise ConfigError(f"--seconds must be >= 0 and finite, got {args.seconds:g}")
    rec = LiveRecording(args.output, **_camera_args(args))
    rec.start()
    stop = threading.Event()
    imu = "none on this camera" if rec.accel_fps is None else f"{rec.accel_fps} Hz"
    print(f"recording to {rec.path}, accelerometer {imu} "
          f"({'Ctrl-C to stop' if not args.seconds else f'{args.seconds:g} s'})")
    missed = 0
    try:
        while not stop.is_set():
            if args.seconds and time.monotonic() - rec.started_s >= args.seconds:
                break
            if rec.wait_frame(1.0):
                missed = 0
            else:
                missed += 1
                if missed == 1:
                    log.warning("no frame from the camera for 1 s")
                if missed >= 5:
                    raise OperationError("the camera stopped delivering frames (5 s); recording ended early")
    except KeyboardInterrupt:
        pass
    finally:
        summary = rec.stop()
        print(f"{summary.path}: {summary.frames} frames in {summary.seconds:.1f} s; "
              f"{summary.requests} requests in {requests_path(summary.path).name}")
    return 0
