"""Helpers shared by the OPC UA tests (imported by path, as pytest puts this folder on sys.path)."""

from __future__ import annotations

import asyncio
import shutil
import socket
import threading
from collections.abc import Coroutine
from dataclasses import dataclass
from pathlib import Path
from typing import Any

PASSWORD = "s3cret-for-tests"  # of the test logins (not a real secret)


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class LoopThread:
    """An event loop in a thread; ``run`` from sync code, ``call`` from another loop."""

    def __init__(self) -> None:
        self.loop = asyncio.new_event_loop()
        self.thread = threading.Thread(target=self.loop.run_forever, name="opcua-peer-loop")
        self.thread.start()

    def run(self, coro: Coroutine[Any, Any, Any], timeout_s: float = 30.0) -> Any:
        return asyncio.run_coroutine_threadsafe(coro, self.loop).result(timeout_s)

    async def call(self, coro: Coroutine[Any, Any, Any], timeout_s: float = 30.0) -> Any:
        future = asyncio.run_coroutine_threadsafe(coro, self.loop)
        return await asyncio.wait_for(asyncio.wrap_future(future), timeout_s)

    def stop(self) -> None:
        async def cancel_all() -> None:
            tasks = [t for t in asyncio.all_tasks() if t is not asyncio.current_task()]
            for t in tasks:
                t.cancel()
            await asyncio.gather(*tasks, return_exceptions=True)

        self.run(cancel_all())
        self.loop.call_soon_threadsafe(self.loop.stop)
        self.thread.join(10)
        self.loop.close()


@dataclass(frozen=True)
class Identity:
    uri: str
    cert: Path
    key: Path

    def der(self) -> bytes:
        return self.cert.read_bytes()


@dataclass(frozen=True)
class Pki:
    root: Path
    appliance: Identity
    plc: Identity
    stranger: Identity

    def trust_dir(self, name: str, *trusted: Identity) -> Path:
        """A fresh trust folder holding the given certificates (and an empty rejected folder beside it)."""
        folder = self.root / name / "trusted"
        shutil.rmtree(self.root / name, ignore_errors=True)
        folder.mkdir(parents=True)
        for ident in trusted:
            shutil.copy(ident.cert, folder / ident.cert.name)
        return folder


async def eventually(check, timeout_s: float = 5.0, period_s: float = 0.01):
    """Wait until ``check()`` is truthy (polling a condition that has no event of its own)."""
    loop = asyncio.get_running_loop()
    deadline = loop.time() + timeout_s
    while True:
        value = check()
        if value:
            return value
        if loop.time() > deadline:
            raise AssertionError(f"condition not met within {timeout_s} s")
        await asyncio.sleep(period_s)


async def drain(peer, link) -> RequestBlock:
    """Take every queued snapshot; the last one (the current block)."""
    block = await peer.call(link.next_request(0.0))
    while True:
        nxt = await peer.call(link.next_request(0.0))
        if nxt == block:
            return block
        block = nxt
