"""A dark face the stereo matcher left without depth in most rows beside one edge: those rows neither show the
edge nor deny it, so beside the other edge it counts as found in the rows that can tell (and the width
between the two is the catalogue's); alone, it never places the face."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from scene import CALIBRATED, Placed, Scene, landmarks_of, render

from appliance.domain import DetectionRequest, Pose, ResultCode
from appliance.pipeline import Pipeline
from appliance.pose.edges import EdgeFit
from appliance.pose.evidence import EdgeEvidence, edge_confirmed
from appliance.pose.oracle import OracleLandmarkDetector

POSE = Pose(1500.0, 0.0, 0.0)


def _without_depth_beside_the_left_edge(frame, corners: np.ndarray, lowest_share: float):
    """The frame with no depth on the face for 120 px inside its left edge, in the lowest ``lowest_share``
    of the face's rows (a dark block the projector's pattern does not reach)."""
    (tl, _tr, _br, bl) = corners.tolist()
    top, bottom = min(tl[1], bl[1]), max(tl[1], bl[1])
    v0 = int(round(bottom - lowest_share * (bottom - top)))
    u0 = int(round(min(tl[0], bl[0])))
    depth = frame.depth.copy()
    depth[v0:int(round(bottom)) + 2, u0 - 1:u0 + 120] = 0
    return replace(frame, depth=depth)


@pytest.fixture(scope="module")
def run(catalogue):
    euro = catalogue.get("euro_pallet")
    scene = Scene([Placed(euro, POSE)], seed=5)
    frame, T = render(scene)
    corners = landmarks_of(euro, POSE, scene)
    det = OracleLandmarkDetector()
    det.set_truth(corners, 0)
    pipe = Pipeline(catalogue, det, CALIBRATED)

    def process(lowest_share: float):
        blanked = _without_depth_beside_the_left_edge(frame, corners, lowest_share)
        return pipe.process_traced(blanked, DetectionRequest(euro.code, Pose(1520.0, 10.0, 0.0)), T)
    return process


def test_rows_without_depth_beside_an_edge_do_not_count_against_it(run):
    tr = run(0.75)
    left = tr.estimate.edges.left
    assert left.blind_rows >= 0.6 * left.rows_searched   # the blanked rows
    assert left.rows >= 3 and not edge_confirmed(left)    # too few of all the rows searched, on its own...
    assert left.telling_share >= 0.8                      # ...but most of the rows that can show it do
    assert tr.estimate.edges.left_found and tr.estimate.lateral_source == "edges"
    assert tr.result.code is ResultCode.OK, tr.result.detail
    assert abs(tr.result.pose.offset_mm - POSE.offset_mm) <= 0.01 * POSE.depth_mm


def test_a_face_with_depth_keeps_every_row(run):
    left = run(0.0).estimate.edges.left
    assert left.blind_rows == 0 and edge_confirmed(left)


def test_an_edge_found_only_in_the_telling_rows_never_stands_alone():
    weak = EdgeFit(400.0, 1.5, 5, 24, 5, 0, blind_rows=19)
    strong = EdgeFit(-400.0, 1.5, 20, 24, 20)
    hidden = EdgeFit(float("nan"), float("inf"), 0, 24, 0, 24)
    assert weak.telling_share == 1.0 and not edge_confirmed(weak)
    assert EdgeEvidence(weak, strong).found == (weak, strong)
    assert EdgeEvidence(weak, hidden).found == ()                    # alone it would place the face
    assert EdgeEvidence(replace(weak, blind_rows=0), strong).found == (strong,)  # the rows with depth deny it
