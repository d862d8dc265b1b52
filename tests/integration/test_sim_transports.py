"""One loop, two transports: the in-process sim and the MAVLink lock-step sim fly the same chase (issue 10).

Both are `App` + `ChaseLoop` on a `SimClock` against the same sitl_mock vehicle and autopilot
(preset, tuning, seed; `companion.sim_ports` drives the world's own `sitl_mock.autopilot.Autopilot`
in process) and the same seeded car sensor; only the ports differ (decoded messages in process,
pymavlink over UDP loopback). The take-off takes longer over MAVLink (1 Hz HEARTBEATs confirm
arming and modes), so the in-process run hovers until its chase starts when the MAVLink one's did
(``SimOptions.chase_at_s``, to the loop's 20 ms cycle): the seeded estimate noise and car sensor
draws then fall alike. What remains is the link (3 ms latency, 50 Hz telemetry; none in process).

Tolerance (measured on the circle, stock world, PX4 flavour, 20 s; the test flies the 25 s circle
test_companion_loop shares, tests/integration/conftest.py): seed 0: the steady-state figures
differ by 0.05 mm RMS, 0.11 mm p95 and 0.68 mm max, the tracking error at the same chase time by at
most 1.5 mm (seeds 1 and 2: figures <= 1.0 mm, trace <= 2.9 mm). Without lining the chases up, the
trace differed by 11-13 mm (before and after the adapter drove the mock's autopilot). Asserted:
2 mm on each figure, 5 mm on the error trace.
"""

import numpy as np
import pytest

from companion.config import ChaseConfig
from companion.sim import SimOptions, run_inproc
from sitl_mock.scenarios import make_scenario

from shared_flights import CIRCLE_S

FIGURE_TOL_M = 0.002
TRACE_TOL_M = 0.005


def _error_at(run, grid):
    e = np.hypot(*(run.truth_quad_xy - run.truth_car_xy).T)
    return np.interp(grid, run.truth_t_s - run.chase_start_s, e)


@pytest.mark.xdist_group("circle_px4")
def test_in_process_and_mavlink_runs_of_the_same_seed_agree(circle_px4_run):
    mavlink, _ = circle_px4_run  # run_mavlink(ChaseConfig(), circle seed 0, MavlinkSimOptions(duration_s=CIRCLE_S, seed=0))
    inproc = run_inproc(ChaseConfig(), make_scenario("circle", seed=0),
                        SimOptions(duration_s=CIRCLE_S, seed=0, chase_at_s=mavlink.chase_start_s))
    assert abs(inproc.chase_start_s - mavlink.chase_start_s) <= 0.02 + 1e-9  # one loop cycle
    for run in (inproc, mavlink):
        assert run.final_state == "chasing"
        assert run.stats.late_cycles == 0
        assert run.summary.fallback_fraction == 0.0
    a, b = inproc.summary, mavlink.summary
    assert abs(a.rms_m - b.rms_m) <= FIGURE_TOL_M
    assert abs(a.p95_m - b.p95_m) <= FIGURE_TOL_M
    assert abs(a.max_m - b.max_m) <= FIGURE_TOL_M
    grid = np.arange(a.steady_after_s, CIRCLE_S - 0.1, 0.02)
    assert np.max(np.abs(_error_at(inproc, grid) - _error_at(mavlink, grid))) <= TRACE_TOL_M
