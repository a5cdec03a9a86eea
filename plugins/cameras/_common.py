"""Shared by the replaying sources (playback, dataset, synthetic): pacing and ground truth by frame number."""

from __future__ import annotations

import time
from collections import OrderedDict

from appliance.recording import FrameGroundTruth


class Pacer:
    """Delivers frames no faster than their spacing in the stream.

    A consumer that falls behind gets the next frame at once: the sequence
    pauses rather than drops frames, so a demo or an evaluation sees every
    frame of an approach in order (a live camera would drop instead; replay
    latency is therefore at most one frame period optimistic).
    """

    def __init__(self) -> None:
        self._last_due: float | None = None
        self._pending_due: float | None = None

    def reset(self) -> None:
        self._last_due = self._pending_due = None

    def sleep_until_near_due(self, interval_s: float, lead_s: float, deadline: float) -> None:
        """Sleep until ``lead_s`` before the next frame would be due, if that is later than now.

        A source that reads and converts its next frame only then, rather than right after
        delivering the last one, does that work while the consumer is idle instead of
        while it processes the frame just delivered (which is what a live camera does too).
        """
        if self._last_due is None or self._pending_due is not None:
            return
        wake = min(self._last_due + max(interval_s, 0.0) - lead_s, deadline)
        now = time.monotonic()
        if wake > now:
            time.sleep(wake - now)

    def wait(self, interval_s: float, deadline: float) -> bool:
        """Sleep until the next frame is due (``interval_s`` after the last one).

        False when it is due only after the deadline; call again for the same frame. A frame that
        is already due is delivered even when the deadline has passed: the source's own work for
        it (rendering, reading) made it late, and a slow source is not a missing frame.
        """
        now = time.monotonic()
        if self._pending_due is None:
            last = self._last_due
            self._pending_due = now if last is None else max(last + max(interval_s, 0.0), now)
        due = self._pending_due
        if due > deadline and due > now:
            time.sleep(max(0.0, deadline - now))
            return False
        if due > now:
            time.sleep(due - now)
        self._last_due, self._pending_due = due, None
        return True


class GroundTruthStore:
    """Ground truth of the most recent frames, by frame number (bounded)."""

    def __init__(self, capacity: int = 512) -> None:
        self._items: OrderedDict[int, FrameGroundTruth] = OrderedDict()
        self.capacity = capacity

    def put(self, gt: FrameGroundTruth) -> None:
        self._items[gt.frame_number] = gt
        self._items.move_to_end(gt.frame_number)
        while len(self._items) > self.capacity:
            self._items.popitem(last=False)

    def get(self, frame_number: int) -> FrameGroundTruth | None:
        return self._items.get(frame_number)

    def clear(self) -> None:
        self._items.clear()
