"""A read-only HTTP status endpoint on the service's event loop (asyncio streams, no framework).

Routes (GET or HEAD; everything else is refused):
  /            a short index
  /status      JSON: state, PLC link, camera, last results, latency percentiles
  /metrics     Prometheus text (only when metrics are switched on)
  /images/     names of the annotated images kept (only when images are switched on)
  /images/NAME one annotated image; /images/latest.jpg the newest
One request per connection; every read and write has a timeout; requests are
at most 8 KiB, so a misbehaving client can cost the appliance nothing.
"""

from __future__ import annotations

import asyncio
import json
import logging
from collections.abc import Callable
from pathlib import Path
from typing import Any

from appliance.diagnostics import metrics
from appliance.diagnostics.stats import ServiceStats
from appliance.errors import InitialisationError

log = logging.getLogger(__name__)

READ_TIMEOUT_S = 5.0
WRITE_TIMEOUT_S = 5.0
MAX_REQUEST_BYTES = 8192

_REASONS = {200: "OK", 400: "Bad Request", 404: "Not Found", 405: "Method Not Allowed",
            408: "Request Timeout", 431: "Request Header Fields Too Large", 500: "Internal Server Error"}


class StatusServer:
    """Serves ``status()`` (a JSON-able dict), metrics and annotated images."""

    def __init__(self, host: str, port: int, status: Callable[[], dict[str, Any]], stats: ServiceStats,
                 *, metrics_enabled: bool, images: Any | None = None) -> None:
        self.host, self.port = host, port
        self._status, self._stats = status, stats
        self._metrics_enabled = metrics_enabled
        self._images = images  # an AnnotatedImageRing or None
        self._server: asyncio.Server | None = None
        self._handlers: set[asyncio.Task] = set()

    @property
    def bound_port(self) -> int:
        """The port actually listened on (useful with port 0 in tests)."""
        if self._server is None or not self._server.sockets:
            return self.port
        return self._server.sockets[0].getsockname()[1]

    async def open(self) -> None:
        try:
            self._server = await asyncio.start_server(self._handle, self.host, self.port, reuse_address=True)
        except OSError as exc:
            raise InitialisationError(f"status endpoint cannot listen on {self.host}:{self.port}: {exc}") from exc
        log.info("status endpoint on http://%s:%d/status%s", self.host, self.bound_port,
                 " and /metrics" if self._metrics_enabled else "")

    async def close(self) -> None:
        server, self._server = self._server, None
        if server is not None:
            server.close()
            for task in list(self._handlers):
                task.cancel()
            if self._handlers:
                await asyncio.gather(*self._handlers, return_exceptions=True)
            await server.wait_closed()

    async def _handle(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        task = asyncio.current_task()
        if task is not None:
            self._handlers.add(task)
        try:
            status, ctype, body, head_only = await self._respond(reader)
            header = (f"HTTP/1.1 {status} {_REASONS.get(status, '')}\r\nContent-Type: {ctype}\r\n"
                      f"Content-Length: {len(body)}\r\nCache-Control: no-store\r\nConnection: close\r\n\r\n")
            writer.write(header.encode("ascii") + (b"" if head_only else body))
            await asyncio.wait_for(writer.drain(), WRITE_TIMEOUT_S)
        except (ConnectionError, TimeoutError):
            pass  # the client went away or stalled; nothing to tell it
        finally:
            writer.close()
            try:
                await asyncio.wait_for(writer.wait_closed(), WRITE_TIMEOUT_S)
            except (ConnectionError, TimeoutError):
                pass
            if task is not None:
                self._handlers.discard(task)

    async def _respond(self, reader: asyncio.StreamReader) -> tuple[int, str, bytes, bool]:
        try:
            raw = await asyncio.wait_for(reader.readuntil(b"\r\n\r\n"), READ_TIMEOUT_S)
        except asyncio.LimitOverrunError:
            return _text(431, "request too large\n")
        except asyncio.IncompleteReadError as exc:
            raw = exc.partial
            if b"\n" not in raw:
                return _text(400, "incomplete request\n")
        except TimeoutError:
            return _text(408, "request not received in time\n")
        if len(raw) > MAX_REQUEST_BYTES:
            return _text(431, "request too large\n")
        parts = raw.split(b"\r\n", 1)[0].decode("latin-1").split()
        if len(parts) != 3 or not parts[2].startswith("HTTP/"):
            return _text(400, "malformed request line\n")
        method, target = parts[0], parts[1].split("?", 1)[0]
        if method not in ("GET", "HEAD"):
            code, ctype, body, _ = _text(405, "read-only endpoint: GET or HEAD only\n")
            return code, ctype, body, False
        try:
            code, ctype, body = await self._route(target)
        except Exception:  # a bug in a status provider must not take the endpoint down
            log.exception("status endpoint failed on %s", target)
            code, ctype, body = 500, "text/plain; charset=utf-8", b"internal error\n"
        return code, ctype, body, method == "HEAD"

    async def _route(self, target: str) -> tuple[int, str, bytes]:
        if target == "/":
            links = ["/status"] + (["/metrics"] if self._metrics_enabled else []) + \
                    (["/images/", "/images/latest.jpg"] if self._images is not None else [])
            body = "carrier-appliance status endpoint (read-only)\n" + "".join(f"  {link}\n" for link in links)
            return 200, "text/plain; charset=utf-8", body.encode()
        if target == "/status":
            return 200, "application/json", json.dumps(self._status(), indent=1, allow_nan=False).encode()
        if target == "/metrics" and self._metrics_enabled:
            return 200, metrics.CONTENT_TYPE, metrics.render(self._stats, self._status()).encode()
        if target.startswith("/images/") and self._images is not None:
            return await self._image(target[len("/images/"):])
        return 404, "text/plain; charset=utf-8", b"not found\n"

    async def _image(self, name: str) -> tuple[int, str, bytes]:
        names = self._images.names()
        if name == "":
            return 200, "application/json", json.dumps(names).encode()
        if name == "latest.jpg":
            if not names:
                return 404, "text/plain; charset=utf-8", b"no image yet\n"
            name = names[-1]
        if name not in names:  # only files the ring wrote: no path traversal
            return 404, "text/plain; charset=utf-8", b"no such image\n"
        try:
            data = await asyncio.to_thread(Path(self._images.directory, name).read_bytes)
        except OSError:
            return 404, "text/plain; charset=utf-8", b"image was just rotated out\n"
        return 200, "image/jpeg", data


def _text(code: int, message: str) -> tuple[int, str, bytes, bool]:
    return code, "text/plain; charset=utf-8", message.encode(), False
