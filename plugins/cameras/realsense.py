"""Camera ``realsense``: a live Intel RealSense D455, depth aligned to colour.

Depth is post-processed on the camera's own grid (decimation, then spatial
and temporal in the disparity domain, then hole filling: Intel's recommended
order) and then aligned to colour with ``rs.align``; intrinsics are the
colour stream's own.

The accelerometer (a D455's BMI055) streams in the same pipeline when the camera
has one: each frameset carries the newest accel sample, a running mean of them
becomes the frame's ``gravity_mps2`` (plugins/cameras/_imu.py), which
``calibrate`` checks the floor against.

A USB drop is reported, not repaired here: when no frame has come for
``lost_after_ms`` the pipeline is stopped, ``streaming`` turns false, the loss is
logged once and every later grab fails at once with "camera lost". Whoever opened
the camera closes and reopens it; in the service that is the frame hub
(appliance/frame_hub.py, with the shared backoff), the one layer that reconnects.
"""

from __future__ import annotations

import asyncio
import logging
import threading
import time
from collections.abc import Callable
from typing import Any, ClassVar, Literal

from pydantic import BaseModel, ConfigDict, Field, model_validator

from appliance.camera import CameraSource
from appliance.domain import RGBDFrame
from appliance.errors import InitialisationError, OperationError, OperationTimeout
from plugins.cameras._imu import (AccelMean, accel_to_color_rotation, add_accel_frames, find_accel_stream,
                                  slowest_accel_fps)
from plugins.cameras._librealsense import frameset_to_rgbd, import_rs, stop_and_bury

log = logging.getLogger(__name__)


# Sizes at which the D455 streams both depth (z16) and colour (rgb8), from its datasheet's stream tables
# (not all tried on a camera here); the service enables both at one size.
D455_SIZES: tuple[tuple[int, int], ...] = ((424, 240), (480, 270), (640, 360), (640, 480), (848, 480),
                                           (1280, 720))


class _Strict(BaseModel):
    model_config = ConfigDict(frozen=True, extra="forbid", allow_inf_nan=False)


class DecimationOptions(_Strict):
    enabled: bool = Field(False, description="Reduce the depth resolution before the other filters "
                                             "(alignment scales it back to the colour grid).")
    magnitude: int = Field(2, ge=2, le=8, description="Decimation factor (2..8).")


class SpatialOptions(_Strict):
    enabled: bool = Field(True, description="Edge-preserving spatial smoothing of depth.")
    magnitude: int = Field(2, ge=1, le=5, description="Filter iterations (1..5).")
    smooth_alpha: float = Field(0.5, ge=0.25, le=1.0, description="Alpha of the exponential moving average "
                                                                  "(0.25..1; 1: no filtering).")
    smooth_delta: float = Field(20.0, ge=1.0, le=50.0, description="Step (disparity units) above which an edge "
                                                                   "is kept (1..50).")
    hole_fill: int = Field(0, ge=0, le=5, description="Spatial hole filling: 0 off, 1..4 radius 2/4/8/16 px, "
                                                      "5 unlimited.")


class TemporalOptions(_Strict):
    enabled: bool = Field(True, description="Temporal smoothing of depth over consecutive frames.")
    smooth_alpha: float = Field(0.4, ge=0.0, le=1.0, description="Alpha of the moving average (0..1).")
    smooth_delta: float = Field(20.0, ge=1.0, le=100.0, description="Step (disparity units) above which the "
                                                                    "history is reset (1..100).")
    persistence: int = Field(3, ge=0, le=8, description="librealsense persistency index: 0 off, 1 valid in 8/8, "
                                                        "2 in 2/3, 3 in 2/4, 4 in 2/8, 5 in 1/2, 6 in 1/5, "
                                                        "7 in 1/8, 8 indefinitely.")


class HoleFillingOptions(_Strict):
    # Off by default: filled holes are invented depth (a mesh box's openings would get depth).
    enabled: bool = Field(False, description="Fill depth holes from neighbouring pixels (invents depth).")
    mode: Literal["fill_from_left", "farthest_from_around", "nearest_from_around"] = Field(
        "farthest_from_around", description="Which neighbour fills a hole.")


class FilterOptions(_Strict):
    decimation: DecimationOptions = Field(default_factory=DecimationOptions, description="Decimation filter.")
    spatial: SpatialOptions = Field(default_factory=SpatialOptions, description="Spatial filter.")
    temporal: TemporalOptions = Field(default_factory=TemporalOptions, description="Temporal filter.")
    hole_filling: HoleFillingOptions = Field(default_factory=HoleFillingOptions, description="Hole filling filter.")


REMOVED_OPTIONS = {
    key: "removed in 0.3: the service's frame hub reopens a lost camera with its own backoff; remove it"
    for key in ("reconnect_initial_ms", "reconnect_max_ms")
}


class Options(_Strict):
    serial: str | None = Field(None, min_length=1, description="Serial number of the camera; none: the first "
                                                               "RealSense found.")
    width_px: int = Field(848, ge=160, le=1920,
                          description="Colour and depth width, pixels; width x height one of the D455's "
                                      "424x240, 480x270, 640x360, 640x480, 848x480, 1280x720. 848x480 is Intel's "
                                      "optimal depth mode for this camera's imagers; 1280x720 gives far and narrow "
                                      "faces a certain yaw more often still, for about 6 ms more alignment a frame "
                                      "(docs/commissioning.md, section 1).")
    height_px: int = Field(480, ge=120, le=1080, description="Colour and depth height, pixels (see `width_px`).")
    fps: int = Field(15, ge=1, le=90, description="Frames per second of both streams (D455: 5, 15, 30, 60, 90).")
    filters: FilterOptions = Field(default_factory=FilterOptions, description="Depth post-processing, applied "
                                                                              "before alignment.")
    lost_after_ms: int = Field(1500, ge=100, le=60000, description="No frame for this long: the camera counts as "
                                                                   "lost (the service then reopens it), ms.")
    imu: Literal["auto", "on", "off"] = Field(
        "auto", description="Read the accelerometer, whose gravity `calibrate` checks the floor against: auto: "
                            "when the camera has one (a D455 has, a D415/D435 has not); on: refuse a camera "
                            "without one; off: never.")

    @model_validator(mode="before")
    @classmethod
    def _removed_keys(cls, data: Any) -> Any:
        # A configuration written for 0.2 may still set these: say what became of them, not "extra input".
        if isinstance(data, dict):
            removed = sorted(REMOVED_OPTIONS.keys() & data.keys())
            if removed:
                raise ValueError("; ".join(f"{key}: {REMOVED_OPTIONS[key]}" for key in removed))
        return data

    @model_validator(mode="after")
    def _consistent(self) -> Options:
        if (self.width_px, self.height_px) not in D455_SIZES:
            raise ValueError(f"{self.width_px}x{self.height_px}: the D455 streams depth and colour at "
                             f"{', '.join(f'{w}x{h}' for w, h in D455_SIZES)}")
        return self


_HOLE_MODES = {"fill_from_left": 0, "farthest_from_around": 1, "nearest_from_around": 2}


def build_filter_chain(rs: Any, f: FilterOptions) -> list[tuple[str, Any]]:
    """The enabled librealsense processing blocks, in Intel's recommended order."""
    chain: list[tuple[str, Any]] = []
    if f.decimation.enabled:
        d = rs.decimation_filter()
        d.set_option(rs.option.filter_magnitude, f.decimation.magnitude)
        chain.append(("decimation", d))
    smooth = f.spatial.enabled or f.temporal.enabled
    if smooth:
        chain.append(("depth_to_disparity", rs.disparity_transform(True)))
    if f.spatial.enabled:
        s = rs.spatial_filter()
        s.set_option(rs.option.filter_magnitude, f.spatial.magnitude)
        s.set_option(rs.option.filter_smooth_alpha, f.spatial.smooth_alpha)
        s.set_option(rs.option.filter_smooth_delta, f.spatial.smooth_delta)
        s.set_option(rs.option.holes_fill, f.spatial.hole_fill)
        chain.append(("spatial", s))
    if f.temporal.enabled:
        t = rs.temporal_filter()
        t.set_option(rs.option.filter_smooth_alpha, f.temporal.smooth_alpha)
        t.set_option(rs.option.filter_smooth_delta, f.temporal.smooth_delta)
        t.set_option(rs.option.holes_fill, f.temporal.persistence)
        chain.append(("temporal", t))
    if smooth:
        chain.append(("disparity_to_depth", rs.disparity_transform(False)))
    if f.hole_filling.enabled:
        h = rs.hole_filling_filter()
        h.set_option(rs.option.holes_fill, _HOLE_MODES[f.hole_filling.mode])
        chain.append(("hole_filling", h))
    return chain


class RealSenseCamera(CameraSource):
    key: ClassVar[str] = "realsense"
    runs_in_child_process: ClassVar[bool] = True  # a native driver crash must not take the PLC link down
    Options: ClassVar[type[Options]] = Options

    def __init__(self, options: Options, pipeline_factory: Callable[[], Any] | None = None) -> None:
        super().__init__(options)
        # pipeline_factory: tests replace the USB camera; everything else stays librealsense.
        self._rs: Any = None
        self._pipeline_factory = pipeline_factory
        self._lock = threading.Lock()
        self._pipe: Any = None
        self._profile: Any = None
        self._align: Any = None
        self._filters: list[tuple[str, Any]] = []
        self._accel: AccelMean | None = None  # None: no accelerometer read (none there, or imu: off)
        self._open = False
        self._last_frame_s = 0.0
        self._lost = False
        self.device_info: dict[str, str] = {}

    # ------------------------------------------------------------------ lifecycle

    async def open(self) -> None:
        await asyncio.to_thread(self._open_blocking)

    def _open_blocking(self) -> None:
        self._rs = import_rs()
        with self._lock:
            try:
                self._start()
            except RuntimeError as exc:
                raise InitialisationError(f"camera {self.key}: {self._describe_start_error(exc)}") from exc
            self._open, self._lost = True, False
        o = self.options
        log.info("RealSense %s started: %dx%d @ %d fps, filters: %s, accelerometer: %s",
                 self.device_info.get("serial", "?"), o.width_px, o.height_px, o.fps,
                 ", ".join(n for n, _ in build_filter_chain(self._rs, o.filters)) or "none",
                 "read" if self._accel is not None else f"not read (imu: {o.imu})")

    def _describe_start_error(self, exc: RuntimeError) -> str:
        o = self.options
        wanted = f"serial {o.serial}" if o.serial else "any serial"
        text = str(exc)
        if "no device" in text.lower() or "couldn't resolve" in text.lower():
            return f"no RealSense device found ({wanted}, {o.width_px}x{o.height_px} @ {o.fps} fps): {text}"
        return f"cannot start the RealSense pipeline ({wanted}): {text}"

    def _config(self, accel_fps: int | None) -> Any:
        rs, o = self._rs, self.options
        cfg = rs.config()
        if o.serial:
            cfg.enable_device(o.serial)
        cfg.enable_stream(rs.stream.depth, o.width_px, o.height_px, rs.format.z16, o.fps)
        cfg.enable_stream(rs.stream.color, o.width_px, o.height_px, rs.format.rgb8, o.fps)
        if accel_fps is not None:
            cfg.enable_stream(rs.stream.accel, rs.format.motion_xyz32f, accel_fps)
        return cfg

    def _find_device(self) -> Any:
        # pipeline.start() with a serial that is not there waits ~15 s before failing; asking first is instant.
        devices = list(self._rs.context().query_devices())
        serials = [d.get_info(self._rs.camera_info.serial_number) for d in devices]
        if not serials:
            raise RuntimeError("No device connected")
        if self.options.serial is None:
            return devices[0]
        if self.options.serial not in serials:
            raise RuntimeError(f"No device with serial {self.options.serial} connected "
                               f"(connected: {', '.join(serials)})")
        return devices[serials.index(self.options.serial)]

    def _accel_fps(self, device: Any) -> int | None:
        return None if self.options.imu == "off" else slowest_accel_fps(self._rs, device)

    def _start(self) -> None:
        accel_fps = None if self._pipeline_factory else self._accel_fps(self._find_device())
        pipe = self._pipeline_factory() if self._pipeline_factory else self._rs.pipeline()
        try:
            profile = pipe.start(self._config(accel_fps))
        except RuntimeError as exc:
            if accel_fps is None or self.options.imu == "on":
                raise
            # auto: the accelerometer is for a check of calibrate's; it must not keep the camera down
            log.warning("RealSense accelerometer did not start (%s); streaming without it", exc)
            profile = pipe.start(self._config(None))
        # Processing blocks keep the last frames they saw; they live and die with their pipeline.
        self._filters = build_filter_chain(self._rs, self.options.filters)
        self._align = self._rs.align(self._rs.stream.color)
        # librealsense can abort in stop() when the profile start() returned is gone by then.
        self._pipe, self._profile = pipe, profile
        self._last_frame_s = time.monotonic()
        self.device_info = self._read_device_info(profile)
        self._accel = self._accel_reader(profile)

    def _read_device_info(self, profile: Any) -> dict[str, str]:
        try:
            dev = profile.get_device()
            return {"name": dev.get_info(self._rs.camera_info.name),
                    "serial": dev.get_info(self._rs.camera_info.serial_number),
                    "firmware": dev.get_info(self._rs.camera_info.firmware_version)}
        except (RuntimeError, AttributeError):
            return {}

    def _accel_reader(self, profile: Any) -> AccelMean | None:
        """The running mean of the started accel stream; InitialisationError when ``imu: on`` and there is none."""
        accel = None if self.options.imu == "off" else find_accel_stream(self._rs, profile)
        if accel is None:
            if self.options.imu == "on":
                self._stop()
                camera = self.device_info.get("name", "the camera")
                raise InitialisationError(f"camera {self.key}: imu is 'on' but {camera} "
                                          f"{self.device_info.get('serial', '')} streams no accelerometer "
                                          f"(a D455 has one; set imu: auto or off for a camera without)")
            return None
        rs = self._rs
        return AccelMean(accel_to_color_rotation(accel, profile.get_stream(rs.stream.depth),
                                                 profile.get_stream(rs.stream.color)))

    def _stop(self) -> None:
        # Blocks first: a held frame that outlives its device crashes librealsense.
        self._align, self._filters, self._accel = None, [], None
        pipe, self._pipe = self._pipe, None
        stop_and_bury(pipe, self._profile)
        self._profile = None

    async def close(self) -> None:
        if not self._open:
            return
        self._open = False
        await asyncio.to_thread(self._close_blocking)

    def _close_blocking(self) -> None:
        with self._lock:
            self._stop()

    @property
    def streaming(self) -> bool:
        return (self._open and self._pipe is not None
                and time.monotonic() - self._last_frame_s < self.options.lost_after_ms / 1000.0)

    # ------------------------------------------------------------------ frames

    def _grab(self, timeout_s: float) -> RGBDFrame:
        deadline = time.monotonic() + timeout_s
        with self._lock:
            if not self._open:
                raise OperationError(f"camera {self.key}: not open")
            if self._lost:
                raise OperationError(f"camera {self.key}: camera lost; close and reopen it")
            frames = self._wait_video_frames(deadline, timeout_s)
            arrived = time.monotonic()
            self._last_frame_s = arrived
            try:
                frame = frameset_to_rgbd(self._rs, frames, self._align, self._filters, timestamp_s=arrived)
            except RuntimeError as exc:
                raise OperationError(f"camera {self.key}: processing the frame failed: {exc}") from exc
            frame.gravity_mps2 = None if self._accel is None else self._accel.gravity_mps2()
        return frame

    def _wait_video_frames(self, deadline: float, timeout_s: float) -> Any:
        """The next frameset with depth and colour; accel samples on the way feed the running mean
        (a frameset of motion frames alone is taken and waited past)."""
        while True:
            remaining_ms = int((deadline - time.monotonic()) * 1000)
            if remaining_ms <= 0:
                raise OperationTimeout(f"camera {self.key}: no frame within {timeout_s * 1000:.0f} ms")
            try:
                frames = self._pipe.wait_for_frames(remaining_ms)
            except RuntimeError as exc:
                self._check_lost(exc)
                raise OperationTimeout(f"camera {self.key}: no frame within {timeout_s * 1000:.0f} ms: {exc}") from exc
            if self._accel is not None:
                add_accel_frames(self._rs, frames, self._accel)
            if frames.is_frameset() and frames.as_frameset().get_depth_frame():
                return frames

    def _check_lost(self, exc: Exception) -> None:
        now = time.monotonic()
        if now - self._last_frame_s < self.options.lost_after_ms / 1000.0:
            return  # a slow frame, not (yet) a lost camera
        self._stop()
        self._lost = True
        log.warning("RealSense camera lost (no frame for %.1f s: %s)", now - self._last_frame_s, exc)
        raise OperationError(f"camera {self.key}: camera lost (no frame for "
                             f"{now - self._last_frame_s:.1f} s): {exc}") from exc
