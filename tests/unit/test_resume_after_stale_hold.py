"""Resuming after a stale-estimate hold is continuous with the hold (the 1 h soak's one audit violation).

docs/RELIABILITY.md: a 20 m target jump and its jump back (two re-acquisitions through
``safe_hold``), then the vehicle estimate went stale for a moment and the loop held the last
good setpoint; the chase resumed 1.02 m from the held point (the audit allows 1 m). The plan
restarted from the old plan's state (still inside its horizon, moved on along the approach)
and the approach point jumped by its velocity times the hold. The resumed plan must start at
the held point instead.
"""


import numpy as np

from companion.mission import MissionState

from test_loop import CircleCar, fly_to_chase, make_app

AUDIT_STEP_M = 1.0  # sitl_mock.setpoint_audit's flat bound on one setpoint step


class JumpingCar(CircleCar):
    """The circle car, 20 m east between ``on_s`` and ``off_s`` (car time)."""

    def __init__(self, clock, on_s, off_s):
        super().__init__(clock)
        self.on_s, self.off_s = on_s, off_s

    def _obs(self, t):
        obs = super()._obs(t)
        if self.on_s <= t < self.off_s:
            obs.position_enu_m[0] += 20.0
        return obs


def _steps(setpoints, t_from, t_to):
    pts = [(t, sp.position_m) for t, sp in setpoints if t_from <= t <= t_to and sp.position_m is not None]
    return [(pts[i][0], float(np.linalg.norm(pts[i][1][:2] - pts[i - 1][1][:2]))) for i in range(1, len(pts))]


def test_the_first_setpoint_after_a_stale_estimate_hold_is_continuous_with_the_hold():
    app, clock, ap, car = make_app()
    fly_to_chase(app)
    app.run(duration_s=4.0)
    # The double re-acquisition: 20 m away for 6 s of car time, then back.
    t_car = clock.now() + 0.2
    jumping = JumpingCar(clock, t_car + 0.5, t_car + 6.5)
    jumping.next_t = car.next_t
    app.target = app.loop.target = jumping
    app.run(duration_s=10.0)
    assert app.loop.car.reacquisitions >= 2 and app.mission.state is MissionState.CHASING
    assert app.loop.car.approach is not None  # closing in on the car at bounded speed
    speed = float(np.linalg.norm(ap.v[:2]))
    assert speed > 1.0  # moving: the old plan's state runs ahead of the held point
    # A short stale-estimate spell (a downlink fault): the loop holds the last good setpoint.
    t0 = clock.now()
    ap.position_valid = False
    app.run(duration_s=0.9)  # the estimate is stale after 0.5 s without a position
    ap.position_valid = True
    app.run(duration_s=2.0)
    assert app.loop.stats.plans > 0
    steps = _steps(ap.setpoints, t0 - 0.2, clock.now())
    worst_t, worst = max(steps, key=lambda s: s[1])
    # Streaming at <= ~3.5 m/s and 50 Hz moves a setpoint 0.07 m a period; the hold is one period.
    assert worst < 0.3, f"a {worst:.2f} m setpoint step at t = {worst_t:.2f} s"
    assert worst < AUDIT_STEP_M
