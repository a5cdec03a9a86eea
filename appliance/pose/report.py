"""Printing and plotting of eval's summary (tables side by side with the study's)."""

from __future__ import annotations

import math
from pathlib import Path

from appliance.pose import scoring


def _f(x: float, fmt: str = ".2f") -> str:
    return "-" if x is None or (isinstance(x, float) and math.isnan(x)) else format(x, fmt)


def _p(x: float) -> str:
    return "-" if x is None or (isinstance(x, float) and math.isnan(x)) else f"{x:.1%}"


_HEAD = (f"{'group':<18}{'frames':>7}{'avail':>8}{'in-tol':>8}{'elem':>7}{'false-v':>8}{'no-car ok':>10}"
         f"{'depth mm':>16}{'offset mm':>16}{'yaw deg':>14}{'p+v p99':>9}")


def _row(name: str, s: dict) -> str:
    def mp(k: str, fmt: str) -> str:
        return f"{_f(s.get('mean_abs_' + k, math.nan), fmt)}/{_f(s.get('p95_abs_' + k, math.nan), fmt)}"

    lat = s["latency_ms"].get("pose+validity", {}).get("p99", math.nan)
    return (f"{name:<18}{s['frames']:>7}{_p(s['availability']):>8}{_p(s['within_tolerance_frames']):>8}"
            f"{_p(s.get('within_tolerance_elements', math.nan)):>7}{_p(s['false_valid_rate']):>8}"
            f"{_p(s['no_carrier_not_valid']):>10}{mp('depth_mm', '.2f'):>16}{mp('offset_mm', '.2f'):>16}"
            f"{mp('yaw_deg', '.3f'):>14}{_f(lat):>9}")


def print_report(summary: dict, methods: list[str]) -> None:
    print(f"eval {summary['dataset']}" + (f" split {summary['split']}" if summary.get("split") else "")
          + f": {summary['frames']} frames")
    print("columns: avail = valid share of frames whose target lies in the envelope; in-tol / elem = frames / pose "
          "elements within tolerance among valid results; false-v = valid but wrong (out of tolerance or no target) "
          "among all frames; no-car ok = no-carrier frames not valid; errors mean/p95 of |found - true| among valid; "
          "p+v p99 = pose + validity latency, ms")
    for m in methods:
        _print_method(m, summary["methods"][m])
    print()
    _print_side_by_side(summary, methods)


def _print_method(m: str, ms: dict) -> None:
    """One method's table, latencies and result codes (ours also: refusals, calibration, targets)."""
    title = "OURS" if m == "ours" else "STUDY'S METHOD (reimplemented)"
    print()
    print(f"== {title} -- landmarks: {ms['landmarks']}")
    if "ORACLE" in ms["landmarks"]:
        print("   ** ORACLE LANDMARKS, not the product: these figures test pose and validity in isolation **")
    print(_HEAD)
    print(_row("all", ms["all"]))
    for section in ("by_class", "by_type", "by_depth", "by_type_in_targets", "by_image_size", "by_visibility",
                    "by_appearance"):
        for k, s in ms.get(section, {}).items():
            print(_row(k, s))
    lat = ms["all"]["latency_ms"]
    print("latency ms (p50/p99): " + ", ".join(f"{k} {_f(v['p50'])}/{_f(v['p99'])}" for k, v in lat.items()))
    codes = ms["all"]["result_codes"]
    print("result codes: " + ", ".join(f"{k} {v}" for k, v in sorted(codes.items())))
    if m != "ours":
        return
    _print_refusals(ms["all"])
    for line in coverage_lines(ms):
        print(line)
    for line in false_valid_lines(ms["all"]):
        print(line)
    print("targets (frames at 0.8-3.0 m):")
    for t in ms["targets"]:
        print(f"  [{'met' if t['met'] else 'NOT MET'}] {t['target']}: {t['measured']}")


def _print_refusals(a: dict) -> None:
    """Why frames whose target is in the envelope were refused, and what refusing them cost."""
    refused = a.get("refused_in_envelope", 0)
    if not refused:
        return
    by, sole = a["refusals_by_check"], a["refusals_by_sole_check"]
    print(f"refused although the target is in the envelope: {refused} frames; failed checks (a frame may "
          f"fail several): " + (", ".join(f"{k} {v}" for k, v in by.items()) or "none (no pose)")
          + ("; the only failed check: " + ", ".join(f"{k} {v}" for k, v in sole.items()) if sole else ""))
    print(f"  their computed pose was within tolerance for {a['refused_pose_within']}, outside it for "
          f"{a['refused_pose_outside']}, none for {a['refused_no_pose']}; availability ceiling "
          f"{_p(a['availability_ceiling'])} (in-envelope frames whose pose was within tolerance, valid or "
          f"not: what a validity that refused only wrong poses would give)")


def _print_side_by_side(summary: dict, methods: list[str]) -> None:
    """Mean errors and elements within tolerance per perturbation class, beside the study's published ones."""
    print("== side by side: mean |error| depth mm / offset mm / yaw deg, and pose elements within tolerance")
    print(f"{'class':<10}" + "".join(f"{h:>34}" for h in ["study (published)"] + [
        "ours" if m == "ours" else "study method (ours re-run)" for m in methods]))
    for k in scoring.CLASSES:
        st = scoring.STUDY.get(k)
        cells = [f"{st['depth_mm']:.2f} / {st['offset_mm']:.2f} / {st['yaw_deg']:.2f}  {st['elements_within']:.1%}"
                 if st else "-"]
        for m in methods:
            s = summary["methods"][m]["by_class"].get(k)
            if not s or "mean_abs_depth_mm" not in s:
                cells.append("-")
                continue
            cells.append(f"{s['mean_abs_depth_mm']:.2f} / {s['mean_abs_offset_mm']:.2f} / {s['mean_abs_yaw_deg']:.2f}"
                         f"  {_p(s['within_tolerance_elements'])}")
        print(f"{k:<10}" + "".join(f"{c:>34}" for c in cells))
    print(f"study timing: positioning {scoring.STUDY_POSITIONING_MS} ms, whole approach {scoring.STUDY_TOTAL_MS} ms "
          "per frame (its hardware)")


def coverage_lines(ms: dict) -> list[str]:
    """The 2-sigma coverage of depth, offset and yaw errors: of valid results and of every pose computed
    (valid or refused), in all and per carrier type; the uncertainty checks are honest where both lie
    near 95 % (the target band is 90-98 %)."""
    def cell(s: dict, key: str, n_key: str) -> str:
        cov = s.get(key)
        if not cov:
            return f"{'-':>23}"
        n = s[n_key]
        return f"{' / '.join(f'{100 * x:.1f}' for x in cov):>17} {f'({n})':>5}"

    groups = [("all", ms["all"])] + list(ms.get("by_type", {}).items())
    if not any(s.get("within_2_sigma_estimated") for _, s in groups):
        return []
    lines = ["uncertainty check: % of |error| <= 2 sigma, depth / offset / yaw (95.4 % if the sigmas are honest; "
             "target 90-98 %)",
             f"  {'group':<18}{'valid results (n)':>22}  {'all estimated poses (n)':>24}"]
    for name, s in groups:
        lines.append(f"  {name:<18}{cell(s, 'within_2_sigma', 'valid_with_sigma')}  {cell(s, 'within_2_sigma_estimated', 'estimated_with_sigma'):>24}")
    return lines


def false_valid_lines(summary: dict, limit: int = 20) -> list[str]:
    """The valid results that were wrong, one line each (at most ``limit``), to look them up again."""
    frames = summary.get("false_valid_frames") or []
    if not frames:
        return []
    lines = [f"valid but wrong: {len(frames)} frame(s) (split/scene/image; error found - true, and the reported "
             f"one-sigma uncertainty)"]
    for f in frames[:limit]:
        if "error" not in f:
            lines.append(f"  {f['ref']} {f['carrier_type']}: valid without a carrier")
            continue
        e, sg = f["error"], f.get("sigma")
        unc = f" (sigma {sg[0]:.1f} mm, {sg[1]:.1f} mm, {sg[2]:.2f} deg)" if sg else ""
        lines.append(f"  {f['ref']} {f['carrier_type']} at {f['true_depth_mm'] / 1000:.2f} m, {f['class']}: "
                     f"{e[0]:+.1f} mm, {e[1]:+.1f} mm, {e[2]:+.2f} deg{unc}")
    if len(frames) > limit:
        lines.append(f"  ... and {len(frames) - limit} more (--json lists them all)")
    return lines


def print_sweep(setting: str, current: object, per_value: dict[str, dict]) -> None:
    """Availability against false-valid rate for each value of one validity setting (eval --sweep)."""
    lo, hi = scoring.TARGET_DEPTH_MM
    print(f"\n== sweep of validity.{setting} (ours, frames at {lo / 1000:.1f}-{hi / 1000:.1f} m; configured: {current})")
    print(f"{'value':>10} {'avail':>8} {'false-valid':>17} {'in-tol':>8} {'no-car ok':>10}  most frequent refusals")
    for label, s in per_value.items():
        refusals = ", ".join(f"{k} {v}" for k, v in list(s["refusals_by_check"].items())[:5])
        print(f"{label:>10} {_p(s['availability']):>8} {s['false_valid']:>6} ({_f(100 * s['false_valid_rate'], '.2f'):>6} %) "
              f"{_p(s['within_tolerance_frames']):>8} {_p(s['no_carrier_not_valid']):>10}  {refusals}")
    print("false-valid: valid but out of tolerance, or valid without a carrier, among all frames of the range")


def plots(scores: dict[str, list[scoring.FrameScore]], out_dir: Path, labels: dict[str, str]) -> list[Path]:
    """error_vs_distance.png and error_vs_yaw.png: |error| of valid results per method."""
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError as exc:
        from appliance.errors import PluginUnavailable

        raise PluginUnavailable("--plots needs matplotlib (pip install 'carrier-appliance[test]')") from exc
    out_dir.mkdir(parents=True, exist_ok=True)
    written = []
    for name, xkey, xlabel in (("error_vs_distance.png", "true_depth_mm", "true depth (mm)"),
                               ("error_vs_yaw.png", "true_yaw_deg", "true yaw (deg)")):
        fig, axes = plt.subplots(1, 3, figsize=(15, 4.2))
        for m, ss in scores.items():
            pts = [s for s in ss if s.error is not None]
            x = [getattr(s, xkey) for s in pts]
            for ax, (attr, unit) in zip(axes, (("depth_mm", "mm"), ("offset_mm", "mm"), ("yaw_deg", "deg"))):
                ax.scatter(x, [abs(getattr(s.error, attr)) for s in pts], s=6, alpha=0.6,
                           label=f"{m}: {labels.get(m, '')}"[:60])
                ax.set_xlabel(xlabel)
                ax.set_ylabel(f"|{attr.split('_')[0]} error| ({unit})")
                ax.set_yscale("log")
                ax.grid(True, alpha=0.3)
        if xkey == "true_depth_mm":
            import numpy as np

            d = np.linspace(800, 3000, 50)
            for ax in axes[:2]:
                ax.plot(d, d * 0.01, "k--", lw=1, label="tolerance (1 % of depth)")
            axes[2].axhline(1.0, color="k", ls="--", lw=1, label="tolerance (1 deg)")
        axes[0].legend(fontsize=7)
        fig.suptitle("valid results only")
        fig.tight_layout()
        path = out_dir / name
        fig.savefig(path, dpi=110)
        plt.close(fig)
        written.append(path)
    return written
