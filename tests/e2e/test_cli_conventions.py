"""`chase` as a process, the way a user meets it (issue 13): a progress bar on a pseudo-terminal
that reports no width, and Ctrl-C (SIGINT) ending with exit code 130 and one line saying what
was left behind."""

from __future__ import annotations

import os
import pty
import select
import signal
import subprocess
import sys
import time

import pytest

from support import ChaseProcess, free_udp_port

pytestmark = pytest.mark.e2e

ENV = dict(os.environ, PYTHONUNBUFFERED="1")


def _run_under_pty(argv: list[str], timeout_s: float) -> tuple[int, str]:
    """``chase ARGV`` with stdin/stdout/stderr on a fresh pty (0 x 0: no width, like some CI shells)."""
    master, slave = pty.openpty()
    proc = subprocess.Popen([sys.executable, "-m", "companion.cli", *argv], stdin=slave, stdout=slave, stderr=slave,
                            env=ENV, close_fds=True, start_new_session=True)
    os.close(slave)
    out = b""
    deadline = time.monotonic() + timeout_s
    try:
        while time.monotonic() < deadline:
            ready, _, _ = select.select([master], [], [], 0.2)
            if ready:
                try:
                    chunk = os.read(master, 65536)
                except OSError:  # the child closed its side
                    break
                if not chunk:
                    break
                out += chunk
            elif proc.poll() is not None:
                break
        rc = proc.wait(timeout=max(0.1, deadline - time.monotonic()))
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        os.close(master)
    return rc, out.decode("utf-8", "replace")


@pytest.mark.cpu_only  # an in-process sim: CPU, no real-time wait
def test_sim_draws_a_progress_bar_on_a_pseudo_terminal_that_reports_no_width(tmp_path):
    master, slave = pty.openpty()
    try:
        assert os.get_terminal_size(slave).columns == 0  # the premise: a terminal that reports no width
    finally:
        os.close(master)
        os.close(slave)
    rc, out = _run_under_pty(["sim", "--transport", "inproc", "--duration", "4", "--no-plot",
                              "--out", str(tmp_path / "s")], timeout_s=60.0)
    assert rc == 0, out
    frames = [f for f in out.replace("\r\n", "\n").split("\r") if "sim circle" in f]
    assert frames, out
    last = frames[-1].splitlines()[0]
    assert "100%" in last and "4.0/4 sim s" in last and "|" in last, last
    assert len(last) <= 80


def test_ctrl_c_stops_chase_mock_with_exit_130_and_one_line(tmp_path):
    port = free_udp_port()
    mock = ChaseProcess(["mock", "--vehicle", f"udpout:127.0.0.1:{port}", "--ready-after", "0.2"], ENV)
    try:
        mock.wait_line("up:", 20.0)
        mock.proc.send_signal(signal.SIGINT)
        rc = mock.proc.wait(timeout=10.0)
    finally:
        mock.stop()
    err = mock.stderr_text().strip().splitlines()
    assert rc == 130, err
    assert err[-1] == err[-1].strip() and err[-1].startswith("chase: interrupted: mock stopped at t = ")
    assert "nothing left behind" in err[-1]


def test_ctrl_c_stops_chase_run_with_exit_130_naming_its_log_folder(tmp_path, start_mock):
    import tempfile

    port = free_udp_port()
    runs = tmp_path / "runs"
    with tempfile.TemporaryDirectory(prefix="chase-e2e-") as sockets:  # AF_UNIX paths stay short
        svc = ChaseProcess(["run", "--connect", f"udpin:127.0.0.1:{port}", "--timeout", "15",
                            "--set", f"log.runs_dir={runs}", "--set", f"service.control_socket={sockets}/ctl.sock"],
                           dict(ENV, NOTIFY_SOCKET=""))
        try:
            start_mock(port)
            svc.wait_line("ready", 20.0)
            svc.proc.send_signal(signal.SIGINT)
            rc = svc.proc.wait(timeout=20.0)
        finally:
            svc.stop()
    last = svc.stderr_text().strip().splitlines()[-1]
    assert rc == 130, last
    (folder,) = runs.iterdir()
    assert last == f'chase: interrupted: run stopped (Ctrl-C) as docs/deploy.md "Stopping" says; logs in {folder}'
    assert (folder / "cycles.csv").is_file()
