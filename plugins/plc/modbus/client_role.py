"""Modbus TCP PLC link (key ``modbus``), both roles, on pymodbus 3.16.

- ``client`` (default): the PLC is the Modbus server. The appliance polls the
  request block every ``poll_period_ms`` (one FC 3 read) and writes the whole
  response block with one FC 16 write, so the PLC never sees DONE or
  ``result_seq`` before the values they cover. A supervisor reconnects with
  exponential backoff.
- ``server``: the appliance serves both blocks for ``unit_id`` (FC 3, 6, 16);
  the response block is read-only for clients and is replaced in one datastore
  operation, so an FC 3 read sees a whole old or a whole new block.

The protocol plugin module interface used by ``plc-sim``, ``bench-plc`` and
``registers`` (see appliance/plc/sim.py): ``ModbusLink.Options``,
``plc_side(role, options)``, ``register_map(options)``, and the optional
``LOCATION_HEADING`` and ``bench_target_ms(options)``.
"""

from __future__ import annotations

import asyncio
import logging
from typing import ClassVar, Literal

from pydantic import BaseModel, ConfigDict, Field, model_validator
from pymodbus.client import AsyncModbusTcpClient
from pymodbus.exceptions import ModbusException

from appliance.errors import ConfigError, OperationError
from appliance.plc.feed import RequestFeed
from appliance.plc.fields import RegisterRow
from appliance.plc.link import PlcLink, RequestBlock, ResponseBlock
from appliance.plc.plc_side import PlcSide
from plugins.plc.modbus_codec import (
    REQUEST_COUNT,
    RESPONSE_COUNT,
    RegisterCodec,
    WordOrder,
    register_rows,
)
from plugins.plc.modbus_server import Block, RegisterServer

log = logging.getLogger(__name__)

READ_HOLDING_REGISTERS = 3  # the function code that reads the request block

# pymodbus logs every failed connect and timed-out request itself, again at each
# retry; this plugin reports a fault once when it starts and once when it ends.
# An explicitly configured "pymodbus" logger level is left alone.
if logging.getLogger("pymodbus").level == logging.NOTSET:
    logging.getLogger("pymodbus").setLevel(logging.CRITICAL)


class ModbusOptions(BaseModel):
    """``plc.options`` for ``plugin: modbus``."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    role: Literal["client", "server"] = Field(
        "client", description="client: the PLC is the Modbus server and the appliance polls it; "
                              "server: the appliance serves both blocks and the PLC polls it.")
    host: str = Field(
        "127.0.0.1", min_length=1,
        description="client: the PLC's address; server: the address to listen on (0.0.0.0 for all).")
    port: int = Field(502, ge=0, le=65535,
                      description="TCP port (server role: 0 picks a free one, for tests).")
    unit_id: int = Field(1, ge=1, le=255, description="Modbus unit (device) id of the exchange.")
    request_base: int = Field(0, ge=0, le=65536 - REQUEST_COUNT,
                              description="Address of the first request register (control), zero-based.")
    response_base: int = Field(100, ge=0, le=65536 - RESPONSE_COUNT,
                               description="Address of the first response register (status), zero-based.")
    word_order: WordOrder = Field(
        "ABCD", description="Order of the 4 bytes of a float32 over its two registers: ABCD (high word "
                            "first, big-endian), CDAB, BADC or DCBA.")
    poll_period_ms: float = Field(10.0, ge=1, le=10_000,
                                  description="client role: period of reading the request block, ms.")
    io_timeout_ms: float = Field(500.0, ge=10, le=60_000,
                                 description="Timeout of connecting and of every Modbus request, ms.")
    reconnect_min_ms: float = Field(100.0, ge=10, le=60_000,
                                    description="client role: first wait before reconnecting, ms (doubles).")
    reconnect_max_ms: float = Field(5000.0, ge=10, le=600_000,
                                    description="client role: longest wait between reconnect attempts, ms.")

    @model_validator(mode="after")
    def _consistent(self) -> ModbusOptions:
        req = range(self.request_base, self.request_base + REQUEST_COUNT)
        resp = range(self.response_base, self.response_base + RESPONSE_COUNT)
        if req.start < resp.stop and resp.start < req.stop:
            raise ValueError(f"request block {req.start}..{req.stop - 1} overlaps response block "
                             f"{resp.start}..{resp.stop - 1}")
        if self.reconnect_min_ms > self.reconnect_max_ms:
            raise ValueError("reconnect_min_ms must not exceed reconnect_max_ms")
        return self


def parse_options(options: object) -> ModbusOptions:
    if isinstance(options, ModbusOptions):
        return options
    try:
        return ModbusOptions.model_validate(options or {})
    except ValueError as exc:
        raise ConfigError(f"invalid Modbus options: {exc}") from exc


def blocks(options: ModbusOptions, *, appliance_serves: bool) -> list[Block]:
    """The two blocks; clients may write only the block the other side owns."""
    return [Block("request", options.request_base, REQUEST_COUNT, client_writable=appliance_serves),
            Block("response", options.response_base, RESPONSE_COUNT, client_writable=not appliance_serves)]


class ModbusLink(PlcLink):
    """The appliance's end of a Modbus TCP exchange."""

    key: ClassVar[str] = "modbus"
    Options: ClassVar[type[ModbusOptions]] = ModbusOptions

    def __init__(self, options: ModbusOptions | dict | None = None) -> None:
        opts = parse_options(options)
        super().__init__(opts)
        self.options: ModbusOptions = opts
        self.codec = RegisterCodec(opts.word_order)
        self._feed = RequestFeed()
        self._server: RegisterServer | None = None
        self._client: AsyncModbusTcpClient | None = None
        self._supervisor: asyncio.Task[None] | None = None
        self._connected = False
        self._last_regs: tuple[int, ...] | None = None
        self._poll_started = 0.0
        self.reconnects = 0

    @property
    def connected(self) -> bool:
        return self._connected

    @property
    def port(self) -> int:
        """The port served (server role; resolves port 0) or connected to."""
        return self._server.port if self._server is not None else self.options.port

    async def open(self) -> None:
        if self._server is not None or self._supervisor is not None:
            return
        o = self.options
        if o.role == "server":
            self._server = RegisterServer(o.host, o.port, o.unit_id, blocks(o, appliance_serves=True),
                                          on_client_write=self._on_client_write)
            await self._server.start()
            await self._server.write(o.response_base, self.codec.encode_response(ResponseBlock()))
            self._connected = True
            await self._snapshot()
        else:
            self._supervisor = asyncio.create_task(self._supervise(), name=f"modbus-client-{o.host}:{o.port}")

    async def close(self) -> None:
        task, self._supervisor = self._supervisor, None
        if task is not None:
            task.cancel()
            try:
                await task
            except asyncio.CancelledError:
                current = asyncio.current_task()
                if current is not None and current.cancelling():
                    raise
        server, self._server = self._server, None
        if server is not None:
            await server.stop()
        self._connected = False
        self._feed.lost()

    async def next_request(self, timeout_s: float) -> RequestBlock | None:
        if not self._connected:
            # Wait for the supervisor, but no longer than asked.
            block = await self._feed.next(timeout_s)
            return block if self._connected else None
        return await self._feed.next(timeout_s)

    async def write_response(self, block: ResponseBlock) -> None:
        o = self.options
        regs = self.codec.encode_response(block)
        if self._server is not None:
            await self._server.write(o.response_base, regs)
            return
        client = self._client
        if client is None or not self._connected:
            raise OperationError(f"PLC {o.host}:{o.port} not connected")
        try:
            async with asyncio.timeout(o.io_timeout_ms / 1000.0):
                reply = await client.write_registers(o.response_base, regs, device_id=o.unit_id)
        except (ModbusException, OSError, TimeoutError) as exc:
            client.close()  # the supervisor notices and reconnects
            raise OperationError(f"writing the response block to {o.host}:{o.port} failed: "
                                 f"{_reason(exc, o.io_timeout_ms)}") from exc
        if reply.isError():
            raise OperationError(f"PLC {o.host}:{o.port} refused the response block write "
                                 f"(FC16 at {o.response_base}, {RESPONSE_COUNT} registers): {reply}")

    # -------------------------------------------------------------- server role
    def _on_client_write(self, block_name: str, regs: tuple[int, ...]) -> None:
        if block_name == "request":
            self._push(regs)

    async def _snapshot(self) -> None:
        server = self._server
        if server is None:
            return
        regs = tuple(await server.read(self.options.request_base, REQUEST_COUNT))
        self._push(regs)

    def _push(self, regs: tuple[int, ...]) -> None:
        if regs != self._last_regs:  # compare raw registers: NaN-safe, exact
            self._last_regs = regs
            self._feed.push(self.codec.decode_request(regs))

    # -------------------------------------------------------------- client role
    async def _supervise(self) -> None:
        o = self.options
        delay = o.reconnect_min_ms / 1000.0
        faulted = False
        while True:
            client = AsyncModbusTcpClient(o.host, port=o.port, timeout=o.io_timeout_ms / 1000.0,
                                          retries=0, reconnect_delay=0, name="appliance")
            try:
                async with asyncio.timeout(o.io_timeout_ms / 1000.0 * 2):
                    ok = await client.connect()
                _raise_if_cancelling()
                if not ok:
                    raise OperationError("connection refused or timed out")
                self._client = client
                self._last_regs = None
                await self._poll(client, first=True)
                if faulted:
                    log.info("PLC %s:%d reachable again", o.host, o.port)
                    self.reconnects += 1
                faulted = False
                delay = o.reconnect_min_ms / 1000.0
                while True:
                    await self._poll(client)
            except Exception as exc:  # whatever the PLC sent or did, the link reconnects; it never dies
                if not faulted:
                    expected = isinstance(exc, (ModbusException, OSError, OperationError, TimeoutError))
                    log.warning("PLC %s:%d unreachable (%s); reconnecting with backoff", o.host, o.port,
                                _reason(exc, o.io_timeout_ms), exc_info=not expected)
                    faulted = True
            finally:
                self._connected = False
                self._client = None
                client.close()
                self._feed.lost()
            await asyncio.sleep(delay)
            delay = min(delay * 2, o.reconnect_max_ms / 1000.0)

    async def _poll(self, client: AsyncModbusTcpClient, first: bool = False) -> None:
        o = self.options
        if not first:
            await asyncio.sleep(self._poll_delay())
        self._poll_started = asyncio.get_running_loop().time()
        async with asyncio.timeout(o.io_timeout_ms / 1000.0):
            reply = await client.read_holding_registers(o.request_base, count=REQUEST_COUNT, device_id=o.unit_id)
        _raise_if_cancelling()
        if reply.isError():
            raise OperationError(f"PLC refused reading the request block (FC3 at {o.request_base}, "
                                 f"{REQUEST_COUNT} registers): {reply}")
        # A reply of another length or function would be decoded as a request it is not.
        if reply.function_code != READ_HOLDING_REGISTERS or len(reply.registers) != REQUEST_COUNT:
            raise OperationError(f"PLC answered reading the request block (FC3 at {o.request_base}, "
                                 f"{REQUEST_COUNT} registers) with function {reply.function_code} and "
                                 f"{len(reply.registers)} registers")
        self._connected = True  # before the push, so a woken next_request sees it
        self._push(tuple(reply.registers))

    def _poll_delay(self) -> float:
        # Fixed period from the start of the last read, not a fixed gap after it.
        elapsed = asyncio.get_running_loop().time() - self._poll_started
        return max(0.0, self.options.poll_period_ms / 1000.0 - elapsed)


def _reason(exc: BaseException, io_timeout_ms: float) -> str:
    """What went wrong, in words: a timeout's own text is empty."""
    if isinstance(exc, TimeoutError) and not str(exc):
        return f"no reply within {io_timeout_ms:g} ms (io_timeout_ms)"
    return str(exc) or type(exc).__name__


def _raise_if_cancelling() -> None:
    """pymodbus 3.16 swallows the cancellation of a request in flight and returns normally;
    without this check ``close()`` could wait forever for the supervisor to end."""
    task = asyncio.current_task()
    if task is not None and task.cancelling():
        raise asyncio.CancelledError


# ----------------------------------------------------------- plugin module API
def plc_side(role: str, options: ModbusOptions | dict | None = None) -> PlcSide:
    """The PLC's end for an appliance in ``role`` (client: a Modbus server; server: a client)."""
    from plugins.plc.modbus_plc import ModbusPlcClient, ModbusPlcServer

    opts = parse_options(options).model_copy(update={"role": role}) if role else parse_options(options)
    if opts.role == "client":
        return ModbusPlcServer(opts)
    return ModbusPlcClient(opts)


def register_map(options: ModbusOptions | dict | None = None) -> list[RegisterRow]:
    o = parse_options(options)
    return register_rows(o.request_base, o.response_base, o.word_order, o.unit_id)


LOCATION_HEADING = "address"


def bench_target_ms(options: ModbusOptions | dict | None = None) -> float:
    """Request-to-DONE p99 target over loopback: one poll period plus 5 ms."""
    return parse_options(options).poll_period_ms + 5.0
