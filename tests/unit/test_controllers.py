"""Every controller behind the planner's interface (planner/controllers.py, issue 11 "Baselines").

One contract for all of them (mpc, follow, px4-like, ardupilot-like, oracle), then what each
baseline is: the follower streams the car estimate at the sampled instant, the PX4 model's
target filter is PX4's second-order reference model, the ArduPilot model's command is
ModeFollow's, the oracle predicts with the truth it is given.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from companion.config import load_config
from companion.errors import ConfigError
from planner.baseline_models import ArduPilotFollowModel, Px4FollowMeModel, sqrt_controller_speed
from planner.config import PlannerConfig
from planner.controllers import BASELINES, make_baseline, make_controller
from planner.errors import PlanningError
from planner.follow import FollowController
from planner.planner import Planner, plan_state_at
from planner.setpoint import sample_plan
from planner.types import IX, IY, IZ, N_INPUTS, N_STATES, CarMeasurement, PlanResult, PlanStatus

CFG = dataclasses.replace(PlannerConfig(), predictor="cv")


def _car(t, p=(0.0, 0.0), v=(1.0, 0.0)):
    p, v = np.array(p, dtype=float), np.array(v, dtype=float)
    return CarMeasurement(t, p + t * v, v)


def _future(t):
    return np.array([t, 0.0]), np.array([1.0, 0.0]), np.zeros(2)


def _quad(x=0.0, y=0.0, z=2.0, vx=0.0):
    q = np.zeros(N_STATES)
    q[IX], q[IY], q[IZ], q[1] = x, y, z, vx
    return q


@pytest.mark.parametrize("name", BASELINES)
def test_every_controller_keeps_the_planner_contract(name):
    c = make_baseline(name, CFG, future=_future)
    n = CFG.mpc.horizon
    for k in range(30):
        t = 0.04 * k
        c.update_car(_car(t))
        res = c.plan(t, _quad(x=t, vx=1.0))
        assert isinstance(res, PlanResult)
        assert res.states.shape == (n + 1, N_STATES) and res.inputs.shape == (n, N_INPUTS)
        assert np.all(np.isfinite(res.states)) and np.all(np.isfinite(res.inputs))
        assert res.status in (PlanStatus.OPTIMAL, PlanStatus.SOFT)
    c.restart()
    c.update_car(_car(1.2))
    assert np.all(np.isfinite(c.plan(1.2, _quad(x=1.2, vx=1.0)).states))
    hold = c.hold(1.3, _quad(x=5.0))
    assert hold.status is PlanStatus.HOLD and hold.states[0, IX] == 5.0


def test_the_config_chooses_mpc_or_follow():
    assert isinstance(make_controller(CFG), Planner)
    assert isinstance(make_controller(dataclasses.replace(CFG, controller="follow")), FollowController)


@pytest.mark.parametrize("name", ["px4-like", "ardupilot-like", "oracle"])
def test_bench_only_baselines_are_refused_in_a_flight_config(name, tmp_path):
    with pytest.raises(PlanningError, match="simulation-only"):
        make_controller(dataclasses.replace(CFG, controller=name))
    path = tmp_path / "chase.yaml"
    path.write_text(f"planner:\n  controller: {name}\n")
    with pytest.raises(ConfigError, match=f"planner.controller: expected one of mpc, follow, got '{name}'"):
        load_config(str(path))


def test_follow_config_loads(tmp_path):
    path = tmp_path / "chase.yaml"
    path.write_text("planner:\n  controller: follow\n")
    assert load_config(str(path)).planner.controller == "follow"


def test_the_follower_streams_the_car_estimate_at_the_sampled_instant():
    c = FollowController(CFG)
    c.update_car(_car(1.0))  # car at (1, 0) moving +x at 1 m/s
    res = c.plan(1.0, _quad(x=1.2, y=0.1, vx=1.0))
    lead = 0.03
    s = sample_plan(res, 1.0 + lead, CFG.model.mass_kg, CFG.model.g_m_s2)
    assert s.p_m[:2] == pytest.approx([1.0 + lead, 0.0], abs=1e-6)
    assert s.v_m_s[:2] == pytest.approx([1.0, 0.0], abs=1e-6)
    assert s.a_m_s2[:2] == pytest.approx([0.0, 0.0], abs=1e-9)
    assert s.p_m[2] == pytest.approx(CFG.follow_height_m, abs=1e-6)


def test_the_follower_feeds_the_turning_cars_acceleration_forward():
    cfg = dataclasses.replace(PlannerConfig(), predictor="ctrv")
    c = FollowController(cfg)
    omega, r = 0.5, 2.0
    for k in range(40):  # a car on a 2 m circle at 1 m/s: centripetal 0.5 m/s^2
        t = 0.04 * k
        th = omega * t
        c.update_car(CarMeasurement(t, np.array([r * math.cos(th), r * math.sin(th)]),
                                    np.array([-math.sin(th), math.cos(th)]) * r * omega, th + math.pi / 2, omega))
    res = c.plan(1.56, _quad(x=r * math.cos(0.78), y=r * math.sin(0.78)))
    s = sample_plan(res, 1.56, cfg.model.mass_kg, cfg.model.g_m_s2)
    assert float(np.hypot(*s.a_m_s2[:2])) == pytest.approx(r * omega * omega, rel=0.05)


def test_far_from_the_car_the_follower_approaches_at_bounded_speed_from_where_it_is():
    c = FollowController(CFG)
    c.update_car(_car(0.0, p=(20.0, 0.0), v=(0.0, 0.0)))
    res = c.plan(0.0, _quad())
    assert res.states[0, IX] == pytest.approx(0.0, abs=1e-9)  # no jump to the car
    speed = np.hypot(res.states[:, 1], res.states[:, 5])
    assert speed.max() <= CFG.approach.speed_m_s + 1e-9
    assert speed[-1] > 0.5  # and it does close in


def test_the_follower_never_asks_more_than_the_autopilots_speed_limit():
    cfg = dataclasses.replace(CFG, autopilot=dataclasses.replace(CFG.autopilot, speed_max_m_s=5.0))
    c = FollowController(cfg)
    c.update_car(_car(0.0, v=(9.0, 0.0)))
    res = c.plan(0.0, _quad(vx=9.0))
    assert np.hypot(res.states[:, 1], res.states[:, 5]).max() <= 5.0 + 1e-9


def test_px4_target_filter_is_a_1_rad_s_second_order_reference_model():
    m = Px4FollowMeModel(CFG)
    m.filter_step(0.0, np.zeros(2), np.zeros(2))
    for k in range(1, 101):  # a 1 m step of the target's position, no velocity: 1 s
        m.filter_step(0.01 * k, np.array([1.0, 0.0]), np.zeros(2))
    # wn = 1, zeta = 0.7071 step response at t = 1 s: 1 - e^-0.7071 (cos 0.7071 + sin 0.7071) = 0.305
    assert m._p[0] == pytest.approx(0.305, abs=0.01)


def test_px4_model_tracks_a_constant_velocity_target_without_lag_once_settled():
    m = Px4FollowMeModel(CFG)
    for k in range(400):
        t = 0.04 * k
        m.update_car(_car(t))
        res = m.plan(t, _quad(x=t, vx=1.0))
    assert res.states[0, IX] == pytest.approx(0.04 * 399, abs=1e-3)
    assert res.states[0, 1] == pytest.approx(1.0, abs=1e-3)


def test_ardupilot_command_is_target_velocity_plus_foll_pos_p_times_distance():
    m = ArduPilotFollowModel(CFG)
    v = m.velocity_command(np.array([0.0, 0.0]), np.array([2.0, 0.0]), np.array([1.0, 0.0]))
    assert v == pytest.approx([1.0 + 0.1 * 2.0, 0.0])
    # Near the target the sqrt controller's linear part caps the relative speed: p * d = 1.0 * 0.05.
    assert sqrt_controller_speed(0.05, 1.0, 1.25) == pytest.approx(0.05)
    far = m.velocity_command(np.zeros(2), np.array([300.0, 0.0]), np.zeros(2))
    assert np.hypot(*far) == pytest.approx(CFG.autopilot.speed_max_m_s)  # WPNAV_SPEED caps it


def test_the_oracle_predicts_with_the_truth_it_is_given():
    c = make_baseline("oracle", CFG, future=_future)
    c.update_car(_car(0.0, p=(50.0, 50.0)))  # a wrong measurement: ignored
    res = c.plan(1.0, _quad(x=1.0, vx=1.0))
    n, dt = CFG.mpc.horizon, CFG.mpc.dt_s
    assert res.prediction.p_m[:, 0] == pytest.approx(1.0 + dt * np.arange(n + 1))
    with pytest.raises(PlanningError, match="true future"):
        make_baseline("oracle", CFG)


@pytest.mark.parametrize("name", ["follow", "px4-like", "ardupilot-like"])
def test_the_approach_continues_from_the_previous_plan_not_from_the_lagging_vehicle(name):
    c = make_baseline(name, CFG)
    c.update_car(_car(0.0, p=(20.0, 0.0), v=(0.0, 0.0)))
    first = c.plan(0.0, _quad())
    c.update_car(_car(0.2, p=(20.0, 0.0), v=(0.0, 0.0)))
    # The vehicle lags the plan by 0.3 m and flies 1 m/s slower: the approach goes on from the plan
    # (restarted from the vehicle each cycle, nothing would brake a vehicle flying the wrong way).
    k = 5
    lagging = first.states[k].copy()
    lagging[IX] -= 0.3
    lagging[1] -= 1.0
    second = c.plan(0.2, lagging)
    assert second.states[0, IX] == pytest.approx(first.states[k, IX], abs=1e-9)
    assert second.states[0, 1] == pytest.approx(first.states[k, 1], abs=1e-9)


# Not px4-like: its near-car reference is the car's, 5 m (its approach distance) from the vehicle
# here, beyond x0_reset_m: a reset to the vehicle by design.
@pytest.mark.parametrize("name", ["follow", "ardupilot-like"])
def test_crossing_into_the_approach_keeps_the_setpoint_where_the_previous_plan_had_it(name):
    # The outdoor follow chase over MAVLink (seed 0): the car drives off at 5 m/s from under a
    # vehicle still at rest; once it is approach.distance_m away the approach took over from the
    # vehicle's own state (its velocity is far from the near-car plan's), and the setpoint jumped
    # 1.03 m back from the car to the vehicle in one 20 ms cycle: the gate rejected it (step).
    c = make_baseline(name, CFG)
    d0 = c.approach_distance_m - 0.5
    car_v = (5.0, 0.0)
    for k in range(-25, 1):  # the estimate has settled on the car's velocity
        c.update_car(_car(0.04 * k, p=(d0, 0.0), v=car_v))
    near = c.plan(0.0, _quad())
    t = 0.2  # the car is now 0.5 m beyond the approach distance
    c.update_car(_car(t, p=(d0, 0.0), v=car_v))
    far = c.plan(t, _quad())
    step = np.abs(far.states[0, [IX, IY]] - plan_state_at(near, t)[[IX, IY]])
    assert step.max() <= 1e-6  # a new plan at the same instant: the previous plan's position there


@pytest.mark.parametrize("name", ["follow", "px4-like", "ardupilot-like"])
def test_a_vehicle_lagging_the_approach_beyond_the_reset_distance_pulls_the_setpoint_along_not_back(name):
    # ArduCopter GUIDED lagging the follower's approach by more than x0_reset_m (outdoor, seed 0):
    # restarted from the vehicle, the setpoint stepped back 3 m in one cycle and the gate rejected it.
    c = make_baseline(name, CFG)
    c.update_car(_car(0.0, p=(40.0, 0.0), v=(0.0, 0.0)))
    first = c.plan(0.0, _quad())
    c.update_car(_car(0.2, p=(40.0, 0.0), v=(0.0, 0.0)))
    k = 5
    lag = CFG.x0_reset_m + 1.0
    lagging = first.states[k].copy()
    lagging[IX] -= lag
    second = c.plan(0.2, lagging)
    # On the leash: x0_reset_m from the vehicle, i.e. 1 m back from the plan, not the whole 4 m.
    assert first.states[k, IX] - second.states[0, IX] == pytest.approx(lag - CFG.x0_reset_m, abs=1e-9)
