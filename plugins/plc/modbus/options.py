"""``plc.options`` of the Modbus TCP plugin, validated once at load time."""

from __future__ import annotations

from typing import Literal

from pydantic import BaseModel, ConfigDict, Field, model_validator

from appliance.errors import ConfigError
from plugins.plc.modbus.codec import REQUEST_COUNT, RESPONSE_COUNT, WordOrder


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
