"""The systemd notify protocol (sd_notify(3)) without libsystemd.

systemd passes ``$NOTIFY_SOCKET``: a filesystem path or, starting with ``@``,
an abstract-namespace AF_UNIX address. Every message is one datagram of
newline-separated ``KEY=value`` assignments (READY=1, STATUS=..., WATCHDOG=1,
STOPPING=1, EXTEND_TIMEOUT_USEC=...). Outside systemd the variable is unset and
every call does nothing, so the service runs the same from a shell.

A datagram to a local socket never blocks for long; the socket is non-blocking
anyway so that a stalled manager can never stall the event loop: a message that
cannot be sent is logged once (and once when sending works again) and dropped.
"""

from __future__ import annotations

import logging
import os
import socket
from collections.abc import Mapping

log = logging.getLogger(__name__)


def socket_address(value: str) -> str | bytes:
    """The address to ``sendto`` for a ``$NOTIFY_SOCKET`` value ('@name' is abstract)."""
    if value.startswith("@"):
        return b"\0" + value[1:].encode()
    return value


class SystemdNotifier:
    """Sends notify messages to the service manager when there is one."""

    def __init__(self, notify_socket: str | None = None, environ: Mapping[str, str] | None = None) -> None:
        env = os.environ if environ is None else environ
        self._address_text = notify_socket if notify_socket is not None else env.get("NOTIFY_SOCKET", "")
        self._watchdog_usec = _watchdog_usec(env)
        self._sock: socket.socket | None = None
        self._failing = False
        if self._address_text and not (self._address_text.startswith(("/", "@"))):
            log.warning("NOTIFY_SOCKET=%r is neither a path nor an abstract '@' address; not notifying systemd",
                        self._address_text)
            self._address_text = ""

    @property
    def enabled(self) -> bool:
        return bool(self._address_text)

    @property
    def watchdog_interval_s(self) -> float | None:
        """How often to send WATCHDOG=1 (half of ``WatchdogSec=``), or None without a watchdog."""
        return None if self._watchdog_usec is None else self._watchdog_usec / 2e6

    def notify(self, **fields: object) -> bool:
        """Send one message, e.g. ``notify(READY=1, STATUS="ready")``; True when it was sent."""
        if not self.enabled:
            return False
        payload = "\n".join(f"{key}={_one_line(value)}" for key, value in fields.items()).encode()
        try:
            if self._sock is None:
                self._sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM | socket.SOCK_CLOEXEC)
                self._sock.setblocking(False)
            self._sock.sendto(payload, socket_address(self._address_text))
        except OSError as exc:
            if not self._failing:
                log.warning("cannot notify systemd at %s: %s (further failures are not logged)",
                            self._address_text, exc)
                self._failing = True
            return False
        if self._failing:
            log.info("notifying systemd at %s works again", self._address_text)
            self._failing = False
        return True

    def ready(self, status: str) -> bool:
        return self.notify(READY=1, STATUS=status)

    def status(self, status: str) -> bool:
        return self.notify(STATUS=status)

    def watchdog(self) -> bool:
        return self.notify(WATCHDOG=1)

    def extend_timeout(self, seconds: float, status: str | None = None) -> bool:
        """Ask for more start-up (or shutdown) time, e.g. while a model loads."""
        fields: dict[str, object] = {"EXTEND_TIMEOUT_USEC": int(seconds * 1e6)}
        if status is not None:
            fields["STATUS"] = status
        return self.notify(**fields)

    def stopping(self, status: str = "shutting down") -> bool:
        return self.notify(STOPPING=1, STATUS=status)

    def close(self) -> None:
        if self._sock is not None:
            self._sock.close()
            self._sock = None


def _one_line(value: object) -> str:
    # A newline would start a new assignment in the datagram.
    return str(value).replace("\n", " ")


def _watchdog_usec(env: Mapping[str, str]) -> int | None:
    """``$WATCHDOG_USEC`` when it is meant for this process (``$WATCHDOG_PID`` unset or ours)."""
    raw = env.get("WATCHDOG_USEC", "")
    pid = env.get("WATCHDOG_PID", "")
    if not raw:
        return None
    if pid and pid != str(os.getpid()):
        return None
    try:
        usec = int(raw)
    except ValueError:
        log.warning("WATCHDOG_USEC=%r is not an integer; no watchdog pings", raw)
        return None
    return usec if usec > 0 else None
