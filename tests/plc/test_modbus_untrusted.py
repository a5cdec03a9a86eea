"""The Modbus server role facing clients it cannot trust: raw frames over real loopback sockets.

Only function codes 3, 6 and 16 are served; every other one gets exception 01.
A flood of bad frames leaves one journal line per cause and client address,
then a summary, and never a traceback.
"""

from __future__ import annotations

import asyncio
import struct

import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st
from plc_parts import Journal
from pymodbus.exceptions import ModbusIOException
from pymodbus.framer import FramerSocket

from plugins.plc.modbus import ModbusLink
from plugins.plc.modbus.server import served_decoder

pytestmark = pytest.mark.timeout(60)

# An FC 21 (write file record) request whose one record announces 2 registers and carries 3 bytes:
# pymodbus 3.16's parser raised out of data_received (a 29-line asyncio traceback per packet).
FC21_ODD_RECORD = bytes([0x15, 10, 6, 0, 1, 0, 0, 0, 2, 0xAA, 0xBB, 0xCC])
UNSERVED = {
    "FC 8 return query data": bytes([8, 0, 0, 0x12, 0x34]),
    "FC 8 restart communications": bytes([8, 0, 1, 0, 0]),
    "FC 8 force listen-only": bytes([8, 0, 4, 0, 0]),
    "FC 17 report server id": bytes([17]),
    "FC 43 read device identification": bytes([0x2B, 0x0E, 1, 0]),
    "FC 21 odd record": FC21_ODD_RECORD,
    "FC 20 read file record": bytes([0x14, 7, 6, 0, 1, 0, 0, 0, 1]),
    "FC 24 read FIFO queue": bytes([0x18, 0, 0]),
    "FC 1 read coils": bytes([1, 0, 0, 0, 1]),
    "FC 4 read input registers": bytes([4, 0, 0, 0, 1]),
    "FC 5 write coil": bytes([5, 0, 0, 0xFF, 0]),
    "FC 23 read/write registers": bytes([0x17, 0, 0, 0, 1, 0, 0, 0, 1, 2, 0, 1]),
    "FC 11 event counter": bytes([0x0B]),
    "FC 99 unknown": bytes([0x63]),
}


def adu(tid: int, pdu: bytes, unit: int = 1) -> bytes:
    return struct.pack(">HHHB", tid, 0, len(pdu) + 1, unit) + pdu


async def exchange(port: int, frames: list[bytes], reply_size: int = 9) -> list[bytes]:
    """Send ``frames`` on one connection and read one reply of ``reply_size`` bytes to each."""
    reader, writer = await asyncio.open_connection("127.0.0.1", port)
    try:
        writer.write(b"".join(frames))
        await writer.drain()
        async with asyncio.timeout(5):
            return [await reader.readexactly(reply_size) for _ in frames]
    finally:
        writer.close()
        await writer.wait_closed()


async def read_request_block(port: int) -> bytes:
    (reply,) = await exchange(port, [adu(7, bytes([3, 0, 0, 0, 10]))], reply_size=9 + 20)
    return reply


@pytest.mark.parametrize("name", list(UNSERVED))
async def test_every_function_code_but_3_6_16_is_answered_exception_01(name):
    pdu = UNSERVED[name]
    async with ModbusLink({"role": "server", "port": 0}) as link:
        (reply,) = await exchange(link.port, [adu(0x1234, pdu)])
        # MBAP with the request's transaction id, then function | 0x80 and exception 01 (illegal function)
        assert reply == adu(0x1234, bytes([pdu[0] | 0x80, 0x01]))
        # nothing changed: the server still answers FC 3 (not in listen-only mode) with the request block
        block = await read_request_block(link.port)
        assert block[7:9] == bytes([3, 20])


async def test_a_flood_of_bad_frames_logs_one_line_per_cause_and_address_and_no_traceback():
    frames_per_connection, connections = 50, 20
    with Journal() as journal:
        async with ModbusLink({"role": "server", "port": 0}) as link:
            for i in range(connections):  # every reconnect comes from a new port; still one address
                frames = [adu(n, FC21_ODD_RECORD if n % 2 else UNSERVED["FC 17 report server id"])
                          for n in range(frames_per_connection)]
                replies = await exchange(link.port, frames)
                assert {r[7:] for r in replies} == {bytes([0x95, 1]), bytes([0x91, 1])}
            await read_request_block(link.port)
            first_lines = list(journal.lines)
        summary_lines = journal.lines[len(first_lines):]
    assert journal.tracebacks == 0
    refused = [line for line in first_lines if "refused with exception 01" in line]
    assert len(refused) == 2, first_lines  # one per cause, with the address and port of the first frame
    assert all("from 127.0.0.1:" in line for line in refused)
    half = frames_per_connection * connections // 2
    # closing the server writes the pending summaries, one per cause, naming the range of client ports
    summaries = sorted(line.split(" WARNING ")[1].split(" (ports ")[0] for line in summary_lines if "more:" in line)
    assert summaries == [f"plugins.plc.modbus.server: {half - 1} more: Modbus request with function code {fc} "
                         f"refused with exception 01 (illegal function) from 127.0.0.1" for fc in (17, 21)]


async def test_a_client_that_pipelines_requests_and_leaves_leaves_no_line():
    # each answer written to the lost connection was an asyncio warning "socket.send() raised exception."
    pdus = [bytes([3, 0, 100, 0, 15]), UNSERVED["FC 8 force listen-only"], FC21_ODD_RECORD] * 10
    with Journal() as journal:
        async with ModbusLink({"role": "server", "port": 0}) as link:
            for _ in range(20):
                reader, writer = await asyncio.open_connection("127.0.0.1", link.port)
                for _ in range(10):
                    writer.write(b"".join(adu(n, pdu) for n, pdu in enumerate(pdus)))
                    await writer.drain()
                    await reader.read(65536)  # some of the answers
                writer.close()  # with answers unread: a reset
                await writer.wait_closed()
            await read_request_block(link.port)  # still serving
    assert journal.matching("asyncio") == [], journal.lines


@settings(max_examples=3000, deadline=None)
@example(function_code=0x15, body=FC21_ODD_RECORD[1:], unit=1, length_delta=0)
@example(function_code=0x14, body=bytes([7, 6, 0, 1, 0, 0, 0, 9]), unit=1, length_delta=0)
@given(function_code=st.integers(0, 255), body=st.binary(max_size=40), unit=st.integers(0, 255),
       length_delta=st.sampled_from([0, 0, 0, -1, 1, 7]))
def test_the_served_decoder_raises_nothing_but_what_pymodbus_answers_with_exception_01(
        function_code, body, unit, length_delta):
    # Anything else raised out of the decoder reaches asyncio as a traceback per frame (FC 21 did).
    pdu = bytes([function_code]) + body
    frame = struct.pack(">HHHB", 1, 0, max(0, len(pdu) + 1 + length_delta), unit) + pdu
    try:
        FramerSocket(served_decoder()).handleFrame(frame, 0, 0)
    except ModbusIOException:
        pass
