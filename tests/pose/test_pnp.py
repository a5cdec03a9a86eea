"""The floor-constrained PnP cross-check: recovers the pose of exact corners, its uncertainty
follows the assumed landmark noise and the geometry, degenerate input gives no answer."""

from __future__ import annotations

import numpy as np
import pytest

from appliance.domain import Pose
from appliance.geometry import CameraIntrinsics, CameraMounting, face_landmarks_model, project_landmarks
from appliance.pose.pnp import solve_floor_pnp

D455 = CameraIntrinsics(1280, 720, 640.0, 641.0, 639.3, 361.2)
MOUNT = CameraMounting(x_mm=120.0, y_mm=-30.0, z_mm=420.0, roll_deg=0.4, pitch_deg=6.0, yaw_deg=-1.5)
WIDTH, HEIGHT = 1200.0, 144.0


def _corners(pose: Pose) -> np.ndarray:
    return project_landmarks(pose, WIDTH, HEIGHT, MOUNT.camera_from_vehicle(), D455)


@pytest.mark.parametrize("true", [Pose(1500.0, 0.0, 0.0), Pose(2600.0, -180.0, 8.5), Pose(900.0, 120.0, -9.5)])
def test_exact_corners_give_the_pose_from_a_start_off_by_the_envelope(true):
    start = Pose(true.depth_mm - 200.0, true.offset_mm + 200.0, true.yaw_deg + 10.0)
    res = solve_floor_pnp(_corners(true), face_landmarks_model(WIDTH, HEIGHT), D455,
                          MOUNT.vehicle_from_camera(), start, sigma_px=1.0)
    assert res is not None
    assert res.pose.depth_mm == pytest.approx(true.depth_mm, abs=0.01)
    assert res.pose.offset_mm == pytest.approx(true.offset_mm, abs=0.01)
    assert res.pose.yaw_deg == pytest.approx(true.yaw_deg, abs=1e-4)
    assert res.rms_px < 1e-3


def test_uncertainty_scales_with_landmark_noise_and_grows_with_distance():
    model = face_landmarks_model(WIDTH, HEIGHT)
    T = MOUNT.vehicle_from_camera()
    near = solve_floor_pnp(_corners(Pose(1200.0, 0.0, 0.0)), model, D455, T, Pose(1200.0, 0.0, 0.0), 1.0)
    near2 = solve_floor_pnp(_corners(Pose(1200.0, 0.0, 0.0)), model, D455, T, Pose(1200.0, 0.0, 0.0), 2.0)
    far = solve_floor_pnp(_corners(Pose(3000.0, 0.0, 0.0)), model, D455, T, Pose(3000.0, 0.0, 0.0), 1.0)
    assert near2.sigma.depth_mm == pytest.approx(2 * near.sigma.depth_mm, rel=1e-9)
    assert near2.sigma.yaw_deg == pytest.approx(2 * near.sigma.yaw_deg, rel=1e-9)
    assert far.sigma.depth_mm > 4 * near.sigma.depth_mm     # depth from apparent size: ~ z^2
    assert far.sigma.offset_mm > near.sigma.offset_mm


def test_uncertainty_matches_the_scatter_of_noisy_solutions():
    true = Pose(2000.0, 50.0, 3.0)
    model, T = face_landmarks_model(WIDTH, HEIGHT), MOUNT.vehicle_from_camera()
    rng = np.random.default_rng(7)
    sols, sigmas = [], []
    for _ in range(300):
        noisy = _corners(true) + rng.normal(0.0, 0.5, (4, 2))
        res = solve_floor_pnp(noisy, model, D455, T, true, sigma_px=0.5)
        sols.append([res.pose.depth_mm, res.pose.offset_mm, res.pose.yaw_deg])
        sigmas.append([res.sigma.depth_mm, res.sigma.offset_mm, res.sigma.yaw_deg])
    scatter = np.std(np.array(sols), axis=0)
    predicted = np.median(np.array(sigmas), axis=0)
    np.testing.assert_allclose(scatter, predicted, rtol=0.2)


def test_corners_collapsed_to_one_pixel_give_none():
    same_point = np.tile([[640.0, 360.0]], (4, 1))
    assert solve_floor_pnp(same_point, face_landmarks_model(WIDTH, HEIGHT), D455, MOUNT.vehicle_from_camera(),
                           Pose(1500.0, 0.0, 0.0), 1.0) is None


def test_a_corner_weighted_as_unsure_barely_moves_the_pose_and_widens_its_uncertainty():
    # a hidden corner guessed 25 px off: as a sure corner it pulls the pose off, as an unsure one
    # (its own, larger noise) the other three carry the pose and the uncertainty says so
    true = Pose(1800.0, 40.0, 2.0)
    model, T = face_landmarks_model(WIDTH, HEIGHT), MOUNT.vehicle_from_camera()
    px = _corners(true)
    px[2] += np.array([25.0, -10.0])
    sure = solve_floor_pnp(px, model, D455, T, true, 2.0)
    unsure = solve_floor_pnp(px, model, D455, T, true, 2.0, corner_sigma_px=[2.0, 2.0, 20.0, 2.0])
    assert abs(sure.pose.yaw_deg - true.yaw_deg) > 1.0
    assert abs(unsure.pose.yaw_deg - true.yaw_deg) < 0.3 * abs(sure.pose.yaw_deg - true.yaw_deg)
    exact = solve_floor_pnp(_corners(true), model, D455, T, true, 2.0)
    weighted = solve_floor_pnp(_corners(true), model, D455, T, true, 2.0, corner_sigma_px=[2.0, 2.0, 20.0, 2.0])
    assert weighted.sigma.yaw_deg > exact.sigma.yaw_deg
    # every corner at sigma_px is the unweighted solution
    same = solve_floor_pnp(px, model, D455, T, true, 2.0, corner_sigma_px=[2.0] * 4)
    assert same.pose == sure.pose and same.sigma == sure.sigma
