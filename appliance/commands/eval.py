"""``carrier-appliance eval DATASET``: the whole perception path on every frame, scored.

Each frame is processed as a PLC request would be (carrier type code and expected pose
from scene_request.json) by the same ``Pipeline`` the service runs, and scored against
the ground truth per perturbation class, carrier type and depth bucket (see
appliance.pose.scoring). ``--method both`` runs the study's method on the same frames in
the same run, side by side.
"""

from __future__ import annotations

import argparse
import dataclasses
import importlib.util
import json
import math
import sys
from pathlib import Path
from typing import Any

from pydantic import ValidationError

from appliance.catalogue import load_catalogue
from appliance.commands._args import output_file, output_folder, positive_int
from appliance.dataset import DatasetReader, Sample
from appliance.domain import DetectionRequest
from appliance.errors import ApplianceError, ConfigError, PluginUnavailable
from appliance.pipeline import Pipeline
from appliance.pose import report, scoring
from appliance.pose.oracle import ORACLE_LABEL, OracleLandmarkDetector, parse_oracle_spec, true_landmarks
from appliance.pose.settings import PoseSettings, ValiditySettings, camera_depth_error_share
from appliance.pose.validity import Envelope, judge, within_envelope
from appliance.geometry import pose_error_within_tolerance

MODELS_DIR = Path(__file__).resolve().parent.parent / "data" / "models"
MODEL = MODELS_DIR / "landmarks.onnx"
PAPER_MODEL = MODELS_DIR / "landmarks_paper.onnx"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("dataset", type=Path, help="dataset folder in the BOP carrier layout")
    p.add_argument("--split", help="only this split (default: every split)")
    p.add_argument("--detector", default=None,
                   help="landmark source: onnx (default when the shipped model exists) or "
                        "oracle[:sigma_px] (ground-truth landmarks plus noise: tests pose and validity, not the product)")
    p.add_argument("--method", choices=("ours", "paper", "both"), default="both",
                   help="ours, the study's method (paper), or both side by side (default)")
    p.add_argument("--predictions", type=Path, help="write one JSON line per frame (ours; with --method both the "
                                                    "study's go to FILE with .paper before the suffix)")
    p.add_argument("--json", type=Path, help="write the summary as JSON")
    p.add_argument("--plots", type=Path, help="folder for error-vs-distance and error-vs-yaw PNGs (needs matplotlib)")
    p.add_argument("--config", type=Path, help="appliance configuration (pose, validity, envelope, detector); default: built-in")
    p.add_argument("--catalogue", type=Path, help="carrier type folder (default: the shipped carrier_types/)")
    p.add_argument("--limit", type=positive_int, help="only the first N frames")
    p.add_argument("--sweep", metavar="SETTING=V1,V2,...",
                   help="also judge every frame of ours with each value of one validity setting (e.g. "
                        "uncertainty_sigmas=2,2.5,3) and print availability against false-valid rate per value: "
                        "what changing it would buy and cost, from one run")


def _load_settings(path: Path | None) -> tuple[PoseSettings, ValiditySettings, Any, Any]:
    if path is None:
        return PoseSettings(), ValiditySettings(), Envelope(), None
    try:
        from appliance.config import load_config
    except ImportError as exc:
        raise ConfigError(f"--config needs appliance.config, which is not available: {exc}") from exc
    cfg = load_config(path)
    return cfg.pose, cfg.validity, cfg.envelope, cfg.detector


def _onnx_detector(model_path: Path, options: dict[str, Any] | None = None):
    from appliance import registry

    cls = registry.load("detectors", "onnx")
    if hasattr(options, "model_dump"):  # the configuration's validated plugin options
        options = options.model_dump()
    opts = {**(options or {}), "model_path": str(model_path)}
    det = cls(opts)
    det.load()
    return det


def _detectors(args: argparse.Namespace, detector_cfg: Any) -> tuple[Any, str, Any, str]:
    """(ours detector, its label, paper detector, its label)."""
    spec = args.detector or ("onnx" if MODEL.exists() else "oracle")
    if spec == "onnx":
        path = Path(getattr(detector_cfg, "model_path", MODEL)) if detector_cfg is not None else MODEL
        if not path.exists():
            raise ApplianceError(f"--detector onnx: no model at {path}; use --detector oracle[:sigma_px]")
        ours = _onnx_detector(path, getattr(detector_cfg, "options", None) or None)
        ours_label = f"onnx model {path.name}"
        oracle_opts = parse_oracle_spec("oracle")
    elif spec.startswith("oracle"):
        try:
            oracle_opts = parse_oracle_spec(spec)
        except ValidationError as exc:  # a value out of the option's limits
            err = exc.errors()[0]
            raise ApplianceError(f"--detector {spec!r}: {err['loc'][0]} {err['input']!r}: {err['msg']}") from exc
        except ValueError as exc:
            raise ApplianceError(f"--detector: {exc}") from exc
        ours = OracleLandmarkDetector(oracle_opts)
        ours_label = f"{ORACLE_LABEL} (sigma {oracle_opts.sigma_px:g} px)"
    else:
        raise ApplianceError(f"--detector {spec!r}: expected onnx or oracle[:sigma_px]")
    if PAPER_MODEL.exists():
        # The study ran its network once on the request's crop: no re-centred or refinement passes.
        paper = _onnx_detector(PAPER_MODEL, {"max_passes": 1, "refine_passes": 0})
        paper_label = f"study's regression head {PAPER_MODEL.name}"
    else:
        paper = ours if isinstance(ours, OracleLandmarkDetector) else OracleLandmarkDetector(oracle_opts)
        paper_label = (f"{ORACLE_LABEL} (sigma {oracle_opts.sigma_px:g} px; {PAPER_MODEL.name} not shipped)")
    return ours, ours_label, paper, paper_label


def _prediction(sample: Sample, result, latency_ms: float) -> dict[str, Any]:
    pose = result.pose if result.valid else None

    def num(x: float | None) -> float | None:
        return None if x is None or not math.isfinite(x) else round(float(x), 4)

    return {"split": sample.ref.split, "scene_id": sample.ref.scene_id, "im_id": sample.ref.im_id,
            "result_code": int(result.code), "valid": bool(result.valid),
            "depth_mm": num(pose.depth_mm if pose else None), "offset_mm": num(pose.offset_mm if pose else None),
            "yaw_deg": num(pose.yaw_deg if pose else None), "confidence": num(result.confidence if pose else None),
            "latency_ms": round(latency_ms, 4)}


def _note_uncalibrated(pose_s: PoseSettings, val_s: ValiditySettings) -> None:
    """Say up front when the settings are an uncalibrated camera's: every result is then refused, by design."""
    share = camera_depth_error_share(pose_s, val_s)
    if share is not None:
        print(f"note: pose.depth_scale_sigma {pose_s.depth_scale_sigma:g} (the built-in value is an uncalibrated "
              f"camera's): {share * 100:.1f} % of every distance, so no result can be VALID; give --config with the "
              f"dataset camera's calibrated value, e.g. pose: {{depth_scale_sigma: 0.0015}} for synth "
              f"--depth-bias-pct 0.25 (docs/commissioning.md, section 9)")


def run(args: argparse.Namespace) -> int:
    _check_outputs(args)
    catalogue = load_catalogue(args.catalogue)
    pose_s, val_s, envelope, det_cfg = _load_settings(args.config)
    reader = DatasetReader(args.dataset, catalogue)
    refs = reader.refs(args.split)
    if args.limit:
        refs = refs[: args.limit]
    if not refs:
        raise ApplianceError(f"{args.dataset}: no frames{f' in split {args.split}' if args.split else ''}")
    sweep = _parse_sweep(args.sweep, val_s) if args.sweep else None
    if sweep and args.method == "paper":
        raise ConfigError("--sweep judges our method's estimates again (the study's has no validity checks): "
                          "use --method ours or both")
    ours_det, ours_label, paper_det, paper_label = _detectors(args, det_cfg)
    methods = ["ours", "paper"] if args.method == "both" else [args.method]
    pipes = {"ours": Pipeline(catalogue, ours_det, pose_s, val_s, envelope, "ours"),
             "paper": Pipeline(catalogue, paper_det, pose_s, val_s, envelope, "paper")}
    labels = {"ours": ours_label, "paper": paper_label}
    scores: dict[str, list[scoring.FrameScore]] = {m: [] for m in methods}
    swept: dict[str, list[scoring.FrameScore]] = {label: [] for label in (sweep[1] if sweep else {})}
    pred_files = {}
    if args.predictions:
        for m in methods:
            path = args.predictions if m == methods[0] else args.predictions.with_name(
                f"{args.predictions.stem}.{m}{args.predictions.suffix}")
            pred_files[m] = open(output_file(path, "--predictions"), "w", encoding="utf-8")
    _note_uncalibrated(pose_s, val_s)  # after every argument was checked: a refused run prints nothing
    no_request = 0
    try:
        for i, ref in enumerate(refs):
            sample = reader.load(ref)
            if sample.request is None:
                print(f"eval: {ref.split}/{ref.scene_id}/{ref.im_id}: no scene_request entry, skipped", file=sys.stderr)
                no_request += 1
                continue
            ct = catalogue.get(sample.request.carrier_type)
            request = DetectionRequest(ct.code, sample.request.expected, request_id=i % 65535 + 1)
            true = sample.true_pose()
            target = sample.target
            truth_px = true_landmarks(target.carrier_type, target.model_to_camera, sample.frame) if target else None
            for det in {id(ours_det): ours_det, id(paper_det): paper_det}.values():
                if isinstance(det, OracleLandmarkDetector):
                    det.set_truth(truth_px, f"{ref.split}/{ref.scene_id}/{ref.im_id}")
            klass = scoring.perturbation_class(sample.request.expected, true)
            ref_depth = true.depth_mm if true else sample.request.expected.depth_mm
            for m in methods:
                trace = pipes[m].process_traced(sample.frame, request, sample.vehicle_from_camera)
                r = trace.result
                fs = _frame_score(sample, trace, ct, true, klass, ref_depth, envelope)
                scores[m].append(fs)
                if m == "ours" and sweep:
                    for label, settings in sweep[1].items():
                        swept[label].append(_rejudged(fs, trace, r, request, settings, envelope, true, ct))
                if m in pred_files:
                    pred_files[m].write(json.dumps(_prediction(sample, r, r.stage_ms.get("total", 0.0))) + "\n")
    finally:
        for f in pred_files.values():
            f.close()
    if no_request == len(refs):
        where = f" of split {args.split}" if args.split else ""
        raise ApplianceError(f"{args.dataset}: none of the {len(refs)} frames{where} has a scene_request.json entry "
                             "(what the PLC asked): nothing to evaluate")

    summary = {"dataset": str(args.dataset), "split": args.split, "frames": len(scores[methods[0]]),
               "methods": {}}
    for m in methods:
        ss = scores[m]
        summary["methods"][m] = {
            "landmarks": labels[m],
            "all": scoring.summarise(ss),
            "by_class": {k: scoring.summarise(v) for k, v in sorted(scoring.group(ss, "klass").items(), key=_cls_order)},
            "by_type": {k: scoring.summarise(v) for k, v in sorted(scoring.group(ss, "carrier_type").items())},
            "by_depth": {k: scoring.summarise(v) for k, v in sorted(scoring.group(ss, "bucket").items())},
            "by_type_in_targets": scoring.by_type_in_targets(ss),
            "by_image_size": scoring.by_image_size(ss),
            "by_visibility": scoring.by_visibility(ss),
            "by_appearance": scoring.by_appearance(ss),
            "targets": [{"target": t, "met": ok, "measured": v} for t, ok, v in scoring.targets(ss)],
        }
    summary["study"] = {"by_class": scoring.STUDY, "positioning_ms": scoring.STUDY_POSITIONING_MS,
                        "total_ms": scoring.STUDY_TOTAL_MS}
    report.print_report(summary, methods)
    if sweep:
        lo, hi = scoring.TARGET_DEPTH_MM  # the targets' frames, as in the target lines
        per_value = {label: scoring.summarise([s for s in ss if lo <= s.ref_depth_mm <= hi])
                     for label, ss in swept.items()}
        summary["sweep"] = {"setting": sweep[0], "current": getattr(val_s, sweep[0]), "values": per_value}
        report.print_sweep(sweep[0], getattr(val_s, sweep[0]), per_value)
    if args.json:
        args.json.write_text(json.dumps(_clean(summary), indent=1), encoding="utf-8")
    if args.plots:
        for path in report.plots(scores, args.plots, labels):
            print(f"plot: {path}")
    return 0


def _frame_score(sample: Sample, trace, ct, true, klass: str, ref_depth: float, envelope) -> scoring.FrameScore:
    """One frame's score for one method: the result against the truth, and the computed pose (valid or
    refused) with its reported sigma, for the coverage rows."""
    r, ref = trace.result, sample.ref
    fs = scoring.FrameScore(
        klass=klass, carrier_type=ct.name, bucket=scoring.depth_bucket(ref_depth),
        in_envelope=true is not None and within_envelope(true, sample.request.expected, envelope),
        has_target=true is not None, valid=r.valid, code=r.code.name, stage_ms=r.stage_ms,
        true_depth_mm=true.depth_mm if true else math.nan, true_yaw_deg=true.yaw_deg if true else math.nan,
        ref_depth_mm=ref_depth, failed_checks=r.failed_checks, ref=f"{ref.split}/{ref.scene_id}/{ref.im_id}",
        image_size=f"{sample.frame.intrinsics.width}x{sample.frame.intrinsics.height}",
        visible_fraction=_visible_fraction(sample.target), appearance=_appearance(sample))
    if r.valid and true is not None:
        _score_pose(fs, r.pose, true, ct)
        fs.sigma = r.uncertainty
    elif true is not None and trace.raw_pose is not None:
        fs.refused_within = _within(trace.raw_pose, true, ct)
    if true is not None and trace.raw_pose is not None:
        fs.estimate_error, fs.estimate_sigma = trace.raw_pose.minus(true), r.uncertainty
    return fs


def _appearance(sample: Sample) -> tuple[str, ...]:
    """The target's variant family and the scene's look, as synth recorded them (none for other datasets)."""
    tags = sample.extra.get("synth")
    if not isinstance(tags, dict):
        return ()
    return tuple(f"{key} {tags[key]}" for key in ("family", "look") if isinstance(tags.get(key), str))


def _check_outputs(args: argparse.Namespace) -> None:
    """Output paths are checked before the run: a bad one found after it would lose the results."""
    if args.json:
        output_file(args.json, "--json")
    if args.plots:
        if importlib.util.find_spec("matplotlib") is None:
            raise PluginUnavailable("--plots needs matplotlib (pip install 'carrier-appliance[test]')")
        output_folder(args.plots, "--plots")


def _visible_fraction(target) -> float:
    v = None if target is None else target.visible_fraction
    return math.nan if v is None else float(v)


def _score_pose(fs: scoring.FrameScore, pose, true, ct) -> None:
    fs.error = pose.minus(true)
    fs.within = _elements_within(pose, true, ct)


def _elements_within(pose, true, ct) -> tuple[bool, bool, bool]:
    """Depth, offset and yaw of ``pose`` within the carrier type's tolerance of the true pose."""
    tol = ct.tolerance
    return pose_error_within_tolerance(pose.minus(true), true.depth_mm, tol.depth_pct or 1.0,
                                       tol.offset_pct or 1.0, tol.yaw_deg or 1.0)


def _within(pose, true, ct) -> bool:
    return all(_elements_within(pose, true, ct))


def _parse_sweep(text: str, base: ValiditySettings) -> tuple[str, dict[str, ValiditySettings]]:
    """``SETTING=V1,V2,...`` -> (setting, {value as written: settings with it})."""
    name, sep, values = text.partition("=")
    name = name.strip().removeprefix("validity.")
    if not sep or not values.strip():
        raise ConfigError(f"--sweep {text!r}: expected SETTING=V1,V2,..., e.g. uncertainty_sigmas=2,2.5,3")
    if name not in ValiditySettings.model_fields:
        raise ConfigError(f"--sweep: {name!r} is not a validity setting (known: "
                          f"{', '.join(sorted(ValiditySettings.model_fields))})")
    out: dict[str, ValiditySettings] = {}
    for v in (x.strip() for x in values.split(",")):
        try:
            out[v] = ValiditySettings.model_validate({**base.model_dump(), name: v})
        except ValidationError as exc:  # with the field's limits
            raise ConfigError(f"--sweep {name}={v!r}: {exc.errors()[0]['msg']}") from exc
    return name, out


def _rejudged(fs: scoring.FrameScore, trace, r, request: DetectionRequest, settings: ValiditySettings,
              envelope, true, ct) -> scoring.FrameScore:
    """The frame's score had validity used ``settings``: the same estimate, judged again."""
    out = dataclasses.replace(fs, valid=False, error=None, within=None, sigma=None, refused_within=None)
    if trace.estimate is None or trace.detected is None:  # answered before pose estimation (bad request, detector)
        return out
    verdict = judge(trace.estimate, trace.detected, request.expected, settings, envelope)
    out.code, out.failed_checks = verdict.code.name, verdict.failed
    out.valid = verdict.code.name == "OK"
    if out.valid and true is not None:
        _score_pose(out, trace.estimate.pose, true, ct)
    elif true is not None and trace.estimate.pose is not None:
        out.refused_within = _within(trace.estimate.pose, true, ct)
    return out


def _cls_order(item: tuple[str, Any]) -> int:
    order = list(scoring.CLASSES) + [scoring.NO_CARRIER]
    return order.index(item[0]) if item[0] in order else len(order)


def _clean(x: Any) -> Any:
    """JSON has no NaN: None instead."""
    if isinstance(x, dict):
        return {str(k): _clean(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_clean(v) for v in x]
    if isinstance(x, float) and not math.isfinite(x):
        return None
    return x
