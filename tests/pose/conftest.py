"""Fixtures of the pose tests: catalogue, generated frames with ground truth, oracle pipeline."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))

from appliance.catalogue import load_catalogue  # noqa: E402


@pytest.fixture(scope="session")
def catalogue():
    return load_catalogue()


def generated(catalogue, type_name: str, index: int, **opts):
    """One frame of the product's generator with only the wanted kind of scene."""
    from appliance.synth.generator import frame_rng, render_sample
    from appliance.synth.sampling import sample_scene
    from appliance.synth.scene import SceneOptions

    base = dict(no_carrier_share=0.0, second_carrier_share=0.0, occlusion_share=0.0,
                depth_min_mm=900.0, depth_max_mm=1800.0)
    base.update(opts)
    spec = sample_scene(frame_rng(31337, f"pose-tests-{type_name}", index), catalogue, SceneOptions(**base),
                        (640, 480), [type_name])
    return render_sample(spec, catalogue)


@pytest.fixture(scope="session")
def rng():
    return np.random.default_rng(5)
