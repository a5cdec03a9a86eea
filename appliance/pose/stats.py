"""Small statistics helpers for the per-frame pose path, where numpy's general-purpose versions
cost more in call overhead than the work on a few dozen or a few thousand values."""

from __future__ import annotations

import numpy as np


def median(a: np.ndarray) -> float:
    """np.median of a non-empty 1-D array, by partition."""
    half = a.size // 2
    if a.size % 2:
        return float(np.partition(a, half)[half])
    part = np.partition(a, (half - 1, half))
    return 0.5 * float(part[half - 1] + part[half])
