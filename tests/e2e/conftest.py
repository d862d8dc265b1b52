"""Shared e2e fixtures: `chase mock` as a real process on loopback, killed reliably.

The client binds its UDP port first (port 0: the OS picks a free one), then the mock is told
to send there (``udpout``), like PX4 SITL and a companion on 14540. Every wait is bounded.
"""

from __future__ import annotations

import os

import pytest

from support import ChaseProcess

STARTUP_TIMEOUT_S = 15.0


class MockProcess(ChaseProcess):
    """A running `chase mock`; ``stop()`` sends SIGTERM, then SIGKILL after a grace period."""

    def __init__(self, args: list[str]) -> None:
        super().__init__(["mock", *args], dict(os.environ, PYTHONUNBUFFERED="1"))
        self.up_line = self._wait_up()

    def _wait_up(self) -> str:
        line = self.next_line_with("up:", STARTUP_TIMEOUT_S)
        if line is not None:
            return line
        if self.proc.poll() is not None:
            raise RuntimeError(f"chase mock exited {self.proc.returncode}: {self.stderr_text()}")
        self.stop()
        raise RuntimeError("chase mock did not come up in time")


@pytest.fixture
def start_mock():
    """Factory: ``start_mock(port, *extra_args, autopilot="px4")`` -> MockProcess (stopped at teardown)."""
    procs: list[MockProcess] = []

    def _start(port: int, *extra: str, autopilot: str = "px4") -> MockProcess:
        p = MockProcess(["--autopilot", autopilot, "--vehicle", f"udpout:127.0.0.1:{port}",
                         "--heartbeat-hz", "5", "--ready-after", "0.5", *extra])
        procs.append(p)
        return p

    _start.processes = procs
    yield _start
    for p in procs:
        p.stop()
