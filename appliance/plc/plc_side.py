"""The PLC's end of the exchange, for the PLC simulator, benchmarks and tests.

Each protocol plugin provides one ``PlcSide`` per appliance role: when the
appliance is a client, the PLC side is a server holding both blocks; when the
appliance is a server, the PLC side is a client writing the request block and
reading the response block.
"""

from __future__ import annotations

import abc
import asyncio
from typing import Any

from appliance.plc.link import RequestBlock, ResponseBlock


class PlcSide(abc.ABC):
    #: How often the default ``next_response`` polls, seconds.
    poll_period_s: float = 0.01

    def __init__(self, options: Any) -> None:
        self.options = options

    @abc.abstractmethod
    async def open(self) -> None: ...

    @abc.abstractmethod
    async def close(self) -> None: ...

    @abc.abstractmethod
    async def write_request(self, block: RequestBlock) -> None:
        """Write the request block (PLC order: data and request_id first, control last)."""

    @abc.abstractmethod
    async def read_response(self) -> ResponseBlock:
        """Read the whole response block in one consistent read where the protocol allows."""

    async def next_response(self, timeout_s: float) -> ResponseBlock:
        """The response block once it may have changed, at the latest after ``timeout_s``.

        This default polls (waits ``poll_period_s``, then reads); a side that is told
        of the appliance's writes (a PLC-side server) returns as soon as one lands.
        """
        await asyncio.sleep(max(0.0, min(self.poll_period_s, timeout_s)))
        return await self.read_response()

    async def __aenter__(self) -> PlcSide:
        await self.open()
        return self

    async def __aexit__(self, *exc: object) -> None:
        await self.close()
