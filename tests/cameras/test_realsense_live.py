"""The live D455 plugin: options, filter chain, no-camera error, accelerometer, USB drop (reported by the
plugin, repaired by the frame hub).

Only the USB camera is replaced (by a pipeline that plays a recording through
the real librealsense and can be "unplugged"); filters and alignment are the
real librealsense blocks.
"""

from __future__ import annotations

import asyncio
import logging
import time

import pyrealsense2 as rs
import pytest
from camera_samples import make_samples
from pydantic import ValidationError

from appliance.errors import InitialisationError, OperationError, OperationTimeout
from appliance.frame_hub import FrameHub
from appliance.geometry import STANDARD_GRAVITY_MPS2, gravity_in_camera
from appliance.recording import write_approach_recording
from plugins.cameras.realsense import FilterOptions, Options, RealSenseCamera, build_filter_chain


def camera_connected() -> bool:
    return len(rs.context().query_devices()) > 0


hardware = pytest.mark.skipif(not camera_connected(), reason="no RealSense camera connected")


# ---------------------------------------------------------------- options and filters


def test_options_defaults_and_validation():
    o = Options()
    assert (o.width_px, o.height_px, o.fps, o.serial) == (848, 480, 15, None)
    assert not o.filters.decimation.enabled and o.filters.spatial.enabled and o.filters.temporal.enabled
    assert not o.filters.hole_filling.enabled
    with pytest.raises(ValidationError, match="extra"):
        Options(resolution="640x480")
    with pytest.raises(ValidationError, match="smooth_alpha"):
        Options(filters={"spatial": {"smooth_alpha": 2.0}})
    with pytest.raises(ValidationError, match="mode"):
        Options(filters={"hole_filling": {"enabled": True, "mode": "guess"}})
    with pytest.raises(ValidationError, match="frozen"):
        o.fps = 30  # type: ignore[misc]


def test_options_refuse_sizes_the_d455_cannot_stream_and_an_unknown_imu_mode():
    assert Options(width_px=1280, height_px=720).width_px == 1280
    with pytest.raises(ValidationError, match=r"1000x333: the D455 streams .*640x480, 848x480, 1280x720"):
        Options(width_px=1000, height_px=333)
    assert Options().imu == "auto" and Options(imu="off").imu == "off"
    with pytest.raises(ValidationError, match="imu"):
        Options(imu="yes")
    with pytest.raises(ValidationError, match="frame hub reopens"):  # reconnecting is the hub's, not an option here
        Options(reconnect_initial_ms=500)


def _all_fields_described(model, path=""):
    for name, field in model.model_fields.items():
        assert field.description, f"option {path}{name} has no description"
        sub = field.annotation
        if isinstance(sub, type) and issubclass(sub, Options.__base__):
            _all_fields_described(sub, f"{path}{name}.")


def test_every_option_is_described_including_filters():
    _all_fields_described(Options)


def test_filter_chain_order_and_parameters():
    assert [n for n, _ in build_filter_chain(rs, FilterOptions())] == [
        "depth_to_disparity", "spatial", "temporal", "disparity_to_depth"]
    off = {"spatial": {"enabled": False}, "temporal": {"enabled": False}}
    assert build_filter_chain(rs, FilterOptions(**off)) == []
    chain = dict(build_filter_chain(rs, FilterOptions(
        decimation={"enabled": True, "magnitude": 3},
        spatial={"magnitude": 4, "smooth_alpha": 0.3, "smooth_delta": 10, "hole_fill": 2},
        temporal={"smooth_alpha": 0.2, "smooth_delta": 50, "persistence": 5},
        hole_filling={"enabled": True, "mode": "nearest_from_around"})))
    assert list(chain) == ["decimation", "depth_to_disparity", "spatial", "temporal", "disparity_to_depth",
                           "hole_filling"]
    assert chain["decimation"].get_option(rs.option.filter_magnitude) == 3
    sp = chain["spatial"]
    assert [sp.get_option(o) for o in (rs.option.filter_magnitude, rs.option.filter_smooth_delta,
                                       rs.option.holes_fill)] == [4, 10, 2]
    assert sp.get_option(rs.option.filter_smooth_alpha) == pytest.approx(0.3)
    tp = chain["temporal"]
    assert tp.get_option(rs.option.filter_smooth_alpha) == pytest.approx(0.2)
    assert [tp.get_option(rs.option.filter_smooth_delta), tp.get_option(rs.option.holes_fill)] == [50, 5]
    assert chain["hole_filling"].get_option(rs.option.holes_fill) == 2


# ---------------------------------------------------------------- without a camera


@pytest.mark.skipif(camera_connected(), reason="a camera is connected")
async def test_no_camera_is_a_clear_initialisation_error():
    cam = RealSenseCamera(Options(serial="000000000000"))
    with pytest.raises(InitialisationError, match="no RealSense device found"):
        await cam.open()
    assert not cam.streaming
    await cam.close()


# ---------------------------------------------------------------- USB drop, with a stand-in camera


class FakeUsb:
    """A 'USB camera' that plays a recording through the real rs.pipeline and can be unplugged.

    Each start plays the recording from its first frame, ``fps`` frames a second (0: as fast as
    librealsense reads them); the tests take fewer frames than it holds."""

    def __init__(self, recording, fps=0):
        self.recording = recording
        self.fps = fps
        self.plugged = True
        self.fail_starts = 0
        self.starts = 0
        self.configs = []

    def pipeline(self):
        return FakePipeline(self)


class FakePipeline:
    def __init__(self, usb):
        self.usb = usb
        self.pipe = None
        self.next_due = 0.0

    def start(self, config):
        self.usb.starts += 1
        self.usb.configs.append(config)
        if not self.usb.plugged or self.usb.fail_starts > 0:
            self.usb.fail_starts = max(0, self.usb.fail_starts - 1)
            raise RuntimeError("No device connected")
        self.pipe = rs.pipeline()
        cfg = rs.config()
        # No repeat: stopping a tiny looping playback aborted the process now and then (librealsense).
        cfg.enable_device_from_file(str(self.usb.recording), repeat_playback=False)
        cfg.resolve(rs.pipeline_wrapper(self.pipe)).get_device().as_playback().set_real_time(False)
        return self.pipe.start(cfg)

    def wait_for_frames(self, timeout_ms):
        if not self.usb.plugged:
            time.sleep(timeout_ms / 1000)
            raise RuntimeError(f"Frame didn't arrive within {timeout_ms}")
        if self.usb.fps:
            time.sleep(max(0.0, self.next_due - time.monotonic()))
            self.next_due = time.monotonic() + 1.0 / self.usb.fps
        return self.pipe.wait_for_frames(timeout_ms)

    def stop(self):
        if self.pipe is not None:
            self.pipe.stop()  # the plugin keeps this object (and so self.pipe) alive a while after


@pytest.fixture(scope="module")
def recording(tmp_path_factory, catalogue):
    """8 frames whose accel stream reads the samples' mounting, and the samples."""
    path = tmp_path_factory.mktemp("live") / "usb.db3"
    samples = make_samples(catalogue, 8, 424, 240)
    write_approach_recording(path, samples)
    return path, samples


@pytest.fixture(scope="module")
def recording_without_imu(tmp_path_factory, catalogue):
    path = tmp_path_factory.mktemp("live") / "no-imu.db3"
    write_approach_recording(path, make_samples(catalogue, 4, 424, 240), imu_hz=None)
    return path


async def test_filters_and_alignment_run_on_real_frames(recording):
    usb = FakeUsb(recording[0])
    opts = Options(width_px=424, height_px=240, filters={"decimation": {"enabled": True},
                                                         "hole_filling": {"enabled": True}})
    async with RealSenseCamera(opts, pipeline_factory=usb.pipeline) as cam:
        for _ in range(3):
            t = time.monotonic()
            f = await cam.frame_after(t, 5.0)
            assert f.timestamp_s > t
            assert f.depth.shape == (240, 424) and f.color.shape == (240, 424, 3)
            assert f.intrinsics.width == 424 and f.depth_scale_mm == 1.0
            assert f.depth.any()
        assert cam.streaming
    assert not cam.streaming


async def test_gravity_comes_from_the_accel_stream_as_the_mounting_gives_it(recording):
    path, samples = recording
    truth = gravity_in_camera(samples[0].vehicle_from_camera)  # one mounting for the whole approach
    async with RealSenseCamera(Options(width_px=424, height_px=240),
                               pipeline_factory=FakeUsb(path).pipeline) as cam:
        frames = [await cam.frame_after(time.monotonic(), 5.0) for _ in range(3)]
    for f in frames:
        assert f.gravity_mps2 == pytest.approx(truth, abs=1e-4)  # float32 in the file
    assert abs(truth[2]) > 0.5 and float(truth @ [0, 1, 0]) > 0  # tilted, and down is +y: gravity, not the force
    assert abs(float(frames[0].gravity_mps2 @ frames[0].gravity_mps2) ** 0.5 - STANDARD_GRAVITY_MPS2) < 1e-3
    async with RealSenseCamera(Options(width_px=424, height_px=240, imu="off"),
                               pipeline_factory=FakeUsb(path).pipeline) as cam:
        assert (await cam.frame_after(time.monotonic(), 5.0)).gravity_mps2 is None


async def test_a_camera_without_accelerometer_gives_no_gravity_and_imu_on_refuses_it(recording_without_imu):
    async with RealSenseCamera(Options(width_px=424, height_px=240),
                               pipeline_factory=FakeUsb(recording_without_imu).pipeline) as cam:
        assert (await cam.frame_after(time.monotonic(), 5.0)).gravity_mps2 is None
    cam = RealSenseCamera(Options(width_px=424, height_px=240, imu="on"),
                          pipeline_factory=FakeUsb(recording_without_imu).pipeline)
    with pytest.raises(InitialisationError, match="imu is 'on' but .* streams no accelerometer"):
        await cam.open()
    assert not cam.streaming
    await cam.close()


async def test_usb_drop_is_reported_once_and_a_reopen_recovers(recording, caplog):
    caplog.set_level(logging.INFO, logger="plugins.cameras.realsense")
    usb = FakeUsb(recording[0])
    cam = RealSenseCamera(Options(width_px=424, height_px=240, lost_after_ms=200), pipeline_factory=usb.pipeline)
    await cam.open()
    try:
        await cam.frame_after(time.monotonic(), 2.0)
        assert cam.streaming and usb.starts == 1

        usb.plugged = False
        with pytest.raises(OperationTimeout):  # one slow frame is not yet a lost camera
            await cam.frame_after(time.monotonic(), 0.05)
        with pytest.raises(OperationError, match=r"camera lost \(no frame for"):
            await cam.frame_after(time.monotonic(), 1.0)
        assert not cam.streaming
        usb.plugged = True
        t = time.monotonic()
        with pytest.raises(OperationError, match="camera lost; close and reopen it"):
            await cam.frame_after(time.monotonic(), 1.0)  # the plugin does not reconnect by itself
        assert time.monotonic() - t < 0.2 and usb.starts == 1
        await cam.close()
        await cam.open()
        frame = await cam.frame_after(time.monotonic(), 3.0)
        assert frame.depth.shape == (240, 424) and cam.streaming and usb.starts == 2
    finally:
        await cam.close()
    await cam.close()
    lost = [r for r in caplog.records if "camera lost" in r.getMessage()]
    assert len(lost) == 1 and lost[0].levelno == logging.WARNING


@pytest.fixture(scope="module")
def long_recording(tmp_path_factory, catalogue):
    path = tmp_path_factory.mktemp("live") / "long.db3"
    write_approach_recording(path, make_samples(catalogue, 40, 424, 240))
    return path


async def _until(condition, timeout_s):
    async with asyncio.timeout(timeout_s):
        while not condition():
            await asyncio.sleep(0.01)


async def test_the_frame_hub_is_the_one_layer_that_reconnects_with_backoff(long_recording, caplog):
    caplog.set_level(logging.INFO)
    usb = FakeUsb(long_recording, fps=30)
    hub = FrameHub(RealSenseCamera(Options(width_px=424, height_px=240, lost_after_ms=200),
                                   pipeline_factory=usb.pipeline), frame_timeout_s=0.3, open_timeout_s=2.0)
    task = asyncio.create_task(hub.run())
    try:
        assert await hub.wait_streaming(5.0)
        usb.plugged = False
        await _until(lambda: not hub.streaming, 3.0)
        down = time.monotonic()
        await _until(lambda: usb.starts >= 3, 5.0)  # two reopen tries while it stays away
        assert time.monotonic() - down >= 0.2 + 0.4 - 0.05  # the hub's backoff before each, doubling
        usb.plugged = True
        await _until(lambda: hub.streaming, 5.0)
        assert hub.faults == 1 and hub.latest is not None and hub.latest.gravity_mps2 is not None
    finally:
        task.cancel()
        await asyncio.gather(task, return_exceptions=True)
    messages = [r.getMessage() for r in caplog.records]
    assert sum("fault" in m and "reconnecting with backoff" in m for m in messages) == 1
    assert sum("streams again after" in m and "reopen tries failed" in m for m in messages) == 1
    assert not any("reconnect" in r.getMessage() for r in caplog.records if r.name.startswith("plugins.cameras"))


# ---------------------------------------------------------------- hardware


@pytest.mark.hardware
@hardware
async def test_live_d455_delivers_aligned_frames():
    async with RealSenseCamera(Options()) as cam:
        t = time.monotonic()
        f = await cam.frame_after(t, 5.0)
        assert f.timestamp_s > t
        assert f.depth.shape == (480, 848) and f.color.shape == (480, 848, 3)
        assert 300 < f.intrinsics.fx < 500 and f.depth_scale_mm > 0
        assert cam.device_info.get("serial")


@pytest.mark.hardware
@hardware
async def test_live_d455_gives_gravity_and_keeps_its_frame_rate():
    """A D455 standing still, roughly level: its accelerometer gives gravity down the image (+y), and
    reading it costs no frames (15 frames in about a second at 15 fps)."""
    async with RealSenseCamera(Options(imu="on")) as cam:
        await cam.frame_after(time.monotonic(), 5.0)
        t0 = time.monotonic()
        frames = [await cam.frame_after(time.monotonic(), 2.0) for _ in range(15)]
        elapsed = time.monotonic() - t0
    g = frames[-1].gravity_mps2
    assert g is not None and abs(float(g @ g) ** 0.5 - STANDARD_GRAVITY_MPS2) < 0.5
    assert g[1] > 0.7 * STANDARD_GRAVITY_MPS2  # the camera looks forward: gravity points down the image
    assert elapsed < 15 / 15 + 0.3
