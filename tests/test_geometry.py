"""Camera model and transforms: round trips, frame conventions and sign conventions of the spec."""

from __future__ import annotations

import math

import numpy as np
import pyrealsense2 as rs
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from appliance.domain import Pose
from appliance.geometry import (CameraIntrinsics, CameraMounting, RigidTransform, carrier_to_vehicle,
                                face_landmarks_model, model_to_camera, pose_error_within_tolerance,
                                pose_from_carrier_to_vehicle, pose_from_model_to_camera, project_landmarks)

FAST = settings(max_examples=60, deadline=None)
D455 = CameraIntrinsics(1280, 720, 640.0, 641.0, 639.3, 361.2)

positions = st.floats(-3000, 3000)
angles = st.floats(-179.0, 179.0)
pitches = st.floats(-85.0, 85.0)  # away from the +-90 deg singularity of the angle extraction


def mounting_strategy():
    return st.builds(CameraMounting, positions, positions, st.floats(0, 3000), angles, pitches, angles)


def assert_angle_close(a: float, b: float, tol: float = 1e-6) -> None:
    assert abs(math.remainder(a - b, 360.0)) < tol, (a, b)


@FAST
@given(st.floats(-2000, 2000), st.floats(-2000, 2000), st.floats(100, 8000))
def test_project_then_back_project_gives_the_point(x, y, z):
    point = np.array([x, y, z])
    uv = D455.project(point)
    np.testing.assert_allclose(D455.back_project(uv, z), point, atol=1e-6)
    ray = D455.ray(uv)
    np.testing.assert_allclose(ray * z, point, atol=1e-6)


def test_projection_is_vectorised_and_matches_K():
    pts = np.array([[100.0, -50.0, 1000.0], [0.0, 0.0, 500.0], [-300.0, 200.0, 2500.0]])
    uvw = pts @ D455.K().T
    np.testing.assert_allclose(D455.project(pts), uvw[:, :2] / uvw[:, 2:], atol=1e-9)
    np.testing.assert_allclose(D455.project(np.array([0.0, 0.0, 1.0])), [D455.cx, D455.cy])


def test_point_cloud_matches_back_project():
    intr = CameraIntrinsics(8, 6, 5.0, 6.0, 3.5, 2.5)
    depth = np.arange(48, dtype=np.float32).reshape(6, 8) * 10 + 100
    cloud = intr.point_cloud(depth)
    v, u = np.mgrid[0:6, 0:8]
    expected = intr.back_project(np.stack([u, v], axis=-1).astype(float), depth)
    np.testing.assert_allclose(cloud, expected, rtol=1e-5)


@FAST
@given(mounting_strategy())
def test_mounting_to_transform_and_back(m):
    T = m.vehicle_from_camera()
    np.testing.assert_allclose(T.R @ T.R.T, np.eye(3), atol=1e-12)
    assert np.linalg.det(T.R) == pytest.approx(1.0)
    back = CameraMounting.from_vehicle_from_camera(T)
    np.testing.assert_allclose([back.x_mm, back.y_mm, back.z_mm], [m.x_mm, m.y_mm, m.z_mm], atol=1e-9)
    for a, b in ((back.roll_deg, m.roll_deg), (back.pitch_deg, m.pitch_deg), (back.yaw_deg, m.yaw_deg)):
        assert_angle_close(a, b, 1e-6)
    # and the inverse transform really is the inverse
    both = m.camera_from_vehicle().compose(T)
    np.testing.assert_allclose(both.R, np.eye(3), atol=1e-12)
    np.testing.assert_allclose(both.t, 0, atol=1e-9)


@FAST
@given(st.builds(Pose, st.floats(300, 5000), st.floats(-1500, 1500), st.floats(-179.9, 180.0)),
       mounting_strategy())
def test_pose_to_model_to_camera_and_back(pose, m):
    cam_from_vehicle = m.camera_from_vehicle()
    m2c = model_to_camera(pose, cam_from_vehicle)
    back = pose_from_model_to_camera(m2c, cam_from_vehicle)
    assert back.depth_mm == pytest.approx(pose.depth_mm, abs=1e-6)
    assert back.offset_mm == pytest.approx(pose.offset_mm, abs=1e-6)
    assert_angle_close(back.yaw_deg, pose.yaw_deg, 1e-6)
    assert -180.0 < back.yaw_deg <= 180.0
    # through the BOP lists as the dataset files hold them
    R9, t3 = m2c.to_bop()
    assert len(R9) == 9 and len(t3) == 3
    again = RigidTransform.from_bop(R9, t3)
    np.testing.assert_allclose(again.R, m2c.R)
    np.testing.assert_allclose(again.t, m2c.t)


def test_carrier_to_vehicle_places_the_model_origin():
    T = carrier_to_vehicle(Pose(2000.0, 150.0, 0.0))
    np.testing.assert_allclose(T.apply(np.zeros(3)), [2000.0, 150.0, 0.0])
    np.testing.assert_allclose(T.apply([100.0, 0, 0]), [2100.0, 150.0, 0.0])  # model x points away
    assert pose_from_carrier_to_vehicle(T) == Pose(2000.0, 150.0, 0.0)


# --- conventions --------------------------------------------------------------------------------

def level_camera_at(height_mm: float) -> RigidTransform:
    return CameraMounting(z_mm=height_mm).camera_from_vehicle()


def test_landmark_order_for_a_level_camera_and_a_square_carrier():
    side = 600.0
    cam = level_camera_at(side / 2)  # optical axis through the middle of the face
    intr = CameraIntrinsics(640, 480, 400.0, 400.0, 319.5, 239.5)
    tl, tr, br, bl = project_landmarks(Pose(2000.0, 0.0, 0.0), side, side, cam, intr)
    assert tl[0] < intr.cx < tr[0] and bl[0] < intr.cx < br[0]   # left corners left of the centre
    assert tl[1] < intr.cy < bl[1] and tr[1] < intr.cy < br[1]   # top corners above it
    np.testing.assert_allclose([tl[0], tl[1]], [bl[0], tr[1]])    # a square face is a square image
    size = 400.0 * side / 2000.0
    np.testing.assert_allclose(tr - tl, [size, 0], atol=1e-9)
    np.testing.assert_allclose(bl - tl, [0, size], atol=1e-9)
    np.testing.assert_allclose((tl + br) / 2, [intr.cx, intr.cy], atol=1e-9)
    np.testing.assert_array_equal(face_landmarks_model(side, side)[:, 1], [side / 2, -side / 2, -side / 2, side / 2])


def test_carrier_to_the_left_has_positive_offset_and_appears_left():
    cam = level_camera_at(72.0)
    intr = CameraIntrinsics(640, 480, 400.0, 400.0, 319.5, 239.5)
    left = project_landmarks(Pose(2000.0, 300.0, 0.0), 800, 144, cam, intr)
    right = project_landmarks(Pose(2000.0, -300.0, 0.0), 800, 144, cam, intr)
    assert left[:, 0].mean() < intr.cx < right[:, 0].mean()


def test_positive_yaw_turns_the_face_counter_clockwise_seen_from_above():
    # Counter-clockwise seen from above turns the carrier's x axis (into the carrier) towards +y
    # (left), so the left end of the front face (TL, BL) comes nearer and the right end goes
    # farther. (The brief said "left side farther"; the spec's definition gives nearer; see also
    # tests/test_conventions.py.)
    cam = level_camera_at(72.0)
    intr = CameraIntrinsics(640, 480, 400.0, 400.0, 319.5, 239.5)
    pose = Pose(2000.0, 0.0, 10.0)
    corners_cam = model_to_camera(pose, cam).apply(face_landmarks_model(800, 144))
    z_tl, z_tr, z_br, z_bl = corners_cam[:, 2]
    assert z_tl < 2000.0 < z_tr and z_bl < 2000.0 < z_br
    np.testing.assert_allclose(z_tr - z_tl, 800 * math.sin(math.radians(10)), atol=1e-9)
    # nearer means taller in the image: the left edge spans more rows than the right edge
    tl, tr, br, bl = intr.project(corners_cam)
    assert (bl[1] - tl[1]) > (br[1] - tr[1])
    # the carrier's x axis turned to the left
    x_axis = carrier_to_vehicle(pose).R[:, 0]
    assert x_axis[1] > 0


def test_mounting_angle_signs():
    intr = CameraIntrinsics(640, 480, 400.0, 400.0, 319.5, 239.5)
    ahead = np.array([3000.0, 0.0, 1000.0])  # a point straight ahead at camera height
    def pixel(m: CameraMounting) -> np.ndarray:
        return intr.project(m.camera_from_vehicle().apply(ahead))
    np.testing.assert_allclose(pixel(CameraMounting(z_mm=1000)), [intr.cx, intr.cy], atol=1e-9)
    assert pixel(CameraMounting(z_mm=1000, pitch_deg=10))[1] < intr.cy    # looks down: the point rises
    assert pixel(CameraMounting(z_mm=1000, yaw_deg=10))[0] > intr.cx      # looks left: the point moves right
    # positive roll: the camera turns clockwise seen from behind, so the image content turns
    # counter-clockwise: a point to the right of the axis moves up in the image
    right = np.array([3000.0, -500.0, 1000.0])
    uv = intr.project(CameraMounting(z_mm=1000, roll_deg=10).camera_from_vehicle().apply(right))
    assert uv[0] > intr.cx and uv[1] < intr.cy


def test_vehicle_from_camera_of_a_level_camera_maps_the_axes():
    T = CameraMounting(x_mm=500, z_mm=400).vehicle_from_camera()
    np.testing.assert_allclose(T.R @ [0, 0, 1], [1, 0, 0], atol=1e-12)   # optical axis = forward
    np.testing.assert_allclose(T.R @ [1, 0, 0], [0, -1, 0], atol=1e-12)  # image right = vehicle right (-y)
    np.testing.assert_allclose(T.R @ [0, 1, 0], [0, 0, -1], atol=1e-12)  # image down = down
    np.testing.assert_allclose(T.apply(np.zeros(3)), [500, 0, 400])


# --- intrinsics ---------------------------------------------------------------------------------

def test_intrinsics_from_cam_K():
    K = [615.5, 0.0, 322.25, 0.0, 616.0, 238.75, 0.0, 0.0, 1.0]
    intr = CameraIntrinsics.from_cam_K(K, 640, 480)
    assert intr == CameraIntrinsics(640, 480, 615.5, 616.0, 322.25, 238.75)
    assert intr.cam_K() == K
    np.testing.assert_array_equal(intr.K(), np.array(K).reshape(3, 3))


def test_intrinsics_from_a_realsense_intrinsics_object():
    ri = rs.intrinsics()
    ri.width, ri.height = 848, 480
    ri.fx, ri.fy, ri.ppx, ri.ppy = 421.5, 421.25, 424.75, 239.5
    ri.model = rs.distortion.brown_conrady
    ri.coeffs = [0.0, 0.0, 0.0, 0.0, 0.0]
    intr = CameraIntrinsics.from_realsense(ri)
    assert intr == CameraIntrinsics(848, 480, 421.5, 421.25, 424.75, 239.5)
    # librealsense's own projection agrees with ours
    point = [120.0, -80.0, 1500.0]
    np.testing.assert_allclose(intr.project(np.array(point)), rs.rs2_project_point_to_pixel(ri, point), atol=1e-3)
    back = rs.rs2_deproject_pixel_to_point(ri, [100.0, 50.0], 1200.0)
    np.testing.assert_allclose(intr.back_project(np.array([100.0, 50.0]), 1200.0), back, atol=1e-3)


def test_scaled_keeps_the_field_of_view():
    intr = CameraIntrinsics(1280, 720, 640.0, 640.0, 639.5, 359.5)
    half = intr.scaled(640, 360)
    assert (half.width, half.height, half.fx, half.fy) == (640, 360, 320.0, 320.0)
    assert (half.cx, half.cy) == (319.5, 179.5)  # the image centre stays the centre (pixel centres at integers)
    back = half.scaled(1280, 720)
    assert back == intr
    # the same 3-D point lands on the same spot of the image, in scaled pixel units
    point = np.array([300.0, -200.0, 2000.0])
    u_full, v_full = intr.project(point)
    u_half, v_half = half.project(point)
    assert u_half == pytest.approx((u_full + 0.5) / 2 - 0.5)
    assert v_half == pytest.approx((v_full + 0.5) / 2 - 0.5)


def test_tolerance_is_relative_to_true_depth():
    assert pose_error_within_tolerance(Pose(20.0, -20.0, 1.0), 2000.0) == (True, True, True)
    assert pose_error_within_tolerance(Pose(20.1, 0.0, 0.0), 2000.0) == (False, True, True)
    assert pose_error_within_tolerance(Pose(0.0, 20.1, -1.01), 2000.0) == (True, False, False)
    assert pose_error_within_tolerance(Pose(30.0, 0.0, 0.0), 2000.0, depth_pct=1.5) == (True, True, True)


def test_rigid_transform_identity_and_inverse():
    T = RigidTransform(CameraMounting(roll_deg=5, pitch_deg=12, yaw_deg=-30).vehicle_from_camera().R,
                       np.array([1.0, 2.0, 3.0]))
    pts = np.array([[10.0, 20.0, 30.0], [-5.0, 0.0, 100.0]])
    np.testing.assert_allclose(T.inverse().apply(T.apply(pts)), pts, atol=1e-9)
    np.testing.assert_allclose(RigidTransform.identity().apply(pts), pts)
