"""The planning cycle: prediction -> reference -> MPC, and its fallbacks."""

import dataclasses
import math

import numpy as np
import pytest

import planner.planner as planner_module
from planner.config import PlannerConfig
from planner.errors import PlanningError
from planner.fallback import terminal_controller_input
from planner.planner import Planner
from planner.setpoint import sample_plan
from planner.types import IVX, IVY, IVZ, IX, IY, IZ, CarMeasurement, PlanStatus
from companion.config import ConfigKeyError, check


def _car(t, r=2.0, w=0.5):
    p = np.array([r * math.cos(w * t), r * math.sin(w * t)])
    v = np.array([-r * w * math.sin(w * t), r * w * math.cos(w * t)])
    return CarMeasurement(t_s=t, p_m=p, v_m_s=v, heading_rad=math.atan2(v[1], v[0]))


def _x0(x=2.0, y=0.0, z=2.0):
    x0 = np.zeros(10)
    x0[[IX, IY, IZ]] = [x, y, z]
    return x0


def _planner(**kw):
    return Planner(dataclasses.replace(PlannerConfig(), **kw))


def test_a_cycle_on_the_circle_is_optimal_and_aims_at_the_predicted_car():
    p = _planner()
    n, dt = p.cfg.mpc.horizon, p.cfg.mpc.dt_s
    for k in range(11):
        p.update_car(_car(0.1 * k))
    res = p.plan(1.0, _x0(*_car(1.0).p_m))
    assert res.status is PlanStatus.OPTIMAL and res.hard_feasible
    assert res.states.shape == (n + 1, 10) and res.inputs.shape == (n, 3)
    end = res.prediction.p_m[-1]
    truth = _car(1.0 + n * dt).p_m  # ctrv, one horizon ahead
    assert np.hypot(*(end - truth)) < 0.05
    assert np.hypot(res.states[-1, IX] - end[0], res.states[-1, IY] - end[1]) < 0.2


def _force_failure(p: Planner):
    for solver in p.mpc.solvers:
        solver.settings.max_iter = 1  # a real PIQP failure: iteration limit


def test_forced_solver_failure_without_a_previous_plan_uses_the_terminal_controller():
    p = _planner()
    p.update_car(_car(0.0))
    _force_failure(p)
    res = p.plan(0.0, _x0(0.0, -1.0))
    assert res.status is PlanStatus.FALLBACK_TERMINAL and not res.hard_feasible
    assert np.all(np.isfinite(res.states)) and np.all(np.isfinite(res.inputs))
    # It flies toward the car: the distance shrinks over the horizon.
    car = _car(0.0).p_m
    d = np.hypot(res.states[:, IX] - car[0], res.states[:, IY] - car[1])
    assert d[-1] < d[0]


def test_forced_solver_failure_after_a_good_plan_shifts_the_previous_plan():
    p = _planner()
    p.update_car(_car(0.0))
    good = p.plan(0.0, _x0())
    assert good.status is PlanStatus.OPTIMAL
    _force_failure(p)
    dt = p.cfg.mpc.dt_s
    p.update_car(_car(dt))
    res = p.plan(dt, good.states[1])
    assert res.status is PlanStatus.FALLBACK_SHIFTED
    assert np.allclose(res.states[:20], good.states[1:])
    assert np.all(np.isfinite(res.states))


def test_a_budget_in_the_config_does_not_change_the_plan_the_companion_holds_it():
    cfg = PlannerConfig()
    tight_solver = dataclasses.replace(cfg.mpc.solver, time_budget_s=1e-9)
    tight = dataclasses.replace(cfg, mpc=dataclasses.replace(cfg.mpc, solver=tight_solver))
    plans = []
    for c in (cfg, tight):
        p = Planner(c)
        p.update_car(_car(0.0))
        plans.append(p.plan(0.0, _x0()))
    assert plans[1].status is PlanStatus.OPTIMAL
    assert np.array_equal(plans[0].states, plans[1].states) and np.array_equal(plans[0].inputs, plans[1].inputs)
    assert plans[1].solve_time_s > 0.0  # PIQP's own measurement, reported


def test_hold_is_the_last_resort_when_every_other_plan_is_not_finite(monkeypatch):
    p = _planner()
    p.update_car(_car(0.0))
    _force_failure(p)
    monkeypatch.setattr(planner_module, "terminal_plan", lambda *a, **k: (np.full((21, 10), np.nan), np.zeros((20, 3))))
    res = p.plan(0.0, _x0(1.0, 1.0))
    assert res.status is PlanStatus.HOLD
    assert np.allclose(res.states[:, [IX, IY, IZ]], [1.0, 1.0, 2.0]) and np.all(res.states[:, IVX] == 0.0)


def test_terminal_controller_uses_the_largest_admissible_tilt_toward_a_far_car():
    p = _planner()
    u = terminal_controller_input(p.model, _x0(0.0, 0.0), np.array([10.0, 0.0]), 0.35)
    assert u[0] == pytest.approx(0.35) and abs(u[1]) < 1e-9 and u[2] == pytest.approx(p.model.u_hover[2])


def test_bad_configuration_and_input_are_rejected():
    with pytest.raises(ConfigKeyError, match="predictor: expected one of"):
        check(dataclasses.replace(PlannerConfig(), predictor="kalman"))
    with pytest.raises(ConfigKeyError, match="reference_end: expected one of"):
        check(dataclasses.replace(PlannerConfig(), reference_end="somewhere"))
    p = _planner()
    with pytest.raises(PlanningError):
        p.plan(0.0, _x0())  # no car yet
    p.update_car(_car(0.0))
    with pytest.raises(PlanningError):
        p.plan(0.0, np.full(10, np.nan))


def test_plan_samples_interpolate_between_knots_and_hit_them_exactly():
    p = _planner()
    p.update_car(_car(0.0))
    res = p.plan(0.0, _x0())
    dt = p.cfg.mpc.dt_s
    s = sample_plan(res, 3 * dt, p.cfg.model.mass_kg, p.cfg.model.g_m_s2)
    assert np.allclose(s.p_m, res.states[3, [IX, IY, IZ]])
    mid = sample_plan(res, 3.5 * dt, p.cfg.model.mass_kg, p.cfg.model.g_m_s2)
    lo, hi = res.states[3, [IX, IY]], res.states[4, [IX, IY]]
    assert np.all(mid.p_m[:2] >= np.minimum(lo, hi) - 1e-6) and np.all(mid.p_m[:2] <= np.maximum(lo, hi) + 1e-6)
    assert np.all(np.isfinite(mid.a_m_s2))


def test_paper_reference_end_is_at_rest():
    p = _planner(reference_end="paper")
    p.update_car(_car(0.0))
    res = p.plan(0.0, _x0())
    assert np.allclose(res.reference[-1, [IVX, IVY]], 0.0)


def test_each_solve_starts_from_the_previous_plan_and_is_leashed_to_the_measurement_when_far():
    p = _planner()
    p.update_car(_car(0.0))
    first = p.plan(0.0, _x0())
    dt = p.cfg.mpc.dt_s
    near = first.states[1].copy()
    near[IX] += 0.1  # the vehicle is 10 cm off its plan: keep planning from the plan
    x0, from_plan = p.initial_state(dt, near)
    assert from_plan and np.allclose(x0, first.states[1])
    far = first.states[1].copy()
    far[IX] += 2.0 * p.cfg.x0_reset_m  # beyond x0_reset_m: pulled to within it, not stepped onto the measurement
    far[IVY] += 2.0 * p.cfg.x0_reset_m_s
    x0, from_plan = p.initial_state(dt, far)
    assert not from_plan
    assert x0[IX] == pytest.approx(far[IX] - p.cfg.x0_reset_m) and x0[IY] == pytest.approx(far[IY])
    assert x0[IVY] == pytest.approx(far[IVY] - p.cfg.x0_reset_m_s)
    keep = [i for i in range(len(x0)) if i not in (IX, IY, IVX, IVY, IZ, IVZ)]
    assert np.allclose(x0[keep], first.states[1][keep])  # the plan's tilt: never the measured trim


def test_measured_source_takes_position_and_velocity_but_never_the_measured_tilt():
    from planner.types import IDTH, ITH, IVZ

    p = _planner(x0_source="measured")
    p.update_car(_car(0.0))
    first = p.plan(0.0, _x0())
    dt = p.cfg.mpc.dt_s
    meas = first.states[1].copy()
    meas[[IX, IVX, IVZ]] += [0.05, 0.1, 0.05]
    meas[ITH] += 0.05  # trim against drag: not an acceleration the model should start with
    x0, from_plan = p.initial_state(dt, meas)
    assert from_plan
    assert x0[IX] == meas[IX] and x0[IVX] == meas[IVX] and x0[IVZ] == meas[IVZ]
    assert x0[ITH] == first.states[1][ITH] and x0[IDTH] == first.states[1][IDTH]
    with pytest.raises(ConfigKeyError, match="x0_source"):
        check(dataclasses.replace(PlannerConfig(), x0_source="somewhere"))


def test_a_chase_that_keeps_needing_slack_while_the_car_gets_away_is_held_then_retried():
    from planner.convergence import ConvergenceConfig, ConvergenceMonitor

    m = ConvergenceMonitor(ConvergenceConfig(window_s=5.0, hold_s=5.0))
    flagged = [m.update(0.04 * k, 2.0 + 0.1 * k, bad=True) for k in range(200)]
    first = flagged.index(True)
    assert 0.04 * first >= 0.9 * 5.0  # needs a full window of evidence
    t = 0.04 * first
    assert m.holding(t + 4.9) and not m.holding(t + 5.1)


def test_a_slow_but_clean_approach_is_not_flagged():
    from planner.convergence import ConvergenceMonitor

    m = ConvergenceMonitor()
    # A fast car pulls away from a quad still accelerating: distance grows, no slack used.
    assert not any(m.update(0.04 * k, 2.0 + 0.2 * k, bad=False) for k in range(300))


def test_a_far_plan_stays_inside_the_autopilots_limits_and_approaches_at_bounded_speed():
    from planner.types import IPHI, ITH

    p = _planner()
    ap, g = p.cfg.autopilot, p.cfg.model.g_m_s2
    for k in range(11):
        p.update_car(_car(0.1 * k))
    res = p.plan(1.0, _x0(22.0, 0.0))  # 20 m from the car
    assert res.status is PlanStatus.OPTIMAL
    # The QP's boxes are per axis (docs/method.md): each axis within the autopilot's limit.
    assert np.abs(res.states[:, [ITH, IPHI]]).max() <= math.atan(ap.accel_max_m_s2 / g) + 1e-6
    assert np.abs(res.states[:, [IVX, IVY]]).max() <= ap.speed_max_m_s + 1e-6
    # The approach reference closes at most at approach.speed_m_s relative to the car.
    rel = np.hypot(res.reference[:, IVX] - res.prediction.v_m_s[:, 0], res.reference[:, IVY] - res.prediction.v_m_s[:, 1])
    assert rel.max() <= p.cfg.approach.speed_m_s + 1e-6
    # ...and by the horizon's end it is closing in on the car (from rest it first drifts back).
    r = res.reference[-1, [IX, IY]] - res.prediction.p_m[-1]
    w = res.reference[-1, [IVX, IVY]] - res.prediction.v_m_s[-1]
    assert float(r @ w) < 0.0


def test_without_the_approach_the_reference_is_the_min_jerk_path_to_the_car():
    # The companion's re-acquisition chases a bounded approach point: no second closing speed.
    a, b = _planner(), _planner()
    for k in range(11):
        a.update_car(_car(0.1 * k))
        b.update_car(_car(0.1 * k))
    far, plain = a.plan(1.0, _x0(22.0, 0.0)), b.plan(1.0, _x0(22.0, 0.0), approach=False)
    end = plain.reference[-1, [IX, IY]]
    assert np.allclose(end, plain.prediction.p_m[-1], atol=1e-9)  # the min-jerk end point: the car
    assert not np.allclose(far.reference[-1, [IX, IY]], end, atol=1.0)  # the approach stops short of it

