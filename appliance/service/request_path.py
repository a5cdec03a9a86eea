"""The request path: one request (or one continuous update) from its arrival to its result.

``detect`` is what the PLC exchange calls:

1. a fault the health watcher knows of (no model, pipeline down, camera down) is the answer at once;
2. the request is logged beside a recording, once per request;
3. where the corners were a moment ago becomes the detector's hint: the last valid result of this
   continuous request, or the newest frame on hand, located while the frame to answer from is awaited;
4. the first frame captured after the arrival is taken; a camera blind in depth there is CAMERA_FAULT,
   never NO_CARRIER;
5. the pipeline answers in its thread: a continuous update through the tracker (appliance.tracking),
   a single request on one frame, fused with the next ones while the vehicle stands
   (``pipeline.frames_per_request``);
6. the result is remembered (the next hint), counted, imaged, logged and shown to the observer.
"""

from __future__ import annotations

import asyncio
import dataclasses
import logging
import time
from collections.abc import Callable
from typing import TYPE_CHECKING, Any

from appliance.camera import CameraSource
from appliance.catalogue import Catalogue
from appliance.config import AppConfig
from appliance.depth_coverage import BlindDepthWatch
from appliance.diagnostics.images import AnnotatedImageRing, ImageJob
from appliance.diagnostics.stats import ServiceStats
from appliance.domain import DetectionRequest, DetectionResult, Pose, ResultCode, RGBDFrame
from appliance.errors import OperationError, OperationTimeout
from appliance.frame_hub import FrameHub
from appliance.geometry import RigidTransform
from appliance.service.health import HealthWatcher
from appliance.service.pipeline_worker import PipelineWorker

if TYPE_CHECKING:
    from appliance.pipeline import PerceptionPipeline
    from appliance.recording import RequestLog

log = logging.getLogger(__name__)

# A frame at most this old when a request arrives, or the last valid continuous result at most this old,
# tells the detector where to look first (Pipeline.locate / hint); the answer still comes from the new frame.
HINT_MAX_AGE_S = 0.25

# (request, result, frame or None, arrived_s) after every result, for the demo, bench and tests.
ResultObserver = Callable[[DetectionRequest, DetectionResult, RGBDFrame | None, float], None]


class RequestPath:
    def __init__(self, config: AppConfig, catalogue: Catalogue, camera: CameraSource, hub: FrameHub,
                 worker: PipelineWorker, watcher: HealthWatcher, stats: ServiceStats,
                 images: AnnotatedImageRing | None, vehicle_from_camera: RigidTransform, *,
                 request_log: RequestLog | None = None, observer: ResultObserver | None = None) -> None:
        self.config = config
        self.catalogue = catalogue
        self.camera = camera
        self.hub = hub
        self.worker = worker
        self.watcher = watcher
        self.stats = stats
        self.images = images
        self.vehicle_from_camera = vehicle_from_camera
        self.request_log = request_log
        self.observer = observer
        self.depth_watch = BlindDepthWatch()
        self.continuous = self._continuous_path()
        self.standing = self._standing_fusion()
        self._track: tuple[tuple[int, int], float, Any] | None = None  # (request key, frame time, corner pixels)
        self._last_recorded_id: int | None = None
        self._last_logged_id: int | None = None

    def use_pipeline(self, pipeline: PerceptionPipeline) -> None:
        """Serve with ``pipeline`` from the next request on (a model reload)."""
        self.worker.pipeline = pipeline
        if self.continuous is not None:  # the track goes on with the new model's frames
            self.continuous.pipeline = pipeline
        self._track = None  # corners found by the old model are no hint for the new one

    async def detect(self, request: DetectionRequest, arrived_s: float) -> DetectionResult:
        """Answer one request (or one continuous update) from a frame captured after ``arrived_s``."""
        fault = self.watcher.fault()
        if fault is not None:
            why = self.hub.last_error if fault is ResultCode.CAMERA_FAULT and self.hub.last_error \
                else "appliance cannot serve"
            return self._finish(request, DetectionResult(fault, detail=why), None, arrived_s)
        self._log_request_once(request, arrived_s)
        hint, locating = self._hint(request, arrived_s)
        locate_ms = 0.0
        try:
            frame = await self.hub.frame_after(arrived_s, self.config.timeouts.camera_frame_timeout_ms / 1000.0)
        except (OperationTimeout, OperationError) as exc:
            return self._finish(request, DetectionResult(ResultCode.CAMERA_FAULT, detail=str(exc)), None, arrived_s)
        finally:
            if locating is not None:  # it ran while we waited for the frame; it never raises
                hint, locate_ms = await locating
        vfc = frame.vehicle_from_camera or self.vehicle_from_camera
        env = self.config.envelope
        blind = self.depth_watch.check(frame, self.catalogue.by_code(request.carrier_type), request.expected, vfc,
                                       env.depth_mm, env.offset_mm)
        if blind is not None:  # never NO_CARRIER from a camera that cannot see depth
            result = DetectionResult(ResultCode.CAMERA_FAULT, detail=blind)
            self._remember(request, result, frame)
            return self._finish(request, result, frame, arrived_s, vfc)
        result, frame, raw_pose = await self._answer(request, frame, vfc, hint)
        if result.code is ResultCode.INTERNAL_ERROR:
            self.watcher.pipeline_failed(request, result)
        else:
            self.watcher.pipeline_answered()
            age_ms = (time.monotonic() - frame.timestamp_s) * 1000.0
            stage_ms = result.stage_ms if locating is None else {**result.stage_ms, "locate": locate_ms}
            result = dataclasses.replace(result, processing_ms=age_ms, frame_age_ms=age_ms, stage_ms=stage_ms)
        self._remember(request, result, frame)
        return self._finish(request, result, frame, arrived_s, vfc, raw_pose)

    async def _answer(self, request: DetectionRequest, frame: RGBDFrame, vfc: RigidTransform,
                      hint: Any) -> tuple[DetectionResult, RGBDFrame, Pose | None]:
        """The pipeline's result, the frame it is from and the pose computed (valid or not); never raises."""
        try:
            if request.continuous and self.continuous is not None:  # fused with the request's earlier frames
                fused = await self.worker.call(self.continuous.process, frame, request, vfc, hint)
                return fused.result, frame, fused.raw_pose
            trace = await self.worker.call(self.worker.pipeline.process_traced, frame, request, vfc, hint)
            if self.standing is not None and not request.continuous:  # pipeline.frames_per_request
                return await self._fuse_standing(request, frame, trace, vfc)
            return trace.result, frame, trace.raw_pose
        except Exception as exc:  # the pipeline should answer, not raise; if it does, this request gets it
            log.debug("pipeline raised", exc_info=True)
            result = DetectionResult(ResultCode.INTERNAL_ERROR, detail=f"pipeline: {type(exc).__name__}: {exc}")
            return result, frame, None

    def _continuous_path(self) -> Any:
        """The tracker of continuous requests (appliance.tracking), when on and the pipeline traces its poses."""
        if not self.config.tracking.enabled or not self.worker.pipeline.traces_raw_pose:
            return None
        from appliance.tracking.path import ContinuousPath
        from appliance.tracking.tracker import ApproachTracker

        tracker = ApproachTracker(self.config.tracking, self.catalogue, self.config.envelope)
        return ContinuousPath(self.worker.pipeline, tracker)

    def _standing_fusion(self) -> Any:
        """The fusion of a single request's next frames (pipeline.frames_per_request > 1), when the pipeline traces."""
        frames = self.config.pipeline.frames_per_request
        if frames <= 1 or not self.worker.pipeline.traces_raw_pose:
            return None
        from appliance.tracking.standing import StandingFusion

        return StandingFusion(self.config.tracking, self.catalogue, self.config.envelope, frames)

    async def _fuse_standing(self, request: DetectionRequest, frame: RGBDFrame, trace: Any,
                             vfc: RigidTransform) -> tuple[DetectionResult, RGBDFrame, Any]:
        """A single request's next frames fused with its first while they show the vehicle standing still."""
        from appliance.tracking.path import trace_tails

        timeout_s = self.config.timeouts.camera_frame_timeout_ms / 1000.0

        async def next_frame(prev: RGBDFrame) -> RGBDFrame | None:
            try:
                return await self.hub.frame_after(prev.timestamp_s, timeout_s)
            except (OperationTimeout, OperationError):
                return None  # answer from the frames on hand

        async def process(f: RGBDFrame, hint: Any) -> tuple[DetectionResult, Any, Any]:
            pipeline = self.worker.pipeline
            t = await self.worker.call(pipeline.process_traced, f, request, f.vehicle_from_camera or vfc,
                                       hint if pipeline.uses_hint else None)
            return t.result, t.raw_pose, trace_tails(pipeline, t)

        answer = await self.standing.answer(request, frame, trace.result, trace.raw_pose, next_frame, process,
                                            trace_tails(self.worker.pipeline, trace))
        return answer.result, answer.frame, answer.raw_pose

    def _hint(self, request: DetectionRequest, arrived_s: float) -> tuple[Any, asyncio.Future | None]:
        """Where the detector should look first: the corners of the last valid result of this continuous
        request, else (located now, in the pipeline thread, while the frame to answer from is awaited)
        those in the newest frame on hand, when either is recent."""
        if not self.worker.pipeline.uses_hint:
            return None, None
        key = (request.request_id, request.carrier_type)
        if request.continuous and self._track is not None and self._track[0] == key \
                and arrived_s - self._track[1] <= HINT_MAX_AGE_S:
            return self._track[2], None
        latest = self.hub.latest
        if latest is None or arrived_s - latest.timestamp_s > HINT_MAX_AGE_S:
            return None, None
        vfc = latest.vehicle_from_camera or self.vehicle_from_camera
        return None, self.worker.call_soon(self._locate, latest, request, vfc)

    def _locate(self, frame: RGBDFrame, request: DetectionRequest, vfc: RigidTransform) -> tuple[Any, float]:
        t0 = time.perf_counter()
        try:
            points = self.worker.pipeline.locate(frame, request, vfc)
        except Exception:  # a hint only: never let it fail the request
            log.debug("locate raised", exc_info=True)
            points = None
        return points, (time.perf_counter() - t0) * 1000.0

    def _remember(self, request: DetectionRequest, result: DetectionResult, frame: RGBDFrame) -> None:
        if result.valid and result.landmarks is not None:
            self._track = ((request.request_id, request.carrier_type), frame.timestamp_s, result.landmarks.points)
        else:
            self._track = None

    def _log_request_once(self, request: DetectionRequest, arrived_s: float) -> None:
        """Each request once (not each continuous update) in the log beside a recording, when there is one."""
        request_log = self.request_log or self.camera.request_log  # a camera that records has one
        if request_log is None or request.request_id == self._last_logged_id:
            return
        self._last_logged_id = request.request_id
        # The log writes and flushes a line: do it in the pipeline thread, in order, off the loop.
        self.worker.submit(_log_request, request_log, request, arrived_s)

    def _finish(self, request: DetectionRequest, result: DetectionResult, frame: RGBDFrame | None,
                arrived_s: float, vfc: RigidTransform | None = None, raw_pose: Pose | None = None) -> DetectionResult:
        new = request.request_id != self._last_recorded_id or not request.continuous
        self._last_recorded_id = request.request_id
        image = None
        if self.images is not None and frame is not None:
            image = self.images.submit(ImageJob(frame, request, result, self.catalogue.by_code(request.carrier_type),
                                                vfc or self.vehicle_from_camera, envelope=self.config.envelope,
                                                raw_pose=raw_pose))
        self.stats.record(request, result, image)
        if new or not result.valid:
            log.info("request %d type %d -> %s%s", request.request_id, request.carrier_type, result.code.name,
                     f" ({result.detail})" if result.detail and not result.valid else "")
        if self.observer is not None:
            self.observer(request, result, frame, arrived_s)
        return result


def _log_request(request_log: RequestLog, request: DetectionRequest, arrived_s: float) -> None:
    try:
        request_log.log(request, arrived_s)
    except Exception as exc:  # a full disk must not stop the appliance from answering
        log.warning("request log: %s", exc)
