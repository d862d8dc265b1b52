"""`chase replay` reports its progress like `chase sim` (issue 13): a bar on a terminal (also a
pseudo-terminal that reports no width), a line per tenth of the planning cycles off a terminal
once the replay is slow, nothing with -q, and Ctrl-C exits 130 saying it wrote nothing."""

from __future__ import annotations

import os
import pty
import re
import threading

import pytest

from companion import cli
from companion.commands import replay as replay_cmd
from companion.commands.conventions import Progress


# recorded_run: tests/conftest.py (one lock-step flight per session, shared with the other module
# that replays it; xdist runs both modules on one worker so that it is flown once).
pytestmark = pytest.mark.xdist_group("recorded_run")


def _planning_cycles(folder) -> int:
    from companion.replay import read_cycles
    from planner.types import PlanStatus

    statuses = {s.value for s in PlanStatus}
    return sum(1 for r in read_cycles(folder / "cycles.csv") if r.get("status") in statuses)


class _Clock:
    """A simulated wall clock advancing ``step_s`` each time it is read."""

    def __init__(self, step_s: float) -> None:
        self.t = 0.0
        self.step_s = step_s

    def __call__(self) -> float:
        self.t += self.step_s
        return self.t


def _lines(err: str, name: str) -> list[str]:
    return [ln for ln in err.splitlines() if ln.startswith(f"replay {name}:")]


def test_a_slow_replay_off_a_terminal_prints_one_line_per_tenth_then_the_report(recorded_run, capsys, monkeypatch):
    monkeypatch.setattr(replay_cmd, "wall_clock", _Clock(1.0))  # 1 s of wall time per reading: slow
    assert cli.main(["replay", str(recorded_run)]) == 0
    out, err = capsys.readouterr()
    n = _planning_cycles(recorded_run)
    assert n >= 10
    lines = _lines(err, recorded_run.name)
    assert [int(re.search(r"(\d+) %", ln).group(1)) for ln in lines] == list(range(10, 101, 10)), err
    assert lines[-1].endswith(f"({n}/{n} cycles)")
    assert out.startswith(f"replay of {recorded_run}: {n} planning cycles")  # the report on stdout, unchanged


def test_a_quick_replay_stays_quiet_and_q_prints_no_progress_even_when_slow(recorded_run, capsys, monkeypatch):
    monkeypatch.setattr(replay_cmd, "wall_clock", lambda: 0.0)  # all within the first seconds
    assert cli.main(["replay", str(recorded_run)]) == 0
    assert _lines(capsys.readouterr().err, recorded_run.name) == []
    monkeypatch.setattr(replay_cmd, "wall_clock", _Clock(1.0))
    assert cli.main(["replay", "-q", str(recorded_run), "--json"]) == 0
    out, err = capsys.readouterr()
    assert err == "" and out.startswith("{")


def test_replay_draws_a_bar_on_a_pseudo_terminal_that_reports_no_width(recorded_run, capsys, monkeypatch):
    master, slave = pty.openpty()
    assert os.get_terminal_size(slave).columns == 0  # the premise: a terminal that reports no width
    tty = os.fdopen(slave, "w", encoding="utf-8")
    drawn = bytearray()

    def drain() -> None:  # read the terminal while the replay draws on it (a full pty would block it)
        while True:
            try:
                chunk = os.read(master, 65536)
            except OSError:  # the other side closed
                return
            if not chunk:
                return
            drawn.extend(chunk)

    reader = threading.Thread(target=drain, daemon=True)
    reader.start()
    try:
        monkeypatch.setattr("sys.stderr", tty)
        assert cli.main(["replay", str(recorded_run)]) == 0
        tty.flush()
    finally:
        tty.close()
        reader.join(timeout=5.0)
        os.close(master)
    n = _planning_cycles(recorded_run)
    frames = [f for f in bytes(drawn).decode("utf-8", "replace").replace("\r\n", "\n").split("\r")
              if f"replay {recorded_run.name}" in f]
    assert frames, drawn
    last = frames[-1].splitlines()[0]
    assert "100%" in last and f"/{n} cycles" in last and "|" in last and len(last) <= 80, last


def test_ctrl_c_in_a_replay_exits_130_and_says_it_wrote_nothing(recorded_run, capsys, monkeypatch):
    real = Progress.update

    def update(self, done):
        real(self, done)
        if done >= 5:
            raise KeyboardInterrupt

    monkeypatch.setattr(Progress, "update", update)
    before = sorted(p.name for p in recorded_run.iterdir())
    assert cli.main(["replay", "-q", str(recorded_run)]) == 130
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1, err
    n = _planning_cycles(recorded_run)
    assert err[0] == (f"chase: interrupted: replay of {recorded_run} stopped at planning cycle 5 of {n}; "
                      "nothing written (replay writes no files)")
    assert sorted(p.name for p in recorded_run.iterdir()) == before

