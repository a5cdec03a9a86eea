"""Multi-frame single requests (``pipeline.frames_per_request``): a standing vehicle's next frames fused.

A single request answered from one frame can fuse the next frames as well when the vehicle stands
still. That is never assumed: the frames are fused with a motion model that does not move
(``STANDING``), so a frame whose pose moved beyond its noise fails the gate, and the request is
then answered from the newest frame alone. Each extra frame costs a frame period (or a pipeline
run, when that is slower) of latency.
"""

from __future__ import annotations

from collections.abc import Awaitable, Callable
from dataclasses import dataclass
from typing import Any

from appliance.catalogue import Catalogue
from appliance.domain import DetectionRequest, DetectionResult, Pose, RGBDFrame
from appliance.tracking.kalman import MotionNoise
from appliance.tracking.settings import TrackingSettings
from appliance.tracking.tracker import ApproachTracker, Fused

# A vehicle that does not move at all: any motion of the carrier in its frame fails the gate.
STANDING = MotionNoise(accel_mm_s2=1e-3, yaw_accel_rad_s2=1e-6, speed_mm_s=1e-3, yaw_rate_rad_s=1e-6)

# (frame, hint) -> (the frame's own result, the pose it computed, its checks' tail factors: see
# appliance.tracking.path.tail_factors): the pipeline, traced.
Process = Callable[[RGBDFrame, Any], Awaitable[tuple[DetectionResult, Pose | None, Pose | None]]]
# previous frame -> the next frame captured after it, or None when none came in time.
NextFrame = Callable[[RGBDFrame], Awaitable[RGBDFrame | None]]


@dataclass(slots=True)
class StandingAnswer:
    result: DetectionResult   # what the PLC gets
    frame: RGBDFrame          # the newest frame used (frame_age_ms is its age)
    raw_pose: Pose | None     # the pose the pipeline computed on that frame
    frames: int               # frames looked at
    moved: bool               # a frame moved beyond noise: answered from the newest frame alone
    fused_valid: bool


class StandingFusion:
    def __init__(self, settings: TrackingSettings, catalogue: Catalogue, envelope, frames: int) -> None:
        self.frames = frames
        self.tracker = ApproachTracker(settings, catalogue, envelope, motion=STANDING)

    async def answer(self, request: DetectionRequest, frame: RGBDFrame, result: DetectionResult,
                     raw_pose: Pose | None, next_frame: NextFrame, process: Process,
                     tails: Pose | None = None) -> StandingAnswer:
        """Fuse ``frame`` (already processed: ``result``, ``raw_pose``, ``tails``) and the next frames of this
        request; each frame is weighed as widely as its own checks judge it, as in the continuous path."""
        self.tracker.end()
        fused = self.tracker.update(request, frame.timestamp_s, result, raw_pose, tails)
        seen = 1
        while seen < self.frames:
            nxt = await next_frame(frame)
            if nxt is None:
                break
            hint = result.landmarks.points if result.landmarks is not None else None
            frame = nxt
            result, raw_pose, tails = await process(frame, hint)
            seen += 1
            fused = self.tracker.update(request, frame.timestamp_s, result, raw_pose, tails)
            if _moved(fused):
                return StandingAnswer(result, frame, raw_pose, seen, True, False)
        return StandingAnswer(fused.result, frame, raw_pose, seen, False, fused.fused_valid)


def _moved(fused: Fused) -> bool:
    """The frame disagreed with a carrier that does not move relative to the vehicle."""
    return fused.event in ("rejected", "reset")
