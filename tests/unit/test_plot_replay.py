"""`chase plot` and `chase replay` on real run folders (a lock-step `chase sim` / MAVLink flight)."""

from __future__ import annotations

import csv
import json
import shutil

import numpy as np
import pytest

from companion import cli
from companion.errors import ConfigError, UsageError
from companion.replay import (ReplayError, chase_request_time, estimate_tlog_offset, format_report, live_cycle_times,
                              replay_run)

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"
RUN_EPOCH_S = 1.7e9  # companion.mavlink_sim stamps its tlog from this Unix time


# recorded_run: tests/conftest.py (one lock-step flight per session, shared with the other module
# that replays it; xdist runs both modules on one worker so that it is flown once).
pytestmark = pytest.mark.xdist_group("recorded_run")


@pytest.fixture(scope="module")
def sim_folder(tmp_path_factory):
    """A `chase sim --transport inproc` folder (run.csv, no tlog)."""
    folder = tmp_path_factory.mktemp("sim")
    assert cli.main(["sim", "--transport", "inproc", "--duration", "2", "--no-plot", "--out", str(folder)]) == 0
    return folder


def _copy(src, tmp_path):
    dst = tmp_path / src.name
    shutil.copytree(src, dst)
    return dst


def _rewrite_rows(folder, change):
    path = folder / "cycles.csv"
    with open(path, newline="") as fh:
        reader = csv.DictReader(fh)
        fields, rows = reader.fieldnames, list(reader)
    change(rows)
    with open(path, "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=fields, lineterminator="\n")
        w.writeheader()
        w.writerows(rows)
    return rows


# ------------------------------------------------------------------------------------ plot
@pytest.mark.parametrize("which", ["recorded_run", "sim_folder"])
def test_plot_writes_one_png_for_a_run_folder_and_a_sim_folder(request, which, tmp_path, capsys):
    folder = _copy(request.getfixturevalue(which), tmp_path)
    assert cli.main(["plot", str(folder)]) == 0
    out = capsys.readouterr().out.strip().splitlines()
    assert out[-1] == str(folder / "chase.png")
    data = (folder / "chase.png").read_bytes()
    assert data.startswith(PNG_MAGIC) and len(data) > 20_000  # three panels, not an empty canvas


def test_plot_takes_the_csv_itself_and_an_output_path(sim_folder, tmp_path):
    png = tmp_path / "figs" / "paper.png"
    assert cli.main(["plot", str(sim_folder / "run.csv"), "--out", str(png), "--title", "circle"]) == 0
    assert png.read_bytes().startswith(PNG_MAGIC)


def test_plot_bad_input_is_a_one_line_usage_error_and_writes_nothing(tmp_path, capsys):
    empty_dir = tmp_path / "empty"
    empty_dir.mkdir()
    not_a_log = tmp_path / "other.csv"
    not_a_log.write_text("a,b\n1,2\n")
    no_rows = tmp_path / "norows.csv"
    no_rows.write_text("t,quad_x,quad_y,car_x,car_y\n")
    cases = [
        [str(tmp_path / "missing")],
        [str(empty_dir)],
        [str(not_a_log)],
        [str(no_rows)],
        [str(no_rows), "--out", str(tmp_path / "x.jpg")],
    ]
    for argv in cases:
        capsys.readouterr()
        assert cli.main(["plot", *argv]) == 2, argv
        err = capsys.readouterr().err
        assert err.startswith("chase: error: ") and err.count("\n") == 1, err
    assert sorted(p.name for p in tmp_path.rglob("*.png")) == []


# ------------------------------------------------------------------------------------ replay
def test_replaying_a_stock_world_lock_step_run_reproduces_every_plan_exactly(recorded_run):
    # The stock world: the vehicle filter is fed as live (measured: every difference below 1e-11 m;
    # it was 3 mm in the setpoints and X0 when the replay also cycled through the take-over's wait).
    r = replay_run(recorded_run)
    assert r.planning_cycles > 20 and r.replayed == r.planning_cycles
    assert r.offset_source == "timesync" and r.tlog_offset_s == pytest.approx(RUN_EPOCH_S, abs=1e-6)
    assert r.status_mismatches == 0 and r.mismatches == ()
    # Same code, same config, same bytes: what remains is the tlog's whole-microsecond stamps.
    assert r.pred_delta_max_m < 1e-4
    assert r.setpoint_delta_max_m < 1e-4
    assert r.x0_delta_max_m < 1e-4
    assert r.vehicle_messages > 100 and r.car_messages > 20


def test_replay_reports_the_status_and_prediction_differences_someone_introduced(recorded_run, tmp_path):
    folder = _copy(recorded_run, tmp_path)
    changed_t: list[float] = []

    def tamper(rows):
        planned = [r for r in rows if r["status"]]
        for r in planned[5:8]:
            r["status"] = "hold" if r["status"] != "hold" else "optimal"
            changed_t.append(float(r["t"]))
        planned[10]["pred_x"] = repr(float(planned[10]["pred_x"]) + 0.5)

    _rewrite_rows(folder, tamper)
    r = replay_run(folder)
    assert r.status_mismatches == 3
    assert [m.t_s for m in r.mismatches] == pytest.approx(changed_t)
    assert r.pred_delta_max_m == pytest.approx(0.5, abs=1e-6)
    text = format_report(r)
    assert "3 mismatch(es)" in text
    assert ("recorded hold" in text) or ("recorded optimal" in text)


def test_a_wrong_tlog_offset_shows_up_as_differences(recorded_run):
    r = replay_run(recorded_run, tlog_offset_s=RUN_EPOCH_S + 0.3)
    assert r.offset_source == "given"
    assert r.x0_delta_max_m > 0.01 or r.pred_delta_max_m > 0.01


def test_the_offset_estimator_lines_up_two_position_tracks():
    rng = np.random.default_rng(3)
    stamps = 1.7e9 + 0.5 + np.arange(0.0, 20.0, 0.02)
    p = np.column_stack([np.sin(stamps - 1.7e9), np.cos(0.5 * (stamps - 1.7e9)), 0.1 * (stamps - 1.7e9)])
    true_c = 1.7e9 + 0.237
    t = np.arange(1.0, 19.0, 0.04)
    i = np.searchsorted(stamps, t + true_c, side="right") - 1
    q = p[i] + rng.normal(0.0, 1e-3, (len(t), 3))
    c, residual = estimate_tlog_offset(stamps, p, t, q, 1.7e9 - 1.0, 1.7e9 + 1.0)
    assert c == pytest.approx(true_c, abs=0.021)  # one 20 ms telemetry period
    assert residual < 0.01


def test_replay_json_and_fail_on_mismatch_through_the_cli(recorded_run, tmp_path, capsys):
    assert cli.main(["replay", str(recorded_run), "--json"]) == 0
    report = json.loads(capsys.readouterr().out)
    assert report["status_mismatches"] == 0 and report["offset_source"] == "timesync"
    folder = _copy(recorded_run, tmp_path)

    def all_soft(rows):
        for r in rows:
            if r["status"] == "optimal":
                r["status"] = "soft"

    _rewrite_rows(folder, all_soft)
    assert cli.main(["replay", str(folder), "--fail-on-mismatch"]) == 1
    assert "mismatch" in capsys.readouterr().out


def test_replay_refuses_folders_it_cannot_replay_with_a_clear_error(recorded_run, sim_folder, tmp_path):
    with pytest.raises(UsageError, match="replay needs a `chase run` folder"):
        replay_run(sim_folder)
    with pytest.raises(UsageError, match="not a run folder"):
        replay_run(tmp_path / "nothing")
    bad_cfg = _copy(recorded_run, tmp_path)
    (bad_cfg / "config.yaml").write_text("planner:\n  mpc:\n    horizon: twenty\n")
    with pytest.raises(ConfigError, match="planner.mpc.horizon"):
        replay_run(bad_cfg)
    never_chased = tmp_path / "never"
    shutil.copytree(recorded_run, never_chased)
    _rewrite_rows(never_chased, lambda rows: [r.update(status="") for r in rows])
    with pytest.raises(ReplayError, match="never chased"):
        replay_run(never_chased)


def test_replay_cli_exit_codes_for_bad_input(sim_folder, capsys):
    assert cli.main(["replay", str(sim_folder)]) == 2
    assert cli.main(["replay", str(sim_folder), "--tlog-offset", "nan"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 2 and all(line.startswith("chase: error: ") for line in err)


def test_the_replay_cycles_where_the_live_loop_did_and_not_in_a_blocking_wait():
    # Rows every 2 cycles of 0.02 s, then the take-over's wait (no cycle from 0.14 to 1.40 s).
    rows = [0.0, 0.04, 0.08, 0.12, 1.40, 1.44]
    got = live_cycle_times(rows, 0.02, 2)
    assert got == pytest.approx([0.0, 0.02, 0.04, 0.06, 0.08, 0.10, 0.12, 0.14, 1.40, 1.42, 1.44])
    assert live_cycle_times(rows, 0.04, 1) == pytest.approx(rows)


def test_the_chase_was_asked_for_at_the_slot_after_the_last_cycle_before_taking_control():
    cycles = [0.10, 0.12, 1.40]
    # PX4: the pre-stream's first setpoint one poll after the request, OFFBOARD at 1.38.
    assert chase_request_time(cycles, 1.40, 0.02, [0.145, 0.15, 1.38]) == pytest.approx(0.14)
    # A request between two slots: bounded by what we sent first.
    assert chase_request_time(cycles, 1.40, 0.02, [0.13, 1.38]) == pytest.approx(0.13)
    assert chase_request_time([1.40], 1.40, 0.02, []) == pytest.approx(1.40)  # nothing before: at the chase


def test_the_tlog_autopilot_answers_parameters_as_the_autopilot_did(recorded_run):
    from link.ports import Flavour
    from link.tlog import TlogAutopilot, read_vehicle_track

    track = read_vehicle_track(recorded_run / "flight.tlog", (2, 1))
    assert track.flavour is Flavour.PX4 and len(track.params) > 0
    ap = TlogAutopilot(track, _FixedClock(), 1.7e9)
    res = ap.read_params(["MPC_XY_VEL_MAX", "NO_SUCH_PARAM"])
    assert res.values == {"MPC_XY_VEL_MAX": pytest.approx(12.0)} and res.missing == ("NO_SUCH_PARAM",)


class _FixedClock:
    def now(self) -> float:
        return 0.0

    def sleep(self, duration_s: float) -> None:
        raise AssertionError("a replay never sleeps")
