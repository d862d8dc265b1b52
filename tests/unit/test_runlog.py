"""The run folder: unique timestamped folders, cycles.csv flushing, config.yaml, summary.json."""

from __future__ import annotations

import csv
import dataclasses
import datetime as dt
import json
import math

import numpy as np
import pytest

from companion.config import ChaseConfig, load_config
from companion.runlog import REQUIRED_COLUMNS, RunLog, RunLogError, run_folder_name
from planner.types import PlanStatus

UTC_NOW = dt.datetime(2026, 12, 13, 11, 44, 30, 123456, tzinfo=dt.timezone.utc)
COLUMNS = REQUIRED_COLUMNS + ("hard_feasible", "sp_x")


class FakeClock:
    """The run's clock, advanced by hand."""

    def __init__(self) -> None:
        self.t = 0.0

    def now(self) -> float:
        return self.t


def _row(t: float, **extra) -> dict:
    row = {c: 0.0 for c in REQUIRED_COLUMNS}
    row.update(t=t, status=PlanStatus.OPTIMAL, **extra)
    return row


def _read_rows(path) -> list[dict]:
    with open(path, newline="", encoding="utf-8") as fh:
        return list(csv.DictReader(fh))


def test_a_run_gets_a_utc_timestamped_folder_with_the_header_written_at_once(tmp_path):
    log = RunLog.create(tmp_path / "runs", COLUMNS, utc_now=UTC_NOW)
    assert log.path == tmp_path / "runs" / "20261213T114430Z"
    assert log.cycles_path.read_text().splitlines() == [",".join(COLUMNS)]
    assert log.tlog_path == log.path / "flight.tlog"
    log.close()


def test_two_runs_started_in_the_same_second_get_different_folders(tmp_path):
    logs = [RunLog.create(tmp_path, COLUMNS, utc_now=UTC_NOW) for _ in range(3)]
    names = [log.path.name for log in logs]
    assert names == ["20261213T114430Z", "20261213T114430Z-1", "20261213T114430Z-2"]
    for log in logs:
        log.close()


def test_the_folder_name_is_utc_whatever_the_local_zone_of_the_time_given():
    local = UTC_NOW.astimezone(dt.timezone(dt.timedelta(hours=-5)))
    assert run_folder_name(local) == "20261213T114430Z"
    with pytest.raises(RunLogError, match="timezone-aware"):
        run_folder_name(UTC_NOW.replace(tzinfo=None))


@pytest.mark.parametrize(
    ("columns", "message"),
    [
        (("t", "quad_x"), "must include quad_y"),
        (COLUMNS + ("t",), "repeated: t"),
        (COLUMNS + ("a,b",), "plain non-empty"),
    ],
)
def test_bad_columns_are_refused_before_any_folder_is_created(tmp_path, columns, message):
    with pytest.raises(RunLogError, match=message):
        RunLog.create(tmp_path / "runs", columns, utc_now=UTC_NOW)
    assert not (tmp_path / "runs").exists()


def test_a_folder_that_already_holds_a_run_is_not_overwritten(tmp_path):
    first = RunLog(tmp_path / "demo", COLUMNS)
    first.write_cycle(_row(0.0))
    first.close()
    before = first.cycles_path.read_text()
    with pytest.raises(RunLogError, match="already holds a run"):
        RunLog(tmp_path / "demo", COLUMNS)
    assert first.cycles_path.read_text() == before


def test_rows_hold_exact_floats_enum_values_bools_as_ints_and_blanks(tmp_path):
    with RunLog(tmp_path / "r", COLUMNS) as log:
        log.write_cycle(_row(0.1, quad_x=np.float64(1.0 / 3.0), pred_x=None, hard_feasible=True))
        log.write_cycle(_row(0.2, quad_x=math.nan, hard_feasible=np.bool_(False), solve_ms=np.float32(1.5)))
    rows = _read_rows(log.cycles_path)
    assert float(rows[0]["quad_x"]) == 1.0 / 3.0
    assert rows[0]["status"] == "optimal"
    assert rows[0]["pred_x"] == "" and rows[0]["sp_x"] == ""  # None and missing: blank
    assert rows[0]["hard_feasible"] == "1" and rows[1]["hard_feasible"] == "0"
    assert rows[1]["quad_x"] == "nan" and rows[1]["solve_ms"] == "1.5"
    assert log.rows == 2


def test_a_row_with_an_unknown_column_is_an_error_and_writes_nothing(tmp_path):
    with RunLog(tmp_path / "r", COLUMNS) as log:
        log.write_cycle(_row(0.0))
        with pytest.raises(RunLogError, match="unknown columns: quad_w"):
            log.write_cycle(_row(0.1, quad_w=1.0))
    assert [r["t"] for r in _read_rows(log.cycles_path)] == ["0.0"]
    assert log.rows == 1


def test_a_crash_at_any_cycle_loses_less_than_the_flush_interval_of_rows(tmp_path):
    clock = FakeClock()
    log = RunLog(tmp_path / "r", COLUMNS, now_s=clock.now, flush_interval_s=0.5)
    times = [0.02 * i for i in range(100)]  # 50 Hz for 2 s: a few kB, less than one OS buffer
    for t in times:
        clock.t = t
        log.write_cycle(_row(t))
        on_disk = len(_read_rows(log.cycles_path))  # what a crash right now would leave
        must_have = sum(1 for u in times if u <= t - 0.5)
        assert on_disk >= must_have, f"at t={t:.2f} s only {on_disk} of {must_have} rows on disk"
    log.close()
    assert len(_read_rows(log.cycles_path)) == 100


def test_close_syncs_everything_and_later_writes_are_refused(tmp_path):
    clock = FakeClock()
    log = RunLog(tmp_path / "r", COLUMNS, now_s=clock.now)
    log.write_cycle(_row(0.0))
    log.close()
    log.close()  # twice is fine
    assert len(_read_rows(log.cycles_path)) == 1
    with pytest.raises(RunLogError, match="closed"):
        log.write_cycle(_row(0.1))


def test_config_yaml_reads_back_as_the_config_that_was_used(tmp_path):
    cfg = load_config(None, ["planner.mpc.horizon=30", "mission.last_step=return"])
    with RunLog(tmp_path / "r", COLUMNS) as log:
        path = log.write_config(cfg)
    assert path == log.config_path
    assert load_config(str(path), []) == cfg
    assert load_config(str(path), []) != ChaseConfig()


def test_summary_json_converts_numpy_and_writes_undefined_figures_as_null(tmp_path):
    @dataclasses.dataclass(frozen=True)
    class Figures:
        rms_m: float
        p95_m: float

    summary = {
        "scenario": "circle",
        "steady": Figures(rms_m=np.float64(0.05), p95_m=math.nan),
        "max_m": np.float32(0.25),
        "samples": np.int64(1200),
        "track": np.array([1.0, 2.0]),
        "status": PlanStatus.SOFT,
    }
    with RunLog(tmp_path / "r", COLUMNS) as log:
        log.write_summary(summary)
    data = json.loads(log.summary_path.read_text())
    assert data == {
        "scenario": "circle",
        "steady": {"rms_m": 0.05, "p95_m": None},
        "max_m": 0.25,
        "samples": 1200,
        "track": [1.0, 2.0],
        "status": "soft",
    }
    assert sorted(p.name for p in log.path.iterdir()) == ["cycles.csv", "summary.json"]  # no .tmp left


def test_a_summary_that_is_not_json_is_refused_and_leaves_the_old_one(tmp_path):
    with RunLog(tmp_path / "r", COLUMNS) as log:
        log.write_summary({"rms_m": 0.1})
        with pytest.raises(RunLogError, match="not JSON"):
            log.write_summary({"rms_m": object()})
    assert json.loads(log.summary_path.read_text()) == {"rms_m": 0.1}


def test_a_non_positive_flush_interval_is_refused(tmp_path):
    with pytest.raises(RunLogError, match="flush_interval_s"):
        RunLog.create(tmp_path / "runs", COLUMNS, flush_interval_s=0.0)
    assert not (tmp_path / "runs").exists()


def test_chase_sims_columns_are_a_valid_cycles_csv_that_the_plot_reader_reads_back(tmp_path):
    from companion.plotting import read_columns
    from companion.cycle_record import RUN_COLUMNS

    with RunLog(tmp_path / "r", RUN_COLUMNS) as log:
        for i in range(3):
            log.write_cycle({"t": 0.1 * i, "quad_x": 1.0 / 7.0 * i, "car_x": -2.5, "pred_x": None,
                             "status": PlanStatus.SOFT, "solve_ms": 3.25})
    cols = read_columns(log.cycles_path, ("t", "quad_x", "car_x", "pred_x", "solve_ms"))
    assert cols["quad_x"].tolist() == [0.0, 1.0 / 7.0, 2.0 / 7.0]
    assert cols["car_x"].tolist() == [-2.5] * 3 and cols["solve_ms"].tolist() == [3.25] * 3
    assert np.isnan(cols["pred_x"]).all()  # no prediction yet: blank cells read as NaN
