"""Unsure corners placed from the pose and the face rectangle, only where the pose fits the sure ones."""

from __future__ import annotations

import numpy as np
import pytest
from generated_frames import generated

from appliance.domain import DetectionRequest, Landmarks, Pose, ResultCode
from appliance.geometry import pose_from_model_to_camera
from appliance.pipeline import Pipeline
from appliance.pose.completion import complete_landmarks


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
    # nothing unsure, or too few sure corners to check the pose against
    assert complete_landmarks(Landmarks(lm.points, np.full(4, 0.9)), true, *args) is None
    assert complete_landmarks(Landmarks(lm.points, np.array([0.1, 0.1, 0.9, 0.1])), true, *args) is None


def test_the_pipeline_reports_placed_corners_and_judges_the_detected_ones(catalogue, occluded):
    s, lm, true_px, _ = occluded

    class Fixed:
        def detect(self, frame, carrier, expected, vehicle_from_camera):
            return lm

    req = DetectionRequest(catalogue.get("euro_pallet").code, s.request.expected)
    tr = Pipeline(catalogue, Fixed()).process_traced(s.frame, req, s.vehicle_from_camera)
    assert tr.detected is lm
    # refused for the unsure corner: validity judges what the detector said
    assert tr.result.code is ResultCode.LOW_CONFIDENCE and "landmark_confidence" in tr.result.failed_checks
    reported = tr.result.landmarks
    assert reported.placed == (True, False, False, True), tr.result.detail
    err = np.linalg.norm(reported.points - true_px, axis=1)
    assert err[[0, 3]].max() < 2.0  # from 12 px off to where the corners are
    off = Pipeline(catalogue, Fixed(), pose=Pipeline(catalogue, Fixed()).pose_settings.model_copy(
        update={"place_unsure_below": 0.0})).process(s.frame, req, s.vehicle_from_camera)
    assert off.landmarks is lm and off.code is tr.result.code
