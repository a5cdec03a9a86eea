"""``carrier-appliance record`` without a camera fails with a clear message and leaves nothing behind."""

from __future__ import annotations

import time

import pyrealsense2 as rs
import pytest

from appliance.cli import build_parser, main
from appliance.commands.record import LiveRecording

no_camera = pytest.mark.skipif(len(rs.context().query_devices()) > 0, reason="a camera is connected")


def test_record_is_a_subcommand():
    args = build_parser().parse_args(["record", "x.db3", "--seconds", "2", "--fps", "30"])
    assert (args.command, args.seconds, args.fps) == ("record", 2.0, 30)


def test_recording_defaults_are_the_live_cameras(tmp_path):
    from plugins.cameras.realsense import Options

    live = Options()
    rec = LiveRecording(tmp_path / "x.db3")
    assert (rec.width_px, rec.height_px, rec.fps) == (live.width_px, live.height_px, live.fps)
    assert f"stream width, pixels (default {live.width_px})" in _record_help()
    assert LiveRecording(tmp_path / "x.db3", width_px=1280, height_px=720).width_px == 1280


def _record_help() -> str:
    import argparse

    from appliance.commands import record

    p = argparse.ArgumentParser()
    record.add_arguments(p)
    return " ".join(p.format_help().split())


@no_camera
def test_no_camera_names_the_problem(tmp_path, capsys):
    out = tmp_path / "live.db3"
    assert main(["record", str(out), "--seconds", "1"]) == 2
    err = capsys.readouterr().err
    assert "no RealSense device found" in err and "Traceback" not in err
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("argv, message", [
    (["x.bag"], "must end in .db3"),
    (["x.db3", "--fps", "500"], "fps: Input should be less than or equal to 90"),
    (["x.db3", "--seconds", "-1"], "--seconds must be >= 0"),
    (["x.db3", "--seconds", "nan"], "--seconds must be >= 0 and finite, got nan"),
])
def test_bad_arguments_are_named(tmp_path, capsys, argv, message):
    argv = [str(tmp_path / argv[0])] + argv[1:]
    assert main(["record", *argv]) == 2
    assert message in capsys.readouterr().err
    assert list(tmp_path.iterdir()) == []


def test_config_without_the_live_camera_is_refused(tmp_path, capsys):
    cfg = tmp_path / "appliance.yaml"
    cfg.write_text("camera:\n  plugin: synthetic\n")
    assert main(["record", str(tmp_path / "x.db3"), "--config", str(cfg)]) == 2
    assert "camera.plugin is 'synthetic'" in capsys.readouterr().err


@pytest.mark.hardware
@pytest.mark.skipif(len(rs.context().query_devices()) == 0, reason="no RealSense camera connected")
def test_live_recording_plays_back(tmp_path):
    from appliance.domain import DetectionRequest, Pose
    from appliance.recording import read_request_log

    rec = LiveRecording(tmp_path / "live.db3")
    rec.start()
    rec.request_log.log(DetectionRequest(1, Pose(2000.0, 0.0, 0.0)), time.monotonic())
    while rec.frames < 15:
        assert rec.wait_frame(2.0)
    summary = rec.stop()
    assert summary.frames >= 15 and summary.requests == 1
    assert len(read_request_log(summary.path)) == 1
    assert summary.path.stat().st_size > 0


@pytest.mark.hardware
@pytest.mark.skipif(len(rs.context().query_devices()) == 0, reason="no RealSense camera connected")
async def test_a_d455_recording_replays_with_its_accelerometers_gravity(tmp_path):
    from appliance import registry

    out = tmp_path / "live.db3"
    assert main(["record", str(out), "--seconds", "2"]) == 0
    cls = registry.load("cameras", "realsense-playback")
    async with cls(cls.Options(path=out, real_time=False, loop=False)) as cam:
        frames = [await cam.frame_after(0.0, 5.0) for _ in range(5)]
    g = frames[-1].gravity_mps2
    assert g is not None and 9.3 < float(g @ g) ** 0.5 < 10.3
