"""The health watcher: whether the appliance can serve (READY), and what it does about it.

``fault()`` is what the PLC exchange polls for READY: INTERNAL_ERROR until the model is loaded
and while the pipeline keeps failing, CAMERA_FAULT while the camera does not stream. ``run()``
ticks about once a second: it warms the model up on a camera that came after start-up, probes a
failed pipeline until an inference succeeds again, follows the state in the systemd status line,
and feeds the systemd watchdog while the PLC exchange's heartbeat advances.
"""

from __future__ import annotations

import asyncio
import logging
import time
from collections.abc import Callable

from appliance.catalogue import Catalogue
from appliance.config import AppConfig
from appliance.domain import DetectionRequest, DetectionResult, Pose, ResultCode, RGBDFrame
from appliance.errors import InitialisationError
from appliance.frame_hub import FrameHub
from appliance.geometry import RigidTransform
from appliance.service.pipeline_worker import PipelineWorker
from appliance.service.state import ServiceState
from appliance.systemd_notify import SystemdNotifier

log = logging.getLogger(__name__)

# A pipeline that raises this many times in a row counts as down (INTERNAL_ERROR, READY clear).
PIPELINE_FAILURES_DOWN = 3
PIPELINE_PROBE_INTERVAL_S = 2.0
WARMUP_RUNS = 3
STATUS_SUMMARY_INTERVAL_S = 60.0


class HealthWatcher:
    def __init__(self, config: AppConfig, catalogue: Catalogue, hub: FrameHub, worker: PipelineWorker,
                 state: ServiceState, notifier: SystemdNotifier, vehicle_from_camera: RigidTransform, *,
                 status_text: Callable[[], str], plc_heartbeat: Callable[[], int]) -> None:
        self.config = config
        self.catalogue = catalogue
        self.hub = hub
        self.worker = worker
        self.state = state
        self.notifier = notifier
        self.vehicle_from_camera = vehicle_from_camera
        self._status_text = status_text
        self._plc_heartbeat = plc_heartbeat  # advances every 100 ms while the PLC exchange runs

    def fault(self) -> ResultCode | None:
        """None when the appliance can serve, else the code requests get at once (polled by the exchange)."""
        if not self.state.model_ready or self.state.pipeline_down:
            return ResultCode.INTERNAL_ERROR
        if not self.hub.streaming:
            return ResultCode.CAMERA_FAULT
        return None

    def pipeline_answered(self) -> None:
        self.state.pipeline_failures = 0

    def pipeline_failed(self, request: DetectionRequest, result: DetectionResult) -> None:
        """One INTERNAL_ERROR answers that request; several in a row mean the pipeline is down."""
        state = self.state
        state.pipeline_failures += 1
        if state.pipeline_failures == 1:
            log.error("pipeline failed on request %d: %s", request.request_id, result.detail)
        if state.pipeline_failures >= PIPELINE_FAILURES_DOWN and not state.pipeline_down:
            state.pipeline_down = True
            log.error("pipeline failed %d times in a row: READY cleared, requests get INTERNAL_ERROR "
                      "until a probe inference succeeds", state.pipeline_failures)

    async def warm_up(self) -> None:
        """A few real inferences on a camera frame so the first request does not pay for lazy init."""
        wr = self.config.working_range
        probe = self._probe_request((wr.min_depth_mm + wr.max_depth_mm) / 2)
        if probe is None:
            return
        frame, request, vfc = probe
        timeout_ms = self.config.timeouts.model_warmup_timeout_ms
        started = time.monotonic()
        try:
            async with asyncio.timeout(timeout_ms / 1000.0):
                for _ in range(WARMUP_RUNS):
                    await self.worker.call(self.worker.pipeline.process, frame, request, vfc)
        except TimeoutError:
            raise InitialisationError(f"model warm-up took longer than {timeout_ms} ms "
                                      f"(timeouts.model_warmup_timeout_ms)") from None
        except Exception as exc:
            raise InitialisationError(f"the pipeline fails on a camera frame: {type(exc).__name__}: {exc}") from exc
        self.state.warmed = True
        log.info("pipeline warmed up: %d runs in %.0f ms", WARMUP_RUNS, (time.monotonic() - started) * 1000)

    async def run(self) -> None:
        """Tick until cancelled (at the watchdog interval, at most a second)."""
        interval = self.notifier.watchdog_interval_s
        tick = min(interval, 1.0) if interval else 1.0
        watchdog = _WatchdogFeed(self.notifier, self._plc_heartbeat)
        last_summary = time.monotonic()
        last_state = self.state.phase
        while True:
            await asyncio.sleep(tick)
            now = time.monotonic()
            await self._warm_up_late()
            state = self._state_name()
            if state != last_state:
                self.state.phase = "ready" if state == "ready" else "degraded"
                self.notifier.status(self._status_text())
                last_state = state
            elif now - last_summary >= STATUS_SUMMARY_INTERVAL_S:
                self.notifier.status(self._status_text())
                last_summary = now
            if self.state.pipeline_down:
                await self._probe_pipeline()
            if interval:
                watchdog.feed(now, interval)

    def _state_name(self) -> str:
        if self.fault() is None:
            return "ready"
        return "pipeline fault" if self.state.pipeline_down else "camera fault"

    async def _warm_up_late(self) -> None:
        """The warm-up a camera that came only after start-up missed."""
        if self.state.warmed or not self.hub.streaming:
            return
        try:
            await self.warm_up()
        except InitialisationError as exc:
            log.error("%s", exc)
            self.state.warmed = True  # requests will show the problem; do not retry every second

    async def _probe_pipeline(self) -> None:
        """One inference on the newest frame: the pipeline is up again when it does not fail."""
        probe = self._probe_request(self.config.working_range.min_depth_mm)
        if probe is None:
            return
        try:
            result = await self.worker.call(self.worker.pipeline.process, *probe)
            failed = result.code is ResultCode.INTERNAL_ERROR
        except Exception:
            failed = True
        if failed:
            await asyncio.sleep(PIPELINE_PROBE_INTERVAL_S)
            return
        self.state.pipeline_failures = 0
        self.state.pipeline_down = False
        log.info("pipeline works again: READY follows the camera")

    def _probe_request(self, depth_mm: float) -> tuple[RGBDFrame, DetectionRequest, RigidTransform] | None:
        """The newest frame, a request for the first catalogue type straight ahead at ``depth_mm``, and the
        frame's mounting; None without a frame (or a catalogue)."""
        frame = self.hub.latest
        carrier = next(iter(self.catalogue), None)
        if frame is None or carrier is None:
            return None
        request = DetectionRequest(carrier.code, Pose(depth_mm, 0.0, 0.0), 0)
        return frame, request, frame.vehicle_from_camera or self.vehicle_from_camera


class _WatchdogFeed:
    """Pings the systemd watchdog only while the PLC loop is alive (its heartbeat advances)."""

    def __init__(self, notifier: SystemdNotifier, heartbeat: Callable[[], int]) -> None:
        self.notifier = notifier
        self.heartbeat = heartbeat
        self.last_heartbeat: int | None = None
        self.last_ping = time.monotonic()
        self.stuck_logged = False

    def feed(self, now: float, interval_s: float) -> None:
        if now - self.last_ping < interval_s:
            return
        hb = self.heartbeat()
        if hb != self.last_heartbeat:
            self.notifier.watchdog()
            self.last_ping = now
            self.stuck_logged = False
        elif not self.stuck_logged:
            log.error("PLC exchange heartbeat stuck at %d: not feeding the systemd watchdog", hb)
            self.stuck_logged = True
        self.last_heartbeat = hb
