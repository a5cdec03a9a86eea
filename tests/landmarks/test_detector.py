"""The onnx detector plugin: loader checks, passes on a frame, no torch on the runtime path."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

from appliance import registry
from appliance.domain import Landmarks, Pose
from appliance.errors import ModelError
from plugins.detectors.onnx_landmarks import DEFAULT_MODEL, OnnxLandmarkDetector, Options

from .tinyframes import intrinsics, render

REPO = Path(__file__).resolve().parents[2]


def _copy_model(src: Path, dst_dir: Path) -> Path:
    dst = dst_dir / src.name
    shutil.copy2(src, dst)
    shutil.copy2(src.with_suffix(".json"), dst.with_suffix(".json"))
    return dst


def test_registry_finds_the_plugin_and_its_options():
    cls = registry.load("detectors", "onnx")
    assert cls is OnnxLandmarkDetector and cls.Options is Options
    assert Options().model_path == DEFAULT_MODEL
    with pytest.raises(ValueError):
        Options.model_validate({"max_passes": 0})


def test_loader_refuses_an_altered_model(tiny_model, tmp_path):
    path = _copy_model(Path(tiny_model[0]["onnx"]), tmp_path)
    with open(path, "ab") as f:
        f.write(b"\0")
    det = OnnxLandmarkDetector({"model_path": path})
    with pytest.raises(ModelError, match="sha256 is .* but landmarks.json says"):
        det.load()


def test_loader_refuses_a_model_whose_input_shape_differs_from_its_spec(tiny_model, tmp_path):
    path = _copy_model(Path(tiny_model[0]["onnx"]), tmp_path)
    side = path.with_suffix(".json")
    doc = json.loads(side.read_text())
    doc["input_spec"]["width"] = 160
    side.write_text(json.dumps(doc))
    det = OnnxLandmarkDetector({"model_path": path})
    with pytest.raises(ModelError, match=r"input 'colour' has shape \(batch, 3, 128, 128\) but the input spec "
                                         r"needs \(batch, 3, 128, 160\)"):
        det.load()


def test_loader_names_a_missing_model_or_sidecar(tiny_model, tmp_path):
    with pytest.raises(ModelError, match="does not exist"):
        OnnxLandmarkDetector({"model_path": tmp_path / "nope.onnx"}).load()
    path = tmp_path / "landmarks.onnx"
    shutil.copy2(tiny_model[0]["onnx"], path)
    with pytest.raises(ModelError, match="sidecar landmarks.json .* is missing"):
        OnnxLandmarkDetector({"model_path": path}).load()


@pytest.mark.parametrize("max_passes,refine,want", [(1, 1, 1), (2, 1, 2), (3, 0, None), (4, 2, None)])
def test_detect_on_a_frame_gives_image_landmarks(tiny_model, catalogue, max_passes, refine, want):
    det = OnnxLandmarkDetector({"model_path": tiny_model[0]["onnx"], "max_passes": max_passes,
                                "refine_passes": refine})
    det.load()
    ct = catalogue.get("klt_6280") if catalogue.by_name("klt_6280") else list(catalogue)[0]
    frame, v_from_c, _ = render(ct, Pose(2100.0, 80.0, 4.0), intrinsics(), np.random.default_rng(2))
    lm = det.detect(frame, ct, Pose(2000.0, 0.0, 0.0), v_from_c)
    assert isinstance(lm, Landmarks)
    assert np.all(np.isfinite(lm.points)) and np.all((lm.confidence >= 0) & (lm.confidence <= 1))
    if want is not None:
        assert det.last_passes == want
    else:
        assert 1 + refine <= det.last_passes <= max_passes  # re-centred passes bounded, refinement kept


@pytest.mark.skipif(not DEFAULT_MODEL.is_file(), reason="no shipped model yet")
def test_shipped_models_load_with_their_hash_and_shape():
    for name in ("landmarks.onnx", "landmarks_paper.onnx"):
        det = OnnxLandmarkDetector({"model_path": DEFAULT_MODEL.parent / name, "warmup_runs": 1})
        det.load()
        assert det.info is not None and det.info.sha256


def test_runtime_path_never_imports_torch(tiny_model, catalogue):
    code = textwrap.dedent(f"""
        import sys
        import numpy as np
        from appliance.catalogue import load_catalogue
        from appliance.domain import Pose
        from appliance import registry
        from tests.landmarks.tinyframes import intrinsics, render
        cls = registry.load("detectors", "onnx")
        det = cls({{"model_path": {str(tiny_model[0]["onnx"])!r}}})
        det.load()
        ct = list(load_catalogue())[0]
        frame, v, _ = render(ct, Pose(2000.0, 0.0, 0.0), intrinsics(), np.random.default_rng(0))
        det.detect(frame, ct, Pose(2000.0, 0.0, 0.0), v)
        bad = sorted(m for m in sys.modules if m == "torch" or m.startswith(("torch.", "appliance.training")))
        print("IMPORTED", bad)
        sys.exit(1 if bad else 0)
    """)
    proc = subprocess.run([sys.executable, "-c", code], cwd=REPO, capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert "IMPORTED []" in proc.stdout


@pytest.fixture(scope="module")
def approach_frame():
    from appliance.synth.generator import approach_sequence

    return list(approach_sequence(np.random.default_rng(3), "euro_pallet", 2, 30.0,
                                  start_depth_mm=2000.0, end_depth_mm=1990.0))[1]


@pytest.mark.skipif(not DEFAULT_MODEL.is_file(), reason="no shipped model yet")
def test_a_hint_at_the_corners_takes_one_pass_and_one_elsewhere_falls_back_to_the_search(catalogue, approach_frame):
    s = approach_frame
    ct = catalogue.get(s.request.carrier_type)
    truth = np.asarray(s.landmarks_px)
    det = OnnxLandmarkDetector({"warmup_runs": 0})
    det.load()

    def err(lm):
        return float(np.linalg.norm(lm.points - truth, axis=1).mean())

    full = det.detect(s.frame, ct, s.request.expected, s.vehicle_from_camera)
    search_passes = det.last_passes
    assert search_passes >= 2 and err(full) < 3.0
    # where the corners were a frame ago, a couple of pixels off
    near = det.detect(s.frame, ct, s.request.expected, s.vehicle_from_camera, hint=full.points + 2.0)
    assert det.last_passes == 1
    assert err(near) < err(full) + 1.0
    # a hint beside the carrier: that pass is not confident, the usual search answers
    away = det.detect(s.frame, ct, s.request.expected, s.vehicle_from_camera, hint=full.points + [0.0, 150.0])
    assert det.last_passes == search_passes + 1
    np.testing.assert_allclose(away.points, full.points)
    # a malformed hint is no hint
    for bad in (np.full((4, 2), np.nan), np.zeros((3, 2))):
        lm = det.detect(s.frame, ct, s.request.expected, s.vehicle_from_camera, hint=bad)
        assert det.last_passes == search_passes
        np.testing.assert_allclose(lm.points, full.points)


@pytest.mark.skipif(not DEFAULT_MODEL.is_file(), reason="no shipped model yet")
def test_hints_switched_off_give_every_frame_the_full_search(catalogue, approach_frame):
    from appliance.domain import DetectionRequest
    from appliance.pipeline import Pipeline

    s = approach_frame
    ct = catalogue.get(s.request.carrier_type)
    det = OnnxLandmarkDetector({"warmup_runs": 0, "use_hints": False})
    det.load()
    assert OnnxLandmarkDetector({"warmup_runs": 0}).uses_hint and not det.uses_hint
    Pipeline(catalogue, det).process(s.frame, DetectionRequest(ct.code, s.request.expected, request_id=1),
                                     s.vehicle_from_camera, hint=np.asarray(s.landmarks_px))
    assert det.last_passes >= 2
