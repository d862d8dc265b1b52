"""Logging never stops flying (issue 8): write errors, the size cap, pruning, failed starts.

Faults come from injected file objects (ENOSPC, EIO, EROFS on open/write/flush/close) and from
the kernel itself (``/dev/full`` answers every write with ENOSPC); the closed loop runs on the
fake autopilot and a simulated clock. The MAVLink lock-step run under a real file-size limit
is in tests/integration/test_log_faults_mavlink.py.
"""

from __future__ import annotations

import errno
import json
import logging
import math
import os

import numpy as np
import pytest

from companion.runlog import (
    REQUIRED_COLUMNS,
    TLOG_SHARE,
    RunLog,
    RunLogError,
    log_status,
    prune_runs,
    summary_text,
    write_summary_json,
)
from companion.run_summary import SummaryWriter, app_providers, collect, finish_runlog
from link.codec import Codec, iter_tlog
from link.tlog import TlogWriter
from planner.types import PlanStatus

COLUMNS = REQUIRED_COLUMNS


class Clock:
    def __init__(self) -> None:
        self.t = 0.0

    def now(self) -> float:
        return self.t


class FailingFile:
    """A real file that fails like a full (or broken) disk once ``fail_after`` bytes were written."""

    def __init__(self, real, fail_after: int, err: int = errno.ENOSPC, close_fails: bool = False) -> None:
        self.real, self.fail_after, self.err, self.close_fails = real, fail_after, err, close_fails
        self.written = 0
        self.write_calls_after_failure = 0

    def _raise(self):
        raise OSError(self.err, os.strerror(self.err))

    def write(self, data):
        if self.written + len(data) > self.fail_after:
            self.write_calls_after_failure += 1
            self._raise()
        self.written += len(data)
        return self.real.write(data)

    def flush(self):
        if self.written >= self.fail_after:
            self._raise()
        self.real.flush()

    def fileno(self):
        return self.real.fileno()

    def close(self):
        self.real.close()
        if self.close_fails:
            self._raise()


def _opener(fail_after, **kw):
    made = []

    def opener(path, mode, **open_kw):
        f = FailingFile(open(path, mode, **open_kw), fail_after, **kw)
        made.append(f)
        return f

    opener.made = made
    return opener


def _row(t):
    return {"t": t, "quad_x": 1.0 / 3.0, "status": PlanStatus.OPTIMAL, "solve_ms": 1.25}


_CODEC = Codec(1, 191)


def _packet(i: int) -> bytes:
    """A real MAVLink 2 HEARTBEAT (21 bytes), as the link records them."""
    return _CODEC.encode("HEARTBEAT", 18, 8, 0, i % 256, 4)


def _errors(caplog):
    return [r for r in caplog.records if r.levelno >= logging.ERROR]


# ------------------------------------------------------------------------------ the tlog writer
@pytest.mark.parametrize("err", [errno.ENOSPC, errno.EIO, errno.EROFS])
def test_a_tlog_write_error_stops_the_recording_says_so_once_and_never_raises(tmp_path, caplog, err):
    clock = Clock()
    opener = _opener(fail_after=1000, err=err)
    w = TlogWriter(tmp_path / "f.tlog", clock, epoch_s=1.7e9, opener=opener)
    for i in range(200):
        clock.t = 0.01 * i
        w.write(_packet(i))
    w.flush()
    w.close()
    w.close()
    assert w.stopped == "error" and os.strerror(err) in w.log_error and "write" in w.log_error
    assert len(_errors(caplog)) == 1  # said once, not 200 times
    assert w.records > 0 and w.records + w.records_dropped == 200
    assert opener.made[0].write_calls_after_failure == 1  # nothing more was tried after the first failure
    # What reached the disk is whole records up to the failure, readable as a tlog.
    stamps = [t for t, _ in iter_tlog((tmp_path / "f.tlog").read_bytes())]
    assert stamps == [int((1.7e9 + 0.01 * i) * 1e6) for i in range(len(stamps))] and len(stamps) == w.records


def test_a_tlog_that_cannot_be_opened_records_nothing_and_raises_nothing(tmp_path, caplog):
    w = TlogWriter(tmp_path / "missing-folder" / "f.tlog", Clock())
    w.write(_packet(0))
    w.close()
    assert w.stopped == "error" and w.log_error.startswith("open") and w.records_dropped == 1
    assert len(_errors(caplog)) == 1


def test_a_tlog_on_a_full_device_fails_cleanly_at_the_first_flush(caplog):
    # /dev/full: the kernel's own ENOSPC on every write, no tmpfs needed.
    clock = Clock()
    w = TlogWriter("/dev/full", clock)
    for i in range(5000):  # more than one buffer: the failure shows in write() or at a flush
        clock.t = 0.001 * i
        w.write(_packet(i))
    w.close()
    assert w.stopped == "error" and "No space left on device" in w.log_error
    assert len(_errors(caplog)) == 1


def test_a_tlog_whose_close_fails_says_so_and_does_not_raise(tmp_path, caplog):
    w = TlogWriter(tmp_path / "f.tlog", Clock(), opener=_opener(fail_after=10**9, err=errno.EIO, close_fails=True))
    w.write(_packet(0))
    w.close()
    assert w.stopped == "error" and w.log_error.startswith("close") and len(_errors(caplog)) == 1


def test_a_tlog_budget_stops_it_with_a_warning_and_no_error(tmp_path, caplog):
    w = TlogWriter(tmp_path / "f.tlog", Clock(), budget=lambda n: w.bytes_written + n <= 500)
    for i in range(100):
        w.write(_packet(i))
    w.close()
    assert w.stopped == "size cap reached" and w.log_error == "" and not _errors(caplog)
    assert 0 < w.bytes_written <= 500 and (tmp_path / "f.tlog").stat().st_size == w.bytes_written
    assert sum("size cap" in r.getMessage() for r in caplog.records) == 1


# ------------------------------------------------------------------------------ the run log
def test_a_cycles_csv_write_error_drops_later_rows_counted_and_nothing_raises(tmp_path, caplog):
    clock = Clock()
    opener = _opener(fail_after=2000)
    log = RunLog(tmp_path / "r", COLUMNS, now_s=clock.now, opener=opener)
    for i in range(100):
        clock.t = 0.1 * i
        log.write_cycle(_row(clock.t))
    log.flush()
    log.close()
    assert log.cycles_stopped == "error" and "No space left on device" in log.log_error
    assert log.rows > 0 and log.rows + log.rows_dropped == 100
    assert len(_errors(caplog)) == 1
    lines = log.cycles_path.read_text().splitlines()
    assert len(lines) == 1 + log.rows  # the header and the rows written before the error, whole
    with pytest.raises(RunLogError, match="closed"):  # a caller's bug is still an error
        log.write_cycle(_row(99.0))


def test_a_run_log_on_a_full_device_survives_flush_and_close(tmp_path, caplog):
    log = RunLog(tmp_path / "r", COLUMNS, opener=lambda p, m, **kw: open("/dev/full", "w", **kw))
    for i in range(50):
        log.write_cycle(_row(0.1 * i))
    log.flush()
    log.close()
    assert "No space left on device" in log.log_error and len(_errors(caplog)) == 1


def test_config_and_summary_write_errors_are_kept_not_raised(tmp_path, monkeypatch, caplog):
    import companion.runlog as runlog_mod

    log = RunLog(tmp_path / "r", COLUMNS)

    def refuse(path, text):
        raise OSError(errno.EROFS, os.strerror(errno.EROFS))

    monkeypatch.setattr(runlog_mod, "write_text_atomic", refuse)
    assert log.write_summary({"a": 1}) is None
    from companion.config import ChaseConfig

    assert log.write_config(ChaseConfig()) is None
    log.close()
    assert "Read-only file system" in log.log_error and "summary.json" in log.log_error
    assert len(_errors(caplog)) == 1  # the first error is said; the next ones go to debug


def test_a_deleted_run_folder_stops_the_small_files_without_raising(tmp_path):
    import shutil

    log = RunLog(tmp_path / "r", COLUMNS)
    log.write_cycle(_row(0.0))
    shutil.rmtree(log.path)
    assert log.write_summary({"rms_m": 0.1}) is None
    log.write_cycle(_row(0.1))
    log.close()
    assert "No such file or directory" in log.log_error


def test_the_size_cap_stops_the_tlog_first_then_cycles_csv_and_the_folder_stays_under_it(tmp_path, caplog):
    clock = Clock()
    cap = 40_000
    log = RunLog(tmp_path / "r", COLUMNS, now_s=clock.now, max_bytes=cap)
    tlog = TlogWriter(log.tlog_path, clock)
    log.adopt_tlog(tlog)
    tlog_stopped_at_row = None
    for i in range(2000):  # per cycle: ~10 tlog packets (~300 B) and one row (~60 B)
        clock.t = 0.04 * i
        for k in range(10):
            tlog.write(_packet(k))
        log.write_cycle(_row(clock.t))
        if tlog.stopped and tlog_stopped_at_row is None:
            tlog_stopped_at_row = log.rows
    log.write_summary({"final": True})
    tlog.close()
    log.close()
    assert tlog.stopped == "size cap reached" and log.cycles_stopped == "size cap reached"
    assert tlog_stopped_at_row < log.rows  # the tlog went first, cycles.csv went on
    on_disk = sum(p.stat().st_size for p in log.path.iterdir())
    assert on_disk == log.bytes_written
    assert TLOG_SHARE * cap - 400 < tlog.bytes_written + log.cycles_bytes  # the tlog stopped near 90 %
    assert on_disk - log.path.joinpath("summary.json").stat().st_size <= cap
    assert log.first_error == "" and not _errors(caplog)
    assert sum("size cap" in r.getMessage() for r in caplog.records) == 2  # each said once
    st = log_status(log)
    assert st["logging"] == "stopped: cycles.csv size cap reached, flight.tlog size cap reached"
    assert st["log_error"] is None and st["log_bytes"] == on_disk


def test_bad_caps_are_refused_before_anything_is_created(tmp_path):
    with pytest.raises(RunLogError, match="max_bytes"):
        RunLog.create(tmp_path / "runs", COLUMNS, max_bytes=0)
    assert not (tmp_path / "runs").exists()


# ------------------------------------------------------------------------------ keep_runs
def _fake_run(root, name, files=("cycles.csv", "config.yaml")):
    d = root / name
    d.mkdir(parents=True)
    for f in files:
        (d / f).write_text("x")
    return d


def test_prune_keeps_the_newest_runs_and_touches_nothing_that_is_not_a_run(tmp_path):
    root = tmp_path / "runs"
    for n in ("20261201T000000Z", "20261202T000000Z", "20261202T000000Z-2", "20261202T000000Z-10"):
        _fake_run(root, n)
    current = _fake_run(root, "20261203T000000Z", files=("cycles.csv",))
    foreign = [
        _fake_run(root, "notes", files=("a.txt",)),
        _fake_run(root, "20261101T000000Z", files=("cycles.csv", "my_notes.txt")),  # a user's file inside
        _fake_run(root, "20261101T000000Z-1", files=()),
    ]
    (foreign[2] / "sub").mkdir()  # a folder inside: not a run's
    target = _fake_run(tmp_path, "elsewhere", files=("keep.txt",))
    (root / "20261001T000000Z").symlink_to(target, target_is_directory=True)  # a link to a folder: never followed
    (root / "20261002T000000Z.txt").write_text("not a folder")
    removed = prune_runs(root, keep=3, current=current)
    # runs sort by time, then by the -n suffix as a number: -2 before -10
    assert [p.name for p in removed] == ["20261201T000000Z", "20261202T000000Z"]
    left = sorted(p.name for p in root.iterdir())
    assert left == sorted(["20261202T000000Z-2", "20261202T000000Z-10", "20261203T000000Z", "notes",
                           "20261101T000000Z", "20261101T000000Z-1", "20261001T000000Z", "20261002T000000Z.txt"])
    assert (target / "keep.txt").exists() and all(p.exists() for p in foreign)


def test_prune_never_deletes_the_current_run_even_when_it_is_the_oldest(tmp_path):
    root = tmp_path / "runs"
    current = _fake_run(root, "20261201T000000Z")
    _fake_run(root, "20261202T000000Z")
    _fake_run(root, "20261203T000000Z")
    prune_runs(root, keep=1, current=current)
    assert sorted(p.name for p in root.iterdir()) == ["20261201T000000Z", "20261203T000000Z"]


def test_pruning_a_missing_folder_logs_and_returns_nothing(tmp_path, caplog):
    assert prune_runs(tmp_path / "nope", keep=2) == []
    assert any("cannot list" in r.getMessage() for r in caplog.records)


# ------------------------------------------------------------------------------ failed starts
def test_a_start_that_never_reached_the_vehicle_leaves_no_run_folder(tmp_path):
    log = RunLog.create(tmp_path / "runs", COLUMNS)
    tlog = TlogWriter(log.tlog_path, Clock())
    log.adopt_tlog(tlog)
    tlog.write(_packet(0))  # our own heartbeat went out
    assert finish_runlog(log, None, reached_vehicle=False) is False
    assert list((tmp_path / "runs").iterdir()) == []


def test_discard_keeps_a_folder_that_holds_anything_but_the_runs_files(tmp_path):
    log = RunLog.create(tmp_path / "runs", COLUMNS)
    (log.path / "operator-notes.txt").write_text("mine")
    assert log.discard() is False
    assert (log.path / "operator-notes.txt").exists() and not log.cycles_path.exists()


def test_a_run_that_reached_the_vehicle_keeps_its_folder_and_gets_a_final_summary(tmp_path):
    clock = Clock()
    log = RunLog.create(tmp_path / "runs", COLUMNS, now_s=clock.now)
    writer = SummaryWriter(log, {"loop": lambda: {"cycles": 3}}, clock.now)
    log.close()
    assert finish_runlog(log, writer, reached_vehicle=True) is True
    assert json.loads(log.summary_path.read_text()) == {"schema": 1, "final": True, "loop": {"cycles": 3}}


def test_run_leaves_no_folder_when_the_link_cannot_be_opened(tmp_path, monkeypatch):
    from companion import cli
    from companion.app import App
    from link.ports import LinkError

    def refuse(*a, **kw):
        raise LinkError("udpin:127.0.0.1:14540: address already in use")

    monkeypatch.setattr(App, "open", classmethod(lambda cls, *a, **kw: refuse()))
    assert cli.main(["run", "--set", f"log.runs_dir={tmp_path / 'runs'}"]) == 1
    assert list((tmp_path / "runs").iterdir()) == []


# ------------------------------------------------------------------------------ summary.json
def _strict_json(text):
    def refuse(name):
        raise ValueError(f"bare {name} in JSON")

    return json.loads(text, parse_constant=refuse)


def test_summary_text_is_strict_json_with_null_for_non_finite_numbers_and_readable_keys():
    from collections import Counter

    text = summary_text({"rms_m": math.nan, "p": np.array([1.0, np.inf]), "ignored": Counter({(1, 191): 4}),
                         "neg": -math.inf})
    assert _strict_json(text) == {"rms_m": None, "p": [1.0, None], "ignored": {"1/191": 4}, "neg": None}


def test_a_provider_that_fails_is_recorded_and_the_others_are_written():
    def broken():
        raise AttributeError("no gate yet")

    out = collect({"ok": lambda: {"n": 1}, "gate": broken}, final=False)
    assert out == {"schema": 1, "final": False, "ok": {"n": 1}, "gate": {"error": "AttributeError: no gate yet"}}


def test_the_summary_is_written_at_the_first_cycle_then_once_per_period_of_the_run_clock(tmp_path):
    clock = Clock()
    log = RunLog(tmp_path / "r", COLUMNS, now_s=clock.now)
    n = {"calls": 0}

    def counter():
        n["calls"] += 1
        return {"calls": n["calls"]}

    writer = SummaryWriter(log, {"c": counter}, clock.now, period_s=60.0)
    for i in range(int(150 / 0.05) + 1):  # 150 s of cycles at 20 Hz
        clock.t = 0.05 * i
        writer.tick()
    assert writer.writes == 3  # t = 0, 60, 120 s
    assert _strict_json(log.summary_path.read_text())["c"] == {"calls": 3}
    log.close()


def test_a_value_that_is_not_json_is_said_once_and_keeps_the_last_summary(tmp_path, caplog):
    clock = Clock()
    log = RunLog(tmp_path / "r", COLUMNS, now_s=clock.now)
    good = SummaryWriter(log, {"a": lambda: 1}, clock.now)
    good.write()
    bad = SummaryWriter(log, {"a": lambda: object()}, clock.now)
    assert bad.write() is None and bad.write() is None
    assert _strict_json(log.summary_path.read_text())["a"] == 1
    assert len(_errors(caplog)) == 1


def test_write_summary_json_names_the_file_it_cannot_write(tmp_path):
    with pytest.raises(RunLogError, match="missing"):
        write_summary_json(tmp_path / "missing" / "summary.json", {"a": 1})


# ------------------------------------------------------------------------------ the closed loop
def test_a_disk_that_fills_mid_chase_stops_the_log_not_the_chase_and_stop_still_lands(tmp_path, caplog):
    from companion.loop import CYCLE_COLUMNS
    from companion.mission import MissionState as S
    from test_loop import fly_to_chase, make_app  # tests/unit is on sys.path (pytest prepend mode)

    app, clock, ap, car = make_app()
    app.runlog = app.loop.runlog = RunLog(tmp_path / "run", CYCLE_COLUMNS, now_s=clock.now)
    writer = SummaryWriter(app.runlog, app_providers(app), clock.now, period_s=1.0)
    app.loop.on_cycle.append(writer.tick)
    failed_at = []
    app.loop.on_cycle.append(lambda: failed_at.append(clock.now()) if app.runlog.log_error and not failed_at else None)
    fly_to_chase(app)
    t_chase = clock.now()
    # The disk fills one second into the chase (the file object is the run log's own, swapped).
    app.run(duration_s=1.0)
    fh = app.runlog._fh
    app.runlog._fh = FailingFile(fh, fail_after=3000)  # a few rows more, then ENOSPC
    app.run(duration_s=3.0)
    assert failed_at and t_chase + 1.0 < failed_at[0] < clock.now() - 1.0, "the disk should fill mid-chase"
    rows = app.runlog.rows
    assert app.mission.state is S.CHASING
    # The chase went on after the disk filled: setpoints kept streaming at the link rate.
    times = np.array([t for t, _ in ap.setpoints if t >= t_chase])
    assert times[-1] >= clock.now() - 0.1 and np.diff(times).max() <= 1.0 / app.cfg.link.setpoint_rate_hz + 1e-6
    st = app.status()
    assert st["logging"] == "stopped: cycles.csv error" and "No space left on device" in st["log_error"]
    app.stop()  # service.on_sigterm = land
    app.close()
    assert app.mission.state in (S.CONNECTED, S.IDLE) and not ap.armed and ap.p[2] < 0.1
    assert app.runlog.rows == rows and app.runlog.rows_dropped > 0
    assert len(_errors(caplog)) == 1


# ------------------------------------------------------------------------------ chase sim (issue 13)
def test_a_run_without_a_steady_state_window_reads_n_a_and_writes_null(tmp_path):
    from companion.metrics import tracking_summary

    t = np.arange(0.0, 5.0, 0.05)  # shorter than steady_after_s = 10 s
    xy = np.zeros((t.size, 2))
    s = tracking_summary(t, xy, xy + 0.1, np.full(10, 1.5), np.ones(10, bool), np.zeros(10, bool))
    line = s.one_line("circle")
    assert "RMS n/a, p95 n/a, max n/a" in line and "nan" not in line.lower()
    assert "solve median 1.50 ms" in line  # defined figures still print as numbers
    data = _strict_json(write_summary_json(tmp_path / "summary.json", s.as_dict()).read_text())
    assert data["rms_m"] is None and data["p95_m"] is None and data["max_m"] is None and data["cycles"] == 10


def test_chase_sim_of_a_few_seconds_prints_n_a_and_its_summary_is_valid_json(tmp_path, capsys):
    from companion import cli

    assert cli.main(["sim", "--transport", "inproc", "--duration", "2", "--no-plot", "--out", str(tmp_path)]) == 0
    out = capsys.readouterr().out
    assert "RMS n/a" in out and " nan " not in out
    assert _strict_json((tmp_path / "summary.json").read_text())["rms_m"] is None


def test_chase_status_shows_a_logging_row_only_when_logging_stopped():
    from companion.operator import format_status

    base = {"source": "service", "mission": "chasing", "logging": "ok", "log_error": None}
    assert "logging" not in format_status(base)
    text = format_status({**base, "logging": "stopped: flight.tlog error",
                          "log_error": "write runs/x/flight.tlog: No space left on device"})
    assert "logging    stopped: flight.tlog error (write runs/x/flight.tlog: No space left on device)" in text
    assert log_status(None) == {"logging": "off", "log_error": None, "log_bytes": 0}


@pytest.mark.parametrize("override, message", [
    ("log.max_run_mb=0", r"log\.max_run_mb: must be in \[0\.1, 1e6\], got 0"),
    ("log.max_run_mb=.inf", r"log\.max_run_mb: expected a finite float, got inf"),
    ("log.max_run_mb=.nan", r"log\.max_run_mb: expected a finite float, got nan"),
    ("log.keep_runs=-1", r"log\.keep_runs: must be in \[0, 100000\]"),
    ("log.keep_runs=2.5", r"log\.keep_runs: expected int"),
])
def test_bad_log_limits_are_one_line_config_errors_naming_the_key(override, message):
    from companion.config import load_config
    from companion.errors import ConfigError

    with pytest.raises(ConfigError, match=message):
        load_config(None, [override])


def test_the_log_limits_reach_the_run_log_in_bytes():
    from companion.config import load_config

    cfg = load_config(None, ["log.max_run_mb=2.5", "log.keep_runs=7"])
    assert cfg.log.max_run_bytes == 2_500_000 and cfg.log.keep_runs == 7


def test_keep_runs_prunes_once_the_vehicle_is_ready_and_keeps_the_new_run(tmp_path):
    import datetime as dt

    from companion.run_summary import runlog_on_ready

    root = tmp_path / "runs"
    for name in ("20261201T000000Z", "20261202T000000Z", "20261203T000000Z"):
        _fake_run(root, name)
    log = RunLog.create(root, COLUMNS, utc_now=dt.datetime(2026, 12, 4, tzinfo=dt.timezone.utc))
    assert len(list(root.iterdir())) == 4  # creating the folder prunes nothing: the start may still fail
    runlog_on_ready(log, keep_runs=2)
    assert sorted(p.name for p in root.iterdir()) == ["20261203T000000Z", "20261204T000000Z"]
    runlog_on_ready(log, keep_runs=0)  # 0 keeps everything
    assert len(list(root.iterdir())) == 2
    log.close()
