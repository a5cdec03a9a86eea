"""``carrier-appliance eval-approach RECORDING...``: approach recordings through the continuous path.

Each ``.db3`` plays through the real librealsense playback (``realsense-playback``, every frame,
in order) and each frame goes through ``appliance.tracking.path.ContinuousPath``, what the
service runs for a continuous request: the request is the recording's own (its ground truth
holds the expected pose the PLC would send from its odometry, frame by frame), under one
request id, and the detector gets the service's hint (the corners of the last valid result at
most ``HINT_MAX_AGE_S`` old). A frame's time is its recorded timestamp, so the motion model sees
the recorded frame rate whatever this machine's speed (``--real-time`` paces the playback too).

Per approach it prints the true depth of the first valid result, availability per distance band,
mean errors of the reported (fused) and the single-frame valid results, false-valid results
(valid, an element outside the carrier type's tolerance) and track resets; then the totals.

``--frames-per-request N`` replays the recordings as single-shot requests instead, each on the
next frame and fusing the N-1 after it through ``appliance.tracking.standing`` (what the service
runs for ``pipeline.frames_per_request``): availability per band, and the pipeline time per request.
"""

from __future__ import annotations

import argparse
import asyncio
import math
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from appliance.commands._args import positive_int
from appliance.config import load_config
from appliance.domain import DetectionRequest, DetectionResult, Pose
from appliance.errors import ConfigError, DatasetError, OperationError
from appliance.pose.settings import camera_depth_error_share
from appliance.pose.validity import within_envelope
from appliance.tracking.path import trace_tails

# Distance bands of the report (true depth, mm), nearest first; the targets are stated from 2.5 and 1.5 m in.
BANDS_MM = ((0.0, 1500.0), (1500.0, 2000.0), (2000.0, 2500.0), (2500.0, 3000.0), (3000.0, math.inf))
NEAR_MM = 1500.0
FRAME_TIMEOUT_S = 5.0
PLAYBACK_TRIES = 2
VEHICLE_FPS = 30  # the D455 stream on the vehicle: the wait for each extra frame of a single request
FAR_MM = 2500.0
# The averaging ceiling: the mean error of this many consecutive valid single frames, each against its own
# truth (a perfect motion model), shows how far any fusion could bring the error down at all.
CEILING_FRAMES = 5


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("recordings", type=Path, nargs="+", metavar="RECORDING.db3",
                   help="approach recordings with their .gt.jsonl (synth --recording writes them)")
    p.add_argument("--config", type=Path, default=None, metavar="FILE",
                   help="configuration (default: built-in defaults): detector, pose, validity, envelope, tracking")
    p.add_argument("--no-tracking", action="store_true", help="report single-frame results only (tracking off)")
    p.add_argument("--frames-per-request", type=positive_int, default=None, metavar="N",
                   help="replay as single-shot requests instead, each fusing N frames while they show the vehicle "
                        "standing still (pipeline.frames_per_request; default: continuous requests)")
    p.add_argument("--real-time", action="store_true", help="play at the recorded frame rate (default: every "
                                                            "frame, as fast as it is processed)")


@dataclass
class FrameRow:
    depth_mm: float
    fused: DetectionResult
    single: DetectionResult
    error: Pose | None         # reported - true, when valid
    single_error: Pose | None  # single-frame - true, when the frame alone was valid
    false_valid: bool
    single_false_valid: bool
    event: str
    fusion_ms: float
    fused_valid: bool = False  # the reported result is the fused pose
    fusion_cpu_ms: float = 0.0
    work_ms: float = 0.0       # single-shot: pipeline time of all the request's frames
    frames_used: int = 1       # single-shot: frames the request looked at
    moved: bool = False        # single-shot: a frame moved beyond noise
    in_envelope: bool = True   # the carrier lies within the envelope around the request's expected pose


@dataclass
class Approach:
    name: str
    rows: list[FrameRow] = field(default_factory=list)
    resets: int = 0
    expected_frames: int = 0  # frames of the ground truth with a target
    carrier_type: str = ""


def _within(err: Pose, tol: tuple[float, float, float]) -> bool:
    return abs(err.depth_mm) <= tol[0] and abs(err.offset_mm) <= tol[1] and abs(err.yaw_deg) <= tol[2]


async def _frames(path: Path, real_time: bool):
    """(frame, ground truth) of every frame of the recording, in order, through librealsense."""
    from plugins.cameras.realsense_playback import Options, RealSensePlaybackCamera

    camera = RealSensePlaybackCamera(Options(path=path, real_time=real_time, loop=False))
    await camera.open()
    try:
        if camera.recording_gt is None:
            raise OperationError(f"{path}: no ground truth beside it ({path.stem}.gt.jsonl)")
        while True:
            try:
                frame = await camera.frame_after(-math.inf, FRAME_TIMEOUT_S)
            except OperationError:
                if not camera.streaming:  # the recording ended
                    return
                raise
            yield frame, camera.ground_truth_for(frame.frame_number)
    finally:
        await camera.close()


class _Step:
    """One frame through the continuous path (tracking on) or the pipeline alone (off)."""

    def __init__(self, pipeline, tracker) -> None:
        from appliance.tracking.path import ContinuousPath

        self.pipeline = pipeline
        self.tracker = tracker
        self.continuous = None if tracker is None else ContinuousPath(pipeline, tracker)

    def __call__(self, frame, request, vfc, hint) -> tuple[DetectionResult, DetectionResult, str, float, bool, float]:
        if self.continuous is None:
            result = self.pipeline.process(frame, request, vfc, hint)
            return result, result, "", 0.0, False, 0.0
        fused = self.continuous.process(frame, request, vfc, hint)
        return (fused.result, fused.single, fused.event, fused.result.stage_ms.get("tracking", 0.0),
                fused.fused_valid, self.continuous.last_cpu_ms)


async def _replay(path: Path, step: _Step, catalogue, real_time: bool, request_id: int) -> Approach:
    from appliance.service import HINT_MAX_AGE_S

    from appliance.recording import read_recording_ground_truth

    out = Approach(path.stem)
    try:
        truth = read_recording_ground_truth(path)
    except DatasetError as exc:
        raise OperationError(f"{path}: no usable ground truth beside it: {exc}") from exc
    out.expected_frames = sum(f.true_pose() is not None for f in truth.frames.values())
    hint, hint_t = None, -math.inf
    resets0 = step.tracker.resets if step.tracker is not None else 0
    t_base = time.monotonic()
    async for frame, gt in _frames(path, real_time):
        if gt is None or gt.request is None:
            continue
        carrier = catalogue.by_name(gt.request.carrier_type)
        truth = gt.true_pose()
        if carrier is None or truth is None:
            continue
        out.carrier_type = carrier.name
        frame.timestamp_s = t_base + gt.timestamp_ms / 1000.0  # the recorded clock: the motion model needs it
        request = DetectionRequest(carrier.code, gt.request.expected, request_id, True)
        use_hint = hint if frame.timestamp_s - hint_t <= HINT_MAX_AGE_S else None
        reported, single, event, fusion_ms, fused_valid, fusion_cpu_ms = await asyncio.to_thread(
            step, frame, request, frame.vehicle_from_camera, use_hint)
        if reported.valid and reported.landmarks is not None:  # as Service._remember
            hint, hint_t = reported.landmarks.points, frame.timestamp_s
        tol = _tolerance(carrier, truth.depth_mm)
        err = reported.pose.minus(truth) if reported.valid else None
        serr = single.pose.minus(truth) if single.valid else None
        out.rows.append(FrameRow(truth.depth_mm, reported, single, err, serr,
                                 err is not None and not _within(err, tol),
                                 serr is not None and not _within(serr, tol), event, fusion_ms, fused_valid,
                                 fusion_cpu_ms,
                                 in_envelope=within_envelope(truth, gt.request.expected, step.pipeline.envelope)))
    out.resets = (step.tracker.resets - resets0) if step.tracker is not None else 0
    return out


async def _replay_single(path: Path, pipeline, fusion, catalogue, real_time: bool, request_id: int) -> Approach:
    """Single-shot requests, each on the next frame (and, with ``fusion``, the frames after it)."""
    out = Approach(path.stem)
    frames = _frames(path, real_time).__aiter__()
    t_base = time.monotonic()
    newest: list = [None]

    async def pull(_prev=None):
        try:
            frame, gt = await frames.__anext__()
        except StopAsyncIteration:
            return None
        frame.timestamp_s = t_base + gt.timestamp_ms / 1000.0
        newest[0] = gt
        return frame

    while (frame := await pull()) is not None:
        gt = newest[0]
        carrier = catalogue.by_name(gt.request.carrier_type) if gt.request is not None else None
        truth = gt.true_pose()
        if carrier is None or truth is None:
            continue
        request = DetectionRequest(carrier.code, gt.request.expected, request_id, False)

        async def process(f, hint):
            tr = await asyncio.to_thread(pipeline.process_traced, f, request, f.vehicle_from_camera, hint)
            return tr.result, tr.raw_pose, trace_tails(pipeline, tr)

        t0 = time.perf_counter()
        first, raw, tails = await process(frame, None)
        if fusion is None:
            reported, used, moved, fused_valid, truth_now = first, 1, False, False, truth
        else:
            answer = await fusion.answer(request, frame, first, raw, pull, process, tails)
            reported, used, moved, fused_valid = answer.result, answer.frames, answer.moved, answer.fused_valid
            truth_now = newest[0].true_pose()
        work_ms = (time.perf_counter() - t0) * 1000.0
        tol = _tolerance(carrier, truth.depth_mm)
        err = reported.pose.minus(truth_now) if reported.valid else None
        serr = first.pose.minus(truth) if first.valid else None
        out.rows.append(FrameRow(truth.depth_mm, reported, first, err, serr, err is not None and not _within(err, tol),
                                 serr is not None and not _within(serr, tol), "", 0.0, fused_valid, 0.0, work_ms,
                                 used, moved, within_envelope(truth, gt.request.expected, pipeline.envelope)))
    return out


def _print_single_summary(approaches: list[Approach], n: int) -> None:
    rows = [r for a in approaches for r in a.rows]
    print(f"\n{len(approaches)} recordings, {len(rows)} single-shot requests of up to {n} frames each")
    for lo, hi in BANDS_MM:
        b = _band_rows(rows, lo, hi)
        if b:
            label = f"{lo / 1000:.1f}-{hi / 1000:.1f} m" if math.isfinite(hi) else f">= {lo / 1000:.1f} m"
            print(f"  {label:12} {len(b):4d} requests  valid {_share(b, lambda r: r.fused.valid)} % "
                  f"(first frame alone {_share(b, lambda r: r.single.valid).strip()} %)")
    print(f"false-valid: {sum(r.false_valid for r in rows)} "
          f"(first frame alone {sum(r.single_false_valid for r in rows)}); fused {sum(r.fused_valid for r in rows)}, moved beyond noise {sum(r.moved for r in rows)}")
    work = np.array([r.work_ms for r in rows]) if rows else np.zeros(1)
    used = np.array([r.frames_used for r in rows]) if rows else np.ones(1)
    waits = (used - 1) * 1000.0 / VEHICLE_FPS
    p50, p99 = np.percentile(work, (50, 99))
    print(f"pipeline time per request on this machine: p50 {p50:.1f} ms, p99 {p99:.1f} ms (mean {used.mean():.1f} "
          f"frames); plus {waits.mean():.0f} ms of frame waits at {VEHICLE_FPS} fps")


def _tolerance(carrier, depth_mm: float) -> tuple[float, float, float]:
    t = carrier.tolerance
    return (abs(depth_mm) * (t.depth_pct or 1.0) / 100.0, abs(depth_mm) * (t.offset_pct or 1.0) / 100.0,
            t.yaw_deg or 1.0)


def _share(rows: list[FrameRow], valid) -> str:
    if not rows:
        return "    -"
    return f"{100.0 * sum(valid(r) for r in rows) / len(rows):5.1f}"


def _band_rows(rows: list[FrameRow], lo: float, hi: float) -> list[FrameRow]:
    """The frames that count for availability in the band: a carrier outside the envelope around the expected
    pose must not be VALID (OUT_OF_RANGE is the right answer), so it is left out, as ``eval`` does."""
    return [r for r in rows if lo <= r.depth_mm < hi and r.in_envelope]


def _rows_in_from(rows: list[FrameRow], depth_mm: float) -> list[FrameRow]:
    """The frames that count for availability from ``depth_mm`` in (as ``_band_rows``)."""
    return [r for r in rows if r.depth_mm <= depth_mm and r.in_envelope]


def _mean_abs(errors: list[Pose]) -> str:
    if not errors:
        return "     -      -     -"
    a = np.abs(np.array([(e.depth_mm, e.offset_mm, e.yaw_deg) for e in errors]))
    return f"{a[:, 0].mean():6.1f} {a[:, 1].mean():6.1f} {a[:, 2].mean():5.2f}"


def _first_valid(rows: list[FrameRow], single: bool = False) -> str:
    for r in rows:
        if (r.single if single else r.fused).valid:
            return f"{r.depth_mm / 1000:.2f}"
    return "none"


def _averaged_errors(approaches: list[Approach], k: int) -> list[Pose]:
    """At <= NEAR_MM, the mean single-frame error of each run of ``k`` consecutive valid frames: what averaging
    those frames with a perfect motion model would give (frame-to-frame correlated errors do not average out)."""
    out = []
    for a in approaches:
        near = [r for r in a.rows if r.depth_mm <= NEAR_MM]
        for i in range(k - 1, len(near)):
            run = [r.single_error for r in near[i - k + 1:i + 1]]
            if all(e is not None for e in run):
                out.append(Pose(*np.mean([(e.depth_mm, e.offset_mm, e.yaw_deg) for e in run], axis=0)))
    return out


def _print_approach(a: Approach) -> None:
    rows = a.rows
    bands = "  ".join(f"{_share(_band_rows(rows, lo, hi), lambda r: r.fused.valid)}"
                      f"/{_share(_band_rows(rows, lo, hi), lambda r: r.single.valid).strip():>5}"
                      for lo, hi in BANDS_MM)
    if a.expected_frames and len(rows) < a.expected_frames:
        print(f"{a.name}: played {len(rows)} of the {a.expected_frames} frames with a target in the ground truth")
    print(f"{a.name[:38]:38} {len(rows):3d}  first {_first_valid(rows):>4}/{_first_valid(rows, True):>4} m  {bands}"
          f"  fv {sum(r.false_valid for r in rows)}/{sum(r.single_false_valid for r in rows)}  resets {a.resets}")


def _summary(approaches: list[Approach]) -> None:
    rows = [r for a in approaches for r in a.rows]
    print(f"\n{len(approaches)} approaches, {len(rows)} frames; reported (fused) / single frame")
    print("availability per band (true depth):")
    for lo, hi in BANDS_MM:
        b = _band_rows(rows, lo, hi)
        label = f"{lo / 1000:.1f}-{hi / 1000:.1f} m" if math.isfinite(hi) else f">= {lo / 1000:.1f} m"
        print(f"  {label:12} {len(b):5d} frames  {_share(b, lambda r: r.fused.valid)} % / "
              f"{_share(b, lambda r: r.single.valid)} %")
    outside = sum(not r.in_envelope for r in rows)
    if outside:
        print(f"  ({outside} frames whose carrier lay outside the envelope around the expected pose are left out)")
    far = _rows_in_from(rows, FAR_MM)
    near = _rows_in_from(rows, NEAR_MM)
    print(f"  from {FAR_MM / 1000:.1f} m in: {_share(far, lambda r: r.fused.valid)} % / "
          f"{_share(far, lambda r: r.single.valid)} %   (target >= 95 %)")
    print(f"  from {NEAR_MM / 1000:.1f} m in: {_share(near, lambda r: r.fused.valid)} % / "
          f"{_share(near, lambda r: r.single.valid)} %   (target 100 %); frames not valid there: "
          f"{sum(not r.fused.valid for r in near)}")
    for name in sorted({a.carrier_type for a in approaches if a.carrier_type}):
        mine = [r for a in approaches if a.carrier_type == name for r in a.rows]
        f, n = _rows_in_from(mine, FAR_MM), _rows_in_from(mine, NEAR_MM)
        print(f"  {name:18} from {FAR_MM / 1000:.1f} m in {_share(f, lambda r: r.fused.valid)} % / "
              f"{_share(f, lambda r: r.single.valid)} %, from {NEAR_MM / 1000:.1f} m in "
              f"{_share(n, lambda r: r.fused.valid)} % / {_share(n, lambda r: r.single.valid)} % "
              f"({sum(a.carrier_type == name for a in approaches)} approaches)")
    print(f"mean |error| at <= {NEAR_MM / 1000:.1f} m (depth mm, offset mm, yaw deg):")
    print(f"  reported, valid frames     {_mean_abs([r.error for r in near if r.error is not None])}"
          f"   ({sum(r.error is not None for r in near)} frames)")
    print(f"  single frame, valid frames {_mean_abs([r.single_error for r in near if r.single_error is not None])}"
          f"   ({sum(r.single_error is not None for r in near)} frames)")
    both = [r for r in near if r.error is not None and r.single_error is not None]
    print(f"  both valid: reported       {_mean_abs([r.error for r in both])}   ({len(both)} frames)")
    print(f"  both valid: single frame   {_mean_abs([r.single_error for r in both])}")
    ceiling = _averaged_errors(approaches, CEILING_FRAMES)
    print(f"  ceiling: mean of {CEILING_FRAMES} valid single frames in a row, each against its truth "
          f"{_mean_abs(ceiling)}   ({len(ceiling)} frames)")
    print(f"false-valid: reported {sum(r.false_valid for r in rows)}, single frame "
          f"{sum(r.single_false_valid for r in rows)} (of {sum(r.fused.valid for r in rows)} / "
          f"{sum(r.single.valid for r in rows)} valid results)")
    events = [r.event for r in rows]
    print(f"track: {sum(a.resets for a in approaches)} resets, {events.count('rejected')} frames refused by the "
          f"gate, {sum(r.fused_valid for r in rows)} fused valid results")
    for label, ms in (("wall", [r.fusion_ms for r in rows if r.fusion_ms]),
                      ("CPU", [r.fusion_cpu_ms for r in rows if r.fusion_ms])):
        if ms:
            p50, p99 = np.percentile(ms, (50, 99))
            print(f"fusion cost per frame ({label} time): p50 {p50:.3f} ms, p99 {p99:.3f} ms, max {max(ms):.3f} ms")


def run(args: argparse.Namespace) -> int:
    from appliance.catalogue import load_catalogue
    from appliance.recording import check_db3_path
    from appliance.service import build_pipeline
    from appliance.tracking.standing import StandingFusion
    from appliance.tracking.tracker import ApproachTracker

    for p in args.recordings:
        check_db3_path(p)
        if not p.is_file():
            raise ConfigError(f"{p}: recording not found")
    config = load_config(args.config)
    catalogue = load_catalogue(config.catalogue_dir)
    pipeline = build_pipeline(config, catalogue)

    async def main() -> list[Approach]:
        open_ = getattr(pipeline.detector, "open", None)
        if open_ is not None:
            await open_()
        try:
            out = []
            for i, path in enumerate(args.recordings):
                if args.frames_per_request is not None:
                    n = args.frames_per_request
                    fusion = StandingFusion(config.tracking, catalogue, config.envelope, n) if n > 1 else None
                    a = await _replay_single(path, pipeline, fusion, catalogue, args.real_time, i + 1)
                else:
                    a = None
                    for _ in range(PLAYBACK_TRIES):  # librealsense playback now and then delivers nothing
                        tracker = None if args.no_tracking else ApproachTracker(config.tracking, catalogue,
                                                                                config.envelope)
                        a = await _replay(path, _Step(pipeline, tracker), catalogue, args.real_time, i + 1)
                        if a.rows:
                            break
                _print_approach(a)
                out.append(a)
            return out
        finally:
            close = getattr(pipeline.detector, "close", None)
            if close is not None:
                await close()

    camera_sigmas = camera_depth_error_share(config.pose, config.validity)
    if camera_sigmas is not None:  # as the service warns at start
        print(f"note: pose.depth_scale_sigma {config.pose.depth_scale_sigma:g} is an uncalibrated camera's: "
              f"{camera_sigmas * 100:.1f} % of every distance, so no result can be VALID; for recordings of a "
              f"calibrated camera pass --config with the calibration's value (synth's are within "
              f"--depth-bias-pct)")
    print(f"{'approach':38} {'n':>3}  first valid m (reported/single)   valid % reported/single per band: "
          + " ".join(f"<{hi / 1000:.1f}" if math.isfinite(hi) else f">{lo / 1000:.1f}" for lo, hi in BANDS_MM)
          + " m   false-valid   resets")
    approaches = asyncio.run(main())
    if args.frames_per_request is not None:
        _print_single_summary(approaches, args.frames_per_request)
    else:
        _summary(approaches)
    return 0
