"""Sub-pixel refinement of the face's left and right edges.

The lateral offset is only as good as the face's side edges, and landmarks alone are a
pixel or more off. Along image rows crossing each side edge (rows where the catalogue
says the face is solid right up to its edge) we find, per row,

1. the depth edge: the boundary between pixels off the fitted face plane (background,
   farther, or no depth) outside and pixels on it inside, chosen by a local two-sided
   score so a neighbouring carrier beyond a gap does not pull it;
2. the colour edge within a few pixels of it: the largest colour step, interpolated to
   sub-pixel with a parabola (stereo depth edges are fattened; colour edges are not). Where
   the face's side lost its depth (a dark face, the stereo shadow), the depth edge lies where
   the depth starts, inside the face, and the colour step is looked for across that
   no-depth band too (``_colour_edges_across_dropouts``).

Each row's edge pixel is intersected with the face plane, giving its lateral coordinate
along the face; a robust mean over the rows is the edge, its scatter the uncertainty.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from appliance.domain import RGBDFrame
from appliance.pose.face import FaceModel, ViewGeometry, apply_h_point
from appliance.pose.stats import median_of_floats


@dataclass(frozen=True, slots=True)
class EdgeFit:
    """One side edge of the face, in the plane's along-face coordinate s (mm, +: to the left)."""

    s_mm: float
    sigma_mm: float
    rows: int            # rows that gave an edge
    rows_searched: int   # rows searched (inside the image vertically)
    colour_rows: int     # rows whose edge came from colour (sub-pixel)
    hidden_rows: int = 0  # rows whose predicted edge lies outside the image or behind something nearer
    side_view_mm: float = 0.0  # how far beyond it the carrier's side is in view (``with_side_in_view``), mm
    blind_rows: int = 0  # rows with (almost) no depth on the face side of the edge: no evidence either way
    band_rows: int = 0  # of the colour rows used, those whose step lay across a no-depth band outside the depth edge

    @property
    def share(self) -> float:
        return self.rows / self.rows_searched if self.rows_searched else 0.0

    @property
    def telling_share(self) -> float:
        """Rows that gave an edge among the rows whose depth could show one (searched, not blind)."""
        telling = self.rows_searched - self.blind_rows
        return self.rows / telling if telling > 0 else 0.0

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
    # A row is blind when fewer than this many pixels on the face side of its search window have depth
    # (a dark or shiny face the stereo matcher left empty): it can neither show the edge nor deny it.
    blind_below_px: int = 4
    # A run of at least this many pixels without depth just outside a depth edge may be the face's own side
    # that lost its depth, so the colour step is looked for across it (``_colour_edges_across_dropouts``).
    dropout_min_px: int = 2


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
    side_rows, side_u = _predicted_edges(fm, H_img_from_face.tolist(), frame.depth.shape[0], p.max_rows)
    n_left, n_right = len(side_rows[0]), len(side_rows[1])
    if n_left + n_right == 0:
        return EdgeFit(math.nan, math.inf, 0, 0, 0, 0), EdgeFit(math.nan, math.inf, 0, 0, 0, 0)
    rows = np.array(side_rows[0] + side_rows[1], dtype=np.int64)
    u_pred = np.array(side_u[0] + side_u[1], dtype=np.float64)
    right = np.zeros(rows.size, dtype=bool)  # per row: does it search the right edge?
    right[n_left:] = True
    S = int(math.ceil(p.search_mm / max(mm_per_px, 1e-6))) + p.half_window_px
    S = max(S, p.half_window_px + 2)
    U = np.rint(u_pred).astype(np.int64)[:, None] + np.arange(-S, S + 1)[None, :]
    found, hidden, blind, eb, dropout = _depth_edges(frame, view, U, rows, right, normal_xy, rho, p, S)
    u_col, colour_ok = _colour_edges(frame, U, rows, right, eb, found, p)
    u_col, colour_ok, band = _colour_edges_across_dropouts(frame, U, rows, right, eb, found, dropout, u_col,
                                                           colour_ok, p)
    # the lateral coordinate of every row's depth and colour edge on the face plane, in one go
    u_both = np.concatenate([U[:, 0] + eb - 0.5, u_col])
    v_both = np.concatenate([rows, rows]).astype(np.float64)
    x_both, y_both = view.floor_xy(u_both, v_both, view.plane_depth(u_both, v_both, normal_xy, rho))
    along = tangent(normal_xy)
    s_both = x_both * along[0] + y_both * along[1]
    n = rows.size
    sides = _side_fits(found.tolist(), colour_ok.tolist(), hidden.tolist(), blind.tolist(), band.tolist(),
                       s_both[:n].tolist(), s_both[n:].tolist(), ((0, n_left), (n_left, n)), mm_per_px, p)
    return sides[0], sides[1]


def _predicted_edges(fm: FaceModel, H: list[list[float]], img_h: int, max_rows: int
                     ) -> tuple[list[list[int]], list[list[float]]]:
    """Per side (left, right): the image rows to search, at most ``max_rows`` evenly spread, and the column
    where the landmarks' homography puts the edge in each. In plain floats: a handful of values each, for
    which numpy calls (several microseconds each on a cold cache) cost more than the arithmetic."""
    h = fm.height_mm
    z_lo = max(0.2 * h, 20.0)
    z_hi = h - max(0.08 * h, 8.0)
    hw = fm.width_mm / 2.0
    side_rows: list[list[int]] = []
    side_u: list[list[float]] = []
    for y in (hw, -hw):  # left, right
        (ua0, va0), (ua1, va1) = apply_h_point(H, y, z_hi), apply_h_point(H, y, z_lo)
        if not all(math.isfinite(c) for c in (ua0, va0, ua1, va1)):  # no row to search on this side
            side_rows.append([])
            side_u.append([])
            continue
        v_min, v_max = max(math.ceil(min(va0, va1)), 0), min(math.floor(max(va0, va1)), img_h - 1)
        rows_i = list(range(v_min, v_max + 1))
        if len(rows_i) > max_rows:  # evenly spread, as np.linspace(0, n - 1, max_rows).round() picks them
            step = (len(rows_i) - 1) / (max_rows - 1)
            picks = [round(j * step) for j in range(max_rows - 1)] + [len(rows_i) - 1]
            rows_i = [rows_i[j] for j in picks]
        dv = va1 - va0
        du = ua1 - ua0
        side_rows.append(rows_i)
        side_u.append([ua0 + ((r - va0) / dv) * du for r in rows_i] if abs(dv) > 1e-9 else [ua0] * len(rows_i))
    return side_rows, side_u


def _depth_edges(frame: RGBDFrame, view: ViewGeometry, U: np.ndarray, rows: np.ndarray, right: np.ndarray,
                 normal_xy: np.ndarray, rho: float, p: EdgeParams, S: int
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Per row: whether a depth edge was found (off the plane outside, on it inside), whether the predicted
    edge is hidden (off the image, or something nearer there), whether the row is blind (``EdgeParams.
    blind_below_px``), the boundary index into ``U``'s columns (between columns eb - 1 and eb), and how many
    pixels just outside that boundary, in a row, have no depth (a pixel without depth counts as off the
    plane, so where the face's side lost its depth the boundary lies that far inside the face at most)."""
    img_w = frame.depth.shape[1]
    n = rows.size
    V = np.broadcast_to(rows[:, None], U.shape)
    in_img = (U >= 0) & (U < img_w)
    Uc = np.clip(U, 0, img_w - 1)
    z = frame.depth[V, Uc] * frame.depth_scale_mm
    zp = _plane_depth_grid(view, Uc, rows, normal_xy, rho)
    on = in_img & (z > 0) & (np.abs(z - zp) < p.on_plane_mm)
    # right edge: the outside lies at larger u; mirror its rows so the outside is always at small index
    on = np.where(right[:, None], on[:, ::-1], on)
    in_img_m = np.where(right[:, None], in_img[:, ::-1], in_img)
    off = in_img_m & ~on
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
    found = score[np.arange(n), best] >= p.min_score
    # Hidden: the predicted edge is off the image, or the pixels there are nearer than the face (occluder).
    mid = slice(S - 2, S + 3)
    nearer = (z[:, mid] > 0) & (z[:, mid] < zp[:, mid] - p.on_plane_mm)
    hidden = ~in_img[:, S] | (np.count_nonzero(nearer, axis=1) >= 3)
    has_depth = np.where(right[:, None], (z > 0)[:, ::-1], z > 0) & in_img_m
    blind = ~found & ~hidden & (np.count_nonzero(has_depth[:, S:], axis=1) < p.blind_below_px)
    eb = np.where(right, n_col - e[best], e[best])  # unmirrored boundary index (between columns eb-1 and eb)
    # the no-depth run ending at the boundary's outer column: back to the last column with depth (or off the image)
    cols = np.arange(n_col)
    last_depth = np.maximum.accumulate(np.where(has_depth | ~in_img_m, cols[None, :], -1), axis=1)
    outer = e[best] - 1
    dropout = outer - last_depth[np.arange(n), outer]
    return found, hidden, blind, eb, dropout


def _colour_edges(frame: RGBDFrame, U: np.ndarray, rows: np.ndarray, right: np.ndarray, eb: np.ndarray,
                  found: np.ndarray, p: EdgeParams) -> tuple[np.ndarray, np.ndarray]:
    """Per row: the colour step nearest the depth edge, sub-pixel by a parabola through |step|, and whether it
    is strong enough to use. Stereo edges are fattened outwards (0-3 px) and never eroded into the face, so the
    colour edge lies up to colour_search_px inside the depth edge and at most a pixel outside it."""
    img_w = frame.depth.shape[1]
    n_col = U.shape[1]
    ar = np.arange(rows.size)
    c = p.colour_search_px
    inward = np.where(right[:, None], np.arange(-c, 2)[None, :], np.arange(-1, c + 1)[None, :])
    jc = np.clip((eb - 1)[:, None] + inward, 1, n_col - 3)  # candidate boundaries (between columns j, j+1)
    # Colour steps only on the window those candidates and their parabola neighbours need:
    # boundaries base .. base + 2c + 3 of each row (the whole search width would cost 5-10 times more).
    base = eb - c - 2
    ucol = U[:, :1] + base[:, None] + np.arange(2 * c + 5)[None, :]
    in_w = (ucol >= 0) & (ucol < img_w)
    col = frame.color[rows[:, None], np.clip(ucol, 0, img_w - 1)].astype(np.int16)
    step = np.abs(np.diff(col, axis=1)).sum(axis=2, dtype=np.float64)  # step[:, i]: boundary base + i
    step[~(in_w[:, 1:] & in_w[:, :-1])] = 0.0
    jbest = jc[ar, np.argmax(np.take_along_axis(step, jc - base[:, None], axis=1), axis=1)]
    i0 = jbest - base
    g0, gm, gp = step[ar, i0], step[ar, i0 - 1], step[ar, i0 + 1]
    den = gm - 2 * g0 + gp
    with np.errstate(divide="ignore", invalid="ignore"):
        delta = np.clip(np.where(den < 0, 0.5 * (gm - gp) / den, 0.0), -0.5, 0.5)
    return U[:, 0] + jbest + 0.5 + delta, found & (g0 >= p.min_colour_step)


def _colour_edges_across_dropouts(frame: RGBDFrame, U: np.ndarray, rows: np.ndarray, right: np.ndarray,
                                  eb: np.ndarray, found: np.ndarray, dropout: np.ndarray, u_col: np.ndarray,
                                  colour_ok: np.ndarray, p: EdgeParams) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The colour edges, with those of the rows that had none near their depth edge looked for across the run
    of pixels without depth just outside it (``EdgeParams.dropout_min_px`` or more) and one pixel beyond.

    A depth edge bordered outside by missing depth is where the depth starts, not where the face ends: the
    D455 loses depth on a dark, low-texture face, most of all at its sides (the stereo shadow), so on set D
    near 1 m such edges lay 12-37 mm inside the face while the colour step at the face's true side lay across
    the band, out of ``_colour_edges``' reach. Only these rows are searched again, with the same strength
    needed: a row whose colour shows no step there keeps its depth edge. The third array says which rows'
    colour edge now lies across such a band (``EdgeFit.band_rows``)."""
    redo = found & ~colour_ok & (dropout >= p.dropout_min_px)
    if not redo.any():
        return u_col, colour_ok, redo
    img_w = frame.depth.shape[1]
    n_col = U.shape[1]
    idx = np.flatnonzero(redo)
    reach = dropout[idx] + 1  # candidate boundaries: the depth boundary (eb - 1) and `reach` more outward of it
    # boundary j lies between columns j and j + 1; per row one strip of colours, from column lo - 1 to the last
    # candidate's parabola neighbour
    lo = np.where(right[idx], eb[idx] - 1, eb[idx] - 1 - reach)
    width = int(reach.max()) + 1
    k = np.arange(width + 3)[None, :]
    ucol = U[idx, :1] + lo[:, None] - 1 + k
    in_w = (ucol >= 0) & (ucol < img_w)
    col = frame.color[rows[idx, None], np.clip(ucol, 0, img_w - 1)].astype(np.int16)
    step = np.abs(np.diff(col, axis=1)).sum(axis=2, dtype=np.float64)  # step[:, i]: boundary lo - 1 + i
    step[~(in_w[:, 1:] & in_w[:, :-1])] = 0.0
    j = lo[:, None] + k[:, :width]  # candidates: step[:, 1 .. width]
    usable = (k[:, :width] <= reach[:, None]) & (j >= 1) & (j <= n_col - 3)
    g = np.where(usable, step[:, 1:width + 1], 0.0)
    best = np.argmax(g, axis=1)
    ar = np.arange(idx.size)
    gm, gc, gp = step[ar, best], g[ar, best], step[ar, best + 2]
    den = gm - 2 * gc + gp
    with np.errstate(divide="ignore", invalid="ignore"):
        delta = np.clip(np.where(den < 0, 0.5 * (gm - gp) / den, 0.0), -0.5, 0.5)
    u_col, colour_ok = u_col.copy(), colour_ok.copy()
    u_col[idx] = U[idx, 0] + lo + best + 0.5 + delta
    colour_ok[idx] = gc >= p.min_colour_step
    return u_col, colour_ok, redo & colour_ok


def _side_fits(found_l: list[bool], colour_l: list[bool], hidden_l: list[bool], blind_l: list[bool],
               band_l: list[bool], s_depth_l: list[float], s_col_l: list[float], spans: tuple[tuple[int, int], ...],
               mm_per_px: float, p: EdgeParams) -> list[EdgeFit]:
    """One edge per span of rows: from the colour edges where at least half the depth edges have one, else from
    the depth edges. Plain Python lists: at most max_rows values each."""
    out = []
    for lo, hi in spans:
        searched = hi - lo
        if searched == 0:
            out.append(EdgeFit(math.nan, math.inf, 0, 0, 0, 0))
            continue
        idx = range(lo, hi)
        n_hidden = sum(1 for i in idx if hidden_l[i] and not found_l[i])
        n_blind = sum(1 for i in idx if blind_l[i])
        depth_rows = [i for i in idx if found_l[i]]
        if not depth_rows:
            out.append(EdgeFit(math.nan, math.inf, 0, searched, 0, n_hidden, blind_rows=n_blind))
            continue
        colour_rows = [i for i in depth_rows if colour_l[i]]
        use_colour = len(colour_rows) >= 0.5 * len(depth_rows)
        values = [s_col_l[i] for i in colour_rows] if use_colour else [s_depth_l[i] for i in depth_rows]
        fit = _robust_edge(values, mm_per_px, p, searched, len(colour_rows) if use_colour else 0, n_hidden)
        n_band = sum(1 for i in colour_rows if band_l[i]) if use_colour else 0
        out.append(replace(fit, blind_rows=n_blind, band_rows=n_band))
    return out


def side_in_view_mm(edge_s_mm: float, outward: int, normal_xy: np.ndarray, rho: float, camera_xy: np.ndarray,
                    length_mm: float) -> float:
    """How far beyond a side edge, along the face plane, the camera sees that side of the carrier: the
    side's back end (``length_mm`` behind the face) seen along its viewing ray lands on the face plane
    this far outward of the edge. 0 where the camera is not outward of the side's plane. ``outward``:
    +1 for the left edge (model +y), -1 for the right one."""
    t = tangent(normal_xy)
    camera_s = float(camera_xy[0] * t[0] + camera_xy[1] * t[1])
    distance = rho - float(camera_xy[0] * normal_xy[0] + camera_xy[1] * normal_xy[1])  # camera to face plane
    gap = (camera_s - edge_s_mm) * outward
    if not (gap > 0 and distance > 0 and length_mm > 0):
        return 0.0
    return gap * length_mm / (distance + length_mm)


def with_side_in_view(e: EdgeFit | None, outward: int, normal_xy: np.ndarray, rho: float, camera_xy: np.ndarray,
                      length_mm: float, mm_per_px: float, max_bias_px: float) -> EdgeFit | None:
    """The edge with the bias that its side of the carrier in view can give it added to its uncertainty.

    The side continues the face's colour and, over the stereo edge fattening, its depth, so the edge
    found lies between the face's corner and ``max_bias_px`` (or the side's visible width, if smaller)
    outside it: on a synthetic tuning split such edges lay 0.8 px outward on average and up to 3.9 px,
    and 9.5 % of them more than three standard deviations out (0.6 % of the others). Half that bound
    is added in quadrature."""
    if e is None or not math.isfinite(e.s_mm):
        return e
    side_mm = side_in_view_mm(e.s_mm, outward, normal_xy, rho, camera_xy, length_mm)
    if not side_mm > 0:
        return e
    bias_mm = min(side_mm, max_bias_px * mm_per_px)
    return replace(e, sigma_mm=math.hypot(e.sigma_mm, 0.5 * bias_mm), side_view_mm=side_mm)


def _robust_edge(s: list[float], mm_per_px: float, p: EdgeParams, searched: int, colour_rows: int,
                 n_hidden: int) -> EdgeFit:
    """Robust mean of the rows' lateral edge coordinates; their scatter is the uncertainty."""
    med = median_of_floats(s)
    dev = [abs(x - med) for x in s]
    limit = max(3.0 * (median_of_floats(dev) * 1.4826), 0.5 * mm_per_px)
    sk = [x for x, d in zip(s, dev) if d <= limit]
    n = len(sk)
    mean = sum(sk) / n
    spread = math.sqrt(sum((x - mean) ** 2 for x in sk) / (n - 1)) if n > 2 else mm_per_px
    sigma = math.hypot(spread / math.sqrt(n), p.sigma_floor_px * mm_per_px)
    return EdgeFit(mean, sigma, n, searched, colour_rows, n_hidden)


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
