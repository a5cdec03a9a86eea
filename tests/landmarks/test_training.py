"""A tiny training run: cache, epochs, checkpoint/resume, loss curve, ONNX export + equivalence."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from appliance.landmarks.model_files import read_model_info  # noqa: E402
from appliance.training.data import MIRROR, Batches, build_cache  # noqa: E402
from appliance.training.loop import TrainConfig, train  # noqa: E402
from appliance.training.network import LandmarkNet  # noqa: E402
from appliance.landmarks.preprocessing import InputSpec  # noqa: E402


def test_tiny_run_exports_an_equivalent_onnx_model(tiny_model):
    result, out = tiny_model
    onnx_path = Path(result["onnx"])
    info = read_model_info(onnx_path)
    assert info.sha256 == result["sha256"]
    assert info.network["head"] == "heatmap"
    assert info.training["generated_train"] == {"frames": 8, "seed": 77, "types": info.training["generated_train"]["types"],
                                                "seconds": info.training["generated_train"]["seconds"]}
    assert info.training["frames"] >= 1
    eq = result["training"]["equivalence"]
    assert eq["max_point_diff_px"] <= 1e-3 and eq["crops"] > 0
    assert (out / "landmarks_loss.png").stat().st_size > 1000
    assert (out / "checkpoint.pt").is_file()
    assert len(json.loads((out / "history.json").read_text())) == 2


def test_resume_continues_after_the_last_epoch(tiny_model, catalogue, tmp_path):
    _, out = tiny_model
    data = str(out / "data")
    cfg = TrainConfig(train=[(data, "train")], val=[(data, "val")], out_dir=str(out), seed=77,
                      channels=8, epochs=3, batch_size=8, variants=2, threads=2, resume=True,
                      model_name="resumed")
    result = train(cfg, catalogue)
    assert [h["epoch"] for h in result["history"]] == [1, 2, 3]
    assert result["training"]["epochs_run"] == 3


def test_cached_labels_match_their_crops(tiny_dataset, catalogue, tmp_path):
    spec = InputSpec()
    cache = build_cache(tiny_dataset, "train", catalogue, spec, tmp_path, variants=3, seed=1)
    assert len(cache) == 36 and cache.frames == 12
    # the face is bright on a dark background: the mean of the four true corners lies on it
    for k in range(len(cache)):
        cx, cy = np.round(cache.points[k].mean(axis=0)).astype(int)
        assert cache.colour[k][cy, cx].max() >= 80
    again = build_cache(tiny_dataset, "train", catalogue, spec, tmp_path, variants=3, seed=1)
    np.testing.assert_array_equal(again.points, cache.points)


def test_mirrored_batches_keep_the_landmark_order(tiny_dataset, catalogue, tmp_path):
    spec = InputSpec()
    cache = build_cache(tiny_dataset, "train", catalogue, spec, tmp_path, variants=2, seed=1)
    for colour, depth, geometry, points, _ in Batches(cache, spec, 8, True, np.random.default_rng(0)):
        assert colour.shape[1:] == (3, 128, 128) and depth.shape[1:] == (2, 128, 128)
        # TL left of TR and BL left of BR, TL above BL, in every (mirrored or not) sample
        assert np.all(points[:, 0, 0] < points[:, 1, 0]) and np.all(points[:, 3, 0] < points[:, 2, 0])
        assert np.all(points[:, 0, 1] < points[:, 3, 1])
    assert MIRROR == [1, 0, 3, 2]


@pytest.mark.parametrize("head", ["heatmap", "regression"])
@pytest.mark.parametrize("colour,depth", [(True, True), (True, False), (False, True)])
def test_every_variant_has_the_same_interface(head, colour, depth):
    m = LandmarkNet(head, 128, 128, colour, depth, channels=8).eval()
    with torch.no_grad():
        p, c = m(torch.zeros(2, 3, 128, 128), torch.zeros(2, 2, 128, 128), torch.full((2, 2), 0.5))
    assert p.shape == (2, 4, 2) and c.shape == (2, 4)
    assert torch.all((c >= 0) & (c <= 1))


def test_network_rejects_impossible_configurations():
    with pytest.raises(ValueError, match="at least one"):
        LandmarkNet(use_colour=False, use_depth=False)
    with pytest.raises(ValueError, match="head"):
        LandmarkNet(head="transformer")


@pytest.mark.parametrize("args, message", [
    (["--threads", "0"], "--threads: 0 is less than 1"),
    (["--batch-size", "0"], "--batch-size: 0 is less than 1"),
    (["--epochs", "-2"], "--epochs: -2 is less than 1"),
    (["--lr", "-1"], "--lr: -1 must be a number above 0"),
    (["--channels", "0"], "--channels: 0 is less than 1"),
    (["--generate", "-5"], "--generate: -5 is less than 1"),
])
def test_train_refuses_numbers_out_of_range_before_any_work(args, message, argument_error):
    # before: tracebacks, some only after minutes of cropping
    assert message in argument_error(["train", "some_dataset", *args])


def test_train_refuses_contradictions_and_bad_folders_before_any_work(tmp_path, capsys):
    from appliance.cli import main

    a_file = tmp_path / "afile"
    a_file.write_text("x")
    assert main(["train", str(tmp_path), "--no-colour", "--no-depth", "--out", str(tmp_path / "o")]) == 2
    assert "leave the network no input" in capsys.readouterr().err
    assert main(["train", str(tmp_path), "--out", str(a_file)]) == 2
    assert f"--out {a_file}: exists and is not a folder" in capsys.readouterr().err
    assert main(["train", str(a_file), "--out", str(tmp_path / "o")]) == 2
    assert f"dataset folder {a_file} is not a folder" in capsys.readouterr().err


def test_init_from_starts_at_the_given_model_with_batch_norm_frozen(tiny_model, catalogue, tmp_path):
    from appliance.training.export import check_equivalence
    from appliance.training.onnx_weights import model_from_onnx

    result, out = tiny_model
    base = Path(result["onnx"])
    data = str(out / "data")
    # a learning rate too small to move any weight: what comes out is the start, and batch
    # statistics of training mode would have changed it (running mean and variance)
    cfg = TrainConfig(train=[(data, "train")], val=[(data, "val")], out_dir=str(tmp_path / "init"), seed=78,
                      epochs=1, batch_size=8, variants=2, threads=2, lr=1e-12, init_model=str(base))
    trained = train(cfg, catalogue)
    info = read_model_info(trained["onnx"])
    assert info.training["initialised_from"] == {"model": str(base), "sha256": result["sha256"]}
    assert info.network == read_model_info(base).network  # the base's 8 channels, not the config's 12
    model, _ = model_from_onnx(trained["onnx"])
    rng = np.random.default_rng(3)
    inputs = (rng.standard_normal((3, 3, 128, 128)).astype(np.float32),
              rng.standard_normal((3, 2, 128, 128)).astype(np.float32), rng.uniform(0, 1, (3, 2)).astype(np.float32))
    assert check_equivalence(model, base, *inputs)["max_point_diff_px"] <= 1e-3


def test_init_from_refuses_a_missing_model_and_network_options(tmp_path, capsys):
    from appliance.cli import main

    assert main(["train", str(tmp_path), "--init-from", str(tmp_path / "none.onnx"), "--out", str(tmp_path / "o")]) == 2
    assert f"--init-from {tmp_path / 'none.onnx'}: model not found" in capsys.readouterr().err
    assert main(["train", str(tmp_path), "--init-from", str(tmp_path), "--channels", "8",
                 "--out", str(tmp_path / "o")]) == 2
    assert "the network is the model's" in capsys.readouterr().err
