"""The study's positioning, reimplemented as published, for side-by-side comparison (``--method paper``).

From the four landmarks, reference regions are placed on the carrier with the known
geometry and the depth in each is averaged; the averaged depths give the rotation angle
(their slope across the face) and the distance (their mean); the lateral offset is the
face centre's pixel displacement from the image centre times that depth. The study has
no validity signal: any pose it can compute is reported as found.

Unlike the study (camera frame), the result is expressed in the vehicle frame through
the camera mounting, so that it is scored against the same ground truth as ours.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from appliance.catalogue import CarrierType
from appliance.domain import Landmarks, Pose, RGBDFrame
from appliance.geometry import RigidTransform
from appliance.pose.face import face_model
from appliance.pose.regions import region_depths
from appliance.pose.settings import PoseSettings


@dataclass(frozen=True, slots=True)
class PaperResult:
    pose: Pose | None
    detail: str
    regions_used: int


class PaperPositioner:
    def __init__(self, settings: PoseSettings | None = None) -> None:
        self.settings = settings or PoseSettings()

    def estimate(self, frame: RGBDFrame, landmarks: Landmarks, carrier: CarrierType,
                 vehicle_from_camera: RigidTransform) -> PaperResult:
        s = self.settings
        pts = np.asarray(landmarks.points, dtype=float)
        if not np.all(np.isfinite(pts)):
            return PaperResult(None, "landmarks are not finite", 0)
        fm = face_model(carrier)
        rd = region_depths(frame, pts, fm, s.reference_region_shrink_mm, s.min_valid_depth_mm, s.max_valid_depth_mm)
        ok = np.isfinite(rd.depth_mm)
        if ok.sum() < 2:
            return PaperResult(None, "fewer than two reference regions with depth", int(ok.sum()))
        intr = frame.intrinsics
        c = rd.centres_px[ok]
        z = rd.depth_mm[ok]
        cam_pts = np.stack([(c[:, 0] - intr.cx) / intr.fx * z, (c[:, 1] - intr.cy) / intr.fy * z, z], axis=1)
        veh = vehicle_from_camera.apply(cam_pts)
        # Rotation angle from the depth differences across the face (least-squares slope).
        if np.ptp(veh[:, 1]) < 1.0:
            return PaperResult(None, "reference regions do not span the face", int(ok.sum()))
        b = np.polyfit(veh[:, 1], veh[:, 0], 1)[0]
        yaw = -math.degrees(math.atan(b))
        # Distance: the averaged depth; offset: face centre pixel displacement times that depth.
        dist = float(z.mean())
        uc, vc = pts.mean(axis=0)
        centre_cam = np.array([(uc - intr.cx) / intr.fx * dist, (vc - intr.cy) / intr.fy * dist, dist])
        centre = vehicle_from_camera.apply(centre_cam)
        return PaperResult(Pose(float(centre[0]), float(centre[1]), yaw), "", int(ok.sum()))
