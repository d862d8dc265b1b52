"""Issue 9: the ArduPilot flavour chases the fast outdoor car at stock tuning (in process, lock-step).

ArduCopter GUIDED's shaper (WPNAV_ACCEL 2.5 m/s^2, PSC_JERK_XY 5 m/s^3) lags a 5-10 m/s car in
its turns by metres. Before the fix the planner restarted from the measured state once the lag
passed ``x0_reset_m``: the setpoint stepped back by the whole lag, the setpoint gate refused it,
and the mission cycled chasing -> safe_hold while the car drove away (outdoor seed 0: RMS 37 m
over MAVLink, 53 m in process once the in-process autopilot answered its parameters). 25 s of
chase cover the car's first sharp turn, where it fell apart (~12 s in).
"""

from __future__ import annotations

import numpy as np

from companion.config import ChaseConfig
from companion.sim import SimOptions, run_inproc
from sitl_mock.scenarios import make_scenario


def test_ardupilot_stock_chases_the_outdoor_car_without_a_safe_hold_cycle():
    run = run_inproc(ChaseConfig(), make_scenario("outdoor", seed=0),
                     SimOptions(duration_s=25.0, autopilot="ardupilot", world="stock", seed=0))
    states = [r.get("mission") for r in run.rows if r.get("mission")]
    assert "safe_hold" not in states and run.final_state == "chasing", sorted(set(states))
    assert run.stats is not None and run.stats.gate_rejections == 0
    t = run.truth_t_s - run.chase_start_s
    d = np.hypot(*(run.truth_quad_xy - run.truth_car_xy).T)
    # Physics, not tuning, sets the bound: the car turns at up to ~3 m/s^2, GUIDED flies 2.5 m/s^2,
    # so the quad falls metres behind in the turn (10.4 m at most over the 60 s run); it must then
    # catch up, not drift away.
    assert d.max() < 15.0, d.max()
    assert float(np.sqrt(np.mean(d[t >= 10.0] ** 2))) < 8.0  # 6.2 m: the window is mostly the turn
    assert d[t >= t[-1] - 3.0].max() < 3.0  # caught up again by the end of the turn
