"""Modbus TCP plugin (key ``modbus``), both roles, on pymodbus 3.16.

- ``client`` (default, client_role.py): the PLC is the Modbus server; the
  appliance polls the request block and writes the whole response block in one
  FC 16 write. A supervisor reconnects with exponential backoff.
- ``server`` (server_role.py): the appliance serves both blocks for ``unit_id``
  (server.py, FC 3, 6 and 16 only); the response block is read-only for clients.

The rest of the package: options.py (``plc.options``), codec.py (register
layout and float32 word orders), registers.py (the rows of ``carrier-appliance
registers``), sides.py (the PLC's end, for the simulator, bench-plc and tests).
"""

from __future__ import annotations

import logging
from typing import ClassVar

from appliance.plc.fields import RegisterRow
from appliance.plc.link import PlcLink, RequestBlock, ResponseBlock
from appliance.plc.plc_side import PlcSide
from plugins.plc.modbus.client_role import ClientRole
from plugins.plc.modbus.codec import RegisterCodec
from plugins.plc.modbus.options import ModbusOptions, parse_options
from plugins.plc.modbus.registers import register_map
from plugins.plc.modbus.request_feed import RequestRegisterFeed
from plugins.plc.modbus.server_role import ServerRole
from plugins.plc.modbus.sides import ModbusPlcClient, ModbusPlcServer, plc_side

# pymodbus logs every failed connect and timed-out request itself, again at each
# retry; this plugin reports a fault once when it starts and once when it ends.
# An explicitly configured "pymodbus" logger level is left alone.
if logging.getLogger("pymodbus").level == logging.NOTSET:
    logging.getLogger("pymodbus").setLevel(logging.CRITICAL)

__all__ = ["ModbusLink", "ModbusOptions", "ModbusPlcClient", "ModbusPlcServer", "parse_options", "plc_side",
           "register_map"]


class ModbusLink(PlcLink):
    """The appliance's end of a Modbus TCP exchange; the role in the options picks client or server."""

    key: ClassVar[str] = "modbus"
    Options: ClassVar[type[ModbusOptions]] = ModbusOptions
    location_heading: ClassVar[str] = "address"

    def __init__(self, options: ModbusOptions | dict | None = None) -> None:
        opts = parse_options(options)
        super().__init__(opts)
        self.options: ModbusOptions = opts
        self.codec = RegisterCodec(opts.word_order)
        self._requests = RequestRegisterFeed(self.codec)
        role = ServerRole if opts.role == "server" else ClientRole
        self._role: ServerRole | ClientRole = role(opts, self.codec, self._requests)

    # ------------------------------------------------------------ the PLC protocol
    @classmethod
    def plc_side(cls, role: str, options: ModbusOptions | dict | None) -> PlcSide:
        return plc_side(role, options)

    @classmethod
    def register_map(cls, options: ModbusOptions | dict | None) -> list[RegisterRow]:
        return register_map(options)

    @classmethod
    def bench_target_ms(cls, options: ModbusOptions | dict | None) -> float:
        """Request-to-DONE p99 target over loopback: one poll period plus 5 ms."""
        return parse_options(options).poll_period_ms + 5.0

    # ------------------------------------------------------------ the connection
    @property
    def connected(self) -> bool:
        return self._role.connected

    @property
    def port(self) -> int:
        """The port served (server role; resolves port 0) or connected to."""
        return self._role.port

    @property
    def reconnects(self) -> int:
        """Client role: how often the PLC became reachable again after a fault."""
        return self._role.reconnects

    async def open(self) -> None:
        await self._role.open()

    async def close(self) -> None:
        await self._role.close()
        self._requests.lost()

    async def next_request(self, timeout_s: float) -> RequestBlock | None:
        if not self.connected:
            # Wait for the supervisor, but no longer than asked.
            block = await self._requests.next(timeout_s)
            return block if self.connected else None
        return await self._requests.next(timeout_s)

    async def write_response(self, block: ResponseBlock) -> None:
        await self._role.write_response(block)
