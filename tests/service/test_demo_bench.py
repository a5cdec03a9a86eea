"""The demo and bench commands, short runs."""

from __future__ import annotations

import re

import pytest

from appliance.cli import main
from appliance.config import DEFAULT_MODEL_PATH


# The synthetic camera draws no depth bias: a camera whose depth scale was calibrated on site (the built-in
# pose.depth_scale_sigma is an uncalibrated D455's, which refuses every result).
NEAR = ("camera: {plugin: synthetic, options: {carrier_types: [euro_pallet], fps: 10,"
        " start_depth_mm: 2100, end_depth_mm: 1900}}\n"
        "pose: {depth_scale_sigma: 0.0015, disparity_offset_sigma_px: 0}\n")


def test_demo_answers_the_simulated_plc_with_true_poses_oracle_landmarks(capsys, tmp_path):
    # Oracle corners (ground truth) exercise everything but the network: camera, PLC, pose, validity.
    # The carrier stays near 2 m, where the checks accept good landmarks (at 3.5 m they rightly refuse many).
    config = tmp_path / "near.yaml"
    config.write_text(NEAR)
    rc = main(["demo", "--config", str(config), "--landmarks", "oracle", "--single", "2", "--continuous", "1",
               "--continuous-s", "0.5", "--gap-s", "0.1"])
    out = capsys.readouterr().out
    assert rc == 0, out
    assert "ORACLE" in out
    rows = [line for line in out.splitlines() if re.match(r"^ {0,3}\d+ ", line)]
    assert len(rows) == 5, out  # 2 single, 1 continuous, NaN, unknown type
    assert sum(" OK VALID " in r for r in rows) >= 1, out
    assert "BAD_REQUEST" in rows[-2] and "UNKNOWN_CARRIER_TYPE" in rows[-1]
    assert "saw no handshake violation" in out


@pytest.mark.skipif(not DEFAULT_MODEL_PATH.exists(), reason="the shipped landmark model is not in the tree yet")
def test_demo_with_the_shipped_model(capsys, tmp_path):
    config = tmp_path / "near.yaml"
    config.write_text(NEAR)
    rc = main(["demo", "--config", str(config), "--single", "3", "--continuous", "1", "--continuous-s", "0.5",
               "--gap-s", "0.1"])
    out = capsys.readouterr().out
    assert rc == 0, out
    rows = [line for line in out.splitlines() if re.match(r"^ {0,3}\d+ ", line)]
    assert sum(" OK VALID " in r for r in rows) >= 1, out


@pytest.mark.skipif(not DEFAULT_MODEL_PATH.exists(), reason="the shipped landmark model is not in the tree yet")
def test_bench_prints_the_latency_breakdown_and_the_continuous_table(capsys, tmp_path):
    import numpy as np

    from appliance.recording import write_approach_recording
    from appliance.synth.generator import approach_sequence

    recording = tmp_path / "short.db3"
    write_approach_recording(recording, approach_sequence(np.random.default_rng(2), "euro_pallet", 8, 30.0,
                                                          start_depth_mm=2100.0, end_depth_mm=1900.0), 30)
    assert main(["bench", "--recording", str(recording), "--requests", "5"]) == 0
    out = capsys.readouterr().out
    assert "single-shot: 5 of 5 requests answered from a frame" in out, out
    assert re.search(r"request -> result \(target\)\s+[\d.]+", out) and "target p50 <= 15 ms" in out
    # memory and descriptors of the appliance and of the camera process the recording plays in
    assert re.search(r"RSS [\d.]+ -> [\d.]+ MB, fds \d+ -> \d+; camera process RSS [\d.]+ -> [\d.]+ MB, "
                     r"fds \d+ -> \d+", out), out
    assert re.search(r"CPU: appliance [\d.]+ %, camera process [\d.]+ %", out), out
    assert main(["bench", "--recording", str(recording), "--continuous", "--duration-s", "2",
                 "--report-every-s", "1"]) == 0
    out = capsys.readouterr().out
    rows = [line for line in out.splitlines() if re.match(r"^\s+[12] +\d", line)]
    assert len(rows) == 2, out  # one line a second: results/s, frames/s, latency, RSS
    assert all(re.search(r" \d+ +[\d.]+ +\d+ +[\d.]+ ", r) for r in rows), rows  # fds, camera MB and fds
    assert "% of the frames answered" in out
    # what judging keep-up needs on a loaded machine: frames skipped and CPU time per result and per frame
    assert re.search(r"keep-up at 30 fps: \d+ results for \d+ camera frames .*\d+ skipped", out), out
    assert re.search(r"CPU time: appliance [\d.]+ ms per result .*tracking p50 [\d.]+ / p99 [\d.]+ ms", out), out


def test_demo_asks_no_continuous_request_that_would_outlast_the_approach():
    # A continuous request held into the next approach is answered from frames of another carrier
    # type (NO_CARRIER): the demo waits for an approach with the held frames still to come.
    import asyncio
    from types import SimpleNamespace

    from appliance.commands.demo import _clear_of_approach_end
    from plugins.cameras.synthetic import SyntheticCamera

    camera = SyntheticCamera(SyntheticCamera.Options(frames_per_approach=40, fps=15))

    class Hub:  # the newest frame, one frame further at every look
        def __init__(self, first: int) -> None:
            self.n = first - 1

        @property
        def latest(self):
            self.n += 1
            return SimpleNamespace(frame_number=self.n)

    def first_frame_asked(start: int, hold_s: float) -> int:
        service = SimpleNamespace(hub=Hub(start))
        asyncio.run(_clear_of_approach_end(service, camera, hold_s))
        return service.hub.n

    assert first_frame_asked(20, 0.5) == 20                  # 19 frames left, 8 held + 2
    assert first_frame_asked(30, 0.5) == 40                  # 9 left: wait for the next approach
    assert first_frame_asked(36, 0.0) == 36                  # a single shot needs two frames left
    assert first_frame_asked(38, 0.0) == 40


@pytest.mark.parametrize("args, message", [
    (["--requests", "0"], "--requests: 0 is less than 1"),
    (["--continuous", "--duration-s", "-1"], "--duration-s: -1 must be a number above 0"),
    (["--continuous", "--report-every-s", "0"], "--report-every-s: 0 must be a number above 0"),
    (["--poll-ms", "inf"], "--poll-ms: inf must be a number above 0"),
])
def test_bench_refuses_counts_and_periods_out_of_range_before_starting(args, message, argument_error):
    assert message in argument_error(["bench", *args])


async def test_a_recording_that_cannot_be_played_ends_the_start_naming_why(tmp_path):
    # bench and demo start the service on loopback and wait for READY: a file that cannot be played
    # never becomes READY, and waiting out the whole start-up timeout would only hide the reason
    import time

    from appliance.errors import InitialisationError
    from appliance.loopback import loopback_appliance
    from service_parts import make_config

    junk = tmp_path / "junk.db3"
    junk.write_bytes(bytes(range(256)) * 16)
    cfg = make_config()
    cfg = cfg.model_copy(update={"camera": cfg.camera.model_copy(
        update={"options": cfg.camera.options.model_copy(update={"path": junk})}),
        # the camera process imports librealsense anew at each try: seconds on a busy 2-core machine
        "timeouts": cfg.timeouts.model_copy(update={"camera_open_timeout_ms": 20000})})
    started = time.monotonic()
    with pytest.raises(InitialisationError, match=r"the camera did not start \(3 tries\): .*junk\.db3.*cannot play"):
        async with loopback_appliance(cfg):
            pass
    assert time.monotonic() - started < 30
