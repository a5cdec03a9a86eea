"""The whole appliance in-process against a PLC simulator on loopback (demo, bench, tests).

``loopback_appliance`` starts the real service (the configured PLC plugin, the
given or configured camera and pipeline) with its PLC link moved to a free
port on 127.0.0.1, and the PLC's end of the same protocol (appliance/plc/sim.py),
and yields both once the appliance is READY. Nothing here is a stand-in: it is
``carrier-appliance run`` with the PLC on the same machine.
"""

from __future__ import annotations

import asyncio
import contextlib
import socket
import time
from collections.abc import AsyncIterator
from typing import Any

from appliance.config import AppConfig
from appliance.errors import InitialisationError
from appliance.plc.link import StatusBits
from appliance.plc.plc_side import PlcSide
from appliance.plc.sim import load_protocol
from appliance.service import Service


# The synthetic renderer's depth has no scale error or disparity offset (its narrow world, which the
# synthetic camera and bench's recording use): judged as a camera calibrated with the board would be.
RENDERED_DEPTH_POSE = {"depth_scale_sigma": 0.0015, "disparity_offset_sigma_px": 0.0}


def as_calibrated_for_rendered_depth(config: AppConfig) -> AppConfig:
    """``config`` with the pose settings of a calibrated camera, for built-in runs on rendered frames: on the
    defaults (an uncalibrated D455) no result can be VALID."""
    return config.model_copy(update={"pose": config.pose.model_copy(update=RENDERED_DEPTH_POSE)})


def free_loopback_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def with_loopback_plc(config: AppConfig, port: int, **overrides: Any) -> AppConfig:
    """``config`` with its PLC link on 127.0.0.1:``port``."""
    protocol = load_protocol(config.plc.plugin)
    options = protocol.options(config.plc.options, **protocol.loopback_options(port), **overrides)
    return config.model_copy(update={"plc": config.plc.model_copy(update={"options": options})})


# Before READY, a camera whose opening failed this many times in a row ends the start-up: the
# loopback runs (demo, bench, tests) read files or render frames, which do not come right by waiting.
GIVE_UP_AFTER_FAILED_STARTS = 3


@contextlib.asynccontextmanager
async def loopback_appliance(config: AppConfig, *, ready_timeout_s: float = 120.0,
                             **service_kwargs: Any) -> AsyncIterator[tuple[Service, PlcSide]]:
    """The running service and the PLC side, READY seen by the PLC; stops both on exit."""
    protocol = load_protocol(config.plc.plugin)
    config = with_loopback_plc(config, free_loopback_port())
    options = config.plc.options
    role = options.role  # every PlcLink.Options has one (appliance/plc/link.py)
    side = protocol.plc_side(role, options)
    service = Service(config, **service_kwargs)
    side_open = False
    if role == "client":  # the PLC is the server: it must listen before the appliance connects
        await side.open()
        side_open = True
    task = asyncio.create_task(service.run(), name="appliance")
    try:
        deadline = time.monotonic() + ready_timeout_s
        while not side_open:
            try:
                await side.open()
                side_open = True
            except InitialisationError:
                if task.done() or time.monotonic() > deadline:
                    raise
                await asyncio.sleep(0.1)
        while True:
            if task.done():
                task.result()  # raises the start-up error
                raise InitialisationError("the appliance stopped during start-up")
            block = await side.next_response(0.1)
            if block.status & StatusBits.READY:
                break
            hub = service.hub
            if hub.frames == 0 and hub.failed_starts >= GIVE_UP_AFTER_FAILED_STARTS:
                # a recording or dataset that cannot be opened will not open on the next try either
                raise InitialisationError(f"the camera did not start ({hub.failed_starts} tries): "
                                          f"{hub.last_error}")
            if time.monotonic() > deadline:
                raise InitialisationError(f"the appliance did not become READY within {ready_timeout_s:.0f} s "
                                          f"(status {service.status()['fault']}"
                                          + (f"; camera: {hub.last_error}" if hub.last_error else "") + ")")
        yield service, side
    finally:
        # The end that is a client leaves first, so the server never drops a live session.
        if side_open and role == "server":
            await side.close()
            side_open = False
        service.stop()
        try:
            await asyncio.wait_for(asyncio.shield(task), 30)
        finally:
            if side_open:
                await side.close()


def plc_address(service: Service) -> str:
    """Where the service's PLC link is (for messages): host:port or the OPC UA endpoint."""
    return service.link.address
