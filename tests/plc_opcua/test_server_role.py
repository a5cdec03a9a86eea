"""Server role: the appliance hosts the address space; a real asyncua client plays the PLC."""

from __future__ import annotations

import asyncio
import math

import pytest
from asyncua import Client, ua

from appliance.domain import DetectionRequest, DetectionResult, Pose, ResultCode
from appliance.errors import OperationError
from appliance.plc.link import RequestBlock, ResponseBlock, StatusBits
from plugins.plc.opcua import OpcUaClientSide, OpcUaLink, Options, plc_side
from opcua_parts import drain, free_port

pytestmark = pytest.mark.timeout(60)
NS = "urn:carrier-appliance"


@pytest.fixture(scope="module")
def appliance(peer):
    options = Options(endpoint=f"opc.tcp://127.0.0.1:{free_port()}/carrier-appliance")

    async def start() -> OpcUaLink:
        link = OpcUaLink(options)
        await link.open()
        return link

    link = peer.run(start())
    yield link
    peer.run(link.close())


def same(a: ResponseBlock, b: ResponseBlock) -> bool:
    return all(getattr(a, n) == getattr(b, n) or (math.isnan(getattr(a, n)) and math.isnan(getattr(b, n)))
               for n in a.__dataclass_fields__)


async def test_one_write_call_gives_one_consistent_request_and_the_response_round_trips(peer, appliance):
    async with plc_side("server", appliance.options) as plc:
        await drain(peer, appliance)
        block = RequestBlock(control=1, request_id=41, carrier_type=3, expected_depth=1500.5,
                             expected_offset=-20.25, expected_yaw=4.5, plc_heartbeat=7)
        await plc.write_request(block)
        assert await peer.call(appliance.next_request(2.0)) == block  # whole block, not a partial one
        response = ResponseBlock(status=StatusBits.READY | StatusBits.DONE | StatusBits.VALID, response_id=41,
                                 result_code=0, heartbeat=12, depth=1498.25, offset=-19.5, yaw=4.25,
                                 confidence=0.875, result_seq=3, processing_ms=123, frame_age_ms=9)
        await peer.call(appliance.write_response(response))
        assert same(await plc.read_response(), response)
        # nothing changed -> after the timeout the current block, no new snapshot
        assert await peer.call(appliance.next_request(0.05)) == block


async def test_address_space_follows_the_spec(appliance):
    async with Client(appliance.options.effective_endpoint, timeout=5) as client:
        ns = await client.get_namespace_index(NS)
        root = await client.nodes.objects.get_child(f"{ns}:CarrierDetection")
        control = await root.get_child([f"{ns}:Request", f"{ns}:control"])
        depth = await root.get_child([f"{ns}:Response", f"{ns}:depth"])
        assert (await control.read_data_type_as_variant_type()) is ua.VariantType.UInt16
        assert (await depth.read_data_type_as_variant_type()) is ua.VariantType.Float
        assert control.nodeid == ua.NodeId("CarrierDetection.Request.control", ns)
        # Request writable by clients, Response read-only for them
        await control.write_value(ua.DataValue(ua.Variant(0, ua.VariantType.UInt16)))
        with pytest.raises(ua.UaStatusCodeError) as refused:
            await depth.write_value(ua.DataValue(ua.Variant(1.0, ua.VariantType.Float)))
        assert refused.value.code in (ua.StatusCodes.BadUserAccessDenied, ua.StatusCodes.BadNotWritable)
        method = await root.get_child(f"{ns}:Detect")
        inputs = await (await method.get_child("0:InputArguments")).read_value()
        outputs = await (await method.get_child("0:OutputArguments")).read_value()
        assert [a.Name for a in inputs] == ["carrier_type", "expected_depth", "expected_offset", "expected_yaw"]
        assert [a.Name for a in outputs] == ["result_code", "valid", "depth", "offset", "yaw", "confidence"]


async def test_malformed_writes_are_refused_or_flagged_and_serving_goes_on(peer, appliance):
    async with plc_side("server", appliance.options) as plc:
        assert isinstance(plc, OpcUaClientSide)
        await plc.write_request(RequestBlock(control=0, request_id=1, expected_depth=1000.0))
        await drain(peer, appliance)
        # a Double into a Float variable: the server refuses it with BadTypeMismatch
        with pytest.raises(OperationError, match="BadTypeMismatch"):
            await plc.write_raw(["expected_depth"], [ua.DataValue(ua.Variant(1.0, ua.VariantType.Double))])
        # a value with a bad status makes the variable unusable: the pose reads NaN -> BAD_REQUEST
        await plc.write_raw(["expected_yaw"], [ua.DataValue(ua.Variant(2.0, ua.VariantType.Float),
                                                            StatusCode=ua.StatusCode(ua.StatusCodes.BadInternalError))])
        flagged = await peer.call(appliance.next_request(2.0))
        assert math.isnan(flagged.expected_depth) and math.isnan(flagged.expected_yaw)
        # NaN written by the PLC arrives as NaN (the handshake answers BAD_REQUEST)
        await plc.write_request(RequestBlock(control=1, request_id=2, expected_depth=math.nan))
        nan_block = await peer.call(appliance.next_request(2.0))
        assert nan_block.request_id == 2 and math.isnan(nan_block.expected_depth)
        assert nan_block.expected_yaw == 0.0  # expected_yaw is usable again
        # and a good request afterwards is served normally
        good = RequestBlock(control=1, request_id=3, carrier_type=1, expected_depth=1200.0)
        await plc.write_request(good)
        assert await peer.call(appliance.next_request(2.0)) == good
        await peer.call(appliance.write_response(ResponseBlock(status=StatusBits.DONE, response_id=3)))
        assert (await plc.read_response()).response_id == 3


async def test_detect_method_is_served_in_turn_and_leaves_the_response_alone(peer, appliance):
    seen: list[DetectionRequest] = []
    active = 0
    most = 0

    async def handler(request: DetectionRequest) -> DetectionResult:
        nonlocal active, most
        active += 1
        most = max(most, active)
        seen.append(request)
        await asyncio.sleep(0.02)
        active -= 1
        if request.carrier_type == 9:
            raise RuntimeError("pipeline broke")
        return DetectionResult(ResultCode.OK, Pose(request.expected.depth_mm + 1, 2.0, 3.0), confidence=0.75)

    appliance.set_detect_handler(handler)
    try:
        async with plc_side("server", appliance.options) as a, plc_side("server", appliance.options) as b:
            before = await a.read_response()
            results = await asyncio.gather(a.call_detect(1, 1000.0, 0.0, 0.0), b.call_detect(2, 2000.0, 0.0, 0.0),
                                           a.call_detect(9, 3000.0, 0.0, 0.0))
            assert results[0] == (0, True, 1001.0, 2.0, 3.0, 0.75)
            assert results[1] == (0, True, 2001.0, 2.0, 3.0, 0.75)
            code, valid, *values = results[2]
            assert (code, valid) == (int(ResultCode.INTERNAL_ERROR), False) and all(math.isnan(v) for v in values)
            assert most == 1 and len(seen) == 3  # one at a time
            assert same(await a.read_response(), before)  # Detect leaves the variable handshake untouched
            # wrong argument types are refused before the pipeline runs
            client = a._client
            ns = await client.get_namespace_index(NS)
            obj = client.get_node(ua.NodeId("CarrierDetection", ns))
            f = ua.VariantType.Float
            good = [ua.Variant(1, ua.VariantType.UInt16), ua.Variant(1000.0, f), ua.Variant(0.0, f),
                    ua.Variant(0.0, f)]
            for i, wrong in ((0, ua.Variant(1.5, ua.VariantType.Double)),
                             (0, ua.Variant(1, ua.VariantType.Int32)),  # converted before: a -1 became 65535
                             (0, ua.Variant(-1, ua.VariantType.Int16)),
                             (1, ua.Variant(1000.0, ua.VariantType.Double)),  # converted before
                             (2, ua.Variant([0.0], f))):  # an array
                args = list(good)
                args[i] = wrong
                with pytest.raises(ua.UaStatusCodeError) as refused:
                    await obj.call_method(ua.NodeId("CarrierDetection.Detect", ns), *args)
                assert refused.value.code == ua.StatusCodes.BadInvalidArgument, wrong
            assert len(seen) == 3
    finally:
        appliance.set_detect_handler(None)


async def test_detect_without_a_handler_says_unavailable(appliance):
    async with plc_side("server", appliance.options) as plc:
        with pytest.raises(OperationError, match="BadResourceUnavailable"):
            await plc.call_detect(1, 1000.0, 0.0, 0.0)
