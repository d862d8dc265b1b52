"""`chase plot` for issue 12: the offset point in the top view, the distance to it, the pointing panel."""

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


def _log(path, behind_m=5.0, err_m=0.05, pointing=True):
    """A cycles.csv of a chase 5 m west of a circling car (a local-frame offset), the quad ``err_m``
    off the offset point; every 7th row (a hold) has no offset."""
    rows = []
    for k in range(int(30.0 / 0.04)):
        t = 0.04 * k
        car = np.array([2.0 * np.cos(0.5 * t), 2.0 * np.sin(0.5 * t)])
        off = np.array([-behind_m, 0.0])
        quad = car + off + [err_m, 0.0]
        rows.append({"t": t, "mission": "chasing", "car_x": car[0], "car_y": car[1], "quad_x": quad[0],
                     "quad_y": quad[1], "pred_x": car[0], "pred_y": car[1], "solve_ms": 1.0,
                     "off_x": off[0] if k % 7 else "", "off_y": off[1] if k % 7 else "", "off_z": 3.0,
                     "pointing_err_deg": 0.5 + 0.1 * np.sin(t) if pointing else ""})
    with open(path, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(CYCLE_COLUMNS), extrasaction="ignore")
        w.writeheader()
        w.writerows(rows)
    return path


@pytest.fixture(scope="module")
def offset_figure(tmp_path_factory):
    """The figure of the default `_log` (offset and pointing data), read (never changed) by the two
    tests below; building it is most of their time, and each built the same one."""
    fig = chase_figure(_log(tmp_path_factory.mktemp("offset_plots") / "c.csv"))
    yield fig
    _close(fig)


def test_an_offset_chase_is_measured_against_the_offset_point_and_drawn(offset_figure):
    top, dist = offset_figure.axes[0], offset_figure.axes[1]
    assert "offset point (car + offset)" in [t.get_text() for t in top.get_legend().get_texts()]
    assert dist.get_ylabel() == "horizontal quad-offset point distance [m]"
    # 5 cm off the offset point, not 5 m off the car (rows without an offset hold the last one).
    assert "RMS 0.050 m" in " ".join(t.get_text() for t in dist.texts)


def test_a_run_with_pointing_data_gets_the_pointing_panel_and_one_without_does_not(offset_figure, tmp_path):
    assert len(offset_figure.axes) == 4
    ax = offset_figure.axes[-1]
    assert ax.get_title() == "camera pointing error"
    text = " ".join(t.get_text() for t in ax.texts)
    assert "p95 0.60 deg" in text
    fig = chase_figure(_log(tmp_path / "n.csv", pointing=False))
    try:
        assert len(fig.axes) == 3
    finally:
        _close(fig)


def test_chase_plot_writes_the_pointing_figure(tmp_path):
    src = _log(tmp_path / "cycles.csv")
    out = tmp_path / "chase.png"
    assert cli.main(["-q", "plot", str(src), "--out", str(out)]) == 0
    assert out.stat().st_size > 10_000
