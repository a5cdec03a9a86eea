"""``eval-approach`` on a tiny approach recording, as a real subprocess through librealsense playback."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

from appliance.config import DEFAULT_MODEL_PATH


@pytest.fixture(scope="module")
def tiny_recording(tmp_path_factory):
    from appliance.recording import write_approach_recording
    from appliance.synth.generator import approach_sequence

    path = tmp_path_factory.mktemp("approach") / "tiny_euro_pallet.db3"
    samples = approach_sequence(np.random.default_rng(5), "euro_pallet", 6, 15.0, resolution=(640, 480),
                                start_depth_mm=1700.0, end_depth_mm=1400.0)
    write_approach_recording(path, samples, fps=15)
    return path


def _eval(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "appliance.cli", "eval-approach", *args],
                          capture_output=True, text=True, timeout=300)


def test_eval_approach_prints_the_figures_of_one_recording(tiny_recording):
    if not DEFAULT_MODEL_PATH.exists():
        pytest.skip("the shipped landmark model is not in the tree")
    done = _eval(str(tiny_recording))
    assert done.returncode == 0, done.stderr
    out = done.stdout
    assert "tiny_euro_pallet" in out and "1 approaches, 6 frames" in out
    for line in ("from 2.5 m in:", "from 1.5 m in:", "false-valid: reported", "track:", "fusion cost per frame (CPU",
                 "ceiling: mean of 5 valid single frames"):
        assert line in out, out
    assert "no result can be VALID" in out  # the built-in defaults are an uncalibrated camera's: it says so
    off = _eval(str(tiny_recording), "--no-tracking")
    assert off.returncode == 0 and "1 approaches, 6 frames" in off.stdout and "fusion cost" not in off.stdout


def test_eval_approach_names_a_recording_without_ground_truth(tmp_path, tiny_recording):
    bare = tmp_path / "bare.db3"
    bare.write_bytes(tiny_recording.read_bytes())
    done = _eval(str(bare))
    assert done.returncode == 2
    assert "bare.db3" in done.stderr and "ground truth" in done.stderr
    missing = _eval(str(tmp_path / "none.db3"))
    assert missing.returncode == 2 and "none.db3: recording not found" in missing.stderr
    wrong = _eval(str(tmp_path / "x.bag"))
    assert wrong.returncode == 2 and ".db3" in wrong.stderr


def test_the_averaging_ceiling_keeps_a_shared_error_and_averages_a_changing_one():
    from appliance.commands.eval_approach import Approach, FrameRow, _averaged_errors
    from appliance.domain import DetectionResult, Pose, ResultCode

    blank = DetectionResult(ResultCode.OK)

    def approach(errors):
        return Approach("a", [FrameRow(1000.0, blank, blank, None, e, False, False, "", 0.0) for e in errors])

    shared = _averaged_errors([approach([Pose(0.4, 1.0, 0.05)] * 7)], 5)
    assert len(shared) == 3 and all(abs(e.offset_mm - 1.0) < 1e-9 for e in shared)  # a bias stays
    changing = _averaged_errors([approach([Pose(0.4 * (-1) ** k, 0.0, 0.0) for k in range(7)])], 5)
    assert len(changing) == 3 and all(abs(e.depth_mm) < 0.1 for e in changing)  # noise averages out
    gap = _averaged_errors([approach([Pose(0.1, 0.0, 0.0)] * 4 + [None] + [Pose(0.1, 0.0, 0.0)] * 4)], 5)
    assert gap == []  # only runs of valid frames


def test_eval_approach_single_requests_look_at_the_next_frames_and_see_the_vehicle_move(tiny_recording, tmp_path):
    if not DEFAULT_MODEL_PATH.exists():
        pytest.skip("the shipped landmark model is not in the tree")
    calibrated = tmp_path / "cal.yaml"
    calibrated.write_text("pose: {depth_scale_sigma: 0.0015, disparity_offset_sigma_px: 0}\n")
    done = _eval("--config", str(calibrated), "--frames-per-request", "3", str(tiny_recording))
    assert done.returncode == 0, done.stderr
    assert "1 recordings, 3 single-shot requests of up to 3 frames each" in done.stdout, done.stdout
    # the recording approaches at 0.5 m/s: its frames show the vehicle moving, so no request fuses them
    assert "false-valid: 0 (first frame alone 0); fused 0, moved beyond noise 3" in done.stdout


def test_availability_leaves_out_frames_whose_carrier_is_outside_the_envelope():
    from appliance.commands.eval_approach import FrameRow, _band_rows
    from appliance.domain import DetectionResult, ResultCode

    refused = DetectionResult(ResultCode.OUT_OF_RANGE)
    rows = [FrameRow(1200.0, refused, refused, None, None, False, False, "", 0.0, in_envelope=False),
            FrameRow(1300.0, refused, refused, None, None, False, False, "", 0.0)]
    assert _band_rows(rows, 0.0, 1500.0) == rows[1:]
