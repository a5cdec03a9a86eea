"""The pipeline contract the service serves with (appliance.pipeline.PerceptionPipeline), over every
implementation: the product's Pipeline with the onnx model, with the oracle detector, and the tests' stand-in."""

from __future__ import annotations

import numpy as np
import pytest
from service_parts import StandInPipeline

from appliance.catalogue import load_catalogue
from appliance.domain import DetectionRequest, Pose, RGBDFrame
from appliance.geometry import CameraIntrinsics, CameraMounting
from appliance.landmarks.model_files import read_model_info
from appliance.pipeline import PerceptionPipeline, Pipeline
from appliance.pose.oracle import OracleLandmarkDetector
from plugins.detectors.onnx_landmarks import DEFAULT_MODEL, OnnxLandmarkDetector


def _onnx(use_hints: bool = True) -> Pipeline:
    return Pipeline(load_catalogue(), OnnxLandmarkDetector({"warmup_runs": 0, "use_hints": use_hints}))


SHIPPED_SHA256 = read_model_info(DEFAULT_MODEL, check_hash=False).sha256

# (name, make, uses_hint, traces_raw_pose, sha256 once open)
IMPLEMENTATIONS = [
    ("onnx", _onnx, True, True, SHIPPED_SHA256),
    ("onnx-without-hints", lambda: _onnx(use_hints=False), False, True, SHIPPED_SHA256),
    ("oracle", lambda: Pipeline(load_catalogue(), OracleLandmarkDetector()), False, True, None),
    ("stand-in", StandInPipeline, False, False, None),
]


def _frame_and_request():
    intr = CameraIntrinsics(64, 48, 40.0, 40.0, 31.5, 23.5)
    frame = RGBDFrame(np.zeros((48, 64, 3), np.uint8), np.full((48, 64), 1500, np.uint16), intr,
                      timestamp_s=1.0, frame_number=1)
    code = next(iter(load_catalogue())).code
    return frame, DetectionRequest(code, Pose(1500.0, 0.0, 0.0), 1), CameraMounting(z_mm=500.0).vehicle_from_camera()


@pytest.mark.parametrize("name, make, uses_hint, traces, sha256", IMPLEMENTATIONS, ids=[i[0] for i in IMPLEMENTATIONS])
async def test_every_pipeline_fills_in_the_contract_the_service_calls(name, make, uses_hint, traces, sha256):
    pipeline = make()
    assert isinstance(pipeline, PerceptionPipeline)
    assert pipeline.uses_hint is uses_hint and pipeline.traces_raw_pose is traces
    assert pipeline.model_sha256() is None  # nothing loaded yet
    await pipeline.open()
    try:
        assert pipeline.model_sha256() == sha256
        frame, request, vfc = _frame_and_request()
        trace = pipeline.process_traced(frame, request, vfc)
        assert pipeline.process(frame, request, vfc).code is trace.result.code
        located = pipeline.locate(frame, request, vfc)
        assert located is None or np.asarray(located).shape == (4, 2)
    finally:
        await pipeline.close()
        await pipeline.close()  # safe twice


def test_a_pipeline_that_fills_in_only_process_traced_has_the_defaults_of_the_base():
    pipeline = StandInPipeline()
    frame, request, vfc = _frame_and_request()
    assert pipeline.locate(frame, request, vfc) is None  # never sure where the corners are
    assert pipeline.process(frame, request, vfc, hint=np.zeros((4, 2))).valid  # a hint changes nothing
    assert pipeline.frames == [1]
