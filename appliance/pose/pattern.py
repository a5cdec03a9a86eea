"""Does the catalogue's face pattern stand where the pose says? Depth at the reference regions.

The plane fit and the edges look at the face the landmarks outline. When one edge is hidden,
the pose puts the other side of the face where the catalogue width says, and the landmark
quadrilateral (whose hidden corners are guesses) no longer tells whether the solid parts are
really there: a narrower carrier of another type (a mesh box's base under a pallet request)
fits a plane and one edge just as well. Each reference region (blocks, feet, walls: solid by
the catalogue) is sampled at a small lattice of face points, placed by the pose, and the depth
there is compared with where the face should be: in front is something hiding it, behind is
a hole where the catalogue has wood or steel. A band just above the top edge is sampled the
same way: a face that goes on upward there belongs to a taller carrier (or carries a flush
load), which matters when one side edge is hidden and the width cannot tell.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from appliance.domain import Pose, RGBDFrame
from appliance.geometry import RigidTransform, model_to_camera
from appliance.pose.face import FaceModel

# lattice per region: across (y) x up (z), inside the inner 80 % of the region
_NY, _NZ, _INSET = 5, 3, 0.1
# band above the top edge: across the middle 80 % of the width, this far above the top (mm)
_NY_BAND, _NZ_BAND, _BAND_MM = 9, 2, (15.0, 40.0)


@dataclass(frozen=True, slots=True)
class RegionSupport:
    name: str
    seen: int      # lattice points with depth that are not hidden by something nearer
    behind: int    # of those, depth farther than the face: no solid part there
    hidden: int    # depth nearer than the face: something in front

    @property
    def behind_share(self) -> float:
        return self.behind / self.seen if self.seen else 0.0

    @property
    def on_face_share(self) -> float:
        return (self.seen - self.behind) / self.seen if self.seen else 0.0


@lru_cache(maxsize=64)
def _lattice(fm: FaceModel) -> np.ndarray:
    """(R * NY * NZ, 3) model points (x = 0, y, z) of every reference region's lattice, region by region."""
    r = fm.regions
    fy = _INSET + (1 - 2 * _INSET) * (np.arange(_NY) + 0.5) / _NY
    fz = _INSET + (1 - 2 * _INSET) * (np.arange(_NZ) + 0.5) / _NZ
    y = r[:, 0, None] + (r[:, 1] - r[:, 0])[:, None] * fy[None, :]          # (R, NY)
    z = r[:, 2, None] + (r[:, 3] - r[:, 2])[:, None] * fz[None, :]          # (R, NZ)
    yy = np.repeat(y[:, None, :], _NZ, axis=1).reshape(len(r), -1)
    zz = np.repeat(z[:, :, None], _NY, axis=2).reshape(len(r), -1)
    return np.stack([np.zeros_like(yy), yy, zz], axis=-1).reshape(-1, 3)


@lru_cache(maxsize=64)
def _top_band(fm: FaceModel) -> np.ndarray:
    """(NY_BAND * NZ_BAND, 3) model points of a band just above the face's top edge, across its middle."""
    y = fm.width_mm * 0.4 * np.linspace(-1.0, 1.0, _NY_BAND)
    z = fm.height_mm + np.linspace(_BAND_MM[0], _BAND_MM[1], _NZ_BAND)
    yy, zz = np.meshgrid(y, z)
    return np.stack([np.zeros(yy.size), yy.ravel(), zz.ravel()], axis=-1)


def _depth_against(frame: RGBDFrame, model_pts: np.ndarray, pose: Pose, camera_from_vehicle: RigidTransform,
                   on_face_mm: float, min_depth_mm: float, max_depth_mm: float
                   ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per model point: has depth, depth behind the face point, depth in front of it (bool arrays)."""
    m2c = model_to_camera(pose, camera_from_vehicle)
    pts = model_pts @ m2c.R.T + m2c.t
    z = pts[:, 2]
    k = frame.intrinsics
    h, w = frame.depth.shape
    zs = np.maximum(z, 1.0)  # behind the camera: projected anywhere, dropped by z > 0 below
    u = np.rint(k.fx * pts[:, 0] / zs + k.cx)
    v = np.rint(k.fy * pts[:, 1] / zs + k.cy)
    inside = (z > 0) & (u >= 0) & (u < w) & (v >= 0) & (v < h)
    d = np.zeros_like(z)
    d[inside] = frame.depth[v[inside].astype(np.int64), u[inside].astype(np.int64)] * frame.depth_scale_mm
    has = inside & (d >= min_depth_mm) & (d <= max_depth_mm)
    diff = d - z
    return has, has & (diff > on_face_mm), has & (diff < -on_face_mm)


def region_support(frame: RGBDFrame, fm: FaceModel, pose: Pose, camera_from_vehicle: RigidTransform,
                   on_face_mm: float, min_depth_mm: float, max_depth_mm: float) -> list[RegionSupport]:
    """Per reference region: how many of its lattice points the depth puts on, behind or in front
    of the face at ``pose`` (``on_face_mm``: the plane fit's inlier distance)."""
    has, behind, hidden = _depth_against(frame, _lattice(fm), pose, camera_from_vehicle, on_face_mm,
                                         min_depth_mm, max_depth_mm)
    n_regions = len(fm.region_names)
    n_hidden = hidden.reshape(n_regions, -1).sum(axis=1).tolist()
    n_behind = behind.reshape(n_regions, -1).sum(axis=1).tolist()
    n_has = has.reshape(n_regions, -1).sum(axis=1).tolist()
    return [RegionSupport(name, n_has[i] - n_hidden[i], n_behind[i], n_hidden[i])
            for i, name in enumerate(fm.region_names)]


def above_top(frame: RGBDFrame, fm: FaceModel, pose: Pose, camera_from_vehicle: RigidTransform,
              on_face_mm: float, min_depth_mm: float, max_depth_mm: float) -> RegionSupport:
    """The band just above the face's top edge: ``seen - behind`` of its points lie on the face
    plane, i.e. something solid continues the face upward there (a taller carrier's front, a
    flush load or a stacked carrier)."""
    has, behind, hidden = _depth_against(frame, _top_band(fm), pose, camera_from_vehicle, on_face_mm,
                                         min_depth_mm, max_depth_mm)
    n_hidden = int(hidden.sum())
    return RegionSupport("above the top edge", int(has.sum()) - n_hidden, int(behind.sum()), n_hidden)
