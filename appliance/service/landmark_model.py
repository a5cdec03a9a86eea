"""The landmark model of the serving pipeline: loaded at start, reloaded on SIGHUP, closed at the end.

A reload builds the configured pipeline again (the model file, its sidecar and sha256 checked),
loads it beside the one serving, and swaps it in between two requests; on any failure the loaded
model stays and one line says why.
"""

from __future__ import annotations

import asyncio
import logging
import time
from collections.abc import Callable
from typing import TYPE_CHECKING

from appliance.config import AppConfig
from appliance.errors import InitialisationError
from appliance.service.compose import Parts, build_pipeline
from appliance.service.pipeline_worker import PipelineWorker

if TYPE_CHECKING:
    from appliance.pipeline import PerceptionPipeline

log = logging.getLogger(__name__)


class LandmarkModel:
    def __init__(self, config: AppConfig, parts: Parts, worker: PipelineWorker,
                 use_pipeline: Callable[[PerceptionPipeline], None]) -> None:
        self.config = config
        self.catalogue = parts.catalogue
        self.reloadable = parts.pipeline_from_config
        self.worker = worker
        self._use_pipeline = use_pipeline  # the request path's: it also tells the continuous path

    async def load(self) -> None:
        """Load the serving pipeline's model; raises InitialisationError when it takes too long."""
        timeout_ms = self.config.timeouts.model_load_timeout_ms
        started = time.monotonic()
        try:
            async with asyncio.timeout(timeout_ms / 1000.0):
                await self.worker.pipeline.open()
        except TimeoutError:
            raise InitialisationError(f"loading the landmark model took longer than "
                                      f"{timeout_ms} ms (timeouts.model_load_timeout_ms)") from None
        log.info("model loaded in %.0f ms", (time.monotonic() - started) * 1000)

    async def close(self) -> None:
        try:
            await self.worker.pipeline.close()
        except Exception as exc:  # shutting down anyway; say so
            log.warning("closing the pipeline failed: %s", exc)

    async def reload_when_asked(self, asked: asyncio.Event) -> None:
        while True:
            await asked.wait()
            asked.clear()
            await self.reload()

    async def reload(self) -> bool:
        """Load the configured landmark model file again and swap it in between requests (True); on any
        failure the loaded model stays and one line says why (False)."""
        path = self.config.detector.model_path
        if not self.reloadable:
            log.warning("model reload asked for, but this service was given its pipeline: nothing reloaded")
            return False
        timeout_ms = self.config.timeouts.model_load_timeout_ms
        started = time.monotonic()
        try:
            new = build_pipeline(self.config, self.catalogue)
            async with asyncio.timeout(timeout_ms / 1000.0):
                await new.open()
        except TimeoutError:
            log.error("model reload failed, keeping the loaded model: loading %s took longer than %d ms",
                      path, timeout_ms)
            return False
        except Exception as exc:  # a bad file must never take the working model away
            log.error("model reload failed, keeping the loaded model: %s", exc)
            return False
        old = self.worker.pipeline
        self._use_pipeline(new)
        # The pipeline thread runs one call at a time: once this no-op ran, no request uses the old model.
        await self.worker.drain()
        try:
            await old.close()
        except Exception as exc:  # the new model serves already
            log.warning("closing the replaced model failed: %s", exc)
        sha = new.model_sha256() or ""
        log.info("landmark model reloaded from %s%s in %.0f ms", path, f" (sha256 {sha[:12]})" if sha else "",
                 (time.monotonic() - started) * 1000)
        return True
