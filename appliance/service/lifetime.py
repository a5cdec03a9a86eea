"""``Service``: one appliance's lifetime, ``startup()`` -> ``main_loop()`` -> ``shutdown()``.

1. the PLC link opens and the exchange starts at once, so the PLC sees the heartbeat and READY
   clear while the appliance starts;
2. ``startup()``: the camera supervisor (``FrameHub``) streams; the model loads (with
   ``EXTEND_TIMEOUT_USEC`` to systemd) and is warmed up on a real frame; READY is set in the PLC
   (and READY=1 sent to systemd) once the model is warm and the camera streams;
3. ``main_loop()``: the exchange answers requests through the request path, and the health watcher
   follows model and camera: camera down gives READY clear and CAMERA_FAULT at once, a pipeline that
   keeps failing gives INTERNAL_ERROR until a probe inference succeeds again; SIGHUP reloads the model;
4. ``shutdown()`` after ``stop()`` (SIGTERM/SIGINT in ``carrier-appliance run``): the exchange writes
   its last block (READY clear, a request in flight answered INTERNAL_ERROR, the block written in one
   operation), then everything closes.

All parts run in one ``asyncio.TaskGroup``; a part that fails for good ends the service with an error
(systemd restarts it), a part that fails for a while (camera, PLC) is reconnected by its own supervisor.
"""

from __future__ import annotations

import asyncio
import contextlib
import dataclasses
import logging
import sys
from typing import TYPE_CHECKING, Any

from appliance import __version__
from appliance.camera import CameraSource
from appliance.catalogue import Catalogue
from appliance.config import AppConfig
from appliance.diagnostics.http import StatusServer
from appliance.diagnostics.images import AnnotatedImageRing
from appliance.diagnostics.plc_tap import ResponseTap
from appliance.diagnostics.result_log import ResultLog
from appliance.diagnostics.stats import ServiceStats
from appliance.domain import ResultCode
from appliance.errors import InitialisationError
from appliance.frame_hub import FrameHub
from appliance.plc.exchange import PlcExchange
from appliance.plc.link import PlcLink, StatusBits
from appliance.pose.settings import camera_depth_error_share, changed_settings
from appliance.service.compose import compose
from appliance.service.health import HealthWatcher
from appliance.service.landmark_model import LandmarkModel
from appliance.service.pipeline_worker import PipelineWorker
from appliance.service.request_path import RequestPath, ResultObserver
from appliance.service.state import ServiceState
from appliance.systemd_notify import SystemdNotifier

if TYPE_CHECKING:
    from appliance.pipeline import PerceptionPipeline
    from appliance.recording import RequestLog

log = logging.getLogger(__name__)

# The depth tolerance is 1 % of the distance (shared/spec/dataset-format.md): a camera whose depth scale
# uncertainty alone fills it can give no VALID result.
# The GIL is handed between threads every 5 ms by default; a frame that arrives while another thread
# (a camera decoder, the image writer) runs Python would wait up to that long for the pipeline thread.
GIL_SWITCH_INTERVAL_S = 0.001


class Service:
    """One appliance: camera -> pipeline -> PLC, plus diagnostics.

    The parts not given are built from the configuration (``compose``)."""

    def __init__(self, config: AppConfig, *, catalogue: Catalogue | None = None,
                 camera: CameraSource | None = None, pipeline: PerceptionPipeline | None = None,
                 link: PlcLink | None = None, notifier: SystemdNotifier | None = None,
                 request_log: RequestLog | None = None, observer: ResultObserver | None = None) -> None:
        parts = compose(config, catalogue=catalogue, camera=camera, link=link, pipeline=pipeline)
        self.config = config
        self.catalogue = parts.catalogue
        self.camera = parts.camera
        self.state = ServiceState()
        self.stats = ServiceStats()
        # Statistics and the result log count what reaches the PLC, answers given by the handshake included.
        self.link = ResponseTap(parts.link, self._result_written)
        self.notifier = notifier if notifier is not None else SystemdNotifier()
        self.vehicle_from_camera = config.camera.mounting.vehicle_from_camera()
        t = config.timeouts
        self.hub = FrameHub(self.camera, frame_timeout_s=t.camera_frame_timeout_ms / 1000.0,
                            open_timeout_s=t.camera_open_timeout_ms / 1000.0, depth_scale=config.camera.depth_scale)
        self.images, self.results = self._diagnostic_records()
        self.worker = PipelineWorker(parts.pipeline)
        self.watcher = HealthWatcher(config, self.catalogue, self.hub, self.worker, self.state, self.notifier,
                                     self.vehicle_from_camera, status_text=self._status_text,
                                     plc_heartbeat=lambda: self.exchange.handshake.response.heartbeat)
        self.requests = RequestPath(config, self.catalogue, self.camera, self.hub, self.worker, self.watcher,
                                    self.stats, self.images, self.vehicle_from_camera, request_log=request_log,
                                    observer=observer)
        self.model = LandmarkModel(config, parts, self.worker, self.requests.use_pipeline)
        self.exchange = PlcExchange(self.link, self.requests.detect, settings=config.plc.handshake,
                                    known_carrier_type=lambda code: self.catalogue.by_code(code) is not None,
                                    ready=self.watcher.fault, working_range=config.working_range)
        diag = config.diagnostics
        self.http: StatusServer | None = None
        if diag.http.enabled:
            self.http = StatusServer(diag.http, self, metrics_enabled=diag.prometheus.enabled, images=self.images,
                                     results=self.results)

    def _diagnostic_records(self) -> tuple[AnnotatedImageRing | None, ResultLog | None]:
        """The annotated image ring and the result log, each when configured on."""
        diag = self.config.diagnostics
        images = results = None
        if diag.images.enabled:
            images = AnnotatedImageRing(diag.images_dir(), diag.images.keep_last,
                                        on_written=self._image_written, on_dropped=self._image_dropped)
        if diag.result_log.enabled:
            results = ResultLog(diag.result_log_path(), max_bytes=diag.result_log.file_size_kib * 1024,
                                files=diag.result_log.keep_files)
        return images, results

    @property
    def pipeline(self) -> PerceptionPipeline:
        """The pipeline serving now (a model reload swaps it)."""
        return self.worker.pipeline

    # ----------------------------------------------------------------- lifetime
    def stop(self) -> None:
        """Ask ``run()`` for an orderly shutdown (safe from a signal handler on the loop)."""
        self.state.stop_requested.set()

    def request_reload(self) -> None:
        """Ask for the landmark model to be read again (SIGHUP; safe from a signal handler on the loop)."""
        self.state.reload_requested.set()

    async def run(self) -> None:
        """Serve until ``stop()``; raises InitialisationError when start-up fails for good."""
        self.state.phase = "starting"
        self._log_settings()
        self.notifier.status("starting: opening the PLC link")
        self.worker.start()
        switch_interval = sys.getswitchinterval()
        sys.setswitchinterval(min(switch_interval, GIL_SWITCH_INTERVAL_S))
        try:
            async with contextlib.AsyncExitStack() as stack:
                await self._open_outputs(stack)
                async with asyncio.TaskGroup() as tg:
                    exchange_task = tg.create_task(self.exchange.run(), name="plc-exchange")
                    helpers = self._start_helpers(tg)
                    try:
                        # SIGTERM during start-up (a camera that does not open) stops at once, not after it
                        if await self._unless_stopped(self.startup()):
                            helpers.append(tg.create_task(self.watcher.run(), name="service-supervisor"))
                            await self.main_loop()
                    finally:
                        await self.shutdown(exchange_task, helpers)
                await self.model.close()
        except BaseExceptionGroup as group:
            raise _first_error(group) from group
        finally:
            sys.setswitchinterval(switch_interval)
            await self.worker.stop()  # waits for an inference in flight (milliseconds), off the loop
            self.notifier.close()
            self.state.phase = "stopped"
            log.info("stopped")

    async def startup(self) -> None:
        """Load the model, wait for the camera, warm up, then READY (in the PLC, to systemd)."""
        t = self.config.timeouts
        self.notifier.extend_timeout((t.model_load_timeout_ms + t.model_warmup_timeout_ms) / 1000.0 + 10.0,
                                     "starting: loading the landmark model")
        await self.model.load()
        self.notifier.extend_timeout(t.camera_open_timeout_ms / 1000.0 + t.model_warmup_timeout_ms / 1000.0 + 10.0,
                                     "starting: waiting for the camera")
        if await self.hub.wait_streaming(t.camera_open_timeout_ms / 1000.0):
            await self.watcher.warm_up()
        else:
            # Still serve: the PLC gets CAMERA_FAULT with READY clear, and READY comes with the camera.
            log.error("camera %s gave no frame within %d ms: serving with READY clear until it streams",
                      self.camera.key, t.camera_open_timeout_ms)
        self.state.model_ready = True
        self.state.phase = "ready" if self.health() is None else "degraded"
        text = self._status_text()
        self.notifier.ready(text)
        log.info("%s", text)

    async def main_loop(self) -> None:
        """Serve until ``stop()``: the exchange, the camera hub, the health watcher and the model reloader
        run as tasks of their own."""
        await self.state.stop_requested.wait()

    async def shutdown(self, exchange_task: asyncio.Task, helpers: list[asyncio.Task]) -> None:
        """Let the exchange leave READY clear in the PLC (bounded by ``timeouts.shutdown_timeout_ms``),
        then stop the other tasks."""
        self.state.phase = "stopping"
        self.notifier.stopping()
        log.info("shutting down: leaving READY clear in the PLC")
        self.exchange.stop()
        try:
            async with asyncio.timeout(self.config.timeouts.shutdown_timeout_ms / 1000.0):
                await asyncio.shield(exchange_task)
        except TimeoutError:
            log.warning("the PLC exchange did not stop in time; cancelling it")
            exchange_task.cancel()
        for task in helpers:
            task.cancel()

    def _log_settings(self) -> None:
        """What a site tuned, at a glance, and one warning when the camera's depth scale is not calibrated."""
        pose, validity = self.config.pose, self.config.validity
        for line in changed_settings(pose, validity):
            log.info("setting differs from its default: %s", line)
        camera_sigmas = camera_depth_error_share(pose, validity)
        if camera_sigmas is not None:
            log.warning("the camera's depth scale is not calibrated (pose.depth_scale_sigma %g): %g sigmas of it "
                        "are %.1f %% of every distance, beyond the default 1 %% depth tolerance, so no result can be VALID; "
                        "calibrate it (docs/calibration.md) and paste the snippet", pose.depth_scale_sigma,
                        validity.uncertainty_sigmas, camera_sigmas * 100)

    async def _open_outputs(self, stack: contextlib.AsyncExitStack) -> None:
        """The PLC link, the result log, the web page and the image ring, each closed by ``stack``."""
        try:
            await self.link.open()
        except Exception as exc:
            raise InitialisationError(f"PLC link {self.link.key}: {exc}") from exc
        stack.push_async_callback(self._close_link)
        if self.results is not None:
            await asyncio.to_thread(self.results.open)
            stack.push_async_callback(self.results.close)
        if self.http is not None:
            await self.http.open()
            stack.push_async_callback(self.http.close)
        if self.images is not None:
            try:
                await asyncio.to_thread(self.images.open)
            except OSError as exc:
                raise InitialisationError(f"diagnostic images cannot be kept in {self.images.directory}: "
                                          f"{exc.strerror or exc} ({exc.filename or self.images.directory})"
                                          ) from None

    def _start_helpers(self, tg: asyncio.TaskGroup) -> list[asyncio.Task]:
        helpers = [tg.create_task(self.hub.run(), name="camera-hub"),
                   tg.create_task(self.model.reload_when_asked(self.state.reload_requested), name="model-reloader")]
        if self.images is not None:
            helpers.append(tg.create_task(self.images.run(), name="diagnostic-images"))
        return helpers

    async def _unless_stopped(self, coro) -> bool:
        """Run ``coro`` to its end (True) unless ``stop()`` comes first (False: it is cancelled)."""
        work = asyncio.ensure_future(coro)
        stopped = asyncio.ensure_future(self.state.stop_requested.wait())
        try:
            await asyncio.wait({work, stopped}, return_when=asyncio.FIRST_COMPLETED)
        finally:
            stopped.cancel()
            if not work.done():
                work.cancel()
                with contextlib.suppress(asyncio.CancelledError):
                    await work
        if work.cancelled():
            log.info("start-up cancelled: stopping")
            return False
        work.result()  # its error, if it failed
        return True

    async def _close_link(self) -> None:
        # Bounded: a PLC library that swallows a cancellation must not keep the service from stopping.
        try:
            async with asyncio.timeout(self.config.timeouts.shutdown_timeout_ms / 1000.0):
                await self.link.close()
        except TimeoutError:
            log.warning("the PLC link %s did not close within %d ms; stopping anyway", self.link.key,
                        self.config.timeouts.shutdown_timeout_ms)

    # ---------------------------------------------------------------- reporting
    def health(self) -> ResultCode | None:
        """None when the appliance can serve, else the code requests get at once."""
        return self.watcher.fault()

    def loaded_model_sha256(self) -> str | None:
        """The sha256 of the landmark model serving now (a reload changes it); None when the pipeline has none."""
        return self.worker.pipeline.model_sha256()

    def _result_written(self, block) -> None:
        record = self.stats.record_written(block)
        if self.results is not None:  # queued only: the disk is written off the request path
            self.results.append(record)

    def _image_written(self) -> None:
        self.stats.images_written += 1

    def _image_dropped(self) -> None:
        self.stats.images_dropped += 1

    def _status_text(self) -> str:
        pct = self.stats.latency_percentiles()
        p50 = pct.get("p50_ms")
        latency = f", p50 {p50:.1f} ms" if p50 is not None else ""
        fault = self.health()
        head = "ready" if fault is None else f"not ready ({fault.name})"
        return (f"{head}: PLC {self.link.key} {'connected' if self.link.connected else 'not connected'}, "
                f"camera {self.camera.key} {'streaming' if self.hub.streaming else 'down'}, "
                f"{self.stats.requests_total} requests{latency}")

    def status(self) -> dict[str, Any]:
        """What the status endpoint serves (JSON-able)."""
        fault = self.health()
        response = self.exchange.handshake.response
        age = self.hub.last_frame_age_s()
        return {
            "version": __version__,
            "state": self.state.phase,
            "ready": fault is None,
            "fault": None if fault is None else fault.name,
            "uptime_s": round(self.stats.uptime_s(), 1),
            "plc": {"plugin": self.link.key, "connected": bool(self.link.connected),
                    "status_bits": [name for name in ("READY", "BUSY", "DONE", "VALID", "FAULT")
                                    if response.status & getattr(StatusBits, name)],
                    "response_id": response.response_id, "result_seq": response.result_seq,
                    "heartbeat": response.heartbeat, "exchange": dataclasses.asdict(self.exchange.stats)},
            "camera": {"plugin": self.camera.key, "streaming": self.hub.streaming, "frames": self.hub.frames,
                       "faults": self.hub.faults, "last_error": self.hub.last_error or None,
                       "last_frame_age_ms": None if age is None else round(age * 1000, 1)},
            "model": {"ready": self.state.model_ready and not self.state.pipeline_down,
                      "plugin": self.config.detector.plugin, "path": str(self.config.detector.model_path)},
            "requests_total": self.stats.requests_total,
            "results_by_code": {k: v for k, v in self.stats.results_by_code.items() if v},
            "latency": self.stats.latency_percentiles(),
            "images": {"enabled": self.images is not None,
                       "directory": str(self.images.directory) if self.images else None,
                       "written": self.stats.images_written, "dropped": self.stats.images_dropped},
            "last_results": [r.to_json() for r in reversed(self.stats.last_results)],
        }


def _first_error(group: BaseExceptionGroup) -> BaseException:
    """The exception a TaskGroup failure is about (not the cancellations it caused)."""
    for exc in group.exceptions:
        if isinstance(exc, BaseExceptionGroup):
            return _first_error(exc)
        if not isinstance(exc, asyncio.CancelledError):
            return exc
    return group
