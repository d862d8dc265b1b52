"""systemd's sd_notify protocol, written by hand (DESIGN.md §5 "systemd"; no dependency).

A service of ``Type=notify`` tells systemd it is ready (``READY=1``), alive (``WATCHDOG=1``,
at least once per ``WatchdogSec``), what it is doing (``STATUS=...``) and that it is stopping
(``STOPPING=1``), by sending newline-separated ``KEY=VALUE`` assignments in one datagram to the
AF_UNIX socket named by ``$NOTIFY_SOCKET`` (a path, or ``@name`` for the abstract namespace).
Outside systemd the variable is unset and every call is a no-op, so the same `chase run` works
from a terminal. A failed send is logged once and never raised: telling systemd about the
flight must not be what stops it.
"""

from __future__ import annotations

import logging
import os
import socket
from typing import Mapping

_log = logging.getLogger("companion")


class Notifier:
    """Sends sd_notify datagrams when running under systemd.

    Parameters
    ----------
    environ : mapping, optional
        Where to read ``NOTIFY_SOCKET``, ``WATCHDOG_USEC`` and ``WATCHDOG_PID`` (default
        ``os.environ``).
    pid : int, optional
        This process's id, compared with ``WATCHDOG_PID`` (default ``os.getpid()``).

    Attributes
    ----------
    enabled : bool
        A usable ``NOTIFY_SOCKET`` was given.
    watchdog_interval_s : float or None
        systemd's ``WatchdogSec`` (from ``WATCHDOG_USEC``), None when no watchdog is asked of
        this process.
    """

    def __init__(self, environ: Mapping[str, str] | None = None, pid: int | None = None) -> None:
        env = os.environ if environ is None else environ
        self._address = _address(env.get("NOTIFY_SOCKET", ""))
        self.enabled = self._address is not None
        self.watchdog_interval_s = _watchdog_interval_s(env, os.getpid() if pid is None else pid)
        self._sock: socket.socket | None = None
        self._warned = False
        self._last_status: str | None = None
        self._last_watchdog_s: float | None = None

    @property
    def watchdog_enabled(self) -> bool:
        return self.enabled and self.watchdog_interval_s is not None

    def notify(self, **fields: object) -> bool:
        """Send one datagram of ``KEY=VALUE`` lines; True if it was sent."""
        if not self.enabled:
            return False
        lines = [f"{key}={_one_line(str(value))}" for key, value in fields.items()]
        return self._send("\n".join(lines).encode("utf-8"))

    def ready(self, status: str | None = None) -> bool:
        """``READY=1`` (once the link is up), optionally with a STATUS line."""
        if status is None:
            return self.notify(READY=1)
        self._last_status = status
        return self.notify(READY=1, STATUS=status)

    def status(self, text: str) -> bool:
        """``STATUS=text``, sent only when it differs from the last one (call it every cycle)."""
        if text == self._last_status:
            return False
        self._last_status = text
        return self.notify(STATUS=text)

    def watchdog(self, now_s: float | None = None) -> bool:
        """``WATCHDOG=1`` after a healthy cycle, when systemd asked for a watchdog.

        With ``now_s`` (the run's clock, s) pings closer than a quarter of the watchdog
        interval are skipped: a 50 Hz loop need not send 50 datagrams a second to a 2 s timer.
        """
        if not self.watchdog_enabled:
            return False
        if now_s is not None and self._last_watchdog_s is not None:
            if now_s - self._last_watchdog_s < self.watchdog_interval_s / 4.0:
                return False
        sent = self.notify(WATCHDOG=1)
        if sent and now_s is not None:
            self._last_watchdog_s = now_s
        return sent

    def stopping(self, status: str | None = None) -> bool:
        """``STOPPING=1`` when shutting down (SIGTERM), optionally with a STATUS line."""
        if status is None:
            return self.notify(STOPPING=1)
        return self.notify(STOPPING=1, STATUS=status)

    def close(self) -> None:
        if self._sock is not None:
            self._sock.close()
            self._sock = None

    def __enter__(self) -> "Notifier":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _send(self, payload: bytes) -> bool:
        try:
            if self._sock is None:
                self._sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM | socket.SOCK_CLOEXEC)
            # Never block the loop: if nobody reads the socket, the message is dropped.
            self._sock.sendto(payload, socket.MSG_DONTWAIT, self._address)
            return True
        except OSError as exc:
            if not self._warned:
                _log.warning("sd_notify to %r failed: %s (further failures not logged)", self._address, exc)
                self._warned = True
            return False


def _address(value: str) -> str | bytes | None:
    # systemd passes an absolute path or "@name" (abstract namespace: a leading NUL byte).
    if value.startswith("@") and len(value) > 1:
        return b"\0" + value[1:].encode("utf-8")
    if value.startswith("/"):
        return value
    if value:
        _log.warning("NOTIFY_SOCKET=%r is neither an absolute path nor @abstract: ignored", value)
    return None


def _watchdog_interval_s(env: Mapping[str, str], pid: int) -> float | None:
    usec = env.get("WATCHDOG_USEC", "")
    if not usec:
        return None
    watchdog_pid = env.get("WATCHDOG_PID", "")
    if watchdog_pid and watchdog_pid != str(pid):
        return None  # the watchdog is meant for another process (e.g. our parent)
    try:
        value = int(usec)
    except ValueError:
        _log.warning("WATCHDOG_USEC=%r is not an integer: watchdog off", usec)
        return None
    return value / 1e6 if value > 0 else None


def _one_line(text: str) -> str:
    # A newline would start a new assignment: systemd would read the rest as another KEY=VALUE.
    return " ".join(text.splitlines())
