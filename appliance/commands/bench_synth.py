"""``carrier-appliance bench-synth``: frames per second of the synthetic generator, single process.

Times what ``synth`` does per frame (scene sampling, rendering, sensor models, PNG writing
through the dataset writer) at each D455 resolution and prints the rates.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

from appliance.catalogue import load_catalogue
from appliance.errors import ConfigError

SIZES = [(640, 480), (848, 480), (1280, 720)]


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--frames", type=int, default=50, help="frames per resolution (default 50)")
    p.add_argument("--seed", type=int, default=1, help="random seed")
    p.add_argument("--no-write", action="store_true", help="time rendering only, without PNG writing")


def run(args: argparse.Namespace) -> int:
    from appliance.dataset import DatasetWriter
    from appliance.synth.generator import PNG_PARAMS, frame_rng, render_sample
    from appliance.synth.sampling import sample_scene

    if args.frames < 1:
        raise ConfigError(f"--frames must be at least 1, got {args.frames}")
    catalogue = load_catalogue()
    render_sample(sample_scene(frame_rng(args.seed, "bench-warm-up", 0), catalogue, resolution=(640, 480)), catalogue)
    print(f"synthetic generation, single process, {args.frames} frames per size"
          f"{'' if args.no_write else ', PNG writing included'}:")
    with tempfile.TemporaryDirectory(prefix="bench-synth-") as tmp:
        with DatasetWriter(Path(tmp), catalogue) as writer:
            writer.png_params = list(PNG_PARAMS)  # as synth writes them
            for w, h in SIZES:
                t0, c0 = time.perf_counter(), time.process_time()
                for i in range(args.frames):
                    spec = sample_scene(frame_rng(args.seed, "bench", i), catalogue, resolution=(w, h))
                    s = render_sample(spec, catalogue)
                    if not args.no_write:
                        writer.add(f"{w}x{h}", 0, i, s.frame, s.vehicle_from_camera, list(s.carriers), s.request)
                dt, cpu = time.perf_counter() - t0, time.process_time() - c0
                print(f"  {w}x{h}: {args.frames / dt:6.1f} frames/s  ({1000 * dt / args.frames:.1f} ms/frame wall, "
                      f"{1000 * cpu / args.frames:.1f} ms/frame CPU of this process)")
    return 0
