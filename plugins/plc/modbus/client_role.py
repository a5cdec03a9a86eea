"""Client role: the PLC is the Modbus server; the appliance polls the request block and writes the response.

The request block is read every ``poll_period_ms`` (one FC 3 read) and the whole
response block is written with one FC 16 write, so the PLC never sees DONE or
``result_seq`` before the values they cover. One supervisor task owns the
connection and reconnects with exponential backoff (appliance/backoff.py).
"""

from __future__ import annotations

import asyncio
import logging

from pymodbus.client import AsyncModbusTcpClient
from pymodbus.exceptions import ModbusException

from appliance.backoff import Backoff
from appliance.errors import OperationError
from appliance.plc.link import ResponseBlock
from plugins.plc.modbus.codec import REQUEST_COUNT, RESPONSE_COUNT, RegisterCodec
from plugins.plc.modbus.options import ModbusOptions
from plugins.plc.modbus.request_feed import RequestRegisterFeed

log = logging.getLogger(__name__)

READ_HOLDING_REGISTERS = 3  # the function code that reads the request block


class ClientRole:
    def __init__(self, options: ModbusOptions, codec: RegisterCodec, requests: RequestRegisterFeed) -> None:
        self.options = options
        self.codec = codec
        self.requests = requests
        self._client: AsyncModbusTcpClient | None = None
        self._supervisor: asyncio.Task[None] | None = None
        self._connected = False
        self._poll_started = 0.0
        self.reconnects = 0

    @property
    def connected(self) -> bool:
        return self._connected

    @property
    def port(self) -> int:
        """The PLC's port connected to."""
        return self.options.port

    async def open(self) -> None:
        if self._supervisor is not None:
            return
        o = self.options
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
        self._connected = False

    async def write_response(self, block: ResponseBlock) -> None:
        o = self.options
        regs = self.codec.encode_response(block)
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

    async def _supervise(self) -> None:
        o = self.options
        backoff = Backoff(o.reconnect_min_ms / 1000.0, o.reconnect_max_ms / 1000.0)
        faulted = False
        while True:
            client = AsyncModbusTcpClient(o.host, port=o.port, timeout=o.io_timeout_ms / 1000.0,
                                          retries=0, reconnect_delay=0, name="appliance")
            try:
                await self._connect(client)
                if faulted:
                    log.info("PLC %s:%d reachable again", o.host, o.port)
                    self.reconnects += 1
                faulted = False
                backoff.reset()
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
                self.requests.lost()
            await backoff.sleep()

    async def _connect(self, client: AsyncModbusTcpClient) -> None:
        """Connect and read the request block once; raises when either fails."""
        o = self.options
        async with asyncio.timeout(o.io_timeout_ms / 1000.0 * 2):
            ok = await client.connect()
        _raise_if_cancelling()
        if not ok:
            raise OperationError("connection refused or timed out")
        self._client = client
        self.requests.new_connection()
        await self._poll(client, first=True)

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
        self.requests.push(tuple(reply.registers))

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
