"""Pose from the four landmarks alone: perspective-n-point with the floor constraint.

The carrier stands on the floor, so only depth, offset and yaw are free. Gauss-Newton on
those three minimises the reprojection error of the four model corners. It uses no depth
pixel at all, which makes it an independent cross-check of the depth-based estimate
(a wrong landmark set, or depth of something else, shows up as disagreement).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from appliance.domain import Pose
from appliance.geometry import CameraIntrinsics, RigidTransform


@dataclass(frozen=True, slots=True)
class PnPResult:
    pose: Pose
    sigma: Pose          # one-sigma from the reprojection covariance
    rms_px: float        # reprojection RMS of the four corners


def _project(params: np.ndarray, model: np.ndarray, intr: CameraIntrinsics, cam_from_vehicle: RigidTransform) -> np.ndarray:
    """Corner pixels (K, 4, 2) for K parameter sets (X, Y, psi) at once."""
    P = np.atleast_2d(params)
    c, s = np.cos(P[:, 2:3]), np.sin(P[:, 2:3])
    pv = np.empty((P.shape[0], model.shape[0], 3))
    pv[..., 0] = c * model[:, 0] - s * model[:, 1] + P[:, 0:1]
    pv[..., 1] = s * model[:, 0] + c * model[:, 1] + P[:, 1:2]
    pv[..., 2] = model[:, 2]
    pc = pv @ cam_from_vehicle.R.T + cam_from_vehicle.t
    z = np.maximum(pc[..., 2], 1.0)
    uv = np.empty(pc.shape[:-1] + (2,))
    uv[..., 0] = intr.fx * pc[..., 0] / z + intr.cx
    uv[..., 1] = intr.fy * pc[..., 1] / z + intr.cy
    return uv


def solve_floor_pnp(
    landmarks_px: np.ndarray, model_corners: np.ndarray, intr: CameraIntrinsics,
    vehicle_from_camera: RigidTransform, initial: Pose, sigma_px: float, iterations: int = 8,
) -> PnPResult | None:
    """Least-squares (depth, offset, yaw) of a floor-standing face from its corner pixels."""
    cam_from_vehicle = vehicle_from_camera.inverse()
    p = np.array([initial.depth_mm, initial.offset_mm, math.radians(initial.yaw_deg)], dtype=float)
    target = np.asarray(landmarks_px, dtype=float).reshape(8)
    steps = np.diag([0.5, 0.5, 1e-4])
    offsets = np.concatenate([np.zeros((1, 3)), steps, -steps])
    J = np.zeros((8, 3))
    for _ in range(iterations):
        proj = _project(p + offsets, model_corners, intr, cam_from_vehicle).reshape(7, 8)
        r = proj[0] - target
        J = ((proj[1:4] - proj[4:7]) / (2 * np.diag(steps))[:, None]).T
        try:
            delta = np.linalg.solve(J.T @ J, -(J.T @ r))
        except np.linalg.LinAlgError:
            return None
        delta[2] = float(np.clip(delta[2], -0.3, 0.3))
        p = p + delta
        if abs(delta[0]) < 0.2 and abs(delta[1]) < 0.2 and abs(delta[2]) < 5e-5:
            break
    r = _project(p, model_corners, intr, cam_from_vehicle).reshape(8) - target
    if not np.all(np.isfinite(r)) or p[0] <= 0:
        return None
    rms = float(math.sqrt((r * r).mean()))
    try:
        cov = np.linalg.inv(J.T @ J) * max(sigma_px, rms * math.sqrt(8.0 / 5.0)) ** 2
    except np.linalg.LinAlgError:
        return None
    sd = np.sqrt(np.maximum(np.diag(cov), 0.0))
    psi = math.degrees(math.atan2(math.sin(p[2]), math.cos(p[2])))
    return PnPResult(Pose(float(p[0]), float(p[1]), psi), Pose(float(sd[0]), float(sd[1]), math.degrees(sd[2])), rms)
