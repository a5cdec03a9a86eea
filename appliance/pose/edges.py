"""Sub-pixel refinement of the face's left and right edges.

The lateral offset is only as good as the face's side edges, and landmarks alone are a
pixel or more off. Along image rows crossing each side edge (rows where the catalogue
says the face is solid right up to its edge) we find, per row,

1. the depth edge: the boundary between pixels off the fitted face plane (background,
   farther, or no depth) outside and pixels on it inside, chosen by a local two-sided
   score so a neighbouring carrier beyond a gap does not pull it;
2. the colour edge within a few pixels of it: the largest colour step, interpolated to
   sub-pixel with a parabola (stereo depth edges are fattened; colour edges are not).

Each row's edge pixel is intersected with the face plane, giving its lateral coordinate
along the face; a robust mean over the rows is the edge, its scatter the uncertainty.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from appliance.domain import RGBDFrame
from appliance.pose.face import FaceModel, ViewGeometry, apply_h
from appliance.pose.stats import median


@dataclass(frozen=True, slots=True)
class EdgeFit:
    """One side edge of the face, in the plane's along-face coordinate s (mm, +: to the left)."""

    s_mm: float
    sigma_mm: float
    rows: int            # rows that gave an edge
    rows_searched: int   # rows searched (inside the image vertically)
    colour_rows: int     # rows whose edge came from colour (sub-pixel)
    hidden_rows: int = 0  # rows whose predicted edge lies outside the image or behind something nearer

    @property
    def share(self) -> float:
        return self.rows / self.rows_searched if self.rows_searched else 0.0

    @property
    def hidden_share(self) -> float:
        return self.hidden_rows / self.rows_searched if self.rows_searched else 1.0


@dataclass(frozen=True, slots=True)
class EdgeParams:
    search_mm: float
    on_plane_mm: float
    min_score: float = 0.8
    colour_search_px: int = 3
    min_colour_step: float = 12.0
    sigma_floor_px: float = 0.1
    max_rows: int = 40
    half_window_px: int = 4


def tangent(normal_xy: np.ndarray) -> np.ndarray:
    """Unit vector along the face, pointing to the carrier's left (model +y)."""
    return np.array([-normal_xy[1], normal_xy[0]])


def refine_edges(
    frame: RGBDFrame, view: ViewGeometry, fm: FaceModel, H_img_from_face: np.ndarray,
    normal_xy: np.ndarray, rho: float, mm_per_px: float, p: EdgeParams,
) -> tuple[EdgeFit | None, EdgeFit | None]:
    """Left (model y = +w/2) and right (y = -w/2) edge of the face.

    Both edges are searched in one set of array operations (rows of the left edge, then rows of
    the right one): the work per frame is a few hundred small numpy calls, so halving their
    number is what makes this stage fast, not the arithmetic."""
    h = fm.height_mm
    z_lo = max(0.2 * h, 20.0)
    z_hi = h - max(0.08 * h, 8.0)
    img_h, img_w = frame.depth.shape
    hw = fm.width_mm / 2.0
    ua, va = apply_h(H_img_from_face, np.array([hw, hw, -hw, -hw]), np.array([z_hi, z_lo, z_hi, z_lo]))
    side_rows, side_t = [], []
    for i in (0, 2):  # left, right
        v_min, v_max = max(math.ceil(min(va[i], va[i + 1])), 0), min(math.floor(max(va[i], va[i + 1])), img_h - 1)
        rows = np.arange(v_min, v_max + 1) if v_max >= v_min else np.zeros(0, np.int64)
        if rows.size > p.max_rows:
            rows = rows[np.linspace(0, rows.size - 1, p.max_rows).round().astype(np.int64)]
        dv = va[i + 1] - va[i]
        t = (rows - va[i]) / dv if abs(dv) > 1e-9 else np.zeros(rows.size)
        side_rows.append(rows)
        side_t.append(ua[i] + t * (ua[i + 1] - ua[i]))
    n_left, n_right = side_rows[0].size, side_rows[1].size
    if n_left + n_right == 0:
        return EdgeFit(math.nan, math.inf, 0, 0, 0, 0), EdgeFit(math.nan, math.inf, 0, 0, 0, 0)
    rows = np.concatenate(side_rows)
    u_pred = np.concatenate(side_t)
    right = np.arange(rows.size) >= n_left  # per row: does it search the right edge?
    n = rows.size
    ar = np.arange(n)

    S = int(math.ceil(p.search_mm / max(mm_per_px, 1e-6))) + p.half_window_px
    S = max(S, p.half_window_px + 2)
    k = np.arange(-S, S + 1)
    U = np.rint(u_pred).astype(np.int64)[:, None] + k[None, :]
    V = np.broadcast_to(rows[:, None], U.shape)
    in_img = (U >= 0) & (U < img_w)
    Uc = np.clip(U, 0, img_w - 1)
    z = frame.depth[V, Uc] * frame.depth_scale_mm
    zp = _plane_depth_grid(view, Uc, rows, normal_xy, rho)
    on = in_img & (z > 0) & (np.abs(z - zp) < p.on_plane_mm)
    # right edge: the outside lies at larger u; mirror its rows so the outside is always at small index
    on = np.where(right[:, None], on[:, ::-1], on)
    off = np.where(right[:, None], in_img[:, ::-1], in_img) & ~on
    L = p.half_window_px
    n_col = U.shape[1]
    c_on = np.zeros((n, n_col + 1))
    c_off = np.zeros((n, n_col + 1))
    np.cumsum(on, axis=1, out=c_on[:, 1:])
    np.cumsum(off, axis=1, out=c_off[:, 1:])
    e = np.arange(L, n_col - L + 1)
    m = e.size  # the window sums below are slices of the cumulative sums: e - L, e, e + L
    score = ((c_off[:, L:L + m] - c_off[:, :m]) + (c_on[:, 2 * L:2 * L + m] - c_on[:, L:L + m])) / (2.0 * L)
    score -= 1e-3 * np.abs(e - S)[None, :] / S  # ties: nearest to the prediction
    best = np.argmax(score, axis=1)
    found = score[ar, best] >= p.min_score
    # Hidden: the predicted edge is off the image, or the pixels there are nearer than the face (occluder).
    mid = slice(S - 2, S + 3)
    nearer = (z[:, mid] > 0) & (z[:, mid] < zp[:, mid] - p.on_plane_mm)
    hidden = ~in_img[:, S] | (np.count_nonzero(nearer, axis=1) >= 3)
    eb = np.where(right, n_col - e[best], e[best])  # unmirrored boundary index (between columns eb-1 and eb)
    u_depth = U[:, 0] + eb - 0.5
    # Colour step nearest the depth edge, sub-pixel by a parabola through |step|.
    col = frame.color[V, Uc].astype(np.int16)
    step = np.abs(np.diff(col, axis=1)).sum(axis=2, dtype=np.float64)  # (rows, n_col-1), boundary j+1
    step[~(in_img[:, 1:] & in_img[:, :-1])] = 0.0
    # Stereo edges are fattened outwards (0-3 px) and never eroded into the face, so the colour edge
    # lies up to colour_search_px inside the depth edge and at most a pixel outside it.
    c = p.colour_search_px
    inward = np.where(right[:, None], np.arange(-c, 2)[None, :], np.arange(-1, c + 1)[None, :])
    jc = np.clip((eb - 1)[:, None] + inward, 1, n_col - 3)
    jbest = jc[ar, np.argmax(np.take_along_axis(step, jc, axis=1), axis=1)]
    g0, gm, gp = step[ar, jbest], step[ar, jbest - 1], step[ar, jbest + 1]
    den = gm - 2 * g0 + gp
    with np.errstate(divide="ignore", invalid="ignore"):
        delta = np.clip(np.where(den < 0, 0.5 * (gm - gp) / den, 0.0), -0.5, 0.5)
    u_col = U[:, 0] + jbest + 0.5 + delta
    colour_ok = found & (g0 >= p.min_colour_step)
    # the lateral coordinate of every row's depth and colour edge on the face plane, in one go
    u_both = np.concatenate([u_depth, u_col])
    v_both = np.concatenate([rows, rows]).astype(np.float64)
    x_both, y_both = view.floor_xy(u_both, v_both, view.plane_depth(u_both, v_both, normal_xy, rho))
    along = tangent(normal_xy)
    s_both = x_both * along[0] + y_both * along[1]
    s_depth, s_col = s_both[:n], s_both[n:]
    out = []
    for side_sel in (~right, right):
        searched = int(np.count_nonzero(side_sel))
        if searched == 0:
            out.append(EdgeFit(math.nan, math.inf, 0, 0, 0, 0))
            continue
        f = found & side_sel
        n_hidden = int(np.count_nonzero(hidden & ~found & side_sel))
        n_found = int(np.count_nonzero(f))
        if n_found == 0:
            out.append(EdgeFit(math.nan, math.inf, 0, searched, 0, n_hidden))
            continue
        cok = colour_ok & side_sel
        n_colour = int(np.count_nonzero(cok))
        use_colour = n_colour >= 0.5 * n_found
        sel = cok if use_colour else f
        out.append(_robust_edge(s_col[sel] if use_colour else s_depth[sel], mm_per_px, p, searched,
                                n_colour if use_colour else 0, n_hidden))
    return out[0], out[1]


def _robust_edge(s: np.ndarray, mm_per_px: float, p: EdgeParams, searched: int, colour_rows: int,
                 n_hidden: int) -> EdgeFit:
    """Robust mean of the rows' lateral edge coordinates; their scatter is the uncertainty."""
    med = median(s)
    dev = np.abs(s - med)
    mad = median(dev) * 1.4826
    sk = s[dev <= max(3.0 * mad, 0.5 * mm_per_px)]
    n = sk.size
    mean = float(sk.sum()) / n
    spread = math.sqrt(float(((sk - mean) ** 2).sum()) / (n - 1)) if n > 2 else mm_per_px
    sigma = math.hypot(spread / math.sqrt(n), p.sigma_floor_px * mm_per_px)
    return EdgeFit(mean, sigma, int(n), searched, colour_rows, n_hidden)


def _plane_depth_grid(view: ViewGeometry, U: np.ndarray, rows: np.ndarray, normal_xy: np.ndarray,
                      rho: float) -> np.ndarray:
    """``view.plane_depth`` on the (rows, columns) search grid: the ray denominator is linear in
    u and v, so one row term and one column term (the search runs once per edge per frame)."""
    k = view.intrinsics
    n = np.array([normal_xy[0], normal_xy[1], 0.0])
    m = view.vehicle_from_camera.R.T @ n
    num = rho - float(n @ view.centre)
    row_term = m[1] * (rows.astype(np.float64) - k.cy) / k.fy + m[2]
    with np.errstate(divide="ignore", invalid="ignore"):
        return num / ((m[0] / k.fx) * (U - k.cx) + row_term[:, None])
