"""A PLC plugin as a third party would ship it (imported by test_plc_contract.py through an entry point).

``RelabelledModbus`` carries the Modbus exchange under its own key and fills in
only what ``PlcLink`` requires, so every optional hook keeps its default.
``LinkWithoutMap`` is what a plugin half written looks like.
"""

from __future__ import annotations

from typing import ClassVar

from appliance.plc.fields import RegisterRow
from appliance.plc.link import PlcLink, RequestBlock, ResponseBlock
from appliance.plc.plc_side import PlcSide
from plugins.plc.modbus import ModbusLink, ModbusOptions, plc_side, register_map


class RelabelledModbus(PlcLink):
    key: ClassVar[str] = "acme-modbus"
    Options: ClassVar[type[ModbusOptions]] = ModbusOptions

    def __init__(self, options: ModbusOptions | dict | None = None) -> None:
        self._modbus = ModbusLink(options)
        super().__init__(self._modbus.options)

    @classmethod
    def plc_side(cls, role: str, options: ModbusOptions | dict | None) -> PlcSide:
        return plc_side(role, options)

    @classmethod
    def register_map(cls, options: ModbusOptions | dict | None) -> list[RegisterRow]:
        return register_map(options)

    async def open(self) -> None:
        await self._modbus.open()

    async def close(self) -> None:
        await self._modbus.close()

    @property
    def connected(self) -> bool:
        return self._modbus.connected

    async def next_request(self, timeout_s: float) -> RequestBlock | None:
        return await self._modbus.next_request(timeout_s)

    async def write_response(self, block: ResponseBlock) -> None:
        await self._modbus.write_response(block)


class LinkWithoutMap(PlcLink):
    """Has a PLC side but no register map and no connection: load_protocol refuses it and names what lacks."""

    key: ClassVar[str] = "no-map"
    Options: ClassVar[type[ModbusOptions]] = ModbusOptions

    @classmethod
    def plc_side(cls, role: str, options: ModbusOptions | dict | None) -> PlcSide:
        return plc_side(role, options)
