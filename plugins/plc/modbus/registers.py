"""The Modbus rows of ``carrier-appliance registers``: address, type and meaning of every field."""

from __future__ import annotations

from appliance.plc.fields import FIELDS, RegisterRow
from plugins.plc.modbus.codec import REQUEST_LAYOUT, RESPONSE_LAYOUT, WordOrder
from plugins.plc.modbus.options import ModbusOptions, parse_options


def register_rows(request_base: int, response_base: int, word_order: WordOrder,
                  unit_id: int) -> list[RegisterRow]:
    """The effective map, one row per field, request block first."""
    rows = []
    for block, base, layout in (("request", request_base, REQUEST_LAYOUT),
                                ("response", response_base, RESPONSE_LAYOUT)):
        for name, (offset, kind) in layout.items():
            info = FIELDS[name]
            address = base + offset
            location = f"{address}" if kind == "u16" else f"{address}-{address + 1}"
            unit = f" [{info.unit}]" if info.unit else ""
            encoding = (f"holding register, unit {unit_id}" if kind == "u16"
                        else f"2 holding registers, {word_order}, unit {unit_id}")
            rows.append(RegisterRow(name, block, location, info.type, encoding, info.meaning + unit))
    return rows


def register_map(options: ModbusOptions | dict | None = None) -> list[RegisterRow]:
    """The map ``carrier-appliance registers`` prints for these options (addresses zero-based)."""
    o = parse_options(options)
    return register_rows(o.request_base, o.response_base, o.word_order, o.unit_id)
