"""The PLC's end of the exchange, for the PLC simulator, benchmarks and tests.

Each protocol plugin provides one ``PlcSide`` per appliance role: when the
appliance is a client, the PLC side is a server holding both blocks; when the
appliance is a server, the PLC side is a client writing the request block and
reading the response block.
"""

from __future__ import annotations

import abc
from typing import Any

from appliance.plc.link import RequestBlock, ResponseBlock


class PlcSide(abc.ABC):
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

    async def __aenter__(self) -> PlcSide:
        await self.open()
        return self

    async def __aexit__(self, *exc: object) -> None:
        await self.close()
