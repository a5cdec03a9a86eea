"""A .db3 written from samples plays back bit-exact through the real librealsense pipeline."""

from __future__ import annotations

import json

import numpy as np
import pyrealsense2 as rs
import pytest
from camera_samples import make_samples

from appliance.domain import DetectionRequest, Pose
from appliance.errors import DatasetError, OperationError
from appliance.geometry import CameraIntrinsics, gravity_in_camera
from appliance.recording import (RequestLog, ground_truth_path, read_recording_ground_truth, read_request_log,
                                 requests_path, write_approach_recording)
from plugins.cameras._librealsense import bury


class Stream:
    def __init__(self, p):
        self.format, self.fps, self.intrinsics = p.format(), p.fps(), p.get_intrinsics()


def play(path):
    """Every frameset of a recording through rs.pipeline, non-real-time (nothing dropped)."""
    pipe = rs.pipeline()
    cfg = rs.config()
    cfg.enable_device_from_file(str(path), repeat_playback=False)
    cfg.resolve(rs.pipeline_wrapper(pipe)).get_device().as_playback().set_real_time(False)
    profile = pipe.start(cfg)
    out = []
    try:
        # Profiles die with the playback device: read what the tests need while it runs.
        streams = {s.stream_type(): Stream(s.as_video_stream_profile()) for s in profile.get_streams()
                   if s.is_video_stream_profile()}
        motion = {s.stream_type(): (s.format(), s.fps()) for s in profile.get_streams() if s.is_motion_stream_profile()}
        scale = profile.get_device().first_depth_sensor().get_depth_scale()
        depth_p, color_p = (profile.get_stream(k).as_video_stream_profile() for k in (rs.stream.depth, rs.stream.color))
        ext = depth_p.get_extrinsics_to(color_p)
        ext = (list(ext.rotation), list(ext.translation))
        while True:
            ok, fs = pipe.try_wait_for_frames(500)
            if not ok:
                break
            d, c, a = fs.get_depth_frame(), fs.get_color_frame(), fs.first_or_default(rs.stream.accel)
            accel = None
            if a:
                m = a.as_motion_frame().get_motion_data()
                accel = (a.get_timestamp(), (m.x, m.y, m.z))
            out.append((d.get_frame_number(), c.get_frame_number(), d.get_timestamp(), c.get_timestamp(),
                        np.asanyarray(d.get_data()).copy(), np.asanyarray(c.get_data()).copy(), accel))
            del fs, d, c, a  # no frame may outlive the playback device
    finally:
        pipe.stop()
        bury(pipe, profile, cfg)
    streams.update(motion)
    return streams, scale, ext, out


def test_frames_intrinsics_units_and_count_survive_the_real_pipeline(tmp_path, catalogue):
    samples = make_samples(catalogue, 12, depth_scale_mm=0.1)
    path = tmp_path / "approach.db3"
    assert write_approach_recording(path, iter(samples), fps=15) == 12

    streams, scale, ext, frames = play(path)
    assert set(streams) == {rs.stream.depth, rs.stream.color, rs.stream.accel}
    assert streams[rs.stream.accel] == (rs.format.motion_xyz32f, 63)
    streams.pop(rs.stream.accel)
    assert streams[rs.stream.depth].format == rs.format.z16
    assert streams[rs.stream.color].format == rs.format.rgb8
    assert streams[rs.stream.color].fps == 15
    intr = samples[0].frame.intrinsics
    for s in streams.values():
        i = s.intrinsics
        assert CameraIntrinsics.from_realsense(i) == intr  # values representable in float32: exact
        assert i.model == rs.distortion.none
    assert ext == ([1, 0, 0, 0, 1, 0, 0, 0, 1], [0, 0, 0])
    assert scale == pytest.approx(0.0001, rel=1e-7)  # float32 in the file

    assert len(frames) == 12
    force = -gravity_in_camera(samples[0].vehicle_from_camera)  # the accelerometer reads the floor's push
    for k, (dn, cn, dts, cts, depth, color, accel) in enumerate(frames):
        assert (dn, cn) == (k, k)
        assert dts == cts == pytest.approx(k * 1000 / 15, abs=1e-6)
        assert np.array_equal(depth, samples[k].frame.depth), f"depth of frame {k} differs"
        assert np.array_equal(color, samples[k].frame.color), f"colour of frame {k} differs"
        # each frameset carries the newest accel sample at or before its frame (63 Hz: one each 15.87 ms)
        accel_ts, xyz = accel
        assert dts - 1000 / 63 < accel_ts <= dts + 1e-6
        assert xyz == pytest.approx(force, abs=1e-5)


def test_without_imu_the_recording_has_no_accel_stream(tmp_path, catalogue):
    path = tmp_path / "still.db3"
    write_approach_recording(path, make_samples(catalogue, 3, 160, 120), imu_hz=None)
    streams, _, _, frames = play(path)
    assert set(streams) == {rs.stream.depth, rs.stream.color} and len(frames) == 3
    assert all(f[-1] is None for f in frames)
    with pytest.raises(OperationError, match="imu_hz must be an integer"):
        write_approach_recording(path, make_samples(catalogue, 1, 160, 120), imu_hz=0)


def test_intrinsics_not_representable_in_float32_come_back_rounded(tmp_path, catalogue):
    intr = CameraIntrinsics(160, 120, 101.123456789, 100.987654321, 79.3333333333, 59.7777777777)
    path = tmp_path / "odd.db3"
    write_approach_recording(path, make_samples(catalogue, 2, 160, 120, intrinsics=intr))
    streams, _, _, frames = play(path)
    got = streams[rs.stream.color].intrinsics
    for want, have in ((intr.fx, got.fx), (intr.fy, got.fy), (intr.cx, got.ppx), (intr.cy, got.ppy)):
        assert have == float(np.float32(want))
        assert abs(have - want) < 1e-5
    assert len(frames) == 2


def test_ground_truth_sidecar_round_trip(tmp_path, catalogue):
    samples = make_samples(catalogue, 4, 160, 120)
    path = tmp_path / "gt.db3"
    write_approach_recording(path, samples)
    gt = read_recording_ground_truth(path)
    assert gt.path == ground_truth_path(path) == tmp_path / "gt.gt.jsonl"
    assert (gt.fps, gt.intrinsics, gt.depth_scale_mm, len(gt)) == (15, samples[0].frame.intrinsics, 1.0, 4)
    for k, s in enumerate(samples):
        f = gt.for_frame(k)
        assert f.timestamp_ms == pytest.approx(k * 1000 / 15)
        assert np.allclose(f.vehicle_from_camera.R, s.vehicle_from_camera.R, atol=1e-12)
        assert np.allclose(f.vehicle_from_camera.t, s.vehicle_from_camera.t)
        assert f.mounting.pitch_deg == pytest.approx(8.0) and f.mounting.z_mm == pytest.approx(450.0)
        (c,) = f.carriers
        assert (c.carrier_type, c.obj_id, c.visible_fraction) == ("euro_pallet", catalogue.get("euro_pallet").code, 0.9)
        assert np.allclose(c.model_to_camera.t, s.carriers[0].model_to_camera.t)
        assert f.request == s.request
        assert np.allclose(f.landmarks_px, s.landmarks_px)
        pose = f.true_pose()
        assert (pose.depth_mm, pose.offset_mm, pose.yaw_deg) == pytest.approx((3000.0 - 100 * k, 40.0, 2.0))
    assert gt.for_frame(99) is None


def test_request_log_lines_beside_the_recording(tmp_path):
    rec = tmp_path / "live.db3"
    with RequestLog(rec, started_monotonic_s=100.0) as log:
        log.log(DetectionRequest(1, Pose(2000.0, 10.0, 1.5), request_id=7), 101.25)
        log.log(DetectionRequest(3, Pose(1500.0, -5.0, 0.0), request_id=8, continuous=True), 102.5)
    assert log.path == requests_path(rec) == tmp_path / "live.requests.jsonl"
    lines = read_request_log(rec)
    assert [(r["request_id"], r["carrier_type"], r["offset_s"], r["continuous"]) for r in lines] == [
        (7, 1, 1.25, False), (8, 3, 2.5, True)]
    assert lines[0]["expected"] == {"depth_mm": 2000.0, "offset_mm": 10.0, "yaw_deg": 1.5}
    with pytest.raises(OperationError, match="closed"):
        log.log(DetectionRequest(1, Pose(1.0, 0.0, 0.0)), 103.0)


# ---------------------------------------------------------------- bad inputs


def test_recording_needs_the_db3_ending(tmp_path, catalogue):
    with pytest.raises(OperationError, match=r"must end in \.db3"):
        write_approach_recording(tmp_path / "x.bag", make_samples(catalogue, 1, 64, 48))
    assert list(tmp_path.iterdir()) == []


def test_no_samples_leaves_no_files(tmp_path):
    with pytest.raises(OperationError, match="no samples"):
        write_approach_recording(tmp_path / "empty.db3", [])
    assert list(tmp_path.iterdir()) == []


def test_a_second_camera_mid_recording_is_refused_and_nothing_is_left(tmp_path, catalogue):
    samples = make_samples(catalogue, 2, 64, 48) + make_samples(catalogue, 1, 80, 60)
    with pytest.raises(OperationError, match="sample 2 has intrinsics"):
        write_approach_recording(tmp_path / "mixed.db3", samples)
    assert list(tmp_path.iterdir()) == []


def _write_gt(tmp_path, catalogue):
    path = tmp_path / "r.db3"
    write_approach_recording(path, make_samples(catalogue, 3, 64, 48))
    return path, ground_truth_path(path)


def test_corrupt_ground_truth_line_names_file_and_line(tmp_path, catalogue):
    path, gt = _write_gt(tmp_path, catalogue)
    lines = gt.read_text().splitlines()
    lines[2] = lines[2][:40]
    gt.write_text("\n".join(lines) + "\n")
    with pytest.raises(DatasetError, match=r"r\.gt\.jsonl:3: not valid JSON"):
        read_recording_ground_truth(path)


@pytest.mark.parametrize("edit, message", [
    (lambda d: d.pop("vehicle_from_camera"), r":2: needs frame_number"),
    (lambda d: d["carriers"][0].update(cam_t_m2c=[1, 2]), r":2\.carriers\[0\]\.cam_t_m2c: expected a list of 3"),
    (lambda d: d["request"].update(target=5), r":2\.request\.target: 5 is not an index"),
    (lambda d: d.update(landmarks_px=[[1, 2]]), r":2\.landmarks_px: expected a list of 8"),
    (lambda d: d["vehicle_from_camera"].update(R=[float("nan")] * 9), r"R: contains NaN"),
])
def test_bad_ground_truth_fields_are_named(tmp_path, catalogue, edit, message):
    path, gt = _write_gt(tmp_path, catalogue)
    lines = gt.read_text().splitlines()
    d = json.loads(lines[1])
    edit(d)
    lines[1] = json.dumps(d)
    gt.write_text("\n".join(lines) + "\n")
    with pytest.raises(DatasetError, match=message):
        read_recording_ground_truth(path)


def test_missing_or_headerless_ground_truth(tmp_path, catalogue):
    with pytest.raises(DatasetError, match="ground truth file missing"):
        read_recording_ground_truth(tmp_path / "none.db3")
    path, gt = _write_gt(tmp_path, catalogue)
    gt.write_text("\n".join(gt.read_text().splitlines()[1:]) + "\n")
    with pytest.raises(DatasetError, match=":1: first line must be the header"):
        read_recording_ground_truth(path)
