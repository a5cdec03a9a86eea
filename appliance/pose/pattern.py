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
load), which matters when one side edge is hidden and the width cannot tell. The fork pockets
are the converse: depth on the face plane inside a pocket is solid material where the type has
an opening (a Euro pallet's middle block inside the pocket of a wider industrial pallet placed
by its one visible edge). A pocket point is judged only where the carrier leaves its ray open
well behind the face: near and from above, the ray through a pocket's lower part meets the
floor just behind the face.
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
# pocket lattices keep this many pixels from the pocket's border: stereo fattens the solid
# parts around it by up to 3 px
_POCKET_MARGIN_PX = 4.0
# a pocket point is judged only where nothing the carrier or the floor puts on its ray lies
# within this many on-face distances behind the face
_OPEN_DEPTH_FACTOR = 3.0
_FAR = 1e9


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


def pocket_support(frame: RGBDFrame, fm: FaceModel, pose: Pose, camera_from_vehicle: RigidTransform,
                   on_face_mm: float, min_depth_mm: float, max_depth_mm: float) -> list[RegionSupport]:
    """Per fork pocket: of its lattice points that the carrier leaves open deep enough behind the
    face, how many the depth puts behind the face (open, as it should be), and ``seen - behind`` on
    it (``on_face_share``: solid where the catalogue has the pocket)."""
    if fm.pockets.shape[0] == 0:
        return []
    m2c = model_to_camera(pose, camera_from_vehicle)
    pts = _pocket_lattice(fm.pockets, _POCKET_MARGIN_PX * max(float(m2c.t[2]), 1.0) / frame.intrinsics.fx)
    deep = _open_depth_mm(fm, pts, m2c) >= _OPEN_DEPTH_FACTOR * on_face_mm
    has, behind, hidden = _depth_against(frame, pts, pose, camera_from_vehicle, on_face_mm, min_depth_mm,
                                         max_depth_mm)
    has, behind, hidden = has & deep, behind & deep, hidden & deep
    k = len(fm.pocket_names)
    n_has, n_behind, n_hidden = (a.reshape(k, -1).sum(axis=1).tolist() for a in (has, behind, hidden))
    return [RegionSupport(name, n_has[i] - n_hidden[i], n_behind[i], n_hidden[i])
            for i, name in enumerate(fm.pocket_names)]


def _pocket_lattice(p: np.ndarray, margin_mm: float) -> np.ndarray:
    """(K * NY * NZ, 3) model points of every pocket's lattice, pocket by pocket, at least ``margin_mm``
    (and 10 % of the pocket's size) inside it; a pocket too small for that gets its centre only."""
    size = np.stack([p[:, 1] - p[:, 0], p[:, 3] - p[:, 2]], axis=1)
    inset = np.minimum(np.maximum(_INSET * size, margin_mm), 0.5 * size)
    f_y, f_z = (np.arange(_NY) + 0.5) / _NY, (np.arange(_NZ) + 0.5) / _NZ
    y = (p[:, 0] + inset[:, 0])[:, None] + (size[:, 0] - 2 * inset[:, 0])[:, None] * f_y[None, :]
    z = (p[:, 2] + inset[:, 1])[:, None] + (size[:, 1] - 2 * inset[:, 1])[:, None] * f_z[None, :]
    yy = np.repeat(y[:, None, :], _NZ, axis=1).reshape(len(p), -1)
    zz = np.repeat(z[:, :, None], _NY, axis=2).reshape(len(p), -1)
    return np.stack([np.zeros_like(yy), yy, zz], axis=-1).reshape(-1, 3)


def _open_depth_mm(fm: FaceModel, pts: np.ndarray, m2c: RigidTransform) -> np.ndarray:
    """Camera depth between each face point and the first thing its ray from the camera may meet
    behind it: a solid part of the carrier, the floor, a load on top, or the end of the carrier's
    box, beyond which anything may stand."""
    centre = -m2c.R.T @ m2c.t                          # camera centre in the model frame
    ray = pts - centre                                 # reaches the face point at s = 1
    ray = np.where(np.abs(ray) < 1e-9, 1e-9, ray)
    hw, h, L = fm.width_mm / 2.0, fm.height_mm, fm.length_mm
    top = max(h, float(fm.solid_boxes[:, 5].max())) if fm.solid_boxes.size else h
    boxes = np.concatenate([fm.solid_boxes.reshape(-1, 6),
                            [[0.0, -hw, h, L, hw, _FAR],                   # a load on top
                             [-_FAR, -_FAR, -_FAR, _FAR, _FAR, 0.0]]])     # the floor
    t1 = (boxes[:, None, :3] - centre) / ray[None]     # (boxes, points, axes) slab parameters
    t2 = (boxes[:, None, 3:] - centre) / ray[None]
    near = np.minimum(t1, t2).max(axis=2)
    far = np.maximum(t1, t2).min(axis=2)
    entry = np.where((near <= far) & (far > 1.0), np.maximum(near, 1.0), np.inf).min(axis=0)
    e1 = (np.array([0.0, -hw, 0.0]) - centre) / ray    # leaving the carrier's own box
    e2 = (np.array([L, hw, top]) - centre) / ray
    s = np.minimum(entry, np.maximum(e1, e2).min(axis=1))
    return (s - 1.0) * (pts @ m2c.R[2] + m2c.t[2])
