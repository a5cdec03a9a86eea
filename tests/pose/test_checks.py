"""Each validity check on its own: the evidence of a valid frame passes it, the same evidence with one
measurement moved past that check's threshold fails it (and only it), with a reason naming the value."""

from __future__ import annotations

import math
import sys
from dataclasses import replace

import numpy as np
import pytest
from scene import CALIBRATED, Placed, Scene, landmarks_of, render

from appliance.domain import DetectionRequest, Landmarks, Pose, ResultCode
from appliance.pipeline import Pipeline
from appliance.pose import checks
from appliance.pose.checks import CHECKS, Case, Failure
from appliance.pose.evidence import PnPEvidence, PoseFailure, RegionsEvidence
from appliance.pose.neighbours import Neighbour
from appliance.pose.oracle import OracleLandmarkDetector
from appliance.pose.pattern import RegionSupport
from appliance.pose.pnp import PnPResult
from appliance.pose.settings import ValiditySettings
from appliance.pose.validity import Envelope, detector_saw_no_carrier, judge, no_pose, shows_no_face

V = ValiditySettings()


@pytest.fixture(scope="module")
def case(catalogue) -> Case:
    """A Euro pallet at 1.6 m, 2 degrees, with its true corners: every check passes."""
    euro = catalogue.get("euro_pallet")
    scene = Scene([Placed(euro, Pose(1600.0, 0.0, 2.0))], seed=3)
    frame, T = render(scene)
    det = OracleLandmarkDetector()
    det.set_truth(landmarks_of(euro, Pose(1600.0, 0.0, 2.0), scene), 0)
    expected = Pose(1620.0, 20.0, 0.0)
    tr = Pipeline(catalogue, det, CALIBRATED).process_traced(frame, DetectionRequest(euro.code, expected), T)
    assert tr.result.code is ResultCode.OK, tr.result.detail
    return Case(tr.estimate, tr.detected, expected)


def _with(case: Case, **changes) -> Case:
    return replace(case, evidence=replace(case.evidence, **changes))


def _fails(check, case: Case, v: ValiditySettings = V) -> Failure:
    failure = check(case, v)
    assert isinstance(failure, Failure) and failure.name == check.__name__, failure
    return failure


def test_every_check_has_a_docstring_and_a_test_of_its_own():
    here = sys.modules[__name__]
    for check in CHECKS:
        assert check.__doc__, check.__name__
        assert callable(getattr(here, f"test_{check.__name__}", None)), f"no test_{check.__name__}"
    assert len({c.__name__ for c in CHECKS}) == len(CHECKS)


def test_a_valid_frame_passes_every_check(case):
    assert [check(case, V) for check in CHECKS] == [None] * len(CHECKS)
    assert judge(case.evidence, case.landmarks, case.expected, V, Envelope()).code is ResultCode.OK


def test_landmark_confidence(case):
    weak = replace(case, landmarks=Landmarks(case.landmarks.points, np.array([0.95, 0.95, 0.1, 0.95])))
    assert checks.landmark_confidence(weak, V) is None  # no floor by default
    assert checks.landmark_confidence(weak, ValiditySettings(min_landmark_confidence=0.05)) is None
    why = _fails(checks.landmark_confidence, weak, ValiditySettings(min_landmark_confidence=0.2)).why
    assert why == "landmark confidence 0.10 < 0.2"


def test_sure_corners(case):
    corners = case.evidence.corners
    assert checks.sure_corners(_with(case, corners=replace(corners, sure=2)), V) is None
    why = _fails(checks.sure_corners, _with(case, corners=replace(corners, sure=1))).why
    assert why.startswith("1 landmark(s) with confidence >= 0.5, fewer than 2")


@pytest.mark.parametrize("points, why", [
    ([[100, 0], [0, 0], [0, 100], [100, 100]], "landmarks are not in TL, TR, BR, BL order"),
    ([[0, 0], [100, 0], [30, 30], [0, 100]], "landmark quadrilateral is not convex"),
    ([[0, 0], [5, 0], [5, 5], [0, 5]], "landmark quadrilateral is only 25 px^2"),
])
def test_landmark_geometry(case, points, why):
    bad = replace(case, landmarks=Landmarks(np.array(points, dtype=float), np.ones(4)))
    assert _fails(checks.landmark_geometry, bad).why == why


def test_landmark_geometry_area_is_a_site_threshold(case):
    small = replace(case, landmarks=Landmarks(np.array([[0, 0], [5, 0], [5, 5], [0, 5]], dtype=float), np.ones(4)))
    assert checks.landmark_geometry(small, ValiditySettings(min_quad_area_px=25.0)) is None


def test_depth_coverage(case):
    """Full coverage passes; a sparse face passes only while its widened depth and yaw uncertainty fit the
    tolerances (the case's: 16 mm, 1 deg at 1.6 m), and never below SPARSE_DEPTH_MIN_COVERAGE."""
    e = case.evidence
    plane = e.plane
    assert checks.depth_coverage(_with(case, plane=replace(plane, depth_coverage=0.3)), V) is None
    sparse = _with(case, plane=replace(plane, depth_coverage=0.29))
    assert checks.depth_coverage(sparse, V) is None
    depth_tol, _, yaw_tol = checks.tolerance_of(e, e.pose.depth_mm)
    depth_need = checks._uncertainty_need(e, "depth_mm", V) * checks.SPARSE_DEPTH_DEPTH_WIDENING
    yaw_need = checks._uncertainty_need(e, "yaw_deg", V) * checks.SPARSE_DEPTH_YAW_WIDENING
    assert depth_need < depth_tol and yaw_need < yaw_tol  # why: this frame is measured well enough
    assert checks.depth_coverage(_with(case, plane=replace(plane, depth_coverage=0.05)), V) is None
    assert _fails(checks.depth_coverage, _with(case, plane=replace(plane, depth_coverage=0.049))).why == \
        "depth on 5% of the face < 30% and < 5%"
    # The same sparse face with a yaw sigma that passes yaw_uncertainty but not the sparse widening: refused.
    yaw_k = checks._sigmas_asked(e, "yaw_deg", V)
    wide = replace(e.sigma, yaw_deg=0.75 * yaw_tol / yaw_k)
    wide_case = replace(sparse, evidence=replace(sparse.evidence, sigma=wide))
    assert checks.yaw_uncertainty(wide_case, V) is None
    why = _fails(checks.depth_coverage, wide_case).why
    assert why.startswith("depth on 29% of the face < 30%, and on so sparse a face the depth and yaw need") \
        and why.endswith("deg tolerances"), why
    # ... and likewise the depth sigma.
    depth_k = checks._sigmas_asked(e, "depth_mm", V)
    deep = replace(e.sigma, depth_mm=0.8 * depth_tol / depth_k)
    deep_case = replace(sparse, evidence=replace(sparse.evidence, sigma=deep))
    assert checks.depth_uncertainty(deep_case, V) is None
    _fails(checks.depth_coverage, deep_case)


def test_plane_inliers(case):
    plane = case.evidence.plane
    assert checks.plane_inliers(_with(case, plane=replace(plane, visible_inlier_share=0.6)), V) is None
    assert "plane inliers 55% of the visible face < 60%" in \
        _fails(checks.plane_inliers, _with(case, plane=replace(plane, visible_inlier_share=0.55))).why


def test_occlusion(case):
    plane = case.evidence.plane
    assert checks.occlusion(_with(case, plane=replace(plane, occluded_share=0.5)), V) is None
    assert _fails(checks.occlusion, _with(case, plane=replace(plane, occluded_share=0.6))).why.startswith("60% of")


def test_plane_residual(case):
    plane = case.evidence.plane

    def residual(rms_mm, noise_mm):
        return _with(case, plane=replace(plane, fit=replace(plane.fit, rms_mm=rms_mm), noise_mm=noise_mm))
    assert checks.plane_residual(residual(15.0, 2.0), V) is None
    assert _fails(checks.plane_residual, residual(15.5, 2.0)).why == "plane residual 15.5 mm > 15.0 mm"
    # noisier depth (far): the limit grows to PLANE_RESIDUAL_SIGMAS expected sigmas
    assert checks.plane_residual(residual(24.0, 10.0), V) is None
    assert _fails(checks.plane_residual, residual(26.0, 10.0)).why == "plane residual 26.0 mm > 25.0 mm"


def test_edges(case):
    edges = case.evidence.edges
    left = edges.left
    hidden = _with(case, edges=replace(edges, left=replace(left, rows=0, hidden_rows=left.rows_searched)))
    assert checks.edges(hidden, V) is None  # the other edge and the catalogue width give the offset
    assert _fails(checks.edges, hidden, ValiditySettings(require_both_edges=True)).why == "only one side edge found"
    in_view = _with(case, edges=replace(edges, left=replace(left, rows=1, hidden_rows=0)))
    assert _fails(checks.edges, in_view).why == "only one side edge found, the other one is in view"
    assert _fails(checks.edges, _with(case, edges=replace(edges, left=None, right=None))).why == "no side edge found"


def test_face_width(case):
    size = case.evidence.size
    assert checks.face_width(_with(case, size=replace(size, width_mm=815.0)), V) is None
    assert _fails(checks.face_width, _with(case, size=replace(size, width_mm=825.0))).why == \
        "face width 825 mm, catalogue 800 ± 20 mm"
    # one edge found, the other seen in three rows 35 mm too far out: a mesh box's 835 mm base
    edges = case.evidence.edges
    left = replace(edges.left, s_mm=edges.left.s_mm + 35.0, rows=3, hidden_rows=edges.left.rows_searched - 3)
    assert "to the left edge seen in 3 of" in _fails(checks.face_width, _with(case, edges=replace(edges, left=left))).why
    left = replace(edges.left, rows=3, hidden_rows=edges.left.rows_searched - 3)
    assert checks.face_width(_with(case, edges=replace(edges, left=left)), V) is None


def test_face_height(case):
    size = case.evidence.size
    assert checks.face_height(_with(case, size=replace(size, height_mm=170.0)), V) is None
    assert _fails(checks.face_height, _with(case, size=replace(size, height_mm=180.0))).why == \
        "face height 180 mm, catalogue 144 ± 30 mm"


def test_on_floor(case):
    size = case.evidence.size
    assert checks.on_floor(_with(case, size=replace(size, bottom_z_mm=-25.0)), V) is None
    assert _fails(checks.on_floor, _with(case, size=replace(size, bottom_z_mm=40.0))).why == \
        "face bottom 40 mm above the floor (± 30 mm)"


def test_face_top(case):
    e = case.evidence
    continues = replace(e.pattern, above_top=RegionSupport("above the top edge", 16, 1, 0))
    assert checks.face_top(_with(case, pattern=continues), V) is None  # both edges: the width was measured
    left = replace(e.edges.left, rows=0, hidden_rows=e.edges.left.rows_searched)
    one_edge = _with(case, pattern=continues, edges=replace(e.edges, left=left))
    assert "(15 of 16 points on the plane > 80%)" in _fails(checks.face_top, one_edge).why
    flush = replace(e.pattern, above_top=RegionSupport("above the top edge", 16, 4, 0))
    assert checks.face_top(replace(one_edge, evidence=replace(one_edge.evidence, pattern=flush)), V) is None
    few = replace(e.pattern, above_top=RegionSupport("above the top edge", 4, 0, 12))
    assert checks.face_top(replace(one_edge, evidence=replace(one_edge.evidence, pattern=few)), V) is None


def test_face_pattern(case):
    pattern = case.evidence.pattern

    def region(seen, behind):
        return _with(case, pattern=replace(pattern, regions=(RegionSupport("block_middle", seen, behind, 0),
                                                             *pattern.regions[1:])))
    assert checks.face_pattern(region(15, 6), V) is None
    assert "reference region block_middle: depth behind the face at 7 of 15 points" in \
        _fails(checks.face_pattern, region(15, 7)).why
    assert checks.face_pattern(region(4, 4), V) is None  # too few points seen to judge


def test_face_pattern_leaves_out_where_the_variants_differ_only_with_both_edges(case):
    """9 of 15 points behind, 6 of them where the type's variants differ (a narrower block in some): with
    both edges found the width confirmed the type and 3 of 9 is within the limit; with one edge hidden a
    wider type is possible and every point counts."""
    e = case.evidence
    varying = RegionSupport("block_left", 15, 9, 0, varying_seen=6, varying_behind=6)
    both = _with(case, pattern=replace(e.pattern, regions=(varying, *e.pattern.regions[1:])))
    assert len(e.edges.found) == 2 and checks.face_pattern(both, V) is None
    one = _with(both, edges=replace(e.edges, right=None))
    assert "block_left: depth behind the face at 9 of 15 points (> 45%)" in _fails(checks.face_pattern, one).why
    steady_holes = RegionSupport("block_left", 15, 12, 0, varying_seen=6, varying_behind=3)  # 9 of the 9 others
    assert "at 9 of 9 points, 6 where the variants differ left out" in _fails(
        checks.face_pattern, _with(case, pattern=replace(e.pattern, regions=(steady_holes,)))).why


def test_face_pockets(case):
    pattern = case.evidence.pattern

    def pocket(seen, behind):
        return _with(case, pattern=replace(pattern, pockets=(RegionSupport("pocket_left", seen, behind, 0),
                                                             *pattern.pockets[1:])))
    assert checks.face_pockets(pocket(15, 12), V) is None
    assert "fork pocket pocket_left: depth on the face plane at 4 of 15 points" in \
        _fails(checks.face_pockets, pocket(15, 11)).why
    assert checks.face_pockets(pocket(3, 0), V) is None


def test_face_pockets_leave_out_where_a_variant_blocks_them_only_with_both_edges(case):
    """A pocket whose ends a variant's wider feet block: 6 of 15 points on the face plane, all 6 where the
    variants differ; with both edges found they are left out, with one edge hidden they count."""
    e = case.evidence
    blocked_ends = RegionSupport("pocket_left", 15, 9, 0, varying_seen=6, varying_behind=0)
    both = _with(case, pattern=replace(e.pattern, pockets=(blocked_ends,)))
    assert checks.face_pockets(both, V) is None
    one = _with(both, edges=replace(e.edges, left=None))
    assert "pocket_left: depth on the face plane at 6 of 15 points (> 25%)" in _fails(checks.face_pockets, one).why


def test_pnp_agreement(case):
    e = case.evidence
    assert checks.pnp_agreement(_with(case, pnp=None), V) is None  # not run: nothing to compare
    assert _fails(checks.pnp_agreement, _with(case, pnp=PnPEvidence(None))).why == \
        "landmark PnP found no pose from these corners"
    tight = Pose(1.0, 1.0, 0.1)

    def pnp(d_depth):
        return _with(case, pnp=PnPEvidence(PnPResult(Pose(e.pose.depth_mm + d_depth, e.pose.offset_mm, e.pose.yaw_deg),
                                                     tight, 0.5)))
    assert checks.pnp_agreement(pnp(29.0), V) is None
    assert _fails(checks.pnp_agreement, pnp(40.0)).why.startswith("landmark PnP differs by +40 mm")


def test_regions_agreement(case):
    e = case.evidence
    assert checks.regions_agreement(_with(case, regions=RegionsEvidence(None, 1)), V) is None
    limit = max(V.max_disagreement_mm, V.disagreement_sigmas * checks.REGIONS_SIGMA_FACTOR * e.sigma.depth_mm)

    def regions(d_depth):
        return _with(case, regions=RegionsEvidence(Pose(e.pose.depth_mm + d_depth, e.pose.offset_mm, e.pose.yaw_deg), 4))
    assert checks.regions_agreement(regions(0.9 * limit), V) is None
    assert _fails(checks.regions_agreement, regions(1.1 * limit)).why.startswith("reference regions differ by +")


def _independent_yaws(case, d_pnp: float, d_regions: float) -> Case:
    """The case with the PnP's and the reference regions' yaw this many degrees from the pose's (tight PnP sigma)."""
    e = case.evidence
    pnp = PnPResult(Pose(e.pose.depth_mm, e.pose.offset_mm, e.pose.yaw_deg + d_pnp), Pose(5.0, 5.0, 0.5), 0.5)
    regions = Pose(e.pose.depth_mm, e.pose.offset_mm, e.pose.yaw_deg + d_regions)
    return _with(case, pnp=PnPEvidence(pnp), regions=RegionsEvidence(regions, 4))


def test_yaw_consensus(case):
    e = case.evidence
    tol = checks.tolerance_of(e, e.pose.depth_mm)[2] * checks.YAW_CONSENSUS_TOLERANCE_SHARE
    # each alone within what its own agreement check allows: only the two together refuse
    both = _independent_yaws(case, -1.3 * tol, -1.2 * tol)
    assert 1.3 * tol < V.max_disagreement_deg
    assert checks.pnp_agreement(both, V) is None and checks.regions_agreement(both, V) is None
    why = _fails(checks.yaw_consensus, both).why
    assert why == f"landmark PnP ({-1.3 * tol:+.2f} deg) and reference regions ({-1.2 * tol:+.2f} deg) both put " \
                  f"the yaw more than {tol:.2f} deg (the yaw tolerance) from the pose's on the same side"
    verdict = judge(both.evidence, both.landmarks, both.expected, V, Envelope())
    assert verdict.code is ResultCode.LOW_CONFIDENCE and verdict.failed == ("yaw_consensus",)
    # the nearer one within tolerance, or the two on either side of the pose: no consensus against it
    assert checks.yaw_consensus(_independent_yaws(case, 2.0 * tol, 0.9 * tol), V) is None
    assert checks.yaw_consensus(_independent_yaws(case, 2.0 * tol, -2.0 * tol), V) is None
    # one of the two missing: nothing to agree
    assert checks.yaw_consensus(_with(both, pnp=None), V) is None
    assert checks.yaw_consensus(_with(both, pnp=PnPEvidence(None)), V) is None
    assert checks.yaw_consensus(_with(both, regions=RegionsEvidence(None, 1)), V) is None


def _sigma(case, **elements):
    """The evidence with these sigmas, all of them from the residuals (no camera part)."""
    return _with(case, sigma=replace(case.evidence.sigma, **elements), camera_sigma=None)


def test_regions_agreement_leaves_the_camera_part_out_of_its_limit(case):
    """The regions and the plane read the same depth: a scale error moves both alike, so the camera's
    systematic sigma must not widen how far they may differ."""
    e = case.evidence
    camera = Pose(20.0, 5.0, 0.0)
    wide = _with(case, sigma=Pose(math.hypot(2.0, 20.0), math.hypot(1.0, 5.0), 0.1), camera_sigma=camera)
    left = checks.without_camera(wide.evidence)
    assert (left.depth_mm, left.offset_mm, left.yaw_deg) == pytest.approx((2.0, 1.0, 0.1))
    limit = max(V.max_disagreement_mm, V.disagreement_sigmas * checks.REGIONS_SIGMA_FACTOR * left.depth_mm)
    off = replace(wide, evidence=replace(wide.evidence, regions=RegionsEvidence(
        Pose(e.pose.depth_mm + 1.1 * limit, e.pose.offset_mm, e.pose.yaw_deg), 4)))
    assert 1.1 * limit < V.disagreement_sigmas * checks.REGIONS_SIGMA_FACTOR * wide.evidence.sigma.depth_mm
    assert _fails(checks.regions_agreement, off).why.startswith("reference regions differ by +")


def test_depth_uncertainty_widens_only_the_residuals_part_by_student_t(case):
    """The camera's systematic sigma is known, not estimated from a few noise clusters: it counts
    ``uncertainty_sigmas`` times, the residuals' part ``plane_multiplier`` times."""
    e = case.evidence
    tol = checks.tolerance_of(e, e.pose.depth_mm)[0]
    k_t, k = checks.plane_multiplier(e.plane.fit, V.uncertainty_sigmas), V.uncertainty_sigmas
    cam = 0.9 * tol / k  # nearly all of the tolerance goes to the camera part
    residual = 0.4 * tol / k_t
    assert math.hypot(k_t * residual, k * cam) < tol < k_t * math.hypot(residual, cam)
    split = _with(case, sigma=replace(e.sigma, depth_mm=math.hypot(residual, cam)),
                  camera_sigma=replace(e.sigma, depth_mm=cam, offset_mm=0.0, yaw_deg=0.0))
    assert checks.depth_uncertainty(split, V) is None
    assert _fails(checks.depth_uncertainty, _sigma(case, depth_mm=math.hypot(residual, cam))).why.startswith(
        "depth uncertainty")


def test_depth_uncertainty(case):
    e = case.evidence
    tol = checks.tolerance_of(e, e.pose.depth_mm)[0]
    k = checks.plane_multiplier(e.plane.fit, V.uncertainty_sigmas)
    assert k >= V.uncertainty_sigmas  # Student-t tails on the plane's clusters
    assert checks.depth_uncertainty(_sigma(case, depth_mm=0.95 * tol / k), V) is None
    assert _fails(checks.depth_uncertainty, _sigma(case, depth_mm=1.05 * tol / k)).why.startswith("depth uncertainty")


def test_offset_uncertainty(case):
    e = case.evidence
    tol = checks.tolerance_of(e, e.pose.depth_mm)[1]
    assert checks.offset_uncertainty(_sigma(case, offset_mm=0.95 * tol / 3.0), V) is None
    assert f"x 3.00 > tolerance {tol:.2f} mm" in _fails(checks.offset_uncertainty, _sigma(case, offset_mm=tol)).why


def test_yaw_uncertainty(case):
    e = case.evidence
    tol = checks.tolerance_of(e, e.pose.depth_mm)[2]
    k = checks.yaw_multiplier(e.plane.fit, V.uncertainty_sigmas)
    assert k >= checks.plane_multiplier(e.plane.fit, V.uncertainty_sigmas)
    assert checks.yaw_uncertainty(_sigma(case, yaw_deg=0.95 * tol / k), V) is None
    assert _fails(checks.yaw_uncertainty, _sigma(case, yaw_deg=1.05 * tol / k)).why.startswith("yaw uncertainty")
    assert checks.yaw_uncertainty(_sigma(case, yaw_deg=1.05 * tol / k), ValiditySettings(uncertainty_sigmas=2.0)) is None


def _plane(case, **changes):
    """The evidence with its plane evidence (``fit`` changes go to the line fit) changed."""
    plane = case.evidence.plane
    fit = replace(plane.fit, **{k: v for k, v in changes.items() if k in ("n_clusters", "slope_dof")})
    rest = {k: v for k, v in changes.items() if k not in ("n_clusters", "slope_dof")}
    return _with(case, plane=replace(plane, fit=fit, **rest))


def _case_plane_stub():
    """Plane evidence of a frame with every visible point an inlier."""
    from appliance.pose.evidence import PlaneEvidence
    from appliance.pose.plane import LineFit
    fit = LineFit(1600.0, 0.0, 0.0, 0.0, 1.0, 1e-6, 3.0, 1000, 1000, np.ones(1000, dtype=bool), 40, 20.0)
    return PlaneEvidence(fit, 5.0, 1.0, 1000, 0.0, 1.0)


def test_inlier_band_widening_is_the_truncated_normals():
    """A normal cut to its central 80 % keeps 0.4377 of its variance (c = 1.2816, phi(c) = 0.17550)."""
    plane = replace(_case_plane_stub(), visible_inlier_share=0.8)
    assert checks.inlier_band_widening(plane) == pytest.approx(1.0 / math.sqrt(1.0 - 2 * 1.28155 * 0.17550 / 0.8),
                                                               rel=1e-4)
    assert checks.inlier_band_widening(replace(plane, visible_inlier_share=1.0)) == 1.0
    assert checks.inlier_band_widening(None) == 1.0
    shares = (0.99, 0.95, 0.9, 0.8, 0.6, 0.01, 0.0)
    widths = [checks.inlier_band_widening(replace(plane, visible_inlier_share=x)) for x in shares]
    assert widths == sorted(widths) and widths[0] > 1.0 and math.isfinite(widths[-1])


@pytest.mark.parametrize("check, element, unit_index", [
    (checks.yaw_uncertainty, "yaw_deg", 2), (checks.depth_uncertainty, "depth_mm", 0)])
def test_uncertainty_widens_for_the_noise_the_inlier_band_cut_off(case, check, element, unit_index):
    """set-D approach 039 frame 39 (KLT in harsh light, 1.61 m): 80 % of the visible face in the inlier band,
    residual RMS 1.6 times the noise model, yaw 1.01 deg off at a claimed sigma of 0.19 deg. The residuals
    of a band-cut sample understate the noise: what passes with every point an inlier fails at 80 %."""
    e = case.evidence
    tol = checks.tolerance_of(e, e.pose.depth_mm)[unit_index]
    k = (checks.yaw_multiplier if element == "yaw_deg" else checks.plane_multiplier)(e.plane.fit, V.uncertainty_sigmas)
    cut = _plane(_sigma(case, **{element: 0.8 * tol / k}), visible_inlier_share=1.0)
    assert check(cut, V) is None
    why = _fails(check, _plane(cut, visible_inlier_share=0.8)).why
    assert "x 1.51: 80% of the visible face in the inlier band" in why


def test_yaw_uncertainty_on_few_degrees_of_freedom_takes_the_tails_its_scatter_shows(case):
    """set-D approach 013 frame 6 (industrial pallet, 2.79 m): the slope's variance on 16 clusters, 5.25
    effective degrees of freedom, claimed yaw sigma 0.209 deg where the frames beside it claim 0.38-0.69
    and the errors scatter 0.45: 1.03 deg off against 1 deg. Twice the effective number as degrees of
    freedom allowed 4.02 sigmas (0.84 deg, valid); the sigma estimates' own frame-to-frame scatter shows
    0.7-0.95 times the effective number, which asks for more than the tolerance."""
    e = case.evidence
    tol = checks.tolerance_of(e, e.pose.depth_mm)[2]
    k13 = _plane(_sigma(case, yaw_deg=0.209 * tol), n_clusters=16, slope_dof=5.25, visible_inlier_share=0.98)
    assert checks.yaw_multiplier(k13.evidence.plane.fit, 3.0, slope_dof_factor=2.0) * 0.209 < 0.85
    assert checks.yaw_multiplier(k13.evidence.plane.fit, 3.0) >= checks.student_t_multiplier(3.0, 4.25)
    assert _fails(checks.yaw_uncertainty, k13).why.startswith("yaw uncertainty 0.21 deg")
    # a yaw sigma the same slope geometry can carry still passes
    assert checks.yaw_uncertainty(_sigma(k13, yaw_deg=0.14 * tol), V) is None


def test_edge_agreement(case):
    e = case.evidence
    tol = checks.tolerance_of(e, e.pose.depth_mm)[1]
    for share, passes in ((0.5, True), (0.8, False)):
        narrower = _with(case, size=replace(e.size, width_mm=800.0 - 2 * share * tol))
        assert (checks.edge_agreement(narrower, V) is None) is passes
    assert "centre may be" in _fails(checks.edge_agreement, _with(case, size=replace(e.size, width_mm=770.0))).why


def test_second_carrier(case):
    e, expected = case.evidence, case.expected
    ours = np.hypot(e.pose.depth_mm - expected.depth_mm, e.pose.offset_mm - expected.offset_mm)

    def beside(distance_mm):
        centre = np.array([expected.depth_mm, expected.offset_mm + distance_mm])
        return _with(case, neighbours=(Neighbour(+1, 120.0, 500.0, centre),))
    assert checks.second_carrier(beside(ours + V.min_separation_mm + 1.0), V) is None
    assert "a carrier 120 mm to the left is" in _fails(checks.second_carrier, beside(ours + 50.0)).why


def test_judge_refuses_without_looking_further_when_the_detector_saw_nothing(case):
    verdict = detector_saw_no_carrier([0.1, 0.2, 0.1, 0.2], 0.15, V)
    assert verdict.code is ResultCode.NO_CARRIER and verdict.failed == ("landmark_confidence",)
    assert detector_saw_no_carrier([0.1, float("nan"), 0.9, 0.9], 0.5, V).code is ResultCode.NO_CARRIER
    assert detector_saw_no_carrier([0.3, 0.2, 0.1, 0.2], 0.2, V) is None


@pytest.mark.parametrize("failure, code", [(PoseFailure.NO_FACE_PLANE, ResultCode.NO_CARRIER),
                                           (PoseFailure.TOO_FEW_DEPTH, ResultCode.NO_CARRIER),
                                           (PoseFailure.NO_SOLID_FACE, ResultCode.LOW_CONFIDENCE),
                                           (PoseFailure.NO_HOMOGRAPHY, ResultCode.LOW_CONFIDENCE)])
def test_no_pose_is_no_carrier_only_where_the_depth_shows_no_face(case, failure, code):
    assert no_pose(case.evidence) is None
    verdict = no_pose(replace(case.evidence, pose=None, failure=failure))
    assert verdict.code is code and verdict.detail == failure.value and verdict.failed == ("pose",)


def test_failed_checks_that_mean_nothing_is_there_give_no_carrier(case):
    e = case.evidence
    width = [Failure("face_width", "")]
    assert not shows_no_face(e, width, V)
    assert shows_no_face(e, width + [Failure("pnp_agreement", "")], V)
    assert shows_no_face(replace(e, plane=replace(e.plane, visible_inlier_share=0.29)), width, V)
    assert shows_no_face(replace(e, edges=replace(e.edges, left=None, right=None)), width, V)
