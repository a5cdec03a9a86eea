"""A tiny landmark model trained for a few steps on tiny frames, shared by the tests."""

from __future__ import annotations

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
def tiny_model(tmp_path_factory, tiny_dataset, catalogue):
    """(result of training, run folder): 2 epochs of a small heatmap network, exported and checked."""
    pytest.importorskip("torch")
    from appliance.training.loop import TrainConfig, train

    out = tmp_path_factory.mktemp("run")
    cfg = TrainConfig(train=[(str(tiny_dataset), "train")], val=[(str(tiny_dataset), "val")], out_dir=str(out),
                      channels=8, epochs=2, batch_size=8, variants=2, seed=3, threads=2)
    return train(cfg, catalogue), out
