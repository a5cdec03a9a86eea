"""OPC UA plugin (key ``opcua``): the PLC exchange as OPC UA variables and a ``Detect`` method.

Roles (docs/plc-interface.md, "OPC UA default address space"):
``server`` (default) hosts ``Objects/CarrierDetection`` at
``opc.tcp://0.0.0.0:4840/carrier-appliance``; ``client`` connects to the PLC's
server, subscribes to its request variables and writes its response variables.

For the PLC simulator and bench-plc the package also offers ``plc_side(role,
options)`` (sides.py, the PLC's end for an appliance in ``role``) and
``register_map(options)`` (registers.py, the rows ``carrier-appliance registers``
prints); ``OpcUaLink`` names both as its PlcLink class methods.
"""

from __future__ import annotations

from typing import ClassVar

from appliance.plc.fields import RegisterRow
from appliance.plc.link import DetectHandler, PlcLink, RequestBlock, ResponseBlock
from appliance.plc.plc_side import PlcSide
from plugins.plc.opcua import library_log
from plugins.plc.opcua.client_role import ClientRole
from plugins.plc.opcua.options import Options
from plugins.plc.opcua.registers import register_map
from plugins.plc.opcua.server_role import ServerRole
from plugins.plc.opcua.sides import OpcUaClientSide, OpcUaServerSide, plc_side

library_log.install()  # asyncua's tracebacks and per-message lines become summaries per peer

# bench-plc checks request-to-DONE p99 against this (subscription-driven, both roles).
BENCH_TARGET_MS = 20.0

__all__ = ["BENCH_TARGET_MS", "OpcUaClientSide", "OpcUaLink", "OpcUaServerSide", "Options", "plc_side",
           "register_map"]


class OpcUaLink(PlcLink):
    """The appliance's OPC UA link; the role in the options picks server or client behaviour."""

    key: ClassVar[str] = "opcua"
    Options: ClassVar[type[Options]] = Options
    location_heading: ClassVar[str] = "NodeId"

    def __init__(self, options: Options | None = None) -> None:
        options = options if options is not None else Options()
        super().__init__(options)
        self._impl: ServerRole | ClientRole = ServerRole(options) if options.role == "server" else ClientRole(options)

    # ------------------------------------------------------------ the PLC protocol
    @classmethod
    def plc_side(cls, role: str, options: Options | dict | None) -> PlcSide:
        return plc_side(role, options)

    @classmethod
    def register_map(cls, options: Options | dict | None) -> list[RegisterRow]:
        return register_map(options)

    @classmethod
    def loopback_options(cls, port: int) -> dict[str, object]:
        """Option keys that put both ends on 127.0.0.1:``port`` (bench-plc, tests)."""
        return {"endpoint": f"opc.tcp://127.0.0.1:{port}/carrier-appliance"}

    @classmethod
    def bench_target_ms(cls, options: Options | dict | None) -> float:
        return BENCH_TARGET_MS

    @property
    def address(self) -> str:
        return self.options.effective_endpoint

    # ------------------------------------------------------------ the connection
    async def open(self) -> None:
        await self._impl.open()

    async def close(self) -> None:
        await self._impl.close()

    @property
    def connected(self) -> bool:
        return self._impl.connected

    async def next_request(self, timeout_s: float) -> RequestBlock | None:
        return await self._impl.next_request(timeout_s)

    async def write_response(self, block: ResponseBlock) -> None:
        await self._impl.write_response(block)

    def set_detect_handler(self, handler: DetectHandler | None) -> None:
        if isinstance(self._impl, ServerRole):  # only the server role serves the Detect method
            self._impl.set_detect_handler(handler)

    async def wait_connected(self, timeout_s: float) -> bool:
        """Client role: wait until the PLC is reachable (the server role is reachable once open)."""
        if isinstance(self._impl, ClientRole):
            return await self._impl.wait_connected(timeout_s)
        return self.connected
