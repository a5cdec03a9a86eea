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
    """Left (model y = +w/2) and right (y = -w/2) edge of the face."""
    h = fm.height_mm
    z_lo = max(0.2 * h, 20.0)
    z_hi = h - max(0.08 * h, 8.0)
    out = []
    for side in (+1, -1):
        out.append(_edge(frame, view, H_img_from_face, side * fm.width_mm / 2.0, z_lo, z_hi, side,
                         normal_xy, rho, mm_per_px, p))
    return out[0], out[1]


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


def _edge(frame: RGBDFrame, view: ViewGeometry, H: np.ndarray, y_edge: float, z_lo: float, z_hi: float,
          side: int, normal_xy: np.ndarray, rho: float, mm_per_px: float, p: EdgeParams) -> EdgeFit | None:
    img_h, img_w = frame.depth.shape
    ua, va = apply_h(H, np.array([y_edge, y_edge]), np.array([z_hi, z_lo]))
    v_min, v_max = max(math.ceil(min(va)), 0), min(math.floor(max(va)), img_h - 1)
    if v_max < v_min:
        return EdgeFit(math.nan, math.inf, 0, 0, 0, 0)
    rows = np.arange(v_min, v_max + 1)
    if rows.size > p.max_rows:
        rows = rows[np.linspace(0, rows.size - 1, p.max_rows).round().astype(np.int64)]
    dv = va[1] - va[0]
    t = (rows - va[0]) / dv if abs(dv) > 1e-9 else np.zeros(rows.size)
    u_pred = ua[0] + t * (ua[1] - ua[0])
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
    off = in_img & ~on
    if side < 0:  # right edge: the outside lies at larger u; mirror so outside is always at small index
        on, off = on[:, ::-1], off[:, ::-1]
    L = p.half_window_px
    n_col = U.shape[1]
    c_on = np.concatenate([np.zeros((rows.size, 1)), np.cumsum(on, axis=1)], axis=1)
    c_off = np.concatenate([np.zeros((rows.size, 1)), np.cumsum(off, axis=1)], axis=1)
    e = np.arange(L, n_col - L + 1)
    score = ((c_off[:, e] - c_off[:, e - L]) + (c_on[:, e + L] - c_on[:, e])) / (2.0 * L)
    score = score - 1e-3 * np.abs(e - S)[None, :] / S  # ties: nearest to the prediction
    best = np.argmax(score, axis=1)
    found = score[np.arange(rows.size), best] >= p.min_score
    searched = int(rows.size)
    # Hidden: the predicted edge is off the image, or the pixels there are nearer than the face (occluder).
    mid = slice(S - 2, S + 3)
    nearer = (z[:, mid] > 0) & (z[:, mid] < zp[:, mid] - p.on_plane_mm)
    hidden = ~in_img[:, S] | (nearer.sum(axis=1) >= 3)
    n_hidden = int((hidden & ~found).sum())
    if not found.any():
        return EdgeFit(math.nan, math.inf, 0, searched, 0, n_hidden)
    eb = e[best]
    if side < 0:
        eb = n_col - eb  # back to unmirrored boundary index (between columns eb-1 and eb)
    u_depth = U[:, 0] + eb - 0.5
    # Colour step nearest the depth edge, sub-pixel by a parabola through |step|.
    col = frame.color[V, Uc].astype(np.float32)
    step = np.abs(np.diff(col, axis=1)).sum(axis=2)  # (rows, n_col-1), boundary j+1
    step[~(in_img[:, 1:] & in_img[:, :-1])] = 0.0
    # Stereo edges are fattened outwards (0-3 px) and never eroded into the face, so the colour edge
    # lies up to colour_search_px inside the depth edge and at most a pixel outside it.
    c = p.colour_search_px
    inward = np.arange(-1, c + 1) if side > 0 else np.arange(-c, 2)
    j = (eb - 1)[:, None] + inward[None, :]
    jc = np.clip(j, 1, n_col - 3)
    sj = np.take_along_axis(step, jc, axis=1)
    jm = np.argmax(sj, axis=1)
    jbest = jc[np.arange(rows.size), jm]
    g0 = step[np.arange(rows.size), jbest]
    gm = step[np.arange(rows.size), jbest - 1]
    gp = step[np.arange(rows.size), jbest + 1]
    den = gm - 2 * g0 + gp
    with np.errstate(divide="ignore", invalid="ignore"):
        delta = np.where(den < 0, 0.5 * (gm - gp) / den, 0.0)
    delta = np.clip(delta, -0.5, 0.5)
    u_col = U[:, 0] + jbest + 0.5 + delta
    colour_ok = found & (g0 >= p.min_colour_step)
    use_colour = colour_ok.sum() >= 0.5 * found.sum()
    sel = colour_ok if use_colour else found
    u_edge = np.where(use_colour, u_col, u_depth)[sel]
    v_edge = rows[sel].astype(np.float64)
    zpe = view.plane_depth(u_edge, v_edge, normal_xy, rho)
    P = view.points(u_edge, v_edge, zpe)
    s = P[:, :2] @ tangent(normal_xy)
    med = float(np.median(s))
    mad = float(np.median(np.abs(s - med))) * 1.4826
    keep = np.abs(s - med) <= max(3.0 * mad, 0.5 * mm_per_px)
    sk = s[keep]
    n = sk.size
    spread = float(sk.std(ddof=1)) if n > 2 else mm_per_px
    sigma = math.hypot(spread / math.sqrt(n), p.sigma_floor_px * mm_per_px)
    return EdgeFit(float(sk.mean()), sigma, int(n), searched, int(sel.sum()) if use_colour else 0, n_hidden)
