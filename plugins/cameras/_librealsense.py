"""librealsense helpers shared by the live and the playback camera: frameset -> RGBDFrame."""

from __future__ import annotations

import logging
import threading
import time
from collections import deque
from typing import Any

import cv2
import numpy as np

from appliance.domain import RGBDFrame
from appliance.errors import OperationError, PluginUnavailable
from appliance.geometry import CameraIntrinsics

log = logging.getLogger(__name__)


def import_rs() -> Any:
    try:
        import pyrealsense2 as rs
    except ImportError as exc:  # pragma: no cover - a runtime dependency
        raise PluginUnavailable("RealSense cameras need the Python package 'pyrealsense2' "
                                "(pip install pyrealsense2; it needs libusb-1.0)") from exc
    return rs


_GRAVE: deque[tuple[float, tuple[Any, ...]]] = deque()
_GRAVE_LOCK = threading.Lock()
_GRAVE_S = 1.0


def bury(*objects: Any) -> None:
    """Keep stopped librealsense objects (pipeline, config, profile) alive for a second.

    Destroying a playback pipeline right after ``stop()`` races with its winding-down
    threads in pyrealsense2 2.59 ("pure virtual method called" or SIGSEGV, measured about
    once in 200 start/stop cycles; none in 600 cycles with 50 ms between stop and release).
    """
    now = time.monotonic()
    with _GRAVE_LOCK:
        _GRAVE.append((now, objects))
        while _GRAVE and now - _GRAVE[0][0] > _GRAVE_S:
            _GRAVE.popleft()


def stop_and_bury(pipe: Any, *keep_alive: Any) -> None:
    """Stop a pipeline (errors logged, not raised) and keep it and the objects that must
    outlive it (profile, config, player) alive for a while (see ``bury``). Callers drop their
    processing blocks first: a held frame that outlives its device crashes librealsense."""
    if pipe is not None:
        try:
            pipe.stop()
        except RuntimeError as exc:
            log.debug("stopping a RealSense pipeline: %s", exc)
    bury(pipe, *keep_alive)


def depth_scale_mm(units_m: float) -> float:
    """librealsense depth units (metres, stored as float32) -> mm, rounded to float32 precision
    so that 0.001 m comes back as exactly 1.0 mm."""
    return float(f"{float(units_m) * 1000.0:.7g}")


def is_aligned(rs: Any, depth_profile: Any, color_profile: Any) -> bool:
    """Depth already in the colour camera: same intrinsics and an identity extrinsic."""
    di = depth_profile.as_video_stream_profile().get_intrinsics()
    ci = color_profile.as_video_stream_profile().get_intrinsics()
    same = (di.width, di.height) == (ci.width, ci.height) and all(
        abs(a - b) <= 1e-4 for a, b in ((di.fx, ci.fx), (di.fy, ci.fy), (di.ppx, ci.ppx), (di.ppy, ci.ppy)))
    if not same:
        return False
    try:
        ex = depth_profile.get_extrinsics_to(color_profile)
    except RuntimeError:
        return False
    return (np.allclose(np.asarray(ex.rotation), np.eye(3).reshape(9), atol=1e-6)
            and np.allclose(np.asarray(ex.translation), 0.0, atol=1e-6))


def _color_rgb(rs: Any, frame: Any) -> np.ndarray:
    fmt = frame.get_profile().format()
    data = np.asanyarray(frame.get_data())
    if fmt == rs.format.rgb8:
        return data.copy()
    if fmt == rs.format.bgr8:
        return np.ascontiguousarray(data[..., ::-1])
    if fmt == rs.format.rgba8:
        return np.ascontiguousarray(data[..., :3])
    if fmt == rs.format.bgra8:
        return np.ascontiguousarray(data[..., 2::-1])
    if fmt == rs.format.yuyv:
        return cv2.cvtColor(data.reshape(frame.get_height(), frame.get_width(), 2), cv2.COLOR_YUV2RGB_YUYV)
    raise OperationError(f"colour stream format {fmt} not supported (rgb8, bgr8, rgba8, bgra8, yuyv)")


def frameset_to_rgbd(rs: Any, frameset: Any, align: Any | None, filters: list[tuple[str, Any]] = (),
                     timestamp_s: float | None = None) -> RGBDFrame:
    """Filter depth, align it to colour when ``align`` is given, copy both out of librealsense."""
    fs = frameset
    for _, f in filters:
        fs = f.process(fs).as_frameset()
    if align is not None:
        fs = align.process(fs)
    depth = fs.get_depth_frame()
    color = fs.get_color_frame()
    if not depth or not color:
        missing = "depth" if not depth else "colour"
        raise OperationError(f"frameset without a {missing} frame")
    rgb = _color_rgb(rs, color)
    d = np.array(np.asanyarray(depth.get_data()), dtype=np.uint16, copy=True)
    intr = CameraIntrinsics.from_realsense(color.get_profile().as_video_stream_profile().get_intrinsics())
    if d.shape != rgb.shape[:2]:
        raise OperationError(f"depth {d.shape[1]}x{d.shape[0]} is not aligned to colour "
                             f"{rgb.shape[1]}x{rgb.shape[0]}")
    return RGBDFrame(rgb, d, intr, depth_scale_mm(depth.get_units()),
                     time.monotonic() if timestamp_s is None else timestamp_s, int(depth.get_frame_number()))
