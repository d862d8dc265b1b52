"""Shared e2e fixtures: `chase mock` as a real process on loopback, killed reliably.

The client binds its UDP port first (port 0: the OS picks a free one), then the mock is told
to send there (``udpout``), like PX4 SITL and a companion on 14540. Every wait is bounded.
"""

from __future__ import annotations

import os
import queue
import signal
import subprocess
import sys
import tempfile
import threading
import time

import pytest

STARTUP_TIMEOUT_S = 15.0


class MockProcess:
    """A running `chase mock`; ``stop()`` sends SIGTERM, then SIGKILL after a grace period."""

    def __init__(self, args: list[str]) -> None:
        env = dict(os.environ, PYTHONUNBUFFERED="1")
        # stderr goes to a file: a full pipe would block the mock.
        self.stderr = tempfile.TemporaryFile(mode="w+")
        self.proc = subprocess.Popen([sys.executable, "-m", "companion.cli", "mock", *args],
                                     stdout=subprocess.PIPE, stderr=self.stderr, text=True, env=env,
                                     start_new_session=True)
        self.lines: queue.Queue[str] = queue.Queue()
        threading.Thread(target=self._read_stdout, daemon=True).start()
        self.up_line = self._wait_up()

    def _read_stdout(self) -> None:
        for line in self.proc.stdout:
            self.lines.put(line.rstrip("\n"))

    def _wait_up(self) -> str:
        deadline = time.monotonic() + STARTUP_TIMEOUT_S
        while time.monotonic() < deadline:
            try:
                line = self.lines.get(timeout=0.1)
            except queue.Empty:
                if self.proc.poll() is not None:
                    self.stderr.seek(0)
                    raise RuntimeError(f"chase mock exited {self.proc.returncode}: {self.stderr.read()}")
                continue
            if "up:" in line:
                return line
        self.stop()
        raise RuntimeError("chase mock did not come up in time")

    def stderr_text(self) -> str:
        self.stderr.seek(0)
        return self.stderr.read()

    def stop(self) -> int:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
            try:
                self.proc.wait(timeout=5.0)
            except subprocess.TimeoutExpired:
                os.killpg(self.proc.pid, signal.SIGKILL)
                self.proc.wait(timeout=5.0)
        return self.proc.returncode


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
