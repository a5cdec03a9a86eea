"""Preprocessing: crop coordinates map back exactly; ROI holds the envelope; depth states."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from appliance.catalogue import load_catalogue
from appliance.domain import Pose
from appliance.geometry import project_landmarks
from appliance.landmarks import preprocessing as pp
from appliance.landmarks.preprocessing import Crop, InputSpec

from .tinyframes import MOUNTING, intrinsics, render


@pytest.fixture(scope="module")
def catalogue():
    return load_catalogue()


def test_crop_round_trip_is_exact():
    crop = Crop(x0=37.25, y0=-12.5, scale=0.731, width=128, height=96)
    uv = np.random.default_rng(1).uniform(-50, 700, (100, 2))
    np.testing.assert_allclose(crop.to_image(crop.to_crop(uv)), uv, atol=1e-9)
    # the matrix cv2 is given is the same mapping
    M = crop.matrix()
    np.testing.assert_allclose(uv @ M[:, :2].T + M[:, 2], crop.to_crop(uv), atol=1e-9)


def test_cropped_pixels_sample_the_image_where_to_image_says():
    # a linear ramp is reproduced exactly by bilinear sampling, so every crop pixel's value
    # names the image position it was taken from
    h, w = 240, 320
    u, v = np.meshgrid(np.arange(w, dtype=np.float32), np.arange(h, dtype=np.float32))
    ramp = np.stack([u, v, np.zeros_like(u)], -1)
    crop = Crop(x0=40.3, y0=25.7, scale=0.8, width=128, height=128)
    c, _ = pp.crop_images(ramp, np.zeros((h, w), np.float32), crop)
    j, i = np.meshgrid(np.arange(128), np.arange(128))
    want = crop.to_image(np.stack([j, i], -1).reshape(-1, 2)).reshape(128, 128, 2)
    inside = (want[..., 0] < w - 1) & (want[..., 1] < h - 1)
    np.testing.assert_allclose(c[..., :2][inside], want[inside], atol=2e-3)


def test_single_bright_pixel_lands_where_to_crop_says():
    img = np.zeros((100, 100, 3), np.uint8)
    img[63, 21] = 255
    crop = Crop(x0=10.0, y0=50.0, scale=2.0, width=64, height=64)
    c, _ = pp.crop_images(img, np.zeros((100, 100), np.float32), crop)
    jx, jy = crop.to_crop(np.array([21.0, 63.0]))
    ys, xs = np.nonzero(c[..., 0] == c[..., 0].max())
    assert (xs.mean(), ys.mean()) == pytest.approx((jx, jy), abs=0.51)


def test_crop_around_holds_box_with_the_input_aspect():
    crop = Crop.around((100.0, 200.0, 300.0, 250.0), 128, 96)
    assert crop.to_crop(np.array([[100.0, 200.0]]))[0, 0] == pytest.approx(-0.5)
    assert crop.to_crop(np.array([[300.0, 225.0]]))[0, 0] == pytest.approx(127.5)
    tl = crop.to_image(np.array([-0.5, -0.5]))
    br = crop.to_image(np.array([127.5, 95.5]))
    assert tl[1] <= 200 and br[1] >= 250


def test_envelope_box_holds_every_placement_in_the_envelope(catalogue):
    intr = intrinsics(640, 480)
    c2v = MOUNTING.camera_from_vehicle()
    spec = InputSpec()
    expected = Pose(2200.0, 50.0, 3.0)
    for ct in catalogue:
        x0, y0, x1, y1 = pp.envelope_box(ct, expected, c2v, intr, spec)
        for dd, do, dy in itertools.product((-200, -77, 0, 200), (-200, 13, 200), (-10, 4, 10)):
            p = Pose(expected.depth_mm + dd, expected.offset_mm + do, expected.yaw_deg + dy)
            uv = project_landmarks(p, ct.face.width_mm, ct.face.height_mm, c2v, intr)
            assert np.all(uv[:, 0] > x0) and np.all(uv[:, 0] < x1) and np.all(uv[:, 1] > y0) and np.all(uv[:, 1] < y1)
        crop = Crop.around((x0, y0, x1, y1), spec.width, spec.height)
        corners = crop.to_crop(np.array([[x0, y0], [x1, y1]]))
        assert corners.min() >= -0.5 - 1e-6 and corners.max() <= 127.5 + 1e-6


def test_normalise_marks_missing_and_background_depth():
    spec = InputSpec(width=4, height=1)
    colour = np.full((1, 4, 3), 255, np.uint8)
    depth = np.array([[0.0, 2000.0, 2250.0, 5000.0]], np.float32)
    c, d = pp.normalise(colour, depth, reference_mm=2000.0, background_mm=3000.0, spec=spec)
    assert c.shape == (3, 1, 4) and d.shape == (2, 1, 4)
    np.testing.assert_array_equal(d[1, 0], [pp.DEPTH_MISSING, pp.DEPTH_VALID, pp.DEPTH_VALID, pp.DEPTH_BACKGROUND])
    np.testing.assert_allclose(d[0, 0], [0.0, 0.0, 250.0 / spec.depth_range_mm, 0.0])
    assert c[0, 0, 3] == 0.0 and c[0, 0, 1] == pytest.approx((1.0 - pp.COLOUR_MEAN) / pp.COLOUR_STD)
    # missing depth keeps its colour: a dark carrier without depth must still be seen
    assert c[0, 0, 0] == pytest.approx((1.0 - pp.COLOUR_MEAN) / pp.COLOUR_STD)


def test_prepare_on_a_frame_puts_true_corners_inside_the_crop(catalogue):
    rng = np.random.default_rng(3)
    ct = catalogue.get("euro_pallet")
    true = Pose(2000.0, 120.0, 6.0)
    frame, v_from_c, m2c = render(ct, true, intrinsics(), rng)
    c2v = v_from_c.inverse()
    expected = Pose(1850.0, -60.0, -3.0)
    spec = InputSpec()
    inp = pp.prepare(frame, ct, expected, c2v, spec)
    true_uv = frame.intrinsics.project(m2c.apply(ct.landmarks_model()))
    pts = inp.crop.to_crop(true_uv)
    assert np.all(pts > 0) and np.all(pts < 127)
    assert inp.colour.shape == (3, 128, 128) and inp.depth.shape == (2, 128, 128)
    assert inp.colour.dtype == np.float32 and inp.depth.dtype == np.float32
    # face pixels carry valid depth, the far background is masked
    j, i = np.round(pts.mean(axis=0)).astype(int)
    assert inp.depth[1, i, j] == pp.DEPTH_VALID
    assert np.any(inp.depth[1] == pp.DEPTH_BACKGROUND)
    # a refinement crop around the truth is tighter and still holds it
    tight = pp.refine_crop(true_uv, spec)
    assert tight.scale > inp.crop.scale
    assert not pp.near_border(tight.to_crop(true_uv), tight, 0.05)


def test_raw_depth_with_a_scale_crops_like_millimetres():
    rng = np.random.default_rng(0)
    raw = rng.integers(0, 4000, (120, 160)).astype(np.uint16)
    colour = np.zeros((120, 160, 3), np.uint8)
    crop = Crop(x0=20.0, y0=10.0, scale=0.9, width=64, height=64)
    _, d_raw = pp.crop_images(colour, raw, crop, depth_scale_mm=0.5)
    _, d_mm = pp.crop_images(colour, raw.astype(np.float32) * 0.5, crop)
    np.testing.assert_array_equal(d_raw, d_mm)
    assert d_raw.dtype == np.float32
