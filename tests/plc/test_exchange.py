"""The exchange loop: timeouts, failing detections, readiness, continuous mode, shutdown, Detect calls.

Runs over the real Modbus server role on loopback with the PLC end as a real
Modbus client, so what is checked is what the PLC would see.
"""

from __future__ import annotations

import asyncio
import math

import pytest
from plc_parts import stub_detect, stub_pose

from appliance.domain import DetectionRequest, Pose, ResultCode
from appliance.plc.exchange import PlcExchange
from appliance.plc.handshake import HandshakeSettings
from appliance.plc.link import ControlBits, RequestBlock, ResponseBlock, StatusBits
from appliance.plc.sim import PlcSimulator, SimRequest, measure_heartbeat
from plugins.plc.modbus import ModbusLink, plc_side

pytestmark = pytest.mark.timeout(30)


class Running:
    """An appliance (server role) with ``detect`` and a PLC client, for one test."""

    def __init__(self, detect, **kwargs) -> None:
        self.detect = detect
        self.kwargs = kwargs

    async def __aenter__(self):
        self.link = ModbusLink({"role": "server", "port": 0})
        await self.link.open()
        self.side = plc_side("server", {"port": self.link.port, "poll_period_ms": 2})
        await self.side.open()
        self.exchange = PlcExchange(self.link, self.detect, **self.kwargs)
        self.task = asyncio.create_task(self.exchange.run())
        self.sim = PlcSimulator(self.side, timeout_s=2.0)
        assert await self.sim.wait_alive(3.0) is not None
        return self

    async def __aexit__(self, *exc):
        self.exchange.stop()
        await self.task
        await self.side.close()
        await self.link.close()

    async def wait_for(self, cond, timeout_s: float = 3.0) -> ResponseBlock:
        async with asyncio.timeout(timeout_s):
            while True:
                b = await self.side.next_response(0.1)
                if cond(b):
                    return b


async def test_a_hanging_detection_is_answered_timeout_and_cancelled():
    cancelled = asyncio.Event()

    async def hang(request, arrived_s):
        try:
            await asyncio.sleep(60)
        finally:
            cancelled.set()

    async with Running(hang) as app:
        r = await app.sim.request(SimRequest(1, Pose(1500.0, 0, 0), expect_code=ResultCode.TIMEOUT))
        assert not r.violations, r.violations
        assert 450 <= r.latency_ms <= 1500
        async with asyncio.timeout(1):
            await cancelled.wait()


async def test_a_failing_detection_is_an_internal_error_and_the_service_keeps_serving():
    calls = 0

    async def flaky(request, arrived_s):
        nonlocal calls
        calls += 1
        if calls == 1:
            raise RuntimeError("model exploded")
        return await stub_detect(request, arrived_s)

    async with Running(flaky) as app:
        first = await app.sim.request(SimRequest(1, Pose(1500.0, 0, 0), expect_code=ResultCode.INTERNAL_ERROR))
        second = await app.sim.request(SimRequest(1, Pose(1600.0, 0, 0), expect_code=ResultCode.OK))
        assert not first.violations and not second.violations
        assert second.response.depth == pytest.approx(stub_pose(Pose(1600.0, 0, 0)).depth_mm)
        assert app.exchange.stats.detect_errors == 1


async def test_not_ready_clears_ready_and_requests_get_the_fault_at_once():
    state = {"ready": ResultCode.CAMERA_FAULT}

    async with Running(stub_detect, ready=lambda: state["ready"]) as app:
        b = await app.wait_for(lambda b: b.status & StatusBits.FAULT)
        assert not b.status & StatusBits.READY
        r = await app.sim.request(SimRequest(1, Pose(1500.0, 0, 0), expect_code=ResultCode.CAMERA_FAULT))
        assert not r.violations and r.latency_ms < 500
        state["ready"] = None  # the service's health(): None means it can serve
        b = await app.wait_for(lambda b: b.status & StatusBits.READY)
        assert not b.status & StatusBits.FAULT  # REQUEST was already clear
        assert not (await app.sim.request(SimRequest(1, Pose(1500.0, 0, 0), expect_code=ResultCode.OK))).violations
        state["ready"] = False
        await app.wait_for(lambda b: not b.status & StatusBits.READY)


async def test_continuous_calls_detect_one_at_a_time_and_the_watchdog_stops_it():
    running = 0
    most = 0
    arrivals: list[float] = []

    async def frame_paced(request, arrived_s):
        nonlocal running, most
        running += 1
        most = max(most, running)
        arrivals.append(arrived_s)
        await asyncio.sleep(0.005)  # a frame period
        running -= 1
        return await stub_detect(request, arrived_s)

    settings = HandshakeSettings(watchdog_ms=300)
    async with Running(frame_paced, settings=settings) as app:
        r = await app.sim.request(SimRequest(1, Pose(1500.0, 0, 0), continuous_s=0.4))
        assert not r.violations and r.updates >= 5
        assert most == 1 and arrivals == sorted(arrivals)
        app.sim.freeze_heartbeat = True
        r = await app.sim.request(SimRequest(1, Pose(1500.0, 0, 0), continuous_s=2.0,
                                             expect_code=ResultCode.PLC_WATCHDOG))
        assert not r.violations, r.violations
        assert r.response.status & StatusBits.FAULT and math.isnan(r.response.depth)
        b = await app.side.read_response()
        assert not b.status & StatusBits.FAULT  # cleared together with REQUEST


async def test_stop_and_cancel_leave_ready_clear_and_answer_a_pending_request():
    async def hang(request, arrived_s):
        await asyncio.sleep(60)

    link = ModbusLink({"role": "server", "port": 0})
    async with link:
        side = plc_side("server", {"port": link.port})
        async with side:
            exchange = PlcExchange(link, hang)
            task = asyncio.create_task(exchange.run())
            await PlcSimulator(side).wait_alive(3.0)
            await side.write_request(RequestBlock(ControlBits.REQUEST, 3, 1, 1500.0, 0, 0, 0))
            async with asyncio.timeout(3):
                while not (await side.next_response(0.1)).status & StatusBits.BUSY:
                    pass
            task.cancel()
            with pytest.raises(asyncio.CancelledError):
                await task
            b = await side.read_response()
            assert (b.response_id, b.result_code) == (3, ResultCode.INTERNAL_ERROR)
            assert b.status & StatusBits.DONE and not b.status & (StatusBits.READY | StatusBits.BUSY)
            # A new run serves again; stop() ends it cleanly.
            exchange2 = PlcExchange(link, stub_detect)
            task2 = asyncio.create_task(exchange2.run())
            async with asyncio.timeout(3):
                while not (await side.next_response(0.1)).status & StatusBits.READY:
                    pass
            exchange2.stop()
            await task2
            assert not (await side.read_response()).status & StatusBits.READY


async def test_detect_calls_share_the_one_at_a_time_lock_and_the_checks():
    running = 0
    most = 0

    async def slowish(request, arrived_s):
        nonlocal running, most
        running += 1
        most = max(most, running)
        await asyncio.sleep(0.02)
        running -= 1
        return await stub_detect(request, arrived_s)

    async with Running(slowish, known_carrier_type=lambda c: c == 1) as app:
        ex = app.exchange
        calls = [ex.detect_call(DetectionRequest(1, Pose(1500.0 + i, 0, 0))) for i in range(4)]
        plc = asyncio.create_task(app.sim.request(SimRequest(1, Pose(1500.0, 0, 0))))
        results = await asyncio.gather(*calls)
        assert [r.code for r in results] == [ResultCode.OK] * 4
        assert [r.pose.depth_mm for r in results] == [stub_pose(Pose(1500.0 + i, 0, 0)).depth_mm for i in range(4)]
        assert not (await plc).violations
        assert most == 1
        bad = await ex.detect_call(DetectionRequest(7, Pose(1500.0, 0, 0)))
        assert bad.code == ResultCode.UNKNOWN_CARRIER_TYPE
        bad = await ex.detect_call(DetectionRequest(1, Pose(math.nan, 0, 0)))
        assert bad.code == ResultCode.BAD_REQUEST


async def test_heartbeat_counts_while_the_loop_runs():
    async with Running(stub_detect) as app:
        rate = await measure_heartbeat(app.side, 0.5)
        assert 4 <= rate <= 12  # 10 per second; loose because the machine is shared
