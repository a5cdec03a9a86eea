"""A turned box's side wall beside its face edge: the edge shows in fewer rows, and is still the edge."""

from __future__ import annotations

import pytest

from appliance.domain import DetectionRequest, ResultCode
from appliance.geometry import pose_from_model_to_camera
from appliance.pipeline import Pipeline
from appliance.pose.estimator import edge_confirmed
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
    pipe = Pipeline(catalogue, detector)
    trace = pipe.process_traced(sample.frame, DetectionRequest(klt.code, sample.request.expected, request_id=1),
                                sample.vehicle_from_camera)
    left = trace.estimate.left
    # the depth finds the edge in every row, but against the wall its colour step is weak: only about half
    # the rows give a colour edge, and those agree
    assert 0.4 <= left.share < 0.5
    assert edge_confirmed(left, pipe.validity) and not edge_confirmed(left, ValiditySettings(min_edge_row_share=0.5))
    assert trace.estimate.width_mm == pytest.approx(klt.face.width_mm, abs=3.0)
    assert trace.result.code is ResultCode.OK, trace.result.detail
    true = pose_from_model_to_camera(sample.carriers[sample.request.target].model_to_camera,
                                     sample.vehicle_from_camera.inverse())
    error = trace.result.pose.minus(true)
    assert abs(error.depth_mm) <= 0.01 * true.depth_mm and abs(error.offset_mm) <= 0.01 * true.depth_mm
    assert abs(error.yaw_deg) <= 1.0
