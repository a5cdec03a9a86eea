"""A box's side wall in view beside its face edge: the edge shows in fewer rows, is still the edge, and may
lie outside it by as much as the wall shows (its uncertainty says so)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scene import CALIBRATED

from appliance.domain import DetectionRequest, ResultCode
from appliance.geometry import pose_from_model_to_camera
from appliance.pipeline import Pipeline
from appliance.pose.edges import EdgeFit, side_in_view_mm, with_side_in_view
from appliance.pose.evidence import edge_confirmed
from appliance.pose.settings import ValiditySettings
from appliance.synth.generator import frame_rng, render_sample
from appliance.synth.sampling import sample_scene
from plugins.detectors.onnx_landmarks import DEFAULT_MODEL, OnnxLandmarkDetector


@pytest.fixture(scope="module")
def klt_with_its_left_wall_in_view(catalogue):
    """Frame 4/73 of `synth DIR --frames 1000 --seed 9015 --split test --resolution 1280x720`: a KLT at 2.1 m,
    fully in view, turned so that its left side wall continues the face beyond its left edge."""
    spec = sample_scene(frame_rng(9015, "test", 473), catalogue, None, (1280, 720), None)
    return render_sample(spec, catalogue)


def test_an_edge_beside_a_visible_side_wall_is_confirmed_and_gives_the_catalogue_width(
        catalogue, klt_with_its_left_wall_in_view):
    sample = klt_with_its_left_wall_in_view
    klt = catalogue.get(sample.request.carrier_type)
    assert klt.name == "klt_6280" and sample.carriers[sample.request.target].visible_fraction > 0.99
    detector = OnnxLandmarkDetector({"model_path": DEFAULT_MODEL, "warmup_runs": 0})
    detector.load()
    pipe = Pipeline(catalogue, detector, CALIBRATED)
    trace = pipe.process_traced(sample.frame, DetectionRequest(klt.code, sample.request.expected, request_id=1),
                                sample.vehicle_from_camera)
    left = trace.estimate.edges.left
    # the depth finds the edge in every row, but against the wall its colour step is weak: only some of
    # the rows give a colour edge (two thirds with the KLT's actual 396 mm face), and those agree
    assert 0.4 <= left.share < 0.8
    assert edge_confirmed(left) and not edge_confirmed(left, min_row_share=left.share + 0.05)
    # the width the two edges give is the catalogue's within face_width's share of it (2 %: 7.9 mm; its 20 mm
    # floor is for small faces); the wall beside the edge moves it outward a little: 399.0 mm with fd64815a
    share = ValiditySettings().face_width_tolerance_pct / 100.0
    assert trace.estimate.size.width_mm == pytest.approx(klt.face.width_mm, abs=share * klt.face.width_mm)
    assert trace.result.code is ResultCode.OK, trace.result.detail
    true = pose_from_model_to_camera(sample.carriers[sample.request.target].model_to_camera,
                                     sample.vehicle_from_camera.inverse())
    error = trace.result.pose.minus(true)
    assert abs(error.depth_mm) <= 0.01 * true.depth_mm and abs(error.offset_mm) <= 0.01 * true.depth_mm
    assert abs(error.yaw_deg) <= 1.0


def test_the_side_in_view_is_where_the_back_of_that_side_lands_on_the_face_plane():
    # face square to the vehicle 1000 mm ahead of the camera; along-face coordinate s = vehicle y
    normal, rho, camera = np.array([1.0, 0.0]), 1000.0, np.zeros(2)
    # a carrier left of the camera shows its right side: the side's back end, 600 mm behind the face at
    # y = 100, is seen along the ray through (1000, 62.5), 37.5 mm outward of the right edge
    assert side_in_view_mm(100.0, -1, normal, rho, camera, 600.0) == pytest.approx(37.5)
    assert side_in_view_mm(500.0, 1, normal, rho, camera, 600.0) == 0.0  # its left side faces away
    assert side_in_view_mm(-100.0, -1, normal, rho, camera, 600.0) == 0.0  # straight ahead: neither side


def test_an_edge_with_its_side_in_view_gets_up_to_half_the_bias_bound_as_uncertainty():
    normal, rho, camera = np.array([1.0, 0.0]), 1000.0, np.zeros(2)
    right = EdgeFit(100.0, 0.8, 20, 20, 20)
    wide = with_side_in_view(right, -1, normal, rho, camera, 600.0, 2.5, 4.0)  # 37.5 mm in view, bound 10 mm
    assert wide.s_mm == right.s_mm and wide.side_view_mm == pytest.approx(37.5)
    assert wide.sigma_mm == pytest.approx(math.hypot(0.8, 5.0))
    narrow = with_side_in_view(right, -1, normal, rho, camera, 60.0, 2.5, 4.0)  # 5.7 mm in view: that bounds it
    assert narrow.sigma_mm == pytest.approx(math.hypot(0.8, 0.5 * 100.0 * 60.0 / 1060.0))
    assert with_side_in_view(EdgeFit(-100.0, 0.8, 20, 20, 20), -1, normal, rho, camera, 600.0, 2.5, 4.0).sigma_mm == 0.8


@pytest.fixture(scope="module")
def dark_klt_with_its_right_side_in_view(catalogue):
    """Frame 15/56 of `synth DIR --frames 3000 --seed 9020 --split test`: a dark KLT at 0.87 m, 640x480, its left
    edge behind an occluder and its right side in view beyond its right edge, in the same dark plastic."""
    return render_sample(sample_scene(frame_rng(9020, "test", 1556), catalogue), catalogue)


def test_a_single_edge_with_its_side_in_view_does_not_give_a_valid_pose_that_is_off(
        catalogue, dark_klt_with_its_right_side_in_view):
    sample = dark_klt_with_its_right_side_in_view
    klt = catalogue.get(sample.request.carrier_type)
    detector = OnnxLandmarkDetector({"model_path": DEFAULT_MODEL, "warmup_runs": 0})
    detector.load()
    true = pose_from_model_to_camera(sample.carriers[sample.request.target].model_to_camera,
                                     sample.vehicle_from_camera.inverse())
    request = DetectionRequest(klt.code, sample.request.expected, request_id=1)

    def run(pose_settings):
        trace = Pipeline(catalogue, detector, pose_settings).process_traced(sample.frame, request,
                                                                           sample.vehicle_from_camera)
        return trace, trace.estimate.pose.minus(true)

    # the right edge is found at the outer end of the side in view, about 10 mm beyond the corner; with
    # its uncertainty left as the rows' scatter, the one-edge pose was VALID and outside tolerance
    trace, error = run(CALIBRATED.model_copy(update={"edge_side_view_px": 0}))
    assert trace.estimate.lateral_source == "right edge" and trace.estimate.edges.right.side_view_mm == 0.0
    assert trace.result.valid and abs(error.offset_mm) > 0.01 * true.depth_mm
    trace, error = run(CALIBRATED)
    assert trace.estimate.edges.right.side_view_mm > 5.0
    assert not trace.result.valid, f"VALID with offset error {error.offset_mm:.1f} mm"
    assert "offset_uncertainty" in trace.result.failed_checks
    assert "in view beyond the edge: right side" in trace.result.detail  # what the diagnostic image says why
