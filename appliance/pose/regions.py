"""The study's reference regions: depth averaged in areas placed on the face from the landmarks.

The study computes reference points on the carrier from the predicted landmarks and
vectors of the known geometry, and averages the depth in a neighbourhood of each. Here
a region's rectangle (catalogue ``reference_regions``, face coordinates) is placed by
bilinear interpolation between the four landmarks, as the study's "landmarks plus
geometry vectors" construction does, and its valid depth pixels are averaged.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from appliance.domain import RGBDFrame
from appliance.pose.face import FaceModel


@dataclass(frozen=True, slots=True)
class RegionDepths:
    centres_px: np.ndarray   # (R, 2) region centre pixels (u, v)
    depth_mm: np.ndarray     # (R,) mean camera depth, NaN where a region has no depth
    count: np.ndarray        # (R,) valid depth pixels
    pixels: np.ndarray       # (R,) pixels in the region box

    @property
    def coverage(self) -> float:
        total = int(self.pixels.sum())
        return float(self.count.sum()) / total if total else 0.0


def bilinear(landmarks_px: np.ndarray, fm: FaceModel, y: np.ndarray, z: np.ndarray) -> np.ndarray:
    """Pixels (..., 2) of face points by bilinear interpolation between TL, TR, BR, BL."""
    tl, tr, br, bl = (np.asarray(p, dtype=float) for p in landmarks_px)
    a = (fm.width_mm / 2.0 - np.asarray(y, dtype=float)) / fm.width_mm  # 0 at the left edge, 1 at the right
    b = np.asarray(z, dtype=float) / fm.height_mm                        # 0 at the bottom, 1 at the top
    a, b = a[..., None], b[..., None]
    return (1 - a) * (1 - b) * bl + a * (1 - b) * br + a * b * tr + (1 - a) * b * tl


def region_depths(frame: RGBDFrame, landmarks_px: np.ndarray, fm: FaceModel, shrink_mm: float,
                  min_depth_mm: float, max_depth_mm: float) -> RegionDepths:
    """Mean depth in each reference region (axis-aligned pixel box spanned by its placed corners)."""
    r = fm.regions
    y0 = np.minimum(r[:, 0] + shrink_mm, (r[:, 0] + r[:, 1]) / 2)
    y1 = np.maximum(r[:, 1] - shrink_mm, (r[:, 0] + r[:, 1]) / 2)
    z0 = np.minimum(r[:, 2] + shrink_mm, (r[:, 2] + r[:, 3]) / 2)
    z1 = np.maximum(r[:, 3] - shrink_mm, (r[:, 2] + r[:, 3]) / 2)
    corners = bilinear(landmarks_px, fm, np.stack([y0, y1, y1, y0], 1), np.stack([z0, z0, z1, z1], 1))  # (R, 4, 2)
    centres = bilinear(landmarks_px, fm, (r[:, 0] + r[:, 1]) / 2, (r[:, 2] + r[:, 3]) / 2)
    h, w = frame.depth.shape
    n = r.shape[0]
    depth = np.full(n, np.nan)
    count = np.zeros(n, dtype=np.int64)
    pixels = np.zeros(n, dtype=np.int64)
    # Inner box of the placed quadrilateral: the 2nd smallest / 2nd largest corner coordinate.
    cs = np.sort(corners, axis=1)
    u0 = np.clip(np.ceil(cs[:, 1, 0]), 0, w).astype(np.int64)
    u1 = np.clip(np.floor(cs[:, 2, 0]) + 1, 0, w).astype(np.int64)
    v0 = np.clip(np.ceil(cs[:, 1, 1]), 0, h).astype(np.int64)
    v1 = np.clip(np.floor(cs[:, 2, 1]) + 1, 0, h).astype(np.int64)
    for i in range(n):
        if u1[i] <= u0[i] or v1[i] <= v0[i]:
            # A region thinner than a pixel: its centre pixel.
            uc, vc = int(round(centres[i, 0])), int(round(centres[i, 1]))
            if not (0 <= uc < w and 0 <= vc < h):
                continue
            u0[i], u1[i], v0[i], v1[i] = uc, uc + 1, vc, vc + 1
        patch = frame.depth[v0[i]:v1[i], u0[i]:u1[i]].astype(np.float64) * frame.depth_scale_mm
        ok = (patch >= min_depth_mm) & (patch <= max_depth_mm)
        pixels[i] = patch.size
        count[i] = int(ok.sum())
        if count[i]:
            depth[i] = float(patch[ok].mean())
    return RegionDepths(centres, depth, count, pixels)
