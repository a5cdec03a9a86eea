"""The pipeline serving now and the one thread it runs in: its calls run one at a time, in order, off the loop."""

from __future__ import annotations

import asyncio
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from appliance.pipeline import PerceptionPipeline


class PipelineWorker:
    """``pipeline`` is swapped by a model reload between two calls; ``drain`` says when the old one is idle."""

    def __init__(self, pipeline: PerceptionPipeline) -> None:
        self.pipeline = pipeline
        self._executor: ThreadPoolExecutor | None = None

    def start(self) -> None:
        self._executor = ThreadPoolExecutor(max_workers=1, thread_name_prefix="ThreadPoolExecutor-pipeline")

    async def stop(self) -> None:
        """Wait for the call in flight (milliseconds), off the loop; calls still queued are dropped."""
        if self._executor is not None:
            await asyncio.to_thread(self._executor.shutdown, wait=True, cancel_futures=True)

    def call_soon(self, fn: Callable[..., Any], *args: Any) -> asyncio.Future:
        """``fn(*args)`` queued behind the calls before it, as a future of its return value."""
        return asyncio.get_running_loop().run_in_executor(self._executor, fn, *args)

    async def call(self, fn: Callable[..., Any], *args: Any) -> Any:
        return await self.call_soon(fn, *args)

    def submit(self, fn: Callable[..., Any], *args: Any) -> None:
        """``fn(*args)`` queued behind the calls before it, not awaited (a log line written off the loop)."""
        self._executor.submit(fn, *args)  # type: ignore[union-attr]

    async def drain(self) -> None:
        """Return once every call queued before this one has run."""
        await self.call(_nothing)


def _nothing() -> None:
    pass
