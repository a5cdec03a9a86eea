"""eval-landmarks on a tiny dataset: grouped figures for two models, timing, model card."""

from __future__ import annotations

import json
import re
import shutil

import numpy as np
import pytest

from appliance.cli import main
from appliance.domain import Pose
from appliance.geometry import CameraIntrinsics, RigidTransform, rot_y
from appliance.landmarks import metrics as M


def test_face_plane_error_is_the_distance_on_the_plane():
    intr = CameraIntrinsics(640, 480, 500.0, 500.0, 319.5, 239.5)
    # face plane facing the camera at z = 2000: model x axis along the camera's z axis
    m2c = RigidTransform(np.array([[0.0, -1.0, 0.0], [0.0, 0.0, -1.0], [1.0, 0.0, 0.0]]), np.array([0.0, 0.0, 2000.0]))
    corners = np.array([[0.0, 400.0, 144.0], [0.0, -400.0, 144.0], [0.0, -400.0, 0.0], [0.0, 400.0, 0.0]])
    true_uv = intr.project(m2c.apply(corners))
    px, mm = M.landmark_errors(true_uv + np.array([[5.0, 0.0]]), intr, m2c, corners)
    np.testing.assert_allclose(px, 5.0)
    np.testing.assert_allclose(mm, 5.0 * 2000.0 / 500.0, rtol=1e-9)
    # a tilted plane: the ray meets it farther than the pixel offset alone says
    tilted = RigidTransform(rot_y(np.radians(30)) @ m2c.R, m2c.t)
    _, mm_t = M.landmark_errors(intr.project(tilted.apply(corners)) + np.array([[5.0, 0.0]]), intr, tilted, corners)
    assert np.all(mm_t > 0)


def test_perturbation_classes():
    t = Pose(2000.0, 0.0, 0.0)
    assert M.perturbation_class(t, Pose(2040.0, 0.0, 2.0)) == M.PERTURBATION_CLASSES[0][1]
    assert M.perturbation_class(t, Pose(2000.0, -90.0, 0.0)) == M.PERTURBATION_CLASSES[1][1]
    assert M.perturbation_class(t, Pose(2000.0, 0.0, -9.5)) == M.PERTURBATION_CLASSES[2][1]
    assert M.perturbation_class(t, Pose(2250.0, 0.0, 0.0)) == M.OUTSIDE_CLASS


def test_eval_landmarks_prints_both_models_and_writes_the_card(tiny_model, tiny_dataset, tmp_path, capsys):
    onnx = tiny_model[0]["onnx"]
    card, js = tmp_path / "CARD.md", tmp_path / "figures.json"
    rc = main(["eval-landmarks", str(tiny_dataset), "--split", "val", "--model", onnx, "--paper-model", onnx,
               "--bench", "2", "--json", str(js), "--card", str(card)])
    assert rc == 0
    out = capsys.readouterr().out
    for text in ("type euro_pallet", "depth ", "perturbation ", "study regression", "within 2 cm", "--bench, 2 frames"):
        assert text in out
    doc = json.loads(js.read_text())
    assert doc["frames"] == 4
    st = doc["models"]["model"]["groups"]["all"]
    assert st["px"]["n"] == 16 and np.isfinite(st["cm"]["mean"])
    assert doc["models"]["model"]["bench_ms"]["n"] == 40
    # the same landmarks as the service reports them: unsure corners placed where the pose fits
    placed = doc["models"]["model"]["placed"]
    assert placed["groups"]["all"]["px"]["n"] == 16 and "unsure placed" in out
    assert placed["frames_placed"] <= placed["frames_unsure"] <= 4
    assert placed["corners_placed"] <= 2 * placed["frames_placed"]
    assert 0 <= placed["frames_sure_half"] <= placed["frames_placed"] and "sure half" in out
    by_class = placed["within_2cm_by_perturbation"]
    assert by_class and all(g.startswith("perturbation ") and 0 <= v <= 1 for g, v in by_class.items())
    assert "within 2 cm per perturbation class" in out
    assert "study regression" in doc["models"] and "placed" not in doc["models"]["study regression"]
    text = card.read_text()
    assert tiny_model[0]["sha256"] in text and "| all | 16 |" in text


def test_eval_landmarks_names_a_missing_split(tiny_model, tiny_dataset, capsys):
    rc = main(["eval-landmarks", str(tiny_dataset), "--split", "nope", "--model", tiny_model[0]["onnx"],
               "--paper-model", "none"])
    assert rc == 2
    assert "nope" in capsys.readouterr().err


def test_misplace_moves_every_request_beyond_the_envelope(tiny_model, tiny_dataset, capsys):
    rc = main(["eval-landmarks", str(tiny_dataset), "--split", "val", "--model", tiny_model[0]["onnx"],
               "--paper-model", "none", "--misplace", "1.05:1.3"])
    assert rc == 0
    out = capsys.readouterr().out
    assert re.search(r"perturbation outside the envelope +16 ", out)
    assert "no request inside the envelope" in out
    assert main(["eval-landmarks", str(tiny_dataset), "--split", "val", "--model", tiny_model[0]["onnx"],
                 "--paper-model", "none", "--misplace", "2:1"]) == 2


def test_eval_landmarks_names_an_option_out_of_its_limits(tiny_dataset, capsys, argument_error):
    for option, value in (("--threads", "0"), ("--max-passes", "0"), ("--refine-passes", "9"),
                          ("--place-unsure-below", "2")):
        assert main(["eval-landmarks", str(tiny_dataset), "--split", "val", option, value]) == 2
        err = capsys.readouterr().err
        assert err.startswith(f"carrier-appliance eval-landmarks: error: {option} ") and "validation error" not in err
    for limit in ("0", "-1"):
        assert "--limit" in argument_error(["eval-landmarks", str(tiny_dataset), "--split", "val", "--limit", limit])


def test_eval_landmarks_checks_output_paths_before_the_run(tiny_model, tiny_dataset, tmp_path, capsys):
    args = ["eval-landmarks", str(tiny_dataset), "--split", "val", "--model", tiny_model[0]["onnx"],
            "--paper-model", "none", "--place-unsure-below", "0", "--limit", "1"]
    for option in ("--json", "--card"):
        assert main([*args, option, str(tmp_path)]) == 2
        captured = capsys.readouterr()
        assert f"{option} {tmp_path}: is a folder" in captured.err and captured.out == ""
    # a missing folder is made, as eval does, rather than failing once the figures are in
    js = tmp_path / "missing_dir" / "x.json"
    assert main([*args, "--json", str(js)]) == 0
    assert json.loads(js.read_text())["frames"] == 1


def test_eval_landmarks_without_requests_says_why(tiny_model, tiny_dataset, tmp_path, capsys):
    ds = tmp_path / "ds"
    shutil.copytree(tiny_dataset, ds)
    for path in (ds / "val").glob("*/scene_request.json"):
        path.unlink()
    assert main(["eval-landmarks", str(ds), "--split", "val", "--model", tiny_model[0]["onnx"],
                 "--paper-model", "none"]) == 2
    assert "4 without a scene_request.json entry" in capsys.readouterr().err
