"""Sees every response block the appliance writes, so statistics count what the PLC got.

Some answers never reach the service's ``detect`` (BAD_REQUEST, UNKNOWN_CARRIER_TYPE
and TIMEOUT come from the handshake itself); the tap wraps the PLC link and
reports each block with a new ``result_seq`` after it was written.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from appliance.plc.link import DetectHandler, PlcConnection, PlcLink, RequestBlock, ResponseBlock


class ResponseTap(PlcConnection):
    """A connection that forwards everything to the plugin's link ``inner`` and calls ``on_result(block)`` per
    new result written. Not a PlcLink itself: the protocol's class hooks belong to the plugin it wraps."""

    def __init__(self, inner: PlcLink, on_result: Callable[[ResponseBlock], None]) -> None:
        super().__init__(inner.options)
        self.inner = inner
        self.key = inner.key  # type: ignore[misc]  # reports as the plugin it wraps
        self._on_result = on_result
        self._last_seq: int | None = None

    def __getattr__(self, name: str) -> Any:  # plugin extras (port, reconnects, ...) stay visible
        return getattr(self.inner, name)

    async def open(self) -> None:
        await self.inner.open()

    async def close(self) -> None:
        await self.inner.close()

    @property
    def connected(self) -> bool:
        return self.inner.connected

    async def next_request(self, timeout_s: float) -> RequestBlock | None:
        return await self.inner.next_request(timeout_s)

    async def write_response(self, block: ResponseBlock) -> None:
        await self.inner.write_response(block)
        if self._last_seq is None:
            self._last_seq = block.result_seq  # the first block after start: not a new result
            if block.result_seq == 0:
                return
        if block.result_seq != self._last_seq:
            self._last_seq = block.result_seq
            self._on_result(block)

    def set_detect_handler(self, handler: DetectHandler | None) -> None:
        self.inner.set_detect_handler(handler)
