"""The continuous path: one frame of a continuous request -> pipeline -> tracker -> result.

The service runs ``ContinuousPath.process`` in its pipeline thread for every frame of a
continuous request, and ``eval-approach`` replays recordings through the same object, so what
is measured is what runs on the vehicle.
"""

from __future__ import annotations

import dataclasses
import time
from typing import Any

import numpy as np

from appliance.domain import DetectionRequest, Pose, RGBDFrame
from appliance.geometry import RigidTransform
from appliance.pose.checks import inlier_band_widening, plane_multiplier, yaw_multiplier
from appliance.tracking.tracker import ApproachTracker, Fused


def tail_factors(evidence: Any, sigmas: float) -> Pose | None:
    """How much wider than ``sigmas`` one-sigmas the frame's own depth and yaw checks take the random part
    of its sigma (Student-t tails of a plane resting on few noise clusters, and the noise its inlier band cut
    off); None without a plane fit."""
    plane = getattr(evidence, "plane", None)
    fit = getattr(plane, "fit", None)
    if fit is None:
        return None
    band = inlier_band_widening(plane)
    return Pose(band * plane_multiplier(fit, sigmas) / sigmas, 1.0, band * yaw_multiplier(fit, sigmas) / sigmas)


def trace_tails(pipeline: Any, trace: Any) -> Pose | None:
    """``tail_factors`` of a traced pipeline run, with the pipeline's own validity settings (None without)."""
    validity = getattr(pipeline, "validity", None)
    return tail_factors(trace.estimate, validity.uncertainty_sigmas) if validity is not None else None


class ContinuousPath:
    def __init__(self, pipeline: Any, tracker: ApproachTracker) -> None:
        self.pipeline = pipeline
        self.tracker = tracker
        self.last: Fused | None = None  # the newest frame's decision (eval-approach, tests)
        self.last_cpu_ms = 0.0          # CPU time of the newest frame's fusion

    def process(self, frame: RGBDFrame, request: DetectionRequest, vehicle_from_camera: RigidTransform | None = None,
                hint: np.ndarray | None = None) -> Fused:
        """This frame's result for ``request``, fused with the earlier frames of its track (blocking)."""
        start_cpu = time.thread_time_ns()
        trace = self.pipeline.process_traced(frame, request, vehicle_from_camera, hint)
        t0, c0 = time.perf_counter(), time.thread_time_ns()
        tails = trace_tails(self.pipeline, trace)
        fused = self.tracker.update(request, frame.timestamp_s, trace.result, trace.raw_pose, tails)
        end_cpu = time.thread_time_ns()
        self.last_cpu_ms = (end_cpu - c0) / 1e6  # without the waits of a loaded machine
        # CPU times say what the work costs whatever the machine's load (bench --continuous prints them);
        # the thread's excludes the detector's own worker threads, which the process total includes.
        stage = {**fused.result.stage_ms, "tracking": (time.perf_counter() - t0) * 1000.0,
                 "tracking_cpu": self.last_cpu_ms, "thread_cpu": (end_cpu - start_cpu) / 1e6}
        fused.result = dataclasses.replace(fused.result, stage_ms=stage)
        fused.raw_pose = trace.raw_pose
        self.last = fused
        return fused
