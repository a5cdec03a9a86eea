"""Corners the network cannot see, placed by the geometry the pose found.

A corner behind an occluder comes out of the network with low confidence and often centimetres
off (the heatmap has nothing to lock onto). The pose does not need it: the depth plane gives
yaw and depth, the visible side edge plus the catalogue width the lateral position. Projecting
the catalogue's face corners at that pose places the hidden corners where the known rectangle
puts them. That is trusted only when the same projection lands on the corners the network did
see confidently: otherwise the pose itself rests on something wrong and the network's guess stays.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from appliance.catalogue import CarrierType
from appliance.domain import Landmarks, Pose
from appliance.geometry import CameraIntrinsics, RigidTransform, project_landmarks


@dataclass(frozen=True, slots=True)
class Completion:
    landmarks: Landmarks   # the detector's corners with the unsure ones placed (``placed`` set)
    residual_px: float     # largest distance between projection and detector at the sure corners


def complete_landmarks(landmarks: Landmarks, pose: Pose | None, carrier: CarrierType, intrinsics: CameraIntrinsics,
                       vehicle_from_camera: RigidTransform, unsure_below: float,
                       max_residual_px: float) -> Completion | None:
    """The landmarks with each corner of confidence below ``unsure_below`` replaced by the face
    corner projected at ``pose``; None when no corner is unsure, when fewer than two are sure
    (nothing to check the projection against), or when the projection misses a sure corner by
    more than ``max_residual_px``. Confidences are kept as the detector gave them."""
    conf = np.asarray(landmarks.confidence, dtype=float)
    unsure = conf < unsure_below
    n_unsure = int(np.count_nonzero(unsure))
    if n_unsure == 0 or n_unsure > 2:
        return None
    if pose is None or not pose.is_finite():
        return None
    projected = project_landmarks(pose, carrier.face.width_mm, carrier.face.height_mm,
                                  vehicle_from_camera.inverse(), intrinsics)
    if not np.all(np.isfinite(projected)):
        return None
    points = np.asarray(landmarks.points, dtype=float)
    residual = float(np.max(np.linalg.norm(projected[~unsure] - points[~unsure], axis=1)))
    if not residual <= max_residual_px or not math.isfinite(residual):
        return None
    completed = np.where(unsure[:, None], projected, points)
    return Completion(Landmarks(completed, conf.copy(), tuple(bool(x) for x in unsure)), residual)
