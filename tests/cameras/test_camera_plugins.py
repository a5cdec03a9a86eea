"""The CameraSource contract, parametrised over every plugin that runs without a USB camera."""

from __future__ import annotations

import time

import numpy as np
import pytest
from pydantic import ValidationError
from camera_samples import make_samples

from appliance import registry
from appliance.camera import CameraSource
from appliance.dataset import DatasetWriter
from appliance.domain import RGBDFrame
from appliance.errors import InitialisationError, OperationError, OperationTimeout
from appliance.recording import write_approach_recording

N = 6


@pytest.fixture(scope="module")
def recording(tmp_path_factory, catalogue):
    path = tmp_path_factory.mktemp("rec") / "approach.db3"
    samples = make_samples(catalogue, N, 160, 120)
    write_approach_recording(path, samples)
    return path, samples


@pytest.fixture(scope="module")
def dataset(tmp_path_factory, catalogue):
    root = tmp_path_factory.mktemp("ds") / "set"
    samples = make_samples(catalogue, N, 160, 120)
    with DatasetWriter(root, catalogue) as w:
        for k, s in enumerate(samples):
            carriers = [(c.carrier_type, c.model_to_camera, c.visible_fraction) for c in s.carriers]
            w.add("test", k // 4, k % 4, s.frame, s.vehicle_from_camera, carriers, s.request)
    return root, samples


def make_camera(kind, recording, dataset, **extra) -> CameraSource:
    cls = registry.load("cameras", kind)
    if kind == "realsense-playback":
        opts = {"path": recording[0], "real_time": False, **extra}
    elif kind == "dataset":
        opts = {"path": dataset[0], **extra}
    else:
        opts = {"width_px": 96, "height_px": 72, "frames_per_approach": N, "fps": 0, **extra}
    return cls(cls.Options(**opts))


KINDS = ["realsense-playback", "dataset", "synthetic"]


@pytest.fixture(params=KINDS)
def kind(request):
    return request.param


async def test_contract_open_frame_after_close_twice(kind, recording, dataset):
    cam = make_camera(kind, recording, dataset)
    assert cam.key == kind
    await cam.open()
    try:
        assert cam.streaming
        numbers = []
        for _ in range(N + 2):  # past the end: playback and dataset loop by default
            t = time.monotonic()
            frame = await cam.frame_after(t, timeout_s=10.0)
            assert isinstance(frame, RGBDFrame)
            assert frame.timestamp_s > t
            assert frame.timestamp_s <= time.monotonic()
            assert frame.vehicle_from_camera is not None
            gt = cam.ground_truth_for(frame.frame_number)
            assert gt is not None and gt.frame_number == frame.frame_number
            assert gt.target is not None and gt.landmarks_px.shape == (4, 2)
            numbers.append(frame.frame_number)
        if kind != "synthetic":
            assert numbers == list(range(N)) + [0, 1]
    finally:
        await cam.close()
    await cam.close()
    assert not cam.streaming
    with pytest.raises(OperationError, match="not open"):
        await cam.frame_after(time.monotonic(), 1.0)


async def test_frames_match_what_was_written(kind, recording, dataset):
    if kind == "synthetic":
        pytest.skip("the generator's frames are checked in its own tests")
    cam = make_camera(kind, recording, dataset)
    samples = recording[1] if kind == "realsense-playback" else dataset[1]
    async with cam:
        for k in range(N):
            f = await cam.frame_after(0.0, 10.0)
            want = samples[k].frame
            assert np.array_equal(f.color, want.color) and np.array_equal(f.depth, want.depth)
            assert f.intrinsics == want.intrinsics and f.depth_scale_mm == want.depth_scale_mm
            assert np.allclose(f.vehicle_from_camera.t, samples[k].vehicle_from_camera.t)
            pose = cam.ground_truth_for(f.frame_number).true_pose()
            assert pose.depth_mm == pytest.approx(3000.0 - 100 * k)


async def test_paced_frames_and_timeout_honoured(kind, recording, dataset):
    extra = {"real_time": True} if kind == "realsense-playback" else {"fps": 5.0}
    cam = make_camera(kind, recording, dataset, **extra)
    async with cam:
        first = await cam.frame_after(0.0, 10.0)
        t0 = time.monotonic()
        with pytest.raises(OperationTimeout):  # the next frame is due 1/15 s or 1/5 s later
            await cam.frame_after(0.0, 0.02)
        assert time.monotonic() - t0 < 0.5
        second = await cam.frame_after(0.0, 10.0)
        period = 1 / 15 if kind == "realsense-playback" else 1 / 5
        assert second.timestamp_s - first.timestamp_s >= period * 0.95
        assert second.frame_number != first.frame_number


async def test_without_loop_the_sequence_ends_with_a_clear_error(kind, recording, dataset):
    if kind == "synthetic":
        pytest.skip("the synthetic camera always has a next approach")
    cam = make_camera(kind, recording, dataset, loop=False)
    async with cam:
        for _ in range(N):
            await cam.frame_after(0.0, 10.0)
        with pytest.raises(OperationError, match="ended|delivered"):
            await cam.frame_after(0.0, 10.0)
        assert not cam.streaming


@pytest.mark.parametrize("name, content, message", [
    ("missing.db3", None, "recording not found"),
    ("clip.bag", b"", "not a .db3"),
    ("junk.db3", b"this is not a ROS2 bag", "librealsense cannot play it"),
])
async def test_playback_bad_files(tmp_path, name, content, message):
    path = tmp_path / name
    if content is not None:
        path.write_bytes(content)
    cls = registry.load("cameras", "realsense-playback")
    cam = cls(cls.Options(path=path))
    with pytest.raises(InitialisationError, match=message):
        await cam.open()
    await cam.close()


async def test_playback_corrupt_ground_truth_names_the_line(tmp_path, catalogue):
    path = tmp_path / "r.db3"
    write_approach_recording(path, make_samples(catalogue, 2, 64, 48))
    gt = path.with_name("r.gt.jsonl")
    gt.write_text(gt.read_text().replace('"frame_number": 1', '"frame_number": "one"'))
    cls = registry.load("cameras", "realsense-playback")
    with pytest.raises(InitialisationError, match=r"r\.gt\.jsonl:3: needs frame_number"):
        await cls(cls.Options(path=path)).open()


async def test_dataset_bad_folders(tmp_path, dataset):
    cls = registry.load("cameras", "dataset")
    with pytest.raises(InitialisationError, match="dataset folder does not exist"):
        await cls(cls.Options(path=tmp_path / "nope")).open()
    (tmp_path / "empty").mkdir()
    with pytest.raises(InitialisationError, match=r"carriers\.json: missing"):
        await cls(cls.Options(path=tmp_path / "empty")).open()
    with pytest.raises(InitialisationError, match="no such split"):
        await cls(cls.Options(path=dataset[0], split="train")).open()


async def test_dataset_broken_image_is_an_operation_error(tmp_path, catalogue):
    root = tmp_path / "set"
    s = make_samples(catalogue, 1, 64, 48)[0]
    with DatasetWriter(root, catalogue) as w:
        w.add("test", 0, 0, s.frame, s.vehicle_from_camera, [], None)
    (root / "test" / "000000" / "depth" / "000000.png").write_bytes(b"not a png")
    cls = registry.load("cameras", "dataset")
    async with cls(cls.Options(path=root)) as cam:
        with pytest.raises(OperationError, match=r"depth/000000\.png: missing or not a readable image"):
            await cam.frame_after(0.0, 5.0)


@pytest.mark.parametrize("key", KINDS + ["realsense"])
def test_options_are_strict_and_described(key):
    cls = registry.load("cameras", key)
    assert cls.key == key
    model = cls.Options
    assert model.model_config.get("frozen") and model.model_config.get("extra") == "forbid"
    for name, field in model.model_fields.items():
        assert field.description, f"{key}: option {name} has no description"
    with pytest.raises(ValidationError, match="extra"):
        model(**({"path": "x.db3"} if key in ("realsense-playback", "dataset") else {}), colour="red")


def test_synthetic_options_and_bad_carrier_type():
    cls = registry.load("cameras", "synthetic")
    assert cls.Options().fps == 15.0
    with pytest.raises(ValidationError, match="start_depth_mm"):
        cls.Options(start_depth_mm=500, end_depth_mm=800)


async def test_synthetic_unknown_carrier_type_is_named():
    cls = registry.load("cameras", "synthetic")
    with pytest.raises(InitialisationError, match=r"\['crate'\] are not in the catalogue"):
        await cls(cls.Options(carrier_types=["euro_pallet", "crate"])).open()


async def test_synthetic_follows_an_approach_and_moves_to_the_next_type():
    cls = registry.load("cameras", "synthetic")
    cam = cls(cls.Options(carrier_types=["euro_pallet", "gitterbox"], frames_per_approach=3, fps=0,
                          width_px=96, height_px=72, seed=5))
    async with cam:
        gts = []
        for _ in range(4):
            f = await cam.frame_after(time.monotonic(), 10.0)
            gts.append(cam.ground_truth_for(f.frame_number))
        assert [g.frame_number for g in gts] == [0, 1, 2, 3]
        assert [g.request.carrier_type for g in gts] == ["euro_pallet"] * 3 + ["gitterbox"]
        depths = [g.true_pose().depth_mm for g in gts[:3]]
        assert depths[0] > depths[1] > depths[2]  # driving towards the carrier
        assert cam.approaches == 2
