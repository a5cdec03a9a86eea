"""The validity checks: one small function per condition a VALID pose must meet.

Each check is ``(case, settings) -> Failure | None``: it reads the estimator's ``Evidence`` (with
the detector's landmarks and the request's expected pose, together a ``Case``), compares one
measurement with one threshold and returns a ``Failure`` naming itself and saying why, or None.
``CHECKS`` is their order in the verdict's detail; ``appliance.pose.validity.judge`` runs them.
A threshold a site tunes is a ``ValiditySettings`` field; a fixed one is a constant here.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from statistics import NormalDist

import numpy as np

from appliance.domain import Landmarks, Pose
from appliance.pose.evidence import EdgeEvidence, Evidence, PlaneEvidence
from appliance.pose.face import quad_area
from appliance.pose.pattern import RegionSupport
from appliance.pose.plane import LineFit
from appliance.pose.settings import ValiditySettings

# The plane residual may also reach this many expected noise sigmas at the face's distance.
PLANE_RESIDUAL_SIGMAS = 2.5
# A reference region, the band above the top or a fork pocket is judged only on this many seen points
# (of the 15 it samples): fewer is no evidence either way.
MIN_REGION_POINTS = 5
# The yaw check's Student-t tails use this many times the plane slope's effective degrees of freedom,
# minus one (0 would use the clusters only): the degrees of freedom its sigma estimate shows, measured from
# how much it scatters between consecutive frames of one approach (0.7-0.95 times the effective number,
# median 0.84; docs/notes/validity-robustness.md). Twice it matched the 95 % quantiles but left 3-5 sigma
# low draws valid.
SLOPE_DOF_FACTOR = 1.0
# The reference regions carry no covariance of their own: they may differ by this many times the
# disagreement limit of the fused pose's sigma.
REGIONS_SIGMA_FACTOR = 3.0
# A side edge not found, yet seen in this many rows, still measures a width worth comparing.
PARTIAL_EDGE_MIN_ROWS = 3
# The PnP and the reference regions' yaws may both lie this share of the yaw tolerance from the pose's yaw,
# on the same side: beyond it the nearer of them alone already puts the pose out of tolerance.
YAW_CONSENSUS_TOLERANCE_SHARE = 1.0
# A face with depth on less than validity.min_depth_coverage (a dark or shiny face: stereo dropouts) still counts
# from this share on, where its uncertainty fits well inside the tolerances (``depth_coverage``); below it there
# is hardly a plane to speak of.
SPARSE_DEPTH_MIN_COVERAGE = 0.05
# On such sparse faces the errors outrun the reported sigmas by this much more than on the others (95th percentile
# of |error| / sigma, set D seed 8819: depth 2.94 against 2.08, yaw 3.99 against 2.05): the depth and yaw
# uncertainty must fit the tolerances this many times over the check's own multiple.
SPARSE_DEPTH_DEPTH_WIDENING = 1.4
SPARSE_DEPTH_YAW_WIDENING = 2.0


@dataclass(frozen=True, slots=True)
class Case:
    """What validity judges: the estimator's evidence (with a pose), the detector's landmarks it was
    given, and the pose the request expects."""

    evidence: Evidence
    landmarks: Landmarks
    expected: Pose


@dataclass(frozen=True, slots=True)
class Failure:
    name: str  # the check's name, as in ``DetectionResult.failed_checks``
    why: str   # one sentence with the measured value and its limit


Check = Callable[[Case, ValiditySettings], "Failure | None"]


def confidences(landmarks: Landmarks) -> list[float]:
    """The four detector confidences as plain floats."""
    return np.asarray(landmarks.confidence, dtype=float).ravel().tolist()


def tolerance_of(e: Evidence, depth_mm: float) -> tuple[float, float, float]:
    """Depth, offset (mm) and yaw (degrees) tolerance of the carrier type at this depth."""
    dp, op, yd = e.face.tolerance
    return abs(depth_mm) * dp / 100.0, abs(depth_mm) * op / 100.0, yd


def student_t_multiplier(z: float, dof: float) -> float:
    """The Student-t quantile (``dof`` degrees of freedom) with the tail probability of the normal
    quantile ``z``: how many estimated sigmas give the confidence that ``z`` true sigmas would.
    Cornish-Fisher expansion: within 3 % of the exact quantile from 10 degrees of freedom on
    (z = 3: 3.96 for 10, exact 4.09), lower by up to 12 % below that, still far above z."""
    nu = max(float(dof), 1.0)
    z2 = z * z
    g1 = (z2 + 1.0) * z / 4.0
    g2 = ((5.0 * z2 + 16.0) * z2 + 3.0) * z / 96.0
    g3 = (((3.0 * z2 + 19.0) * z2 + 17.0) * z2 - 15.0) * z / 384.0
    g4 = ((((79.0 * z2 + 776.0) * z2 + 1482.0) * z2 - 1920.0) * z2 - 945.0) * z / 92160.0
    return z + g1 / nu + g2 / nu ** 2 + g3 / nu ** 3 + g4 / nu ** 4


def plane_multiplier(fit: LineFit | None, sigmas: float) -> float:
    """Sigmas for depth: the plane's covariance rests on a few noise clusters when the face is small or
    far, so its standardised error has Student-t tails, not normal ones."""
    return student_t_multiplier(sigmas, fit.n_clusters - 2) if fit is not None and fit.n_clusters else sigmas


def yaw_multiplier(fit: LineFit | None, sigmas: float, slope_dof_factor: float = SLOPE_DOF_FACTOR) -> float:
    """Sigmas for yaw: the slope rests mostly on the clusters at the face's ends, fewer degrees of freedom still."""
    u_plane = plane_multiplier(fit, sigmas)
    if slope_dof_factor > 0 and fit is not None and fit.slope_dof > 0:
        return max(u_plane, student_t_multiplier(sigmas, slope_dof_factor * fit.slope_dof - 1))
    return u_plane


# Below this share of inliers the truncation widening stops growing: a plane so cut off fails plane_inliers.
MIN_TRUNCATED_SHARE = 0.05
_NORMAL = NormalDist()


def inlier_band_widening(plane: PlaneEvidence | None) -> float:
    """How much wider than the plane's residuals say its sigmas are when only ``visible_inlier_share`` of the
    visible face lies in the inlier band: the fit saw the central slice of the noise, whose variance is the
    truncated normal's, 1 - 2 c phi(c) / share of the whole for a band of c sigmas (share = 2 Phi(c) - 1).
    A face noisier than the noise model (harsh light) loses a third of its points to the band and its sigma
    to it: 1.51 at 80 %, 1.27 at 90 %, 1 with every visible point an inlier."""
    share = plane.visible_inlier_share if plane is not None else 1.0
    if not share < 1.0:
        return 1.0
    share = max(share, MIN_TRUNCATED_SHARE)
    c = _NORMAL.inv_cdf(0.5 + share / 2.0)
    return 1.0 / math.sqrt(1.0 - 2.0 * c * _NORMAL.pdf(c) / share)


def _width_tolerance(e: Evidence, v: ValiditySettings) -> float:
    return max(v.face_width_tolerance_mm, e.face.width_mm * v.face_width_tolerance_pct / 100.0)


def _height_tolerance(e: Evidence, v: ValiditySettings) -> float:
    return max(v.face_height_tolerance_mm, e.face.height_mm * v.face_height_tolerance_pct / 100.0)


# --- the detector's corners -------------------------------------------------------------------------

def landmark_confidence(c: Case, v: ValiditySettings) -> Failure | None:
    """Every corner has at least ``min_landmark_confidence`` (a site's floor; none by default)."""
    weakest = min(confidences(c.landmarks))
    if weakest < v.min_landmark_confidence:
        return Failure("landmark_confidence", f"landmark confidence {weakest:.2f} < {v.min_landmark_confidence:g}")
    return None


def sure_corners(c: Case, v: ValiditySettings) -> Failure | None:
    """At least ``min_sure_corners`` corners the detector is sure of: two bound the side the pose rests on."""
    corners = c.evidence.corners
    if corners.sure < v.min_sure_corners:
        return Failure("sure_corners", f"{corners.sure} landmark(s) with confidence >= {corners.sure_confidence:g}, "
                                       f"fewer than {v.min_sure_corners}: the detector has not seen the face's shape")
    return None


def landmark_geometry(c: Case, v: ValiditySettings) -> Failure | None:
    """The corners are in TL, TR, BR, BL order, convex, and at least ``min_quad_area_px`` large."""
    pts = np.asarray(c.landmarks.points, dtype=float)
    tl, tr, br, bl = q = pts.tolist()
    if not (tl[0] < tr[0] and bl[0] < br[0] and tl[1] < bl[1] and tr[1] < br[1]):
        return Failure("landmark_geometry", "landmarks are not in TL, TR, BR, BL order")
    # Convex with consistent (clockwise in image coordinates) turning at every corner.
    cross = []
    for i in range(4):
        a, b, d = q[i], q[(i + 1) % 4], q[(i + 2) % 4]
        cross.append((b[0] - a[0]) * (d[1] - b[1]) - (b[1] - a[1]) * (d[0] - b[0]))
    if not all(x > 0 for x in cross):
        return Failure("landmark_geometry", "landmark quadrilateral is not convex")
    area = quad_area(pts)
    if area < v.min_quad_area_px:
        return Failure("landmark_geometry", f"landmark quadrilateral is only {area:.0f} px^2")
    return None


# --- depth evidence of a face plane -------------------------------------------------------------------

def depth_coverage(c: Case, v: ValiditySettings) -> Failure | None:
    """Depth on at least ``min_depth_coverage`` of the solid face, or a sparse face whose pose needs no more:
    a dark or shiny face leaves stereo dropouts, and then the errors of its depth and yaw outrun their sigmas
    (SPARSE_DEPTH_*_WIDENING), so such a face counts from SPARSE_DEPTH_MIN_COVERAGE on only where its depth
    and yaw uncertainty, widened by that, still fit their tolerances. The face is the requested carrier's by
    every other check; the coverage only asks whether its pose is measured well enough."""
    e = c.evidence
    share = e.plane.depth_coverage
    if share >= v.min_depth_coverage:
        return None
    why = f"depth on {share:.0%} of the face < {v.min_depth_coverage:.0%}"
    if share < SPARSE_DEPTH_MIN_COVERAGE:
        return Failure("depth_coverage", f"{why} and < {SPARSE_DEPTH_MIN_COVERAGE:.0%}")
    depth_tol, _, yaw_tol = tolerance_of(e, e.pose.depth_mm)
    depth_need = SPARSE_DEPTH_DEPTH_WIDENING * _uncertainty_need(e, "depth_mm", v)
    yaw_need = SPARSE_DEPTH_YAW_WIDENING * _uncertainty_need(e, "yaw_deg", v)
    if depth_need <= depth_tol and yaw_need <= yaw_tol:
        return None
    return Failure("depth_coverage", f"{why}, and on so sparse a face the depth and yaw need {depth_need:.1f} mm "
                                     f"and {yaw_need:.2f} deg of the {depth_tol:.1f} mm and {yaw_tol:.2f} deg "
                                     f"tolerances")


def plane_inliers(c: Case, v: ValiditySettings) -> Failure | None:
    """At least ``min_inlier_share`` of the visible face's depth points lie on the fitted plane."""
    share = c.evidence.plane.visible_inlier_share
    if share < v.min_inlier_share:
        return Failure("plane_inliers", f"plane inliers {share:.0%} of the visible face < {v.min_inlier_share:.0%}")
    return None


def occlusion(c: Case, v: ValiditySettings) -> Failure | None:
    """At most ``max_occluded_share`` of the face is hidden by something nearer."""
    share = c.evidence.plane.occluded_share
    if share > v.max_occluded_share:
        return Failure("occlusion", f"{share:.0%} of the face hidden by something nearer > {v.max_occluded_share:.0%}")
    return None


def plane_residual(c: Case, v: ValiditySettings) -> Failure | None:
    """The plane's inlier RMS is at most ``max_plane_residual_mm`` or PLANE_RESIDUAL_SIGMAS noise sigmas."""
    plane = c.evidence.plane
    max_rms = max(v.max_plane_residual_mm, PLANE_RESIDUAL_SIGMAS * plane.noise_mm)
    if plane.fit.rms_mm > max_rms:
        return Failure("plane_residual", f"plane residual {plane.fit.rms_mm:.1f} mm > {max_rms:.1f} mm")
    return None


def edges(c: Case, v: ValiditySettings) -> Failure | None:
    """Both side edges found; one is enough when the other cannot be seen (unless ``require_both_edges``)."""
    e: EdgeEvidence = c.evidence.edges
    found, hidden = e.found, e.hidden
    if not found:
        return Failure("edges", "no side edge found")
    if len(found) < 2 and (v.require_both_edges or not hidden):
        return Failure("edges", "only one side edge found" + ("" if hidden else ", the other one is in view"))
    return None


# --- the face's size against the catalogue --------------------------------------------------------------

def face_width(c: Case, v: ValiditySettings) -> Failure | None:
    """The width between the edges is the catalogue's, within the width tolerance. With one edge found,
    the other one seen in a few rows (PARTIAL_EDGE_MIN_ROWS) must not contradict it either: a wider
    face there is another carrier type (a mesh box's 835 mm base under a Euro pallet request)."""
    e = c.evidence
    fm, found, tol = e.face, e.edges.found, _width_tolerance(e, v)
    if len(found) == 2:
        if not (abs(e.size.width_mm - fm.width_mm) <= tol):
            return Failure("face_width", f"face width {e.size.width_mm:.0f} mm, catalogue {fm.width_mm:.0f} ± "
                                         f"{tol:.0f} mm")
        return None
    if len(found) != 1:
        return None
    left, right = e.edges.left, e.edges.right
    other = right if found[0] is left else left
    if other is None or other.rows < PARTIAL_EDGE_MIN_ROWS:
        return None
    width = left.s_mm - right.s_mm
    if abs(width - fm.width_mm) <= tol:
        return None
    side = "left" if other is left else "right"
    return Failure("face_width", f"face width {width:.0f} mm to the {side} edge seen in {other.rows} of "
                                 f"{other.rows_searched} rows, catalogue {fm.width_mm:.0f} ± {tol:.0f} mm")


def face_height(c: Case, v: ValiditySettings) -> Failure | None:
    """The height between the landmarks on the plane is the catalogue's, within the height tolerance."""
    e = c.evidence
    tol = _height_tolerance(e, v)
    if not (abs(e.size.height_mm - e.face.height_mm) <= tol):
        return Failure("face_height", f"face height {e.size.height_mm:.0f} mm, catalogue {e.face.height_mm:.0f} ± "
                                      f"{tol:.0f} mm")
    return None


def on_floor(c: Case, v: ValiditySettings) -> Failure | None:
    """The face's bottom landmarks lie on the floor, within the height tolerance."""
    e = c.evidence
    tol = _height_tolerance(e, v)
    if not (abs(e.size.bottom_z_mm) <= tol):
        return Failure("on_floor", f"face bottom {e.size.bottom_z_mm:.0f} mm above the floor (± {tol:.0f} mm)")
    return None


def face_top(c: Case, v: ValiditySettings) -> Failure | None:
    """With one edge hidden nothing measured the width, so the face must at least end at its top: at most
    ``one_edge_max_above_top`` of the band above it on the face plane. Asked only where a taller type could
    be there: the estimator samples no band for the catalogue's tallest type (a stacked box above it)."""
    e = c.evidence
    top = e.pattern.above_top
    if len(e.edges.found) != 1 or top is None or top.seen < MIN_REGION_POINTS \
            or not top.on_face_share > v.one_edge_max_above_top:
        return None
    return Failure("face_top", f"the face continues above its top edge ({top.seen - top.behind} of {top.seen} points "
                               f"on the plane > {v.one_edge_max_above_top:.0%}) and one side edge is hidden: a taller "
                               f"carrier of another type?")


def _judged(e: Evidence, r: RegionSupport) -> tuple[RegionSupport, str]:
    """The points of a region or pocket a check judges, and what it left out: with both edges found the width
    has confirmed the type, so only what all of its variants agree on counts (a one-way pallet's narrower
    block, a mesh box's wider foot); with one edge hidden every point counts, since a wider type is possible."""
    if len(e.edges.found) != 2 or not r.varying_seen:
        return r, ""
    return r.steady(), f", {r.varying_seen} where the variants differ left out"


def face_pattern(c: Case, v: ValiditySettings) -> Failure | None:
    """The catalogue's solid parts are where the pose puts them: at most ``max_region_behind_share`` of a
    reference region's points (``_judged``) lie behind the face."""
    for region in c.evidence.pattern.regions:
        r, left_out = _judged(c.evidence, region)
        if r.seen >= MIN_REGION_POINTS and r.behind_share > v.max_region_behind_share:
            return Failure("face_pattern", f"reference region {r.name}: depth behind the face at {r.behind} of "
                                           f"{r.seen} points{left_out} (> {v.max_region_behind_share:.0%}); another "
                                           f"carrier type?")
    return None


def face_pockets(c: Case, v: ValiditySettings) -> Failure | None:
    """The fork pockets are open where the pose puts them: at most ``max_pocket_solid_share`` of a pocket's
    points (``_judged``) on the face plane."""
    for pocket in c.evidence.pattern.pockets:
        r, left_out = _judged(c.evidence, pocket)
        if r.seen >= MIN_REGION_POINTS and r.on_face_share > v.max_pocket_solid_share:
            return Failure("face_pockets", f"fork pocket {r.name}: depth on the face plane at {r.seen - r.behind} of "
                                           f"{r.seen} points{left_out} (> {v.max_pocket_solid_share:.0%}); another "
                                           f"carrier type, or the pocket is blocked?")
    return None


# --- independent estimates agree ---------------------------------------------------------------------

def pnp_agreement(c: Case, v: ValiditySettings) -> Failure | None:
    """The corners' PnP pose agrees with the depth pose within ``max_disagreement_*`` or
    ``disagreement_sigmas`` combined sigmas; PnP finding no pose at all is no confirmation."""
    e = c.evidence
    if e.pnp is None:
        return None
    if e.pnp.result is None:
        return Failure("pnp_agreement", "landmark PnP found no pose from these corners")
    k, ps, sigma = v.disagreement_sigmas, e.pnp.result.sigma, e.sigma
    d = e.pnp.result.pose.minus(e.pose)
    lim_x = max(v.max_disagreement_mm, k * math.hypot(ps.depth_mm, sigma.depth_mm))
    lim_y = max(v.max_disagreement_mm, k * math.hypot(ps.offset_mm, sigma.offset_mm))
    lim_a = max(v.max_disagreement_deg, k * math.hypot(ps.yaw_deg, sigma.yaw_deg))
    if abs(d.depth_mm) > lim_x or abs(d.offset_mm) > lim_y or abs(d.yaw_deg) > lim_a:
        return Failure("pnp_agreement", f"landmark PnP differs by {d.depth_mm:+.0f} mm, {d.offset_mm:+.0f} mm, "
                                        f"{d.yaw_deg:+.1f} deg (limits {lim_x:.0f}, {lim_y:.0f}, {lim_a:.1f})")
    return None


def regions_agreement(c: Case, v: ValiditySettings) -> Failure | None:
    """The reference regions' depth and yaw agree with the pose within ``max_disagreement_*`` or
    REGIONS_SIGMA_FACTOR times ``disagreement_sigmas`` of the pose's sigma without the camera's
    systematic part (both come from the same depth, which a scale error moves alike)."""
    e = c.evidence
    if e.regions is None or e.regions.pose is None:
        return None
    d, k, sd = e.regions.pose.minus(e.pose), v.disagreement_sigmas, without_camera(e)
    if abs(d.depth_mm) > max(v.max_disagreement_mm, k * REGIONS_SIGMA_FACTOR * sd.depth_mm) \
            or abs(d.yaw_deg) > max(v.max_disagreement_deg, k * REGIONS_SIGMA_FACTOR * sd.yaw_deg):
        return Failure("regions_agreement", f"reference regions differ by {d.depth_mm:+.0f} mm, {d.yaw_deg:+.1f} deg")
    return None


def yaw_consensus(c: Case, v: ValiditySettings) -> Failure | None:
    """The corners' PnP yaw (no depth at all) and the reference regions' yaw do not both lie on the same side
    of the pose's yaw, the nearer of them more than YAW_CONSENSUS_TOLERANCE_SHARE of the yaw tolerance away.
    Either alone may differ by ``max_disagreement_deg``, its own noise: PnP's yaw sigma is degrees at a
    distance, overstated so that a sigma test cannot see a wrong plane yaw. Both on one side is the plane's
    error unless both are wrong the same way: the truth then lies at least as far as the nearer of them."""
    e = c.evidence
    if e.pnp is None or e.pnp.result is None or e.regions is None or e.regions.pose is None:
        return None
    d_pnp = e.pnp.result.pose.minus(e.pose).yaw_deg
    d_regions = e.regions.pose.minus(e.pose).yaw_deg
    if d_pnp * d_regions <= 0:
        return None
    nearer = min(abs(d_pnp), abs(d_regions))
    limit = YAW_CONSENSUS_TOLERANCE_SHARE * tolerance_of(e, e.pose.depth_mm)[2]
    if nearer <= limit:
        return None
    return Failure("yaw_consensus", f"landmark PnP ({d_pnp:+.2f} deg) and reference regions ({d_regions:+.2f} deg) "
                                    f"both put the yaw more than {limit:.2f} deg (the yaw tolerance) from the pose's "
                                    f"on the same side")


# --- honest uncertainty: every element well inside its tolerance -----------------------------------------

def _uncertainty(name: str, sd: float, t: float, unit: str, k: float, why_more: str = "") -> Failure | None:
    if k * sd <= t:
        return None
    return Failure(f"{name}_uncertainty", f"{name} uncertainty {sd:.2f} {unit} x {k:.2f} > tolerance {t:.2f} {unit}"
                   + why_more)


def without_camera(e: Evidence) -> Pose:
    """The pose's sigma less the camera's systematic part (``Evidence.camera_sigma``): what the residuals saw."""
    cam = e.camera_sigma
    if cam is None:
        return e.sigma

    def less(total: float, part: float) -> float:
        return math.sqrt(max(total * total - part * part, 0.0))
    return Pose(less(e.sigma.depth_mm, cam.depth_mm), less(e.sigma.offset_mm, cam.offset_mm),
                less(e.sigma.yaw_deg, cam.yaw_deg))


def _widened(e: Evidence, element: str, k_residual: float, k: float) -> float:
    """How many total sigmas of ``element`` the check asks for: ``k_residual`` (Student-t widened) of the part
    the residuals saw, ``k`` of the camera's systematic part, whose sigma is known rather than estimated."""
    total = getattr(e.sigma, element)
    cam = getattr(e.camera_sigma, element) if e.camera_sigma is not None else 0.0
    if not total > 0:
        return k_residual
    return math.hypot(k_residual * getattr(without_camera(e), element), k * cam) / total


def _cut_off(e: Evidence, widening: float) -> str:
    """Why the residuals' part counts wider: the inlier band cut the face's noise off."""
    if not widening > 1.0:
        return ""
    return (f" (the residuals' part x {widening:.2f}: {e.plane.visible_inlier_share:.0%} of the visible face in the "
            f"inlier band)")


def _sigmas_asked(e: Evidence, element: str, v: ValiditySettings) -> float:
    """How many total sigmas of ``element`` ("depth_mm" or "yaw_deg") its uncertainty check asks to fit in
    the tolerance: ``uncertainty_sigmas``, the residuals' part Student-t widened (``plane_multiplier``,
    ``yaw_multiplier``) and widened for the noise the inlier band cut off (``inlier_band_widening``), the
    camera's systematic part not (``_widened``)."""
    fit = e.plane.fit if e.plane else None
    tails = plane_multiplier if element == "depth_mm" else yaw_multiplier
    band = inlier_band_widening(e.plane)
    return _widened(e, element, band * tails(fit, v.uncertainty_sigmas), v.uncertainty_sigmas)


def _uncertainty_need(e: Evidence, element: str, v: ValiditySettings) -> float:
    """What ``depth_uncertainty`` or ``yaw_uncertainty`` asks to fit in the tolerance, in mm or degrees."""
    return _sigmas_asked(e, element, v) * getattr(e.sigma, element)


def depth_uncertainty(c: Case, v: ValiditySettings) -> Failure | None:
    """``uncertainty_sigmas`` depth sigmas fit in the depth tolerance; the residuals' part Student-t widened
    (``plane_multiplier``) and widened for the noise the inlier band cut off (``inlier_band_widening``), the
    camera's systematic part not (``_widened``)."""
    e = c.evidence
    return _uncertainty("depth", e.sigma.depth_mm, tolerance_of(e, e.pose.depth_mm)[0], "mm",
                        _sigmas_asked(e, "depth_mm", v), _cut_off(e, inlier_band_widening(e.plane)))


def offset_uncertainty(c: Case, v: ValiditySettings) -> Failure | None:
    """``uncertainty_sigmas`` offset sigmas fit in the offset tolerance."""
    e = c.evidence
    return _uncertainty("offset", e.sigma.offset_mm, tolerance_of(e, e.pose.depth_mm)[1], "mm", v.uncertainty_sigmas,
                        _sides_in_view(e.edges))


def yaw_uncertainty(c: Case, v: ValiditySettings) -> Failure | None:
    """``uncertainty_sigmas`` yaw sigmas fit in the yaw tolerance; the residuals' part Student-t widened
    (``yaw_multiplier``) and for the noise the inlier band cut off (``inlier_band_widening``), the camera's
    systematic part not."""
    e = c.evidence
    return _uncertainty("yaw", e.sigma.yaw_deg, tolerance_of(e, e.pose.depth_mm)[2], "deg",
                        _sigmas_asked(e, "yaw_deg", v), _cut_off(e, inlier_band_widening(e.plane)))


def edge_agreement(c: Case, v: ValiditySettings) -> Failure | None:
    """Two edges whose distance differs from the catalogue width: one is off, and the centre with it by
    half the difference, whatever the rows' scatter says; that half is at most ``max_width_offset_share``
    of the offset tolerance."""
    e = c.evidence
    if len(e.edges.found) != 2:
        return None
    half = abs(e.size.width_mm - e.face.width_mm) / 2.0
    limit = v.max_width_offset_share * tolerance_of(e, e.pose.depth_mm)[1]
    if half <= limit:
        return None
    return Failure("edge_agreement", f"the edges are {e.size.width_mm:.1f} mm apart, catalogue {e.face.width_mm:.0f} "
                                     f"mm: the centre may be {half:.1f} mm off > {limit:.1f} mm")


def _sides_in_view(e: EdgeEvidence) -> str:
    """Why an edge is less sure than its rows' scatter: the carrier's side in view beyond it."""
    seen = [f"{name} side {x.side_view_mm:.0f} mm" for name, x in (("left", e.left), ("right", e.right))
            if x is not None and x.side_view_mm > 0]
    return f" (in view beyond the edge: {', '.join(seen)})" if seen else ""


# --- the requested carrier, not its neighbour ------------------------------------------------------------

def second_carrier(c: Case, v: ValiditySettings) -> Failure | None:
    """No carrier beside the one found is within ``min_separation_mm`` as close to the expected position."""
    pose, expected = c.evidence.pose, c.expected
    ours = math.hypot(pose.depth_mm - expected.depth_mm, pose.offset_mm - expected.offset_mm)
    why = []
    for nb in c.evidence.neighbours:
        theirs = math.hypot(float(nb.centre_xy[0]) - expected.depth_mm, float(nb.centre_xy[1]) - expected.offset_mm)
        if theirs < ours + v.min_separation_mm:
            side = "left" if nb.side > 0 else "right"
            why.append(f"a carrier {nb.gap_mm:.0f} mm to the {side} is {theirs:.0f} mm from the expected position, "
                       f"the one found {ours:.0f} mm")
    return Failure("second_carrier", "; ".join(why)) if why else None


CHECKS: tuple[Check, ...] = (
    landmark_confidence, sure_corners, landmark_geometry,
    depth_coverage, plane_inliers, occlusion, plane_residual, edges,
    face_width, face_height, on_floor, face_top, face_pattern, face_pockets,
    pnp_agreement, regions_agreement, yaw_consensus,
    depth_uncertainty, offset_uncertainty, yaw_uncertainty, edge_agreement,
    second_carrier,
)
