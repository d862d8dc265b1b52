"""One loop, two transports: the in-process sim and the MAVLink lock-step sim fly the same chase (issue 10).

Both are `App` + `ChaseLoop` on a `SimClock` against the same sitl_mock vehicle (preset, tuning,
seed) and the same seeded car sensor; only the ports differ (`companion.sim_ports` in process,
pymavlink over UDP loopback). The take-off takes longer over MAVLink (the mock is ready after
1 s, commands wait for their ACKs, PX4 pre-streams before OFFBOARD), so the chase starts later;
from the chase start on the two flights must agree.

Tolerance (measured on the circle, seed 0, PX4 flavour): over 20 s of chase the steady-state
figures differed by 0.0002 m RMS, 0.0009 m p95 and 0.0003 m max, over 25 s (the flight
test_companion_loop's circle test shares, tests/integration/conftest.py) by 0.0010 m RMS,
0.0020 m p95 and 0.0031 m max; the tracking error at the same chase time by at most 0.011 m in
steady state (both lengths). Asserted: 0.005 m on each figure, 0.03 m on the error trace.
"""

import numpy as np
import pytest

from companion.config import ChaseConfig
from companion.sim import SimOptions, run_inproc
from sitl_mock.scenarios import make_scenario

from shared_flights import CIRCLE_S

FIGURE_TOL_M = 0.005
TRACE_TOL_M = 0.03


def _error_at(run, grid):
    e = np.hypot(*(run.truth_quad_xy - run.truth_car_xy).T)
    return np.interp(grid, run.truth_t_s - run.chase_start_s, e)


@pytest.mark.xdist_group("circle_px4")
def test_in_process_and_mavlink_runs_of_the_same_seed_agree(circle_px4_run):
    duration = CIRCLE_S
    inproc = run_inproc(ChaseConfig(), make_scenario("circle", seed=0), SimOptions(duration_s=duration, seed=0))
    mavlink, _ = circle_px4_run  # run_mavlink(ChaseConfig(), circle seed 0, MavlinkSimOptions(duration_s=CIRCLE_S, seed=0))
    for run in (inproc, mavlink):
        assert run.final_state == "chasing"
        assert run.stats.late_cycles == 0
        assert run.summary.fallback_fraction == 0.0
    a, b = inproc.summary, mavlink.summary
    assert abs(a.rms_m - b.rms_m) <= FIGURE_TOL_M
    assert abs(a.p95_m - b.p95_m) <= FIGURE_TOL_M
    assert abs(a.max_m - b.max_m) <= FIGURE_TOL_M
    grid = np.arange(a.steady_after_s, duration - 0.1, 0.02)
    assert np.max(np.abs(_error_at(inproc, grid) - _error_at(mavlink, grid))) <= TRACE_TOL_M
