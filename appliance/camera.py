"""The contract every camera source plugin fills in (live D455, playback, dataset, synthetic)."""

from __future__ import annotations

import abc
import asyncio
import time
from collections.abc import Mapping
from types import MappingProxyType
from typing import TYPE_CHECKING, Any, ClassVar

from appliance.domain import RGBDFrame
from appliance.errors import OperationError, OperationTimeout

if TYPE_CHECKING:
    from appliance.recording import RequestLog

# A blocking grab waits at most this long per call, so that a cancelled wait (shutdown) leaves no
# thread behind for longer than this: asyncio cannot stop a thread, only stop waiting for it.
GRAB_SLICE_S = 0.5


class SourceEnded(OperationError):
    """The source has delivered all it holds (a recording or dataset with ``loop`` off): reopening
    it would only play it again, so the camera stays down instead."""


class CameraSource(abc.ABC):
    """Delivers aligned RGB-D frames. The blocking ``_grab`` hook runs off the event loop.

    ``open()``/``close()`` are async, ``close()`` is safe twice; a source is an
    async context manager.
    """

    key: ClassVar[str]
    #: What the device says it is (name, serial, firmware), for the web page; empty for sources without one.
    device_info: Mapping[str, str] = MappingProxyType({})
    #: True for a source whose native library can crash the process (librealsense): the service
    #: then runs it in a child process (appliance/camera_process.py), so a crash is a camera fault.
    runs_in_child_process: ClassVar[bool] = False
    #: True for a source that plays files: ``validate-config`` opens it (in a child process) and reads
    #: a frame, so that a file the service cannot play is refused before the service starts.
    validate_by_opening: ClassVar[bool] = False
    #: Where a source that records writes the requests beside its recording (the service logs each
    #: request there once); None for a source that does not record.
    request_log: RequestLog | None = None

    def __init__(self, options: Any) -> None:
        self.options = options
        self.frames_delivered = 0

    @abc.abstractmethod
    async def open(self) -> None: ...

    @abc.abstractmethod
    async def close(self) -> None: ...

    @property
    def streaming(self) -> bool:
        """True while frames are arriving (READY depends on it)."""
        return True

    @property
    def pid(self) -> int | None:
        """The process the camera runs in when that is not this one (bench counts its CPU time); else None."""
        return None

    def ground_truth_for(self, frame_number: int) -> Any:
        """The ground truth a source that knows it (synthetic, dataset, rendered recording) holds for that
        frame (``appliance.recording.FrameGroundTruth``); None for a live camera."""
        return None

    @abc.abstractmethod
    def _grab(self, timeout_s: float) -> RGBDFrame:
        """Block until the next frame; its ``timestamp_s`` is ``time.monotonic()`` of capture completion."""

    async def frame_after(self, t_monotonic: float, timeout_s: float) -> RGBDFrame:
        """The first frame captured after ``t_monotonic`` (a request's arrival)."""
        deadline = time.monotonic() + timeout_s
        while True:
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                raise OperationTimeout(f"camera {self.key}: no frame within {timeout_s * 1000:.0f} ms")
            try:
                frame = await asyncio.to_thread(self._grab, min(remaining, GRAB_SLICE_S))
            except OperationTimeout as exc:
                if deadline - time.monotonic() > 0:
                    continue  # only this slice ran out
                if timeout_s <= GRAB_SLICE_S:
                    raise
                raise OperationTimeout(f"camera {self.key}: no frame within {timeout_s * 1000:.0f} ms") from exc
            except OperationError:
                raise
            except Exception as exc:  # translate library errors at the boundary
                raise OperationError(f"camera {self.key}: {exc}") from exc
            self.frames_delivered += 1
            if frame.timestamp_s > t_monotonic:
                return frame

    async def __aenter__(self) -> CameraSource:
        await self.open()
        return self

    async def __aexit__(self, *exc: object) -> None:
        await self.close()
