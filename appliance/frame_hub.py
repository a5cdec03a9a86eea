"""Keeps the camera streaming and hands out the newest frame: the service's camera supervisor.

One task grabs frames continuously at the camera's own rate and keeps only the
newest (older ones are dropped, so no queue builds up however slow the
pipeline is). A request waits for the first frame captured after it arrived;
in continuous mode that is the newest frame after the previous result.

The hub also decides whether the camera is up: no frame within
``frame_timeout_s`` (or an error) marks it down, logged once; the camera is
then closed and reopened with exponential backoff until frames flow again,
logged once more. READY follows ``streaming``. This is the one layer that
reopens a camera: the camera plugins report a loss (the RealSense plugin stops
its pipeline and fails every grab until it is reopened) and never reconnect by
themselves. A reopen of a RealSense camera starts a new camera process
(appliance/camera_process.py). A source that has ended (``SourceEnded``: a recording or
dataset played once) is not reopened: the hub stays down with that reason.
"""

from __future__ import annotations

import asyncio
import dataclasses
import logging
import time

from appliance.backoff import Backoff
from appliance.camera import CameraSource, SourceEnded
from appliance.domain import RGBDFrame
from appliance.errors import OperationError, OperationTimeout

log = logging.getLogger(__name__)

BACKOFF_START_S = 0.2
BACKOFF_MAX_S = 5.0
# Closing a camera waits at most this long (or the open timeout, if shorter): shutdown must not wait longer.
CLOSE_TIMEOUT_S = 3.0


class FrameHub:
    def __init__(self, camera: CameraSource, *, frame_timeout_s: float, open_timeout_s: float,
                 depth_scale: float = 1.0) -> None:
        self.camera = camera
        self.depth_scale = depth_scale  # camera.depth_scale: the calibrated correction of the camera's depth
        self.frame_timeout_s = frame_timeout_s
        self.open_timeout_s = open_timeout_s
        self.latest: RGBDFrame | None = None
        self.frames = 0
        self.faults = 0
        self.failed_starts = 0  # opens in a row that gave no frame (reset by the next frame)
        self.last_error = ""
        self._streaming = False
        self._fault_logged = False  # a fault was logged and no frame came since (repeats stay quiet)
        self._fault_since = 0.0  # time.monotonic() of the logged fault
        # (after_s, future) of requests waiting for a frame; resolved in the same loop turn it arrives
        self._waiters: list[tuple[float, asyncio.Future[RGBDFrame | None]]] = []
        self._first_frame = asyncio.Event()

    @property
    def streaming(self) -> bool:
        return self._streaming and self.camera.streaming

    def last_frame_age_s(self) -> float | None:
        return None if self.latest is None else time.monotonic() - self.latest.timestamp_s

    async def wait_streaming(self, timeout_s: float) -> bool:
        """True once the first frame arrived (start-up waits for it before READY)."""
        try:
            async with asyncio.timeout(timeout_s):
                await self._first_frame.wait()
        except TimeoutError:
            return False
        return True

    async def frame_after(self, t_monotonic: float, timeout_s: float) -> RGBDFrame:
        """The newest frame captured after ``t_monotonic``; OperationTimeout when none comes in time,
        OperationError at once while the camera is down."""
        frame = self.latest
        if frame is not None and frame.timestamp_s > t_monotonic:
            return frame
        if not self._streaming:
            raise OperationError(f"camera {self.camera.key} is not streaming: {self.last_error or 'starting'}")
        waiter: asyncio.Future[RGBDFrame | None] = asyncio.get_running_loop().create_future()
        entry = (t_monotonic, waiter)
        self._waiters.append(entry)
        try:
            async with asyncio.timeout(timeout_s):
                frame = await waiter
        except TimeoutError:
            raise OperationTimeout(f"camera {self.camera.key}: no new frame within {timeout_s * 1000:.0f} ms") from None
        finally:
            if entry in self._waiters:
                self._waiters.remove(entry)
        if frame is None:
            raise OperationError(f"camera {self.camera.key} stopped streaming: {self.last_error}")
        return frame

    async def run(self) -> None:
        """Until cancelled: open, stream, and reopen after faults. Closes the camera when cancelled."""
        backoff = Backoff(BACKOFF_START_S, BACKOFF_MAX_S)
        try:
            while True:
                try:
                    await self._stream(backoff)
                except asyncio.CancelledError:
                    raise
                except SourceEnded as exc:
                    await self._down(str(exc))
                    log.warning("%s: the camera stays down (CAMERA_FAULT) until the service restarts", exc)
                    await self._close_camera()
                    await asyncio.Event().wait()  # until cancelled: replaying it would answer from old frames
                except Exception as exc:  # any camera failure: mark down, reopen
                    reason = str(exc) or type(exc).__name__
                    if not self._streaming:
                        self.failed_starts += 1
                    await self._down(reason)
                    if not self._fault_logged:
                        log.error("camera %s fault: %s; reconnecting with backoff (repeats not logged)",
                                  self.camera.key, reason)
                        self._fault_logged, self._fault_since = True, time.monotonic()
                    else:
                        log.debug("camera %s fault again: %s", self.camera.key, reason)
                    await self._close_camera()
                    await backoff.sleep()
        finally:
            await self._down("service stopping")
            await self._close_camera()

    async def _stream(self, backoff: Backoff) -> None:
        """Open the camera and publish its frames until it fails (raises)."""
        try:
            async with asyncio.timeout(self.open_timeout_s):
                await self.camera.open()
        except TimeoutError:
            raise OperationTimeout(f"camera {self.camera.key} did not open within "
                                   f"{self.open_timeout_s * 1000:.0f} ms") from None
        # The first frame may take as long as opening (a USB camera's auto exposure).
        await self._publish(await self.camera.frame_after(0.0, self.open_timeout_s))
        if self._fault_logged:
            log.info("camera %s streams again after %.1f s (%d reopen tries failed)", self.camera.key,
                     time.monotonic() - self._fault_since, backoff.tries - 1)
            self._fault_logged = False
        else:
            log.info("camera %s streaming", self.camera.key)
        backoff.reset()
        while True:
            await self._publish(await self.camera.frame_after(0.0, self.frame_timeout_s))

    async def _publish(self, frame: RGBDFrame) -> None:
        if self.depth_scale != 1.0:  # a copy: a source may hand out the same frame object again
            frame = dataclasses.replace(frame, depth_scale_mm=frame.depth_scale_mm * self.depth_scale)
        self.latest = frame
        self.frames += 1
        self.failed_starts = 0
        self._streaming = True
        self._first_frame.set()
        if self._waiters:
            waiting, self._waiters = self._waiters, []
            for after_s, waiter in waiting:
                if waiter.done():
                    continue
                if frame.timestamp_s > after_s:
                    waiter.set_result(frame)
                else:
                    self._waiters.append((after_s, waiter))

    async def _down(self, reason: str) -> None:
        if self._streaming:
            self.faults += 1
        self._streaming = False
        self.last_error = reason
        self.latest = None  # a frame from before the fault must never answer a later request
        waiting, self._waiters = self._waiters, []
        for _, waiter in waiting:
            if not waiter.done():
                waiter.set_result(None)

    async def _close_camera(self) -> None:
        try:
            async with asyncio.timeout(min(self.open_timeout_s, CLOSE_TIMEOUT_S)):
                await self.camera.close()
        except asyncio.CancelledError:
            raise
        except Exception as exc:  # closing a broken camera may fail too; reopening decides
            log.debug("closing camera %s failed: %s", self.camera.key, exc)
