"""The training loop: epochs over cached crops, validation, checkpoints and resume, progress,
a loss-curve PNG, and export to ONNX with the equivalence check and the json sidecar."""

from __future__ import annotations

import json
import logging
import math
import platform
import sys
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch.nn import functional as F

from appliance.catalogue import Catalogue
from appliance.errors import ApplianceError
from appliance.landmarks.model_files import write_sidecar
from appliance.landmarks.preprocessing import InputSpec
from appliance.training.data import KIND_REQUEST, KIND_RESAMPLED, KIND_TIGHT, Batches, CropCache, build_cache
from appliance.training.export import check_equivalence, export_onnx
from appliance.training.network import LandmarkNet
from appliance.training.onnx_weights import freeze_batch_norm, model_from_onnx

log = logging.getLogger(__name__)

HEATMAP_SIGMA_BINS = 1.0
HEATMAP_LOSS_WEIGHT = 0.5


@dataclass
class TrainConfig:
    train: list[tuple[str, str]]          # (dataset folder, split)
    val: list[tuple[str, str]]
    out_dir: str
    model_name: str = "landmarks"
    head: str = "heatmap"
    channels: int = 12
    use_colour: bool = True
    use_depth: bool = True
    epochs: int = 20
    batch_size: int = 32
    lr: float = 2e-3
    weight_decay: float = 1e-4
    variants: int = 4
    limit: int | None = None              # frames per training set (None: all)
    val_limit: int | None = 400
    seed: int = 0
    threads: int = 2
    max_minutes: float | None = None      # stop after the epoch that passes this, then export
    resume: bool = False
    cache_dir: str | None = None
    init_model: str | None = None         # start from this ONNX model's weights and input spec (None: random)
    spec: dict[str, Any] = field(default_factory=lambda: InputSpec().to_dict())
    provenance: dict[str, Any] = field(default_factory=dict)  # e.g. generator version, seeds, frame counts


class TrainingError(ApplianceError):
    """Training could not run (no samples, unreadable checkpoint)."""


def _heatmap_loss(logits: torch.Tensor, points: torch.Tensor, stride: int) -> torch.Tensor:
    b, k, h, w = logits.shape
    tx = ((points[..., 0] + 0.5) / stride - 0.5).clamp(0, w - 1)
    ty = ((points[..., 1] + 0.5) / stride - 0.5).clamp(0, h - 1)
    gx = torch.arange(w, dtype=logits.dtype).view(1, 1, 1, w)
    gy = torch.arange(h, dtype=logits.dtype).view(1, 1, h, 1)
    target = torch.exp(-((gx - tx.view(b, k, 1, 1)) ** 2 + (gy - ty.view(b, k, 1, 1)) ** 2) / (2 * HEATMAP_SIGMA_BINS ** 2))
    target = target / target.sum(dim=(2, 3), keepdim=True).clamp_min(1e-8)
    logp = F.log_softmax(logits.reshape(b, k, -1), dim=-1).reshape(b, k, h, w)
    return -(target * logp).sum(dim=(2, 3)).mean()


def _loss(model: LandmarkNet, batch: tuple) -> tuple[torch.Tensor, torch.Tensor]:
    colour, depth, geometry, points, _ = batch
    c, d, g, p = (torch.from_numpy(np.ascontiguousarray(x)) for x in (colour, depth, geometry, points))
    # channels-last convolutions train about a fifth faster on CPU
    c, d = c.contiguous(memory_format=torch.channels_last), d.contiguous(memory_format=torch.channels_last)
    pred, _, logits = model.forward_train(c, d, g)
    err = (pred - p).norm(dim=-1)                         # (B, 4) crop pixels
    loss = F.smooth_l1_loss(pred, p, beta=0.5)
    if logits is not None:
        loss = loss + HEATMAP_LOSS_WEIGHT * _heatmap_loss(logits, p, model.net.stride)
    return loss, err.detach()


def _evaluate(model: LandmarkNet, cache: CropCache, spec: InputSpec, batch_size: int) -> dict[str, float]:
    model.eval()
    errs, kinds = [], []
    with torch.no_grad():
        for batch in Batches(cache, spec, batch_size, False, np.random.default_rng(0), all_variants=True):
            _, err = _loss(model, batch)
            errs.append(err.numpy())
            kinds.append(np.repeat(batch[4], 4))
    model.train()
    e = np.concatenate(errs).reshape(-1)
    k = np.concatenate(kinds)
    out = {"val_mean_px": float(e.mean()), "val_p95_px": float(np.percentile(e, 95))}
    for name, kind in (("request", KIND_REQUEST), ("resampled", KIND_RESAMPLED), ("tight", KIND_TIGHT)):
        if np.any(k == kind):
            out[f"val_{name}_mean_px"] = float(e[k == kind].mean())
    return out


class _Progress:
    def __init__(self) -> None:
        self.tty = sys.stderr.isatty()
        self.last = 0.0

    def show(self, text: str, final: bool = False) -> None:
        now = time.monotonic()
        if not final and now - self.last < (0.5 if self.tty else 15.0):
            return
        self.last = now
        if self.tty:
            sys.stderr.write("\r" + text.ljust(110) + ("\n" if final else ""))
            sys.stderr.flush()
        else:
            log.info("%s", text)


def plot_history(history: list[dict[str, float]], path: Path, title: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    ep = [h["epoch"] for h in history]
    fig, ax1 = plt.subplots(figsize=(7, 4), dpi=100)
    ax1.plot(ep, [h["train_loss"] for h in history], "o-", label="training loss")
    ax1.set_xlabel("epoch")
    ax1.set_ylabel("loss")
    ax1.set_yscale("log")
    ax2 = ax1.twinx()
    ax2.plot(ep, [h["val_mean_px"] for h in history], "s-", color="tab:red", label="validation mean error (crop px)")
    ax2.set_ylabel("validation mean landmark error, crop px")
    ax2.set_yscale("log")
    ax1.set_title(title)
    fig.legend(loc="upper right", bbox_to_anchor=(0.85, 0.85))
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def _caches(sets: list[tuple[str, str]], catalogue: Catalogue, spec: InputSpec, cache_dir: Path, variants: int,
            seed: int, limit: int | None) -> CropCache:
    caches = [build_cache(root, split, catalogue, spec, cache_dir, variants, seed + i, limit)
              for i, (root, split) in enumerate(sets)]
    if len(caches) == 1:
        return caches[0]
    offset, frames = 0, []
    for c in caches:
        frames.append(c.frame + offset)
        offset += c.frames
    return CropCache(np.concatenate([c.colour for c in caches]), np.concatenate([c.depth for c in caches]),
                     np.concatenate([c.points for c in caches]), np.concatenate([c.geometry for c in caches]),
                     np.concatenate([c.reference_mm for c in caches]), np.concatenate([c.background_mm for c in caches]),
                     np.concatenate(frames), np.concatenate([c.kind for c in caches]))


def _initial_model(cfg: TrainConfig) -> tuple[Any, Any, InputSpec]:
    """The network to train, the ONNX model it starts from (None: random weights) and the input spec."""
    if cfg.init_model:
        # the ONNX holds batch normalisation folded into the convolutions (onnx_weights): its statistics
        # stay frozen, so the first step starts from exactly the model that was shipped
        model, base = model_from_onnx(cfg.init_model)
        return model, base, base.spec
    spec = InputSpec.from_dict(cfg.spec)
    return LandmarkNet(cfg.head, spec.width, spec.height, cfg.use_colour, cfg.use_depth, cfg.channels), None, spec


def _resume(ckpt_path: Path, model: Any, opt: Any, sched: Any) -> tuple[int, list[dict[str, float]], float, float]:
    """Load ``ckpt_path`` into model, optimiser and schedule: (epochs done, history, best, elapsed s)."""
    try:
        ck = torch.load(ckpt_path, map_location="cpu", weights_only=False)
        model.load_state_dict(ck["model"])
        opt.load_state_dict(ck["optimizer"])
        sched.load_state_dict(ck["scheduler"])
    except Exception as exc:  # a checkpoint of another network or a damaged file
        raise TrainingError(f"{ckpt_path}: cannot resume from this checkpoint: {exc}") from exc
    log.info("resumed from %s after epoch %d", ckpt_path, ck["epoch"])
    return ck["epoch"], ck["history"], ck["best"], ck.get("elapsed_s", 0.0)


def _run_epoch(cfg: TrainConfig, epoch: int, model: Any, frozen_bn: bool, train_cache: Any, spec: InputSpec,
               opt: Any, sched: Any, progress: _Progress) -> float:
    """One epoch of seeded batches; returns the mean training loss."""
    model.train()
    if frozen_bn:
        freeze_batch_norm(model)
    batches = Batches(train_cache, spec, cfg.batch_size, True, np.random.default_rng([cfg.seed, epoch]))
    total, seen, t_ep = 0.0, 0, time.monotonic()
    for step, batch in enumerate(batches):
        loss, _ = _loss(model, batch)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        if sched.last_epoch < sched.total_steps - 1:
            sched.step()
        total += float(loss.detach()) * len(batch[0])
        seen += len(batch[0])
        rate = seen / max(time.monotonic() - t_ep, 1e-6)
        left = ((len(batches) - step - 1) + (cfg.epochs - epoch - 1) * len(batches)) * cfg.batch_size / rate
        progress.show(f"epoch {epoch + 1}/{cfg.epochs} step {step + 1}/{len(batches)} loss {total / seen:.4f} "
                      f"{rate:.0f} crops/s, about {left / 60:.1f} min left")
    return total / max(seen, 1)


def _training_record(cfg: TrainConfig, train_cache: Any, history: list[dict[str, float]], base: Any,
                     equivalence: Any, wall_s: float, total_s: float) -> dict[str, Any]:
    """What the sidecar says about how the model was trained."""
    best_row = min(history, key=lambda h: h["val_mean_px"])
    return {
        "train_sets": [{"dataset": r, "split": s} for r, s in cfg.train], "val_sets": [{"dataset": r, "split": s} for r, s in cfg.val],
        "frames": train_cache.frames, "crops": len(train_cache), "epochs_run": len(history),
        "best_epoch": best_row["epoch"], "validation": {k: v for k, v in best_row.items() if k.startswith("val_")},
        "wall_s": round(wall_s, 1), "total_s_including_cropping": round(total_s, 1),
        "threads": cfg.threads, "torch": torch.__version__, "machine": platform.processor() or platform.machine(),
        "equivalence": equivalence, "config": {k: v for k, v in asdict(cfg).items() if k not in ("spec", "provenance")},
        **({"initialised_from": {"model": str(cfg.init_model), "sha256": base.sha256}} if base is not None else {}),
        **cfg.provenance,
    }


def train(cfg: TrainConfig, catalogue: Catalogue) -> dict[str, Any]:
    """Train, export ``<out_dir>/<model_name>.onnx`` with its sidecar; returns the summary."""
    t_start = time.monotonic()
    torch.set_num_threads(cfg.threads)
    torch.manual_seed(cfg.seed)
    model, base, spec = _initial_model(cfg)
    out = Path(cfg.out_dir)
    out.mkdir(parents=True, exist_ok=True)
    cache_dir = Path(cfg.cache_dir) if cfg.cache_dir else out / "cache"
    train_cache = _caches(cfg.train, catalogue, spec, cache_dir, cfg.variants, cfg.seed, cfg.limit)
    val_cache = _caches(cfg.val, catalogue, spec, cache_dir, 2, cfg.seed + 1000, cfg.val_limit)
    if len(train_cache) == 0 or len(val_cache) == 0:
        raise TrainingError(f"no frames with a target carrier in the training ({len(train_cache)} crops) or "
                            f"validation ({len(val_cache)} crops) data")
    log.info("training on %d frames (%d crops), validating on %d crops", train_cache.frames, len(train_cache),
             len(val_cache))
    model = model.to(memory_format=torch.channels_last)
    opt = torch.optim.AdamW(model.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
    steps_per_epoch = math.ceil(train_cache.frames / cfg.batch_size)
    sched = torch.optim.lr_scheduler.OneCycleLR(opt, max_lr=cfg.lr, total_steps=cfg.epochs * steps_per_epoch,
                                                pct_start=0.15)
    ckpt_path, best_path = out / "checkpoint.pt", out / "best.pt"
    history: list[dict[str, float]] = []
    start_epoch, best, elapsed_before = 0, math.inf, 0.0
    if cfg.resume and ckpt_path.is_file():
        start_epoch, history, best, elapsed_before = _resume(ckpt_path, model, opt, sched)
    progress = _Progress()
    t_run = time.monotonic()
    for epoch in range(start_epoch, cfg.epochs):
        train_loss = _run_epoch(cfg, epoch, model, base is not None, train_cache, spec, opt, sched, progress)
        metrics = _evaluate(model, val_cache, spec, 64)
        elapsed = elapsed_before + time.monotonic() - t_run
        row = {"epoch": epoch + 1, "train_loss": train_loss, "lr": float(sched.get_last_lr()[0]),
               "elapsed_s": elapsed, **metrics}
        history.append(row)
        progress.show(f"epoch {epoch + 1}/{cfg.epochs}: loss {row['train_loss']:.4f}, validation mean "
                      f"{metrics['val_mean_px']:.3f} crop px (tight {metrics.get('val_tight_mean_px', math.nan):.3f}), "
                      f"{elapsed / 60:.1f} min", final=True)
        if metrics["val_mean_px"] < best:
            best = metrics["val_mean_px"]
            torch.save({"model": model.state_dict(), "config": model.config, "epoch": epoch + 1}, best_path)
        torch.save({"model": model.state_dict(), "optimizer": opt.state_dict(), "scheduler": sched.state_dict(),
                    "epoch": epoch + 1, "history": history, "best": best, "elapsed_s": elapsed,
                    "config": model.config, "train_config": asdict(cfg)}, ckpt_path)
        (out / "history.json").write_text(json.dumps(history, indent=1), encoding="utf-8")
        plot_history(history, out / f"{cfg.model_name}_loss.png", f"{cfg.model_name} ({cfg.head})")
        if cfg.max_minutes is not None and elapsed > cfg.max_minutes * 60:
            log.info("time budget of %.0f min used after epoch %d; exporting", cfg.max_minutes, epoch + 1)
            break
    if not history:
        raise TrainingError(f"{ckpt_path}: already trained for {start_epoch} epochs; nothing to do "
                            f"(raise --epochs to continue)")
    if best_path.is_file():
        model.load_state_dict(torch.load(best_path, map_location="cpu", weights_only=False)["model"])
    model = model.to(memory_format=torch.contiguous_format).eval()
    onnx_path = export_onnx(model, out / f"{cfg.model_name}.onnx")
    batch = next(iter(Batches(val_cache, spec, 16, False, np.random.default_rng(0), all_variants=True)))
    equivalence = check_equivalence(model, onnx_path, batch[0], batch[1], batch[2])
    training = _training_record(cfg, train_cache, history, base, equivalence,
                                elapsed_before + time.monotonic() - t_run, time.monotonic() - t_start)
    info = write_sidecar(onnx_path, spec, model.config, training)
    log.info("wrote %s (sha256 %s) and %s", onnx_path, info.sha256[:12], onnx_path.with_suffix(".json").name)
    return {"onnx": str(onnx_path), "sha256": info.sha256, "history": history, "training": training}
