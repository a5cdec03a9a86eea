"""Pose of the carrier from its landmarks, the aligned depth, the camera model and the catalogue.

Evidence, all gathered on the region of the landmark quadrilateral only:

- the front-face plane, fitted robustly (RANSAC + weighted least squares) to the depth
  points of the face's *solid* parts (catalogue parts minus mesh, shrunk away from holes):
  yaw and depth, with their covariance;
- the face's left and right edges on depth and colour (sub-pixel): the lateral position;
- the study's reference regions (mean depth per region): yaw and depth again;
- perspective-n-point of the four corners with the floor constraint: a pose that uses no
  depth at all;
- a look beside the face for a second carrier.

``fuse`` combines plane and edges into the reported pose and its one-sigma uncertainty;
validity then judges all of it. Nothing here decides VALID.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

from appliance.catalogue import CarrierType
from appliance.domain import Landmarks, Pose, RGBDFrame
from appliance.geometry import RigidTransform
from appliance.pose.edges import EdgeFit, EdgeParams, refine_edges, tangent, with_side_in_view
from appliance.pose.face import FaceModel, ViewGeometry, apply_h_grid, face_model, homography
from appliance.pose.fuse import Fused, fuse
from appliance.pose.neighbours import Neighbour, find_neighbours, solid_levels
from appliance.pose.pattern import RegionSupport, above_top, pocket_support, region_support
from appliance.pose.plane import LineFit, LineWindow, evenly_spaced, fit_face_line
from appliance.pose.pnp import PnPResult, solve_floor_pnp
from appliance.pose.settings import PoseSettings, ValiditySettings
from appliance.pose.stats import median

if TYPE_CHECKING:  # validity imports this module
    from appliance.pose.validity import EnvelopeLike


@dataclass(slots=True)
class PoseEstimate:
    """Everything the estimator found; ``pose`` is None when it could not estimate one."""

    face: FaceModel
    pose: Pose | None = None
    sigma: Pose | None = None
    failure: str = ""
    mm_per_px: float = math.nan
    quad_area_px: float = 0.0
    depth_coverage: float = 0.0
    n_points: int = 0
    occluded_share: float = 0.0            # face points in front of the plane (something nearer hides them)
    visible_inlier_share: float = 0.0      # plane inliers among the points not hidden by something nearer
    plane: LineFit | None = None
    plane_noise_mm: float = math.nan       # expected noise sigma at the face's distance
    left: EdgeFit | None = None
    right: EdgeFit | None = None
    lateral_source: str = ""               # "edges", "left edge", "right edge", "landmarks"
    width_mm: float = math.nan             # measured between the two edges
    height_mm: float = math.nan            # top minus bottom landmarks on the plane
    bottom_z_mm: float = math.nan          # bottom landmarks' height above the floor
    pnp: PnPResult | None = None
    pnp_failed: bool = False               # the PnP cross-check ran and found no pose
    regions: Pose | None = None            # study-style regions (yaw, depth; offset from the fused lateral)
    regions_used: int = 0
    neighbours: list[Neighbour] = field(default_factory=list)
    pattern: list[RegionSupport] = field(default_factory=list)  # depth at the reference regions, at the pose
    above_top: RegionSupport | None = None  # depth just above the face's top edge, at the pose
    pockets: list[RegionSupport] = field(default_factory=list)  # depth in the fork pockets, at the pose


class PoseEstimator:
    def __init__(self, settings: PoseSettings | None = None, validity: ValiditySettings | None = None) -> None:
        self.settings = settings or PoseSettings()
        self.validity = validity or ValiditySettings()
        s = self.settings
        self._pair_draws = np.random.default_rng(s.random_seed).random((s.plane_ransac_iterations, 2))

    def prepare(self, carriers: Iterable[CarrierType]) -> None:
        """Build the face models (and what the neighbour search derives from them) of these types
        now, at start-up: on first use they cost 1-13 ms, which would land on a PLC request."""
        for carrier in carriers:
            solid_levels(face_model(carrier))

    def search_window(self, expected: Pose, envelope: EnvelopeLike) -> LineWindow:
        """Where the face line of a carrier within ``pose.plane_search_envelope_factor`` placement envelopes
        of ``expected`` can lie. Its depth is taken at the
        expected lateral position, so a carrier offset sideways and turned moves it by offset x tan(yaw)."""
        k = self.settings.plane_search_envelope_factor
        half_yaw = min(k * envelope.yaw_deg, 80.0)
        slope = math.tan(math.radians(min(abs(expected.yaw_deg) + half_yaw, 80.0)))
        return LineWindow.around(expected.depth_mm, expected.offset_mm, expected.yaw_deg,
                                 k * envelope.depth_mm + k * envelope.offset_mm * slope, half_yaw)

    def noise_mm(self, z_mm: float) -> float:
        return self.settings.depth_noise_at_1m_mm * (z_mm / 1000.0) ** 2

    def estimate(self, frame: RGBDFrame, landmarks: Landmarks, carrier: CarrierType,
                 vehicle_from_camera: RigidTransform, *, face_side: int = 0,
                 window: LineWindow | None = None) -> PoseEstimate:
        """``face_side`` +1 / -1: fit the plane to the left (model y > 0) / right half of the face only,
        where the corners of the other side are unsure (hidden behind something nearer). ``window``
        (``search_window``): where the face plane may lie; None searches every plane."""
        s = self.settings
        fm = face_model(carrier)
        est = PoseEstimate(face=fm)
        pts = np.asarray(landmarks.points, dtype=float)
        (tl, tr, br, bl) = corners = pts.tolist()  # plain floats for the few per-corner sums below
        if not all(math.isfinite(c) for p in corners for c in p):
            est.failure = "landmarks are not finite"
            return est
        est.quad_area_px = quad_area(pts)
        try:
            H = homography(fm.corners_yz(), pts)
            Hinv = np.linalg.inv(H)
        except np.linalg.LinAlgError:
            est.failure = "landmarks are degenerate (no face homography)"
            return est
        width_px = 0.5 * (math.hypot(tr[0] - tl[0], tr[1] - tl[1]) + math.hypot(br[0] - bl[0], br[1] - bl[1]))
        if width_px < 2:
            est.failure = "landmark quadrilateral is too small"
            return est
        est.mm_per_px = mm_px = fm.width_mm / width_px
        view = ViewGeometry(frame.intrinsics, vehicle_from_camera)

        # Grid over the quadrilateral's bounding box, clipped to the image.
        img_h, img_w = frame.depth.shape
        us, vs = [c[0] for c in corners], [c[1] for c in corners]
        u0, v0 = max(math.floor(min(us)), 0), max(math.floor(min(vs)), 0)
        u1, v1 = min(math.ceil(max(us)) + 1, img_w), min(math.ceil(max(vs)) + 1, img_h)
        if u1 <= u0 or v1 <= v0:
            est.failure = "landmarks lie outside the image"
            return est
        stride = max(1, int(math.ceil(math.sqrt((u1 - u0) * (v1 - v0) / s.max_grid_pixels))))
        cols, rows = np.arange(u0, u1, stride), np.arange(v0, v1, stride)
        fy, fz = apply_h_grid(Hinv, cols, rows)
        cells = fm.cell_index(fy, fz)  # face-map cell of every grid pixel, for the solid and region lookups
        solid = fm.solid_at(cells, s.face_mask_margin_px * mm_px)
        if face_side:
            solid &= fy * face_side > 0
        pick = np.flatnonzero(solid)
        if pick.size < 8:
            est.failure = "no solid face area inside the landmarks"
            return est
        vi, ui = rows[pick // cols.size], cols[pick % cols.size]
        d = frame.depth[vi, ui] * frame.depth_scale_mm
        ok = (d >= s.min_valid_depth_mm) & (d <= s.max_valid_depth_mm)
        est.depth_coverage = np.count_nonzero(ok) / ok.size
        pick, ui, vi, d = pick[ok], ui[ok], vi[ok], d[ok]
        if d.size > s.plane_max_points:
            keep = evenly_spaced(d.size, s.plane_max_points)
            pick, ui, vi, d = pick[keep], ui[keep], vi[keep], d[keep]
        cells = cells[pick]
        est.n_points = int(d.size)
        if d.size < 8:
            est.failure = "too few depth pixels on the face"
            return est
        px, py = view.floor_xy(ui.astype(np.float64), vi.astype(np.float64), d)  # heights are not needed
        z_med = median(d)
        est.plane_noise_mm = self.noise_mm(z_med)
        inlier = max(s.plane_inlier_distance_mm, s.plane_inlier_sigmas * est.plane_noise_mm)
        line = fit_face_line(px, py, d, inlier_mm=inlier, pair_draws=self._pair_draws,
                             clusters=_noise_clusters(ui, vi, s.depth_noise_correlation_px), window=window)
        if line is None:
            est.failure = "no face plane in the depth at the landmarks" + (" near the expected pose" if window else "")
            return est
        est.plane = line
        normal, rho = line.normal()
        t = tangent(normal)
        # Points well in front of the plane are hidden by something nearer (occluder): they neither
        # support nor contradict the face. Points behind it, where the face should be solid, contradict it.
        signed = px * normal[0] + py * normal[1] - rho
        occluded = signed < -inlier
        n_occluded = int(np.count_nonzero(occluded))
        est.occluded_share = n_occluded / occluded.size
        n_vis = occluded.size - n_occluded
        est.visible_inlier_share = line.n_inliers / n_vis if n_vis else 0.0

        # Lateral evidence: side edges, else the landmarks on the plane.
        lm_s, lm_z = _on_plane(view, pts, normal, rho)
        if s.edge_refinement:
            params = EdgeParams(search_mm=s.edge_search_mm, on_plane_mm=inlier, min_score=s.edge_min_score,
                                colour_search_px=s.edge_colour_search_px, min_colour_step=s.edge_min_colour_step,
                                sigma_floor_px=s.edge_sigma_floor_px, max_rows=s.edge_max_rows)
            est.left, est.right = refine_edges(frame, view, fm, H, normal, rho, mm_px, params)
            if s.edge_side_view_px > 0:
                side = (normal, rho, view.centre[:2], carrier.length_mm, mm_px, s.edge_side_view_px)
                est.left, est.right = with_side_in_view(est.left, 1, *side), with_side_in_view(est.right, -1, *side)
        good_l = edge_confirmed(est.left, self.validity)
        good_r = edge_confirmed(est.right, self.validity)
        if good_l and good_r:
            est.width_mm = est.left.s_mm - est.right.s_mm
        lm_width = 0.5 * ((lm_s[0] - lm_s[1]) + (lm_s[3] - lm_s[2]))
        fused: Fused = fuse(line, normal, rho, fm.width_mm, view.centre,
                            est.left if good_l else None, est.right if good_r else None,
                            sum(lm_s) / len(lm_s), s.landmark_sigma_px * mm_px / 2.0)
        k = s.uncertainty_scale
        est.pose, est.lateral_source = fused.pose, fused.source
        est.sigma = Pose(fused.sigma.depth_mm * k, fused.sigma.offset_mm * k, fused.sigma.yaw_deg * k)
        if not good_l or not good_r:
            est.width_mm = lm_width if not (good_l or good_r) else est.width_mm
        est.height_mm = 0.5 * ((lm_z[0] - lm_z[3]) + (lm_z[1] - lm_z[2]))
        est.bottom_z_mm = 0.5 * (lm_z[2] + lm_z[3])

        # Study-style reference regions on the same pixels: a second yaw and depth.
        # (inlier points only: the regions check the plane's yaw and depth against where the solid parts are)
        reg = fm.region_at(cells, s.reference_region_shrink_mm + s.face_mask_margin_px * mm_px)
        reg = np.where(line.inlier_mask, reg, -1)
        est.regions, est.regions_used = _regions_estimate(reg, px, py, fused.centre_s, normal, rho, t, len(fm.region_names))

        if s.pnp_cross_check:
            sure = self.validity.sure_corner_confidence
            corner_sigma = [s.landmark_sigma_px if c >= sure else s.pnp_unsure_sigma_px
                            for c in np.asarray(landmarks.confidence, dtype=float).ravel().tolist()]
            est.pnp = solve_floor_pnp(pts, fm.corners_model(), frame.intrinsics, vehicle_from_camera,
                                      est.pose, s.landmark_sigma_px, corner_sigma_px=corner_sigma)
            est.pnp_failed = est.pnp is None
        if s.pattern_check:
            c2v = vehicle_from_camera.inverse()
            est.pattern = region_support(frame, fm, est.pose, c2v, inlier, s.min_valid_depth_mm, s.max_valid_depth_mm)
            est.above_top = above_top(frame, fm, est.pose, c2v, inlier, s.min_valid_depth_mm, s.max_valid_depth_mm)
            est.pockets = pocket_support(frame, fm, est.pose, c2v, inlier, s.min_valid_depth_mm,
                                         s.max_valid_depth_mm)
        s_left = est.left.s_mm if good_l else fused.centre_s + fm.width_mm / 2
        s_right = est.right.s_mm if good_r else fused.centre_s - fm.width_mm / 2
        est.neighbours = find_neighbours(frame, view, fm, normal, rho, s_left, s_right, mm_px,
                                         self.validity.neighbour_max_gap_mm, self.validity.neighbour_depth_window_mm)
        return est


def edge_confirmed(e: EdgeFit | None, v: ValiditySettings) -> bool:
    """An edge found in enough of the rows searched."""
    return e is not None and e.rows >= 3 and e.share >= v.min_edge_row_share


def edge_hidden(e: EdgeFit | None) -> bool:
    """An edge that cannot be seen: outside the image or behind something nearer in most rows."""
    return e is None or e.rows_searched == 0 or e.hidden_share >= 0.5


def quad_area(p: np.ndarray) -> float:
    """Signed area (shoelace) of TL, TR, BR, BL in image coordinates; positive for the right order."""
    (x0, y0), (x1, y1), (x2, y2), (x3, y3) = p.tolist()
    return 0.5 * ((x0 * y1 - x1 * y0) + (x1 * y2 - x2 * y1) + (x2 * y3 - x3 * y2) + (x3 * y0 - x0 * y3))


def _noise_clusters(u: np.ndarray, v: np.ndarray, block_px: float) -> np.ndarray:
    """A small integer id per pixel (integer u, v >= 0): its block of about one noise-correlation length."""
    b = max(block_px, 1.0)
    if b.is_integer():
        bu, bv = u // int(b), v // int(b)
    else:
        bu, bv = np.floor_divide(u, b).astype(np.int64), np.floor_divide(v, b).astype(np.int64)
    bu0, bv0 = int(bu.min()), int(bv.min())
    return (bu - bu0) * (int(bv.max()) - bv0 + 1) + (bv - bv0)


def _on_plane(view: ViewGeometry, pts: np.ndarray, normal: np.ndarray, rho: float) -> tuple[list[float], list[float]]:
    """Along-face coordinate and height of the landmark rays' intersections with the face plane."""
    P = view.points_on_plane(pts.tolist(), normal, rho)
    nx, ny = float(normal[0]), float(normal[1])
    return [-ny * x + nx * y for x, y, _ in P], [z for _, _, z in P]  # along: . tangent(normal)


def _regions_estimate(reg: np.ndarray, px: np.ndarray, py: np.ndarray, centre_s: float, normal: np.ndarray,
                      rho: float, t: np.ndarray, n_regions: int) -> tuple[Pose | None, int]:
    used = reg >= 0
    if np.count_nonzero(used) < 2:
        return None, 0
    ru = reg[used]
    counts = np.bincount(ru, minlength=n_regions)
    present = counts > 0
    if np.count_nonzero(present) < 2:
        return None, int(np.count_nonzero(present))
    mx = np.bincount(ru, weights=px[used], minlength=n_regions)[present] / counts[present]
    my = np.bincount(ru, weights=py[used], minlength=n_regions)[present] / counts[present]
    if np.ptp(my) < 1.0:
        return None, int(np.count_nonzero(present))
    # least-squares line x = a + b y through the region means (closed form: a handful of points)
    mx0, my0 = float(mx.sum()) / mx.size, float(my.sum()) / my.size
    dmy = my - my0
    b = float(dmy @ (mx - mx0) / (dmy @ dmy))
    a = mx0 - b * my0
    yaw = -math.atan(b)
    # Origin: the fused lateral position, moved onto this estimate's line.
    o = rho * normal + centre_s * t
    x_at = a + b * o[1]
    return Pose(float(x_at), float(o[1]), math.degrees(yaw)), int(np.count_nonzero(present))
