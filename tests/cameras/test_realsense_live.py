"""The live D455 plugin: options, filter chain, no-camera error, USB-drop recovery.

Only the USB camera is replaced (by a pipeline that plays a recording through
the real librealsense and can be "unplugged"); filters and alignment are the
real librealsense blocks.
"""

from __future__ import annotations

import logging
import time

import pyrealsense2 as rs
import pytest
from camera_samples import make_samples
from pydantic import ValidationError

from appliance.errors import InitialisationError, OperationError, OperationTimeout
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


def test_options_refuse_sizes_the_d455_cannot_stream_and_a_backoff_that_shrinks():
    assert Options(width_px=1280, height_px=720).width_px == 1280
    with pytest.raises(ValidationError, match=r"1000x333: the D455 streams .*640x480, 848x480, 1280x720"):
        Options(width_px=1000, height_px=333)
    with pytest.raises(ValidationError, match="reconnect_initial_ms must not exceed reconnect_max_ms"):
        Options(reconnect_initial_ms=9000, reconnect_max_ms=1000)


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

    Each start plays the recording from its first frame; the tests take fewer frames than it holds."""

    def __init__(self, recording):
        self.recording = recording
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
        return self.pipe.wait_for_frames(timeout_ms)

    def stop(self):
        if self.pipe is not None:
            self.pipe.stop()  # the plugin keeps this object (and so self.pipe) alive a while after


@pytest.fixture(scope="module")
def recording(tmp_path_factory, catalogue):
    path = tmp_path_factory.mktemp("live") / "usb.db3"
    write_approach_recording(path, make_samples(catalogue, 8, 424, 240))
    return path


async def test_filters_and_alignment_run_on_real_frames(recording):
    usb = FakeUsb(recording)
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


async def test_usb_drop_is_logged_once_and_recovered_with_backoff(recording, caplog):
    caplog.set_level(logging.INFO, logger="plugins.cameras.realsense")
    usb = FakeUsb(recording)
    opts = Options(width_px=424, height_px=240, lost_after_ms=200, reconnect_initial_ms=50, reconnect_max_ms=400)
    cam = RealSenseCamera(opts, pipeline_factory=usb.pipeline)
    await cam.open()
    try:
        await cam.frame_after(time.monotonic(), 2.0)
        assert cam.streaming and usb.starts == 1

        usb.plugged = False
        with pytest.raises(OperationTimeout):  # one slow frame is not yet a lost camera
            await cam.frame_after(time.monotonic(), 0.05)
        t_lost = time.monotonic()
        with pytest.raises(OperationError, match="camera lost"):
            await cam.frame_after(time.monotonic(), 1.0)
        assert not cam.streaming
        for _ in range(3):  # reconnect tries back off while the camera stays away
            with pytest.raises(OperationError, match="camera lost"):
                await cam.frame_after(time.monotonic(), 0.5)
        assert usb.starts >= 2 and not cam.streaming

        usb.plugged = True
        frame = await cam.frame_after(time.monotonic(), 3.0)
        assert frame.depth.shape == (240, 424)
        assert cam.streaming and cam.reconnects == 1
        assert time.monotonic() - t_lost < 3.0
    finally:
        await cam.close()
    await cam.close()
    lost = [r for r in caplog.records if "camera lost" in r.getMessage()]
    recovered = [r for r in caplog.records if "recovered" in r.getMessage()]
    assert len(lost) == 1 and lost[0].levelno == logging.WARNING
    assert len(recovered) == 1 and recovered[0].levelno == logging.INFO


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
