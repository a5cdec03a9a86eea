"""``carrier-appliance bench-plc``: PLC round trips over loopback with a pipeline stub.

Both ends run in this process on 127.0.0.1: the appliance (the protocol's
link, the exchange and a detect stub that answers at once with a pose derived
from the request) and the PLC simulator. Each request waits for its DONE,
clears REQUEST and waits for DONE to clear, as a careful PLC does. Printed per
protocol and role: request-to-DONE latency percentiles (from the PLC writing
the request to it seeing DONE with its id), and the count of missed,
duplicated and mismatched answers and of other handshake rule violations,
checked against the protocol's target.
"""

from __future__ import annotations

import argparse
import asyncio
import math
import os
import socket
import time
from dataclasses import dataclass

from appliance.commands._plc_args import parse_overrides
from appliance.domain import DetectionRequest, DetectionResult, Pose, ResultCode
from appliance.plc.exchange import PlcExchange
from appliance.plc.link import ResponseBlock
from appliance.plc.sim import PlcSimulator, ProtocolPlugin, SimRequest, load_protocol, measure_heartbeat


def stub_pose(expected: Pose) -> Pose:
    return Pose(expected.depth_mm + 12.5, expected.offset_mm - 3.25, expected.yaw_deg + 0.5)


async def stub_detect(request: DetectionRequest, arrived_s: float) -> DetectionResult:
    return DetectionResult(ResultCode.OK, stub_pose(request.expected), confidence=0.875, processing_ms=0.0)


def _f32_close(a: float, b: float) -> bool:
    return abs(a - b) <= 1e-6 * max(1.0, abs(b))


def check_answer(req: SimRequest, b: ResponseBlock) -> str | None:
    want = stub_pose(req.expected)
    if b.result_code != ResultCode.OK:
        return f"result_code {b.result_code}, stub answers OK"
    if not (_f32_close(b.depth, want.depth_mm) and _f32_close(b.offset, want.offset_mm)
            and _f32_close(b.yaw, want.yaw_deg)):
        return (f"MISMATCH: values ({b.depth}, {b.offset}, {b.yaw}) answer another request than "
                f"({want.depth_mm}, {want.offset_mm}, {want.yaw_deg})")
    return None


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def percentile(sorted_values: list[float], q: float) -> float:
    if not sorted_values:
        return math.nan
    k = min(len(sorted_values) - 1, max(0, math.ceil(q / 100.0 * len(sorted_values)) - 1))
    return sorted_values[k]


@dataclass
class BenchResult:
    protocol: str
    role: str
    requests: int
    missed: int
    duplicated: int
    mismatched: int
    violations: list[str]
    latencies_ms: list[float]
    target_ms: float | None
    wall_s: float
    heartbeat_per_s: float
    load_avg: tuple[float, float] = (math.nan, math.nan)  # 1-min load average at start and end

    @property
    def p99(self) -> float:
        return percentile(self.latencies_ms, 99)

    @property
    def passed(self) -> bool:
        ok = not (self.missed or self.duplicated or self.mismatched or self.violations)
        return ok and (self.target_ms is None or self.p99 <= self.target_ms)

    def _over_target(self) -> str:
        if self.target_ms is None or not self.latencies_ms:
            return "-"
        over = sum(1 for v in self.latencies_ms if v > self.target_ms)
        return f"{over} of {len(self.latencies_ms)} ({100.0 * over / len(self.latencies_ms):.2f} %)"

    def lines(self) -> list[str]:
        lat = self.latencies_ms
        target = "no target" if self.target_ms is None else f"target p99 <= {self.target_ms:g} ms"
        out = [
            f"{self.protocol} appliance-role {self.role}: {self.requests} sequential requests in {self.wall_s:.1f} s",
            f"  answers: {len(lat)} answered, {self.missed} missed, {self.duplicated} duplicated, "
            f"{self.mismatched} mismatched, {len(self.violations)} other rule violations",
            f"  request->DONE ms: p50 {percentile(lat, 50):.2f}  p90 {percentile(lat, 90):.2f}  "
            f"p99 {percentile(lat, 99):.2f}  max {max(lat, default=math.nan):.2f}  ({target})",
            f"  over target: {self._over_target()}; appliance heartbeat {self.heartbeat_per_s:.1f}/s "
            f"(expected 10); load average {self.load_avg[0]:.2f} -> {self.load_avg[1]:.2f} "
            f"on {os.cpu_count()} CPUs",
            f"  {'PASS' if self.passed else 'FAIL'}",
        ]
        out += [f"  violation: {v}" for v in self.violations[:10]]
        if len(self.violations) > 10:
            out.append(f"  ... {len(self.violations) - 10} more")
        return out


async def bench_one(protocol: ProtocolPlugin, role: str, requests: int, overrides: dict) -> BenchResult:
    options = protocol.options({**overrides, **protocol.loopback_options(free_port())}, role=role)
    link = protocol.link_class(options)
    side = protocol.plc_side(role, options)
    exchange = PlcExchange(link, stub_detect)
    sim = PlcSimulator(side, timeout_s=2.0, check=check_answer)
    poses = [Pose(800.0 + (i * 37) % 3000, -500.0 + (i * 53) % 1000, -20.0 + (i * 7) % 40) for i in range(997)]
    if role == "client":  # the PLC is the server: it must listen first
        await side.open()
        await link.open()
    else:
        await link.open()
        await side.open()
    task = asyncio.create_task(exchange.run(), name="bench-exchange")
    try:
        if await sim.wait_alive(5.0) is None:
            raise RuntimeError("the appliance heartbeat never moved")
        hb_rate = await measure_heartbeat(side, 0.5)
        load0 = os.getloadavg()[0]
        t0 = time.perf_counter()
        for i in range(requests):
            await sim.request(SimRequest(1, poses[i % len(poses)]))
        wall = time.perf_counter() - t0
        load1 = os.getloadavg()[0]
        seq_seen = exchange.handshake.response.result_seq
    finally:
        exchange.stop()
        await task
        await side.close()
        await link.close()
    report = sim.report
    mismatched = sum(1 for v in report.violations if "MISMATCH" in v)
    # Every answer adds 1 to result_seq: more results than requests are duplicates
    # (fewer are missed answers, counted by the simulator).
    extra = (seq_seen - requests) & 0xFFFF
    duplicated = extra if extra < 0x8000 else 0
    duplicated += sum(1 for v in report.violations if "result_seq went" in v)
    others = [v for v in report.violations if "MISMATCH" not in v and "result_seq went" not in v]
    return BenchResult(protocol.name, role, requests, report.missed, duplicated, mismatched, others,
                       sorted(r.latency_ms for r in report.results if r.answered),
                       protocol.bench_target_ms(options), wall, hb_rate, (load0, load1))


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--protocol", default="modbus", help="modbus, opcua or all (default modbus)")
    p.add_argument("--role", choices=("client", "server", "both"), default="both",
                   help="the appliance's role (default both)")
    p.add_argument("--requests", type=int, default=10_000, help="sequential requests per run (default 10000)")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="replace one protocol option, e.g. --set poll_period_ms=5; repeatable")


async def bench(args: argparse.Namespace) -> int:
    names = ["modbus", "opcua"] if args.protocol == "all" else [args.protocol]
    roles = ["client", "server"] if args.role == "both" else [args.role]
    overrides = parse_overrides(args.overrides)
    results = []
    for name in names:
        protocol = load_protocol(name)
        for role in roles:
            result = await bench_one(protocol, role, args.requests, overrides)
            results.append(result)
            print("\n".join(result.lines()), flush=True)
    return 0 if all(r.passed for r in results) else 1


def run(args: argparse.Namespace) -> int:
    return asyncio.run(bench(args))
