"""``carrier-appliance plc-sim``: a PLC that drives a running appliance and checks the handshake.

Give it the appliance's own PLC configuration (``--config``, or ``--role``/
``--port``/``--set``): the simulator takes the other end (appliance role
client -> it serves the blocks; role server -> it connects). It issues
single-shot requests (cycling through the ``--expected`` poses), optionally a
continuous request and the bad requests of ``--bad``, prints every result and
exits 1 when an answer was missing or a handshake rule was broken.
"""

from __future__ import annotations

import argparse
import asyncio
import math

from appliance.commands._args import non_negative_number, positive_number, whole_number_in
from appliance.commands._plc_args import add_protocol_arguments, resolve
from appliance.domain import Pose, ResultCode
from appliance.errors import ConfigError
from appliance.plc.sim import PlcSimulator, SimRequest, SimResult, format_result


def parse_pose(text: str) -> Pose:
    parts = text.split(",")
    if len(parts) != 3:
        raise argparse.ArgumentTypeError(f"{text!r}: expected DEPTH_MM,OFFSET_MM,YAW_DEG")
    try:
        return Pose(*(float(p) for p in parts))
    except ValueError as exc:
        raise argparse.ArgumentTypeError(f"{text!r}: {exc}") from exc


def add_arguments(p: argparse.ArgumentParser) -> None:
    add_protocol_arguments(p)
    p.add_argument("--requests", type=whole_number_in(0, 100000), default=5, help="single-shot requests to issue (default 5)")
    p.add_argument("--expected", type=parse_pose, action="append", default=[], metavar="D,O,Y",
                   help="expected pose depth_mm,offset_mm,yaw_deg; repeat to cycle (default 1500,0,0)")
    p.add_argument("--carrier-type", type=whole_number_in(0, 65535), default=1,
                   help="carrier type code, a 16-bit register (default 1)")
    p.add_argument("--continuous", type=non_negative_number, default=0.0, metavar="SECONDS",
                   help="then hold one continuous request this long")
    p.add_argument("--bad", action="store_true",
                   help="also send bad requests (NaN pose, unknown type 65535, depth outside the working "
                        "range) and expect BAD_REQUEST / UNKNOWN_CARRIER_TYPE")
    p.add_argument("--first-id", type=whole_number_in(1, 65535), default=1, help="first request_id (1..65535)")
    p.add_argument("--timeout-ms", type=positive_number, default=2000.0, help="how long to wait for each DONE")
    p.add_argument("--no-wait-clear", action="store_true",
                   help="do not wait for DONE to clear before the next request")
    p.add_argument("--freeze-heartbeat", action="store_true",
                   help="never change plc_heartbeat (continuous requests should end with PLC_WATCHDOG)")
    p.add_argument("--connect-timeout-s", type=positive_number, default=10.0,
                   help="how long to wait for the appliance to come up")
    p.add_argument("--quiet", action="store_true", help="print only the summary")


def script(args: argparse.Namespace) -> list[SimRequest]:
    poses = args.expected or [Pose(1500.0, 0.0, 0.0)]
    out = [SimRequest(args.carrier_type, poses[i % len(poses)]) for i in range(args.requests)]
    if args.bad:
        out += [SimRequest(args.carrier_type, Pose(math.nan, 0.0, 0.0), expect_code=ResultCode.BAD_REQUEST),
                SimRequest(65535, poses[0], expect_code=ResultCode.UNKNOWN_CARRIER_TYPE),
                SimRequest(args.carrier_type, Pose(1e6, 0.0, 0.0), expect_code=ResultCode.BAD_REQUEST)]
    if args.continuous > 0:
        out.append(SimRequest(args.carrier_type, poses[0], continuous_s=args.continuous,
                              expect_code=ResultCode.PLC_WATCHDOG if args.freeze_heartbeat else None))
    return out


async def _open_with_retry(side, timeout_s: float) -> None:  # noqa: ANN001 - any PlcSide
    loop = asyncio.get_running_loop()
    deadline = loop.time() + timeout_s
    while True:
        try:
            await side.open()
            return
        except Exception:  # noqa: BLE001 - the appliance may still be starting
            if loop.time() >= deadline:
                raise
            await asyncio.sleep(0.2)


async def simulate(args: argparse.Namespace) -> int:
    protocol, options = resolve(args)
    if not 1 <= args.first_id <= 0xFFFF:
        raise ConfigError("--first-id must be 1..65535")
    side = protocol.plc_side(options.role, options)
    printer = (lambda r: None) if args.quiet else (lambda r: print(format_result(r), flush=True))
    sim = PlcSimulator(side, timeout_s=args.timeout_ms / 1000.0, wait_done_clear=not args.no_wait_clear,
                       freeze_heartbeat=args.freeze_heartbeat, first_request_id=args.first_id,
                       on_result=printer)
    requests = script(args)
    await _open_with_retry(side, args.connect_timeout_s)
    try:
        alive = await sim.wait_alive(args.connect_timeout_s)
        if alive is None:
            print("plc-sim: the appliance heartbeat never moved: is the appliance running with this map?")
            return 1
        if not args.quiet:
            print(f"plc-sim: {protocol.name}, appliance role {options.role}; appliance status at start "
                  f"{alive.status:#04x}, heartbeat {alive.heartbeat}", flush=True)
        for req in requests:
            await sim.request(req)
    finally:
        await side.close()
    report = sim.report
    answered = [r for r in report.results if r.answered]
    lat = sorted(r.latency_ms for r in answered)
    codes: dict[str, int] = {}
    for r in answered:
        name = _code_name(r)
        codes[name] = codes.get(name, 0) + 1
    print(f"plc-sim: {len(report.results)} requests, {report.missed} unanswered, "
          f"{len(report.violations)} rule violations; results {codes}"
          + (f"; request->DONE median {lat[len(lat) // 2]:.1f} ms, max {lat[-1]:.1f} ms" if lat else ""))
    for v in report.violations:
        print(f"  violation: {v}")
    return 0 if report.ok else 1


def _code_name(r: SimResult) -> str:
    try:
        return ResultCode(r.response.result_code).name  # type: ignore[union-attr]
    except ValueError:
        return str(r.response.result_code)  # type: ignore[union-attr]


def run(args: argparse.Namespace) -> int:
    return asyncio.run(simulate(args))
