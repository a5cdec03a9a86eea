"""Landmark error in image pixels and in centimetres on the face plane, grouped and summarised."""

from __future__ import annotations

import math
from collections import defaultdict
from dataclasses import dataclass, field

import numpy as np

from appliance.domain import Pose
from appliance.geometry import CameraIntrinsics, RigidTransform

DEPTH_BUCKETS_MM = (1000.0, 1500.0, 2000.0, 2500.0, 3000.0)
# perturbation classes: the largest share of the envelope (±200 mm, ±200 mm, ±10°) used by a request
PERTURBATION_CLASSES = ((0.25, "≤ ±5 cm / ±2.5°"), (0.5, "≤ ±10 cm / ±5°"), (1.0, "≤ ±20 cm / ±10°"))
OUTSIDE_CLASS = "outside the envelope"
ENVELOPE = (200.0, 200.0, 10.0)
VISIBLE_SHARE = 0.9  # a target with at least this BOP visib_fract counts as in full view


def face_plane_points(uv: np.ndarray, intr: CameraIntrinsics, model_to_camera: RigidTransform) -> np.ndarray:
    """Where the viewing rays through pixels ``uv`` (N, 2) meet the true face plane, camera mm (N, 3)."""
    n = model_to_camera.R[:, 0]           # model x axis: the face plane's normal
    rays = intr.ray(np.asarray(uv, dtype=float))
    denom = rays @ n
    lam = (n @ model_to_camera.t) / np.where(np.abs(denom) < 1e-9, 1e-9, denom)
    return rays * lam[:, None]


def landmark_errors(uv_pred: np.ndarray, intr: CameraIntrinsics, model_to_camera: RigidTransform,
                    corners_model: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per landmark: error in pixels and in mm on the face plane."""
    true_cam = model_to_camera.apply(corners_model)
    true_uv = intr.project(true_cam)
    px = np.linalg.norm(np.asarray(uv_pred, dtype=float) - true_uv, axis=1)
    mm = np.linalg.norm(face_plane_points(uv_pred, intr, model_to_camera) - true_cam, axis=1)
    return px, mm


def depth_bucket(depth_mm: float) -> str:
    lo = 0.0
    for hi in DEPTH_BUCKETS_MM:
        if depth_mm < hi:
            return f"{lo / 1000:.1f}–{hi / 1000:.1f} m"
        lo = hi
    return f"≥ {lo / 1000:.1f} m"


def perturbation_share(true: Pose, expected: Pose) -> float:
    d = true.minus(expected)
    return max(abs(d.depth_mm) / ENVELOPE[0], abs(d.offset_mm) / ENVELOPE[1], abs(d.yaw_deg) / ENVELOPE[2])


def perturbation_class(true: Pose, expected: Pose) -> str:
    share = perturbation_share(true, expected)
    for limit, name in PERTURBATION_CLASSES:
        if share <= limit + 1e-9:
            return name
    return OUTSIDE_CLASS


def visibility_bucket(visible_fraction: float | None) -> str | None:
    """BOP ``visib_fract`` of the target in three buckets (None when the dataset has none)."""
    if visible_fraction is None:
        return None
    if visible_fraction >= VISIBLE_SHARE:
        return "≥ 90 % visible"
    return "70–90 % visible" if visible_fraction >= 0.7 else "< 70 % visible"


def perturbation_order(groups) -> list[str]:
    """The perturbation groups present, smallest class first."""
    names = [f"perturbation {n}" for _, n in PERTURBATION_CLASSES] + [f"perturbation {OUTSIDE_CLASS}"]
    return [n for n in names if n in groups]


def visibility_order(groups) -> list[str]:
    names = [f"visibility {n}" for n in ("≥ 90 % visible", "70–90 % visible", "< 70 % visible")]
    return [n for n in names if n in groups]


def summary(values: np.ndarray) -> dict[str, float]:
    v = np.asarray(values, dtype=float)
    if v.size == 0:
        return {"n": 0, "mean": math.nan, "median": math.nan, "p95": math.nan}
    return {"n": int(v.size), "mean": float(v.mean()), "median": float(np.median(v)),
            "p95": float(np.percentile(v, 95))}


@dataclass
class ErrorTable:
    """Landmark errors collected per group (type, depth bucket, perturbation class)."""

    px: dict[str, list[float]] = field(default_factory=lambda: defaultdict(list))
    mm: dict[str, list[float]] = field(default_factory=lambda: defaultdict(list))

    def add(self, groups: list[str], px: np.ndarray, mm: np.ndarray) -> None:
        for g in ["all", *groups]:
            self.px[g].extend(float(x) for x in px)
            self.mm[g].extend(float(x) for x in mm)

    def stats(self, group: str) -> dict[str, dict[str, float]]:
        return {"px": summary(np.array(self.px.get(group, []))),
                "cm": summary(np.array(self.mm.get(group, [])) / 10.0)}

    def within(self, group: str, limit_mm: float) -> float:
        v = np.array(self.mm.get(group, []))
        return float(np.mean(v <= limit_mm)) if v.size else math.nan

    def groups(self) -> list[str]:
        return list(self.px)
