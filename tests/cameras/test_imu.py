"""The accelerometer -> gravity conversion (plugins/cameras/_imu.py) on hand-made numbers: the
extrinsics' layout (checked against librealsense's own transform), the sign, the running mean."""

import math

import numpy as np
import pyrealsense2 as rs
import pytest

from appliance.geometry import STANDARD_GRAVITY_MPS2, CameraMounting, gravity_in_camera
from plugins.cameras._imu import (AccelMean, accel_to_color_rotation, extrinsic_rotation,
                                  gravity_from_specific_force)


def rs_extrinsics(R: np.ndarray) -> rs.extrinsics:
    e = rs.extrinsics()
    e.rotation = [float(v) for v in np.asarray(R).T.reshape(9)]  # librealsense stores it column-major
    e.translation = [0.01, -0.02, 0.03]
    return e


def rot_y(deg: float) -> np.ndarray:
    c, s = math.cos(math.radians(deg)), math.sin(math.radians(deg))
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def test_extrinsic_rotation_turns_a_vector_as_librealsense_does():
    e = rs_extrinsics(rot_y(20.0) @ np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]]))
    R = extrinsic_rotation(e)
    p = [0.3, -0.5, 2.0]
    expected = np.array(rs.rs2_transform_point_to_point(e, p)) - np.array(e.translation)
    assert R @ p == pytest.approx(expected, abs=1e-6)


def test_a_level_camera_reading_the_floors_push_up_gives_gravity_down_the_image():
    # librealsense: a D455 at rest reads y = -9.81 (the specific force points up, +y is down)
    g = gravity_from_specific_force(np.array([0.0, -STANDARD_GRAVITY_MPS2, 0.0]), np.eye(3))
    assert g == pytest.approx([0.0, STANDARD_GRAVITY_MPS2, 0.0])
    assert g == pytest.approx(gravity_in_camera(CameraMounting(z_mm=500.0).vehicle_from_camera()))


def test_a_tilted_camera_with_a_turned_imu_gives_its_mountings_gravity():
    mounting = CameraMounting(z_mm=1100.0, pitch_deg=25.0, roll_deg=-3.0)
    truth = gravity_in_camera(mounting.vehicle_from_camera())
    color_from_accel = rot_y(1.5)  # the IMU's axes turned 1.5 deg against the colour camera's
    reading_in_accel_axes = color_from_accel.T @ (-truth)
    g = gravity_from_specific_force(reading_in_accel_axes,
                                    extrinsic_rotation(rs_extrinsics(color_from_accel)))
    assert g == pytest.approx(truth, abs=1e-6)  # rs.extrinsics holds float32
    unturned = gravity_from_specific_force(reading_in_accel_axes, np.eye(3))
    # left out, the turn shows (less than 1.5 deg: gravity lies mostly along the turn's y axis)
    assert 0.5 < math.degrees(math.acos(np.dot(unturned, truth) / STANDARD_GRAVITY_MPS2 ** 2)) < 1.5


class Profile:
    def __init__(self, to_color=None):
        self.to_color = to_color

    def get_extrinsics_to(self, other):
        if self.to_color is None:
            raise RuntimeError("Requested extrinsics are not available!")
        return self.to_color


def test_without_accel_extrinsics_the_depth_to_colour_rotation_applies():
    color = Profile()
    assert accel_to_color_rotation(Profile(rs_extrinsics(rot_y(2.0))), Profile(rs_extrinsics(rot_y(0.5))),
                                   color) == pytest.approx(rot_y(2.0))
    assert accel_to_color_rotation(Profile(None), Profile(rs_extrinsics(rot_y(0.5))),
                                   color) == pytest.approx(rot_y(0.5))


def test_running_mean_keeps_the_newest_window_and_counts_a_sample_once():
    mean = AccelMean(np.eye(3), window_ms=100.0)
    assert mean.gravity_mps2() is None
    mean.add(0.0, (0.0, -9.0, 0.0))
    mean.add(0.0, (0.0, -9.0, 0.0))  # the same frame attached to two framesets
    mean.add(50.0, (0.0, -10.0, 0.0))
    assert mean.samples_seen == 2 and mean.gravity_mps2() == pytest.approx([0.0, 9.5, 0.0])
    mean.add(160.0, (0.0, -9.8, 1.0))  # 0 and 50 ms are older than 100 ms now
    assert mean.gravity_mps2() == pytest.approx([0.0, 9.8, -1.0])
    mean.add(170.0, (math.nan, 0.0, 0.0))  # a broken sample is left out
    assert mean.gravity_mps2() == pytest.approx([0.0, 9.8, -1.0])
    mean.add(10.0, (0.0, -9.6, 0.0))  # the clock went back (a recording looped): start again
    assert mean.gravity_mps2() == pytest.approx([0.0, 9.6, 0.0])
    mean.clear()
    assert mean.gravity_mps2() is None


def test_a_broken_rotation_is_refused():
    class Bad:
        rotation = [1.0, 0.0, 0.0]
    with pytest.raises(ValueError, match="9 finite numbers"):
        extrinsic_rotation(Bad())
