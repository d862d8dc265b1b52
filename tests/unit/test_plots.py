"""Figures a user reads at a glance (issue 13): time since the chase started, the mission phases
and the steady-state window marked, its figures on the plot, the solve budget drawn, the car
above the predictions and the legends off the data."""

from __future__ import annotations

import csv

import numpy as np
import pytest

from companion import cli
from companion.loop import CYCLE_COLUMNS

# companion.plotting loads matplotlib (~0.6 s of CPU, and the first figure of a process loads its
# fonts): imported by the tests that draw, not by every xdist worker that collects this module, and
# the modules that draw share one xdist group with the recorded flight's (test_plot_replay), so one
# worker pays for it.
pytestmark = pytest.mark.xdist_group("recorded_run")


def chase_figure(*args, **kwargs):
    from companion.plotting import chase_figure
    return chase_figure(*args, **kwargs)


def _close(fig) -> None:
    import matplotlib.pyplot as plt
    plt.close(fig)


def phase_spans(*args, **kwargs):
    from companion.plotting import phase_spans
    return phase_spans(*args, **kwargs)


def _run_log(path, ground_m=4.0, chase_m=0.1):
    """A `chase run`-like cycles.csv: 2 s armed, 2 s airborne, 30 s chasing (t starts at 2 s)."""
    rows = []
    for k in range(int(34.0 / 0.04)):
        t = 2.0 + 0.04 * k
        state = "armed" if t < 4.0 else "airborne" if t < 6.0 else "chasing"
        car = np.array([np.cos(0.5 * t), np.sin(0.5 * t)]) * 2.0
        off = ground_m if state != "chasing" else chase_m
        rows.append({"t": t, "mission": state, "car_x": car[0], "car_y": car[1], "quad_x": car[0] + off,
                     "quad_y": car[1], "pred_x": car[0], "pred_y": car[1],
                     "solve_ms": (60.0 if k % 100 == 0 else 1.0) if state == "chasing" else ""})
    with open(path, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(CYCLE_COLUMNS), extrasaction="ignore")
        w.writeheader()
        w.writerows(rows)
    return path


def _texts(ax) -> str:
    return " ".join(t.get_text() for t in ax.texts)


def _legend(ax) -> list[str]:
    return [t.get_text() for t in ax.get_legend().get_texts()]


def test_phases_run_back_to_back():
    t = np.array([0.0, 1.0, 2.0, 3.0, 4.0])
    assert phase_spans(t, ["armed", "armed", "airborne", "chasing", "chasing"]) == [
        ("armed", 0.0, 2.0), ("airborne", 2.0, 3.0), ("chasing", 3.0, 4.0)]


@pytest.fixture(scope="module")
def run_figure(tmp_path_factory):
    """One figure of `_run_log` with a 50 ms budget, read (never changed) by the panel tests below:
    building it is most of their time (~3000 artists), and each built the same one."""
    fig = chase_figure(_run_log(tmp_path_factory.mktemp("plots") / "cycles.csv"), budget_ms=50.0)
    yield fig
    _close(fig)


def test_distance_panel_counts_time_from_the_chase_start_and_marks_phases_and_steady_state(run_figure):
    ax = run_figure.axes[1]
    assert ax.get_xlabel() == "time since the chase started [s]"
    x = ax.lines[-1].get_xdata()
    assert x[0] == pytest.approx(-4.0) and x[-1] == pytest.approx(2.0 + 0.04 * 849 - 6.0, abs=1e-6)
    assert {"armed", "airborne", "steady state (>= 10 s)"} <= set(_legend(ax))
    # 4 m on the ground is a phase, not an error: the figures are the chase's 0.1 m.
    assert "RMS 0.100 m   p95 0.100 m   max 0.100 m" in _texts(ax)


def test_solve_panel_draws_the_budget_and_counts_the_solves_over_it(run_figure):
    assert _legend(run_figure.axes[2]) == ["solve budget 50 ms (8 over)"]
    assert "median 1.00 ms" in _texts(run_figure.axes[2])


def test_top_view_draws_the_car_above_the_predictions_with_the_legend_below_the_axes(run_figure):
    # The top view does not depend on the budget (it draws in the third panel only).
    ax = run_figure.axes[0]
    z = {line.get_label(): line.get_zorder() for line in ax.lines}
    assert z["predicted car, end of horizon"] < z["car (estimate)"] < z["quad (estimate)"]
    anchor = ax.get_legend().get_bbox_to_anchor().transformed(ax.transAxes.inverted())
    assert anchor.y1 < 0.0  # below the plot, never on the circle


def test_a_chase_shorter_than_the_steady_state_window_says_n_a(tmp_path):
    path = tmp_path / "run.csv"
    with open(path, "w", newline="") as f:
        f.write("t,quad_x,quad_y,car_x,car_y,pred_x,pred_y,solve_ms\n")
        for k in range(50):
            f.write(f"{0.04 * k},0,0,0.1,0,0,0,1.0\n")
    fig = chase_figure(path)
    try:
        assert "n/a" in _texts(fig.axes[1])
    finally:
        _close(fig)


def test_chase_plot_on_a_run_folder_uses_its_config_budget_and_writes_a_whole_png(tmp_path, monkeypatch):
    folder = tmp_path / "run"
    folder.mkdir()
    _run_log(folder / "cycles.csv")
    (folder / "config.yaml").write_text("planner:\n  mpc:\n    solver:\n      time_budget_s: 0.02\n")
    seen = {}
    import companion.plotting

    real = companion.plotting.plot_chase

    def spy(*a, **k):
        seen.update(k)
        return real(*a, **k)

    monkeypatch.setattr(companion.plotting, "plot_chase", spy)
    assert cli.main(["plot", str(folder)]) == 0
    assert seen["budget_ms"] == pytest.approx(20.0)
    assert sorted(p.name for p in folder.iterdir()) == ["chase.png", "config.yaml", "cycles.csv"]  # no .part left
    assert (folder / "chase.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
