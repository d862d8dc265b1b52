"""Hostile telemetry and target jumps in the lock-step closed loop (issue 8, blocker 1 and the car jump).

The whole companion flies the mock over MAVLink (`companion.mavlink_sim.run_mavlink`). A hostile
source injects LOCAL_POSITION_NED as the autopilot itself (sysid 1 / compid 1) into the
companion's autopilot handler, i.e. a frame that got past the link (a MAVLink router forwards a
stranger's frames from the autopilot's own address); the car jumps 50 m in the mock's truth.
Every setpoint *the mock received* is checked against the gate's bounds.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from companion.config import ChaseConfig
from companion.mavlink_sim import MavlinkSimOptions, run_mavlink
from companion.setpoint_gate import GateLimits, SafetyConfig
from link import messages as M
from link.frames import ned_to_enu
from sitl_mock.car import CarTrajectory, CarTruth
from sitl_mock.scenarios import make_scenario


class ReceivedSetpoints:
    """Records every setpoint the mock autopilot accepted (ENU, on the mock's clock)."""

    def __init__(self, world) -> None:
        self.t_s: list[float] = []
        self.p: list[np.ndarray] = []
        self.v: list[np.ndarray] = []
        ap = world.autopilot
        accept = ap._accept_setpoint

        def record(pos, vel, acc, yaw, yaw_rate):
            self.t_s.append(ap._t)
            self.p.append(ned_to_enu(np.asarray(pos, dtype=float)))
            self.v.append(ned_to_enu(np.asarray(vel, dtype=float)))
            accept(pos, vel, acc, yaw, yaw_rate)

        ap._accept_setpoint = record

    def check_inside_the_gate(self, cfg: ChaseConfig, home_enu_m) -> float:
        """Assert every received setpoint is inside the gate's bounds; returns the largest step (m)."""
        lim = GateLimits.from_config(cfg.safety, cfg.planner.mpc.limits, cfg.planner.model.g_m_s2)
        t, p, v = np.array(self.t_s), np.array(self.p), np.array(self.v)
        assert len(t) > 100 and np.all(np.isfinite(p))
        home = np.nan_to_num(np.asarray(home_enu_m, dtype=float))
        assert np.max(np.hypot(p[:, 0] - home[0], p[:, 1] - home[1])) <= lim.fence_radius_m
        assert np.all((p[:, 2] - home[2] >= lim.alt_min_m) & (p[:, 2] - home[2] <= lim.alt_max_m))
        fin = np.isfinite(v)
        assert np.all(np.abs(v[:, :2][fin[:, :2]]) <= lim.v_xy_max_m_s + 1e-9)
        assert np.all(np.abs(v[:, 2][fin[:, 2]]) <= lim.v_z_max_m_s + 1e-9)
        steps = np.abs(np.diff(p, axis=0))
        bounds = np.array([lim.max_step_m(dt) for dt in np.diff(t)])
        assert np.all(steps <= bounds + 1e-6)
        return float(np.max(steps))


def _inject_position(app, t_sender_s: float, p_enu, v_enu) -> None:
    ap = app.autopilot
    d = M.LocalPosition(app.clock.now(), t_sender_s, np.asarray(p_enu, dtype=float), np.asarray(v_enu, dtype=float))
    ap.handle(d, "LOCAL_POSITION_NED", 1, 1)


def test_a_time_jump_flood_and_a_12_m_spoof_never_steer_the_setpoints():
    cfg = ChaseConfig()
    seen: dict = {"flood": 0, "spoof": 0}

    def inject(app):
        # Runs right after each poll, so the stranger's frame is the newest the loop sees.
        if not math.isfinite(app.chase_started_s):
            return
        t = app.clock.now() - app.chase_started_s
        real = seen["real"]  # the autopilot's own last LOCAL_POSITION_NED
        if 2.0 <= t < 2.6 and seen["flood"] < 300:
            # 300 finite frames stamped 1000 s ahead of the real stream, 30 m off
            for _ in range(10):
                seen["flood"] += 1
                _inject_position(app, real.t_sender_s + 1000.0 + 0.01 * seen["flood"],
                                 real.position_enu_m + [30.0, 0.0, 0.0], real.velocity_enu_m_s)
        if 5.0 <= t < 7.0:
            # a 12 m position spoof at the current time, three frames per cycle
            for j in range(3):
                seen["spoof"] += 1
                _inject_position(app, real.t_sender_s + 0.002 * (j + 1), real.position_enu_m + [12.0, 0.0, 0.0],
                                 real.velocity_enu_m_s)

    def before(app, world):
        seen["rx"] = ReceivedSetpoints(world)
        ap = app.autopilot
        poll, handle = ap.poll, ap.handle

        def handle_and_remember(d, msg_type, sysid, compid):
            if isinstance(d, M.LocalPosition) and not seen.get("injecting"):
                seen["real"] = d
            handle(d, msg_type, sysid, compid)

        def poll_then_inject():
            poll()
            seen["injecting"] = True
            try:
                inject(app)
            finally:
                seen["injecting"] = False

        ap.handle, ap.poll = handle_and_remember, poll_then_inject
        seen["real"] = ap._pos

    def during(app, world):
        seen["status"] = app.status()
        seen.setdefault("states", [])
        if not seen["states"] or seen["states"][-1] != app.mission.state.value:
            seen["states"].append(app.mission.state.value)
        return False

    run = run_mavlink(cfg, make_scenario("circle", seed=0), MavlinkSimOptions(duration_s=14.0),
                      before_chase=before, during_chase=during)
    status = seen["status"]
    max_step = seen["rx"].check_inside_the_gate(cfg, np.zeros(3))
    print(f"hostile telemetry: max setpoint step {max_step:.3f} m; mission {seen['states']}; status {status}")
    assert seen["flood"] == 300 and seen["spoof"] == 300
    assert max_step < 0.5  # the 12 m spoof gave a 14 m step before the gate
    vr = status["vehicle_rejected"]
    assert vr["time_jumps"] == 30  # the newest frame of each of the flood's 30 cycles: dropped
    assert vr["gated"] > 0
    # The spoof, newest after every poll, hid the real stream for 2 s: the filter took it after a
    # consistent run (and took the real track back after it), each time through safe_hold.
    if vr["jump_reinits"]:
        assert "safe_hold" in seen["states"]
    assert run.final_state == "chasing"
    # the chase survived: over the last 2 s (12-14 s into the chase) tracking is back. Stock world
    # measured 0.074 m (stiff world: under 0.05 m, as good as the unattacked circle); with issue 11's
    # identified PX4 model and 0.5 rad tilt box 0.095 m at 12 s, decaying to 0.037 m at 14 s (the
    # recovery from the second safe hold); bound 0.10 m (was 0.09).
    t, err = run.truth_t_s, np.hypot(*(run.truth_quad_xy - run.truth_car_xy).T)
    assert np.max(err[t >= t[-1] - 2.0]) <= 0.10


class JumpingCar(CarTrajectory):
    """``car``, moved by ``offset_m`` from ``t_jump_s`` (its own time) on: a target that jumps."""

    def __init__(self, car: CarTrajectory, t_jump_s: float, offset_m) -> None:  # noqa: D107
        self._car = car
        self.t_jump_s = t_jump_s
        self.offset_m = np.asarray(offset_m, dtype=float)

    def state(self, t_s: float) -> CarTruth:
        s = self._car.state(t_s)
        if t_s < self.t_jump_s:
            return s
        return CarTruth(s.t_s, s.p_enu_m + self.offset_m, s.v_enu_m_s, s.a_enu_m_s2, s.heading_rad, s.yaw_rate_rad_s)


def fly_jump(jump_m: float, duration_s: float, approach_speed_m_s: float = 5.0):
    """The circle car jumps ``jump_m`` East 4 s into the chase; returns the run, the mock's setpoints, figures."""
    cfg = dataclasses.replace(ChaseConfig(), safety=SafetyConfig(approach_speed_m_s=approach_speed_m_s))
    base = make_scenario("circle", seed=0)
    scenario = dataclasses.replace(base, car=JumpingCar(base.car, 4.0, [jump_m, 0.0]))
    seen: dict = {"states": []}

    def before(app, world):
        seen["rx"] = ReceivedSetpoints(world)

    def during(app, world):
        st = app.mission.state.value
        if not seen["states"] or seen["states"][-1][1] != st:
            seen["states"].append((app.clock.now() - app.chase_started_s, st))
        if app.loop.car.approach is not None and "approach_s" not in seen:
            seen["approach_s"] = app.clock.now()
        seen["status"] = app.status()
        return False

    run = run_mavlink(cfg, scenario, MavlinkSimOptions(duration_s=duration_s), before_chase=before, during_chase=during)
    t, q, c = run.truth_t_s, run.truth_quad_xy, run.truth_car_xy
    speed = np.hypot(*np.gradient(q, t, axis=0).T)
    err = np.hypot(*(q - c).T)
    t_a = seen.get("approach_s", t[-1])
    after = t >= t_a
    catch = np.flatnonzero(after & (err <= 1.0))
    t_catch = t[catch[0]] if catch.size else math.inf
    # How far the quad flew past the car, along the direction it approached from.
    i_a = int(np.searchsorted(t, t_a))
    u = (c[i_a] - q[i_a]) / np.linalg.norm(c[i_a] - q[i_a])
    past = float(np.max((q[after] - c[after]) @ u))
    return cfg, run, seen, dict(peak_speed_m_s=float(np.max(speed[after])), catch_s=t_catch - t_a,
                                overshoot_m=max(past, 0.0), after_catch_max_m=float(np.max(err[t >= t_catch]))
                                if catch.size else math.inf)


@pytest.mark.parametrize("jump_m, duration_s", [(20.0, 15.0), (50.0, 22.0)])
def test_a_far_car_jump_goes_through_safe_hold_and_a_speed_bounded_approach(jump_m, duration_s):
    cfg, run, seen, fig = fly_jump(jump_m, duration_s)
    print(f"car jump {jump_m:g} m: {fig}, mission {seen['states']}")
    states = [s for _, s in seen["states"]]
    assert "safe_hold" in states and states[-1] == "chasing"
    assert states.index("safe_hold") < len(states) - 1  # held, then chased again
    car_speed = 1.0  # the circle car
    assert fig["peak_speed_m_s"] <= car_speed + cfg.safety.approach_speed_m_s + 1.0  # never a sprint (11 m/s before)
    assert fig["overshoot_m"] <= 1.0  # it does not fly past the car (14.5 m before)
    assert fig["after_catch_max_m"] <= 1.5  # and stays on it once caught
    assert seen["status"]["car_reacquisitions"] == 1
    assert seen["status"]["car_rejected"]["jump_reinits"] == 1
    seen["rx"].check_inside_the_gate(cfg, np.zeros(3))


def test_an_offboard_loss_failsafe_is_reported_as_such_not_as_an_operator_takeover(caplog):
    # The companion's stream stalls (nothing reaches the autopilot): the mock PX4 leaves OFFBOARD
    # after COM_OF_LOSS_T (1 s) with "Failsafe: offboard signal lost" and system_status CRITICAL.
    seen: dict = {}

    def during(app, world):
        t = app.clock.now() - app.chase_started_s
        if t >= 2.0 and "stalled" not in seen:
            seen["stalled"] = True
            app.autopilot.send_setpoint = lambda setpoint: None
        seen["status"] = app.status()
        return app.mission.state.value == "failsafe"

    with caplog.at_level("INFO", logger="companion"):
        run = run_mavlink(ChaseConfig(), make_scenario("circle", seed=0), MavlinkSimOptions(duration_s=6.0),
                          during_chase=during)
    assert run.final_state == "failsafe"
    assert seen["status"]["failsafe_cause"] == "offboard_loss"
    assert "failsafe on AutopilotFailsafe (offboard_loss)" in caplog.text
    assert "OperatorTookOver" not in caplog.text
