"""Server role: the appliance serves both blocks for ``unit_id`` (FC 3, 6, 16) and the PLC polls it.

The response block is read-only for Modbus clients and is replaced in one
datastore operation, so an FC 3 read sees a whole old or a whole new block.
"""

from __future__ import annotations

from appliance.errors import OperationError
from appliance.plc.link import ResponseBlock
from plugins.plc.modbus.codec import REQUEST_COUNT, RegisterCodec
from plugins.plc.modbus.options import ModbusOptions
from plugins.plc.modbus.request_feed import RequestRegisterFeed
from plugins.plc.modbus.server import RegisterServer, blocks


class ServerRole:
    def __init__(self, options: ModbusOptions, codec: RegisterCodec, requests: RequestRegisterFeed) -> None:
        self.options = options
        self.codec = codec
        self.requests = requests
        self._server: RegisterServer | None = None
        self._connected = False
        self.reconnects = 0  # a server has no connection of its own to restore

    @property
    def connected(self) -> bool:
        return self._connected

    @property
    def port(self) -> int:
        """The port served (resolves port 0 once open)."""
        return self._server.port if self._server is not None else self.options.port

    async def open(self) -> None:
        if self._server is not None:
            return
        o = self.options
        self._server = RegisterServer(o.host, o.port, o.unit_id, blocks(o, appliance_serves=True),
                                      on_client_write=self._on_client_write)
        await self._server.start()
        await self._server.write(o.response_base, self.codec.encode_response(ResponseBlock()))
        self._connected = True
        await self._snapshot()

    async def close(self) -> None:
        server, self._server = self._server, None
        if server is not None:
            await server.stop()
        self._connected = False

    async def write_response(self, block: ResponseBlock) -> None:
        o = self.options
        if self._server is None:
            raise OperationError(f"PLC {o.host}:{o.port} not connected")
        await self._server.write(o.response_base, self.codec.encode_response(block))

    def _on_client_write(self, block_name: str, regs: tuple[int, ...]) -> None:
        if block_name == "request":
            self.requests.push(regs)

    async def _snapshot(self) -> None:
        server = self._server
        if server is None:
            return
        regs = tuple(await server.read(self.options.request_base, REQUEST_COUNT))
        self.requests.push(regs)
