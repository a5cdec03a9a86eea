"""Plane and edges combined: where the carrier's centre comes from and how sure it is."""

from __future__ import annotations

import math

import numpy as np
import pytest

from appliance.pose.edges import EdgeFit
from appliance.pose.fuse import WIDTH_SIGMA_MM, fuse
from appliance.pose.plane import LineFit


def _square_face_at(depth_mm: float) -> tuple[LineFit, np.ndarray, float]:
    """A face square to the vehicle at ``depth_mm``, centred straight ahead of the camera, exactly known."""
    line = LineFit(x0=depth_mm, y0=0.0, a=0.0, b=0.0, var_a=0.0, var_b=0.0, rms_mm=0.0, n_points=100,
                   n_inliers=100, inlier_mask=np.ones(100, dtype=bool))
    normal, rho = line.normal()
    return line, normal, rho


def test_two_equally_sure_edges_put_the_centre_midway_with_half_their_combined_spread():
    line, normal, rho = _square_face_at(1500.0)
    left, right = EdgeFit(402.0, 0.7, 20, 20, 20), EdgeFit(-398.0, 0.7, 20, 20, 20)
    f = fuse(line, normal, rho, 800.0, np.zeros(3), left, right, 0.0, 5.0)
    assert f.source == "edges" and f.pose.offset_mm == pytest.approx(2.0)
    assert f.sigma.offset_mm == pytest.approx(0.5 * math.hypot(0.7, 0.7))


def test_the_centre_follows_the_surer_edge_and_the_catalogue_width_where_the_other_is_doubtful():
    # the right edge found 6 mm outside the face (its side in view beyond it) and known to be that doubtful
    line, normal, rho = _square_face_at(1500.0)
    left, right = EdgeFit(400.0, 0.5, 20, 20, 20), EdgeFit(-406.0, 6.0, 20, 20, 20)
    f = fuse(line, normal, rho, 800.0, np.zeros(3), left, right, 0.0, 5.0)
    midway = 0.5 * (left.s_mm + right.s_mm)
    assert abs(f.pose.offset_mm) < 0.5 * abs(midway)
    # surer than either the left edge with the catalogue width alone or the midpoint of the two edges
    assert f.sigma.offset_mm < math.hypot(0.5, WIDTH_SIGMA_MM / 2.0)
    assert f.sigma.offset_mm < 0.5 * math.hypot(0.5, 6.0)


@pytest.mark.parametrize("side", ["left", "right"])
def test_one_edge_and_the_catalogue_width_carry_half_the_width_spread(side):
    # a width WIDTH_SIGMA_MM off moves the centre by half of it: the far edge is where the width says
    line, normal, rho = _square_face_at(900.0)
    edge = EdgeFit(400.0 if side == "left" else -400.0, 0.5, 20, 20, 20)
    f = fuse(line, normal, rho, 800.0, np.zeros(3), edge if side == "left" else None,
             edge if side == "right" else None, 0.0, 5.0)
    assert f.source == f"{side} edge" and f.pose.offset_mm == pytest.approx(0.0)
    assert f.sigma.offset_mm == pytest.approx(math.hypot(0.5, WIDTH_SIGMA_MM / 2.0))
