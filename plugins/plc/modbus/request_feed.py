"""The request block as both roles read it: register snapshots in, each changed block once out."""

from __future__ import annotations

from appliance.plc.feed import RequestFeed
from appliance.plc.link import RequestBlock
from plugins.plc.modbus.codec import RegisterCodec


class RequestRegisterFeed:
    """Decodes request-block registers and queues a block whenever the registers changed."""

    def __init__(self, codec: RegisterCodec) -> None:
        self.codec = codec
        self._feed = RequestFeed()
        self._last_regs: tuple[int, ...] | None = None

    def push(self, regs: tuple[int, ...]) -> None:
        if regs != self._last_regs:  # compare raw registers: NaN-safe, exact
            self._last_regs = regs
            self._feed.push(self.codec.decode_request(regs))

    def new_connection(self) -> None:
        """The first read of a new connection is queued even when its registers did not change."""
        self._last_regs = None

    def lost(self) -> None:
        self._feed.lost()

    async def next(self, timeout_s: float) -> RequestBlock | None:
        return await self._feed.next(timeout_s)
