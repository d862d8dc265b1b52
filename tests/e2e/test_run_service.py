"""`chase run` as a process against `chase mock` as a process, as an operator or systemd runs them.

Real time on loopback UDP. The flights start the mock while the service starts (as after a
companion reboot: the autopilot already sends, its first datagrams may find no listener); the
start-up test starts it only once the service has stopped.
One flight starts with ``--auto``, the other with the operator commands (``chase arm``,
``takeoff``, ``chase``, ``status --json``) through the service's control socket.
A fake ``NOTIFY_SOCKET`` (an AF_UNIX datagram socket) records what the service tells systemd.
Every wait has a hard timeout; each test stays well under 40 s.
"""

from __future__ import annotations

import contextlib
import io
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

from support import QUICK_FLIGHT, ChaseProcess, free_udp_port

HARD_TIMEOUT_S = 35.0
STARTUP_S = 30.0  # to "connecting": python, numpy, scipy, piqp, pymavlink on a busy 2-core board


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
    extra = ["--auto"] if how == "auto" else []
    svc = _service(port, runs, sockets_dir, notify_path, *extra, "--set", f"service.on_sigterm={action}")
    mock = None
    try:
        # 1 Hz heartbeats like a real autopilot: mode and arming confirmations then take up to 1 s each
        mock = start_mock(port, "--scenario", "circle", "--heartbeat-hz", "1", *QUICK_FLIGHT[autopilot], autopilot=autopilot)
        svc.wait_line("connecting", STARTUP_S)
        svc.wait_line("ready", 15.0)
        if how == "auto":
            svc.wait_line("chasing", 20.0)
        else:
            res = _operator(sockets_dir, "arm")
            assert res.returncode == 0 and "done by the chase service" in res.stdout, res.stderr
            res = _operator(sockets_dir, "takeoff", "--alt", "2")  # returns once airborne (issue 9) ...
            assert res.returncode == 0 and "takeoff: airborne at" in res.stdout, res.stderr
            res = _operator(sockets_dir, "chase")  # ... so docs/sitl.md's `&& chase chase` is accepted at once
            assert res.returncode == 0, res.stderr
        time.sleep(1.0)  # chase a little in real time
        status = _operator(sockets_dir, "status", "--json")
        svc.proc.send_signal(signal.SIGTERM)
        rc = svc.proc.wait(timeout=HARD_TIMEOUT_S)  # a landing from 2 m, touchdown and disarm included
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


def _vehicle_status(port: int, sockets_dir: Path) -> dict:
    """`chase status --json` straight to the mock (no service answers any more): its end state.
    Run through `companion.cli.main` in this process: it only reads the vehicle, and a new
    interpreter (1-5 s on a loaded 2-core machine) only delayed the end of the test."""
    from companion import cli

    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        code = cli.main(["status", "--json", "--connect", f"udpin:127.0.0.1:{port}",
                         "--socket", str(sockets_dir / "none.sock"), "--timeout", "5"])
    assert code == 0, f"chase status exited {code}"
    return json.loads(out.getvalue())


def _service_status(sockets_dir: Path) -> dict | None:
    from companion.control import ControlClient, ControlError

    try:
        answer = ControlClient(str(sockets_dir / "ctl.sock")).request({"cmd": "status"}, 2.0)
    except ControlError:
        return None
    return answer.get("result") if answer.get("ok") else None


@pytest.mark.parametrize("autopilot, action, alt", [("px4", "land", "5"), ("ardupilot", "hold", "6")])
def test_sigterm_during_the_take_off_climb_lands_or_holds_the_mock(autopilot, action, alt, tmp_path, sockets_dir,
                                                                   notify_socket, start_mock):
    """Issue 8: this used to exit 0 within 1 s and leave the vehicle armed and climbing."""
    notify_path, _ = notify_socket
    port = free_udp_port()
    svc = _service(port, tmp_path / "runs", sockets_dir, notify_path, "--auto", "--alt", alt,
                   "--set", f"service.on_sigterm={action}")
    try:
        start_mock(port, "--scenario", "circle", "--heartbeat-hz", "2", *QUICK_FLIGHT[autopilot], autopilot=autopilot)
        svc.wait_line("connecting", STARTUP_S)
        svc.wait_line("ready", 15.0)
        deadline = time.monotonic() + 15.0
        while True:  # climbing: armed (the land detector says TAKEOFF), already off the ground
            st = _service_status(sockets_dir)
            if st and st["mission"] == "armed" and (st.get("height_above_home_m") or 0.0) > 0.5:
                break
            assert time.monotonic() < deadline and (st is None or st["mission"] in ("connected", "armed")), st
            time.sleep(0.05)
        svc.proc.send_signal(signal.SIGTERM)
        rc = svc.proc.wait(timeout=HARD_TIMEOUT_S)
        line = svc.wait_line("stopped in", 2.0)
        end = _vehicle_status(port, sockets_dir)
    finally:
        svc.kill()
    assert rc == 0, svc.stderr_text()
    if action == "land":
        assert "found taking_off: land+waited" in line, line
        assert not end["armed"] and end["landed_state"] == "on_ground", end
    else:
        assert "found taking_off: hold" in line, line
        assert end["armed"] and end["mode"] == "LOITER" and end["landed_state"] == "in_air", end
        assert abs(end["velocity_enu_m_s"][2]) < 0.3  # holding, not climbing on to 6 m


def test_sigterm_during_start_up_exits_cleanly_and_leaves_the_mock_untouched(tmp_path, sockets_dir, notify_socket,
                                                                            start_mock):
    """Issue 8: a signal in the first seconds of start-up used to kill the process without cleanup."""
    notify_path, _ = notify_socket
    port = free_udp_port()
    runs = tmp_path / "runs"
    # The early stop runs beside the late one (its own port and control socket): the two wait in
    # real time, not on each other.
    early = _service(free_udp_port(), runs / "early", sockets_dir, notify_path, "--auto",
                     "--set", f"service.control_socket={sockets_dir / 'early.sock'}")
    svc = _service(port, runs / "late", sockets_dir, notify_path, "--auto")
    try:
        time.sleep(1.0)  # interpreter up, imports under way
        early.proc.send_signal(signal.SIGTERM)
        try:
            rc_early = early.proc.wait(timeout=15.0)
        finally:
            early.kill()
        # Before the handlers (~0.7 s) nothing exists to clean up; after them the stop is clean.
        assert rc_early == 0 or (rc_early == -signal.SIGTERM and not (runs / "early").exists()), early.stderr_text()
        svc.wait_line("connecting", STARTUP_S)  # the link is open, the vehicle not yet heard
        svc.proc.send_signal(signal.SIGTERM)
        rc = svc.proc.wait(timeout=10.0)
        line = svc.wait_line("stopped before", 2.0)
        start_mock(port, "--scenario", "circle", autopilot="px4")
        end = _vehicle_status(port, sockets_dir)
    finally:
        svc.kill()
    assert rc == 0 and "the vehicle was ready" in line, svc.stderr_text()
    assert not end["armed"]  # --auto never got to arm it
    # A start that never reached a ready vehicle leaves no run folder behind (issue 13).
    assert not (runs / "late").exists() or not list((runs / "late").iterdir())


def _run_once(args: list[str], timeout_s: float = 20.0) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "companion.cli", "run", *args], capture_output=True, text=True,
                          timeout=timeout_s)


@pytest.mark.cpu_only  # no vehicle: a process start and its exit code
def test_run_with_a_bad_connection_string_is_a_one_line_usage_error(tmp_path):
    res = _run_once(["--connect", "udp:nowhere", "--set", f"log.runs_dir={tmp_path}"])
    assert res.returncode == 2
    assert len(res.stderr.strip().splitlines()) == 1 and "udp:nowhere" in res.stderr
    assert list(tmp_path.iterdir()) == []  # no run folder: nothing happened


@pytest.mark.cpu_only  # no vehicle: a process start and its exit code
def test_run_with_a_bad_config_is_a_one_line_usage_error(tmp_path):
    res = _run_once(["--set", "planner.mpc.horizon=twenty", "--set", f"log.runs_dir={tmp_path}"])
    assert res.returncode == 2
    assert res.stderr.strip().splitlines() == [res.stderr.strip()] and "planner.mpc.horizon" in res.stderr


@pytest.mark.cpu_only  # no vehicle: a process start and its exit code
def test_run_against_an_unreachable_vehicle_times_out_with_a_clear_message(tmp_path):
    port = free_udp_port()  # nobody sends there
    # --timeout 1.5 is honoured: _run_once's own 20 s limit would fail the test if it waited 60 s.
    res = _run_once(["--connect", f"udpin:127.0.0.1:{port}", "--timeout", "1.5", "--set", f"log.runs_dir={tmp_path}"])
    assert res.returncode == 1
    assert len(res.stderr.strip().splitlines()) == 1 and "heartbeat" in res.stderr
    assert list(tmp_path.iterdir()) == []  # a failed start leaves no run folder (issue 13)


def test_run_with_the_mavsdk_adapter_chases_the_mock_px4_and_sigterm_lands(tmp_path, sockets_dir, notify_socket,
                                                                           start_mock):
    """Issue 9: ``chase run --api mavsdk`` (MAVSDK owns the vehicle's port, the car has its own)."""
    notify_path, _ = notify_socket
    port, car_port = free_udp_port(), free_udp_port()
    runs = tmp_path / "runs"
    svc = _service(port, runs, sockets_dir, notify_path, "--api", "mavsdk", "--autopilot", "px4",
                   "--target", f"udpin:127.0.0.1:{car_port}", "--auto", "--set", "service.on_sigterm=land")
    try:
        start_mock(port, "--scenario", "circle", "--heartbeat-hz", "1", "--car", f"udpout:127.0.0.1:{car_port}",
                   *QUICK_FLIGHT["px4"])
        svc.wait_line("connecting", STARTUP_S)
        svc.wait_line("ready", 20.0)
        svc.wait_line("chasing", 25.0)
        deadline = time.monotonic() + 10.0
        while True:  # the car's FOLLOW_TARGET needs the origin (GPS_GLOBAL_ORIGIN through MAVSDK)
            st = _service_status(sockets_dir) or {}  # polled in this process; the status below is a command
            if st.get("target_freshness") == "fresh" or time.monotonic() > deadline:
                break
            time.sleep(0.2)
        time.sleep(1.0)  # chase a little in real time
        status = _operator(sockets_dir, "status", "--json")
        svc.proc.send_signal(signal.SIGTERM)
        rc = svc.proc.wait(timeout=HARD_TIMEOUT_S)
        line = svc.wait_line("stopped in", 2.0)
        end = _vehicle_status(port, sockets_dir)
    finally:
        svc.kill()
    assert rc == 0, svc.stderr_text()
    assert status.returncode == 0, status.stderr
    st = json.loads(status.stdout)
    assert st["mission"] == "chasing" and st["in_control"] and st["mode"] == "OFFBOARD", st
    assert st["target_freshness"] == "fresh" and st["landed_state"] == "in_air", st
    assert st["position_enu_m"][2] > 1.0 and st["setpoints_sent"] > 20
    assert "land+waited" in line and "stopped in connected" in line, line
    assert not end["armed"] and end["landed_state"] == "on_ground", end
    (run,) = list(runs.iterdir())
    summary = json.loads((run / "summary.json").read_text())
    assert summary["final"] is True and summary["safety"]["gate_rejections"] == 0


@pytest.mark.cpu_only  # no vehicle: a process start and its exit code
def test_run_with_the_mavsdk_adapter_and_no_car_link_is_a_one_line_config_error(tmp_path):
    for extra in ([], ["--autopilot", "ardupilot", "--target", "udpin:127.0.0.1:14541"]):
        res = _run_once(["--api", "mavsdk", *extra, "--set", f"log.runs_dir={tmp_path}"])
        assert res.returncode == 2, res.stderr
        assert len(res.stderr.strip().splitlines()) == 1 and "link." in res.stderr
    assert list(tmp_path.iterdir()) == []
