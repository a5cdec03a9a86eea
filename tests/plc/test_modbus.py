"""Modbus TCP plugin over real loopback sockets: codec, server role rules, both roles end to end."""

from __future__ import annotations

import asyncio
import math
import struct

import pydantic
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from plc_parts import answers_the_stub, free_port, stub_detect, stub_pose
from pymodbus.client import AsyncModbusTcpClient

from appliance.domain import Pose, ResultCode
from appliance.plc.exchange import PlcExchange
from appliance.plc.handshake import HandshakeSettings
from appliance.plc.link import ControlBits, RequestBlock, ResponseBlock, StatusBits
from appliance.plc.sim import PlcSimulator, SimRequest, block_violations
from plugins.plc.modbus import ModbusLink, ModbusOptions, plc_side, register_map
from plugins.plc.modbus.codec import WORD_ORDERS, RegisterCodec, float_to_registers, registers_to_float

pytestmark = pytest.mark.timeout(30)


# ----------------------------------------------------------------------- codec
@pytest.mark.parametrize("order, regs", [
    ("ABCD", (0x3F80, 0x0000)), ("CDAB", (0x0000, 0x3F80)),
    ("BADC", (0x803F, 0x0000)), ("DCBA", (0x0000, 0x803F)),
])
def test_word_orders_put_the_bytes_where_the_spec_says(order, regs):
    assert float_to_registers(1.0, order) == regs
    assert registers_to_float(*regs, order) == 1.0
    # 1234.5678 as IEEE bytes 44 9A 52 2B
    a, b, c, d = struct.pack(">f", 1234.5678)
    expected = {"ABCD": (a << 8 | b, c << 8 | d), "CDAB": (c << 8 | d, a << 8 | b),
                "BADC": (b << 8 | a, d << 8 | c), "DCBA": (d << 8 | c, b << 8 | a)}[order]
    assert float_to_registers(1234.5678, order) == expected


@pytest.mark.parametrize("order, word_order", [("ABCD", "big"), ("CDAB", "little")])
def test_codec_agrees_with_pymodbus_conversion(order, word_order):
    for value in (1.0, -2.5, 1500.25, 3.4e38, 1e-30):
        ours = list(float_to_registers(value, order))
        theirs = AsyncModbusTcpClient.convert_to_registers(
            value, AsyncModbusTcpClient.DATATYPE.FLOAT32, word_order=word_order)
        assert ours == theirs, value


@settings(max_examples=200, deadline=None)
@given(st.floats(width=32, allow_nan=False), st.sampled_from(WORD_ORDERS))
def test_float_round_trip(value, order):
    assert registers_to_float(*float_to_registers(value, order), order) == value


def test_blocks_round_trip_and_nan():
    for order in WORD_ORDERS:
        codec = RegisterCodec(order)
        req = RequestBlock(3, 65535, 2, 1500.5, -20.25, 3.5, 77)
        assert codec.decode_request(codec.encode_request(req)) == req
        resp = ResponseBlock(status=13, response_id=9, result_code=0, heartbeat=5, depth=1.5, offset=2.5,
                             yaw=-1.0, confidence=0.5, result_seq=4, processing_ms=120, frame_age_ms=30)
        assert codec.decode_response(codec.encode_response(resp)) == resp
        empty = codec.decode_response(codec.encode_response(ResponseBlock()))
        assert math.isnan(empty.depth) and math.isnan(empty.confidence)
    assert float_to_registers(1e39, "ABCD") == float_to_registers(math.inf, "ABCD")


def test_options_defaults_are_the_spec_map_and_strict():
    o = ModbusOptions()
    assert (o.role, o.port, o.unit_id, o.request_base, o.response_base, o.word_order, o.poll_period_ms) == \
        ("client", 502, 1, 0, 100, "ABCD", 10.0)
    assert all(f.description for f in ModbusOptions.model_fields.values())
    for bad in ({"response_base": 5}, {"word_order": "ABDC"}, {"unit_id": 0}, {"colour": 1},
                {"reconnect_min_ms": 900, "reconnect_max_ms": 100}):
        with pytest.raises(pydantic.ValidationError):
            ModbusOptions(**bad)
    rows = {r.field: r for r in register_map({"word_order": "DCBA", "response_base": 200})}
    assert rows["control"].location == "0" and rows["expected_yaw"].location == "8-9"
    assert rows["status"].location == "200" and rows["frame_age_ms"].location == "214"
    assert "DCBA" in rows["depth"].encoding


# ------------------------------------------------------------------ server role
async def _raw_client(port: int) -> AsyncModbusTcpClient:
    client = AsyncModbusTcpClient("127.0.0.1", port=port, timeout=1.0, retries=0, reconnect_delay=0)
    assert await client.connect()
    return client


async def test_server_role_serves_fc3_6_16_only_its_unit_and_protects_the_response_block():
    link = ModbusLink({"role": "server", "port": 0})
    async with link:
        client = await _raw_client(link.port)
        try:
            assert not (await client.write_registers(0, [0, 5, 1], device_id=1)).isError()  # FC16
            assert not (await client.write_register(3, 9, device_id=1)).isError()  # FC6
            rr = await client.read_holding_registers(0, count=10, device_id=1)  # FC3
            assert rr.registers[:4] == [0, 5, 1, 9]
            block = await link.next_request(0.5)
            while block.plc_heartbeat != 9:
                block = await link.next_request(0.5)
            assert (block.request_id, block.carrier_type) == (5, 1)
            # The response block: readable in one FC3, NaN before any result, not writable.
            resp = await client.read_holding_registers(100, count=15, device_id=1)
            decoded = link.codec.decode_response(resp.registers)
            assert math.isnan(decoded.depth) and decoded.response_id == 0
            assert (await client.write_register(100, 4, device_id=1)).exception_code == 2
            assert (await client.write_registers(104, [1, 2], device_id=1)).exception_code == 2
            # Other function codes, other unit ids, other addresses.
            assert (await client.read_input_registers(0, count=2, device_id=1)).exception_code == 1  # FC4
            assert (await client.read_coils(0, count=1, device_id=1)).exception_code == 1  # FC1
            assert (await client.readwrite_registers(read_address=0, read_count=1, write_address=0,
                                                     values=[1], device_id=1)).exception_code == 1  # FC23
            assert (await client.read_holding_registers(0, count=10, device_id=2)).exception_code == 0x0B
            assert (await client.write_register(0, 1, device_id=7)).exception_code == 0x0B
            assert (await client.read_holding_registers(50, count=2, device_id=1)).exception_code == 2
            assert (await client.read_holding_registers(0, count=101, device_id=1)).exception_code == 2
            # The refused write changed nothing.
            assert (await client.read_holding_registers(100, count=1, device_id=1)).registers == [0]
        finally:
            client.close()


async def test_server_role_keeps_serving_after_malformed_frames():
    link = ModbusLink({"role": "server", "port": 0})
    async with link:
        for garbage in (b"\x00\x01\x00\x00\x00\x06\x01\x03\x00",  # short PDU
                        b"\xff" * 40,
                        b"\x00\x01\x00\x00\x00\x09\x01\x10\x00\x00\x00\x02\x07\x00\x01\x00\x02",  # bad byte count
                        b"\x00\x02\x00\x00\x00\x02\x01\x63"):  # unknown function 0x63
            reader, writer = await asyncio.open_connection("127.0.0.1", link.port)
            writer.write(garbage)
            await writer.drain()
            try:
                async with asyncio.timeout(0.3):
                    await reader.read(100)
            except TimeoutError:
                pass
            writer.close()
            await writer.wait_closed()
        client = await _raw_client(link.port)
        try:
            rr = await client.read_holding_registers(100, count=15, device_id=1)
            assert not rr.isError() and len(rr.registers) == 15
        finally:
            client.close()


# ----------------------------------------------------------------- both roles
async def _start(role: str, **opts):
    """Appliance link + exchange with the stub, and the PLC side, on a free loopback port."""
    options = {"role": role, "host": "127.0.0.1", "port": free_port(), "reconnect_min_ms": 20,
               "reconnect_max_ms": 100, **opts}
    link = ModbusLink(options)
    side = plc_side(role, options)
    if role == "client":
        await side.open()
        await link.open()
    else:
        await link.open()
        await side.open()
    return link, side


@pytest.mark.parametrize("order", WORD_ORDERS)
@pytest.mark.parametrize("role", ["client", "server"])
async def test_handshake_over_modbus_both_roles_every_word_order(role, order):
    link, side = await _start(role, word_order=order, poll_period_ms=5)
    exchange = PlcExchange(link, stub_detect)
    task = asyncio.create_task(exchange.run())
    try:
        sim = PlcSimulator(side, timeout_s=2.0, check=answers_the_stub)
        assert await sim.wait_alive(3.0) is not None
        poses = [Pose(1500.0, 0.0, 0.0), Pose(812.75, -250.5, 12.25), Pose(3999.0, 999.0, -29.5)]
        for p in poses:
            await sim.request(SimRequest(1, p))
        await sim.request(SimRequest(1, Pose(math.nan, 0, 0), expect_code=ResultCode.BAD_REQUEST))
        await sim.request(SimRequest(1, Pose(1500.0, 0.0, 0.0), continuous_s=0.3))
        report = sim.report
        assert report.ok, report.violations
        assert [r.response.result_code for r in report.results] == [0, 0, 0, 7, 0]
        assert report.results[-1].updates >= 3  # continuous: several results
        final = await side.read_response()
        assert final.status & StatusBits.READY and not final.status & StatusBits.DONE
    finally:
        exchange.stop()
        await task
        await side.close()
        await link.close()
    # The appliance left READY clear when it stopped.
    if role == "client":
        assert not (await _read_plc_server(side)).status & StatusBits.READY


async def _read_plc_server(side) -> ResponseBlock:
    await side.open()
    try:
        return await side.read_response()
    finally:
        await side.close()


@pytest.mark.parametrize("role", ["client", "server"])
async def test_a_modbus_read_never_sees_done_or_result_seq_before_its_values(role):
    """Continuous results as fast as they come; every FC3 read of the block must be one result."""
    counter = 0

    async def counting_detect(request, arrived_s):
        nonlocal counter
        counter += 1
        await asyncio.sleep(0)
        from appliance.domain import DetectionResult
        return DetectionResult(ResultCode.OK, Pose(1000.0 + counter, -float(counter), 0.0), 0.5)

    link, side = await _start(role, poll_period_ms=1)
    exchange = PlcExchange(link, counting_detect, settings=HandshakeSettings(continuous_min_period_ms=0))
    task = asyncio.create_task(exchange.run())
    try:
        assert await PlcSimulator(side).wait_alive(3.0) is not None
        await side.write_request(RequestBlock(ControlBits.REQUEST | ControlBits.CONTINUOUS, 1, 1, 1500.0, 0, 0, 1))
        seen = set()
        hb = 1
        for i in range(300):
            b = await side.read_response()
            assert not block_violations(b)
            if b.status & StatusBits.VALID:
                # result n carries depth 1000 + n and offset -n: one result, never a mix
                assert b.depth - 1000.0 == -b.offset, b
                seen.add(b.result_seq)
            if i % 20 == 0:
                hb += 1
                await side.write_request(RequestBlock(ControlBits.REQUEST | ControlBits.CONTINUOUS, 1, 1,
                                                      1500.0, 0, 0, hb))
            await asyncio.sleep(0.001)
        assert len(seen) > 20
    finally:
        exchange.stop()
        await task
        await side.close()
        await link.close()


async def test_client_role_reconnects_and_answers_a_request_made_before_the_outage_once():
    slow_release = asyncio.Event()

    async def slow_detect(request, arrived_s):
        await slow_release.wait()
        return await stub_detect(request, arrived_s)

    link, side = await _start("client", poll_period_ms=5)
    # The detection is held over the outage on purpose; noticing the outage can take seconds on a loaded
    # machine, so the request timeout must not be what ends the held detection.
    exchange = PlcExchange(link, slow_detect, settings=HandshakeSettings(request_timeout_ms=10_000))
    task = asyncio.create_task(exchange.run())
    try:
        sim = PlcSimulator(side)
        assert await sim.wait_alive(3.0) is not None
        await side.write_request(RequestBlock(ControlBits.REQUEST, 42, 1, 1500.0, 0.0, 0.0, 1))
        async with asyncio.timeout(3):
            while not (await side.next_response(0.5)).status & StatusBits.BUSY:
                pass
        seq0 = (await side.read_response()).result_seq
        await side.close()  # the network goes away; the PLC keeps its registers
        async with asyncio.timeout(3):
            while link.connected:
                await asyncio.sleep(0.01)
        slow_release.set()  # the result comes while the PLC is unreachable
        await asyncio.sleep(0.05)
        await side.open()
        b = await side.read_response()
        async with asyncio.timeout(5):
            while not (b.status & StatusBits.DONE and b.response_id == 42):
                b = await side.next_response(0.5)
        assert b.result_code == ResultCode.OK and b.result_seq == seq0 + 1
        assert b.depth == pytest.approx(stub_pose(Pose(1500.0, 0, 0)).depth_mm)
        assert link.reconnects >= 1 and exchange.stats.link_losses >= 1
        # And it keeps serving normally afterwards.
        await side.write_request(RequestBlock(0, 42, 1, 1500.0, 0.0, 0.0, 2))
        result = await sim.request(SimRequest(1, Pose(2000.0, 10.0, 1.0)))
        assert result.answered and not result.violations
        assert (await side.read_response()).result_seq == seq0 + 2  # answered once each
    finally:
        exchange.stop()
        await task
        await side.close()
        await link.close()


async def test_client_role_outage_longer_than_the_timeout_is_answered_timeout():
    release = asyncio.Event()

    async def slow_detect(request, arrived_s):
        await release.wait()
        return await stub_detect(request, arrived_s)

    link, side = await _start("client", poll_period_ms=5)
    exchange = PlcExchange(link, slow_detect)
    task = asyncio.create_task(exchange.run())
    try:
        await PlcSimulator(side).wait_alive(3.0)
        await side.write_request(RequestBlock(ControlBits.REQUEST, 7, 1, 1500.0, 0.0, 0.0, 1))
        async with asyncio.timeout(3):
            while not (await side.next_response(0.5)).status & StatusBits.BUSY:
                pass
        await side.close()
        release.set()
        await asyncio.sleep(0.6)  # past the 500 ms request timeout while unreachable
        await side.open()
        b = await side.read_response()
        async with asyncio.timeout(5):
            while not b.status & StatusBits.DONE:
                b = await side.next_response(0.5)
        assert (b.response_id, b.result_code) == (7, ResultCode.TIMEOUT)
        assert not b.status & StatusBits.VALID and math.isnan(b.depth)
    finally:
        exchange.stop()
        await task
        await side.close()
        await link.close()


async def test_client_role_link_reports_unreachable_plc_and_write_fails_cleanly():
    from appliance.errors import OperationError

    link = ModbusLink({"role": "client", "port": free_port(), "reconnect_min_ms": 20, "reconnect_max_ms": 40,
                       "io_timeout_ms": 100})
    async with link:
        assert await link.next_request(0.2) is None
        assert not link.connected
        with pytest.raises(OperationError, match="not connected"):
            await link.write_response(ResponseBlock())
    await link.close()  # safe twice


async def test_client_role_plc_refusing_the_write_is_an_operation_error():
    """A PLC whose map does not have the response block answers with an exception: named, not hidden."""
    from appliance.errors import OperationError

    port = free_port()
    side = plc_side("client", {"port": port})
    await side.open()
    link = ModbusLink({"role": "client", "port": port, "response_base": 300})
    try:
        await link.open()
        async with asyncio.timeout(3):
            while not link.connected:
                await link.next_request(0.1)
        with pytest.raises(OperationError, match="refused"):
            await link.write_response(ResponseBlock())
    finally:
        await link.close()
        await side.close()


async def test_server_role_a_plc_that_reconnects_reads_the_answer_it_missed():
    release = asyncio.Event()

    async def gated(request, arrived_s):
        await release.wait()
        return await stub_detect(request, arrived_s)

    link, side = await _start("server", poll_period_ms=5)
    exchange = PlcExchange(link, gated)
    task = asyncio.create_task(exchange.run())
    try:
        assert await PlcSimulator(side).wait_alive(3.0) is not None
        await side.write_request(RequestBlock(ControlBits.REQUEST, 11, 1, 1500.0, 0.0, 0.0, 1))
        async with asyncio.timeout(3):
            while not (await side.next_response(0.5)).status & StatusBits.BUSY:
                pass
        await side.close()  # the PLC's connection drops; the appliance keeps serving
        release.set()
        await asyncio.sleep(0.05)
        await side.open()
        b = await side.read_response()
        assert (b.response_id, b.result_code, b.result_seq) == (11, ResultCode.OK, 1)
        assert b.status & StatusBits.DONE and b.status & StatusBits.VALID
        await side.write_request(RequestBlock(0, 11, 1, 1500.0, 0.0, 0.0, 2))
        result = await PlcSimulator(side, first_request_id=12).request(SimRequest(1, Pose(1800.0, 0, 0)))
        assert result.answered and not result.violations and result.response.result_seq == 2
    finally:
        exchange.stop()
        await task
        await side.close()
        await link.close()


async def test_server_role_port_in_use_is_a_clear_initialisation_error():
    from appliance.errors import InitialisationError

    first = ModbusLink({"role": "server", "port": 0})
    async with first:
        second = ModbusLink({"role": "server", "port": first.port})
        with pytest.raises(InitialisationError, match=f"127.0.0.1:{first.port}"):
            await second.open()
        await second.close()


async def test_client_role_close_never_hangs_on_a_read_in_flight():
    # pymodbus swallows the cancellation of a read in flight; close() must still end the supervisor.
    side = plc_side("client", {"role": "client", "host": "127.0.0.1", "port": free_port()})
    await side.open()
    try:
        for _ in range(40):
            link = ModbusLink({"role": "client", "host": "127.0.0.1", "port": side.options.port,
                               "poll_period_ms": 1, "reconnect_min_ms": 20, "reconnect_max_ms": 100})
            await link.open()
            assert await link.next_request(2.0) is not None
            await asyncio.sleep(0.003)
            async with asyncio.timeout(2.0):
                await link.close()
    finally:
        await side.close()


class _MisbehavingPlc:
    """A Modbus server written out by hand (pymodbus would not send a wrong reply): FC3 reads of the
    request block get zeros, but the first ``bad_replies`` replies in the way ``reply`` says."""

    def __init__(self, reply: str, bad_replies: int = 1) -> None:
        self.reply, self.bad_left, self.reads = reply, bad_replies, 0

    async def serve(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        try:
            while True:
                tid, _, length, unit = struct.unpack(">HHHB", await reader.readexactly(7))
                pdu = await reader.readexactly(length - 1)
                if pdu[0] == 3:
                    self.reads += 1
                    count = struct.unpack(">HH", pdu[1:5])[1]
                    function = 3
                    if self.bad_left > 0:
                        self.bad_left -= 1
                        if self.reply == "silent":
                            continue
                        count, function = {"short": (count - 5, 3), "long": (count + 2, 3),
                                           "other function": (count, 4)}[self.reply]
                    body = bytes([function, 2 * count]) + b"\x00\x00" * count
                else:  # FC16 response write: acknowledge address and count
                    body = pdu[:5]
                writer.write(struct.pack(">HHHB", tid, 0, len(body) + 1, unit) + body)
                await writer.drain()
        except (asyncio.IncompleteReadError, ConnectionError):
            writer.close()


@pytest.mark.parametrize("reply, why", [("short", "answered reading the request block"),
                                        ("long", "answered reading the request block"),
                                        # pymodbus 3.16.3 (the locked version) drops a reply with another
                                        # function code, so the read times out instead of naming it
                                        ("other function", "no reply within 200 ms (io_timeout_ms)"),
                                        ("silent", "no reply within 200 ms (io_timeout_ms)")])
async def test_client_role_a_malformed_plc_reply_is_a_fault_the_link_recovers_from(reply, why, caplog):
    # such a reply used to end the supervisor: no polls, no reconnect, READY left set in the PLC
    plc = _MisbehavingPlc(reply)
    server = await asyncio.start_server(plc.serve, "127.0.0.1", 0)
    port = server.sockets[0].getsockname()[1]
    link = ModbusLink({"role": "client", "port": port, "reconnect_min_ms": 20, "reconnect_max_ms": 40,
                       "io_timeout_ms": 200})
    try:
        async with link:
            async with asyncio.timeout(5):
                while not (link.connected and link.reconnects >= 1):
                    await link.next_request(0.05)
            reads = plc.reads
            await link.next_request(0.3)
            assert plc.reads > reads  # still polling
            await link.write_response(ResponseBlock())
    finally:
        server.close()
        await server.wait_closed()
    warned = [r.getMessage() for r in caplog.records if "unreachable" in r.getMessage()]
    assert warned and why in warned[0]
