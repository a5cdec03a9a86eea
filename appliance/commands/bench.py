"""``carrier-appliance bench``: request-to-result latency of the whole appliance, and continuous-mode stability.

The real service runs in-process (appliance/loopback.py): the configured
landmark model (default: the shipped one), Modbus TCP with the PLC on a
loopback port, and the ``realsense-playback`` camera playing a recording
through librealsense (by default a synthetic approach recorded once into the
cache folder). The PLC's end writes requests and sees the answers; the bench
times, per single-shot request, on one monotonic clock:

  t0 PLC writes the request -> appliance sees it (arrived) -> frame captured
  after it (frame) -> result written -> PLC sees DONE (done)

and reports ``request -> result = (done - t0) - (frame - arrived)``: everything
but the wait for the next camera frame, which depends only on the frame rate.

``--continuous`` holds one continuous request instead and prints results per
second, latency percentiles, resident memory and open file descriptors (of the
appliance and of its camera process) per interval; single-shot runs sample them
too. ``--camera-in-process`` plays the recording in the appliance's own process
instead of the camera process the service uses, to measure what that costs.
"""

from __future__ import annotations

import argparse
import asyncio
import math
import os
import random
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from appliance.commands._args import positive_int, positive_number
from appliance.config import AppConfig, CameraSettings, load_config
from appliance.domain import DetectionRequest, DetectionResult, Pose, ResultCode, RGBDFrame
from appliance.errors import ConfigError
from appliance.plc.link import ControlBits, RequestBlock, StatusBits

TARGET_P50_MS = 15.0
TARGET_P99_MS = 30.0
BENCH_FPS = 30
SAMPLE_EVERY_REQUESTS = 100  # single-shot: RSS and descriptors sampled this often
# Continuous mode keeps up when at least this share of the camera's frames is answered (a skipped frame
# now and then is the pipeline thread finishing just after the next frame arrived).
KEEP_UP_SHARE = 0.95


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--config", type=Path, default=None, metavar="FILE",
                   help="configuration (default: built-in defaults); camera and PLC are replaced as described")
    p.add_argument("--recording", type=Path, default=None, metavar="FILE.db3",
                   help="recording to play (default: a synthetic approach recorded once into the cache folder)")
    p.add_argument("--carrier-type", default="euro_pallet", help="carrier type of the default recording")
    p.add_argument("--requests", type=positive_int, default=300, help="single-shot requests (default 300)")
    p.add_argument("--continuous", action="store_true", help="hold one continuous request instead")
    p.add_argument("--duration-s", type=positive_number, default=60.0, help="continuous: how long (default 60 s)")
    p.add_argument("--report-every-s", type=positive_number, default=None,
                   help="continuous: print a line this often (default: a tenth of the duration)")
    p.add_argument("--poll-ms", type=positive_number, default=None,
                   help="Modbus client role: request poll period (default: the configuration's)")
    p.add_argument("--camera-in-process", action="store_true",
                   help="play the recording in this process, not in a camera process as the service does "
                        "(to measure what the camera process costs)")


def _cache_dir() -> Path:
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "carrier-appliance" / "bench"


def default_recording(carrier_type: str, frames: int = 150) -> Path:
    """A synthetic approach creeping from 2100 to 1900 mm at 30 fps, recorded once (about 15 s of rendering).
    5 s long: playback pauses briefly each time it loops, so a short one would lower the frame rate."""
    from appliance.recording import write_approach_recording
    from appliance.synth.generator import approach_sequence

    path = _cache_dir() / f"approach-{carrier_type}-{frames}f-v1.db3"
    if path.exists() and path.with_name(path.stem + ".gt.jsonl").exists():
        return path
    print(f"recording a synthetic approach to {path} (once) ...", flush=True)
    samples = approach_sequence(np.random.default_rng(7), carrier_type, frames, float(BENCH_FPS),
                                start_depth_mm=2100.0, end_depth_mm=1900.0)
    write_approach_recording(path, samples, fps=BENCH_FPS)
    return path


def _bench_config(args: argparse.Namespace) -> AppConfig:
    config = load_config(args.config)
    recording = args.recording or default_recording(args.carrier_type)
    if not recording.exists():
        raise ConfigError(f"{recording}: recording not found")
    camera = CameraSettings.model_validate({"plugin": "realsense-playback",
                                            "options": {"path": recording, "loop": True, "real_time": True},
                                            "mounting": config.camera.mounting.model_dump()})
    config = config.model_copy(update={"camera": camera})
    if args.config is None and args.recording is None:  # the default recording is rendered
        from appliance.loopback import as_calibrated_for_rendered_depth

        config = as_calibrated_for_rendered_depth(config)
    if args.poll_ms is not None:
        opts = config.plc.options.model_copy(update={"poll_period_ms": args.poll_ms})
        config = config.model_copy(update={"plc": config.plc.model_copy(update={"options": opts})})
    return config


@dataclass
class Observed:
    arrived: dict[int, float] = field(default_factory=dict)
    frame_ts: dict[int, float] = field(default_factory=dict)
    first: dict[int, DetectionResult] = field(default_factory=dict)
    # (t, processing_ms, code, CPU ms of the tracker, CPU ms of the pipeline thread): NaN when not tracked
    stream: list[tuple[float, float, int, float, float]] = field(default_factory=list)

    def __call__(self, request: DetectionRequest, result: DetectionResult, frame: RGBDFrame | None,
                 arrived: float) -> None:
        rid = request.request_id
        if rid not in self.first:
            self.first[rid] = result
            self.arrived[rid] = arrived
            if frame is not None:
                self.frame_ts[rid] = frame.timestamp_s
        self.stream.append((time.monotonic(), result.processing_ms, int(result.code),
                            result.stage_ms.get("tracking_cpu", math.nan), result.stage_ms.get("thread_cpu", math.nan)))


def _cpu_ticks() -> tuple[int, int]:
    """(all, steal) CPU ticks of the machine since boot (/proc/stat): a virtual machine whose host
    gives its CPU to others shows it as steal, which slows the appliance without any load of its own."""
    try:
        with open("/proc/stat") as f:
            fields = [int(x) for x in f.readline().split()[1:]]
    except (OSError, ValueError):
        return 0, 0
    return sum(fields[:8]), (fields[7] if len(fields) > 7 else 0)


def _steal_pct(before: tuple[int, int], after: tuple[int, int]) -> float:
    total = after[0] - before[0]
    return 100.0 * (after[1] - before[1]) / total if total > 0 else math.nan


def _rss_mb(pid: int | str = "self") -> float:
    try:
        with open(f"/proc/{pid}/statm") as f:
            return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 2**20
    except (OSError, ValueError):  # the camera process is between restarts
        return math.nan


def _fds(pid: int | str = "self") -> int:
    try:
        return len(os.listdir(f"/proc/{pid}/fd"))
    except OSError:
        return -1


def _cpu_s(pid: int | str = "self") -> float:
    """User + system CPU seconds of a process so far (/proc/PID/stat)."""
    try:
        with open(f"/proc/{pid}/stat") as f:
            fields = f.read().rsplit(")", 1)[1].split()
        return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")
    except (OSError, ValueError, IndexError):
        return math.nan


@dataclass
class Sample:
    """Memory and descriptors of the appliance and of its camera process at one moment."""

    t_s: float
    rss_mb: float
    fds: int
    camera_rss_mb: float
    camera_fds: int

    @staticmethod
    def take(service, t0: float) -> Sample:
        pid = service.camera.pid
        return Sample(time.monotonic() - t0, _rss_mb(), _fds(), _rss_mb(pid) if pid else math.nan,
                      _fds(pid) if pid else -1)


def _flatness(samples: list[Sample], after_s: float = 60.0) -> str:
    """How RSS and descriptors moved after the first ``after_s`` (the warm-up): first -> last, max spread."""
    later = [s for s in samples if s.t_s >= after_s] or samples[-1:]
    if not later:
        return "no samples"
    parts = []
    for name, get in (("RSS", lambda s: s.rss_mb), ("camera process RSS", lambda s: s.camera_rss_mb),
                      ("fds", lambda s: s.fds), ("camera process fds", lambda s: s.camera_fds)):
        values = [get(s) for s in later if math.isfinite(get(s)) and get(s) >= 0]
        if not values:
            continue
        spread = 100.0 * (max(values) - min(values)) / max(min(values), 1e-9)
        unit = " MB" if "RSS" in name else ""
        parts.append(f"{name} {values[0]:.1f} -> {values[-1]:.1f}{unit} (spread {spread:.1f} %)"
                     if unit else f"{name} {values[0]:.0f} -> {values[-1]:.0f} (spread {spread:.1f} %)")
    return f"after {later[0].t_s:.0f} s: " + "; ".join(parts)


def _pct(values: list[float]) -> str:
    if not values:
        return "   -      -      -      -"
    a = np.asarray(values)
    return " ".join(f"{v:6.1f}" for v in (*np.percentile(a, (50, 90, 99)), a.max()))


def _expected(service, camera, *, true_pose: bool = False) -> tuple[int, Pose]:
    """The request of the frame on screen (the recording's ground truth: a rough, perturbed expected pose),
    or with ``true_pose`` the carrier's true pose in that frame."""
    frame = service.hub.latest
    gt = camera.ground_truth_for(frame.frame_number) if frame is not None else None
    if gt is not None and gt.request is not None:
        carrier = service.catalogue.by_name(gt.request.carrier_type)
        pose = gt.true_pose() if true_pose else gt.request.expected
        if carrier is not None and pose is not None:
            return carrier.code, pose
    return next(iter(service.catalogue)).code, Pose(2000.0, 0.0, 0.0)


async def _wait(side, predicate, timeout_s: float):
    deadline = time.monotonic() + timeout_s
    while True:
        block = await side.next_response(0.05)
        if predicate(block):
            return block, time.monotonic()
        if time.monotonic() > deadline:
            return None, time.monotonic()


async def _single(args, service, side, obs: Observed) -> int:
    ticks0 = _cpu_ticks()
    rows = []
    heartbeat = 0
    started = time.monotonic()
    cpu0 = (_cpu_s(), _cpu_s(service.camera.pid or "self"))
    samples = [Sample.take(service, started)]
    for i in range(args.requests):
        if i and i % SAMPLE_EVERY_REQUESTS == 0:
            samples.append(Sample.take(service, started))
        rid = i % 65535 + 1
        code, expected = _expected(service, service.camera)
        heartbeat = (heartbeat + 1) & 0xFFFF
        block = RequestBlock(ControlBits.REQUEST, rid, code, expected.depth_mm, expected.offset_mm,
                             expected.yaw_deg, heartbeat)
        t0 = time.monotonic()
        await side.write_request(block)
        answer, t_done = await _wait(side, lambda b: b.status & StatusBits.DONE and b.response_id == rid, 5.0)
        await side.write_request(RequestBlock(0, rid, code, expected.depth_mm, expected.offset_mm,
                                              expected.yaw_deg, heartbeat))
        await _wait(side, lambda b: not b.status & StatusBits.DONE, 5.0)
        if answer is None or rid not in obs.frame_ts:
            rows.append(None)
            continue
        # taken out, not looked up: the bench shares the appliance's process, and keeping every result
        # of a long run (landmarks, uncertainty, ...) would show as the appliance's memory growing
        arrived, frame_ts, first = obs.arrived.pop(rid), obs.frame_ts.pop(rid), obs.first.pop(rid)
        rows.append({"total": (t_done - t0) * 1000, "poll": (arrived - t0) * 1000,
                     "frame_wait": (frame_ts - arrived) * 1000, "capture_to_seen": (t_done - frame_ts) * 1000,
                     "code": answer.result_code, "stages": first.stage_ms,
                     "processed": first.processing_ms})
        await asyncio.sleep(random.uniform(0.0, 1.0 / BENCH_FPS))  # decorrelate from the frame phase
    ok = [r for r in rows if r is not None]
    if not ok:
        print("no request was answered with a frame")
        return 1
    r2r = [r["total"] - r["frame_wait"] for r in ok]
    print(f"\nsingle-shot: {len(ok)} of {len(rows)} requests answered from a frame")
    print(f"{'':34}{'p50':>6} {'p90':>6} {'p99':>6} {'max':>6}  (ms)")
    print(f"  {'request -> result (target)':32}{_pct(r2r)}   = PLC sees DONE - t0 - frame wait")
    print(f"  {'PLC writes -> appliance sees':32}{_pct([r['poll'] for r in ok])}")
    print(f"  {'frame wait (not counted)':32}{_pct([r['frame_wait'] for r in ok])}")
    print(f"  {'frame captured -> PLC sees DONE':32}{_pct([r['capture_to_seen'] for r in ok])}")
    print(f"  {'PLC writes -> PLC sees DONE':32}{_pct([r['total'] for r in ok])}   (all included)")
    print(f"  {'frame captured -> pipeline start':32}"
          f"{_pct([r['processed'] - r['stages'].get('total', 0.0) for r in ok])}")
    print(f"  {'pipeline end -> PLC sees DONE':32}{_pct([r['capture_to_seen'] - r['processed'] for r in ok])}")
    for stage in ("landmarks", "pose", "validity", "total"):
        vals = [r["stages"][stage] for r in ok if stage in r["stages"]]
        if vals:
            print(f"  {'pipeline ' + stage:32}{_pct(vals)}")
    located = [r["stages"]["locate"] for r in ok if "locate" in r["stages"]]
    if located:
        print(f"  {'locating on the frame on hand':32}{_pct(located)}   during the frame wait, "
              f"{len(located)} of {len(ok)} requests (not counted)")
    codes: dict[str, int] = {}
    for r in ok:
        name = ResultCode(r["code"]).name
        codes[name] = codes.get(name, 0) + 1
    print("  result codes: " + ", ".join(f"{n} {c}" for c, n in sorted(codes.items())))
    print(f"  CPU steal during the run: {_steal_pct(ticks0, _cpu_ticks()):.1f} % "
          f"(time the virtual machine's host gave to others)")
    samples.append(Sample.take(service, started))
    _print_resources(service, samples, cpu0, time.monotonic() - started)
    p50, p99 = np.percentile(r2r, (50, 99))
    print(f"target p50 <= {TARGET_P50_MS:g} ms: {p50:.1f} ms ({'met' if p50 <= TARGET_P50_MS else 'NOT met'}); "
          f"p99 <= {TARGET_P99_MS:g} ms: {p99:.1f} ms ({'met' if p99 <= TARGET_P99_MS else 'NOT met'})")
    return 0


def _print_resources(service, samples: list[Sample], cpu0: tuple[float, float], wall_s: float) -> None:
    pid = service.camera.pid
    own = _cpu_s() - cpu0[0]
    line = f"  CPU: appliance {100.0 * own / wall_s:.1f} %"
    if pid:
        line += f", camera process {100.0 * (_cpu_s(pid) - cpu0[1]) / wall_s:.1f} % (of one core, over {wall_s:.0f} s)"
    print(line)
    first, last = samples[0], samples[-1]
    print(f"  RSS {first.rss_mb:.1f} -> {last.rss_mb:.1f} MB, fds {first.fds} -> {last.fds}"
          + (f"; camera process RSS {first.camera_rss_mb:.1f} -> {last.camera_rss_mb:.1f} MB, "
             f"fds {first.camera_fds} -> {last.camera_fds}" if pid else "")
          + f"; {len(samples)} samples, {_flatness(samples)}")


async def _continuous(args, service, side, obs: Observed) -> int:
    every = args.report_every_s or max(args.duration_s / 10.0, 1.0)
    # The vehicle creeps 200 mm and the recording loops: ask for where the carrier is at the start,
    # so the results stay within the envelope (the pipeline does the same work for refused ones).
    code, expected = _expected(service, service.camera, true_pose=True)
    rid = 1
    hb = 0

    def block(control: int) -> RequestBlock:
        return RequestBlock(control, rid, code, expected.depth_mm, expected.offset_mm, expected.yaw_deg, hb)

    await side.write_request(block(ControlBits.REQUEST | ControlBits.CONTINUOUS))
    first, _ = await _wait(side, lambda b: b.status & StatusBits.DONE and b.response_id == rid, 5.0)
    if first is None:
        print("the continuous request was not answered")
        return 1
    obs.stream.clear()
    print(f"\ncontinuous: one request held {args.duration_s:g} s, camera {BENCH_FPS} fps; a line every {every:g} s")
    print(f"{'t_s':>7} {'results/s':>9} {'frames/s':>8} {'skipped':>7} {'cpu_ms':>6} {'p50_ms':>7} {'p99_ms':>7} "
          f"{'max_ms':>7} {'rss_MB':>7} {'fds':>4} {'cam_MB':>7} {'cam_fd':>6} {'steal_%':>7}  codes")
    print("  (skipped: camera frames not answered; cpu_ms: the appliance's CPU time per result, all its threads; "
          "p50/p99/max: frame captured -> result)")
    ticks_prev = ticks0 = _cpu_ticks()
    t_start = time.monotonic()
    cpu0 = (_cpu_s(), _cpu_s(service.camera.pid or "self"))
    samples: list[Sample] = []
    frames0 = service.hub.frames
    windows = []
    next_report = t_start + every
    seen = 0
    frames_prev, t_prev = frames0, t_start
    cpu_prev = cpu0[0]
    tracking_cpu: list[float] = []
    thread_cpu: list[float] = []
    while True:
        now = time.monotonic()
        if now >= t_start + args.duration_s:
            break
        hb = (hb + 1) & 0xFFFF
        await side.write_request(block(ControlBits.REQUEST | ControlBits.CONTINUOUS))  # the PLC heartbeat
        await asyncio.sleep(min(0.25, max(0.0, next_report - time.monotonic())))
        if time.monotonic() >= next_report:
            t = time.monotonic()
            chunk = obs.stream[:]
            del obs.stream[:len(chunk)]  # keep the bench's own memory flat over long runs
            seen += len(chunk)
            proc = [p for _, p, _, _, _ in chunk if p > 0]
            codes: dict[str, int] = {}
            for _, _, c, tr, th in chunk:
                codes[ResultCode(c).name] = codes.get(ResultCode(c).name, 0) + 1
                if math.isfinite(tr):
                    tracking_cpu.append(tr)
                if math.isfinite(th):
                    thread_cpu.append(th)
            rate = len(chunk) / (t - t_prev)
            frames_now = service.hub.frames - frames_prev
            fps = frames_now / (t - t_prev)
            cpu_now = _cpu_s()
            cpu_ms = 1000.0 * (cpu_now - cpu_prev) / len(chunk) if chunk else math.nan
            cpu_prev = cpu_now
            sample = Sample.take(service, t_start)
            samples.append(sample)
            rss = sample.rss_mb
            ticks = _cpu_ticks()
            steal, ticks_prev = _steal_pct(ticks_prev, ticks), ticks
            p = np.percentile(proc, (50, 99)) if proc else (math.nan, math.nan)
            windows.append((rate, fps, p[0], p[1], rss))
            print(f"{t - t_start:7.0f} {rate:9.1f} {fps:8.1f} {max(frames_now - len(chunk), 0):7d} {cpu_ms:6.1f} "
                  f"{p[0]:7.1f} {p[1]:7.1f} "
                  f"{max(proc) if proc else math.nan:7.1f} {rss:7.1f} {sample.fds:4d} {sample.camera_rss_mb:7.1f} "
                  f"{sample.camera_fds:6d} {steal:7.1f}  "
                  + ", ".join(f"{n} {c}" for c, n in sorted(codes.items())), flush=True)
            frames_prev, t_prev = service.hub.frames, t
            next_report += every
    await side.write_request(block(0))
    await _wait(side, lambda b: not b.status & StatusBits.DONE, 5.0)
    if windows:
        rates = [w[0] for w in windows]
        p50s = [w[2] for w in windows if math.isfinite(w[2])]
        rss = [w[4] for w in windows]
        frames_total = service.hub.frames - frames0
        print(f"{seen} results for {frames_total} camera frames "
              f"({100.0 * seen / max(frames_total, 1):.1f} % of the frames answered)")
        print(f"results/s min {min(rates):.1f}, mean {np.mean(rates):.1f} (camera {BENCH_FPS} fps); "
              f"p50 first {p50s[0]:.1f} ms -> last {p50s[-1]:.1f} ms; "
              f"RSS first {rss[0]:.1f} MB -> last {rss[-1]:.1f} MB ({rss[-1] - rss[0]:+.1f} MB)"
              if p50s else "no latencies recorded")
        _print_resources(service, samples, cpu0, time.monotonic() - t_start)
        _print_keep_up(service, seen, frames_total, time.monotonic() - t_start, cpu0, ticks0, tracking_cpu,
                       thread_cpu)
    return 0


def _print_keep_up(service, results: int, frames: int, wall_s: float, cpu0: tuple[float, float],
                   ticks0: tuple[int, int], tracking_cpu: list[float], thread_cpu: list[float]) -> None:
    """Whether continuous mode kept up with the camera here, and the CPU figures that say whether it would on
    a machine with a core free for it (a loaded machine shows the first low without the second being high)."""
    period_ms = 1000.0 / BENCH_FPS
    share = results / max(frames, 1)
    own_ms = 1000.0 * (_cpu_s() - cpu0[0]) / max(results, 1)
    pid = service.camera.pid
    camera_ms = 1000.0 * (_cpu_s(pid) - cpu0[1]) / max(frames, 1) if pid else math.nan
    print(f"keep-up at {BENCH_FPS} fps: {results} results for {frames} camera frames ({frames / wall_s:.1f} frames/s "
          f"delivered), {max(frames - results, 0)} skipped, {100.0 * share:.1f} % answered: "
          + ("KEPT UP" if share >= KEEP_UP_SHARE else f"did NOT keep up (needs >= {100 * KEEP_UP_SHARE:.0f} %)"))
    parts = [f"appliance {own_ms:.1f} ms per result (all its threads)"]
    if math.isfinite(camera_ms):
        parts.append(f"camera process {camera_ms:.1f} ms per frame")
    for name, vals in (("pipeline thread", thread_cpu), ("tracking", tracking_cpu)):
        if vals:
            p50, p99 = np.percentile(vals, (50, 99))
            parts.append(f"{name} p50 {p50:.2f} / p99 {p99:.2f} ms")
    print(f"  CPU time: {'; '.join(parts)}; frame period {period_ms:.1f} ms")
    print(f"  machine: load average {os.getloadavg()[0]:.2f}, CPU steal {_steal_pct(ticks0, _cpu_ticks()):.1f} % "
          f"over the run; the pipeline thread's CPU per frame at or under the frame period is what keeping up "
          f"needs on a machine with a core free for it")


async def _bench(args: argparse.Namespace) -> int:
    from appliance.loopback import loopback_appliance, plc_address

    config = _bench_config(args)
    obs = Observed()
    extra = {}
    if args.camera_in_process:
        from appliance import registry

        extra["camera"] = registry.load("cameras", config.camera.plugin)(config.camera.options)
    async with loopback_appliance(config, observer=obs, **extra) as (service, side):
        opts = service.link.options  # moved to the loopback port
        sha256 = service.pipeline.model_sha256()
        print(f"carrier-appliance bench: model {config.detector.model_path}"
              f"{f' ({sha256[:12]})' if sha256 else ''}\n"
              f"  camera realsense-playback {config.camera.options.path.name} ({BENCH_FPS} fps, looping, "
              f"{'in this process' if args.camera_in_process else 'in a camera process'}), "
              f"PLC {config.plc.plugin} {opts.role} at {plc_address(service)}"
              f"{f', poll {opts.poll_period_ms:g} ms' if opts.role == 'client' else ''}\n"
              f"  machine: {os.cpu_count()} CPUs, load average {os.getloadavg()[0]:.2f} at start")
        if args.continuous:
            return await _continuous(args, service, side, obs)
        return await _single(args, service, side, obs)


def run(args: argparse.Namespace) -> int:
    from appliance.commands.run import configure_logging

    configure_logging("error", getattr(args, "verbose", 0))
    return asyncio.run(_bench(args))
