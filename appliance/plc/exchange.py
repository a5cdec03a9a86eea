"""Runs one PLC link, the handshake and the detection pipeline together.

This is what ``carrier-appliance run`` uses::

    link = registry.load("plc", cfg.plc.plugin)(options)
    exchange = PlcExchange(link, detect, settings=cfg.plc.handshake,
                           known_carrier_type=lambda code: catalogue.by_code(code) is not None,
                           ready=lambda: camera.streaming and model.loaded)
    async with link:
        await exchange.run()          # until cancelled or exchange.stop()

``detect(request, arrived_s)`` is an async callable returning a
``DetectionResult`` for a frame captured after the monotonic time
``arrived_s``; it should not raise (an exception becomes INTERNAL_ERROR).
The exchange runs at most one detection at a time (a continuous request calls
it again as soon as a result is written, so the newest frame wins and nothing
queues up), cancels a detection that runs past the request timeout (answered
TIMEOUT), and serves OPC UA ``Detect`` calls through the same one-at-a-time
lock.

``ready()`` is polled at least every heartbeat period and must not block. It
returns True, None or ``ResultCode.OK`` when the appliance can serve; False
means the camera is down (CAMERA_FAULT); any other ResultCode is the code to
answer with (CAMERA_FAULT or INTERNAL_ERROR). While not ready, READY is clear, FAULT is
set and requests are answered with that code at once.

When the link reports the PLC unreachable (``next_request`` returns None or a
write fails), the handshake holds what it cannot write; when the PLC is back
the exchange reads the request block first, then writes the whole current
response block. On ``stop()`` or cancellation it writes a last block with
READY clear (a request in progress is answered INTERNAL_ERROR), best effort.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import time
from collections import deque
from collections.abc import Awaitable, Callable
from dataclasses import dataclass

from appliance.domain import DetectionRequest, DetectionResult, ResultCode
from appliance.errors import OperationError
from appliance.plc.handshake import Actions, Handshake, HandshakeSettings, Job, WorkingRange
from appliance.plc.link import PlcConnection, RequestBlock, ResponseBlock

log = logging.getLogger(__name__)

_NOT_LOGGED = object()

Detect = Callable[[DetectionRequest, float], Awaitable[DetectionResult]]
Ready = Callable[[], "bool | ResultCode | None"]


@dataclass(slots=True)
class ExchangeStats:
    """Counters since ``run()`` started (for logs, benchmarks and tests)."""

    request_blocks: int = 0
    detections_started: int = 0
    detections_cancelled: int = 0
    detect_errors: int = 0
    writes: int = 0
    write_errors: int = 0
    link_losses: int = 0


class PlcExchange:
    """The appliance's PLC loop: one link, one handshake, one detection at a time."""

    def __init__(self, link: PlcConnection, detect: Detect, *, settings: HandshakeSettings | None = None,
                 known_carrier_type: Callable[[int], bool] | None = None, ready: Ready | None = None,
                 working_range: WorkingRange | None = None,
                 read_timeout_s: float = 0.5, write_timeout_s: float = 1.0,
                 clock: Callable[[], float] = time.monotonic) -> None:
        self.link = link
        self.settings = settings or HandshakeSettings()
        self._detect = detect
        self._known = known_carrier_type
        self._ready = ready or (lambda: True)
        self._read_timeout_s = read_timeout_s
        self._write_timeout_s = write_timeout_s
        self._clock = clock
        self.stats = ExchangeStats()
        self.handshake = Handshake(self.settings, known_carrier_type, now=clock(), working_range=working_range)
        self._inbox: deque[tuple[str, object]] = deque()
        self._wake = asyncio.Event()
        self._stop = asyncio.Event()
        self._serial = asyncio.Lock()  # one detection at a time, Detect calls included
        self._jobs: dict[int, asyncio.Task[None]] = {}
        self._link_up = False
        self._pending_write: ResponseBlock | None = None
        self._health_logged: object = _NOT_LOGGED  # so the first state is always logged
        self._could_serve = False
        self._link_fault = False  # logged once when it starts, once when it recovers
        self._running = False

    # ------------------------------------------------------------------ public
    def stop(self) -> None:
        """Ask ``run()`` to leave the PLC a defined state and return."""
        self._stop.set()
        self._wake.set()

    async def run(self) -> None:
        """Serve the PLC until ``stop()`` or cancellation. The link must be open."""
        if self._running:
            raise RuntimeError("PlcExchange.run() is already running")
        self._running = True
        now = self._clock()
        self.handshake = Handshake(self.settings, self._known, now=now)
        self.handshake.set_link(False, now)  # until the first request block arrives
        self._link_up = False
        self.link.set_detect_handler(self.detect_call)
        try:
            async with asyncio.TaskGroup() as tg:
                reader = tg.create_task(self._reader(), name="plc-exchange-reader")
                try:
                    await self._serve(tg)
                finally:
                    reader.cancel()
                    for task in self._jobs.values():
                        task.cancel()
        finally:
            self.link.set_detect_handler(None)
            self._jobs.clear()
            self._running = False
            await self._final_write()

    async def detect_call(self, request: DetectionRequest) -> DetectionResult:
        """Serve a call-style request (OPC UA ``Detect``): same checks, same lock, same timeout."""
        problem = self.handshake.check_request(request)
        if problem is not None:
            return DetectionResult(problem[0], detail=problem[1])
        fault = self._health()
        if fault is not None:
            return DetectionResult(fault, detail="appliance cannot serve")
        arrived = self._clock()
        try:
            async with asyncio.timeout(self.settings.request_timeout_ms / 1000.0):
                async with self._serial:
                    return await self._detect(request, arrived)
        except TimeoutError:
            return DetectionResult(ResultCode.TIMEOUT, detail="no result within the request timeout")
        except Exception as exc:  # noqa: BLE001 - the caller gets an answer, the log the cause
            log.exception("detect failed for a Detect call")
            return DetectionResult(ResultCode.INTERNAL_ERROR, detail=f"{type(exc).__name__}: {exc}")

    # ----------------------------------------------------------------- internals
    def _health(self) -> ResultCode | None:
        try:
            state = self._ready()
        except Exception:  # noqa: BLE001 - a broken probe means we cannot serve
            log.exception("ready() probe failed")
            state = ResultCode.INTERNAL_ERROR
        if state is False:  # before the OK test: False == 0 == ResultCode.OK
            return ResultCode.CAMERA_FAULT
        if state is True or state is None or state == ResultCode.OK:
            return None
        return ResultCode(state)

    async def _serve(self, tg: asyncio.TaskGroup) -> None:
        hs = self.handshake
        coalesced = False
        while not self._stop.is_set():
            self._wake.clear()
            now = self._clock()
            fault = self._health()
            if fault != self._health_logged:
                if fault is None:
                    log.info("appliance can serve%s: READY set", " again" if self._could_serve else "")
                    self._could_serve = True
                elif self._could_serve:
                    log.warning("appliance cannot serve (%s): READY cleared, FAULT set", fault.name)
                else:  # start-up: camera or model not up yet, not a fault worth a warning
                    log.info("appliance not ready yet (%s): READY clear, requests answered at once", fault.name)
                self._health_logged = fault
            self._apply(hs.set_health(fault, now), tg)
            while self._inbox:
                kind, payload = self._inbox.popleft()
                if kind == "block":
                    self._on_block(payload, now, tg)  # type: ignore[arg-type]
                else:
                    token, result = payload  # type: ignore[misc]
                    self._apply(hs.on_result(token, result, now), tg)
            self._apply(hs.on_tick(now), tg)
            if self._pending_write is not None and self._link_up:
                # Let a detection that answers at once finish first, so BUSY and DONE go
                # out in one write instead of two round trips (once: writes never starve).
                if not coalesced:
                    coalesced = True
                    await asyncio.sleep(0)
                    if self._inbox:
                        continue
                await self._write()
                coalesced = False
                continue  # results may have come during the write
            delay = hs.next_deadline() - self._clock()
            if delay > 0 and not self._inbox:
                with contextlib.suppress(TimeoutError):
                    async with asyncio.timeout(delay):
                        await self._wake.wait()

    def _on_block(self, block: RequestBlock | None, now: float, tg: asyncio.TaskGroup) -> None:
        hs = self.handshake
        if block is None:
            if self._link_up:
                self._link_lost("PLC unreachable")
            return
        self.stats.request_blocks += 1
        self._apply(hs.on_request(block, now), tg)
        if not self._link_up:
            self._link_up = True
            log.debug("PLC link up: writing the whole response block")
            self._apply(hs.set_link(True, now), tg)
            self._pending_write = hs.response

    def _link_lost(self, why: str) -> None:
        self._link_up = False
        self.stats.link_losses += 1
        if not self._link_fault:
            log.warning("PLC link lost (%s): holding results until it is back", why)
            self._link_fault = True
        # Continuous detections are cancelled through the handshake; nothing to write now.
        actions = self.handshake.set_link(False, self._clock())
        for token in actions.cancel:
            self._cancel(token)

    def _apply(self, actions: Actions, tg: asyncio.TaskGroup) -> None:
        if not actions:
            return
        for token in actions.cancel:
            self._cancel(token)
        if actions.write is not None:
            self._pending_write = actions.write
        if actions.start is not None:
            job = actions.start
            self.stats.detections_started += 1
            self._jobs[job.token] = tg.create_task(self._run_job(job), name=f"plc-detect-{job.token}")

    def _cancel(self, token: int) -> None:
        task = self._jobs.pop(token, None)
        if task is not None:
            self.stats.detections_cancelled += 1
            task.cancel()

    async def _run_job(self, job: Job) -> None:
        try:
            delay = job.arrived_s - self._clock()
            if delay > 0:  # continuous mode's minimum period
                await asyncio.sleep(delay)
            async with self._serial:
                try:
                    result = await self._detect(job.request, job.arrived_s)
                except asyncio.CancelledError:
                    raise
                except Exception as exc:  # noqa: BLE001 - answered INTERNAL_ERROR, logged once here
                    self.stats.detect_errors += 1
                    log.exception("detect failed for request %d", job.request.request_id)
                    result = DetectionResult(ResultCode.INTERNAL_ERROR, detail=f"{type(exc).__name__}: {exc}")
            self._inbox.append(("result", (job.token, result)))
            self._wake.set()
        finally:
            self._jobs.pop(job.token, None)

    async def _write(self) -> None:
        block, self._pending_write = self._pending_write, None
        assert block is not None
        try:
            async with asyncio.timeout(self._write_timeout_s):
                await self.link.write_response(block)
            self.stats.writes += 1
            self.handshake.on_written(block)
            if self._link_fault:
                log.info("PLC link recovered: response block written")
                self._link_fault = False
        except (OperationError, TimeoutError) as exc:
            self.stats.write_errors += 1
            if self._link_up:
                why = str(exc) or f"no answer within {self._write_timeout_s * 1000:.0f} ms"  # a bare timeout
                self._link_lost(f"response write failed: {why}")

    async def _reader(self) -> None:
        faulted = False
        while True:
            try:
                block = await self.link.next_request(self._read_timeout_s)
                if faulted:
                    log.info("reading the request block works again")
                    faulted = False
            except OperationError as exc:
                if not faulted:
                    log.warning("reading the request block failed: %s", exc)
                    faulted = True
                block = None
            self._inbox.append(("block", block))
            self._wake.set()
            if block is None:
                await asyncio.sleep(min(0.05, self._read_timeout_s))  # links that return at once

    async def _final_write(self) -> None:
        block = self.handshake.shutdown(self._clock())
        if not self._link_up:
            return
        try:
            async with asyncio.timeout(self._write_timeout_s):
                await self.link.write_response(block)
        except (OperationError, TimeoutError) as exc:
            log.warning("could not leave the PLC a final response block: %s", exc)
