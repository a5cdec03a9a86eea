"""Hands request-block snapshots from a link's reader to ``PlcLink.next_request``.

Every change is queued in order (bounded), so a REQUEST edge that the reader
saw is never coalesced away before the handshake sees it.
"""

from __future__ import annotations

import asyncio
from collections import deque

from appliance.plc.link import RequestBlock


class RequestFeed:
    def __init__(self, max_pending: int = 256) -> None:
        self._pending: deque[RequestBlock] = deque(maxlen=max_pending)
        self._current: RequestBlock | None = None
        self._changed = asyncio.Event()

    @property
    def current(self) -> RequestBlock | None:
        return self._current

    def push(self, block: RequestBlock) -> None:
        """A changed block (the caller decides what changed, e.g. on raw registers)."""
        self._current = block
        self._pending.append(block)
        self._changed.set()

    def lost(self) -> None:
        """The PLC became unreachable: no current block until the next push."""
        self._current = None
        self._pending.clear()
        self._changed.set()

    async def next(self, timeout_s: float) -> RequestBlock | None:
        """The oldest unseen change, else the current block after at most ``timeout_s``."""
        if not self._pending:
            self._changed.clear()
            try:
                async with asyncio.timeout(timeout_s):
                    await self._changed.wait()
            except TimeoutError:
                pass
        if self._pending:
            return self._pending.popleft()
        return self._current
