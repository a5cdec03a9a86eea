"""A dark face whose side lost its depth (the D455 on a dark, low-texture face; the stereo shadow): the depth
edge lies where the depth starts, inside the face, so the side edge is placed by the colour step across the
no-depth band; where the colour shows no step there, the edge is not moved and the pose is refused. Such an
edge counts only beside the other edge, whose width to it is checked."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from scene import CALIBRATED, Placed, Scene, landmarks_of, render

from appliance.domain import DetectionRequest, Pose, ResultCode
from appliance.pipeline import Pipeline
from appliance.pose.edges import EdgeFit
from appliance.pose.evidence import EdgeEvidence, edge_across_band, edge_confirmed
from appliance.pose.oracle import OracleLandmarkDetector

POSE = Pose(1500.0, 0.0, 0.0)
DARK = (55, 45, 40)
BAND_PX = 6  # about 23 mm at 1.5 m: set D's depth-only edges lay 14 mm (median) to 30 mm (p90) inside


def _left_band(corners: np.ndarray) -> tuple[slice, slice]:
    """Rows of the face, and the ``BAND_PX`` columns just inside its left edge."""
    (tl, _tr, _br, bl) = corners.tolist()
    top, bottom = int(round(min(tl[1], bl[1]))), int(round(max(tl[1], bl[1])))
    u0 = int(round(min(tl[0], bl[0])))
    return slice(top - 2, bottom + 3), slice(u0, u0 + BAND_PX)


@pytest.fixture(scope="module")
def run(catalogue):
    euro = catalogue.get("euro_pallet")
    scene = Scene([Placed(euro, POSE, colour=DARK)], seed=7)
    frame, T = render(scene)
    corners = landmarks_of(euro, POSE, scene)
    det = OracleLandmarkDetector()
    det.set_truth(corners, 0)
    pipe = Pipeline(catalogue, det, CALIBRATED)
    rows, band = _left_band(corners)

    def process(band_colour: tuple[int, int, int] | None = None):
        depth = frame.depth.copy()
        depth[rows, band] = 0
        colour = frame.color.copy()
        if band_colour is not None:  # the band looks like the background beside it: no colour step at the face
            colour[rows, band] = band_colour
        tr = pipe.process_traced(replace(frame, depth=depth, color=colour),
                                 DetectionRequest(euro.code, Pose(1520.0, 10.0, 0.0)), T)
        return tr, euro
    return process


def test_a_depth_edge_bordered_by_missing_depth_takes_the_colour_step_across_the_band(run):
    tr, euro = run()
    left, right = tr.estimate.edges.left, tr.estimate.edges.right
    assert left.colour_rows >= 0.5 * left.rows          # the edge comes from colour, not from where depth starts
    assert edge_across_band(left) and tr.estimate.edges.found == (left, right)
    assert abs((left.s_mm - right.s_mm) - euro.face.width_mm) <= 4.0   # not ~23 mm narrow
    assert tr.result.code is ResultCode.OK, tr.result.detail
    assert abs(tr.result.pose.offset_mm - POSE.offset_mm) <= 2.0


def test_without_a_colour_step_across_the_band_the_edge_stays_and_the_pose_is_refused(run):
    tr, _euro = run(band_colour=(62, 71, 80))   # the wall's colour
    assert tr.result.code is not ResultCode.OK
    assert {"face_width", "edge_agreement"} & set(tr.result.failed_checks)


def test_an_edge_placed_across_a_no_depth_band_never_stands_alone():
    across = EdgeFit(400.0, 1.0, 20, 24, 20, band_rows=6)
    strong = EdgeFit(-400.0, 1.0, 20, 24, 20)
    hidden = EdgeFit(float("nan"), float("inf"), 0, 24, 0, 24)
    assert edge_confirmed(across) and edge_across_band(across)
    assert EdgeEvidence(across, strong).found == (across, strong)    # the width between them is checked
    assert EdgeEvidence(across, hidden).found == ()                  # alone it would place the face
    assert EdgeEvidence(replace(across, band_rows=4), hidden).found == (replace(across, band_rows=4),)
    assert EdgeEvidence(across, replace(strong, band_rows=20)).found == (across, replace(strong, band_rows=20))
