"""Pose of the carrier from its landmarks, the aligned depth, the camera model and the catalogue.

Evidence, all gathered on the region of the landmark quadrilateral only:

- the front-face plane, fitted robustly (RANSAC + weighted least squares) to the depth
  points of the face's *solid* parts (catalogue parts minus mesh, shrunk away from holes):
  yaw and depth, with their covariance;
- the face's left and right edges on depth and colour (sub-pixel): the lateral position;
- the study's reference regions (mean depth per region): yaw and depth again;
- perspective-n-point of the four corners with the floor constraint: a pose that uses no
  depth at all;
- the depth where the pose puts the catalogue's solid parts and fork pockets;
- a look beside the face for a second carrier.

``estimate`` only runs these steps in order and collects their results in one ``Evidence``
record; ``fuse`` combines plane and edges into the reported pose and its one-sigma
uncertainty. The estimator reads no validity setting: nothing here decides VALID.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass, replace
from typing import TYPE_CHECKING

import numpy as np

from appliance.catalogue import CarrierType
from appliance.domain import Landmarks, Pose, RGBDFrame
from appliance.geometry import RigidTransform
from appliance.pose.edges import EdgeParams, refine_edges, tangent, with_side_in_view
from appliance.pose.evidence import (CornerEvidence, EdgeEvidence, Evidence, FaceSize, PatternEvidence, PlaneEvidence,
                                     PnPEvidence, PoseFailure, RegionsEvidence)
from appliance.pose.face import FaceModel, ViewGeometry, apply_h_grid, face_model, homography, quad_area
from appliance.pose.fuse import Fused, camera_systematic, fuse, in_quadrature
from appliance.pose.neighbours import Neighbour, find_neighbours, solid_levels
from appliance.pose.pattern import above_top, pocket_support, region_support
from appliance.pose.plane import LineWindow, evenly_spaced, fit_face_line
from appliance.pose.pnp import solve_floor_pnp
from appliance.pose.settings import PoseSettings
from appliance.pose.stats import median

if TYPE_CHECKING:  # annotation only: the envelope protocol lives with validity, which judges against it
    from appliance.pose.validity import EnvelopeLike

# Seed of the RANSAC sampler: the same frame gives the same pose.
RANSAC_SEED = 0
# The face's bounding box is sampled on a grid of at most this many pixels: bounds the time on near carriers.
MAX_GRID_PIXELS = 12000
# Face pixels keep this far from every hole and border of the solid face, so that landmark error and
# depth edge blur do not pull in background (on top of pose.reference_region_shrink_mm for regions).
FACE_MASK_MARGIN_PX = 2.0
# At most this many face points go into the plane fit (evenly subsampled): bounds its time.
PLANE_MAX_POINTS = 4000
# Fewer face points than this give no plane worth fitting.
MIN_FACE_POINTS = 8
# Plane inlier band: the larger of this distance and PLANE_INLIER_SIGMAS expected noise sigmas, mm.
PLANE_INLIER_MM = 12.0
PLANE_INLIER_SIGMAS = 3.0
# Edge search (appliance.pose.edges): this far either side of each predicted edge, mm; in at most this many rows.
EDGE_SEARCH_MM = 40.0
EDGE_MAX_ROWS = 24
# Share of pixels either side of a row's depth edge that must be off / on the plane for the row to count.
EDGE_MIN_SCORE = 0.8
# The colour edge is looked for this far either side of the depth edge (stereo edges are fattened), pixels.
EDGE_COLOUR_SEARCH_PX = 3
# Smallest colour step (sum of |R|, |G|, |B| differences) taken as the colour edge; below it the depth edge is used.
EDGE_MIN_COLOUR_STEP = 12.0
# Uncertainty an edge keeps however many rows agree (systematic edge bias), pixels.
EDGE_SIGMA_FLOOR_PX = 0.35


@dataclass(slots=True)
class _FaceSamples:
    """Depth points on the solid face inside the landmarks (grid pixels, their depth and floor position)."""

    ui: np.ndarray
    vi: np.ndarray
    d: np.ndarray        # camera depth, mm
    px: np.ndarray       # vehicle x, mm
    py: np.ndarray       # vehicle y, mm
    cells: np.ndarray    # face-map cell of each point (region lookups)
    depth_coverage: float


class PoseEstimator:
    def __init__(self, settings: PoseSettings | None = None) -> None:
        self.settings = settings or PoseSettings()
        self._pair_draws = np.random.default_rng(RANSAC_SEED).random((self.settings.plane_ransac_iterations, 2))
        # Face heights of the catalogue's types (``prepare``); None: not known, any type may be taller.
        self._face_heights: tuple[float, ...] | None = None

    def prepare(self, carriers: Iterable[CarrierType]) -> None:
        """Build the face models (and what the neighbour search derives from them) of these types
        now, at start-up: on first use they cost 1-13 ms, which would land on a PLC request. Their face
        heights say for which requests a taller type is possible at all (``_pattern``)."""
        carriers = list(carriers)
        for carrier in carriers:
            solid_levels(face_model(carrier))
        self._face_heights = tuple(c.face.height_mm for c in carriers)

    def taller_type_possible(self, fm: FaceModel) -> bool:
        """Whether the catalogue holds a type with a taller face than ``fm``'s (True before ``prepare``)."""
        return self._face_heights is None or any(h > fm.height_mm for h in self._face_heights)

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

    def inlier_mm(self, noise_mm: float) -> float:
        """Distance from the plane within which a depth point is on it."""
        return max(PLANE_INLIER_MM, PLANE_INLIER_SIGMAS * noise_mm)

    def estimate(self, frame: RGBDFrame, landmarks: Landmarks, carrier: CarrierType,
                 vehicle_from_camera: RigidTransform, *, face_side: int = 0,
                 window: LineWindow | None = None) -> Evidence:
        """``face_side`` +1 / -1: fit the plane to the left (model y > 0) / right half of the face only,
        where the corners of the other side are unsure (hidden behind something nearer). ``window``
        (``search_window``): where the face plane may lie; None searches every plane."""
        s = self.settings
        fm = face_model(carrier)
        pts = np.asarray(landmarks.points, dtype=float)
        conf = np.asarray(landmarks.confidence, dtype=float).ravel().tolist()  # four values: plain floats
        corners, hs, failure = _corner_evidence(fm, pts, conf, s.sure_corner_confidence)
        if failure is not None:
            return Evidence(fm, corners, failure)
        H, Hinv = hs
        view = ViewGeometry(frame.intrinsics, vehicle_from_camera)
        samples = self._face_samples(frame, fm, Hinv, pts, corners.mm_per_px, face_side, view)
        if isinstance(samples, PoseFailure):
            return Evidence(fm, corners, samples)
        plane = self._fit_plane(samples, window)
        if plane is None:
            return Evidence(fm, corners, PoseFailure.NO_FACE_PLANE_NEAR if window else PoseFailure.NO_FACE_PLANE)
        normal, rho = plane.fit.normal()
        inlier = self.inlier_mm(plane.noise_mm)
        edges = self._edges(frame, view, fm, H, normal, rho, inlier, corners.mm_per_px, carrier.length_mm)
        lm_s, lm_z = _on_plane(view, pts, normal, rho)
        fused = fuse(plane.fit, normal, rho, fm.width_mm, view.centre,
                     edges.left if edges.left_found else None, edges.right if edges.right_found else None,
                     sum(lm_s) / len(lm_s), s.landmark_sigma_px * corners.mm_per_px / 2.0)
        k = s.uncertainty_scale
        camera = camera_systematic(fused.pose, view.centre, frame.intrinsics.fx, s.depth_scale_sigma,
                                   s.disparity_offset_sigma_px)
        sigma = in_quadrature(Pose(fused.sigma.depth_mm * k, fused.sigma.offset_mm * k, fused.sigma.yaw_deg * k),
                              camera)
        regions = self._regions(fm, samples, plane, normal, rho, fused.centre_s, corners.mm_per_px)
        pnp = self._pnp(frame, fm, pts, conf, vehicle_from_camera, fused.pose) if s.pnp_cross_check else None
        return Evidence(fm, corners, pose=fused.pose, sigma=sigma, camera_sigma=camera, lateral_source=fused.source,
                        plane=plane,
                        edges=edges, size=_face_size(edges, lm_s, lm_z), regions=regions, pnp=pnp,
                        pattern=self._pattern(frame, fm, fused.pose, vehicle_from_camera, inlier),
                        neighbours=_neighbours(frame, view, fm, normal, rho, edges, fused, corners.mm_per_px))

    def _face_samples(self, frame: RGBDFrame, fm: FaceModel, Hinv: np.ndarray, pts: np.ndarray, mm_px: float,
                      face_side: int, view: ViewGeometry) -> _FaceSamples | PoseFailure:
        """Depth points on a grid over the quadrilateral's bounding box (clipped to the image) where the
        catalogue says the face is solid; ``face_side`` keeps one half of it."""
        s = self.settings
        img_h, img_w = frame.depth.shape
        corners = pts.tolist()
        us, vs = [c[0] for c in corners], [c[1] for c in corners]
        u0, v0 = max(math.floor(min(us)), 0), max(math.floor(min(vs)), 0)
        u1, v1 = min(math.ceil(max(us)) + 1, img_w), min(math.ceil(max(vs)) + 1, img_h)
        if u1 <= u0 or v1 <= v0:
            return PoseFailure.OUTSIDE_IMAGE
        stride = max(1, int(math.ceil(math.sqrt((u1 - u0) * (v1 - v0) / MAX_GRID_PIXELS))))
        cols, rows = np.arange(u0, u1, stride), np.arange(v0, v1, stride)
        fy, fz = apply_h_grid(Hinv, cols, rows)
        cells = fm.cell_index(fy, fz)  # face-map cell of every grid pixel, for the solid and region lookups
        solid = fm.solid_at(cells, FACE_MASK_MARGIN_PX * mm_px)
        if face_side:
            solid &= fy * face_side > 0
        pick = np.flatnonzero(solid)
        if pick.size < MIN_FACE_POINTS:
            return PoseFailure.NO_SOLID_FACE
        vi, ui = rows[pick // cols.size], cols[pick % cols.size]
        d = frame.depth[vi, ui] * frame.depth_scale_mm
        ok = (d >= s.min_valid_depth_mm) & (d <= s.max_valid_depth_mm)
        coverage = np.count_nonzero(ok) / ok.size
        pick, ui, vi, d = pick[ok], ui[ok], vi[ok], d[ok]
        if d.size > PLANE_MAX_POINTS:
            keep = evenly_spaced(d.size, PLANE_MAX_POINTS)
            pick, ui, vi, d = pick[keep], ui[keep], vi[keep], d[keep]
        if d.size < MIN_FACE_POINTS:
            return PoseFailure.TOO_FEW_DEPTH
        px, py = view.floor_xy(ui.astype(np.float64), vi.astype(np.float64), d)  # heights are not needed
        return _FaceSamples(ui, vi, d, px, py, cells[pick], coverage)

    def _fit_plane(self, f: _FaceSamples, window: LineWindow | None) -> PlaneEvidence | None:
        """The face plane through the samples, and how the face points lie about it."""
        noise = self.noise_mm(median(f.d))
        inlier = self.inlier_mm(noise)
        line = fit_face_line(f.px, f.py, f.d, inlier_mm=inlier, pair_draws=self._pair_draws,
                             clusters=_noise_clusters(f.ui, f.vi, self.settings.depth_noise_correlation_px),
                             window=window)
        if line is None:
            return None
        normal, rho = line.normal()
        # Points well in front of the plane are hidden by something nearer (occluder): they neither
        # support nor contradict the face. Points behind it, where the face should be solid, contradict it.
        occluded = f.px * normal[0] + f.py * normal[1] - rho < -inlier
        n_occluded = int(np.count_nonzero(occluded))
        n_vis = occluded.size - n_occluded
        return PlaneEvidence(line, noise, f.depth_coverage, int(f.d.size), n_occluded / occluded.size,
                             line.n_inliers / n_vis if n_vis else 0.0)

    def _edges(self, frame: RGBDFrame, view: ViewGeometry, fm: FaceModel, H: np.ndarray, normal: np.ndarray,
               rho: float, inlier: float, mm_px: float, length_mm: float) -> EdgeEvidence:
        """The side edges on depth and colour, each widened by the bias its side of the carrier in view can give."""
        s = self.settings
        params = EdgeParams(search_mm=EDGE_SEARCH_MM, on_plane_mm=inlier, min_score=EDGE_MIN_SCORE,
                            colour_search_px=EDGE_COLOUR_SEARCH_PX, min_colour_step=EDGE_MIN_COLOUR_STEP,
                            sigma_floor_px=EDGE_SIGMA_FLOOR_PX, max_rows=EDGE_MAX_ROWS)
        left, right = refine_edges(frame, view, fm, H, normal, rho, mm_px, params)
        if s.edge_side_view_px > 0:
            side = (normal, rho, view.centre[:2], length_mm, mm_px, s.edge_side_view_px)
            left, right = with_side_in_view(left, 1, *side), with_side_in_view(right, -1, *side)
        return EdgeEvidence(left, right)

    def _regions(self, fm: FaceModel, f: _FaceSamples, plane: PlaneEvidence, normal: np.ndarray, rho: float,
                 centre_s: float, mm_px: float) -> RegionsEvidence:
        """Study-style reference regions on the plane's inlier points: a second yaw and depth."""
        reg = fm.region_at(f.cells, self.settings.reference_region_shrink_mm + FACE_MASK_MARGIN_PX * mm_px)
        reg = np.where(plane.fit.inlier_mask, reg, -1)
        pose, used = _regions_estimate(reg, f.px, f.py, centre_s, normal, rho, tangent(normal), len(fm.region_names))
        return RegionsEvidence(pose, used)

    def _pnp(self, frame: RGBDFrame, fm: FaceModel, pts: np.ndarray, conf: list[float],
             vehicle_from_camera: RigidTransform, start: Pose) -> PnPEvidence:
        """The pose from the four corners alone; corners the detector is unsure of weigh little."""
        s = self.settings
        corner_sigma = [s.landmark_sigma_px if c >= s.sure_corner_confidence else s.pnp_unsure_sigma_px for c in conf]
        return PnPEvidence(solve_floor_pnp(pts, fm.corners_model(), frame.intrinsics, vehicle_from_camera, start,
                                           s.landmark_sigma_px, corner_sigma_px=corner_sigma))

    def _pattern(self, frame: RGBDFrame, fm: FaceModel, pose: Pose, vehicle_from_camera: RigidTransform,
                 inlier: float) -> PatternEvidence:
        """Depth where the pose puts the reference regions, the band above the top edge and the fork pockets.
        The band only tells a taller type's front from this one's, so it is sampled only where the catalogue
        holds a taller type: above the tallest, it is a stacked carrier or a flush load."""
        s = self.settings
        c2v = vehicle_from_camera.inverse()
        depth = (inlier, s.min_valid_depth_mm, s.max_valid_depth_mm)
        top = above_top(frame, fm, pose, c2v, *depth) if self.taller_type_possible(fm) else None
        return PatternEvidence(tuple(region_support(frame, fm, pose, c2v, *depth)), top,
                               tuple(pocket_support(frame, fm, pose, c2v, *depth)))


def _corner_evidence(fm: FaceModel, pts: np.ndarray, conf: list[float], sure_confidence: float
                     ) -> tuple[CornerEvidence, tuple[np.ndarray, np.ndarray] | None, PoseFailure | None]:
    """What the four corners give before any depth: their area, the face's scale and the image-from-face
    homography with its inverse."""
    sure = sum(c >= sure_confidence for c in conf)
    (tl, tr, br, bl) = corners = pts.tolist()  # plain floats for the few per-corner sums below
    if not all(math.isfinite(c) for p in corners for c in p):
        return CornerEvidence(sure=sure, sure_confidence=sure_confidence), None, PoseFailure.LANDMARKS_NOT_FINITE
    unscaled = CornerEvidence(quad_area(pts), sure=sure, sure_confidence=sure_confidence)
    try:
        H = homography(fm.corners_yz(), pts)
        Hinv = np.linalg.inv(H)
    except np.linalg.LinAlgError:
        return unscaled, None, PoseFailure.NO_HOMOGRAPHY
    width_px = 0.5 * (math.hypot(tr[0] - tl[0], tr[1] - tl[1]) + math.hypot(br[0] - bl[0], br[1] - bl[1]))
    if width_px < 2:
        return unscaled, None, PoseFailure.QUAD_TOO_SMALL
    return replace(unscaled, mm_per_px=fm.width_mm / width_px), (H, Hinv), None


def _face_size(edges: EdgeEvidence, lm_s: list[float], lm_z: list[float]) -> FaceSize:
    """Width between the edges found (between the landmarks when neither is; unmeasured with one), height and
    bottom from the landmarks on the plane."""
    if edges.left_found and edges.right_found:
        width = edges.left.s_mm - edges.right.s_mm
    elif not (edges.left_found or edges.right_found):
        width = 0.5 * ((lm_s[0] - lm_s[1]) + (lm_s[3] - lm_s[2]))
    else:
        width = math.nan
    return FaceSize(width, 0.5 * ((lm_z[0] - lm_z[3]) + (lm_z[1] - lm_z[2])), 0.5 * (lm_z[2] + lm_z[3]))


def _neighbours(frame: RGBDFrame, view: ViewGeometry, fm: FaceModel, normal: np.ndarray, rho: float,
                edges: EdgeEvidence, fused: Fused, mm_px: float) -> tuple[Neighbour, ...]:
    """Second carrier faces beside the found one, beyond its edges (or where the catalogue width puts them)."""
    s_left = edges.left.s_mm if edges.left_found else fused.centre_s + fm.width_mm / 2
    s_right = edges.right.s_mm if edges.right_found else fused.centre_s - fm.width_mm / 2
    return tuple(find_neighbours(frame, view, fm, normal, rho, s_left, s_right, mm_px))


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
