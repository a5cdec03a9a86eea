"""Validity refuses what it must: wrong landmarks, no carrier, out of envelope, a second carrier."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from generated_frames import generated
from scene import CALIBRATED, Placed, Scene, landmarks_of, render

from appliance.detector import LandmarkDetector
from appliance.domain import DetectionRequest, Landmarks, Pose, ResultCode, RGBDFrame
from appliance.geometry import pose_from_model_to_camera, project_landmarks
from appliance.pipeline import Pipeline
from appliance.pose.oracle import OracleLandmarkDetector, parse_oracle_spec
from appliance.pose.settings import ValiditySettings
from appliance.pose.checks import yaw_multiplier
from appliance.pose.validity import Envelope, judge


def _pose(s):
    return pose_from_model_to_camera(s.carriers[s.request.target].model_to_camera, s.vehicle_from_camera.inverse())


@pytest.fixture(scope="module")
def euro_frame(catalogue):
    # a near, unoccluded Euro pallet that is valid with true landmarks
    s = generated(catalogue, "euro_pallet", 0)
    return s


def _run(catalogue, s, points, expected=None, conf=None):
    det = OracleLandmarkDetector()
    det.set_truth(points, 1)
    pipe = Pipeline(catalogue, det, CALIBRATED)
    ct = catalogue.get("euro_pallet") if s is None else catalogue.get(s.carriers[s.request.target].carrier_type.name)
    exp = expected if expected is not None else s.request.expected
    return pipe.process_traced(s.frame, DetectionRequest(ct.code, exp), s.vehicle_from_camera)


def test_true_landmarks_are_valid(catalogue, euro_frame):
    tr = _run(catalogue, euro_frame, euro_frame.landmarks_px)
    assert tr.result.code is ResultCode.OK, tr.result.detail
    assert 0.9 < tr.result.confidence <= 1.0


def test_landmarks_shifted_by_a_block_width_are_refused(catalogue, euro_frame):
    true = _pose(euro_frame)
    cam = euro_frame.vehicle_from_camera.inverse()
    intr = euro_frame.frame.intrinsics
    for shift in (+100.0, -100.0):  # one outer block (100 mm) along the face
        wrong = Pose(true.depth_mm, true.offset_mm + shift, true.yaw_deg)
        pts = project_landmarks(wrong, 800, 144, cam, intr)
        tr = _run(catalogue, euro_frame, pts)
        assert not tr.result.valid, (shift, tr.result.detail)
        assert tr.result.code in (ResultCode.LOW_CONFIDENCE, ResultCode.NO_CARRIER)
        assert tr.result.pose is None


@pytest.mark.parametrize("order", [[1, 0, 3, 2], [2, 3, 0, 1], [3, 0, 1, 2], [0, 3, 2, 1]])
def test_landmarks_in_the_wrong_order_are_refused(catalogue, euro_frame, order):
    tr = _run(catalogue, euro_frame, euro_frame.landmarks_px[order])
    assert not tr.result.valid
    assert "order" in tr.result.detail or "convex" in tr.result.detail or tr.result.code is ResultCode.NO_CARRIER


def test_missing_carrier_is_no_carrier_even_with_confident_landmarks(catalogue):
    # the requested type is not in view; the oracle claims one at the expected pose with full confidence
    for i in range(3):
        s = generated(catalogue, "industrial_pallet", 100 + i, no_carrier_share=1.0)
        assert s.request.target is None
        det = OracleLandmarkDetector()
        det.set_truth(None, i)
        ct = catalogue.get("industrial_pallet")
        r = Pipeline(catalogue, det, CALIBRATED).process(s.frame, DetectionRequest(ct.code, s.request.expected),
                                             s.vehicle_from_camera)
        assert not r.valid and r.pose is None, r.detail
        assert r.code in (ResultCode.NO_CARRIER, ResultCode.LOW_CONFIDENCE)


def test_zero_confidence_landmarks_are_no_carrier(catalogue, euro_frame):
    det = OracleLandmarkDetector(parse_oracle_spec("oracle:0:none"))
    det.set_truth(None, 0)
    ct = catalogue.get("euro_pallet")
    r = Pipeline(catalogue, det, CALIBRATED).process(euro_frame.frame, DetectionRequest(ct.code, euro_frame.request.expected),
                                         euro_frame.vehicle_from_camera)
    assert r.code is ResultCode.NO_CARRIER


class _FixedLandmarks(LandmarkDetector):
    """A detector that returns the given corners and confidences."""

    def __init__(self, landmarks: Landmarks) -> None:
        super().__init__(None)
        self.landmarks = landmarks

    def detect(self, frame, carrier, expected, vehicle_from_camera):
        return self.landmarks


def _with_confidence(catalogue, s, confidence, validity: ValiditySettings | None = None):
    """The Euro pallet frame's result with its true corners at the given detector confidences."""
    det = _FixedLandmarks(Landmarks(np.asarray(s.landmarks_px, dtype=float), np.array(confidence, dtype=float)))
    ct = catalogue.get("euro_pallet")
    return Pipeline(catalogue, det, CALIBRATED, validity=validity).process(s.frame, DetectionRequest(ct.code, s.request.expected),
                                                               s.vehicle_from_camera)


def test_a_hidden_corner_alone_does_not_refuse_the_pose(catalogue, euro_frame):
    # the pose rests on the depth plane and the side edges: a corner the detector could not see (occluded,
    # dark) is no evidence against it, so by default no confidence floor applies
    r = _with_confidence(catalogue, euro_frame, (0.95, 0.95, 0.02, 0.95))
    assert r.valid, r.detail


@pytest.mark.parametrize("weakest, valid", [(0.1, False), (0.3, True)])
def test_a_site_set_confidence_floor_refuses_below_it(catalogue, euro_frame, weakest, valid):
    r = _with_confidence(catalogue, euro_frame, (0.95, 0.95, weakest, 0.95),
                         ValiditySettings(min_landmark_confidence=0.2))
    assert r.valid is valid, r.detail
    assert ("landmark_confidence" in r.failed_checks) is not valid
    if not valid:
        assert r.code is ResultCode.LOW_CONFIDENCE and "landmark confidence 0.10 < 0.2" in r.detail


@pytest.mark.parametrize("confidence, valid", [((0.7, 0.45, 0.4, 0.45), False), ((0.7, 0.3, 0.55, 0.3), True)])
def test_a_pose_needs_two_sure_corners(catalogue, euro_frame, confidence, valid):
    # true corners, but with one sure corner the detector has not seen the face's shape (a mesh box's
    # base half behind a column passed every other check under a KLT request); two suffice
    r = _with_confidence(catalogue, euro_frame, confidence)
    assert r.valid is valid, r.detail
    assert ("sure_corners" in r.failed_checks) is not valid
    if not valid:
        assert r.failed_checks == ("sure_corners",) and "1 landmark(s) with confidence >= 0.5" in r.detail


def test_pose_outside_the_envelope_is_out_of_range(catalogue, euro_frame):
    true = _pose(euro_frame)
    far = Pose(true.depth_mm, true.offset_mm + 350.0, true.yaw_deg)
    tr = _run(catalogue, euro_frame, euro_frame.landmarks_px, expected=far)
    assert tr.result.code is ResultCode.OUT_OF_RANGE, tr.result.detail
    assert tr.result.pose is None and tr.raw_pose is not None


def test_a_face_beyond_twice_the_envelope_is_not_searched(catalogue, euro_frame):
    # pose.plane_search_envelope_factor 2: the face plane is looked for within 400 mm (plus what offset
    # and yaw add) of the expected depth; the pallet 700 mm nearer than expected is no carrier there
    true = _pose(euro_frame)
    tr = _run(catalogue, euro_frame, euro_frame.landmarks_px, expected=Pose(true.depth_mm + 700.0, true.offset_mm,
                                                                              true.yaw_deg))
    assert tr.result.code is ResultCode.NO_CARRIER, tr.result.detail
    assert "near the expected pose" in tr.result.detail
    turned = _run(catalogue, euro_frame, euro_frame.landmarks_px, expected=Pose(true.depth_mm, true.offset_mm,
                                                                                 true.yaw_deg + 25.0))
    assert turned.result.code is ResultCode.NO_CARRIER, turned.result.detail
    between = _run(catalogue, euro_frame, euro_frame.landmarks_px, expected=Pose(true.depth_mm, true.offset_mm,
                                                                                  true.yaw_deg + 15.0))
    assert between.result.code is ResultCode.OUT_OF_RANGE, between.result.detail


def _two_pallets(catalogue, gap_mm=120.0):
    ct = catalogue.get("euro_pallet")
    a = Pose(1600.0, 0.0, 2.0)
    b = Pose(1600.0, 800.0 + gap_mm, 2.0)
    sc = Scene([Placed(ct, a), Placed(ct, b, (150, 120, 90))], seed=4)
    frame, T = render(sc)
    return ct, a, b, sc, frame, T


def test_second_carrier_beside_the_one_found(catalogue):
    ct, a, b, sc, frame, T = _two_pallets(catalogue)
    det = OracleLandmarkDetector()
    pipe = Pipeline(catalogue, det, CALIBRATED)
    det.set_truth(landmarks_of(ct, a, sc), 0)
    # the request is clearly about the right one: valid
    r = pipe.process_traced(frame, DetectionRequest(ct.code, Pose(1620.0, 40.0, 0.0)), T)
    assert r.result.code is ResultCode.OK, r.result.detail
    assert len(r.estimate.neighbours) == 1 and r.estimate.neighbours[0].side == +1
    assert abs(r.estimate.neighbours[0].centre_xy[1] - b.offset_mm) < 60
    # the request points between the two: ambiguous, refused
    mid = Pose(1600.0, 0.5 * (a.offset_mm + b.offset_mm), 0.0)
    r = pipe.process_traced(frame, DetectionRequest(ct.code, mid), T)
    assert r.result.code is ResultCode.LOW_CONFIDENCE and "expected position" in r.result.detail, r.result.detail
    # the detector locked onto the wrong one (the request is about the left pallet): refused
    r = pipe.process_traced(frame, DetectionRequest(ct.code, Pose(1600.0, b.offset_mm - 180.0, 0.0)), T)
    assert not r.result.valid, r.result.detail


class _Broken(LandmarkDetector):
    key = "broken"

    def detect(self, frame, carrier, expected, vehicle_from_camera):
        raise RuntimeError("inference session died")


def test_pipeline_never_raises(catalogue, euro_frame):
    s = euro_frame
    req = DetectionRequest(1, s.request.expected)
    r = Pipeline(catalogue, _Broken(None)).process(s.frame, req, s.vehicle_from_camera)
    assert r.code is ResultCode.INTERNAL_ERROR and "inference session died" in r.detail
    r = Pipeline(catalogue, OracleLandmarkDetector()).process(s.frame, DetectionRequest(999, s.request.expected),
                                                              s.vehicle_from_camera)
    assert r.code is ResultCode.UNKNOWN_CARRIER_TYPE and "999" in r.detail
    r = Pipeline(catalogue, OracleLandmarkDetector()).process(s.frame, DetectionRequest(1, Pose(float("nan"), 0, 0)),
                                                              s.vehicle_from_camera)
    assert r.code is ResultCode.BAD_REQUEST
    # an empty depth image and garbage landmarks: an answer, not an exception
    blank = RGBDFrame(np.zeros_like(s.frame.color), np.zeros_like(s.frame.depth), s.frame.intrinsics)
    for pts in (s.landmarks_px, np.full((4, 2), np.nan), np.array([[1e9, 1e9]] * 4), np.zeros((4, 2))):
        det = OracleLandmarkDetector()
        det.set_truth(pts, 0)
        for frame in (blank, s.frame):
            if frame is s.frame and pts is s.landmarks_px:
                continue  # the one right combination
            r = Pipeline(catalogue, det, CALIBRATED).process(frame, req, s.vehicle_from_camera)
            assert not r.valid and r.code in (ResultCode.NO_CARRIER, ResultCode.LOW_CONFIDENCE), (frame is blank, r.detail)
    # a detector handing back something that is not Landmarks
    class _Odd(LandmarkDetector):
        def detect(self, *a):
            return None
    assert Pipeline(catalogue, _Odd(None)).process(s.frame, req, s.vehicle_from_camera).code is ResultCode.INTERNAL_ERROR


def test_paper_method_reports_every_computed_pose(catalogue, euro_frame):
    det = OracleLandmarkDetector()
    det.set_truth(euro_frame.landmarks_px, 0)
    r = Pipeline(catalogue, det, method="paper").process(
        euro_frame.frame, DetectionRequest(1, euro_frame.request.expected), euro_frame.vehicle_from_camera)
    assert r.valid and r.stage_ms["validity"] == 0.0
    err = r.pose.minus(_pose(euro_frame))
    assert abs(err.depth_mm) < 100 and abs(err.offset_mm) < 100  # the study's method, not ours: coarse
    _ = Landmarks


def test_a_pnp_cross_check_that_finds_no_pose_refuses(catalogue, euro_frame, monkeypatch):
    import appliance.pose.estimator as estimator

    assert _run(catalogue, euro_frame, euro_frame.landmarks_px).result.valid
    monkeypatch.setattr(estimator, "solve_floor_pnp", lambda *a, **k: None)
    tr = _run(catalogue, euro_frame, euro_frame.landmarks_px)
    assert not tr.result.valid
    assert "pnp_agreement" in tr.result.failed_checks and "PnP found no pose" in tr.result.detail


@pytest.mark.parametrize("extra_width_mm, valid", [(0.0, True), (35.0, False)])
def test_a_partly_seen_edge_that_contradicts_the_width_refuses_a_one_edge_pose(catalogue, euro_frame,
                                                                               extra_width_mm, valid):
    # One-edge mode (the left edge mostly behind something nearer) does not measure the width; where
    # the left edge was still found in a few rows, they must agree with the catalogue. 35 mm more is a
    # mesh box's 835 mm base under a Euro pallet request (found in a seed-9101 synthetic frame).
    tr = _run(catalogue, euro_frame, euro_frame.landmarks_px)
    est = tr.estimate
    left = est.edges.left
    assert tr.result.valid and left.rows_searched >= 8
    n = left.rows_searched
    partial = replace(left, s_mm=left.s_mm + extra_width_mm, rows=3, hidden_rows=n - 3)
    one_edge = replace(est, edges=replace(est.edges, left=partial))
    lm = Landmarks(np.asarray(euro_frame.landmarks_px, dtype=float), np.ones(4))
    verdict = judge(one_edge, lm, euro_frame.request.expected, Pipeline(catalogue, None).validity, Envelope())
    assert (verdict.code is ResultCode.OK) is valid, verdict.detail
    if not valid:
        assert verdict.failed == ("face_width",) and "left edge seen in 3 of" in verdict.detail


def test_edges_that_disagree_with_the_width_refuse_for_the_centre_they_imply(catalogue, euro_frame):
    # both edges found but 2 x 0.8 offset tolerances closer than the catalogue width: one is off, the
    # centre by half of that, more than validity.max_width_offset_share (0.7) of the tolerance
    tr = _run(catalogue, euro_frame, euro_frame.landmarks_px)
    est = tr.estimate
    tol_offset = est.pose.depth_mm * est.face.tolerance[1] / 100.0
    lm = Landmarks(np.asarray(euro_frame.landmarks_px, dtype=float), np.ones(4))
    settings = Pipeline(catalogue, None).validity
    for share, valid in ((0.5, True), (0.8, False)):
        narrower = replace(est, size=replace(est.size, width_mm=800.0 - 2 * share * tol_offset))
        verdict = judge(narrower, lm, euro_frame.request.expected, settings, Envelope())
        assert (verdict.code is ResultCode.OK) is valid, (share, verdict.detail)
        if not valid:
            assert "edge_agreement" in verdict.failed and "centre may be" in verdict.detail


def test_a_yaw_resting_on_few_clusters_needs_a_wider_margin(catalogue, euro_frame):
    # the same estimate, its yaw uncertainty 0.2 deg on 60 clusters: with the slope's variance spread
    # over them valid; resting on two (the face's ends, 2 effective degrees of freedom) refused
    tr = _run(catalogue, euro_frame, euro_frame.landmarks_px)
    est = replace(tr.estimate, sigma=Pose(tr.estimate.sigma.depth_mm, tr.estimate.sigma.offset_mm, 0.2))
    lm = Landmarks(euro_frame.landmarks_px, np.ones(4))
    expected = euro_frame.request.expected
    spread = replace(est, plane=replace(est.plane, fit=replace(est.plane.fit, n_clusters=60, slope_dof=40.0)))
    assert judge(spread, lm, expected, ValiditySettings(), Envelope()).code is ResultCode.OK
    ends = replace(spread, plane=replace(spread.plane, fit=replace(spread.plane.fit, slope_dof=2.0)))
    verdict = judge(ends, lm, expected, ValiditySettings(), Envelope())
    assert verdict.failed == ("yaw_uncertainty",), verdict.detail
    # the clusters alone (no slope factor) would have let it pass
    tol = ends.face.tolerance[2]
    assert 0.2 * yaw_multiplier(ends.plane.fit, 3.0, slope_dof_factor=0.0) <= tol < 0.2 * yaw_multiplier(ends.plane.fit, 3.0)


def test_a_camera_whose_depth_reads_long_is_refused_until_its_depth_scale_is_calibrated(catalogue):
    """Depth 1.5 % long, as an uncalibrated D455's can be, puts a Euro pallet at 1.8 m 27 mm too far (the
    tolerance is 18 mm) while the plane fits as well as ever: nothing in the residuals shows it. With the
    built-in depth scale uncertainty (an uncalibrated camera's) the pose is refused on its depth
    uncertainty; with a calibrated camera's uncertainty the same scene at the true scale is valid."""
    euro = catalogue.get("euro_pallet")
    true = Pose(1800.0, 40.0, 3.0)
    scene = Scene([Placed(euro, true)], seed=11)
    frame, T = render(scene)
    det = OracleLandmarkDetector()
    det.set_truth(landmarks_of(euro, true, scene), 0)
    request = DetectionRequest(euro.code, Pose(1800.0, 0.0, 0.0))
    long = replace(frame, depth=np.round(frame.depth.astype(float) * 1.015).astype(frame.depth.dtype))
    tr = Pipeline(catalogue, det).process_traced(long, request, T)
    assert tr.raw_pose.depth_mm - true.depth_mm > 0.01 * true.depth_mm  # the estimate is out of tolerance...
    assert not tr.result.valid and "depth_uncertainty" in tr.result.failed_checks, tr.result.detail  # ...and refused
    calibrated = Pipeline(catalogue, det, CALIBRATED).process(frame, request, T)
    assert calibrated.valid, calibrated.detail
    assert abs(calibrated.pose.depth_mm - true.depth_mm) < 0.01 * true.depth_mm
