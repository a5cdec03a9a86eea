"""Register layout and 32-bit encoding of the Modbus map (docs/plc-interface.md).

Offsets are relative to the block bases (``request_base``, ``response_base``).
16-bit fields are plain Modbus registers; a float32 takes two registers whose
word and byte order is configurable:

    bytes of the IEEE-754 big-endian value: A B C D
    ABCD -> [AB, CD]   CDAB -> [CD, AB]   BADC -> [BA, DC]   DCBA -> [DC, BA]
"""

from __future__ import annotations

import math
import struct
from typing import Literal

from appliance.plc.link import RequestBlock, ResponseBlock

WordOrder = Literal["ABCD", "CDAB", "BADC", "DCBA"]
WORD_ORDERS: tuple[WordOrder, ...] = ("ABCD", "CDAB", "BADC", "DCBA")

# field -> (offset, kind); kind "u16" or "f32"
REQUEST_LAYOUT: dict[str, tuple[int, str]] = {
    "control": (0, "u16"), "request_id": (1, "u16"), "carrier_type": (2, "u16"),
    "plc_heartbeat": (3, "u16"), "expected_depth": (4, "f32"), "expected_offset": (6, "f32"),
    "expected_yaw": (8, "f32"),
}
RESPONSE_LAYOUT: dict[str, tuple[int, str]] = {
    "status": (0, "u16"), "response_id": (1, "u16"), "result_code": (2, "u16"), "heartbeat": (3, "u16"),
    "depth": (4, "f32"), "offset": (6, "f32"), "yaw": (8, "f32"), "confidence": (10, "f32"),
    "result_seq": (12, "u16"), "processing_ms": (13, "u16"), "frame_age_ms": (14, "u16"),
}
REQUEST_COUNT = 10
RESPONSE_COUNT = 15


def float_to_registers(value: float, order: WordOrder) -> tuple[int, int]:
    try:
        a, b, c, d = struct.pack(">f", value)
    except OverflowError:  # beyond float32: the nearest float32 is infinity
        a, b, c, d = struct.pack(">f", math.copysign(math.inf, value))
    if order == "ABCD":
        return (a << 8) | b, (c << 8) | d
    if order == "CDAB":
        return (c << 8) | d, (a << 8) | b
    if order == "BADC":
        return (b << 8) | a, (d << 8) | c
    return (d << 8) | c, (b << 8) | a  # DCBA


def registers_to_float(r0: int, r1: int, order: WordOrder) -> float:
    h0, l0, h1, l1 = r0 >> 8, r0 & 0xFF, r1 >> 8, r1 & 0xFF
    if order == "ABCD":
        raw = bytes((h0, l0, h1, l1))
    elif order == "CDAB":
        raw = bytes((h1, l1, h0, l0))
    elif order == "BADC":
        raw = bytes((l0, h0, l1, h1))
    else:  # DCBA
        raw = bytes((l1, h1, l0, h0))
    return struct.unpack(">f", raw)[0]


def _encode(values: dict[str, float | int], layout: dict[str, tuple[int, str]], count: int,
            order: WordOrder) -> list[int]:
    regs = [0] * count
    for name, (offset, kind) in layout.items():
        value = values[name]
        if kind == "u16":
            regs[offset] = int(value) & 0xFFFF
        else:
            regs[offset], regs[offset + 1] = float_to_registers(float(value), order)
    return regs


def _decode(regs: list[int] | tuple[int, ...], layout: dict[str, tuple[int, str]], count: int,
            order: WordOrder) -> dict[str, float | int]:
    if len(regs) != count:
        raise ValueError(f"expected {count} registers, got {len(regs)}")
    out: dict[str, float | int] = {}
    for name, (offset, kind) in layout.items():
        out[name] = regs[offset] if kind == "u16" else registers_to_float(regs[offset], regs[offset + 1], order)
    return out


class RegisterCodec:
    """Blocks to registers and back for one word order."""

    def __init__(self, word_order: WordOrder = "ABCD") -> None:
        if word_order not in WORD_ORDERS:
            raise ValueError(f"word_order must be one of {', '.join(WORD_ORDERS)}, got {word_order!r}")
        self.word_order = word_order

    def encode_request(self, block: RequestBlock) -> list[int]:
        return _encode({n: getattr(block, n) for n in REQUEST_LAYOUT}, REQUEST_LAYOUT, REQUEST_COUNT,
                       self.word_order)

    def decode_request(self, regs: list[int] | tuple[int, ...]) -> RequestBlock:
        return RequestBlock(**_decode(regs, REQUEST_LAYOUT, REQUEST_COUNT, self.word_order))  # type: ignore[arg-type]

    def encode_response(self, block: ResponseBlock) -> list[int]:
        return _encode({n: getattr(block, n) for n in RESPONSE_LAYOUT}, RESPONSE_LAYOUT, RESPONSE_COUNT,
                       self.word_order)

    def decode_response(self, regs: list[int] | tuple[int, ...]) -> ResponseBlock:
        return ResponseBlock(**_decode(regs, RESPONSE_LAYOUT, RESPONSE_COUNT, self.word_order))  # type: ignore[arg-type]
