"""Pose from the four landmarks alone: perspective-n-point with the floor constraint.

The carrier stands on the floor, so only depth, offset and yaw are free. Gauss-Newton on
those three (analytic Jacobian) minimises the reprojection error of the four model corners. It uses no depth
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
    rms_px: float        # reprojection RMS of the four corners (each weighted relative to sigma_px)


def _normal_equations(X: float, Y: float, psi: float, model: list[list[float]], intr: CameraIntrinsics,
                      A: list[list[float]], b: list[float], target: list[list[float]], weights: list[float]
                      ) -> tuple[list[list[float]], list[float], float]:
    """J^T W J (3x3), J^T W r (3) and the weighted sum of squared residuals of the corners'
    reprojection at (X, Y, psi), with the analytic Jacobian (a corner behind the camera counts as
    1 mm in front). Plain floats, unrolled: four corners are far too few for numpy's per-call overhead."""
    c, s = math.cos(psi), math.sin(psi)
    fx, fy, cx, cy = intr.fx, intr.fy, intr.cx, intr.cy
    (a00, a01, a02), (a10, a11, a12), (a20, a21, a22) = A
    b0, b1, b2 = b
    h00 = h01 = h02 = h11 = h12 = h22 = g0 = g1 = g2 = sse = 0.0
    for (mx, my, mz), (tu, tv), w in zip(model, target, weights):
        # vehicle-frame corner (X and Y shift it, psi turns it about z) and its derivative in psi
        px, py = c * mx - s * my + X, s * mx + c * my + Y
        qx, qy = -s * mx - c * my, c * mx - s * my
        x = a00 * px + a01 * py + a02 * mz + b0
        y = a10 * px + a11 * py + a12 * mz + b1
        z = a20 * px + a21 * py + a22 * mz + b2
        z = max(z, 1.0)
        xz, yz = x / z, y / z
        ru, rv = fx * xz + cx - tu, fy * yz + cy - tv
        sse += w * (ru * ru + rv * rv)
        # d(camera point)/d(X, Y, psi) are A's first two columns and A (qx, qy, 0); chain rule to (u, v)
        zpsi = a20 * qx + a21 * qy
        ku, kv = fx / z, fy / z
        u0, u1, u2 = ku * (a00 - xz * a20), ku * (a01 - xz * a21), ku * (a00 * qx + a01 * qy - xz * zpsi)
        v0, v1, v2 = kv * (a10 - yz * a20), kv * (a11 - yz * a21), kv * (a10 * qx + a11 * qy - yz * zpsi)
        h00 += w * (u0 * u0 + v0 * v0)
        h01 += w * (u0 * u1 + v0 * v1)
        h02 += w * (u0 * u2 + v0 * v2)
        h11 += w * (u1 * u1 + v1 * v1)
        h12 += w * (u1 * u2 + v1 * v2)
        h22 += w * (u2 * u2 + v2 * v2)
        g0 += w * (u0 * ru + v0 * rv)
        g1 += w * (u1 * ru + v1 * rv)
        g2 += w * (u2 * ru + v2 * rv)
    return [[h00, h01, h02], [h01, h11, h12], [h02, h12, h22]], [g0, g1, g2], sse


def solve_floor_pnp(
    landmarks_px: np.ndarray, model_corners: np.ndarray, intr: CameraIntrinsics,
    vehicle_from_camera: RigidTransform, initial: Pose, sigma_px: float, iterations: int = 8,
    corner_sigma_px: list[float] | None = None,
) -> PnPResult | None:
    """Least-squares (depth, offset, yaw) of a floor-standing face from its corner pixels.

    ``corner_sigma_px``: each corner's own noise (default ``sigma_px`` for all); a corner the
    detector is unsure of is centimetres off, and weighting it as a sure one would make the
    cross-check disagree with a right depth-based pose. The uncertainty follows the weights."""
    sig = [sigma_px] * 4 if corner_sigma_px is None else [max(float(x), 1e-6) for x in corner_sigma_px]
    weights = [(sigma_px / x) ** 2 for x in sig]  # relative to sigma_px: all 1 when every corner is sure
    cam_from_vehicle = vehicle_from_camera.inverse()
    A, b = cam_from_vehicle.R.tolist(), cam_from_vehicle.t.tolist()
    model = np.asarray(model_corners, dtype=float).tolist()
    target = np.asarray(landmarks_px, dtype=float).reshape(4, 2).tolist()
    X, Y, psi = float(initial.depth_mm), float(initial.offset_mm), math.radians(initial.yaw_deg)
    for _ in range(iterations):
        JtJ, Jtr, _ = _normal_equations(X, Y, psi, model, intr, A, b, target, weights)
        inv = _inverse3(JtJ)
        if inv is None:
            return None
        dx, dy, dpsi = (-sum(inv[k][m] * Jtr[m] for m in range(3)) for k in range(3))
        dpsi = min(max(dpsi, -0.3), 0.3)
        X, Y, psi = X + dx, Y + dy, psi + dpsi
        if abs(dx) < 0.2 and abs(dy) < 0.2 and abs(dpsi) < 5e-5:
            break
    # A corner behind the camera still gives a (useless) answer: it then disagrees with the
    # depth-based pose and validity refuses; None would skip that check.
    JtJ, _, sse = _normal_equations(X, Y, psi, model, intr, A, b, target, weights)
    if not (math.isfinite(sse) and X > 0):
        return None
    rms = math.sqrt(sse / 8.0)
    inv = _inverse3(JtJ)
    if inv is None:
        return None
    scale = max(sigma_px, rms * math.sqrt(8.0 / 5.0))
    sd = [scale * math.sqrt(max(inv[k][k], 0.0)) for k in range(3)]
    yaw = math.degrees(math.atan2(math.sin(psi), math.cos(psi)))
    return PnPResult(Pose(X, Y, yaw), Pose(sd[0], sd[1], math.degrees(sd[2])), rms)


def _inverse3(M: list[list[float]]) -> list[list[float]] | None:
    """Inverse of a 3x3 matrix by its adjugate; None when it is singular."""
    (a, b, c), (d, e, f), (g, h, i) = M
    co = [[e * i - f * h, c * h - b * i, b * f - c * e],
          [f * g - d * i, a * i - c * g, c * d - a * f],
          [d * h - e * g, b * g - a * h, a * e - b * d]]
    det = a * co[0][0] + b * co[1][0] + c * co[2][0]
    if not math.isfinite(det) or abs(det) < 1e-300:
        return None
    return [[x / det for x in row] for row in co]
