"""Prometheus text exposition (format 0.0.4), rendered from the service's statistics.

Written by hand rather than with prometheus_client: a dozen series do not
justify a dependency, and rendering happens only when /metrics is scraped.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

from appliance.diagnostics.stats import ServiceStats

CONTENT_TYPE = "text/plain; version=0.0.4; charset=utf-8"


def _labels(**labels: str) -> str:
    if not labels:
        return ""
    inner = ",".join(f'{k}="{_escape(v)}"' for k, v in labels.items())
    return "{" + inner + "}"


def _escape(value: str) -> str:
    return value.replace("\\", "\\\\").replace("\n", "\\n").replace('"', '\\"')


def render(stats: ServiceStats, status: Mapping[str, Any]) -> str:
    """The metrics page. ``status`` is the service's status snapshot (see Service.status)."""
    lines: list[str] = []

    def metric(name: str, kind: str, help_text: str, samples: list[tuple[str, float]]) -> None:
        lines.append(f"# HELP {name} {help_text}")
        lines.append(f"# TYPE {name} {kind}")
        for labels, value in samples:
            lines.append(f"{name}{labels} {_num(value)}")

    camera = status.get("camera", {})
    plc = status.get("plc", {})
    metric("carrier_appliance_ready", "gauge", "1 while READY is set (camera streaming, model loaded).",
           [("", 1.0 if status.get("ready") else 0.0)])
    metric("carrier_appliance_plc_connected", "gauge", "1 while the PLC link is up.",
           [(_labels(plugin=str(plc.get("plugin", ""))), 1.0 if plc.get("connected") else 0.0)])
    metric("carrier_appliance_camera_streaming", "gauge", "1 while camera frames arrive.",
           [(_labels(plugin=str(camera.get("plugin", ""))), 1.0 if camera.get("streaming") else 0.0)])
    metric("carrier_appliance_camera_frames_total", "counter", "Camera frames received.",
           [("", float(camera.get("frames", 0)))])
    metric("carrier_appliance_camera_faults_total", "counter", "Times the camera stopped delivering frames.",
           [("", float(camera.get("faults", 0)))])
    metric("carrier_appliance_requests_total", "counter", "PLC requests answered (continuous frames not counted).",
           [("", float(stats.requests_total))])
    metric("carrier_appliance_continuous_results_total", "counter",
           "Results written in continuous mode after the first one of a request.",
           [("", float(stats.continuous_frames_total))])
    metric("carrier_appliance_results_total", "counter", "Results written, by result code.",
           [(_labels(code=code), float(n)) for code, n in stats.results_by_code.items()])

    name = "carrier_appliance_processing_ms"
    lines.append(f"# HELP {name} Capture-complete to result-written time, milliseconds.")
    lines.append(f"# TYPE {name} histogram")
    for bound, count in stats.processing_hist.cumulative():
        lines.append(f"{name}_bucket{_labels(le=bound)} {count}")
    lines.append(f"{name}_sum {_num(stats.processing_hist.total)}")
    lines.append(f"{name}_count {stats.processing_hist.n}")

    metric("carrier_appliance_stage_ms_sum", "counter", "Time spent per pipeline stage, milliseconds.",
           [(_labels(stage=s), v) for s, v in sorted(stats.stage_sum_ms.items())])
    metric("carrier_appliance_stage_runs_total", "counter", "Pipeline stage runs.",
           [(_labels(stage=s), float(v)) for s, v in sorted(stats.stage_count.items())])
    metric("carrier_appliance_images_written_total", "counter", "Annotated diagnostic images written.",
           [("", float(stats.images_written))])
    metric("carrier_appliance_images_dropped_total", "counter",
           "Annotated images skipped because the writer was still busy.", [("", float(stats.images_dropped))])
    metric("carrier_appliance_uptime_seconds", "gauge", "Seconds since the service started.",
           [("", stats.uptime_s())])
    return "\n".join(lines) + "\n"


def _num(value: float) -> str:
    value = float(value)
    if math.isfinite(value) and value == int(value):
        return str(int(value))
    return repr(value) if math.isfinite(value) else ("NaN" if math.isnan(value) else ("+Inf" if value > 0 else "-Inf"))
