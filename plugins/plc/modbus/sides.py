"""The PLC's end of a Modbus TCP exchange, for the simulator, benchmarks and tests.

- ``ModbusPlcServer`` plays a PLC that is the Modbus server (appliance role
  ``client``): it holds both blocks, the appliance polls and writes into it.
- ``ModbusPlcClient`` plays a PLC that is a Modbus client (appliance role
  ``server``): one FC 16 write of the request block, one FC 3 read of the
  response block.
"""

from __future__ import annotations

import asyncio

from pymodbus.client import AsyncModbusTcpClient
from pymodbus.exceptions import ModbusException

from appliance.errors import InitialisationError, OperationError
from appliance.plc.link import RequestBlock, ResponseBlock
from appliance.plc.plc_side import PlcSide
from plugins.plc.modbus.codec import REQUEST_COUNT, RESPONSE_COUNT, RegisterCodec
from plugins.plc.modbus.options import ModbusOptions, parse_options
from plugins.plc.modbus.server import RegisterServer, blocks


class _ModbusPlcSide(PlcSide):
    """What both Modbus PLC roles share: validated options, the register codec and the poll period."""

    def __init__(self, options: ModbusOptions | dict | None = None) -> None:
        opts = parse_options(options)
        super().__init__(opts)
        self.options: ModbusOptions = opts
        self.codec = RegisterCodec(opts.word_order)
        self.poll_period_s = opts.poll_period_ms / 1000.0


class ModbusPlcServer(_ModbusPlcSide):
    """A PLC that serves the blocks on ``options.host:port`` (port 0: see ``port``)."""

    def __init__(self, options: ModbusOptions | dict | None = None) -> None:
        super().__init__(options)
        self._server: RegisterServer | None = None
        self._written = asyncio.Event()
        self.appliance_writes = 0
        self._seen_writes = 0
        self._kept: tuple[list[int], list[int]] | None = None

    @property
    def port(self) -> int:
        return self._server.port if self._server is not None else self.options.port

    @property
    def refused(self) -> dict[str, int]:
        """Writes and function codes the server refused (the appliance should cause none)."""
        return dict(self._server.refused) if self._server is not None else {}

    async def open(self) -> None:
        if self._server is not None:
            return
        o = self.options
        server = RegisterServer(o.host, o.port, o.unit_id, blocks(o, appliance_serves=False),
                                on_client_write=self._on_write)
        await server.start()
        self._server = server
        # A PLC keeps its memory over a network outage: reopening restores both blocks.
        request, response = self._kept or (self.codec.encode_request(RequestBlock()), [0] * RESPONSE_COUNT)
        await server.write(o.request_base, request)
        await server.write(o.response_base, response)

    async def close(self) -> None:
        server = self._server
        if server is not None:
            o = self.options
            self._kept = (await server.read(o.request_base, REQUEST_COUNT),
                          await server.read(o.response_base, RESPONSE_COUNT))
            self._server = None
            await server.stop()

    def _require(self) -> RegisterServer:
        if self._server is None:
            raise OperationError("the PLC-side Modbus server is not running")
        return self._server

    def _on_write(self, block_name: str, _regs: tuple[int, ...]) -> None:
        if block_name == "response":
            self.appliance_writes += 1
            self._written.set()

    async def write_request(self, block: RequestBlock) -> None:
        await self._require().write(self.options.request_base, self.codec.encode_request(block))

    async def read_response(self) -> ResponseBlock:
        regs = await self._require().read(self.options.response_base, RESPONSE_COUNT)
        return self.codec.decode_response(regs)

    async def next_response(self, timeout_s: float) -> ResponseBlock:
        # A write since the last next_response counts, so none is missed between calls.
        if self.appliance_writes == self._seen_writes:
            self._written.clear()
            try:
                async with asyncio.timeout(max(0.0, timeout_s)):
                    await self._written.wait()
            except TimeoutError:
                pass
        self._seen_writes = self.appliance_writes
        return await self.read_response()


class ModbusPlcClient(_ModbusPlcSide):
    """A PLC that is a Modbus client of the appliance at ``options.host:port``."""

    def __init__(self, options: ModbusOptions | dict | None = None) -> None:
        super().__init__(options)
        self._client: AsyncModbusTcpClient | None = None
        self._last_read = 0.0

    async def open(self) -> None:
        if self._client is not None:
            return
        o = self.options
        client = AsyncModbusTcpClient(o.host, port=o.port, timeout=o.io_timeout_ms / 1000.0, retries=0,
                                      reconnect_delay=0, name="plc")
        try:
            async with asyncio.timeout(o.io_timeout_ms / 1000.0 * 2):
                ok = await client.connect()
        except TimeoutError:
            ok = False
        if not ok:
            client.close()
            raise InitialisationError(f"cannot connect to the appliance at {o.host}:{o.port}")
        self._client = client

    async def close(self) -> None:
        client, self._client = self._client, None
        if client is not None:
            client.close()

    async def _call(self, what: str, call):  # noqa: ANN001 - a pymodbus request coroutine
        o = self.options
        try:
            async with asyncio.timeout(o.io_timeout_ms / 1000.0):
                reply = await call
        except (ModbusException, OSError, TimeoutError) as exc:
            raise OperationError(f"{what} at {o.host}:{o.port} failed: {exc}") from exc
        if reply.isError():
            raise OperationError(f"{what} at {o.host}:{o.port} refused: {reply}")
        return reply

    def _require(self) -> AsyncModbusTcpClient:
        if self._client is None:
            raise OperationError("the PLC-side Modbus client is not connected")
        return self._client

    async def write_request(self, block: RequestBlock) -> None:
        o = self.options
        regs = self.codec.encode_request(block)
        await self._call("writing the request block",
                         self._require().write_registers(o.request_base, regs, device_id=o.unit_id))

    async def read_response(self) -> ResponseBlock:
        o = self.options
        reply = await self._call("reading the response block", self._require().read_holding_registers(
            o.response_base, count=RESPONSE_COUNT, device_id=o.unit_id))
        return self.codec.decode_response(reply.registers)

    async def next_response(self, timeout_s: float) -> ResponseBlock:
        # Poll at a fixed rate, like a PLC task cycle: the next read is one period
        # after the start of the last one, not one period after a write.
        loop = asyncio.get_running_loop()
        wait = self._last_read + self.poll_period_s - loop.time()
        if wait > 0:
            await asyncio.sleep(min(wait, max(0.0, timeout_s)))
        self._last_read = loop.time()
        return await self.read_response()


def plc_side(role: str, options: ModbusOptions | dict | None = None) -> PlcSide:
    """The PLC's end for an appliance in ``role`` (client: a Modbus server; server: a client)."""
    opts = parse_options(options).model_copy(update={"role": role}) if role else parse_options(options)
    if opts.role == "client":
        return ModbusPlcServer(opts)
    return ModbusPlcClient(opts)
