"""Predictor strategies (DESIGN.md §3): cv, ctrv and the paper's Chebyshev-centre heuristic."""

import dataclasses
import math

import numpy as np
import pytest

from planner.chebyshev import chebyshev_centre, predicted_set
from planner.config import PREDICTORS, BoundsConfig, MpcConfig, PlannerConfig
from planner.errors import PlanningError
from planner.predictors import (
    ConstantTurnRatePredictor,
    ConstantVelocityPredictor,
    PaperPredictor,
    make_predictor,
)
from planner.types import CarMeasurement
from companion.config import ConfigKeyError, check

N, DT = 20, 0.1
CENTRE, RADIUS = np.array([1.0, -2.0]), 2.0


def config(predictor="ctrv", **changes):
    return dataclasses.replace(
        PlannerConfig(predictor=predictor, mpc=MpcConfig(horizon=N, dt_s=DT)), **changes
    )


def on_circle(t, omega, phase=0.3):
    """Exact state of a car on the circle (CENTRE, RADIUS) turning at omega (rad/s)."""
    ang = phase + omega * t
    p = CENTRE + RADIUS * np.array([math.cos(ang), math.sin(ang)])
    v = RADIUS * omega * np.array([-math.sin(ang), math.cos(ang)])
    return p, v


def circle_car(t, omega, yaw_rate=math.nan, heading=math.nan):
    p, v = on_circle(t, omega)
    return CarMeasurement(t_s=t, p_m=p, v_m_s=v, heading_rad=heading, yaw_rate_rad_s=yaw_rate)


def test_cv_is_exact_on_a_straight_line_including_latency():
    pred = make_predictor(config("cv"))
    p0, v0 = np.array([1.0, 2.0]), np.array([0.5, -0.3])
    pred.update(CarMeasurement(t_s=1.0, p_m=p0, v_m_s=v0))
    out = pred.predict(1.05)
    times = 0.05 + DT * np.arange(N + 1)
    np.testing.assert_allclose(out.p_m, p0 + times[:, None] * v0, atol=1e-12)
    np.testing.assert_allclose(out.v_m_s, np.tile(v0, (N + 1, 1)), atol=1e-12)
    np.testing.assert_array_equal(out.a_m_s2, np.zeros((N + 1, 2)))
    assert out.t_s == 1.05 and out.dt_s == DT
    assert np.all(np.isnan(out.centre_m)) and math.isnan(out.radius_m)


@pytest.mark.parametrize("omega", [0.5, -0.8])
def test_ctrv_is_exact_on_a_circle_with_the_true_yaw_rate(omega):
    pred = make_predictor(config("ctrv"))
    pred.update(circle_car(3.0, omega, yaw_rate=omega))
    out = pred.predict(3.04)
    for k in range(N + 1):
        p, v = on_circle(3.04 + k * DT, omega)
        np.testing.assert_allclose(out.p_m[k], p, atol=1e-9)
        np.testing.assert_allclose(out.v_m_s[k], v, atol=1e-9)
        np.testing.assert_allclose(out.a_m_s2[k], -(omega**2) * (p - CENTRE), atol=1e-9)


@pytest.mark.parametrize("omega", [0.5, -0.8])
def test_ctrv_estimate_converges_on_a_noiseless_circle_with_irregular_steps_across_pi(omega):
    rng = np.random.default_rng(3)
    pred = ConstantTurnRatePredictor(config("ctrv"))
    t = 0.0
    for _ in range(150):  # ~15 s: the velocity direction passes +-pi more than once
        pred.update(circle_car(t, omega))
        t += rng.uniform(0.05, 0.15)
    assert pred.yaw_rate_estimate_rad_s == pytest.approx(omega, abs=1e-9)
    out = pred.predict(t)
    p_end, _ = on_circle(t + N * DT, omega)
    np.testing.assert_allclose(out.p_m[-1], p_end, atol=1e-8)


def test_ctrv_estimate_uses_heading_differences_when_the_heading_is_known():
    pred = ConstantTurnRatePredictor(config("ctrv"))
    for i in range(30):
        t = 0.1 * i
        _, v = on_circle(t, 0.5)
        # Heading = velocity direction minus a constant slip: the same turn rate.
        pred.update(circle_car(t, 0.5, heading=math.atan2(v[1], v[0]) - 0.1))
    assert pred.yaw_rate_estimate_rad_s == pytest.approx(0.5, abs=1e-9)


def noisy_circle_estimates(tau_s, seed=11):
    """Turn-rate estimates after 3 s on a 1 m/s circle at ~10 Hz with 5 mm(/s) noise."""
    rng = np.random.default_rng(seed)
    pred = ConstantTurnRatePredictor(config("ctrv", yaw_rate_smoothing_s=tau_s))
    t, after_3s = 0.0, []
    while t < 30.0:
        p, v = on_circle(t, 0.5)
        car = CarMeasurement(
            t_s=t, p_m=p + rng.normal(0.0, 0.005, 2), v_m_s=v + rng.normal(0.0, 0.005, 2)
        )
        pred.update(car)
        if t >= 3.0:
            after_3s.append(pred.yaw_rate_estimate_rad_s)
        t += 0.1 + rng.uniform(-0.02, 0.02)
    return np.array(after_3s)


def test_ctrv_smoothed_estimate_on_a_noisy_circle_is_steady_and_unbiased():
    est = noisy_circle_estimates(1.0)
    assert np.std(est) < 0.05
    assert abs(np.mean(est) - 0.5) < 0.02


def test_ctrv_raw_differences_on_the_same_noisy_circle_are_too_noisy():
    # Without smoothing the same data give omega noise that moves the end point by
    # ~omega_noise * (N dt)^2 * v / 2, tenths of a metre: the smoothing is what passes the bound.
    assert np.std(noisy_circle_estimates(0.0)) > 0.05


def test_ctrv_slow_samples_leave_the_estimate_unchanged():
    pred = ConstantTurnRatePredictor(config("ctrv"))
    for i in range(10):
        pred.update(circle_car(0.1 * i, 0.5))
    before = pred.yaw_rate_estimate_rad_s
    pred.update(CarMeasurement(t_s=1.0, p_m=np.zeros(2), v_m_s=np.array([0.01, -0.02])))
    pred.update(CarMeasurement(t_s=1.1, p_m=np.zeros(2), v_m_s=np.array([-0.02, 0.01])))
    assert pred.yaw_rate_estimate_rad_s == before


@pytest.mark.parametrize("omega", [0.0, 1e-9, 1e-7, 6e-7, 1e-6, 1e-5, 1e-4])
def test_ctrv_arc_is_accurate_as_the_turn_rate_goes_to_zero(omega):
    p0, v0 = np.array([0.5, -0.5]), np.array([3.0, 4.0])
    pred = make_predictor(config("ctrv"))
    pred.update(CarMeasurement(t_s=0.0, p_m=p0, v_m_s=v0, yaw_rate_rad_s=omega))
    out = pred.predict(0.0)
    tau = DT * np.arange(N + 1)
    x = omega * tau
    # Series to x^5, exact in double precision for |x| <= 2e-4.
    s = tau * (1.0 - x**2 / 6.0 + x**4 / 120.0)
    c = tau * (x / 2.0 - x**3 / 24.0 + x**5 / 720.0)
    ref = p0 + np.column_stack([s * v0[0] - c * v0[1], c * v0[0] + s * v0[1]])
    np.testing.assert_allclose(out.p_m, ref, rtol=0.0, atol=1e-13)


def _decaying_arc(p0, v0, omega, decay_s, times, steps=200_000):
    """The decaying turn integrated numerically (trapezoid on a fine grid): positions at ``times``."""
    t = np.linspace(0.0, times[-1], steps + 1)
    psi = omega * decay_s * (1.0 - np.exp(-t / decay_s))
    c, s = np.cos(psi), np.sin(psi)
    v = np.stack([c * v0[0] - s * v0[1], s * v0[0] + c * v0[1]], axis=1)
    p = p0 + np.concatenate([[[0.0, 0.0]], np.cumsum(0.5 * (v[1:] + v[:-1]) * (t[1] - t[0]), axis=0)])
    return np.array([[np.interp(x, t, p[:, 0]), np.interp(x, t, p[:, 1])] for x in times])


@pytest.mark.parametrize("omega,latency", [(1.3, 0.0), (-2.0, 0.05)])
def test_ctrv_turn_rate_decaying_over_the_horizon_follows_the_integrated_arc(omega, latency):
    pred = make_predictor(config("ctrv", yaw_rate_decay_s=0.5))
    p0, v0 = np.array([1.0, 2.0]), np.array([1.0, 0.5])
    pred.update(CarMeasurement(t_s=1.0, p_m=p0, v_m_s=v0, heading_rad=0.46, yaw_rate_rad_s=omega))
    out = pred.predict(1.0 + latency)
    times = latency + DT * np.arange(N + 1)
    # 0.1 mm: the chords of 8 pieces per stage at this test's dt = 0.1 s (~3e-5 m; 0.04 s flies: ~5 um).
    np.testing.assert_allclose(out.p_m, _decaying_arc(p0, v0, omega, 0.5, times), atol=1e-4)
    psi = omega * 0.5 * (1.0 - np.exp(-times / 0.5))  # the velocity turned by the exact heading change
    np.testing.assert_allclose(np.arctan2(out.v_m_s[:, 1], out.v_m_s[:, 0]),
                               np.unwrap(math.atan2(v0[1], v0[0]) + psi), atol=1e-12)
    np.testing.assert_allclose(np.linalg.norm(out.v_m_s, axis=1), np.linalg.norm(v0), rtol=1e-12)
    rate = omega * np.exp(-times / 0.5)  # a = rate x v: |a| = |rate| |v|, across the velocity
    np.testing.assert_allclose(np.linalg.norm(out.a_m_s2, axis=1), np.abs(rate) * np.linalg.norm(v0), rtol=1e-12)
    # Far shorter than the constant turn: at the end of a 2 s horizon (N dt) the heading has turned
    # omega T (1 - e^-4) ~ 0.49 omega, not 2 omega.
    constant = make_predictor(config("ctrv"))
    constant.update(CarMeasurement(t_s=1.0, p_m=p0, v_m_s=v0, heading_rad=0.46, yaw_rate_rad_s=omega))
    assert np.linalg.norm(out.p_m[-1] - constant.predict(1.0 + latency).p_m[-1]) > 0.5


def test_ctrv_turn_rate_decaying_very_slowly_is_the_constant_turn():
    car = CarMeasurement(t_s=0.0, p_m=np.array([1.0, 2.0]), v_m_s=np.array([1.0, 0.5]), yaw_rate_rad_s=0.9)
    slow, constant = make_predictor(config("ctrv", yaw_rate_decay_s=1e9)), make_predictor(config("ctrv"))
    slow.update(car)
    constant.update(car)
    a, b = slow.predict(0.03), constant.predict(0.03)
    np.testing.assert_allclose(a.p_m, b.p_m, atol=1e-8)
    np.testing.assert_allclose(a.v_m_s, b.v_m_s, atol=1e-8)
    np.testing.assert_allclose(a.a_m_s2, b.a_m_s2, atol=1e-8)


def test_ctrv_without_any_turn_rate_falls_back_to_constant_velocity():
    car = CarMeasurement(t_s=2.0, p_m=np.array([1.0, 1.0]), v_m_s=np.array([1.0, 2.0]))
    ctrv, cv = make_predictor(config("ctrv")), make_predictor(config("cv"))
    ctrv.update(car)
    cv.update(car)
    np.testing.assert_allclose(ctrv.predict(2.1).p_m, cv.predict(2.1).p_m, atol=1e-12)


def straight_car(t, heading=math.nan):
    return CarMeasurement(
        t_s=t, p_m=np.array([t, 0.5 * t]), v_m_s=np.array([1.0, 0.5]), heading_rad=heading
    )


def test_paper_centre_is_the_chebyshev_centre_of_the_rolled_out_set_within_b_f():
    pred = make_predictor(config("paper"))
    for i in range(15):
        pred.update(straight_car(0.1 * i, heading=0.2))
    out = pred.predict(1.45)
    apex = np.array([1.45, 0.725])  # the last car (t = 1.4) extrapolated 50 ms
    b = pred.learner.bounds()
    expected_set = predicted_set(
        apex, 0.2 + b.delta_lo_rad, 0.2 + b.delta_hi_rad, b.v_bar_m_s * N * DT
    )
    centre, radius = chebyshev_centre(expected_set)
    np.testing.assert_allclose(out.centre_m, centre, atol=1e-12)
    assert out.radius_m == pytest.approx(radius, abs=1e-12)
    np.testing.assert_allclose(pred.last_set.apex_m, apex, atol=1e-12)
    assert pred.last_set.half_angle_rad == pytest.approx(expected_set.half_angle_rad, abs=1e-12)
    np.testing.assert_allclose(out.p_m[0], apex, atol=1e-12)
    np.testing.assert_allclose(out.p_m[-1], centre, atol=1e-12)
    np.testing.assert_allclose(out.p_m[10], 0.5 * (apex + centre), atol=1e-12)
    v_expected = np.tile((centre - apex) / (N * DT), (N + 1, 1))
    np.testing.assert_allclose(out.v_m_s, v_expected, atol=1e-12)
    np.testing.assert_array_equal(out.a_m_s2, np.zeros((N + 1, 2)))
    assert out.bf_radius_m == pytest.approx(2.5 * N * DT)
    assert np.linalg.norm(out.centre_m - apex) <= out.bf_radius_m


def test_paper_centre_lies_beyond_a_straight_1_m_s_car_with_the_default_bounds():
    """With defaults v_bar = 0.2*2.5 + 0.8*1 = 1.3 m/s, a = 0.2*pi/6: 2.6/(1+sin a) = 2.354 m."""
    pred = make_predictor(config("paper"))
    for i in range(10):
        pred.update(
            CarMeasurement(t_s=0.1 * i, p_m=np.array([0.1 * i, 0.0]), v_m_s=np.array([1.0, 0.0]))
        )
    out = pred.predict(0.9)
    a = 0.2 * math.pi / 6.0
    dist = np.linalg.norm(out.centre_m - out.p_m[0])
    assert dist == pytest.approx(1.3 * N * DT / (1.0 + math.sin(a)), abs=1e-12)
    assert dist / (1.0 * N * DT) == pytest.approx(1.177, abs=1e-3)  # 18 % beyond the car


def test_paper_with_no_known_direction_centres_on_the_car():
    pred = make_predictor(config("paper"))
    pred.update(CarMeasurement(t_s=0.0, p_m=np.array([2.0, 3.0]), v_m_s=np.zeros(2)))
    out = pred.predict(0.0)
    np.testing.assert_allclose(out.centre_m, [2.0, 3.0], atol=1e-12)
    assert out.radius_m == pytest.approx(2.5 * N * DT)  # the whole B_f, priors' speed


def test_paper_keeps_the_last_direction_while_the_car_stands():
    pred = make_predictor(config("paper"))
    pred.update(CarMeasurement(t_s=0.0, p_m=np.zeros(2), v_m_s=np.array([0.0, 1.0])))
    pred.update(CarMeasurement(t_s=0.1, p_m=np.array([0.0, 0.1]), v_m_s=np.zeros(2)))
    out = pred.predict(0.1)
    assert out.centre_m[1] > 1.0 and abs(out.centre_m[0]) < 1e-9  # still ahead, northwards


def test_unknown_predictor_name_lists_the_valid_names():
    with pytest.raises(PlanningError) as err:
        make_predictor(config("kalman"))
    for name in PREDICTORS:
        assert name in str(err.value)


@pytest.mark.parametrize("name", PREDICTORS)
def test_predict_before_any_update_is_an_error(name):
    with pytest.raises(PlanningError, match="before any car measurement"):
        make_predictor(config(name)).predict(0.0)


@pytest.mark.parametrize("name", PREDICTORS)
def test_older_measurement_is_rejected_and_changes_nothing(name):
    pred = make_predictor(config(name))
    for i in range(5):
        pred.update(circle_car(0.1 * i + 1.0, 0.5))
    before = pred.predict(1.5)
    with pytest.raises(PlanningError, match="older"):
        pred.update(circle_car(0.2, -3.0))
    with pytest.raises(PlanningError):
        pred.update(CarMeasurement(t_s=2.0, p_m=np.zeros(2), v_m_s=np.array([math.nan, 0.0])))
    after = pred.predict(1.5)
    np.testing.assert_array_equal(after.p_m, before.p_m)
    np.testing.assert_array_equal(after.v_m_s, before.v_m_s)


@pytest.mark.parametrize("name", PREDICTORS)
def test_predicting_before_the_latest_measurement_is_an_error(name):
    pred = make_predictor(config(name))
    pred.update(circle_car(1.0, 0.5))
    with pytest.raises(PlanningError, match="before the latest"):
        pred.predict(0.9)


@pytest.mark.parametrize("name", PREDICTORS)
def test_a_measurement_stamped_a_hair_after_now_counts_as_current(name):
    pred = make_predictor(config(name))
    car = circle_car(0.30000000000000004, 0.5)
    pred.update(car)
    out = pred.predict(0.3)  # float rounding between two clocks' multiples of dt
    np.testing.assert_allclose(out.p_m[0], car.p_m)


@pytest.mark.parametrize("name", PREDICTORS)
def test_all_outputs_are_finite_with_the_right_shapes(name):
    pred = make_predictor(config(name))
    zero, east = np.zeros(2), np.array([0.1, 0.0])
    cars = [
        CarMeasurement(t_s=0.0, p_m=zero, v_m_s=zero),
        CarMeasurement(t_s=0.1, p_m=zero, v_m_s=np.array([0.01, 0.0])),
        CarMeasurement(t_s=0.2, p_m=east, v_m_s=np.array([-2.0, 0.1]), heading_rad=3.1),
        CarMeasurement(t_s=0.2, p_m=east, v_m_s=np.array([-2.0, -0.1]), heading_rad=-3.1),
        CarMeasurement(t_s=0.3, p_m=zero, v_m_s=np.array([0.0, 2.4]), yaw_rate_rad_s=2.0),
    ]
    for car in cars:
        pred.update(car)
        out = pred.predict(car.t_s + 0.05)
        for arr in (out.p_m, out.v_m_s, out.a_m_s2):
            assert arr.shape == (N + 1, 2)
            assert np.all(np.isfinite(arr))
            assert not arr.flags.writeable
        assert out.bf_radius_m == pytest.approx(2.5 * N * DT)
        assert np.all(np.isfinite(out.centre_m)) == (name == "paper")


def test_make_predictor_picks_the_strategy_by_name():
    assert isinstance(make_predictor(config("paper")), PaperPredictor)
    assert isinstance(make_predictor(config("cv")), ConstantVelocityPredictor)
    assert isinstance(make_predictor(config("ctrv")), ConstantTurnRatePredictor)


@pytest.mark.parametrize(
    "cfg",
    [
        config("cv", mpc=MpcConfig(horizon=0)),
        config("cv", mpc=MpcConfig(dt_s=0.0)),
        config("paper", bounds=BoundsConfig(v_max_m_s=-1.0)),
        config("ctrv", yaw_rate_smoothing_s=-1.0),
        config("ctrv", yaw_rate_decay_s=-1.0),
    ],
)
def test_invalid_configuration_is_rejected(cfg):
    with pytest.raises(ConfigKeyError):
        check(cfg)
