"""A tiny landmark model trained for a few steps on tiny frames, shared by the tests."""

from __future__ import annotations

import json

import pytest

from appliance.catalogue import load_catalogue

from .tinyframes import write_dataset


@pytest.fixture(scope="session")
def catalogue():
    return load_catalogue()


@pytest.fixture(scope="session")
def tiny_dataset(tmp_path_factory, catalogue):
    root = tmp_path_factory.mktemp("tiny") / "data"
    write_dataset(root, catalogue, frames=12, seed=5, split="train")
    write_dataset(root, catalogue, frames=4, seed=6, split="val")
    return root


@pytest.fixture(scope="session")
def tiny_model(tmp_path_factory):
    """(result, run folder): the one-command path, ``train --generate``: a few synthetic frames
    from the generator, 2 epochs of a small heatmap network, exported and checked."""
    pytest.importorskip("torch")
    from appliance.cli import main

    out = tmp_path_factory.mktemp("run")
    rc = main(["train", "--generate", "8", "--seed", "77", "--out", str(out), "--channels", "8", "--epochs", "2",
               "--batch-size", "8", "--variants", "2"])
    assert rc == 0
    result = json.loads((out / "landmarks.json").read_text())
    return {"onnx": str(out / "landmarks.onnx"), "sha256": result["sha256"], "training": result["training"]}, out
