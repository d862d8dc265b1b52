"""`chase run` as a process against `chase mock` as a process, as an operator or systemd runs them.

Real time on loopback UDP: the service listens (udpin) before the mock starts sending to it.
One flight starts with ``--auto``, the other with the operator commands (``chase arm``,
``takeoff``, ``chase``, ``status --json``) through the service's control socket.
A fake ``NOTIFY_SOCKET`` (an AF_UNIX datagram socket) records what the service tells systemd.
Every wait has a hard timeout; each test stays well under 40 s.
"""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import pytest

from support import ChaseProcess, free_udp_port

HARD_TIMEOUT_S = 35.0


class Service(ChaseProcess):
    """A running `chase run`; stdout lines are queued, stderr goes to a file."""

    def __init__(self, args: list[str], env: dict[str, str]) -> None:
        super().__init__(["run", *args], env)


@pytest.fixture
def sockets_dir():
    # AF_UNIX paths must stay under 108 bytes: pytest's tmp_path can be longer.
    with tempfile.TemporaryDirectory(prefix="chase-e2e-") as d:
        yield Path(d)


class FakeSystemd:
    """Reads sd_notify datagrams as they come, like systemd (a full queue would block the sender)."""

    def __init__(self, path: Path) -> None:
        self.sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
        self.sock.bind(str(path))
        self.sock.settimeout(0.1)
        self.messages: list[str] = []
        self.arrivals: list[float] = []  # time.monotonic() of each message
        self._stop = False
        self._thread = threading.Thread(target=self._read, daemon=True)
        self._thread.start()

    def _read(self) -> None:
        while not self._stop:
            try:
                self.messages.append(self.sock.recv(4096).decode())
                self.arrivals.append(time.monotonic())
            except socket.timeout:
                continue
            except OSError:
                return

    def close(self) -> None:
        self._stop = True
        self._thread.join(timeout=1.0)
        self.sock.close()


@pytest.fixture
def notify_socket(sockets_dir):
    path = sockets_dir / "notify.sock"
    fake = FakeSystemd(path)
    yield path, fake
    fake.close()


def _service(port, runs, sockets_dir, notify_path, *extra) -> Service:
    env = dict(os.environ, PYTHONUNBUFFERED="1", NOTIFY_SOCKET=str(notify_path), WATCHDOG_USEC="2000000")
    env.pop("WATCHDOG_PID", None)
    return Service(["--connect", f"udpin:127.0.0.1:{port}", "--timeout", "15",
                    "--set", f"log.runs_dir={runs}", "--set", f"service.control_socket={sockets_dir / 'ctl.sock'}",
                    *extra], env)


def _operator(sockets_dir, *args) -> subprocess.CompletedProcess:
    """`chase ARGS --socket ...`: an operator command to the running service."""
    return subprocess.run([sys.executable, "-m", "companion.cli", *args, "--socket", str(sockets_dir / "ctl.sock")],
                          capture_output=True, text=True, timeout=15.0)


@pytest.mark.parametrize("autopilot, how, action, stopped_in", [
    ("px4", "auto", "land", "connected"),  # run --auto; SIGTERM lands, the autopilot disarms
    ("ardupilot", "commands", "hold", "airborne"),  # chase arm/takeoff/chase; SIGTERM holds (LOITER)
])
def test_run_chases_the_mock_and_sigterm_ends_landed_or_holding(autopilot, how, action, stopped_in, tmp_path,
                                                                sockets_dir, notify_socket, start_mock):
    notify_path, notify = notify_socket
    port = free_udp_port()
    runs = tmp_path / "runs"
    t0 = time.monotonic()
    extra = ["--auto"] if how == "auto" else []
    svc = _service(port, runs, sockets_dir, notify_path, *extra, "--set", f"service.on_sigterm={action}")
    mock = None
    try:
        svc.wait_line("connecting", 10.0)
        # 1 Hz heartbeats like a real autopilot: mode and arming confirmations then take up to 1 s each
        mock = start_mock(port, "--scenario", "circle", "--heartbeat-hz", "1", autopilot=autopilot)
        svc.wait_line("ready", 15.0)
        if how == "auto":
            svc.wait_line("chasing", 20.0)
        else:
            for cmd in (["arm"], ["takeoff", "--alt", "2"]):
                res = _operator(sockets_dir, *cmd)
                assert res.returncode == 0 and "done by the chase service" in res.stdout, res.stderr
            deadline = time.monotonic() + 15.0
            while (res := _operator(sockets_dir, "chase")).returncode != 0:  # refused until airborne
                assert "cannot chase" in res.stderr and time.monotonic() < deadline, res.stderr
                time.sleep(0.5)
        time.sleep(1.0)  # chase a little in real time
        status = _operator(sockets_dir, "status", "--json")
        svc.proc.send_signal(signal.SIGTERM)
        rc = svc.proc.wait(timeout=max(1.0, HARD_TIMEOUT_S - (time.monotonic() - t0)))
        line = svc.wait_line("stopped in", 2.0)
    finally:
        svc.kill()
        if mock is not None:
            mock.stop()
    assert rc == 0, svc.stderr_text()
    assert status.returncode == 0, status.stderr
    st = json.loads(status.stdout)
    assert st["mission"] == "chasing" and st["armed"] and st["target_freshness"] == "fresh" and st["landed_state"] == "in_air"
    assert f"stopped in {stopped_in}" in line
    (run,) = list(runs.iterdir())
    assert {p.name for p in run.iterdir()} == {"cycles.csv", "config.yaml", "flight.tlog", "summary.json"}
    summary = json.loads((run / "summary.json").read_text())
    assert summary["final"] is True and summary["run"]["mission"] == stopped_in and summary["logs"]["log_error"] == ""
    assert summary["loop"]["setpoints_sent"] > 20 and "codec" in summary["link"]
    # The link's own counters (peer lock) and the gate's: a clean chase rejected nothing.
    assert summary["link"]["connection"]["locked_peer"].startswith("127.0.0.1:")
    assert summary["safety"]["gate_rejections"] == 0 and summary["safety"]["failsafe_cause"] in ("", None)
    assert st["logging"] == "ok" and st["log_error"] is None
    rows = (run / "cycles.csv").read_text().splitlines()
    assert len(rows) > 50 and rows[-1].count(",") == rows[0].count(",")  # complete, flushed
    assert any(",chasing," in r for r in rows)
    msgs = list(notify.messages)
    assert any("READY=1" in m for m in msgs)
    assert any("WATCHDOG=1" in m for m in msgs)
    assert any("STATUS=chasing" in m for m in msgs)
    assert any("STOPPING=1" in m for m in msgs)
    # WatchdogSec=2: fed all the way from READY to STOPPING, through take-off and the offboard
    # switch (counted, not timed: the pacing itself is tested on a simulated clock in
    # tests/unit/test_loop.py and tests/unit/test_notify.py).
    ready = next(i for i, m in enumerate(msgs) if "READY=1" in m)
    chasing = next(i for i, m in enumerate(msgs) if "STATUS=chasing" in m)
    stopping = next(i for i, m in enumerate(msgs) if "STOPPING=1" in m)
    assert ready < chasing < stopping
    assert sum("WATCHDOG=1" in m for m in msgs[ready:chasing]) >= 2  # take-off and offboard entry
    assert sum("WATCHDOG=1" in m for m in msgs[chasing:stopping]) >= 2  # the chase itself


def _run_once(args: list[str], timeout_s: float = 20.0) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "companion.cli", "run", *args], capture_output=True, text=True,
                          timeout=timeout_s)


def test_run_with_a_bad_connection_string_is_a_one_line_usage_error(tmp_path):
    res = _run_once(["--connect", "udp:nowhere", "--set", f"log.runs_dir={tmp_path}"])
    assert res.returncode == 2
    assert len(res.stderr.strip().splitlines()) == 1 and "udp:nowhere" in res.stderr
    assert list(tmp_path.iterdir()) == []  # no run folder: nothing happened


def test_run_with_a_bad_config_is_a_one_line_usage_error(tmp_path):
    res = _run_once(["--set", "planner.mpc.horizon=twenty", "--set", f"log.runs_dir={tmp_path}"])
    assert res.returncode == 2
    assert res.stderr.strip().splitlines() == [res.stderr.strip()] and "planner.mpc.horizon" in res.stderr


def test_run_against_an_unreachable_vehicle_times_out_with_a_clear_message(tmp_path):
    port = free_udp_port()  # nobody sends there
    # --timeout 1.5 is honoured: _run_once's own 20 s limit would fail the test if it waited 60 s.
    res = _run_once(["--connect", f"udpin:127.0.0.1:{port}", "--timeout", "1.5", "--set", f"log.runs_dir={tmp_path}"])
    assert res.returncode == 1
    assert len(res.stderr.strip().splitlines()) == 1 and "heartbeat" in res.stderr
    assert list(tmp_path.iterdir()) == []  # a failed start leaves no run folder (issue 13)
