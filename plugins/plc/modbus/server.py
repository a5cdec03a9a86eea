"""A pymodbus 3.16 TCP server holding the two register blocks of one unit id.

Used by the appliance's server role and by the PLC side when the appliance is
a client. Registers live in a ``SimDevice`` and are read and written through
the server's async get/set values (the supported API; the old datastore
contexts are deprecated). Only function codes 3, 6 and 16 are decoded; every
other one (diagnostics 8, report server id 17, device identification 43, file
records 21, ...) is answered with exception 0x01 before pymodbus parses it.
Other unit ids are answered with exception 0x0B (gateway target failed to
respond); addresses outside the two blocks with 0x02. One block is read-only
for Modbus clients: writing it is refused with exception 0x02.

Refusals are logged per client address through ``PeerFaults``: a first line,
then one summary a minute. Decoding only 3, 6 and 16 is also what keeps
pymodbus's parsers of other functions (an FC 21 record of odd length raised out
of ``data_received``: a 29-line asyncio traceback per packet) away from
unauthenticated input.
"""

from __future__ import annotations

import asyncio
import logging
from collections.abc import Callable
from dataclasses import dataclass

from pymodbus.constants import ExcCodes
from pymodbus.pdu import DecodePDU, ExceptionResponse, ModbusPDU
from pymodbus.server import ModbusTcpServer
from pymodbus.server.requesthandler import ServerRequestHandler
from pymodbus.simulator import DataType, SimData, SimDevice

from appliance.errors import InitialisationError, OperationError
from appliance.plc.peer_faults import Peer, PeerFaults
from plugins.plc.modbus.codec import REQUEST_COUNT, RESPONSE_COUNT
from plugins.plc.modbus.options import ModbusOptions

log = logging.getLogger(__name__)

SERVED_FUNCTION_CODES = frozenset({3, 6, 16})
_INTERNAL_FC = 16  # how this process writes its own registers
_EXCEPTION_NAMES = {code.value: code.name.lower().replace("_", " ") for code in ExcCodes}


@dataclass(frozen=True, slots=True)
class Block:
    name: str
    base: int
    count: int
    client_writable: bool

    def covers(self, address: int, count: int) -> bool:
        return self.base <= address and address + count <= self.base + self.count


def blocks(options: ModbusOptions, *, appliance_serves: bool) -> list[Block]:
    """The two blocks; clients may write only the block the other side owns."""
    return [Block("request", options.request_base, REQUEST_COUNT, client_writable=appliance_serves),
            Block("response", options.response_base, RESPONSE_COUNT, client_writable=not appliance_serves)]


async def _other_unit(*_args: object) -> ExcCodes:
    return ExcCodes.GATEWAY_NO_RESPONSE


class _ClientConnection(ServerRequestHandler):
    """One Modbus client's connection: reports each refusal with the client's address, and writes
    no answer to a connection that is closing."""

    server: _ExchangeServer

    def peer(self) -> Peer:
        transport = self.transport
        return transport.get_extra_info("peername") if transport is not None else None

    def server_send(self, pdu: ModbusPDU | None, addr: tuple | None) -> None:
        if isinstance(pdu, ExceptionResponse):
            self.server.on_refusal(self.peer(), pdu.function_code & 0x7F, pdu.exception_code)
        if self.transport is None or self.transport.is_closing():
            # a client that pipelined requests and left: asyncio logs "socket.send() raised
            # exception." for every answer written to the lost connection
            return
        super().server_send(pdu, addr)


def served_decoder() -> DecodePDU:
    """A server-side pymodbus decoder that knows only ``SERVED_FUNCTION_CODES``.

    pymodbus answers a function code its decoder does not know with exception 01 (illegal function).
    """
    decoder = DecodePDU(True)
    decoder.pdu_table = {fc: DecodePDU.pdu_table[fc] for fc in SERVED_FUNCTION_CODES}
    return decoder


class _ExchangeServer(ModbusTcpServer):
    """A pymodbus TCP server that decodes only ``SERVED_FUNCTION_CODES`` and names the clients it refuses."""

    def __init__(self, context: list[SimDevice], address: tuple[str, int],
                 on_refusal: Callable[[Peer, int, int], None]) -> None:
        super().__init__(context=context, address=address)
        self.on_refusal = on_refusal
        self.decoder = served_decoder()

    def callback_new_connection(self) -> _ClientConnection:
        return _ClientConnection(self, self.trace_packet, self.trace_pdu, self.trace_connect)


class RegisterServer:
    """Serves ``blocks`` for ``unit_id`` on ``host:port`` (port 0: a free one, see ``port``).

    ``on_client_write(block_name, registers)`` is called right after every
    accepted write by a Modbus client, with the whole block as it stands then.
    """

    def __init__(self, host: str, port: int, unit_id: int, blocks: list[Block],
                 on_client_write: Callable[[str, tuple[int, ...]], None] | None = None) -> None:
        self.host, self.requested_port, self.unit_id = host, port, unit_id
        self.blocks = blocks
        self._on_write = on_client_write
        self._server: ModbusTcpServer | None = None
        self._internal = False
        self._port = port
        self.refused: dict[str, int] = {"function": 0, "read_only": 0}
        self.faults = PeerFaults(log)

    @property
    def port(self) -> int:
        return self._port

    @property
    def running(self) -> bool:
        return self._server is not None

    async def start(self) -> None:
        if self._server is not None:
            return
        simdata = [SimData(b.base, count=b.count, datatype=DataType.REGISTERS) for b in self.blocks]
        device = SimDevice(self.unit_id, simdata=simdata, action=self._action)
        others = SimDevice(0, simdata=[SimData(0, count=65536, datatype=DataType.REGISTERS)], action=_other_unit)
        try:
            server = _ExchangeServer([device, others], (self.host, self.requested_port), self._on_refusal)
            await server.serve_forever(background=True)
        except (OSError, RuntimeError) as exc:
            raise InitialisationError(
                f"cannot serve Modbus TCP on {self.host}:{self.requested_port}: {exc}") from exc
        self._server = server
        transport = server.transport
        sockets = getattr(transport, "sockets", None) or ()
        if sockets:
            self._port = sockets[0].getsockname()[1]
        log.info("Modbus TCP server on %s:%d, unit %d", self.host, self._port, self.unit_id)

    async def stop(self) -> None:
        server, self._server = self._server, None
        if server is not None:
            await server.shutdown()
        self.faults.flush()

    async def read(self, address: int, count: int) -> list[int]:
        server = self._require()
        return list(await server.async_getValues(self.unit_id, 3, address, count))

    async def write(self, address: int, values: list[int]) -> None:
        """Write registers of this process in one operation (a Modbus read sees all or none)."""
        server = self._require()
        self._internal = True
        try:
            await server.async_setValues(self.unit_id, _INTERNAL_FC, address, values)
        except TypeError as exc:  # pymodbus reports a refused datastore update this way
            raise OperationError(f"cannot write registers {address}..{address + len(values) - 1}: {exc}") from exc
        finally:
            self._internal = False

    def _after_write(self, block: Block, start: int, registers: list[int]) -> None:
        if self._server is not None and self._on_write is not None:
            offset = block.base - start
            self._on_write(block.name, tuple(registers[offset:offset + block.count]))

    def _on_refusal(self, peer: Peer, function_code: int, exception_code: int) -> None:
        if exception_code == ExcCodes.ILLEGAL_FUNCTION:
            self.refused["function"] += 1
        name = _EXCEPTION_NAMES.get(exception_code, "unknown")
        self.faults.note(peer, f"Modbus request with function code {function_code} refused with exception "
                               f"{exception_code:02d} ({name})")

    def _require(self) -> ModbusTcpServer:
        if self._server is None:
            raise OperationError("the Modbus server is not running")
        return self._server

    async def _action(self, function_code: int, start: int, address: int, count: int,
                      registers: list[int], values: list[int] | list[bool] | None) -> ExcCodes | None:
        # Runs inside pymodbus before the registers change; it must not await.
        if self._internal:
            return None
        if values is None:
            return None
        for block in self.blocks:
            if block.covers(address, count):
                if not block.client_writable:
                    self.refused["read_only"] += 1
                    return ExcCodes.ILLEGAL_ADDRESS
                if self._on_write is not None:
                    # pymodbus stores the values when this returns; look at the block just after.
                    asyncio.get_running_loop().call_soon(self._after_write, block, start, registers)
                return None
        return ExcCodes.ILLEGAL_ADDRESS
