"""RealSense ``.db3`` recordings written from RGB-D frames, with ground truth and request logs beside them.

``write_approach_recording`` pushes frames through a librealsense
``software_device`` wrapped in ``rs.recorder``, so the file is the same kind
of recording a live D455 makes and plays back through the real
``rs.pipeline`` (pyrealsense2 2.59 writes ROS2 bags and needs the ``.db3``
ending). Depth is written already aligned to colour: both streams carry the
frame's intrinsics (no distortion) and an identity extrinsic between them.
An accel stream (``imu_hz`` samples a second) holds what a D455's
accelerometer would read: the specific force, minus the frame's gravity, in the
camera's axes. librealsense plays it back, so the playback camera reads gravity
through the live camera's code (plugins/cameras/_imu.py).

What librealsense cannot store goes into ``<name>.gt.jsonl``: a header line,
then one line per frame with its frame number, timestamp, camera mounting,
carriers (BOP model-to-camera), the request and the target's landmark pixels.
``RequestLog`` writes ``<name>.requests.jsonl``: the PLC requests seen while a
live recording ran.

Storage notes (measured, see tests/cameras/test_recording.py): pixels come
back bit-exact; intrinsics and depth units are float32 in the file, so
values not representable in float32 come back rounded to float32.
"""

from __future__ import annotations

import json
import math
import threading
import time
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from appliance.dataset import CarrierInView, FrameRequest, RequestedTarget
from appliance.domain import DetectionRequest, Pose, RGBDFrame
from appliance.errors import DatasetError, OperationError
from appliance.geometry import CameraIntrinsics, CameraMounting, RigidTransform, gravity_in_camera

GT_FORMAT = "carrier-appliance/recording-gt"
GT_VERSION = 1
REQUESTS_FORMAT = "carrier-appliance/recording-requests"
# The D455's slower accel rate (it also offers 250 Hz): what a recording's accel stream holds by default.
IMU_HZ = 63


def ground_truth_path(recording: Path | str) -> Path:
    """``dir/name.db3`` -> ``dir/name.gt.jsonl``."""
    p = Path(recording)
    return p.with_name(p.stem + ".gt.jsonl")


def requests_path(recording: Path | str) -> Path:
    """``dir/name.db3`` -> ``dir/name.requests.jsonl``."""
    p = Path(recording)
    return p.with_name(p.stem + ".requests.jsonl")


def check_db3_path(path: Path | str) -> Path:
    p = Path(path)
    if p.suffix != ".db3":
        raise OperationError(f"{p}: a recording must end in .db3 (pyrealsense2 2.59 writes ROS2 .db3 bags)")
    return p


# --------------------------------------------------------------------------- ground truth


@dataclass(frozen=True, slots=True)
class RecordedCarrier(CarrierInView):
    """One carrier in view of a recorded frame: type name (no catalogue needed to read a recording),
    BOP obj_id and model-to-camera transform."""

    carrier_type: str
    obj_id: int
    model_to_camera: RigidTransform
    visible_fraction: float | None = None


@dataclass(frozen=True, slots=True)
class FrameGroundTruth(RequestedTarget):
    """Ground truth of one recorded frame (looked up by the recording's frame number)."""

    frame_number: int
    timestamp_ms: float
    vehicle_from_camera: RigidTransform
    carriers: tuple[RecordedCarrier, ...]
    request: FrameRequest | None
    landmarks_px: np.ndarray | None  # (4, 2) TL, TR, BR, BL of the target, or None

    @property
    def mounting(self) -> CameraMounting:
        return CameraMounting.from_vehicle_from_camera(self.vehicle_from_camera)

    @staticmethod
    def from_sample(frame_number: int, timestamp_ms: float, sample: Any) -> FrameGroundTruth:
        """From a generator or dataset sample (duck-typed like ``write_approach_recording``).

        Landmarks come from the sample when it has them, else they are projected
        from the target's pose and its catalogue face (dataset samples)."""
        carriers = tuple(RecordedCarrier(**_carrier_fields(c)) for c in sample.carriers)
        lm = _landmarks_of(sample)
        req = sample.request
        if lm is None and req is not None and req.target is not None:
            c = sample.carriers[req.target]
            if not isinstance(c.carrier_type, str):
                lm = sample.frame.intrinsics.project(c.model_to_camera.apply(c.carrier_type.landmarks_model()))
        return FrameGroundTruth(frame_number, timestamp_ms, sample.vehicle_from_camera, carriers, req, lm)


@dataclass(frozen=True, slots=True)
class RecordingGroundTruth:
    """The ``.gt.jsonl`` beside a recording: header facts and frames by frame number."""

    path: Path
    fps: int
    intrinsics: CameraIntrinsics
    depth_scale_mm: float
    frames: dict[int, FrameGroundTruth]

    def for_frame(self, frame_number: int) -> FrameGroundTruth | None:
        return self.frames.get(frame_number)

    def __len__(self) -> int:
        return len(self.frames)


def _carrier_fields(c: Any) -> dict[str, Any]:
    # Duck-typed: the generator's and the dataset's ground truth both have
    # carrier_type (a CarrierType or a name), model_to_camera and maybe obj_id.
    ct = c.carrier_type
    obj_id = getattr(c, "obj_id", None)
    vis = getattr(c, "visible_fraction", None)
    return {"carrier_type": ct if isinstance(ct, str) else ct.name,
            "obj_id": int(ct.code if obj_id is None else obj_id),
            "model_to_camera": c.model_to_camera,
            "visible_fraction": None if vis is None else round(float(vis), 4)}


def _carrier_json(c: Any) -> dict[str, Any]:
    f = _carrier_fields(c)
    R, t = f.pop("model_to_camera").to_bop()
    return {**f, "cam_R_m2c": R, "cam_t_m2c": t}


def _request_json(r: FrameRequest | None) -> dict[str, Any] | None:
    if r is None:
        return None
    e = r.expected
    return {"carrier_type": r.carrier_type, "target": r.target,
            "expected": {"depth_mm": e.depth_mm, "offset_mm": e.offset_mm, "yaw_deg": e.yaw_deg}}


def _landmarks_of(sample: Any) -> np.ndarray | None:
    for name in ("target_landmarks_px", "landmarks_px"):
        value = getattr(sample, name, None)
        if value is not None:
            return np.asarray(value, dtype=float).reshape(4, 2)
    return None


def _frame_gt_json(k: int, timestamp_ms: float, sample: Any) -> dict[str, Any]:
    v2c: RigidTransform = sample.vehicle_from_camera
    R, t = v2c.to_bop()
    m = CameraMounting.from_vehicle_from_camera(v2c)
    lm = _landmarks_of(sample)
    return {
        "frame_number": k, "timestamp_ms": timestamp_ms,
        "vehicle_from_camera": {"R": R, "t_mm": t},
        "camera_mounting": {"x_mm": m.x_mm, "y_mm": m.y_mm, "z_mm": m.z_mm,
                            "roll_deg": m.roll_deg, "pitch_deg": m.pitch_deg, "yaw_deg": m.yaw_deg},
        "carriers": [_carrier_json(c) for c in sample.carriers],
        "request": _request_json(sample.request),
        "landmarks_px": None if lm is None else lm.tolist(),
    }


def _floats(value: Any, n: int, where: str) -> list[float]:
    if not isinstance(value, list) or len(value) != n:
        raise DatasetError(f"{where}: expected a list of {n} numbers")
    try:
        out = [float(v) for v in value]
    except (TypeError, ValueError) as exc:
        raise DatasetError(f"{where}: expected a list of {n} numbers") from exc
    if not all(math.isfinite(v) for v in out):
        raise DatasetError(f"{where}: contains NaN or infinity")
    return out


def _parse_frame(d: Any, where: str) -> FrameGroundTruth:
    if not isinstance(d, dict):
        raise DatasetError(f"{where}: expected a JSON object")
    try:
        n = int(d["frame_number"])
        ts = float(d["timestamp_ms"])
        v2c_d = d["vehicle_from_camera"]
        carriers_d = d["carriers"]
    except (KeyError, TypeError, ValueError) as exc:
        raise DatasetError(f"{where}: needs frame_number, timestamp_ms, vehicle_from_camera, carriers") from exc
    if not isinstance(v2c_d, dict):
        raise DatasetError(f"{where}.vehicle_from_camera: expected {{R, t_mm}}")
    v2c = RigidTransform.from_bop(_floats(v2c_d.get("R"), 9, f"{where}.vehicle_from_camera.R"),
                                  _floats(v2c_d.get("t_mm"), 3, f"{where}.vehicle_from_camera.t_mm"))
    if not isinstance(carriers_d, list):
        raise DatasetError(f"{where}.carriers: expected a list")
    carriers = []
    for i, c in enumerate(carriers_d):
        cw = f"{where}.carriers[{i}]"
        if not isinstance(c, dict) or not isinstance(c.get("carrier_type"), str) or not isinstance(c.get("obj_id"), int):
            raise DatasetError(f"{cw}: needs carrier_type (name), obj_id, cam_R_m2c, cam_t_m2c")
        m2c = RigidTransform.from_bop(_floats(c.get("cam_R_m2c"), 9, f"{cw}.cam_R_m2c"),
                                      _floats(c.get("cam_t_m2c"), 3, f"{cw}.cam_t_m2c"))
        vis = c.get("visible_fraction")
        if vis is not None and not isinstance(vis, (int, float)):
            raise DatasetError(f"{cw}.visible_fraction: expected a number or null")
        carriers.append(RecordedCarrier(c["carrier_type"], c["obj_id"], m2c, None if vis is None else float(vis)))
    request = None
    r = d.get("request")
    if r is not None:
        try:
            e = r["expected"]
            expected = Pose(float(e["depth_mm"]), float(e["offset_mm"]), float(e["yaw_deg"]))
            target = r.get("target")
            request = FrameRequest(str(r["carrier_type"]), expected, target)
        except (KeyError, TypeError, ValueError, AttributeError) as exc:
            raise DatasetError(f"{where}.request: needs carrier_type, expected {{depth_mm, offset_mm, yaw_deg}}, "
                               f"target") from exc
        if target is not None and not (isinstance(target, int) and 0 <= target < len(carriers)):
            raise DatasetError(f"{where}.request.target: {target!r} is not an index into the {len(carriers)} carriers")
    lm_d = d.get("landmarks_px")
    lm = None
    if lm_d is not None:
        flat = [v for row in lm_d for v in row] if isinstance(lm_d, list) and all(isinstance(x, list) for x in lm_d) else None
        lm = np.array(_floats(flat, 8, f"{where}.landmarks_px")).reshape(4, 2)
    return FrameGroundTruth(n, ts, v2c, tuple(carriers), request, lm)


def read_recording_ground_truth(path: Path | str) -> RecordingGroundTruth:
    """Read ``<name>.gt.jsonl`` (pass the ``.db3`` or the ``.gt.jsonl`` itself).

    Every problem is a DatasetError naming the file and line.
    """
    p = Path(path)
    gt = p if p.name.endswith(".gt.jsonl") else ground_truth_path(p)
    try:
        lines = gt.read_text(encoding="utf-8").splitlines()
    except FileNotFoundError as exc:
        raise DatasetError(f"{gt}: ground truth file missing") from exc
    except (OSError, UnicodeDecodeError) as exc:
        raise DatasetError(f"{gt}: unreadable: {exc}") from exc
    if not lines:
        raise DatasetError(f"{gt}: empty (needs a header line)")
    docs = []
    for i, line in enumerate(lines, start=1):
        if not line.strip():
            continue
        try:
            docs.append((i, json.loads(line)))
        except json.JSONDecodeError as exc:
            raise DatasetError(f"{gt}:{i}: not valid JSON: {exc.msg} (column {exc.colno})") from exc
    line_no, head = docs[0]
    if not isinstance(head, dict) or head.get("format") != GT_FORMAT:
        raise DatasetError(f"{gt}:{line_no}: first line must be the header with format {GT_FORMAT!r}")
    if head.get("version") != GT_VERSION:
        raise DatasetError(f"{gt}:{line_no}: version {head.get('version')!r} not supported (this reader: {GT_VERSION})")
    try:
        intr = CameraIntrinsics.from_cam_K(_floats(head.get("cam_K"), 9, f"{gt}:{line_no}.cam_K"),
                                           int(head["width"]), int(head["height"]))
        fps, scale = int(head["fps"]), float(head["depth_scale_mm"])
    except (KeyError, TypeError, ValueError) as exc:
        raise DatasetError(f"{gt}:{line_no}: header needs fps, width, height, cam_K, depth_scale_mm") from exc
    frames: dict[int, FrameGroundTruth] = {}
    for i, d in docs[1:]:
        f = _parse_frame(d, f"{gt}:{i}")
        if f.frame_number in frames:
            raise DatasetError(f"{gt}:{i}: frame_number {f.frame_number} repeated")
        frames[f.frame_number] = f
    return RecordingGroundTruth(gt, fps, intr, scale, frames)


# --------------------------------------------------------------------------- writer


def _rs_intrinsics(rs: Any, intr: CameraIntrinsics) -> Any:
    ri = rs.intrinsics()
    ri.width, ri.height = intr.width, intr.height
    ri.fx, ri.fy, ri.ppx, ri.ppy = intr.fx, intr.fy, intr.cx, intr.cy
    ri.model = rs.distortion.none
    ri.coeffs = [0.0] * 5
    return ri


def _drop(frame: Any) -> None:
    del frame


def _accel_reading(sample: Any) -> np.ndarray:
    """What the accelerometer reads for a sample: the specific force (up), i.e. minus its gravity
    (the frame's own, else the one of its mounting on level floor)."""
    g = sample.frame.gravity_mps2
    return -np.asarray(gravity_in_camera(sample.vehicle_from_camera) if g is None else g, dtype=float)


class _SoftwareRecorder:
    """A software_device with one sensor streaming depth, colour and (optionally) accel, recorded by rs.recorder."""

    def __init__(self, rs: Any, path: Path, first: RGBDFrame, fps: int, imu_hz: int | None) -> None:
        self.rs, self.first, self.imu_hz = rs, first, imu_hz
        self.accel_samples = 0
        intr = first.intrinsics
        self.device = rs.software_device()
        # One sensor with both streams: the player starts them together. With two sensors the
        # pipeline starts one after the other and the player drops the other's first frames
        # (measured: the first 1..8 of 12 frames lost in ~3 % of playbacks on a loaded machine).
        self.depth_sensor = self.color_sensor = self.device.add_sensor("RGB-D")
        # librealsense depth units are metres per unit; ours are millimetres.
        self.depth_sensor.add_read_only_option(rs.option.depth_units, first.depth_scale_mm / 1000.0)
        self.depth_profile = self._stream(self.depth_sensor, rs.stream.depth, rs.format.z16, 2, 0, intr, fps)
        self.color_profile = self._stream(self.color_sensor, rs.stream.color, rs.format.rgb8, 3, 1, intr, fps)
        identity = rs.extrinsics()
        identity.rotation = [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]
        identity.translation = [0.0, 0.0, 0.0]
        self.depth_profile.register_extrinsics_to(self.color_profile, identity)
        profiles = [self.depth_profile, self.color_profile]
        # The accel stream sits on the same sensor too, for the same reason (the player starts it with
        # the others). Its extrinsics are not stored by the writer; playback uses depth -> colour.
        self.accel_profile = None if imu_hz is None else self._accel_stream(imu_hz)
        if self.accel_profile is not None:
            profiles.append(self.accel_profile)
        self.recorder = rs.recorder(str(path), self.device)
        self.depth_sensor.open(profiles)
        # The recorder taps frames on their way to the callback; a no-op callback keeps no
        # frame alive past the device (a queued frame outliving it aborts the process).
        self.depth_sensor.start(_drop)

    def _stream(self, sensor: Any, kind: Any, fmt: Any, bpp: int, uid: int, intr: CameraIntrinsics, fps: int) -> Any:
        vs = self.rs.video_stream()
        vs.type, vs.index, vs.uid = kind, 0, uid
        vs.width, vs.height, vs.fps, vs.bpp, vs.fmt = intr.width, intr.height, fps, bpp, fmt
        vs.intrinsics = _rs_intrinsics(self.rs, intr)
        return sensor.add_video_stream(vs).as_video_stream_profile()

    def _accel_stream(self, hz: int) -> Any:
        rs = self.rs
        ms = rs.motion_stream()
        ms.type, ms.index, ms.uid, ms.fps, ms.fmt = rs.stream.accel, 0, 2, hz, rs.format.motion_xyz32f
        calibration = rs.motion_device_intrinsic()  # an ideal accelerometer: unit scale, no bias
        calibration.data = [[1.0, 0.0, 0.0, 0.0], [0.0, 1.0, 0.0, 0.0], [0.0, 0.0, 1.0, 0.0]]
        calibration.noise_variances = calibration.bias_variances = [0.0, 0.0, 0.0]
        ms.intrinsics = calibration
        return self.depth_sensor.add_motion_stream(ms).as_motion_stream_profile()

    def push_accel_until(self, timestamp_ms: float, reading_mps2: np.ndarray) -> None:
        """The accel samples due up to ``timestamp_ms`` (at ``imu_hz``), each reading ``reading_mps2``."""
        if self.accel_profile is None:
            return
        while self.accel_samples * 1000.0 / self.imu_hz <= timestamp_ms:
            v = self.rs.vector()
            v.x, v.y, v.z = (float(c) for c in reading_mps2)
            f = self.rs.software_motion_frame()
            f.data = v
            f.timestamp = self.accel_samples * 1000.0 / self.imu_hz
            f.domain = self.rs.timestamp_domain.hardware_clock
            f.frame_number = self.accel_samples
            f.profile = self.accel_profile
            self.depth_sensor.on_motion_frame(f)
            self.accel_samples += 1

    def push(self, frame: RGBDFrame, frame_number: int, timestamp_ms: float) -> None:
        w = frame.intrinsics.width
        for sensor, profile, pixels, bpp in ((self.depth_sensor, self.depth_profile, frame.depth, 2),
                                             (self.color_sensor, self.color_profile, frame.color, 3)):
            # A fresh software_video_frame per call: pyrealsense2 copies the pixels and owns them.
            f = self.rs.software_video_frame()
            f.pixels = np.ascontiguousarray(pixels)
            f.bpp, f.stride = bpp, w * bpp
            f.timestamp = timestamp_ms
            f.domain = self.rs.timestamp_domain.hardware_clock
            f.frame_number = frame_number
            f.profile = profile
            sensor.on_video_frame(f)

    def close(self) -> None:
        self.depth_sensor.stop()
        self.depth_sensor.close()
        self.recorder.pause()
        # The bag is finished only when the recorder and the device it wraps are released.
        del self.recorder, self.depth_sensor, self.color_sensor, self.depth_profile, self.color_profile
        del self.accel_profile, self.device


def _same_camera(a: RGBDFrame, b: RGBDFrame) -> bool:
    return a.intrinsics == b.intrinsics and a.depth_scale_mm == b.depth_scale_mm


def _check_writer_arguments(path: Path | str, fps: Any, imu_hz: Any) -> Path:
    p = check_db3_path(path)
    if not (isinstance(fps, int) and 1 <= fps <= 300):
        raise OperationError(f"fps must be an integer 1..300, got {fps!r}")
    if imu_hz is not None and not (isinstance(imu_hz, int) and 1 <= imu_hz <= 1000):
        raise OperationError(f"imu_hz must be an integer 1..1000 or None, got {imu_hz!r}")
    return p


def _gt_header_json(path: Path, fps: int, frame: RGBDFrame) -> str:
    intr = frame.intrinsics
    return json.dumps({"format": GT_FORMAT, "version": GT_VERSION, "recording": path.name, "fps": fps,
                       "width": intr.width, "height": intr.height, "cam_K": intr.cam_K(),
                       "depth_scale_mm": frame.depth_scale_mm})


def write_approach_recording(path: Path | str, samples: Iterable[Any], fps: int = 15,
                             imu_hz: int | None = IMU_HZ) -> int:
    """Write samples (duck-typed: .frame, .vehicle_from_camera, .carriers, .request) as a ``.db3``
    recording plus ``<name>.gt.jsonl``. Returns the number of frames written.

    Frame k gets frame number k (from 0) and timestamp k * 1000 / fps ms in both
    streams; before it, the accel samples due by then (``imu_hz`` a second; None: no
    accel stream), each reading the frame's specific force. Existing files of the same
    name are replaced; on failure no partial files are left. Blocking: run it off the event loop.
    """
    import pyrealsense2 as rs

    path = _check_writer_arguments(path, fps, imu_hz)
    gt_path = ground_truth_path(path)
    tmp_gt = gt_path.with_name(gt_path.name + ".tmp")
    path.parent.mkdir(parents=True, exist_ok=True)
    for p in (path, gt_path):
        p.unlink(missing_ok=True)
    writer: _SoftwareRecorder | None = None
    count = 0
    try:
        with tmp_gt.open("w", encoding="utf-8") as out:
            for k, sample in enumerate(samples):
                frame: RGBDFrame = sample.frame
                ts_ms = k * 1000.0 / fps
                if writer is None:
                    out.write(_gt_header_json(path, fps, frame) + "\n")
                    try:
                        writer = _SoftwareRecorder(rs, path, frame, fps, imu_hz)
                    except RuntimeError as exc:
                        raise OperationError(f"{path}: librealsense could not start the recorder: {exc}") from exc
                elif not _same_camera(writer.first, frame):
                    raise OperationError(f"{path}: sample {k} has intrinsics {frame.intrinsics} / depth scale "
                                         f"{frame.depth_scale_mm} mm, but a recording holds one camera: "
                                         f"{writer.first.intrinsics} / {writer.first.depth_scale_mm} mm")
                try:
                    writer.push_accel_until(ts_ms, _accel_reading(sample))
                    writer.push(frame, k, ts_ms)
                except RuntimeError as exc:
                    raise OperationError(f"{path}: librealsense rejected frame {k}: {exc}") from exc
                out.write(json.dumps(_frame_gt_json(k, ts_ms, sample)) + "\n")
                count += 1
        if writer is None:
            raise OperationError(f"{path}: no samples to record")
        writer.close()
        writer = None
        if not path.is_file():
            raise OperationError(f"{path}: librealsense wrote no file")
        tmp_gt.replace(gt_path)
    except BaseException:
        if writer is not None:
            try:
                writer.close()
            except RuntimeError:
                pass  # already failing; the partial files are removed below
        for p in (path, tmp_gt):
            p.unlink(missing_ok=True)
        raise
    return count


# --------------------------------------------------------------------------- request log


class RequestLog:
    """``<name>.requests.jsonl`` beside a live recording: each PLC request seen while it ran.

    The service calls ``log(request, time.monotonic())`` from any thread or the
    event loop; each line holds the monotonic time and the offset into the
    recording, so a replay can re-issue the requests at the same moments.
    """

    def __init__(self, recording: Path | str, started_monotonic_s: float | None = None) -> None:
        self.path = requests_path(recording)
        self.started_monotonic_s = time.monotonic() if started_monotonic_s is None else started_monotonic_s
        self._lock = threading.Lock()
        self.count = 0
        try:
            self._out = self.path.open("w", encoding="utf-8")
            self._out.write(json.dumps({"format": REQUESTS_FORMAT, "version": 1, "recording": Path(recording).name,
                                        "started_monotonic_s": self.started_monotonic_s,
                                        "started_unix_s": time.time()}) + "\n")
            self._out.flush()
        except OSError as exc:
            raise OperationError(f"{self.path}: cannot write the request log: {exc}") from exc

    def log(self, request: DetectionRequest, monotonic_time: float) -> None:
        line = json.dumps({
            "monotonic_s": monotonic_time, "offset_s": monotonic_time - self.started_monotonic_s,
            "request_id": request.request_id, "carrier_type": request.carrier_type,
            "continuous": request.continuous,
            "expected": {"depth_mm": request.expected.depth_mm, "offset_mm": request.expected.offset_mm,
                         "yaw_deg": request.expected.yaw_deg},
        })
        with self._lock:
            if self._out.closed:
                raise OperationError(f"{self.path}: request log already closed")
            self._out.write(line + "\n")
            self._out.flush()  # a crash mid-recording keeps what was seen
            self.count += 1

    def close(self) -> None:
        with self._lock:
            self._out.close()

    def __enter__(self) -> RequestLog:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def read_request_log(recording: Path | str) -> list[dict[str, Any]]:
    """The request lines of ``<name>.requests.jsonl`` (header dropped); DatasetError names a bad line."""
    p = Path(recording)
    path = p if p.name.endswith(".requests.jsonl") else requests_path(p)
    try:
        lines = path.read_text(encoding="utf-8").splitlines()
    except OSError as exc:
        raise DatasetError(f"{path}: cannot read: {exc}") from exc
    out = []
    for i, line in enumerate(lines, start=1):
        try:
            d = json.loads(line)
        except json.JSONDecodeError as exc:
            raise DatasetError(f"{path}:{i}: not valid JSON: {exc.msg}") from exc
        if i == 1:
            if not isinstance(d, dict) or d.get("format") != REQUESTS_FORMAT:
                raise DatasetError(f"{path}:1: first line must be the header with format {REQUESTS_FORMAT!r}")
            continue
        out.append(d)
    return out
