"""The D455's accelerometer -> ``RGBDFrame.gravity_mps2``: shared by the live and the playback camera.

What librealsense gives (its D435i/D455 IMU page, "Sensor origin and coordinate system"):
- each accel sample is already rotated into the depth sensor's axes (x right, y down, z forward,
  OpenCV's pinhole convention, which is ours too); the accel -> colour extrinsic carries what is
  left (the depth -> colour rotation, well under a degree on a D455);
- the accelerometer measures the specific force: at rest it reads the floor's push, +9.81 m/s^2
  *up* (a level camera reads y = -9.81).

``gravity_mps2`` is gravity itself, pointing *down* (a level camera: y = +9.81), as
``appliance.geometry.gravity_in_camera`` gives it for the synthetic and playback cameras, so it is
the negated specific force, rotated into the colour camera our frames are aligned to.
"""

from __future__ import annotations

import threading
from collections import deque
from typing import Any

import numpy as np

# Running mean over this much of the newest accel samples: long enough to average the BMI055's
# noise (at 63 Hz about 30 samples), short enough that a re-mounted camera shows within a second.
ACCEL_WINDOW_MS = 500.0
_MAX_SAMPLES = 512  # bound at 250 Hz too, whatever the timestamps say


def extrinsic_rotation(extrinsics: Any) -> np.ndarray:
    """librealsense ``rs.extrinsics.rotation`` (9 floats, column-major) -> 3x3 ``R`` with ``to = R @ from``."""
    values = np.asarray(list(extrinsics.rotation), dtype=float)
    if values.shape != (9,) or not np.all(np.isfinite(values)):
        raise ValueError(f"an extrinsic rotation needs 9 finite numbers, got {list(extrinsics.rotation)}")
    return values.reshape(3, 3).T


def accel_to_color_rotation(accel_profile: Any, depth_profile: Any, color_profile: Any) -> np.ndarray:
    """Rotation of accel samples into the colour camera, from the device's extrinsics.

    A recording may hold no accel extrinsics (pyrealsense2 2.59's .db3 writer and reader keep
    them for video streams only: "Requested extrinsics are not available" for accel to any
    stream, measured on a recording we wrote); the samples are then in the depth sensor's axes
    (see the module docstring) and depth -> colour is the rotation that remains.
    """
    try:
        return extrinsic_rotation(accel_profile.get_extrinsics_to(color_profile))
    except RuntimeError:
        return extrinsic_rotation(depth_profile.get_extrinsics_to(color_profile))


def gravity_from_specific_force(accel_mps2: np.ndarray, accel_to_color: np.ndarray) -> np.ndarray:
    """Gravity (pointing down) in the colour camera from the accelerometer's mean reading (pointing up)."""
    return -(np.asarray(accel_to_color, dtype=float) @ np.asarray(accel_mps2, dtype=float))


class AccelMean:
    """Running mean of the newest accel samples (``ACCEL_WINDOW_MS`` of their own timestamps).

    Fed from librealsense's threads or the grabbing thread; a sample seen twice (the same accel
    frame attached to two framesets) counts once.
    """

    def __init__(self, accel_to_color: np.ndarray, window_ms: float = ACCEL_WINDOW_MS) -> None:
        self.accel_to_color = np.asarray(accel_to_color, dtype=float)
        self.window_ms = window_ms
        self._samples: deque[tuple[float, np.ndarray]] = deque(maxlen=_MAX_SAMPLES)
        self._lock = threading.Lock()
        self.samples_seen = 0

    def add(self, timestamp_ms: float, accel_mps2: Any) -> None:
        xyz = np.asarray(accel_mps2, dtype=float).reshape(3)
        if not np.all(np.isfinite(xyz)):
            return  # a broken sample must not poison the mean
        with self._lock:
            if self._samples and timestamp_ms == self._samples[-1][0]:
                return
            if self._samples and timestamp_ms < self._samples[-1][0]:
                self._samples.clear()  # the clock went back: a recording started again
            self._samples.append((timestamp_ms, xyz))
            self.samples_seen += 1
            while timestamp_ms - self._samples[0][0] > self.window_ms:
                self._samples.popleft()

    def clear(self) -> None:
        with self._lock:
            self._samples.clear()

    def mean_specific_force(self) -> np.ndarray | None:
        with self._lock:
            if not self._samples:
                return None
            return np.mean([xyz for _, xyz in self._samples], axis=0)

    def gravity_mps2(self) -> np.ndarray | None:
        """Gravity in the colour camera (m/s^2, down), or None before the first sample."""
        force = self.mean_specific_force()
        return None if force is None else gravity_from_specific_force(force, self.accel_to_color)


def add_accel_frames(rs: Any, frames: Any, mean: AccelMean) -> None:
    """Feed every accel frame of a frameset (or a single motion frame) into ``mean``."""
    members = frames.as_frameset() if frames.is_frameset() else [frames]
    for f in members:
        if f.get_profile().stream_type() != rs.stream.accel:
            continue
        d = f.as_motion_frame().get_motion_data()
        mean.add(f.get_timestamp(), (d.x, d.y, d.z))


def slowest_accel_fps(rs: Any, device: Any) -> int | None:
    """The slowest accel rate a device offers (D455: 63 of 63/250 Hz; the mean needs no more), or None
    for a device without an accelerometer."""
    rates = [p.fps() for sensor in device.query_sensors() for p in sensor.get_stream_profiles()
             if p.stream_type() == rs.stream.accel and p.format() == rs.format.motion_xyz32f]
    return min(rates) if rates else None


def find_accel_stream(rs: Any, profile: Any) -> Any | None:
    """The accel stream a started pipeline delivers, or None."""
    for s in profile.get_streams():
        if s.stream_type() == rs.stream.accel:
            return s
    return None
