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


def median_of_floats(values: list[float]) -> float:
    """The median of a non-empty list of a few dozen floats (sorting a list beats any numpy call)."""
    v = sorted(values)
    half = len(v) // 2
    return v[half] if len(v) % 2 else 0.5 * (v[half - 1] + v[half])
