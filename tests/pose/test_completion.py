"""Unsure corners placed from the pose and the face rectangle, only where the pose fits the sure ones."""

from __future__ import annotations

import numpy as np
import pytest
from generated_frames import generated
from scene import CALIBRATED, Placed, Scene, landmarks_of, render

from appliance.detector import LandmarkDetector
from appliance.domain import DetectionRequest, Landmarks, Pose, ResultCode
from appliance.geometry import pose_from_model_to_camera
from appliance.pipeline import Pipeline
from appliance.pose.completion import complete_landmarks, corners_to_place, place_unsure_corners
from appliance.pose.estimator import PoseEstimator
from appliance.pose.settings import PoseSettings, ValiditySettings
from appliance.pose.validity import Envelope

FACTOR = PoseSettings().place_envelope_factor


@pytest.fixture(scope="module")
def occluded(catalogue):
    """A synthetic Euro pallet frame; its left corners are reported 12 px off with low confidence."""
    s = generated(catalogue, "euro_pallet", 3)
    true_px = np.asarray(s.landmarks_px, dtype=float)
    guessed = true_px.copy()
    guessed[[0, 3]] += np.array([12.0, 4.0])  # an occluder's edge, not the corner
    lm = Landmarks(guessed, np.array([0.12, 0.9, 0.9, 0.3]))
    true = pose_from_model_to_camera(s.carriers[s.request.target].model_to_camera, s.vehicle_from_camera.inverse())
    return s, lm, true_px, true


def test_unsure_corners_go_where_the_pose_puts_the_rectangle(catalogue, occluded):
    s, lm, true_px, true = occluded
    c = complete_landmarks(lm, true, catalogue.get("euro_pallet"), s.frame.intrinsics, s.vehicle_from_camera, 0.5, 4.0)
    assert c is not None and c.landmarks.placed == (True, False, False, True)
    np.testing.assert_allclose(c.landmarks.points, true_px, atol=1e-6)  # the sure ones are kept as they were
    np.testing.assert_array_equal(c.landmarks.confidence, lm.confidence)
    assert c.residual_px < 1e-6


def test_no_placement_when_the_pose_misses_the_sure_corners(catalogue, occluded):
    s, lm, _, true = occluded
    ct = catalogue.get("euro_pallet")
    args = (ct, s.frame.intrinsics, s.vehicle_from_camera, 0.5, 4.0)
    wrong = Pose(true.depth_mm, true.offset_mm + 60.0, true.yaw_deg)
    assert complete_landmarks(lm, wrong, *args) is None
    assert complete_landmarks(lm, None, *args) is None
    # nothing unsure
    assert complete_landmarks(Landmarks(lm.points, np.full(4, 0.9)), true, *args) is None


def test_of_three_unsure_corners_the_two_least_confident_are_placed(catalogue, occluded):
    s, lm, true_px, true = occluded  # corners 0 and 3 are 12 px off
    ct = catalogue.get("euro_pallet")
    args = (ct, s.frame.intrinsics, s.vehicle_from_camera, 0.6, 4.0)
    c = complete_landmarks(Landmarks(lm.points, np.array([0.3, 0.55, 0.9, 0.2])), true, *args)
    assert c is not None and c.landmarks.placed == (True, False, False, True)
    np.testing.assert_allclose(c.landmarks.points, true_px, atol=1e-6)
    # the 0.55 corner is left to check the pose against: a wrong one refuses the placement
    assert complete_landmarks(Landmarks(lm.points, np.array([0.3, 0.2, 0.9, 0.55])), true, *args) is None
    assert corners_to_place(np.array([0.1, 0.1, 0.1, 0.1]), 0.6).tolist() == [True, True, False, False]


def test_the_pipeline_reports_placed_corners_and_judges_the_detected_ones(catalogue, occluded):
    s, lm, true_px, _ = occluded

    class Fixed(LandmarkDetector):
        def detect(self, frame, carrier, expected, vehicle_from_camera):
            return lm

    req = DetectionRequest(catalogue.get("euro_pallet").code, s.request.expected)
    floor = ValiditySettings(min_landmark_confidence=0.2)  # a site's confidence floor, to see what is judged
    tr = Pipeline(catalogue, Fixed(None), CALIBRATED, validity=floor).process_traced(s.frame, req, s.vehicle_from_camera)
    assert tr.detected is lm
    # refused for the unsure corner: validity judges what the detector said, not the placed corners
    assert tr.result.code is ResultCode.LOW_CONFIDENCE and "landmark_confidence" in tr.result.failed_checks
    reported = tr.result.landmarks
    assert reported.placed == (True, False, False, True), tr.result.detail
    assert {"pose", "validity", "placement"} <= tr.result.stage_ms.keys()  # placement is timed on its own
    err = np.linalg.norm(reported.points - true_px, axis=1)
    assert err[[0, 3]].max() < 2.0  # from 12 px off to where the corners are
    off = Pipeline(catalogue, Fixed(None), pose=CALIBRATED.model_copy(
        update={"place_unsure_below": 0.0}), validity=floor).process(s.frame, req, s.vehicle_from_camera)
    assert off.landmarks is lm and off.code is tr.result.code


def _stretched_over_occluder(catalogue, klt_pose: Pose):
    """A Euro pallet at 2 m behind a yawed KLT that hides its right end; the detector puts the right
    corners 40 px too far right, unsure, so the landmark quadrilateral reaches over the KLT."""
    eu = catalogue.get("euro_pallet")
    true = Pose(2000.0, 0.0, 2.0)
    sc = Scene([Placed(eu, true), Placed(catalogue.get("klt_6280"), klt_pose, (40, 90, 170))], seed=3)
    frame, T = render(sc)
    true_px = landmarks_of(eu, true, sc)
    guessed = true_px.copy()
    guessed[[1, 2]] += np.array([40.0, 0.0])
    return eu, frame, T, Landmarks(guessed, np.array([0.9, 0.3, 0.3, 0.9])), true_px


def test_unsure_corners_on_one_side_are_placed_at_the_pose_of_the_sure_half(catalogue):
    eu, frame, T, lm, true_px = _stretched_over_occluder(catalogue, Pose(1600.0, -400.0, 20.0))
    est = PoseEstimator().estimate(frame, lm, eu, T)
    # the plane of the whole quadrilateral leans onto the KLT: that pose misses the sure corners
    assert abs(est.pose.yaw_deg - 2.0) > 10.0
    assert complete_landmarks(lm, est.pose, eu, frame.intrinsics, T, 0.6, 4.0) is None
    placed = place_unsure_corners(PoseEstimator(), est, frame, lm, eu, T, Pose(2000.0, 0.0, 0.0), Envelope(), 0.6, 4.0,
                                  FACTOR)
    assert placed is not None and placed.sure_half and placed.landmarks.placed == (False, True, True, False)
    assert np.linalg.norm(placed.landmarks.points - true_px, axis=1).max() < 1.0


def test_a_carrier_just_beyond_the_envelope_edge_is_placed_too(catalogue):
    # expected 11.5 degrees from the true yaw of 2: beyond the envelope's 10, inside its widening
    eu, frame, T, lm, true_px = _stretched_over_occluder(catalogue, Pose(1600.0, -400.0, 20.0))
    est = PoseEstimator().estimate(frame, lm, eu, T)
    expected = Pose(2000.0, 0.0, -9.5)
    assert place_unsure_corners(PoseEstimator(), est, frame, lm, eu, T, expected, Envelope(), 0.6, 4.0, 1.0) is None
    placed = place_unsure_corners(PoseEstimator(), est, frame, lm, eu, T, expected, Envelope(), 0.6, 4.0, FACTOR)
    assert placed is not None and placed.sure_half
    assert np.linalg.norm(placed.landmarks.points - true_px, axis=1).max() < 1.0


def test_a_sure_half_pose_outside_the_envelope_places_nothing(catalogue):
    # more to the middle and turned further, the KLT takes part of the sure half too: searched everywhere,
    # that plane is 20 degrees off
    eu, frame, T, lm, true_px = _stretched_over_occluder(catalogue, Pose(1850.0, -300.0, 40.0))
    anywhere = PoseEstimator(PoseSettings(plane_search_envelope_factor=20.0))
    est = anywhere.estimate(frame, lm, eu, T)
    half = anywhere.estimate(frame, lm, eu, T, face_side=1)
    assert abs(half.pose.yaw_deg) > 10.0 * FACTOR
    assert place_unsure_corners(anywhere, est, frame, lm, eu, T, Pose(2000.0, 0.0, 0.0), Envelope(),
                                0.6, 4.0, FACTOR) is None
    # without the envelope the half face's pose would place them, since it fits the sure side, 10 px and more off
    wide = place_unsure_corners(anywhere, est, frame, lm, eu, T, Pose(2000.0, 0.0, 0.0),
                                Envelope(yaw_deg=90.0), 0.6, 4.0, FACTOR)
    assert wide is not None and wide.sure_half
    assert np.linalg.norm(wide.landmarks.points - true_px, axis=1).max() > 10.0


def test_the_search_window_keeps_the_plane_off_the_occluder(catalogue):
    # the same frame with the default window (twice the envelope around the expected pose): the KLT's
    # plane, 38 degrees from the pallet's, is not searched, and already the whole face's pose places the
    # corners, 40 px off before, within 3 px (2.5 with the EN 13698-1 deck of 145/100/145/100/145 boards)
    eu, frame, T, lm, true_px = _stretched_over_occluder(catalogue, Pose(1850.0, -300.0, 40.0))
    expected = Pose(2000.0, 0.0, 0.0)
    estimator = PoseEstimator()
    est = estimator.estimate(frame, lm, eu, T, window=estimator.search_window(expected, Envelope()))
    placed = place_unsure_corners(estimator, est, frame, lm, eu, T, expected, Envelope(), 0.6, 4.0, FACTOR)
    assert placed is not None and placed.landmarks.placed == (False, True, True, False)
    assert np.linalg.norm(placed.landmarks.points - true_px, axis=1).max() < 3.0
