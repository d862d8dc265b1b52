"""`chase identify` on seeded lock-step MAVLink runs of each sitl_mock tuning (issue 11).

The mock's closed loop has no single "true" delay to compare with, so the known quantity is
made: the same run's vehicle response shifted by a known delay must be identified that much
later (within 15 ms), with the same time constant (within 20 %); and the stock tuning
(PX4 offboard at its upstream gains) must come out slower than the stiff preset.
"""

from __future__ import annotations

import csv

import numpy as np
import pytest

from companion.config import ChaseConfig
from companion.mavlink_sim import MavlinkSimOptions, run_mavlink
from sitl_mock.scenarios import make_scenario

from shared_flights import first_seconds_of_chase

SHIFT_S = 0.1


def identify_run(*args, **kwargs):
    # companion.identify loads scipy.signal and scipy.optimize (~0.9 s of CPU): imported here, on the
    # one worker of this module's group, not by every xdist worker that collects the module.
    from companion.identify import identify_run
    return identify_run(*args, **kwargs)

# The module fixture's flights are set up once on one xdist worker (they were set up on both:
# --durations showed 42 s and 52 s of setup), with test_companion_loop's random-car test, whose
# 40 s flight gives the stock run (tests/integration/conftest.py).
pytestmark = pytest.mark.xdist_group("random_px4")
RUN_S = 20.0


@pytest.fixture(scope="module")
def runs(tmp_path_factory, random_px4_run):
    # stock: the first 20 s of chase of the shared 40 s flight (the world's tuning is "stock"), the
    # same cycles.csv as a 20 s flight (checked: equal fits, every column equal but solve_ms).
    out = {"stock": first_seconds_of_chase(*random_px4_run, RUN_S, tmp_path_factory.mktemp("identify_stock") / "run")}
    d = tmp_path_factory.mktemp("identify_stiff")
    run_mavlink(ChaseConfig(), make_scenario("random", seed=0), MavlinkSimOptions(duration_s=RUN_S, tuning="stiff"),
                out_dir=d)
    out["stiff"] = d
    return out


def _shifted(src, dst, shift_s: float) -> None:
    """cycles.csv with the vehicle's velocity delayed by ``shift_s`` (the setpoints untouched)."""
    with open(src / "cycles.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
    t = np.array([float(r["t"]) for r in rows])
    for col in ("quad_vx", "quad_vy", "quad_vz"):
        v = np.array([float(r[col]) if r[col] else np.nan for r in rows])
        ok = np.isfinite(v)
        late = np.interp(t - shift_s, t[ok], v[ok])
        for r, x, good in zip(rows, late, ok):
            r[col] = repr(float(x)) if good else ""
    dst.mkdir()
    with open(dst / "cycles.csv", "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)


@pytest.mark.parametrize("tuning", ["stock", "stiff"])
def test_a_known_extra_delay_is_identified_within_15_ms(runs, tuning, tmp_path):
    base = {f.axis: f for f in identify_run(runs[tuning])}
    _shifted(runs[tuning], tmp_path / "late", SHIFT_S)
    late = {f.axis: f for f in identify_run(tmp_path / "late", skip_s=2.0 + SHIFT_S)}
    for axis in ("x", "y"):
        assert late[axis].delay1_s - base[axis].delay1_s == pytest.approx(SHIFT_S, abs=0.015)
        # abs 0.02 s (was 0.01): the stiff tuning's T (~0.025 s) is below the log's 0.04 s step, resolved to ~half a step
        assert late[axis].time_constant_s == pytest.approx(base[axis].time_constant_s, rel=0.2, abs=0.02)


def test_stock_tuning_responds_slower_than_stiff(runs):
    lag = {t: {f.axis: f.delay1_s + f.time_constant_s for f in identify_run(d)} for t, d in runs.items()}
    for axis in ("x", "y"):
        assert lag["stock"][axis] > lag["stiff"][axis] + 0.03
