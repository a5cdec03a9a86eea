"""The catalogue's solid parts where the pose puts them: depth at the reference regions."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from generated_frames import generated
from scene import CALIBRATED

from appliance.domain import DetectionRequest, Landmarks, Pose, ResultCode
from appliance.geometry import pose_from_model_to_camera
from appliance.pipeline import Pipeline
from appliance.pose.face import face_model
from appliance.pose.oracle import OracleLandmarkDetector
from appliance.pose.pattern import RegionSupport, region_support
from appliance.pose.validity import Envelope, judge


@pytest.fixture(scope="module")
def euro(catalogue):
    s = generated(catalogue, "euro_pallet", 0)
    true = pose_from_model_to_camera(s.carriers[s.request.target].model_to_camera, s.vehicle_from_camera.inverse())
    return s, true


@pytest.fixture(scope="module")
def traced(catalogue, euro):
    """The euro frame through the pipeline with the true corners: its estimate, corners and validity settings."""
    s, _ = euro
    det = OracleLandmarkDetector()
    det.set_truth(s.landmarks_px, 0)
    pipeline = Pipeline(catalogue, det, CALIBRATED)
    tr = pipeline.process_traced(s.frame, DetectionRequest(catalogue.get("euro_pallet").code, s.request.expected),
                                  s.vehicle_from_camera)
    lm = Landmarks(np.asarray(s.landmarks_px, dtype=float), np.ones(4))
    return tr, lm, pipeline.validity


def test_at_the_true_pose_the_blocks_are_on_the_face_and_beside_it_they_are_holes(catalogue, euro):
    s, true = euro
    fm = face_model(catalogue.get("euro_pallet"))
    cam = s.vehicle_from_camera.inverse()
    at_true = {r.name: r for r in region_support(s.frame, fm, true, cam, 15.0, 200.0, 10000.0)}
    assert all(r.seen >= 10 and r.behind_share < 0.2 for r in at_true.values()), at_true
    # 200 mm to one side: the outer and middle blocks land on the pockets (holes through the pallet)
    shifted = Pose(true.depth_mm, true.offset_mm + 200.0, true.yaw_deg)
    beside = {r.name: r for r in region_support(s.frame, fm, shifted, cam, 15.0, 200.0, 10000.0)}
    assert beside["block_middle"].behind_share > 0.6, beside


def test_a_region_with_depth_behind_the_face_refuses(euro, traced):
    s, _ = euro
    tr, lm, settings = traced
    assert tr.result.valid and len(tr.estimate.pattern.regions) == 5
    for behind, valid in ((2, True), (12, False)):
        pattern = replace(tr.estimate.pattern, regions=(RegionSupport("block_middle", 15, behind, 0),
                                                        *tr.estimate.pattern.regions[1:]))
        verdict = judge(replace(tr.estimate, pattern=pattern), lm, s.request.expected, settings, Envelope())
        assert (verdict.code is ResultCode.OK) is valid, verdict.detail
        if not valid:
            assert verdict.failed == ("face_pattern",) and "block_middle" in verdict.detail
    # too few points seen (hidden or no depth): the region is not judged
    few = replace(tr.estimate.pattern, regions=(RegionSupport("block_middle", 4, 4, 11), *tr.estimate.pattern.regions[1:]))
    assert judge(replace(tr.estimate, pattern=few), lm, s.request.expected, settings, Envelope()).code is ResultCode.OK


def test_a_narrower_block_refuses_as_the_drawing_and_passes_where_the_catalogue_says_it_varies(catalogue):
    """A pallet whose left block is 40 mm narrower than the Euro pallet's drawing (three of the five
    columns of its reference region over the gap behind): judged as the drawing, face_pattern refuses it;
    with a catalogue variant saying the block's inner side lies anywhere in 300-360 mm, those points are
    left out and the same frame is valid."""
    from scene import Placed, Scene, landmarks_of, render

    from appliance.catalogue import Catalogue

    euro = catalogue.get("euro_pallet")
    narrow = {"name": "narrow_block", "family": "other_make",
              "change": [{"part": "block_front_left", "min_mm": [0, [300, 360], 22]}]}
    declared = type(euro).model_validate({**euro.model_dump(), "variants": [narrow]})
    drawing_only = type(euro).model_validate({**euro.model_dump(), "variants": []})
    built = euro.model_copy(update={"parts": declared.variant_parts(declared.variants[0], lambda lo, hi: hi)})
    assert face_model(declared).varies(np.array([340.0, 380.0, 0.0]), np.array([60.0, 60.0, 60.0])).tolist() == \
        [True, False, False]
    pose = Pose(1500.0, 30.0, 3.0)
    scene = Scene([Placed(built, pose)], seed=4)
    frame, T = render(scene)
    det = OracleLandmarkDetector()
    det.set_truth(landmarks_of(built, pose, scene), 0)
    request = DetectionRequest(euro.code, Pose(1500.0, 0.0, 0.0))
    as_drawn = Pipeline(Catalogue((drawing_only,)), det, CALIBRATED).process(frame, request, T)
    assert as_drawn.failed_checks == ("face_pattern",) and "block_left" in as_drawn.detail, as_drawn.detail
    as_varying = Pipeline(Catalogue((declared,)), det, CALIBRATED).process(frame, request, T)
    assert as_varying.code is ResultCode.OK, as_varying.detail


def test_above_the_top_edge_a_mesh_box_base_continues_where_a_pallet_ends(catalogue):
    from scene import Placed, Scene, render

    from appliance.pose.pattern import above_top

    euro, box = catalogue.get("euro_pallet"), catalogue.get("gitterbox")
    fm = face_model(euro)
    at = Pose(2000.0, 0.0, 3.0)
    for carrier, continues in ((euro, False), (box, True)):
        frame, T = render(Scene([Placed(carrier, at)], seed=2))
        band = above_top(frame, fm, at, T.inverse(), 15.0, 200.0, 10000.0)
        assert band.seen >= 9, band
        assert (band.on_face_share > 0.8) is continues, (carrier.name, band)


def test_a_face_that_continues_above_its_top_refuses_only_a_one_edge_pose(euro, traced):
    s, _ = euro
    tr, lm, settings = traced
    est = tr.estimate
    assert tr.result.valid and est.pattern.above_top is not None
    continues = replace(est.pattern, above_top=RegionSupport("above the top edge", 16, 0, 0))
    assert judge(replace(est, pattern=continues), lm, s.request.expected, settings, Envelope()).code is ResultCode.OK
    hidden_left = replace(est.edges.left, rows=0, hidden_rows=est.edges.left.rows_searched)
    one_edge = replace(est, edges=replace(est.edges, left=hidden_left), pattern=continues)
    verdict = judge(one_edge, lm, s.request.expected, settings, Envelope())
    assert verdict.failed == ("face_top",), verdict.detail
    flush = replace(est.pattern, above_top=RegionSupport("above the top edge", 16, 14, 0))
    assert judge(replace(one_edge, pattern=flush), lm, s.request.expected, settings, Envelope()).code is ResultCode.OK


def test_in_its_pockets_an_industrial_pallet_placed_on_a_euro_pallet_finds_the_middle_block(catalogue):
    # a Euro pallet whose right side is hidden, answered as the 200 mm wider industrial pallet by its
    # left edge: that pose puts the industrial pallet's left pocket over the Euro pallet's middle block
    from scene import Placed, Scene, render

    from appliance.pose.pattern import pocket_support

    euro, industrial = catalogue.get("euro_pallet"), catalogue.get("industrial_pallet")
    true = Pose(1400.0, 0.0, 3.0)
    frame, T = render(Scene([Placed(euro, true)], seed=4))
    cam = T.inverse()
    right = {r.name: r for r in pocket_support(frame, face_model(euro), true, cam, 25.0, 200.0, 10000.0)}
    assert all(r.seen >= 10 and r.on_face_share == 0.0 for r in right.values()), right
    # the industrial face's left edge on the Euro pallet's: its centre 100 mm to the right
    c, s = np.cos(np.radians(true.yaw_deg)), np.sin(np.radians(true.yaw_deg))
    wrong = Pose(true.depth_mm + 100.0 * s, true.offset_mm - 100.0 * c, true.yaw_deg)
    got = {r.name: r for r in pocket_support(frame, face_model(industrial), wrong, cam, 25.0, 200.0, 10000.0)}
    assert got["pocket_left"].seen >= 10 and got["pocket_left"].on_face_share > 0.3, got


def test_a_pocket_with_depth_on_the_face_refuses(euro, traced):
    s, _ = euro
    tr, lm, settings = traced
    est = tr.estimate
    pockets = est.pattern.pockets
    assert tr.result.valid and [r.name for r in pockets] == ["pocket_left", "pocket_right"], pockets
    for solid, valid in ((2, True), (6, False)):
        pattern = replace(est.pattern, pockets=(RegionSupport("pocket_left", 15, 15 - solid, 0), pockets[1]))
        verdict = judge(replace(est, pattern=pattern), lm, s.request.expected, settings, Envelope())
        assert (verdict.code is ResultCode.OK) is valid, verdict.detail
        if not valid:
            assert verdict.failed == ("face_pockets",) and "pocket_left" in verdict.detail
    # a pocket hidden by something nearer is not judged
    hidden = replace(est.pattern, pockets=(RegionSupport("pocket_left", 3, 0, 12), pockets[1]))
    assert judge(replace(est, pattern=hidden), lm, s.request.expected, settings, Envelope()).code is ResultCode.OK


def test_the_band_above_the_top_is_sampled_only_where_the_catalogue_holds_a_taller_type(catalogue):
    # Above a mesh box's top a stacked box's feet lie on its face plane. No type of the catalogue is taller
    # than a mesh box, so that band cannot be a taller carrier's front: it is not sampled for a mesh box
    # request (face_top has nothing to judge), and still is for a pallet, or where the catalogue is unknown.
    from scene import Placed, Scene, landmarks_of, render

    from appliance.pose.estimator import PoseEstimator

    box, euro = catalogue.get("gitterbox"), catalogue.get("euro_pallet")
    at = Pose(2400.0, 0.0, 0.0)
    scene = Scene([Placed(box, at)], seed=4)
    frame, T = render(scene)
    unprepared, prepared = PoseEstimator(CALIBRATED), PoseEstimator(CALIBRATED)
    prepared.prepare(catalogue)
    assert not prepared.taller_type_possible(face_model(box)) and prepared.taller_type_possible(face_model(euro))
    assert unprepared.taller_type_possible(face_model(box))   # no catalogue known: any type may be taller
    lm = Landmarks(landmarks_of(box, at, scene), np.ones(4))
    assert prepared.estimate(frame, lm, box, T).pattern.above_top is None
    assert unprepared.estimate(frame, lm, box, T).pattern.above_top is not None
