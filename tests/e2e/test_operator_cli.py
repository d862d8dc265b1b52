"""Acceptance: an operator at a shell flies `chase mock` with the operator commands (issue 5).

`chase mock` runs as a process; every `chase ...` command is its own process, as a user types
it. Without a service the commands talk to the vehicle themselves; with `chase run` running
they go through its control socket. Bad input is one line on stderr, the right exit code, and
nothing sent to the vehicle. Every wait is bounded.
"""

from __future__ import annotations

import contextlib
import io
import json
import os
import socket
import subprocess
import sys
import tempfile
import time
from concurrent.futures import ThreadPoolExecutor
from unittest import mock

import pytest

from companion import cli

from support import QUICK_FLIGHT, ChaseProcess, free_udp_port

CMD_TIMEOUT_S = 25.0
ANALYSIS_TIMEOUT_S = 60.0  # `chase plot` and `chase replay` of a run folder, side by side
COMMAND_LONG_ID = 76


@pytest.fixture
def shell():
    """``shell(*args)`` runs one `chase` command -> CompletedProcess; no service can be found by accident."""
    folder = tempfile.mkdtemp(prefix="e2eop", dir="/tmp")
    env = dict(os.environ, PYTHONUNBUFFERED="1", XDG_RUNTIME_DIR=folder)

    def run(*args: str, timeout_s: float = CMD_TIMEOUT_S) -> subprocess.CompletedProcess:
        return subprocess.run([sys.executable, "-m", "companion.cli", *args], capture_output=True, text=True,
                              env=env, timeout=timeout_s)

    run.folder = folder
    run.env = env
    yield run
    subprocess.run(["rm", "-rf", folder], check=False)


def _ok(proc: subprocess.CompletedProcess) -> str:
    assert proc.returncode == 0, f"exit {proc.returncode}: {proc.stderr}"
    return proc.stdout


def _status(shell, *args: str) -> dict:
    out = _ok(shell("status", "--json", *args)).strip().splitlines()
    assert len(out) == 1, out  # one JSON object, one line
    return json.loads(out[0])


def _status_in_process(shell, *args: str) -> dict:
    """`chase status --json ARGS` through the same `companion.cli.main`, without a new interpreter."""
    out = io.StringIO()
    with mock.patch.dict(os.environ, shell.env), contextlib.redirect_stdout(out):
        code = cli.main(["status", "--json", *args])
    assert code == 0, f"chase status exited {code}"
    lines = out.getvalue().strip().splitlines()
    assert len(lines) == 1, lines  # one JSON object, one line
    return json.loads(lines[0])


def _wait_status(shell, args, cond, timeout_s: float, what: str) -> dict:
    """Poll the status until ``cond`` holds. The polls run `chase status` in this process: each
    command the operator types is still its own process, but a new interpreter per poll (0.5-1 s of
    CPU on a loaded 2-core machine) only delayed the vehicle it was waiting for."""
    end = time.monotonic() + timeout_s
    st: dict = {}
    while time.monotonic() < end:
        st = _status_in_process(shell, *args)
        if cond(st):
            return st
        time.sleep(0.1)
    raise AssertionError(f"timed out after {timeout_s} s waiting for {what}; last status {st}")


@pytest.mark.parametrize("flavour", ["px4", "ardupilot"])
def test_operator_arms_takes_off_reads_status_and_lands_without_a_service(start_mock, shell, flavour):
    port = free_udp_port()
    # Climbs and descents take a third of the wall time; each operator command is a new process
    # (seconds to start on a loaded machine): the pre-flight auto-disarm must not beat them.
    disarm_param = "COM_DISARM_PRFLT" if flavour == "px4" else "DISARM_DELAY"
    start_mock(port, "--speedup", "3", "--param", f"{disarm_param}=60", *QUICK_FLIGHT[flavour], autopilot=flavour)
    conn = ["--connect", f"udpin:127.0.0.1:{port}", "--socket", os.path.join(shell.folder, "none.sock")]

    st = _status(shell, *conn)
    assert st["source"] == "vehicle" and st["connected"] and st["autopilot"] == flavour
    assert st["armed"] is False and st["mission"] is None and st["plan_status"] is None
    assert st["target_age_s"] is not None and st["target_age_s"] < 1.0  # the mock's car is on the same link

    out = _ok(shell("arm", *conn))
    assert out.startswith("arm: armed (mode ") and len(out.splitlines()) == 1
    assert out.strip().endswith(f"done directly over udpin:127.0.0.1:{port}")
    assert "takeoff: airborne at" in _ok(shell("takeoff", "--alt", "2", *conn))  # returns once up (issue 9)
    st = _wait_status(shell, conn, lambda s: s["position_enu_m"] and s["position_enu_m"][2] > 1.7, 20.0, "2 m")
    assert st["armed"] is True and st["landed_state"] in ("takeoff", "in_air")

    screen = _ok(shell("status", *conn))
    assert "armed      yes" in screen and "no service" in screen and len(screen.splitlines()) <= 12

    assert _ok(shell("land", *conn)).startswith("land: landing (mode ")
    # Landed: on the ground and disarmed by the autopilot at touchdown.
    st = _wait_status(shell, conn, lambda s: not s["armed"], 20.0, "touchdown and disarm")
    assert st["position_enu_m"][2] < 0.2


def _vehicle_listener():
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    s.setblocking(False)
    return s


def _received_msgids(s: socket.socket) -> list[int]:
    ids = []
    while True:
        try:
            data = s.recv(65536)
        except BlockingIOError:
            return ids
        if len(data) >= 10 and data[0] == 0xFD:  # MAVLink 2: msgid is bytes 7..9, little endian
            ids.append(data[7] | data[8] << 8 | data[9] << 16)


@pytest.mark.cpu_only  # no vehicle: process starts, exit codes, 1-1.5 s timeouts
def test_bad_input_is_one_line_with_the_right_exit_code_and_nothing_reaches_the_vehicle(shell):
    vehicle = _vehicle_listener()
    port = vehicle.getsockname()[1]
    out = ["--connect", f"udpout:127.0.0.1:{port}", "--socket", os.path.join(shell.folder, "none.sock")]
    cases = [
        (["fly", *out], 2, "invalid choice"),
        (["arm", "--connect", f"udpout:127.0.0.1:{port}:9", "--socket", out[3]], 2, "connection"),
        (["arm", "--connect", "bogus"], 2, "connection"),
        (["takeoff", "--alt", "-3", *out], 2, "--alt"),
        (["takeoff", *out], 2, "--alt"),
        (["arm", "--set", "planner.mpc.horizon=twenty", *out], 2, "planner.mpc.horizon"),
        (["arm", "--config", os.path.join(shell.folder, "missing.yaml"), *out], 2, "cannot read config"),
        (["chase", "--socket", out[3]], 1, "needs a running `chase run`"),
    ]
    # Each command is its own process, as typed; they run side by side (none reaches a vehicle),
    # so the test waits for the slowest start-up instead of the sum of eight.
    with ThreadPoolExecutor(len(cases)) as pool:
        results = list(pool.map(lambda case: shell(*case[0]), cases))
    for (argv, code, words), p in zip(cases, results):
        assert p.returncode == code, (argv, p.returncode, p.stderr)
        lines = p.stderr.strip().splitlines()
        assert len(lines) == 1 and lines[0].startswith("chase: error:") and words in lines[0], (argv, p.stderr)
        assert p.stdout == ""
    assert _received_msgids(vehicle) == []  # not even a heartbeat

    # Unreachable: a heartbeat goes out (udpout peers learn us that way), but no command. The status
    # waits on another port, beside it.
    with ThreadPoolExecutor(2) as pool:
        arm = pool.submit(shell, "arm", *out, "--timeout", "1.5")  # the shell's own time limit catches a hang
        status = pool.submit(shell, "status", "--connect", f"udpin:127.0.0.1:{free_udp_port()}", "--timeout", "1",
                             "--socket", out[3])
        p, q = arm.result(), status.result()
    assert p.returncode == 1, p.stderr
    assert p.stderr.strip() == (f"chase: error: no chase service on {out[3]} and no vehicle heard on "
                                f"udpout:127.0.0.1:{port} within 1.5 s "
                                "(is it running and sending to this port? check --connect, --socket)")
    assert COMMAND_LONG_ID not in _received_msgids(vehicle)
    assert q.returncode == 1 and "no vehicle heard" in q.stderr and q.stderr.count("\n") == 1
    assert f"no chase service on {out[3]}" in q.stderr  # issue 13: it names the socket it tried
    vehicle.close()


class ServiceProcess(ChaseProcess):
    """`chase run` as a process; lines of stdout in a queue; SIGTERM then SIGKILL to stop."""

    STOP_GRACE_S = 15.0

    def __init__(self, args: list[str], env: dict) -> None:
        super().__init__(["run", *args], env)

    def no_line_message(self, text: str) -> str:
        return f"chase run never printed {text!r} (exit {self.proc.poll()}): {self.stderr_text()[-2000:]}"


@pytest.fixture
def service(shell):
    procs: list[ServiceProcess] = []

    def start(*args: str) -> ServiceProcess:
        p = ServiceProcess(list(args), shell.env)
        procs.append(p)
        return p

    yield start
    for p in procs:
        p.stop()


# PX4 only here: the ArduPilot flavour of the same path passed too (12 s), but the e2e budget
# is shared; the direct test above flies both flavours.
@pytest.mark.parametrize("flavour", ["px4"])
def test_operator_commands_go_through_a_running_chase_run_service(start_mock, shell, service, flavour):
    port = free_udp_port()
    # As in the test above: the pre-flight auto-disarm (10 s) must not beat a command's start-up (at
    # machine load ~28 `chase takeoff` was refused "in state connected": the vehicle had disarmed).
    sock = os.path.join(shell.folder, "chase.sock")
    runs = os.path.join(shell.folder, "runs")
    run = service("--connect", f"udpin:127.0.0.1:{port}", "--timeout", "15", "--set", f"service.control_socket={sock}",
                  "--set", f"log.runs_dir={runs}", "--set", "service.on_sigterm=land")
    # The mock starts while the service does (its first datagrams may come before the service listens:
    # it keeps sending, as a real autopilot does).
    start_mock(port, "--param", "COM_DISARM_PRFLT=60", *QUICK_FLIGHT[flavour], autopilot=flavour)
    run.wait_line("chase run: ready", 20.0)
    # --connect points nowhere: a command that bypassed the service would fail.
    via = ["--socket", sock, "--connect", f"udpin:127.0.0.1:{free_udp_port()}", "--timeout", "1"]

    st = _wait_status(shell, via, lambda s: s.get("mission") == "connected", 10.0, "connected")
    assert st["source"] == "service" and st["autopilot"] == flavour and st["armed"] is False

    p = shell("takeoff", "--alt", "2", *via)  # refused by the service's mission: not armed yet
    assert p.returncode == 1 and "refused" in p.stderr and p.stderr.count("\n") == 1
    assert _ok(shell("arm", *via)).strip().endswith(f"done by the chase service on {sock}")
    assert "chase service" in _ok(shell("takeoff", "--alt", "2", *via))
    _wait_status(shell, via, lambda s: s["mission"] == "airborne" and s["position_enu_m"][2] > 1.7, 20.0, "airborne")

    _ok(shell("chase", "--socket", sock))
    st = _wait_status(shell, via, lambda s: s["mission"] == "chasing" and s["plan_status"] is not None, 10.0, "chasing")
    assert st["plan_status"] in ("optimal", "soft") and st["target_freshness"] == "fresh"
    screen = _ok(shell("status", *via))
    assert "chasing" in screen and "last plan" in screen

    assert "chase service" in _ok(shell("land", *via))
    _wait_status(shell, via, lambda s: s["mission"] == "landing", 5.0, "landing")
    assert run.stop() == 0
    assert not os.path.exists(sock)  # the service removed its socket
    folders = os.listdir(runs)
    assert len(folders) == 1 and os.path.getsize(os.path.join(runs, folders[0], "cycles.csv")) > 1000
    folder = os.path.join(runs, folders[0])

    # The run folder feeds the analysis commands. They read it side by side (plot writes only
    # chase.png, which replay does not read), each its own process; both are CPU-bound, so their
    # hang guard is ANALYSIS_TIMEOUT_S rather than an operator command's 25 s (at machine load 24-30
    # a replay beside a plot passed 25 s: testtime3, docs/RESULTS.md).
    with ThreadPoolExecutor(2) as pool:
        plot = pool.submit(shell, "plot", folder, timeout_s=ANALYSIS_TIMEOUT_S)
        replay = pool.submit(shell, "replay", folder, "--json", timeout_s=ANALYSIS_TIMEOUT_S)
        png, report_text = _ok(plot.result()).strip(), _ok(replay.result())
    assert png == os.path.join(folder, "chase.png") and os.path.getsize(png) > 20_000
    report = json.loads(report_text)
    assert report["offset_source"] == "timesync" and report["replayed"] > 10
    # Real time: a replayed plan may differ by a solve that ran late, not by the estimates.
    assert report["x0_delta_max_m"] < 0.01, report


def test_a_starting_service_answers_status_owns_its_port_and_a_second_one_exits_2(shell, service):
    """Issue 8 and 13: the socket is up before the vehicle is; one service per socket and port;
    no direct link while a service holds the port, even when its socket is not where we look."""
    port = free_udp_port()  # no vehicle there: the service keeps waiting for it
    sock = os.path.join(shell.folder, "chase.sock")
    runs = os.path.join(shell.folder, "runs")
    args = ["--connect", f"udpin:127.0.0.1:{port}", "--timeout", "60", "--set", f"log.runs_dir={runs}"]
    run = service(*args, "--set", f"service.control_socket={sock}")
    run.wait_line("chase run: connecting", 20.0)

    # A second service on the same socket, or on the same port through another socket, exits 2 at once.
    def second_service(other: str) -> subprocess.CompletedProcess:
        return subprocess.run([sys.executable, "-m", "companion.cli", "run", *args, "--set", f"service.control_socket={other}"],
                              capture_output=True, text=True, env=shell.env, timeout=CMD_TIMEOUT_S)

    # The operator looks elsewhere (the socket hidden, as PrivateTmp did): no direct link on the service's port.
    hidden = os.path.join(shell.folder, "elsewhere.sock")
    # The five commands only read the first service's state (none changes it): they start side by side,
    # each its own process as typed; each second service meets the first service, not the other.
    with ThreadPoolExecutor(5) as pool:
        status_json = pool.submit(_status, shell, "--socket", sock, "--timeout", "1")
        screen = pool.submit(shell, "status", "--socket", sock)
        second_futures = [pool.submit(second_service, other) for other in (sock, os.path.join(shell.folder, "other.sock"))]
        land = pool.submit(shell, "land", "--socket", hidden, "--connect", f"udpin:127.0.0.1:{port}", "--timeout", "1")
        st, p, q = status_json.result(), screen.result(), land.result()
        seconds = [f.result() for f in second_futures]

    assert st["source"] == "service" and st["mission"] == "idle" and st["connected"] is False
    assert p.returncode == 0 and p.stdout.splitlines()[0] == f"source     service ({sock})"
    for second in seconds:
        lines = second.stderr.strip().splitlines()
        assert second.returncode == 2 and len(lines) == 1 and "already holds" in lines[0], second.stderr
        assert second.stdout == ""
    assert len(os.listdir(runs)) == 1  # only the first service made a run folder
    lines = q.stderr.strip().splitlines()
    assert q.returncode == 1 and len(lines) == 1, q.stderr
    assert f"a chase service holds udpin:127.0.0.1:{port}" in lines[0] and hidden in lines[0]
    assert run.stop() == 0
