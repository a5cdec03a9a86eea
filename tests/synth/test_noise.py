"""The D455 depth model: error grows with Z^2, ranges, stereo shadow, dark dropouts."""

import numpy as np

from appliance.synth.noise import depth_sensor
from appliance.synth.scene import DepthNoise

FX = 385.0
QUIET = DepthNoise(sigma_corr_px=0.0, fatten_px=0, flying_prob=0.0, speckle=0.0, dark_threshold=0.0)


def _plane(z):
    return np.full((120, 160), z, np.float32)


def test_error_grows_with_the_square_of_distance():
    rng = np.random.default_rng(0)
    ir = np.ones((120, 160), np.float32)
    p = DepthNoise(sigma_disp_px=0.1, sigma_corr_px=0.0, fatten_px=0, flying_prob=0.0, speckle=0.0)
    s1 = depth_sensor(_plane(1500), ir, FX, p, rng)[:, 60:].astype(float)
    s2 = depth_sensor(_plane(3000), ir, FX, p, rng)[:, 60:].astype(float)
    sd1, sd2 = s1[s1 > 0].std(), s2[s2 > 0].std()
    expected1 = 1500 ** 2 / (FX * 95) * 0.1
    assert 0.6 * expected1 < sd1 < 1.5 * expected1
    assert 3.0 < sd2 / sd1 < 5.0
    assert abs(s2[s2 > 0].mean() - 3000) < 10


def test_quantisation_and_range_limits():
    rng = np.random.default_rng(1)
    ir = np.ones((120, 160), np.float32)
    p = DepthNoise(sigma_disp_px=0.0, sigma_corr_px=0.0, fatten_px=0, flying_prob=0.0, speckle=0.0,
                   min_range_mm=450, max_range_mm=6000)
    far = depth_sensor(_plane(3000), ir, FX, p, rng)
    vals = np.unique(far[far > 0])
    # disparity steps of 1/32 px at 3 m are ~7.7 mm apart in depth: the plane lands on one level
    assert len(vals) == 1 and abs(int(vals[0]) - 3000) < 8
    assert not depth_sensor(_plane(400), ir, FX, p, rng).any()
    assert not depth_sensor(_plane(7000), ir, FX, p, rng).any()


def test_stereo_shadow_left_of_a_foreground_object():
    rng = np.random.default_rng(2)
    z = _plane(3000)
    z[40:80, 80:120] = 1000  # a near square
    ir = np.ones_like(z)
    d = depth_sensor(z, ir, FX, QUIET, rng)
    band = FX * 95 * (1 / 1000 - 1 / 3000)  # ~24 px
    row = d[60]
    invalid = np.flatnonzero(row[30:80] == 0) + 30
    assert invalid.size > 0 and abs((80 - invalid.min()) - band) <= 2
    assert np.all(row[121:] > 0)           # no shadow on the right side
    assert np.all(d[60, 82:118] > 0)       # the object itself is measured
    # the left image border band: the right imager does not see it
    assert np.all(d[10, :5] == 0)


def test_dark_surfaces_drop_out():
    rng = np.random.default_rng(3)
    z = _plane(2000)
    ir = np.ones_like(z)
    ir[:, 100:] = 0.002
    d = depth_sensor(z, ir, FX, DepthNoise(dark_threshold=0.03, speckle=0.0), rng)
    assert (d[:, 100:] == 0).mean() > 0.9
    assert (d[:, 70:95] == 0).mean() < 0.1
