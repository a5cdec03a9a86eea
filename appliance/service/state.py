"""What the parts of one running service share, kept apart from them (uvicorn's ``ServerState``)."""

from __future__ import annotations

import asyncio


class ServiceState:
    """Where the service is in its lifetime and whether its model can serve.

    The lifetime sets the phase and ``model_ready``; the request path and the health watcher count
    and clear pipeline failures; everyone reads it."""

    def __init__(self) -> None:
        #: The status page's "state": created, starting, ready, degraded, stopping, stopped.
        self.phase = "created"
        self.model_ready = False      # the model is loaded: READY waits for it
        self.warmed = False           # the warm-up ran (or failed and said so once)
        self.pipeline_failures = 0    # requests in a row the pipeline answered INTERNAL_ERROR
        self.pipeline_down = False    # too many of them: READY clear until a probe inference succeeds
        self.stop_requested = asyncio.Event()
        self.reload_requested = asyncio.Event()
