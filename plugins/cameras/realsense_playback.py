"""Camera ``realsense-playback``: a ``.db3`` recording through the real librealsense pipeline.

The playback device always runs with ``set_real_time(False)`` (librealsense
then drops nothing) and this plugin paces frames by their recorded
timestamps when ``real_time`` is on. librealsense's own real-time mode paces
by capture time, which in a recording written from a software device is the
moment the writer pushed the frame (a whole approach in a few milliseconds),
and it dropped the first frames of such files in our tests.

A recording with an accel stream (a D455's, or one ``write_approach_recording`` wrote) gives
each frame the gravity its accelerometer read, through the live camera's code
(plugins/cameras/_imu.py); one without gives none.
"""

from __future__ import annotations

import asyncio
import logging
import threading
import time
from pathlib import Path
from typing import Any, ClassVar

from pydantic import BaseModel, ConfigDict, Field, ValidationInfo, field_validator

from appliance.camera import CameraSource, SourceEnded
from appliance.config import ConfigPath, from_configuration
from appliance.domain import RGBDFrame
from appliance.errors import ApplianceError, InitialisationError, OperationError, OperationTimeout
from appliance.recording import (FrameGroundTruth, RecordingGroundTruth, ground_truth_path,
                                 read_recording_ground_truth)
from plugins.cameras._common import Pacer
from plugins.cameras._imu import AccelMean, accel_to_color_rotation, add_accel_frames, find_accel_stream
from plugins.cameras._librealsense import bury, frameset_to_rgbd, import_rs, is_aligned, stop_and_bury
from plugins.cameras.realsense import FilterOptions, build_filter_chain

log = logging.getLogger(__name__)

# Real time: the next frame is read and converted this long before it is due, not right after the
# last delivery, when the service is processing that frame (a live camera converts on arrival too).
_READ_LEAD_S = 0.004
_POLL_MS = 5  # slice of a blocking wait, so the end of the recording is noticed soon


class Options(BaseModel):
    model_config = ConfigDict(frozen=True, extra="forbid", allow_inf_nan=False)

    path: ConfigPath = Field(description="The .db3 recording to play (pyrealsense2 2.59 reads ROS2 .db3 bags).")
    real_time: bool = Field(True, description="Deliver frames at their recorded spacing; false: as fast as "
                                              "they can be read.")
    loop: bool = Field(True, description="Start again at the first frame when the recording ends.")
    ground_truth: bool = Field(True, description="Read <name>.gt.jsonl beside the recording when it exists.")
    filters: FilterOptions = Field(
        default_factory=lambda: FilterOptions(spatial={"enabled": False}, temporal={"enabled": False}),
        description="Depth post-processing before alignment; none of it by default. Given, it is the live "
                    "camera's `filters` with the live camera's defaults: copy that section to replay a raw "
                    "`record` file as the service sees the camera.")
    mounting_from_ground_truth: bool = Field(
        True, description="Set each frame's vehicle_from_camera from the ground truth (else the configured "
                          "camera mounting applies).")

    @field_validator("path")
    @classmethod
    def _recording_exists(cls, path: Path, info: ValidationInfo) -> Path:
        if not from_configuration(info):
            return path  # built in code: open() says what is wrong
        if path.suffix != ".db3":
            raise ValueError(f"{path}: not a .db3 recording (pyrealsense2 2.59 plays ROS2 .db3 bags)")
        if not path.is_file():
            raise ValueError(f"{path}: {'not a file' if path.exists() else 'recording not found'}")
        return path


class RealSensePlaybackCamera(CameraSource):
    key: ClassVar[str] = "realsense-playback"
    validate_by_opening: ClassVar[bool] = True
    runs_in_child_process: ClassVar[bool] = True  # librealsense crashes on some corrupt files
    Options: ClassVar[type[Options]] = Options

    def __init__(self, options: Options) -> None:
        super().__init__(options)
        self._rs: Any = None
        self._lock = threading.Lock()
        self._pipe: Any = None
        self._config: Any = None
        self._profile: Any = None
        self._player: Any = None
        self._align: Any = None
        self._filters: list[tuple[str, Any]] = []
        self._accel: AccelMean | None = None  # None: the recording has no accel stream
        self._pacer = Pacer()
        self._pending: RGBDFrame | None = None
        self._pending_interval_s = 0.0
        self._last_ts_ms: float | None = None
        self._period_s = 1 / 15
        self._ended = False
        self._open = False
        self.aligned_in_file = True
        self.recording_gt: RecordingGroundTruth | None = None
        self.loops = 0
        self.frames_read = 0
        # Looping: the recording's last frame number, learnt at the end of the first pass. After
        # delivering it the next pass starts at once instead of after the player has run dry at the
        # end of the file, so later loops cost no more than one frame period.
        self._last_frame_number: int | None = None
        self._max_frame_number = -1
        self._loop_next = False
        self.ran_dry = 0  # passes that ended with the player at the end of the file (looping: the first only)

    # ------------------------------------------------------------------ lifecycle

    async def open(self) -> None:
        await asyncio.to_thread(self._open_blocking)

    def _open_blocking(self) -> None:
        path = self.options.path
        if path.suffix != ".db3":
            raise InitialisationError(f"camera {self.key}: {path}: not a .db3 recording "
                                      f"(pyrealsense2 2.59 plays ROS2 .db3 bags)")
        if not path.is_file():
            raise InitialisationError(f"camera {self.key}: {path}: recording not found")
        gt_file = ground_truth_path(path)
        if self.options.ground_truth and gt_file.exists():
            try:
                self.recording_gt = read_recording_ground_truth(gt_file)
            except ApplianceError as exc:
                raise InitialisationError(f"camera {self.key}: {exc}") from exc
        self._rs = import_rs()
        with self._lock:
            try:
                self._start_pipeline()
            except RuntimeError as exc:
                raise InitialisationError(f"camera {self.key}: {path}: librealsense cannot play it: {exc}") from exc
            self._open = True
        log.info("playing %s (%s, %s, aligned in file: %s, accelerometer: %s, ground truth: %s)", path,
                 "real time" if self.options.real_time else "as fast as possible",
                 "looping" if self.options.loop else "once", self.aligned_in_file,
                 "yes" if self._accel is not None else "none",
                 "none" if self.recording_gt is None else f"{len(self.recording_gt)} frames")

    def _start_pipeline(self) -> None:
        rs = self._rs
        pipe = rs.pipeline()
        cfg = rs.config()
        cfg.enable_device_from_file(str(self.options.path), repeat_playback=False)
        # Non-real-time must be set before start, or the player already runs
        # (and drops) by the time start() returns: set it on the resolved device,
        # which start() reuses.
        cfg.resolve(rs.pipeline_wrapper(pipe)).get_device().as_playback().set_real_time(False)
        profile = pipe.start(cfg)
        player = profile.get_device().as_playback()
        if player.is_real_time():  # start() made its own device after all: switch it now
            player.set_real_time(False)
        try:
            depth = profile.get_stream(rs.stream.depth)
            color = profile.get_stream(rs.stream.color)
        except RuntimeError as exc:
            pipe.stop()
            bury(pipe, profile, cfg)
            raise RuntimeError(f"the recording needs a depth and a colour stream ({exc})") from exc
        self.aligned_in_file = is_aligned(rs, depth, color)
        accel = find_accel_stream(rs, profile)
        self._accel = None if accel is None else AccelMean(accel_to_color_rotation(accel, depth, color))
        # Processing blocks keep the last frames they saw; they live and die with their pipeline.
        self._align = None if self.aligned_in_file else rs.align(rs.stream.color)
        self._filters = build_filter_chain(rs, self.options.filters)
        self._period_s = 1.0 / max(1, color.fps())
        # librealsense aborts in stop() ("pure virtual method called") when the profile that
        # start() returned is gone by then (measured: within 2 of 150 start/stop cycles): keep
        # the config, the profile and the player until the pipeline has stopped.
        self._pipe, self._config, self._profile, self._ended = pipe, cfg, profile, False
        self._player = player

    def _stop_pipeline(self) -> None:
        # Blocks first: a held frame that outlives its playback device crashes librealsense.
        self._align, self._filters = None, []
        pipe, self._pipe = self._pipe, None
        stop_and_bury(pipe, self._player, self._profile, self._config)
        self._player = self._profile = self._config = None

    async def close(self) -> None:
        if not self._open:
            return
        self._open = False
        # Waits for a _grab in flight (bounded by its timeout) before releasing librealsense.
        await asyncio.to_thread(self._close_blocking)

    def _close_blocking(self) -> None:
        with self._lock:
            self._stop_pipeline()
            self._pending = None

    @property
    def streaming(self) -> bool:
        return self._open and not self._ended

    # ------------------------------------------------------------------ frames

    def ground_truth_for(self, frame_number: int) -> FrameGroundTruth | None:
        """Ground truth of a delivered frame (None without a .gt.jsonl or for an unknown frame)."""
        return None if self.recording_gt is None else self.recording_gt.for_frame(frame_number)

    def _grab(self, timeout_s: float) -> RGBDFrame:
        deadline = time.monotonic() + timeout_s
        with self._lock:
            if not self._open:
                raise OperationError(f"camera {self.key}: not open")
            if self._pending is None:
                if self._loop_next:
                    self._loop_next = False
                    self._restart_loop()
                if self.options.real_time:
                    self._pacer.sleep_until_near_due(self._pending_interval_s, _READ_LEAD_S, deadline)
                    if time.monotonic() >= deadline:
                        raise OperationTimeout(f"camera {self.key}: next frame not due within "
                                               f"{timeout_s * 1000:.0f} ms")
                self._pending = self._read(deadline)
            if self.options.real_time and not self._pacer.wait(self._pending_interval_s, deadline):
                raise OperationTimeout(f"camera {self.key}: next frame not due within {timeout_s * 1000:.0f} ms")
            frame, self._pending = self._pending, None
            self._loop_next = self.options.loop and self._last_frame_number is not None \
                and frame.frame_number >= self._last_frame_number
        frame.timestamp_s = time.monotonic()
        return frame

    def _restart_loop(self) -> None:
        self._stop_pipeline()
        try:
            self._start_pipeline()
        except RuntimeError as exc:
            self._ended = True
            raise OperationError(f"camera {self.key}: {self.options.path}: restarting the loop failed: "
                                 f"{exc}") from exc
        self.loops += 1
        self._last_ts_ms = None

    def _read(self, deadline: float) -> RGBDFrame:
        while True:
            if self._pipe is None:
                raise SourceEnded(f"camera {self.key}: {self.options.path}: recording ended after "
                                  f"{self.frames_read} frames (loop is off)")
            remaining_ms = int((deadline - time.monotonic()) * 1000)
            if remaining_ms <= 0:
                raise OperationTimeout(f"camera {self.key}: no frame from the recording in time")
            ok, fs = self._pipe.try_wait_for_frames(min(_POLL_MS, remaining_ms))
            if ok:
                return self._convert(fs)
            if self._player.current_status() != self._rs.playback_status.stopped:
                continue
            ok, fs = self._pipe.try_wait_for_frames(_POLL_MS)  # drain what the pipeline still holds
            if ok:
                return self._convert(fs)
            self.ran_dry += 1
            if self._max_frame_number >= 0 and self._last_frame_number is None:
                self._last_frame_number = self._max_frame_number
            if not self.options.loop:
                self._stop_pipeline()
                self._ended = True
                continue
            self._restart_loop()

    def _convert(self, fs: Any) -> RGBDFrame:
        if self._accel is not None:
            add_accel_frames(self._rs, fs, self._accel)
        frame = frameset_to_rgbd(self._rs, fs, self._align, self._filters)
        frame.gravity_mps2 = None if self._accel is None else self._accel.gravity_mps2()
        ts_ms = fs.get_timestamp()
        if self._last_ts_ms is None or ts_ms <= self._last_ts_ms:
            self._pending_interval_s = self._period_s  # first frame, or a loop started again
        else:
            self._pending_interval_s = (ts_ms - self._last_ts_ms) / 1000.0
        self._last_ts_ms = ts_ms
        self.frames_read += 1
        self._max_frame_number = max(self._max_frame_number, frame.frame_number)
        gt = self.ground_truth_for(frame.frame_number)
        if gt is not None and self.options.mounting_from_ground_truth:
            frame.vehicle_from_camera = gt.vehicle_from_camera
        return frame
