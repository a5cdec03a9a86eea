"""``carrier-appliance calibrate``: measure the camera's mounting and depth scale with a printed board.

- ``calibrate board OUT.png``: the ChArUco board image to print (and at what size);
- ``calibrate run --board-at X,Y,YAW``: frames from the configured camera, the calibration, its
  residuals and the YAML snippet for ``camera.mounting`` / ``camera.depth_scale``;
- ``calibrate synth OUT``: a dataset of a rendered board scene with a known mount and depth
  error (to try ``run`` with the dataset camera);
- ``calibrate eval``: rendered scenes with known truth, the errors achieved against the targets.

The procedure is docs/calibration.md.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import math
import sys
import time
from pathlib import Path

from appliance.calibration import BoardPlacement, BoardSpec, CalibrationLimits, CalibrationResult, calibrate
from appliance.calibration.board import DICTIONARIES
from appliance.commands._args import number_from, output_file, positive_int, positive_number
from appliance.domain import Pose, RGBDFrame
from appliance.errors import ApplianceError, ConfigError, OperationError

RESOLUTIONS = {"640x480": (640, 480), "848x480": (848, 480), "1280x720": (1280, 720)}
# issue 23's targets: |error| within these on synthetic frames with known truth
TARGETS = {"x_mm": 5.0, "y_mm": 5.0, "z_mm": 3.0, "roll_deg": 0.1, "pitch_deg": 0.1, "yaw_deg": 0.2,
           "depth_scale_pct": 0.2}


def _placement(text: str) -> Pose:
    parts = text.split(",")
    try:
        values = [float(p) for p in parts]
    except ValueError:
        values = []
    if len(values) != 3 or not all(math.isfinite(v) for v in values):
        raise argparse.ArgumentTypeError(f"{text!r} is not DEPTH_MM,OFFSET_MM,YAW_DEG (three numbers, e.g. 1400,0,0)")
    if not 300 <= values[0] <= 10000:
        raise argparse.ArgumentTypeError(f"board depth {values[0]:g} mm must lie between 300 and 10000 mm")
    return Pose(*values)


def _board_arguments(p: argparse.ArgumentParser) -> None:
    d = BoardSpec()
    g = p.add_argument_group("board (as printed)")
    g.add_argument("--columns", type=positive_int, default=d.columns, help=f"squares across (default {d.columns})")
    g.add_argument("--rows", type=positive_int, default=d.rows, help=f"squares down (default {d.rows})")
    g.add_argument("--square-mm", type=positive_number, default=d.square_mm,
                   help=f"side of a square as printed, mm (default {d.square_mm:g}); measure the print")
    g.add_argument("--marker-mm", type=positive_number, default=d.marker_mm,
                   help=f"side of a marker, mm (default {d.marker_mm:g})")
    g.add_argument("--dictionary", choices=DICTIONARIES, default=d.dictionary,
                   help=f"ArUco dictionary (default {d.dictionary})")


def _board(args: argparse.Namespace) -> BoardSpec:
    try:
        return BoardSpec(args.columns, args.rows, args.square_mm, args.marker_mm, args.dictionary)
    except ValueError as exc:
        raise ConfigError(f"board: {exc}") from None


def add_arguments(p: argparse.ArgumentParser) -> None:
    sub = p.add_subparsers(dest="calibrate_command", metavar="STEP", required=True)
    b = sub.add_parser("board", help="write the ChArUco board image to print")
    b.add_argument("out", type=Path, help="PNG file to write")
    b.add_argument("--dpi", type=positive_number, default=150.0, help="print resolution, dots per inch (default 150)")
    b.add_argument("--margin-mm", type=number_from(0.0, above=False), default=20.0,
                   help="white margin around the pattern, mm (default 20)")
    _board_arguments(b)
    r = sub.add_parser("run", help="calibrate the configured camera from the board at a measured spot")
    r.add_argument("--board-at", type=_placement, required=True, metavar="DEPTH,OFFSET,YAW",
                   help="where the board stands in the vehicle frame: x of its face below the pattern's middle, "
                        "mm; y of the middle, mm (positive: left); yaw, degrees (0: square to the vehicle)")
    r.add_argument("--board-elevation-mm", type=number_from(0.0, above=False), default=0.0,
                   help="height of the pattern's bottom edge above the floor, mm (default 0)")
    r.add_argument("--config", type=Path, default=None, metavar="FILE",
                   help="configuration whose camera to use (default: built-in defaults)")
    r.add_argument("--frames", type=whole_frames, default=30, help="frames to average (default 30)")
    r.add_argument("--gravity-tolerance-deg", type=positive_number, default=CalibrationLimits().gravity_deg,
                   help="largest angle between the floor's normal and the IMU's gravity, degrees "
                        f"(default {CalibrationLimits().gravity_deg:g})")
    r.add_argument("--snippet", type=Path, default=None, metavar="FILE",
                   help="also write the YAML snippet to FILE (only when the calibration is accepted)")
    r.add_argument("--json", action="store_true", help="print the result as JSON instead of the report")
    _board_arguments(r)
    s = sub.add_parser("synth", help="write a dataset of a rendered board scene with a known mount and depth error")
    s.add_argument("out", type=Path, help="dataset folder to write")
    s.add_argument("--seed", type=int, default=0, help="scene seed (default 0)")
    s.add_argument("--frames", type=whole_frames, default=30, help="frames of the still camera (default 30)")
    s.add_argument("--resolution", choices=sorted(RESOLUTIONS), default="848x480", help="image size (default 848x480)")
    e = sub.add_parser("eval", help="errors against known truth on rendered board scenes, over several seeds")
    e.add_argument("--seeds", type=positive_int, default=10, help="scenes, seeds 0..N-1 (default 10)")
    e.add_argument("--first-seed", type=int, default=0, help="first seed (default 0)")
    e.add_argument("--frames", type=whole_frames, default=10, help="frames per scene (default 10)")
    e.add_argument("--resolution", choices=sorted(RESOLUTIONS), default="848x480", help="image size (default 848x480)")


def whole_frames(text: str) -> int:
    value = positive_int(text)
    if value < 3:
        raise argparse.ArgumentTypeError(f"{value} frames: a calibration needs at least 3")
    return value


def run(args: argparse.Namespace) -> int:
    return {"board": _run_board, "run": _run_calibration, "synth": _run_synth, "eval": _run_eval}[
        args.calibrate_command](args)


def _run_board(args: argparse.Namespace) -> int:
    import cv2

    board = _board(args)
    out = output_file(args.out, "board")
    px_per_mm = args.dpi / 25.4
    image = board.image(px_per_mm, args.margin_mm)
    if not cv2.imwrite(str(out), image, [cv2.IMWRITE_PNG_COMPRESSION, 6]):
        raise OperationError(f"board {out}: could not be written")
    w_mm, h_mm = (s / px_per_mm for s in image.shape[1::-1])
    print(f"wrote {out}: {board.columns}x{board.rows} ChArUco board, {board.dictionary}, {image.shape[1]}x"
          f"{image.shape[0]} px at {args.dpi:g} dpi = {w_mm:.0f} x {h_mm:.0f} mm. Print it at 100 % (no 'fit to "
          f"page'), glue it flat on a rigid sheet, and measure a square: pass that as --square-mm.")
    return 0


async def _grab(config: object, frames: int) -> list[RGBDFrame]:
    from appliance import registry

    cam_cfg = config.camera  # type: ignore[attr-defined]
    t = config.timeouts  # type: ignore[attr-defined]
    camera = registry.load("cameras", cam_cfg.plugin)(cam_cfg.options)
    out: list[RGBDFrame] = []
    async with asyncio.timeout(t.camera_open_timeout_ms / 1000.0):
        await camera.open()
    try:
        after = 0.0
        while len(out) < frames:
            frame = await camera.frame_after(after, t.camera_open_timeout_ms / 1000.0 if not out
                                             else t.camera_frame_timeout_ms / 1000.0)
            out.append(frame)
            after = frame.timestamp_s
    finally:
        await camera.close()
    return out


_NO_GRAVITY = ("none from this camera (no accelerometer: a dataset, a recording without an accel stream, "
               "a camera without an IMU, or `imu: off`): not checked")


def _report(result: CalibrationResult) -> str:
    e = result.evidence
    lines = [f"frames {e.frames}, board seen in {e.board_frames} with {e.board_corners} corners "
             f"(scatter {e.board_scatter_px:.3f} px)",
             f"residuals: board corners {e.board_rms_px:.3f} px RMS; floor {e.floor_rms_at_1m_mm:.2f} mm RMS at 1 m "
             f"({e.floor_points} points, {e.floor_inlier_share * 100:.0f} % of the candidates); board depth "
             f"{e.depth_scale_rms_mm:.2f} mm RMS ({e.depth_scale_pixels} pixels)",
             "gravity: " + (_NO_GRAVITY if e.gravity_deg is None
                            else f"floor normal {e.gravity_deg:.3f} deg off the IMU's gravity"),
             f"board alone vs floor: height {e.board_floor_height_mm:+.1f} mm, pitch {e.board_floor_pitch_deg:+.3f} "
             f"deg, roll {e.board_floor_roll_deg:+.3f} deg"]
    return "\n".join(lines)


def _run_calibration(args: argparse.Namespace) -> int:
    from dataclasses import replace

    from appliance.config import load_config

    board = _board(args)
    placement = BoardPlacement(args.board_at, args.board_elevation_mm)
    snippet_path = output_file(args.snippet, "--snippet") if args.snippet is not None else None
    config = load_config(args.config)
    frames = asyncio.run(_grab(config, args.frames))
    limits = replace(CalibrationLimits(), gravity_deg=args.gravity_tolerance_deg)
    result = calibrate(frames, board, placement, limits)
    when = time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())
    snippet = result.snippet(f"carrier-appliance calibrate run, {when}, {len(frames)} frames of camera "
                             f"{config.camera.plugin}, board at {args.board_at.depth_mm:g},"
                             f"{args.board_at.offset_mm:g},{args.board_at.yaw_deg:g}")
    if args.json:
        print(json.dumps(result.as_dict(), indent=1))
    else:
        print(_report(result))
    if not result.accepted:
        print(f"carrier-appliance calibrate: {result.refusal_message()}", file=sys.stderr)
        return 1
    if not args.json:
        print("\npaste into the configuration (replacing camera.mounting and camera.depth_scale):\n")
        print(snippet, end="")
    if snippet_path is not None:
        snippet_path.write_text(snippet, encoding="utf-8")
    return 0


def _run_synth(args: argparse.Namespace) -> int:
    from appliance.commands._calibration_synth import write_calibration_dataset

    truth = write_calibration_dataset(args.out, args.seed, args.frames, RESOLUTIONS[args.resolution])
    print(f"wrote {args.frames} frames to {args.out} (split test, dataset camera: options.path, split test)")
    print("truth: " + json.dumps(truth))
    return 0


def _run_eval(args: argparse.Namespace) -> int:
    from appliance.commands._calibration_synth import evaluate_seed

    res = RESOLUTIONS[args.resolution]
    names = list(TARGETS)
    print(f"seed  {'  '.join(f'{n:>15}' for n in names)}  |e|/sigma  refused")
    worst = dict.fromkeys(names, 0.0)
    failures = 0
    for seed in range(args.first_seed, args.first_seed + args.seeds):
        try:
            errors, refusals, ratio = evaluate_seed(seed, args.frames, res)
        except ApplianceError as exc:
            print(f"{seed:4d}  not calibrated: {exc}")
            failures += 1
            continue
        for n in names:
            worst[n] = max(worst[n], abs(errors[n]))
        print(f"{seed:4d}  {'  '.join(f'{errors[n]:+15.4f}' for n in names)}  {ratio:9.1f}  "
              f"{','.join(refusals) or '-'}")
        failures += bool(refusals)
    print(f"max|e|{'  '.join(f'{worst[n]:15.4f}' for n in names)}")
    print(f"target{'  '.join(f'{TARGETS[n]:15.4f}' for n in names)}")
    missed = [n for n in names if worst[n] > TARGETS[n]]
    print(f"{args.seeds} scenes at {args.resolution}, {args.frames} frames each: "
          + (f"targets missed: {', '.join(missed)}" if missed else "every target met")
          + (f"; {failures} scenes refused or not calibrated" if failures else ""))
    return 1 if missed or failures else 0
