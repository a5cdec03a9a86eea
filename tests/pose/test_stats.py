"""The pose path's own median agrees with numpy's on odd and even sizes."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from appliance.pose.stats import median


@settings(max_examples=200, deadline=None)
@given(arrays(np.float64, st.integers(1, 60), elements=st.floats(-1e6, 1e6)))
def test_median_equals_numpys(a):
    before = a.copy()
    assert median(a) == np.median(a)
    np.testing.assert_array_equal(a, before)  # the input is not reordered


@settings(max_examples=200, deadline=None)
@given(st.lists(st.floats(-1e6, 1e6), min_size=1, max_size=60))
def test_median_of_floats_equals_numpys(values):
    from appliance.pose.stats import median_of_floats

    assert median_of_floats(values) == np.median(np.array(values))
