"""Shared test support: a free UDP port, and `chase` run as a process whose stdout lines are queued.

Importable as ``support`` from every test directory: tests/conftest.py puts tests/ on sys.path.
"""

from __future__ import annotations

import os
import queue
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time

# The landings of the companion's e2e flights (the service's SIGTERM landing, the operator's `chase land`
# through the service, the MAVSDK adapter's contract), as `chase mock` arguments: the fastest descent
# inside the autopilots' own parameter ranges (PX4 MPC_LAND_SPEED up to MPC_Z_VEL_MAX_DN = 1.5 m/s,
# stock 0.7; ArduCopter LAND_SPEED 30..200 cm/s, stock 50) and PX4's disarm 0.5 s after touchdown
# (COM_DISARM_LAND, stock 2 s; ArduCopter disarms at touchdown in LAND). Those tests check that the
# vehicle lands and disarms, not how fast: a landing from 2 m took ~5 s of real time at the stock
# values. The tests of the mock itself (tests/e2e/test_mock_*.py) keep the stock values.
QUICK_LANDING = {
    "px4": ("--param", "MPC_LAND_SPEED=1.5", "--param", "COM_DISARM_LAND=0.5"),
    "ardupilot": ("--param", "LAND_SPEED=150"),
}
# And the take-offs of the same flights: PX4's climb at MPC_TKO_SPEED 3 m/s (stock 1.5; its range ends
# at MPC_Z_VEL_MAX_UP 3): from `takeoff` to airborne at 2 m 2.43 -> 1.23 s, at 5 m 4.35 -> 2.62 s of
# simulated time (sitl_mock.world.MockWorld + companion.sim_ports.SimAutopilot on a SimClock, seed 1,
# docs/RESULTS.md "Test time, fourth pass"). ArduCopter's WPNAV_SPEED_UP 500 (stock 250 cm/s) was no
# faster (2.18 -> 2.26 s at 2 m): its take-off stays stock.
QUICK_FLIGHT = {
    "px4": ("--param", "MPC_TKO_SPEED=3", *QUICK_LANDING["px4"]),
    "ardupilot": QUICK_LANDING["ardupilot"],
}


def free_udp_port() -> int:
    """A loopback UDP port the OS says is free right now (for whoever binds it next)."""
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    return port


class ChaseProcess:
    """``python -m companion.cli ARGS`` as a process: stdout lines are queued by a thread, stderr goes to a file.

    ``wait_line(text, timeout_s)`` returns the next line containing ``text`` (AssertionError if none);
    ``stop()`` sends SIGTERM, then SIGKILL after ``STOP_GRACE_S``.
    """

    STOP_GRACE_S = 5.0

    def __init__(self, args: list[str], env: dict[str, str]) -> None:
        # stderr goes to a file: a full pipe would block the process.
        self.stderr = tempfile.TemporaryFile(mode="w+")
        self.command = args[0]  # "run", "mock", ...
        self.proc = subprocess.Popen([sys.executable, "-m", "companion.cli", *args], stdout=subprocess.PIPE,
                                     stderr=self.stderr, text=True, env=env, start_new_session=True)
        self.lines: queue.Queue[str] = queue.Queue()
        self.seen: list[str] = []  # the lines read so far
        threading.Thread(target=self._read, daemon=True).start()

    def _read(self) -> None:
        for line in self.proc.stdout:
            self.lines.put(line.rstrip("\n"))

    def next_line_with(self, text: str, timeout_s: float) -> str | None:
        """The next stdout line containing ``text``; None once the process has exited or ``timeout_s`` is up."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            try:
                line = self.lines.get(timeout=0.1)
            except queue.Empty:
                if self.proc.poll() is not None:
                    return None
                continue
            self.seen.append(line)
            if text in line:
                return line
        return None

    def wait_line(self, text: str, timeout_s: float) -> str:
        line = self.next_line_with(text, timeout_s)
        if line is None:
            raise AssertionError(self.no_line_message(text))
        return line

    def no_line_message(self, text: str) -> str:
        return f"no {text!r} from chase {self.command}; stdout {self.seen}; stderr {self.stderr_text()}"

    def stderr_text(self) -> str:
        self.stderr.seek(0)
        return self.stderr.read()

    def stop(self) -> int:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
            try:
                self.proc.wait(timeout=self.STOP_GRACE_S)
            except subprocess.TimeoutExpired:
                os.killpg(self.proc.pid, signal.SIGKILL)
                self.proc.wait(timeout=5.0)
        return self.proc.returncode

    def kill(self) -> None:
        if self.proc.poll() is None:
            os.killpg(self.proc.pid, signal.SIGKILL)
            self.proc.wait(timeout=5.0)
