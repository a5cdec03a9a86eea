"""A PLC simulator over any protocol: scripted requests, handshake checks from the PLC's side.

Used by ``carrier-appliance plc-sim``, ``bench-plc``, the demo and the tests.
It talks to the appliance only through a :class:`~appliance.plc.plc_side.PlcSide`,
so every rule it checks is checked the same way for every protocol and role.

Protocols
---------
A protocol is chosen by its registry key (``appliance.registry``, kind
``plc``: "modbus", "opcua", or a third-party key from the entry point group
``carrier_appliance.plc``). The registered class is a
:class:`~appliance.plc.link.PlcLink`; its class methods give the options model,
the PLC's end of the exchange, the register map and the loopback and bench
settings (see that class for what is required and what has a default).

Rules checked (docs/plc-interface.md), on every response block read:
DONE and BUSY never together; VALID only with result_code OK and finite
values; NaN values whenever VALID is clear. Per request: answered (DONE with
``response_id`` == ``request_id``) within the timeout; ``result_seq`` +1 for
a single-shot answer; an expected result code when the script names one;
after REQUEST is cleared, DONE clears and the values stay; continuous results
keep DONE and the id and count ``result_seq`` up; the appliance heartbeat
never stands still for longer than ``heartbeat_stall_s``.
"""

from __future__ import annotations

import asyncio
import inspect
import math
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from typing import Any

import pydantic

from appliance import registry
from appliance.domain import Pose, ResultCode
from appliance.errors import ConfigError, PluginUnavailable
from appliance.plc.fields import RegisterRow
from appliance.plc.link import ControlBits, PlcLink, RequestBlock, ResponseBlock, StatusBits
from appliance.plc.plc_side import PlcSide


# ------------------------------------------------------------------ protocols
@dataclass(frozen=True)
class ProtocolPlugin:
    """A PLC protocol chosen by name: its link class, and options validated as ``plc.options`` would be."""

    name: str
    link_class: type[PlcLink]

    @property
    def options_model(self) -> Any:
        return self.link_class.Options

    @property
    def default_role(self) -> str:
        return self.link_class.default_role()

    def options(self, data: Any = None, **overrides: Any) -> Any:
        """Validated options; ``overrides`` replace keys of ``data``."""
        if data is not None and not isinstance(data, dict):
            data = data.model_dump()
        merged = {**(data or {}), **{k: v for k, v in overrides.items() if v is not None}}
        try:
            return self.options_model.model_validate(merged)
        except pydantic.ValidationError as exc:
            problems = [f"plc.options{''.join(f'.{p}' for p in e['loc'])}: {e['msg']}"
                        for e in exc.errors(include_url=False)]
            raise ConfigError(f"invalid {self.name} options: " + "; ".join(problems), problems) from exc

    def plc_side(self, role: str, options: Any) -> PlcSide:
        return self.link_class.plc_side(role, options)

    def register_map(self, options: Any) -> list[RegisterRow]:
        return self.link_class.register_map(options)

    @property
    def location_heading(self) -> str:
        return self.link_class.location_heading

    def loopback_options(self, port: int) -> dict[str, Any]:
        return dict(self.link_class.loopback_options(port))

    def bench_target_ms(self, options: Any) -> float | None:
        target = self.link_class.bench_target_ms(options)
        return None if target is None else float(target)


def load_protocol(name: str) -> ProtocolPlugin:
    """The protocol registered as ``name``; PluginUnavailable when it is not a complete PlcLink."""
    cls = registry.load("plc", name)
    if not (isinstance(cls, type) and issubclass(cls, PlcLink)):
        raise PluginUnavailable(f"PLC plugin {name!r} ({cls!r}) is not a subclass of appliance.plc.link.PlcLink")
    where = f"{cls.__module__}.{cls.__qualname__}"
    if inspect.isabstract(cls):
        raise PluginUnavailable(f"PLC plugin {name!r} ({where}) lacks "
                                f"{', '.join(sorted(cls.__abstractmethods__))} (see appliance/plc/link.py)")
    return ProtocolPlugin(name, cls)


# ------------------------------------------------------------------- scripts
@dataclass(frozen=True, slots=True)
class SimRequest:
    """One scripted request; ``continuous_s`` > 0 holds a continuous request that long."""

    carrier_type: int = 1
    expected: Pose = Pose(1500.0, 0.0, 0.0)
    continuous_s: float = 0.0
    expect_code: ResultCode | None = None


@dataclass(slots=True)
class SimResult:
    request_id: int
    request: SimRequest
    response: ResponseBlock | None  # the (last) answer; None when none came
    latency_ms: float = math.nan  # request written -> DONE with this id seen
    updates: int = 0  # results seen (continuous: every result_seq change)
    violations: list[str] = field(default_factory=list)

    @property
    def answered(self) -> bool:
        return self.response is not None


@dataclass(slots=True)
class SimReport:
    results: list[SimResult] = field(default_factory=list)
    violations: list[str] = field(default_factory=list)

    @property
    def missed(self) -> int:
        return sum(1 for r in self.results if not r.answered)

    @property
    def ok(self) -> bool:
        return not self.violations and self.missed == 0


def status_text(status: int) -> str:
    names = [n for n, bit in (("READY", StatusBits.READY), ("BUSY", StatusBits.BUSY), ("DONE", StatusBits.DONE),
                              ("VALID", StatusBits.VALID), ("FAULT", StatusBits.FAULT)) if status & bit]
    return "|".join(names) or "-"


def format_result(r: SimResult) -> str:
    req = r.request
    head = (f"request {r.request_id:5d} type {req.carrier_type} expected "
            f"({req.expected.depth_mm:g}, {req.expected.offset_mm:g}, {req.expected.yaw_deg:g})")
    if r.response is None:
        return f"{head} -> NO ANSWER"
    b = r.response
    try:
        code = ResultCode(b.result_code).name
    except ValueError:
        code = f"code {b.result_code}"
    values = (f"depth {b.depth:.1f} mm offset {b.offset:.1f} mm yaw {b.yaw:.2f} deg conf {b.confidence:.2f}"
              if b.status & StatusBits.VALID else "no pose")
    extra = f" updates {r.updates}" if req.continuous_s > 0 else ""
    return (f"{head} -> {code} [{status_text(b.status)}] {values} seq {b.result_seq} "
            f"latency {r.latency_ms:.1f} ms{extra}" + (f"  VIOLATION: {'; '.join(r.violations)}"
                                                       if r.violations else ""))


def block_violations(b: ResponseBlock) -> list[str]:
    """Rules every response block must satisfy, whenever it is read."""
    out = []
    if b.status & StatusBits.BUSY and b.status & StatusBits.DONE:
        out.append(f"BUSY and DONE both set (status {b.status:#x})")
    values = (b.depth, b.offset, b.yaw, b.confidence)
    if b.status & StatusBits.VALID:
        if b.result_code != ResultCode.OK:
            out.append(f"VALID with result_code {b.result_code}")
        if not all(math.isfinite(v) for v in values):
            out.append(f"VALID with non-finite values {values}")
    elif not all(math.isnan(v) for v in values):
        out.append(f"VALID clear but values not NaN {values}")
    return out


class PlcSimulator:
    """Drives the appliance through ``side`` as a careful PLC would, and checks what it sees."""

    def __init__(self, side: PlcSide, *, timeout_s: float = 2.0, wait_done_clear: bool = True,
                 heartbeat_period_s: float = 0.25, freeze_heartbeat: bool = False,
                 heartbeat_stall_s: float = 1.0, first_request_id: int = 1,
                 on_result: Callable[[SimResult], None] | None = None,
                 check: Callable[[SimRequest, ResponseBlock], str | None] | None = None,
                 clock: Callable[[], float] = time.perf_counter) -> None:
        self.side = side
        self.timeout_s = timeout_s
        self.wait_done_clear = wait_done_clear
        self.heartbeat_period_s = heartbeat_period_s
        self.freeze_heartbeat = freeze_heartbeat
        self.heartbeat_stall_s = heartbeat_stall_s
        self.on_result = on_result
        self.check = check
        self._clock = clock
        self._next_id = first_request_id
        self._block = RequestBlock()
        self._next_plc_hb = 0.0
        self._hb_seen: tuple[int, float] | None = None
        self._idle_confirmed = False  # the previous answer was followed by DONE clear
        self.report = SimReport()

    def _take_id(self) -> int:
        rid = self._next_id
        self._next_id = rid % 0xFFFF + 1  # 1..65535, wrapping to 1
        return rid

    async def _write(self, **changes: Any) -> None:
        fields = {n: getattr(self._block, n) for n in RequestBlock.__dataclass_fields__}
        fields.update(changes)
        if not self.freeze_heartbeat and self._clock() >= self._next_plc_hb:
            fields["plc_heartbeat"] = (fields["plc_heartbeat"] + 1) & 0xFFFF
            self._next_plc_hb = self._clock() + self.heartbeat_period_s
        self._block = RequestBlock(**fields)
        await self.side.write_request(self._block)

    async def _read(self, timeout_s: float, violations: list[str]) -> ResponseBlock:
        b = await self.side.next_response(timeout_s)
        violations.extend(block_violations(b))
        now = self._clock()
        if self._hb_seen is None or self._hb_seen[0] != b.heartbeat:
            self._hb_seen = (b.heartbeat, now)
        elif now - self._hb_seen[1] > self.heartbeat_stall_s:
            violations.append(f"appliance heartbeat stuck at {b.heartbeat} for {now - self._hb_seen[1]:.2f} s")
            self._hb_seen = (b.heartbeat, now)
        if not self.freeze_heartbeat and now >= self._next_plc_hb:
            await self._write()
        return b

    async def _wait(self, until: Callable[[ResponseBlock], bool], timeout_s: float, violations: list[str],
                    first: ResponseBlock | None = None) -> ResponseBlock | None:
        deadline = self._clock() + timeout_s
        b = first
        while b is None or not until(b):
            left = deadline - self._clock()
            if left <= 0:
                return None
            b = await self._read(min(left, self.heartbeat_period_s), violations)
        return b

    async def request(self, req: SimRequest) -> SimResult:
        rid = self._take_id()
        result = SimResult(rid, req, None)
        v = result.violations
        before = await self.side.read_response()
        v.extend(block_violations(before))
        continuous = req.continuous_s > 0
        control = ControlBits.REQUEST | (ControlBits.CONTINUOUS if continuous else 0)
        t0 = self._clock()
        await self._write(control=control, request_id=rid, carrier_type=req.carrier_type,
                          expected_depth=req.expected.depth_mm, expected_offset=req.expected.offset_mm,
                          expected_yaw=req.expected.yaw_deg)

        def mine(b: ResponseBlock) -> bool:
            return bool(b.status & StatusBits.DONE) and b.response_id == rid

        answer = await self._wait(mine, self.timeout_s, v)
        if answer is None:
            v.append(f"no DONE for request {rid} within {self.timeout_s:.2f} s")
        else:
            result.latency_ms = (self._clock() - t0) * 1000.0
            result.response = answer
            result.updates = 1
            if (self._idle_confirmed and not continuous
                    and answer.result_seq != (before.result_seq + 1) & 0xFFFF):
                v.append(f"result_seq went {before.result_seq} -> {answer.result_seq}, expected +1")
            if self.check is not None and (problem := self.check(req, answer)):
                v.append(problem)
            if continuous:
                await self._follow(result, answer, t0 + req.continuous_s)
            final = result.response
            if req.expect_code is not None and final.result_code != req.expect_code:
                v.append(f"result_code {final.result_code}, expected {int(req.expect_code)} "
                         f"({req.expect_code.name})")
        await self._write(control=0)
        self._idle_confirmed = False
        if self.wait_done_clear and result.response is not None:
            last = result.response
            cleared = await self._wait(lambda b: not b.status & StatusBits.DONE, self.timeout_s, v)
            if cleared is None:
                v.append(f"DONE still set {self.timeout_s:.2f} s after REQUEST was cleared")
            else:
                # Continuous results may still land until the appliance sees the clear.
                if cleared.response_id != rid or (not continuous and cleared.result_seq != last.result_seq):
                    v.append(f"clearing REQUEST changed the answer: response_id {cleared.response_id}, "
                             f"result_seq {last.result_seq} -> {cleared.result_seq}")
                self._idle_confirmed = True
        self.report.results.append(result)
        self.report.violations.extend(f"request {rid}: {x}" for x in v)
        if self.on_result is not None:
            self.on_result(result)
        return result

    async def _follow(self, result: SimResult, first: ResponseBlock, until_s: float) -> None:
        """Continuous mode: every result_seq change is a new result for the same id."""
        last = first
        v = result.violations
        while self._clock() < until_s:
            b = await self._read(min(self.heartbeat_period_s, max(0.0, until_s - self._clock())), v)
            if b.result_seq == last.result_seq:
                continue
            if not b.status & StatusBits.DONE or b.response_id != result.request_id:
                v.append(f"continuous result without DONE/id (status {status_text(b.status)}, "
                         f"response_id {b.response_id})")
            if self.check is not None and b.status & StatusBits.VALID and (problem := self.check(result.request, b)):
                v.append(problem)
            result.updates += (b.result_seq - last.result_seq) & 0xFFFF
            result.response = last = b
            if b.status & StatusBits.FAULT:
                break  # the appliance stopped this request (watchdog or fault)

    async def wait_alive(self, timeout_s: float = 5.0) -> ResponseBlock | None:
        """Wait until the appliance heartbeat moves (its loop runs and writes); the block then.

        A PLC should check READY in it before requesting; requests while READY is
        clear are answered with CAMERA_FAULT or INTERNAL_ERROR.
        """
        deadline = self._clock() + timeout_s
        first = await self.side.read_response()
        while self._clock() < deadline:
            b = await self.side.next_response(min(self.heartbeat_period_s, deadline - self._clock()))
            if b.heartbeat != first.heartbeat:
                return b
        return None

    async def run(self, requests: Iterable[SimRequest]) -> SimReport:
        if await self.wait_alive() is None:
            self.report.violations.append("appliance heartbeat never moved: is the appliance running?")
            return self.report
        for req in requests:
            await self.request(req)
        return self.report


async def measure_heartbeat(side: PlcSide, duration_s: float) -> float:
    """Appliance heartbeat increments per second seen over ``duration_s`` (expects ~10)."""
    first = await side.read_response()
    t0 = time.perf_counter()
    await asyncio.sleep(duration_s)
    last = await side.read_response()
    return ((last.heartbeat - first.heartbeat) & 0xFFFF) / (time.perf_counter() - t0)
