"""Scoring of pipeline results against ground truth (used by ``carrier-appliance eval``).

A frame's perturbation class comes from |expected - true| alone (the larger of the depth
and offset differences), so any dataset in the layout can be scored: <= 1 mm "exact",
<= 50 mm "0-5 cm", <= 100 mm "0-10 cm", else "0-20 cm"; frames without a target are
"no carrier". Tolerance: |depth error| and |offset error| <= 1 % of the true depth,
|yaw error| <= 1 degree, or the carrier type's override.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from appliance.domain import Pose
from appliance.landmarks.metrics import VISIBLE_SHARE

CLASSES = ("exact", "0-5 cm", "0-10 cm", "0-20 cm")
NO_CARRIER = "no carrier"
DEPTH_BUCKETS = ((800.0, 1500.0), (1500.0, 2200.0), (2200.0, 3000.0))

# The study's Table "Evaluation results at different positioning tolerances" (mean errors) and the
# share of pose elements within tolerance from its text; its positioning took 21.8 ms, the whole
# approach 55.8 ms per frame.
STUDY = {
    "exact": {"depth_mm": 4.22, "offset_mm": 12.64, "yaw_deg": 0.53, "elements_within": 0.806},
    "0-5 cm": {"depth_mm": 2.38, "offset_mm": 15.47, "yaw_deg": 0.41, "elements_within": 0.729},
    "0-10 cm": {"depth_mm": 70.10, "offset_mm": 60.60, "yaw_deg": 9.36, "elements_within": 0.33},
}
STUDY_POSITIONING_MS = 21.8
STUDY_TOTAL_MS = 55.8


def perturbation_class(expected: Pose, true: Pose | None) -> str:
    if true is None:
        return NO_CARRIER
    d = max(abs(expected.depth_mm - true.depth_mm), abs(expected.offset_mm - true.offset_mm))
    if d <= 1.0:
        return "exact"
    if d <= 50.0:
        return "0-5 cm"
    if d <= 100.0:
        return "0-10 cm"
    return "0-20 cm"


def depth_bucket(depth_mm: float) -> str:
    for lo, hi in DEPTH_BUCKETS:
        if lo <= depth_mm < hi or (hi == DEPTH_BUCKETS[-1][1] and depth_mm == hi):
            return f"{lo / 1000:.1f}-{hi / 1000:.1f} m"
    return "other depth"


@dataclass(slots=True)
class FrameScore:
    """One frame, one method."""

    klass: str
    carrier_type: str
    bucket: str
    in_envelope: bool          # has a target, and the target lies in the envelope around the expected pose
    has_target: bool
    valid: bool
    code: str
    error: Pose | None = None  # found - true, when valid and a target exists
    within: tuple[bool, bool, bool] | None = None
    sigma: Pose | None = None
    true_depth_mm: float = math.nan
    true_yaw_deg: float = math.nan
    ref_depth_mm: float = math.nan  # true depth, or the expected one without a target
    stage_ms: dict[str, float] = field(default_factory=dict)
    failed_checks: tuple[str, ...] = ()  # validity checks that refused it
    refused_within: bool | None = None  # not valid, target present: was the pose it computed within tolerance?
    ref: str = ""              # split/scene_id/im_id, to find the frame again
    image_size: str = ""       # "640x480": the camera resolution, which sets how far a narrow face's yaw is certain
    visible_fraction: float = math.nan  # the target's BOP visib_fract: how much of it is not hidden
    # Every pose computed with a target, valid or refused: found - true and the reported one sigma
    # (the 2-sigma coverage of all estimates, which validity's uncertainty checks rest on).
    estimate_error: Pose | None = None
    estimate_sigma: Pose | None = None
    # How the target looked, where the dataset says (synth's "synth" entry of scene_camera.json):
    # ("family old_model", "look dark"); the rows a held-out family is judged by.
    appearance: tuple[str, ...] = ()

    @property
    def frame_within(self) -> bool:
        return self.within is not None and all(self.within)


def _pct(values: np.ndarray, q: float) -> float:
    return float(np.percentile(values, q)) if values.size else math.nan


def summarise(scores: list[FrameScore]) -> dict:
    """Figures of one group of frames (see module docstring and eval's help)."""
    n = len(scores)
    env = [s for s in scores if s.in_envelope]
    valid_t = [s for s in scores if s.valid and s.has_target]
    no_c = [s for s in scores if not s.has_target]
    false_valid = [s for s in scores if s.valid and (not s.has_target or not s.frame_within)]
    out: dict = {"frames": n, "target_in_envelope": len(env), "valid": sum(s.valid for s in scores)}
    out["availability"] = sum(s.valid for s in env) / len(env) if env else math.nan
    out["within_tolerance_frames"] = sum(s.frame_within for s in valid_t) / len(valid_t) if valid_t else math.nan
    if valid_t:
        out.update(_errors(valid_t))
    out["false_valid_rate"] = len(false_valid) / n if n else math.nan
    out["false_valid"] = len(false_valid)
    out["false_valid_frames"] = [_wrong(s) for s in false_valid]
    out["no_carrier_frames"] = len(no_c)
    out["no_carrier_not_valid"] = sum(not s.valid for s in no_c) / len(no_c) if no_c else math.nan
    out["latency_ms"] = _latency(scores)
    codes: dict[str, int] = {}
    for s in scores:
        codes[s.code] = codes.get(s.code, 0) + 1
    out["result_codes"] = codes
    out.update(_refusals(env))
    estimated = [(s.estimate_error, s.estimate_sigma) for s in scores
                 if s.estimate_error is not None and s.estimate_sigma is not None]
    if estimated:
        out["estimated_with_sigma"] = len(estimated)
        out["within_2_sigma_estimated"] = within_2_sigma(estimated)
    return out


def within_2_sigma(pairs: list[tuple[Pose, Pose]]) -> list[float]:
    """Share of (error, one sigma) pairs with |error| <= 2 sigma, for depth, offset and yaw: 95.4 % if the
    sigmas are honest and the errors normal."""
    z = np.array([[abs(e.depth_mm) / max(sd.depth_mm, 1e-9), abs(e.offset_mm) / max(sd.offset_mm, 1e-9),
                   abs(e.yaw_deg) / max(sd.yaw_deg, 1e-9)] for e, sd in pairs])
    return [float(x) for x in (z <= 2.0).mean(axis=0)]


def _errors(valid_t: list[FrameScore]) -> dict:
    """Elements within tolerance, |error| mean and p95, and the 2-sigma calibration of valid results with a target."""
    out: dict = {}
    w = np.array([s.within for s in valid_t], dtype=float)
    out["within_tolerance_depth"], out["within_tolerance_offset"], out["within_tolerance_yaw"] = \
        (float(x) for x in w.mean(axis=0))
    out["within_tolerance_elements"] = float(w.mean())
    e = np.abs(np.array([[s.error.depth_mm, s.error.offset_mm, s.error.yaw_deg] for s in valid_t]))
    for i, k in enumerate(("depth_mm", "offset_mm", "yaw_deg")):
        out[f"mean_abs_{k}"] = float(e[:, i].mean())
        out[f"p95_abs_{k}"] = _pct(e[:, i], 95)
    sig = [(s.error, s.sigma) for s in valid_t if s.sigma is not None]
    if sig:
        out["within_2_sigma"] = within_2_sigma(sig)
        out["valid_with_sigma"] = len(sig)
    return out


def _latency(scores: list[FrameScore]) -> dict:
    """p50 and p99 of every stage's time, and of pose plus validity, ms."""
    out: dict = {}
    for k in sorted({k for s in scores for k in s.stage_ms}):
        vals = np.array([s.stage_ms[k] for s in scores if k in s.stage_ms])
        out[k] = {"p50": _pct(vals, 50), "p99": _pct(vals, 99)}
    pv = np.array([s.stage_ms.get("pose", 0.0) + s.stage_ms.get("validity", 0.0) for s in scores if "pose" in s.stage_ms])
    out["pose+validity"] = {"p50": _pct(pv, 50), "p99": _pct(pv, 99)}
    return out


def _refusals(env: list[FrameScore]) -> dict:
    """Why frames that should have come back valid did not: failed checks of the refused in-envelope frames
    (a frame may fail several), how many failed that check alone, and what refusing them cost."""
    refused = [s for s in env if not s.valid]
    checks: dict[str, int] = {}
    alone: dict[str, int] = {}
    for s in refused:
        for c in s.failed_checks:
            checks[c] = checks.get(c, 0) + 1
        if len(s.failed_checks) == 1:
            alone[s.failed_checks[0]] = alone.get(s.failed_checks[0], 0) + 1
    out: dict = {"refused_in_envelope": len(refused)}
    # A refused frame whose computed pose was within tolerance was lost availability; one outside it was a
    # refusal that saved a wrong answer. A validity that refused exactly the latter would reach the ceiling.
    out["refused_pose_within"] = sum(s.refused_within is True for s in refused)
    out["refused_pose_outside"] = sum(s.refused_within is False for s in refused)
    out["refused_no_pose"] = sum(s.refused_within is None for s in refused)
    out["availability_ceiling"] = (sum(s.valid and s.frame_within for s in env) + out["refused_pose_within"]) \
        / len(env) if env else math.nan
    out["refusals_by_check"] = dict(sorted(checks.items(), key=lambda kv: -kv[1]))
    out["refusals_by_sole_check"] = dict(sorted(alone.items(), key=lambda kv: -kv[1]))
    return out


def _wrong(s: FrameScore) -> dict:
    """A valid result that was wrong, with what it takes to look at it again (diagnostics, --predictions)."""
    out: dict = {"ref": s.ref, "carrier_type": s.carrier_type, "class": s.klass}
    if s.has_target and s.error is not None:
        out["true_depth_mm"] = s.true_depth_mm
        out["error"] = [s.error.depth_mm, s.error.offset_mm, s.error.yaw_deg]
        out["within"] = list(s.within) if s.within is not None else None
        if s.sigma is not None:
            out["sigma"] = [s.sigma.depth_mm, s.sigma.offset_mm, s.sigma.yaw_deg]
    return out


def group(scores: list[FrameScore], key: str) -> dict[str, list[FrameScore]]:
    out: dict[str, list[FrameScore]] = {}
    for s in scores:
        out.setdefault(getattr(s, key), []).append(s)
    return out


TARGET_DEPTH_MM = (800.0, 3000.0)
TARGET_SPAN = f"{TARGET_DEPTH_MM[0] / 1000:.1f}-{TARGET_DEPTH_MM[1] / 1000:.1f} m"  # "0.8-3.0 m", in row names


def by_image_size(scores: list[FrameScore]) -> dict[str, dict]:
    """Figures per camera resolution on the targets' frames (0.8-3.0 m), keyed "640x480 0.8-3.0 m",
    smallest first: what choosing a resolution at commissioning buys (empty with one resolution)."""
    lo, hi = TARGET_DEPTH_MM
    sizes = group([s for s in scores if lo <= s.ref_depth_mm <= hi and s.image_size], "image_size")
    if len(sizes) < 2:
        return {}

    def pixels(size: str) -> int:
        w, _, h = size.partition("x")
        return int(w) * int(h) if w.isdigit() and h.isdigit() else 0

    return {f"{k} {TARGET_SPAN}": summarise(v)
            for k, v in sorted(sizes.items(), key=lambda kv: pixels(kv[0]))}


def by_visibility(scores: list[FrameScore]) -> dict[str, dict]:
    """Figures on the targets' frames (0.8-3.0 m) with a target, split into "visible" (at least 90 % of
    it in view) and "occluded" (less): whether refusals come from distance or from something in front
    (empty when the dataset gives no visibility)."""
    lo, hi = TARGET_DEPTH_MM
    seen = [s for s in scores if s.has_target and lo <= s.ref_depth_mm <= hi and math.isfinite(s.visible_fraction)]
    if not seen:
        return {}
    parts = {f"visible {TARGET_SPAN}": [s for s in seen if s.visible_fraction >= VISIBLE_SHARE],
             f"occluded {TARGET_SPAN}": [s for s in seen if s.visible_fraction < VISIBLE_SHARE]}
    return {k: summarise(v) for k, v in parts.items() if v}


def by_type_in_targets(scores: list[FrameScore]) -> dict[str, dict]:
    """Figures per carrier type on the targets' frames (0.8-3.0 m), keyed "euro_pallet 0.8-3.0 m": the
    per-type availability target ("every carrier type"), which the all-depth ``by_type`` rows do not give."""
    lo, hi = TARGET_DEPTH_MM
    types = group([s for s in scores if lo <= s.ref_depth_mm <= hi], "carrier_type")
    return {f"{k} {TARGET_SPAN}": summarise(v) for k, v in sorted(types.items())}


def by_appearance(scores: list[FrameScore]) -> dict[str, dict]:
    """Figures on the targets' frames (0.8-3.0 m) with a target, per variant family and per look the
    dataset names ("family old_model 0.8-3.0 m"): the held-out-appearance rows (empty when it names none)."""
    lo, hi = TARGET_DEPTH_MM
    rows: dict[str, list[FrameScore]] = {}
    for s in scores:
        if s.has_target and lo <= s.ref_depth_mm <= hi:
            for name in s.appearance:
                rows.setdefault(f"{name} {TARGET_SPAN}", []).append(s)
    return {k: summarise(v) for k, v in sorted(rows.items())}


def _availability_targets(scores: list[FrameScore], allf: dict) -> list[tuple[str, bool, str]]:
    """Issue 19's availability targets: overall, every carrier type, near, and against the estimator's ceiling."""
    avail, ceiling = allf["availability"], allf["availability_ceiling"]
    res = [("availability >= 85 %", bool(avail >= 0.85), f"{avail:.2%} (estimator ceiling {ceiling:.2%})")]
    types = {k: summarise(v)["availability"] for k, v in sorted(group(scores, "carrier_type").items()) if k}
    types = {k: a for k, a in types.items() if not math.isnan(a)}
    if types:
        worst = min(types, key=types.get)
        res.append(("every carrier type >= 70 %", bool(types[worst] >= 0.70), f"lowest {worst} {types[worst]:.2%}"))
    near = [s for s in scores if s.bucket == "0.8-1.5 m"]
    if near:
        a = summarise(near)["availability"]
        res.append(("availability at 0.8-1.5 m >= 98 %", bool(a >= 0.98), f"{a:.2%}"))
    share = avail / ceiling if ceiling > 0 else math.nan
    res.append(("availability >= 90 % of the estimator's ceiling", bool(share >= 0.90), f"{share:.1%}"))
    return res


def targets(scores: list[FrameScore]) -> list[tuple[str, bool, str]]:
    """The issue's targets, on frames whose true (or, without a target, expected) depth is 0.8-3.0 m."""
    lo, hi = TARGET_DEPTH_MM
    scores = [s for s in scores if lo <= s.ref_depth_mm <= hi]
    res = []
    for k, ss in group(scores, "klass").items():
        if k == NO_CARRIER:
            continue
        s = summarise(ss)
        v = s["within_tolerance_frames"]
        res.append((f"within tolerance among valid, {k} >= 99.5 %", bool(v >= 0.995), f"{v:.2%}"))
    allf = summarise(scores)
    res += _availability_targets(scores, allf)
    res.append(("false-valid <= 0.2 %", bool(allf["false_valid_rate"] <= 0.002), f"{allf['false_valid_rate']:.2%}"))
    nc = allf["no_carrier_not_valid"]
    res.append(("no-carrier frames never valid", bool(nc == 1.0) if not math.isnan(nc) else False,
                "no such frames" if math.isnan(nc) else f"{nc:.2%} not valid"))
    near = [s for s in scores if s.bucket == "0.8-1.5 m"]
    if near:
        sn = summarise(near)
        for k, lim, unit in (("depth_mm", 2.0, "mm"), ("offset_mm", 4.0, "mm"), ("yaw_deg", 0.25, "deg")):
            m = sn.get(f"mean_abs_{k}", math.nan)
            res.append((f"mean |{k.split('_')[0]} error| at 0.8-1.5 m <= {lim:g} {unit}", bool(m <= lim), f"{m:.3g} {unit}"))
    p99 = allf["latency_ms"]["pose+validity"]["p99"]
    res.append(("pose + validity p99 <= 3 ms", bool(p99 <= 3.0), f"{p99:.2f} ms"))
    return res
