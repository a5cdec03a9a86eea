"""``carrier-appliance train``: train the landmark network and export it to ONNX (extra [train]).

One command retrains from scratch, including for a carrier type just added by YAML:
``carrier-appliance train --generate 12000 --seed 1 --out runs/landmarks`` generates training
(seed S) and validation (seed S+1) data with the synthetic generator for every catalogue type,
then trains; ``DATASET[:SPLIT]`` arguments train on existing BOP-layout datasets instead.
"""

from __future__ import annotations

import argparse
import logging
import shlex
import shutil
import sys
import time
from pathlib import Path

from appliance.catalogue import load_catalogue
from appliance.commands._args import output_folder, positive_int, positive_number
from appliance.errors import ApplianceError, PluginUnavailable

log = logging.getLogger(__name__)

SHIPPED_DIR = Path(__file__).resolve().parents[1] / "data" / "models"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("datasets", nargs="*", metavar="DATASET[:SPLIT]", help="training data (split default: train)")
    p.add_argument("--val", action="append", default=[], metavar="DATASET[:SPLIT]",
                   help="validation data (default: split 'val' of the first dataset)")
    p.add_argument("--generate", type=positive_int, metavar="N", help="first generate N training frames (and N/10 validation "
                   "frames) of every catalogue type with the synthetic generator, under OUT/data")
    p.add_argument("--seed", type=int, default=1, help="generator seed of the training data; validation uses seed+1")
    p.add_argument("--types", nargs="+", help="carrier types to generate (default: all of the catalogue)")
    p.add_argument("--catalogue", type=Path, help="carrier type folder (default: the shipped carrier_types/)")
    p.add_argument("--out", type=Path, default=Path("runs/landmarks"), help="run folder: checkpoints, curves, ONNX")
    p.add_argument("--name", default="landmarks", help="model file name (without .onnx)")
    p.add_argument("--head", choices=("heatmap", "regression"), default="heatmap",
                   help="heatmap + soft-argmax (shipped) or the study's fully connected regression")
    p.add_argument("--no-colour", action="store_true", help="ablation: depth branch only")
    p.add_argument("--no-depth", action="store_true", help="ablation: colour branch only")
    p.add_argument("--channels", type=positive_int, default=12, help="base filter count")
    p.add_argument("--epochs", type=positive_int, help="epochs (default 20; 6 with --finetune)")
    p.add_argument("--batch-size", type=positive_int, default=32)
    p.add_argument("--lr", type=positive_number, help="peak learning rate (default 2e-3; 5e-4 with --finetune)")
    p.add_argument("--variants", type=positive_int, default=4, help="cached crops per frame (expected pose re-sampled)")
    p.add_argument("--limit", type=positive_int, help="use at most this many frames per training dataset")
    p.add_argument("--val-limit", type=positive_int, default=400, help="validation frames used")
    p.add_argument("--threads", type=positive_int, default=2, help="torch CPU threads")
    p.add_argument("--max-minutes", type=positive_number, help="stop after the epoch that passes this much training time")
    p.add_argument("--resume", action="store_true", help="continue from OUT/checkpoint.pt")
    p.add_argument("--cache-dir", type=Path, help="where cropped samples are cached (default OUT/cache)")
    p.add_argument("--init-from", type=Path, metavar="MODEL",
                   help="start from this ONNX model's weights (e.g. the shipped landmarks.onnx) instead of random "
                        "ones, batch normalisation frozen; the network and input spec are the model's")
    p.add_argument("--ship", action="store_true", help="copy the exported model and sidecar to appliance/data/models/")
    ft = p.add_argument_group("fine-tuning on site frames (docs/site-training.md)")
    ft.add_argument("--finetune", metavar="SITE_DATASET[:SPLIT]",
                    help="start from --base-model and fine-tune on this labelled site dataset (split default: site), "
                         "mixed with the DATASET arguments or --generate frames; reports held-out site error before "
                         "and after")
    ft.add_argument("--base-model", type=Path, default=SHIPPED_DIR / "landmarks.onnx",
                    help="the model to start from (default: the shipped landmarks.onnx)")
    ft.add_argument("--site-share", type=_share, default=0.5,
                    help="share of site frames in each epoch, 0 < share <= 1 (default 0.5; 1: site frames only)")
    ft.add_argument("--holdout-scenes", type=_scene_list, metavar="N[,N...]",
                    help="site scenes (recordings) to hold out for the before/after figures (default: the last "
                         "fifth of the scenes, at least one)")


def _share(text: str) -> float:
    value = positive_number(text)
    if value > 1.0:
        raise argparse.ArgumentTypeError(f"{text} is more than 1")
    return value


def _scene_list(text: str) -> list[int]:
    try:
        scenes = [int(t) for t in text.split(",")]
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r}: expected scene numbers separated by commas") from None
    if any(n < 0 for n in scenes):
        raise argparse.ArgumentTypeError(f"{text!r}: scene numbers are 0 or more")
    return scenes


def _split(arg: str, default: str) -> tuple[str, str]:
    root, sep, split = arg.rpartition(":")
    if sep and root and "/" not in split:
        return root, split
    return arg, default


def _dataset_provenance(train_sets: list[tuple[str, str]], val_sets: list[tuple[str, str]]) -> dict:
    """How the first training and validation splits were generated, from their synth.json (written by
    ``synth`` and ``--generate``): ``generated_train`` / ``generated_val`` and the generator version,
    for the model card. Empty for datasets from elsewhere."""
    from appliance.synth.generator import read_provenance

    out: dict = {}
    for key, sets in (("train", train_sets), ("val", val_sets)):
        if not sets:
            continue
        root, split = sets[0]
        entry = read_provenance(Path(root)).get("splits", {}).get(split)
        if not isinstance(entry, dict):
            continue
        out[f"generated_{key}"] = {k: entry[k] for k in ("frames", "seed", "types", "scene_options", "seconds")
                                   if k in entry}
        if key == "train" and isinstance(entry.get("generator"), dict):
            out["generator"] = entry["generator"]
    return out


def run(args: argparse.Namespace) -> int:
    try:
        from appliance.training.loop import TrainConfig, train
    except ModuleNotFoundError as exc:
        raise PluginUnavailable(f"training needs the Python package {exc.name!r}: pip install "
                                f"'carrier-appliance[train]' (torch CPU 2.13.0, onnx, matplotlib)") from exc
    if args.no_colour and args.no_depth:
        raise ApplianceError("train: --no-colour and --no-depth together leave the network no input")
    output_folder(args.out, "--out")  # before generating or cropping for minutes
    if args.finetune is None and (args.holdout_scenes is not None or args.site_share != 0.5):
        raise ApplianceError("train: --site-share and --holdout-scenes belong to --finetune SITE_DATASET")
    if args.finetune is not None and not Path(_split(args.finetune, "site")[0]).is_dir():
        raise ApplianceError(f"train --finetune: site dataset {_split(args.finetune, 'site')[0]} is not a folder")
    catalogue = load_catalogue(args.catalogue)
    train_sets = [_split(d, "train") for d in args.datasets]
    val_sets = [_split(d, "val") for d in args.val]
    provenance: dict = {"command": shlex.join(["carrier-appliance", *sys.argv[1:]]) if sys.argv[1:2] == ["train"]
                        else "carrier-appliance train"}
    if args.generate:
        from appliance.synth.generator import generate

        data = args.out / "data"
        types = args.types or catalogue.names()
        for split, n, seed in (("train", args.generate, args.seed),
                               ("val", max(args.generate // 10, min(args.generate, 50)), args.seed + 1)):
            t0 = time.monotonic()
            log.info("generating %d %s frames (seed %d, types %s) into %s", n, split, seed, ", ".join(types), data)
            generate(data, n, seed, split, types, catalogue=catalogue)
            log.info("generated %s in %.0f s", split, time.monotonic() - t0)
        train_sets = [(str(data), "train")]
        val_sets = val_sets or [(str(data), "val")]
    if args.init_from is not None:
        if args.finetune is not None:
            raise ApplianceError("train: --finetune starts from --base-model; --init-from is for training on DATASET")
        if args.head != "heatmap" or args.no_colour or args.no_depth or args.channels != 12:
            raise ApplianceError("train --init-from: the network is the model's; --head, --no-colour, --no-depth "
                                 "and --channels do not apply")
        if not args.init_from.is_file():
            raise ApplianceError(f"train --init-from {args.init_from}: model not found")
    if args.finetune is not None:
        return _finetune(args, catalogue, train_sets, provenance)
    if not train_sets:
        raise ApplianceError("train: give DATASET[:SPLIT] arguments or --generate N")
    if not val_sets:
        val_sets = [(train_sets[0][0], "val")]
    for root, _ in train_sets + val_sets:
        if not Path(root).is_dir():
            raise ApplianceError(f"train: dataset folder {root} " + ("is not a folder" if Path(root).exists()
                                                                     else "does not exist"))
    provenance.update(_dataset_provenance(train_sets, val_sets))
    cfg = TrainConfig(train=train_sets, val=val_sets, out_dir=str(args.out), model_name=args.name, head=args.head,
                      channels=args.channels, use_colour=not args.no_colour, use_depth=not args.no_depth,
                      epochs=args.epochs or 20, batch_size=args.batch_size, lr=args.lr or 2e-3, variants=args.variants,
                      limit=args.limit, val_limit=args.val_limit, seed=args.seed, threads=args.threads,
                      max_minutes=args.max_minutes, resume=args.resume,
                      cache_dir=str(args.cache_dir) if args.cache_dir else None,
                      init_model=str(args.init_from) if args.init_from else None, provenance=provenance)
    result = train(cfg, catalogue)
    t = result["training"]
    print(f"model: {result['onnx']} (sha256 {result['sha256']})")
    print(f"trained on {t['frames']} frames for {t['epochs_run']} epochs in {t['wall_s'] / 60:.1f} min "
          f"({t['total_s_including_cropping'] / 60:.1f} min with cropping); best validation mean "
          f"{t['validation']['val_mean_px']:.3f} crop px; torch vs onnxruntime max difference "
          f"{t['equivalence']['max_point_diff_px']:.1e} px")
    if args.ship:
        SHIPPED_DIR.mkdir(parents=True, exist_ok=True)
        src = Path(result["onnx"])
        for f in (src, src.with_suffix(".json")):
            shutil.copy2(f, SHIPPED_DIR / f.name)
        print(f"shipped to {SHIPPED_DIR}; write the model card with: carrier-appliance eval-landmarks TEST_DATASET "
              f"--split test --card")
    return 0


def _fmt_errors(e: dict) -> str:
    return (f"mean {e['px']['mean']:.2f} px / {e['cm']['mean']:.2f} cm, median {e['px']['median']:.2f} px, "
            f"p95 {e['px']['p95']:.2f} px, {e['within_2cm']:.0%} of corners within 2 cm")


def _finetune(args: argparse.Namespace, catalogue, synthetic: list[tuple[str, str]], provenance: dict) -> int:
    """``train --finetune``: the site loop of docs/site-training.md."""
    from appliance.training.finetune import FinetuneConfig, finetune

    if args.ship:
        raise ApplianceError("train: --ship copies into the package; a site's model goes where the site's "
                             "configuration points (docs/site-training.md), not into every installation")
    if args.resume or args.head != "heatmap" or args.no_colour or args.no_depth or args.channels != 12:
        raise ApplianceError("train --finetune: the network is the base model's; --resume, --head, --no-colour, "
                             "--no-depth and --channels do not apply")
    site = _split(args.finetune, "site")
    for root, _ in synthetic:
        if not Path(root).is_dir():
            raise ApplianceError(f"train --finetune: synthetic dataset {root} is not a folder")
    if not synthetic and args.site_share < 1.0:
        raise ApplianceError("train --finetune: give synthetic DATASET[:SPLIT] arguments or --generate N to mix in, "
                             "or --site-share 1 to train on site frames only")
    if not args.base_model.is_file():
        raise ApplianceError(f"--base-model {args.base_model}: model not found")
    cfg = FinetuneConfig(site=site, synthetic=synthetic, base_model=str(args.base_model), out_dir=str(args.out),
                         model_name=args.name, site_share=args.site_share, holdout_scenes=args.holdout_scenes,
                         epochs=args.epochs or 6, batch_size=args.batch_size, lr=args.lr or 5e-4,
                         variants=args.variants, limit=args.limit, seed=args.seed, threads=args.threads,
                         max_minutes=args.max_minutes,
                         cache_dir=str(args.cache_dir) if args.cache_dir else None, provenance=provenance)
    result = finetune(cfg, catalogue)
    t = result["training"]
    print(f"model: {result['onnx']} (sha256 {result['sha256']})")
    print(f"fine-tuned from {t['finetuned_from']['model']} on {t['site']['training_frames']} site frames "
          f"({t['site']['hold_out']}), site share {cfg.site_share:g}, {t['epochs_run']} epochs in "
          f"{t['wall_s'] / 60:.1f} min")
    print(f"held-out site frames ({result['before']['frames']}), landmark error through the detector:")
    print(f"  before: {_fmt_errors(result['before'])}")
    print(f"  after:  {_fmt_errors(result['after'])}")
    return 0
