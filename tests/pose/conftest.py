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


@pytest.fixture(scope="session")
def rng():
    return np.random.default_rng(5)
