"""One contract every car predictor keeps (issue 10): the planner may swap them blindly.

Each predictor `planner.predictors.make_predictor` builds (``planner.PREDICTORS``) runs the same
checks: shapes and timing of what it returns, exactness where every model agrees (a parked car,
a straight line at constant speed), what it refuses (no measurement yet, non-finite input,
time running backwards) and that a refusal changes nothing. Predictor-specific behaviour (the
paper's Chebyshev centre, CTRV on a circle) is tested in test_predictors.py.
"""

import dataclasses
import math

import numpy as np
import pytest

from planner.config import PREDICTORS, MpcConfig, PlannerConfig
from planner.errors import PlanningError
from planner.predictors import Predictor, make_predictor
from planner.types import CarMeasurement

N, DT = 20, 0.04


# Options that change how a predictor rolls out keep the contract too: "NAME+OPTION".
VARIANTS = {"ctrv+decay": ("ctrv", {"yaw_rate_decay_s": 1.0})}


def _make(name: str) -> Predictor:
    base, changes = VARIANTS.get(name, (name, {}))
    return make_predictor(dataclasses.replace(PlannerConfig(), predictor=base, mpc=MpcConfig(horizon=N, dt_s=DT),
                                              **changes))


@pytest.fixture(params=PREDICTORS + tuple(VARIANTS))
def name(request) -> str:
    return request.param


@pytest.fixture
def predictor(name) -> Predictor:
    return _make(name)


def _car(t_s, p=(1.0, 2.0), v=(0.0, 0.0), heading=math.nan, yaw_rate=math.nan) -> CarMeasurement:
    return CarMeasurement(t_s=t_s, p_m=np.array(p, float), v_m_s=np.array(v, float),
                          heading_rad=heading, yaw_rate_rad_s=yaw_rate)


def _feed_straight(pred, v=(1.5, -0.5), t_end=3.0, rate_hz=25.0):
    """A car on a straight line at constant speed, heading along its velocity, for ``t_end`` s."""
    v = np.asarray(v, float)
    heading = math.atan2(v[1], v[0])
    for k in range(int(t_end * rate_hz) + 1):
        t = k / rate_hz
        pred.update(_car(t, p=np.array([1.0, 2.0]) + v * t, v=v, heading=heading, yaw_rate=0.0))
    return np.array([1.0, 2.0]), v


def test_a_prediction_spans_the_horizon_on_the_planner_grid(predictor):
    _feed_straight(predictor)
    out = predictor.predict(3.02)
    assert out.t_s == pytest.approx(3.02) and out.dt_s == pytest.approx(DT)
    for a in (out.p_m, out.v_m_s, out.a_m_s2):
        assert a.shape == (N + 1, 2) and np.all(np.isfinite(a))
        assert not a.flags.writeable  # the planner keeps it; nobody may change it under its feet
    assert out.bf_radius_m > 0.0


def test_a_straight_constant_speed_car_is_predicted_on_its_line(predictor):
    p0, v = _feed_straight(predictor)
    t = 3.0 + 0.03  # 30 ms of latency since the last fix
    out = predictor.predict(t)
    times = t + DT * np.arange(N + 1)
    truth = p0 + times[:, None] * v
    assert np.max(np.linalg.norm(out.p_m - truth, axis=1)) < 0.05 * np.linalg.norm(v) * N * DT + 1e-6
    assert np.linalg.norm(out.v_m_s[0] - v) < 0.05 * np.linalg.norm(v)


def test_a_parked_car_stays_where_it_is(predictor):
    for k in range(50):
        predictor.update(_car(0.04 * k))
    out = predictor.predict(2.0)
    assert np.allclose(out.p_m, [1.0, 2.0], atol=1e-6) and np.allclose(out.v_m_s, 0.0, atol=1e-6)


def test_prediction_before_any_measurement_is_refused(predictor):
    with pytest.raises(PlanningError):
        predictor.predict(0.0)


@pytest.mark.parametrize("bad", [
    {"p": (math.inf, 0.0)}, {"p": (math.nan, 0.0)}, {"v": (0.0, math.inf)}, {"heading": math.inf},
])
def test_a_non_finite_measurement_is_refused_and_changes_nothing(predictor, bad):
    _feed_straight(predictor, t_end=1.0)
    before = predictor.predict(1.02)
    with pytest.raises(PlanningError):
        predictor.update(_car(1.04, **bad))
    after = predictor.predict(1.02)
    np.testing.assert_array_equal(before.p_m, after.p_m)
    np.testing.assert_array_equal(before.v_m_s, after.v_m_s)


def test_time_never_runs_backwards(predictor):
    _feed_straight(predictor, t_end=1.0)
    before = predictor.predict(1.02)
    with pytest.raises(PlanningError):
        predictor.update(_car(0.5, p=(50.0, 50.0)))  # older than the latest: refused
    with pytest.raises(PlanningError):
        predictor.predict(0.5)  # before the latest measurement (beyond clock jitter)
    with pytest.raises(PlanningError):
        predictor.predict(math.nan)
    np.testing.assert_array_equal(before.p_m, predictor.predict(1.02).p_m)


def test_the_same_inputs_give_the_same_prediction(predictor, name):
    other = _make(name)
    for pred in (predictor, other):
        _feed_straight(pred, v=(0.7, 0.9), t_end=2.0)
    np.testing.assert_array_equal(predictor.predict(2.05).p_m, other.predict(2.05).p_m)
