"""MODEL_CARD.md from the models' sidecars and the figures of ``eval-landmarks``."""

from __future__ import annotations

import datetime as _dt
from pathlib import Path

from appliance.landmarks import metrics as M
from appliance.landmarks.model_files import expected_input_shapes, read_model_info


def _row(name: str, st: dict) -> str:
    px, cm = st["px"], st["cm"]
    return (f"| {name} | {px['n']} | {px['mean']:.3f} | {px['median']:.3f} | {px['p95']:.3f} | "
            f"{cm['mean']:.3f} | {cm['median']:.3f} | {cm['p95']:.3f} |")


def _model_section(name: str, m: dict, result: dict) -> list[str]:
    info = read_model_info(Path(m["path"]))
    t = info.training
    gen_train = t.get("generated_train") or {}
    gen = t.get("generator") or {}
    lines = [f"## {name}: `{Path(m['path']).name}`", ""]
    lines += [f"- sha256: `{info.sha256}` (checked at load against `{Path(m['path']).with_suffix('.json').name}`)",
              f"- network: {info.network}",
              f"- file size: {Path(m['path']).stat().st_size / 1e6:.2f} MB"]
    shapes = expected_input_shapes(info.spec)
    lines.append("- inputs (float32, batch first): " + ", ".join(f"`{k}` (batch, {', '.join(map(str, v))})"
                                                            for k, v in shapes.items()))
    lines.append("- outputs: `points` (batch, 4, 2) crop pixels TL, TR, BR, BL; `confidence` (batch, 4)")
    lines.append(f"- input spec (preprocessing, appliance/landmarks/preprocessing.py): `{info.spec.to_dict()}`")
    if t:
        sets = ", ".join(f"{s['dataset']}:{s['split']}" for s in t.get("train_sets", []))
        vals = ", ".join(f"{s['dataset']}:{s['split']}" for s in t.get("val_sets", []))
        lines.append(f"- trained on {t.get('frames')} frames ({t.get('crops')} cached crops) of {sets}; validation {vals}")
        if gen_train:
            lines.append(f"- generated for training: {gen_train.get('frames')} frames, seed {gen_train.get('seed')}, "
                         f"types {', '.join(gen_train.get('types', []))}"
                         + (f", world {gen_train['scene_options']}" if gen_train.get("scene_options") else ""))
        if t.get("initialised_from"):
            start = t["initialised_from"]
            lines.append(f"- initialised from `{start['model']}` (sha256 `{start['sha256']}`), not from random weights")
        if gen:
            lines.append(f"- generator: {gen}")
        lines.append(f"- training: {t.get('epochs_run')} epochs (best {t.get('best_epoch')}), "
                     f"{t.get('wall_s', 0) / 60:.1f} min of training, {t.get('total_s_including_cropping', 0) / 60:.1f} "
                     f"min with cropping, {t.get('threads')} torch threads, torch {t.get('torch')}")
        if t.get("command"):
            lines.append(f"- command: `{t['command']}`")
        eq = t.get("equivalence", {})
        if eq:
            lines.append(f"- torch vs onnxruntime on {eq.get('crops')} validation crops: max point difference "
                         f"{eq.get('max_point_diff_px', float('nan')):.1e} px, confidence {eq.get('max_confidence_diff', float('nan')):.1e}")
    a = m["groups"]["all"]
    bench = m.get("bench_ms") or m["detect_ms_in_eval"]
    lines += ["", f"Held-out figures ({result['dataset']}, split {result['split']}, {result['frames']} frames):", "",
              "| group | landmarks | px mean | px median | px p95 | cm mean | cm median | cm p95 |",
              "|---|---|---|---|---|---|---|---|"]
    groups = m["groups"]
    order = ["all"] + sorted(g for g in groups if g.startswith("type ")) + sorted(g for g in groups if g.startswith("depth ")) \
        + M.perturbation_order(groups) + [g for g in groups if g.startswith("whole")] \
        + M.visibility_order(groups)
    lines += [_row(g, groups[g]) for g in order]
    lines += ["", f"- mean error {a['cm']['mean']:.3f} cm / {a['px']['mean']:.3f} px; landmarks within 2 cm over the "
              f"whole envelope: {100 * m['within_2cm_envelope']:.2f} %",
              f"- detect() incl. preprocessing at batch 1: mean {bench['mean']:.2f} ms, median {bench['median']:.2f} ms, "
              f"p95 {bench['p95']:.2f} ms ({threads_label(result['machine']['threads'])}, {result['machine']['cpu']}); "
              f"{m['mean_passes']:.2f} passes per frame", ""]
    placed = m.get("placed")
    if placed:
        pa = placed["groups"]["all"]
        lines += [f"As the service reports them: corners of confidence below {placed['place_unsure_below']:g} placed "
                  "from the measured pose and the catalogue's face rectangle (appliance/pose/completion.py), where "
                  f"that pose projects onto the sure corners within {placed['max_residual_px']:g} px and lies "
                  f"within {placed.get('envelope_factor', 1.0):g} times the envelope of the expected pose (where the "
                  "unsure corners are all on one side and the first pose misses, the pose fitted to the sure half "
                  f"of the face): {placed['corners_placed']} corners in {placed['frames_placed']} of the "
                  f"{placed['frames_unsure']} frames with an unsure corner, {placed.get('frames_sure_half', 0)} of "
                  "those frames at the sure half's pose. Validity judges the network's own corners.", "",
                  "| group | landmarks | px mean | px median | px p95 | cm mean | cm median | cm p95 |",
                  "|---|---|---|---|---|---|---|---|"]
        lines += [_row(g, placed["groups"][g]) for g in order if g in placed["groups"]]
        lines += ["", f"- mean error {pa['cm']['mean']:.3f} cm / {pa['px']['mean']:.3f} px; landmarks within 2 cm over "
                  f"the whole envelope: {100 * placed['within_2cm_envelope']:.2f} %"]
        if placed.get("within_2cm_by_perturbation"):
            lines.append("- within 2 cm per perturbation class: "
                         + within_by_perturbation_text(placed["within_2cm_by_perturbation"]))
        lines.append("")
    return lines


def within_by_perturbation_text(by_class: dict[str, float]) -> str:
    """``{"perturbation ≤ ±5 cm / ±2.5°": 0.99, ...}`` as one line of per-class shares."""
    return ", ".join(f"{g.removeprefix('perturbation ')} {100 * v:.2f} %" for g, v in by_class.items())


def threads_label(n: int) -> str:
    return f"{n} onnxruntime thread{'' if n == 1 else 's'}"


def write_card(path: Path, result: dict) -> Path:
    path = Path(path)
    lines = ["# Landmark models: model card", "",
             "Generated by `carrier-appliance eval-landmarks ... --card` on "
             f"{_dt.date.today().isoformat()}; every figure below was measured by that command.", "",
             f"Evaluation command: `{result.get('command') or 'carrier-appliance eval-landmarks'}`", "",
             *([f"Held-out data: {result['about']}", ""] if result.get("about") else []),
             "The shipped model (`landmarks.onnx`) is a two-branch (colour + depth) heatmap network with soft-argmax; "
             "`landmarks_paper.onnx` is the study's fully connected regression head on the same preprocessing, "
             "kept for comparison. Both take the carrier type through its geometry (the crop is built from the "
             "type's face and the expected pose; the hypothesised face size in the crop is an input), not as a "
             "class index, so one model serves every catalogue type. How to retrain: docs/training.md.", ""]
    for name, m in result["models"].items():
        lines += _model_section(name, m, result)
    path.write_text("\n".join(lines) + "\n", encoding="utf-8")
    return path
