"""Debian's mbpoll (an independent C Modbus master) acts as the PLC against the server role."""

from __future__ import annotations

import asyncio
import math
import re
import shutil

import pytest
from plc_parts import stub_detect, stub_pose

from appliance.domain import Pose, ResultCode
from appliance.plc.exchange import PlcExchange
from appliance.plc.link import StatusBits
from plugins.plc.modbus import ModbusLink

MBPOLL = shutil.which("mbpoll") or "/usr/bin/mbpoll"
pytestmark = [pytest.mark.timeout(60),
              pytest.mark.skipif(shutil.which("mbpoll") is None, reason="mbpoll is not installed")]

LINE = re.compile(r"^\[(\d+)\]:\s+(\S+)", re.MULTILINE)


class Mbpoll:
    def __init__(self, port: int, big_endian: bool) -> None:
        self.port = port
        self.float_flags = ["-t", "4:float"] + (["-B"] if big_endian else [])

    async def run(self, *args: str, values: list[str] | None = None, unit: int = 1) -> tuple[int, str]:
        cmd = [MBPOLL, "-m", "tcp", "-p", str(self.port), "-a", str(unit), "-0", "-1", "-o", "1", *args,
               "127.0.0.1"]
        if values:
            cmd += ["--", *values]
        proc = await asyncio.create_subprocess_exec(*cmd, stdout=asyncio.subprocess.PIPE,
                                                    stderr=asyncio.subprocess.STDOUT)
        async with asyncio.timeout(10):
            out, _ = await proc.communicate()
        return proc.returncode, out.decode(errors="replace")

    async def read_regs(self, address: int, count: int) -> dict[int, int]:
        rc, out = await self.run("-r", str(address), "-c", str(count), "-t", "4")
        assert rc == 0, out
        return {int(a): int(v) for a, v in LINE.findall(out)}

    async def read_floats(self, address: int, count: int) -> dict[int, float]:
        rc, out = await self.run("-r", str(address), "-c", str(count), *self.float_flags)
        assert rc == 0, out
        return {int(a): float(v) for a, v in LINE.findall(out)}

    async def write_reg(self, address: int, value: int) -> None:  # one value: function code 6
        rc, out = await self.run("-r", str(address), "-t", "4", values=[str(value)])
        assert rc == 0 and "Written 1 references" in out, out

    async def write_floats(self, address: int, values: list[float]) -> None:  # function code 16
        rc, out = await self.run("-r", str(address), *self.float_flags, values=[repr(v) for v in values])
        assert rc == 0 and f"Written {len(values)} references" in out, out


async def _request(mb: Mbpoll, rid: int, carrier_type: int, pose: tuple[float, float, float]) -> dict[int, int]:
    """The PLC sequence of the integration guide, step by step with single writes."""
    await mb.write_floats(4, list(pose))
    await mb.write_reg(2, carrier_type)
    await mb.write_reg(1, rid)
    await mb.write_reg(0, 1)  # REQUEST last
    async with asyncio.timeout(5):
        while True:
            regs = await mb.read_regs(100, 15)
            if regs[100] & StatusBits.DONE and regs[101] == rid:
                return regs


@pytest.mark.parametrize("order, big_endian", [("ABCD", True), ("CDAB", False)])
async def test_mbpoll_as_the_plc_against_the_server_role(order, big_endian):
    link = ModbusLink({"role": "server", "port": 0, "word_order": order})
    async with link:
        exchange = PlcExchange(link, stub_detect, known_carrier_type=lambda c: c in (1, 2))
        task = asyncio.create_task(exchange.run())
        try:
            mb = Mbpoll(link.port, big_endian)
            regs = await mb.read_regs(100, 15)
            assert regs[100] & StatusBits.READY
            # A good request, answered with the stub's pose in mbpoll's own float decoding.
            regs = await _request(mb, 7, 1, (1500.5, -20.25, 3.5))
            assert regs[102] == ResultCode.OK and regs[100] & StatusBits.VALID and regs[112] == 1
            values = await mb.read_floats(104, 4)
            want = stub_pose(Pose(1500.5, -20.25, 3.5))
            assert values[104] == pytest.approx(want.depth_mm, rel=1e-5)
            assert values[106] == pytest.approx(want.offset_mm, rel=1e-5)
            assert values[108] == pytest.approx(want.yaw_deg, rel=1e-5)
            assert values[110] == pytest.approx(0.875, rel=1e-5)
            await mb.write_reg(0, 0)
            async with asyncio.timeout(5):
                while (await mb.read_regs(100, 1))[100] & StatusBits.DONE:
                    pass
            # Malformed requests while the service keeps serving.
            regs = await _request(mb, 8, 99, (1500.0, 0.0, 0.0))
            assert regs[102] == ResultCode.UNKNOWN_CARRIER_TYPE and not regs[100] & StatusBits.VALID
            assert math.isnan((await mb.read_floats(104, 1))[104])
            await mb.write_reg(0, 0)
            regs = await _request(mb, 9, 1, (50000.0, 0.0, 0.0))
            assert regs[102] == ResultCode.BAD_REQUEST
            await mb.write_reg(0, 0)
            rc, _ = await mb.run("-r", "0", "-c", "2", "-t", "4", unit=2)  # not our unit id
            assert rc != 0
            rc, _ = await mb.run("-r", "100", "-t", "4", values=["5"])  # the response block is read-only
            assert rc != 0
            rc, _ = await mb.run("-r", "0", "-c", "2", "-t", "3")  # input registers (FC4) are not served
            assert rc != 0
            regs = await _request(mb, 10, 2, (2500.0, 100.0, -5.0))
            assert regs[102] == ResultCode.OK and regs[112] == 4
        finally:
            exchange.stop()
            await task
