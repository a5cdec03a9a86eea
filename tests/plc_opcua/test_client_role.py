"""Client role: a real asyncua server plays the PLC hosting the variables; the appliance subscribes."""

from __future__ import annotations

import logging
import math

import pytest
from asyncua import ua
from asyncua.common.callback import CallbackType
from opcua_parts import eventually, free_port

from appliance.errors import OperationError
from appliance.plc.link import RequestBlock, ResponseBlock, StatusBits
from plugins.plc.opcua import OpcUaLink, OpcUaServerSide, Options

pytestmark = pytest.mark.timeout(60)

FAST = dict(io_timeout_ms=1000, watchdog_interval_ms=200, reconnect_initial_ms=50, reconnect_max_ms=400)


def client_options(port: int, **extra) -> Options:
    return Options(role="client", endpoint=f"opc.tcp://127.0.0.1:{port}", **{**FAST, **extra})


@pytest.fixture(scope="module")
def plc(peer):
    """The PLC's server with the default layout, plus a few nodes of other types for one test."""
    side = OpcUaServerSide(client_options(free_port()))

    async def start() -> OpcUaServerSide:
        await side.open()
        ns = await side.server.get_namespace_index("urn:carrier-appliance")
        folder = await side.server.nodes.objects.add_folder(ua.NodeId("Other", ns), "Other")
        for name, value, vtype in (("depth_double", 0.0, ua.VariantType.Double),
                                   ("response_id_int16", 0, ua.VariantType.Int16),
                                   ("carrier_type_text", "", ua.VariantType.String)):
            var = await folder.add_variable(ua.NodeId(f"Other.{name}", ns), name, ua.Variant(value, vtype))
            await var.set_writable()
        return side

    peer.run(start())
    writes: list[list[str]] = []
    names = {nodeid: name for name, nodeid in side._nodes.items()}

    async def record(event, _dispatcher) -> None:
        writes.append([names.get(item.NodeId, str(item.NodeId)) for item in event.request_params.NodesToWrite])

    side.server.subscribe_server_callback(CallbackType.PostWrite, record)
    side.writes = writes
    yield side
    peer.run(side.close())


async def test_requests_by_subscription_and_value_only_responses_values_first(peer, plc):
    async with OpcUaLink(client_options(plc.port)) as link:
        assert link.connected
        await link.next_request(0.0)
        block = RequestBlock(control=1, request_id=12, carrier_type=2, expected_depth=1800.0,
                             expected_offset=15.5, expected_yaw=-3.25, plc_heartbeat=4)
        await peer.call(plc.write_request(block))
        got = await link.next_request(2.0)
        while got != block:  # the PLC writes field by field, control last: partial blocks come first
            assert got.control == 0
            got = await link.next_request(2.0)
        plc.writes.clear()
        response = ResponseBlock(status=StatusBits.READY | StatusBits.DONE | StatusBits.VALID, response_id=12,
                                 depth=1799.0, offset=15.0, yaw=-3.0, confidence=0.9, result_seq=1,
                                 processing_ms=55, frame_age_ms=4, heartbeat=3)
        await link.write_response(response)
        seen = await peer.call(plc.read_response())
        assert (seen.status, seen.response_id, seen.depth, seen.result_seq) == (response.status, 12, 1799.0, 1)
        # one Write call, result_seq and then status after the values they announce
        assert len(plc.writes) == 1 and plc.writes[0][-2:] == ["result_seq", "status"]
        assert "depth" in plc.writes[0]
        dv = plc.server.read_attribute_value(plc.node_id("depth"))
        assert dv.SourceTimestamp is None  # value only: no source timestamp, no status written
        # only what changed is written again (here: the heartbeat)
        plc.writes.clear()
        await link.write_response(ResponseBlock(**{**{n: getattr(response, n) for n in response.__dataclass_fields__},
                                                   "heartbeat": 4}))
        assert plc.writes == [["heartbeat"]]


async def test_split_writes_announce_after_the_values_and_release_before_them(peer, plc):
    async with OpcUaLink(client_options(plc.port, split_response_write=True)) as link:
        done = ResponseBlock(status=StatusBits.READY | StatusBits.DONE | StatusBits.VALID, response_id=30,
                             depth=1.0, offset=2.0, yaw=3.0, confidence=0.5, result_seq=5)
        await link.write_response(ResponseBlock(status=StatusBits.READY | StatusBits.BUSY, response_id=29,
                                                result_seq=4))
        plc.writes.clear()
        await link.write_response(done)
        assert plc.writes == [["response_id", "depth", "offset", "yaw", "confidence"], ["result_seq", "status"]]
        plc.writes.clear()
        await link.write_response(ResponseBlock(status=StatusBits.READY | StatusBits.BUSY, response_id=30,
                                                result_seq=5))  # the next request starts: VALID goes first
        assert plc.writes == [["status"], ["depth", "offset", "yaw", "confidence"]]


async def test_each_node_is_written_in_its_own_data_type_and_ns_index_form_works(peer, plc):
    ns = await peer.call(plc.server.get_namespace_index("urn:carrier-appliance"))
    options = client_options(plc.port, node_ids={"depth": f"ns={ns};s=Other.depth_double",
                                                 "response_id": f"ns={ns};s=Other.response_id_int16"})
    async with OpcUaLink(options) as link:
        assert link.connected
        await link.write_response(ResponseBlock(status=StatusBits.DONE, response_id=40000, depth=1234.5))
        dv = plc.server.read_attribute_value(ua.NodeId("Other.depth_double", ns))
        assert dv.Value.VariantType is ua.VariantType.Double and dv.Value.Value == 1234.5
        dv = plc.server.read_attribute_value(ua.NodeId("Other.response_id_int16", ns))
        assert dv.Value.VariantType is ua.VariantType.Int16 and dv.Value.Value == 40000 - 65536  # same 16 bits


async def test_a_node_of_unusable_type_keeps_the_link_down_and_says_why(peer, plc, caplog):
    ns = await peer.call(plc.server.get_namespace_index("urn:carrier-appliance"))
    options = client_options(plc.port, node_ids={"carrier_type": f"nsu=urn:carrier-appliance;s=Other.carrier_type_text"})
    caplog.set_level(logging.WARNING, logger="plugins.plc.opcua.client_role")
    async with OpcUaLink(options) as link:
        assert not link.connected
        assert await link.next_request(0.05) is None
        with pytest.raises(OperationError, match="not reachable"):
            await link.write_response(ResponseBlock())
        await eventually(lambda: len(caplog.records) >= 1)
    text = caplog.records[0].getMessage()
    assert "carrier_type" in text and "String" in text and "UInt16" in text
    assert ns >= 2


async def test_unusable_request_values_flag_the_request(peer, plc):
    async with OpcUaLink(client_options(plc.port)) as link:
        await link.next_request(0.0)
        await peer.call(plc.write_request(RequestBlock(control=0, request_id=20, expected_depth=900.0)))
        await eventually(lambda: link._impl._current.request_id == 20)

        async def spoil() -> None:  # the PLC reports a bad quality for expected_offset
            await plc.server.write_attribute_value(plc.node_id("expected_offset"), ua.DataValue(
                ua.Variant(1.0, ua.VariantType.Float), StatusCode=ua.StatusCode(ua.StatusCodes.BadSensorFailure)))

        await peer.call(spoil())
        flagged = await link.next_request(2.0)
        while not math.isnan(flagged.expected_depth):
            flagged = await link.next_request(2.0)
        assert flagged.request_id == 20 and math.isnan(flagged.expected_offset)
        await peer.call(plc.write_request(RequestBlock(control=1, request_id=21, expected_depth=950.0)))
        good = await link.next_request(2.0)
        while good.control != 1:
            good = await link.next_request(2.0)
        assert good.request_id == 21 and good.expected_depth == 950.0 and good.expected_offset == 0.0


async def test_reconnect_after_the_plc_restarts_loses_no_request_and_answers_none_twice(peer):
    plc = OpcUaServerSide(client_options(free_port()))
    await peer.call(plc.open())
    try:
        async with OpcUaLink(client_options(plc.port)) as link:
            assert link.connected
            first = RequestBlock(control=1, request_id=7, carrier_type=1, expected_depth=1000.0)
            await peer.call(plc.write_request(first))
            got = await link.next_request(2.0)
            while got != first:
                got = await link.next_request(2.0)
            answer = ResponseBlock(status=StatusBits.READY | StatusBits.DONE, response_id=7, result_seq=1)
            await link.write_response(answer)
            assert (await peer.call(plc.read_response())).response_id == 7

            await peer.call(plc.close())  # the PLC reboots ...
            await eventually(lambda: not link.connected, 5.0)
            assert await link.next_request(0.05) is None
            with pytest.raises(OperationError):
                await link.write_response(answer)
            plc.extra_namespaces = 2  # ... and comes back with its namespaces renumbered
            await peer.call(plc.open())
            second = RequestBlock(control=1, request_id=8, carrier_type=1, expected_depth=1100.0)
            await peer.call(plc.write_request(second))  # written before the appliance is back
            assert await link.wait_connected(10.0)
            # the last response is written again (the reboot lost it) ...
            restored = await peer.call(plc.read_response())
            assert (restored.status, restored.response_id, restored.result_seq) == (answer.status, 7, 1)
            # ... and the request made meanwhile arrives, exactly once
            seen = [await link.next_request(2.0)]
            while len(seen) < 20:
                block = await link.next_request(0.3)
                if block is seen[-1]:  # the timeout gave the current block again: nothing new came
                    break
                seen.append(block)
            assert seen.count(second) == 1 and all(b.request_id != 7 for b in seen)
            assert link._impl.connects == 2
    finally:
        await peer.call(plc.close())


async def test_each_new_reason_the_plc_is_unusable_is_a_warning(peer, caplog):
    # The appliance often starts first: "connection refused" is the first reason, and the one that
    # keeps the link down (a node of the wrong type) came after it only at INFO.
    port = free_port()
    options = client_options(port, node_ids={"carrier_type": "nsu=urn:carrier-appliance;s=Other.carrier_type_text"})
    side = OpcUaServerSide(client_options(port))

    async def start_plc_with_a_text_node() -> None:
        await side.open()
        ns = await side.server.get_namespace_index("urn:carrier-appliance")
        var = await side.server.nodes.objects.add_variable(ua.NodeId("Other.carrier_type_text", ns),
                                                           "carrier_type_text", ua.Variant("", ua.VariantType.String))
        await var.set_writable()

    caplog.set_level(logging.WARNING, logger="plugins.plc.opcua.client_role")

    def warned() -> list[str]:
        return [r.getMessage() for r in caplog.records if "usable" in r.getMessage()]

    try:
        async with OpcUaLink(options):
            await eventually(lambda: warned())
            await peer.call(start_plc_with_a_text_node())
            await eventually(lambda: any("String" in text for text in warned()))
    finally:
        await peer.call(side.close())
    texts = warned()
    assert "String" not in texts[0] and any("carrier_type" in t and "String" in t for t in texts[1:])
    assert len(texts) == len(set(t.split(": ", 1)[1] for t in texts))  # each reason once


def test_a_negative_value_wraps_to_uint16_only_on_an_int16_node():
    from plugins.plc.opcua.address import from_value

    assert from_value("control", -1, ua.VariantType.Int16) == 0xFFFF  # a Siemens INT holding the bits
    assert from_value("control", -1) == 0xFFFF  # node type unknown: as before
    with pytest.raises(ValueError, match="outside 0..65535"):
        from_value("control", -1, ua.VariantType.Int32)  # was REQUEST and CONTINUOUS set
