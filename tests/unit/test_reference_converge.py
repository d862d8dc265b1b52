"""planner.reference_converge_s (issue 11): the car_relative offset closes in a set time."""

import numpy as np
import pytest

from companion.config import ConfigError, load_config
from planner.config import PlannerConfig
from planner.errors import PlanningError
from planner.min_jerk import MinJerkBasis
from planner.types import IPHI, ITH, IVX, IVY, IX, IY, IZ
from test_planner_reference import _circle, _planner  # the same planner and car circle


def _off_the_car(pred, height=1.5, dx=0.5, dvy=0.3):
    x = np.zeros(10)
    x[[IX, IY, IZ]] = [pred.p_m[0, 0] + dx, pred.p_m[0, 1], height]
    x[[IVX, IVY]] = pred.v_m_s[0] + [0.0, dvy]
    x[ITH] = pred.a_m_s2[0, 0] / 9.81 + 0.05
    x[IPHI] = -pred.a_m_s2[0, 1] / 9.81
    return x


def _reference(converge_s, x=None):
    p = _planner(reference_path="car_relative", reference_converge_s=converge_s)
    _circle(p)
    pred = p.predictor.predict(1.0)
    x = _off_the_car(pred) if x is None else x
    return p.reference(x, pred, far=False), pred, x, p


@pytest.mark.parametrize("converge_s, k_c", [(0.4, 10), (0.6, 15), (0.2, 5)])
def test_the_reference_reaches_the_car_at_the_convergence_time_and_stays_on_it(converge_s, k_c):
    ref, pred, x, p = _reference(converge_s)
    # Starts at the quad ...
    assert np.allclose(ref[0, [IX, IY, IZ]], x[[IX, IY, IZ]], atol=1e-9)
    assert np.allclose(ref[0, [IVX, IVY]], x[[IVX, IVY]], atol=1e-9)
    # ... is still off the car just before k_c, and on it (p, v, tilt) from k_c to N.
    gap = np.hypot(*(ref[:, [IX, IY]] - pred.p_m).T)
    assert gap[k_c - 1] > 1e-4
    on = slice(k_c, None)
    assert np.allclose(ref[on, [IX, IY]], pred.p_m[on], atol=1e-9)
    assert np.allclose(ref[on, IZ], p.cfg.follow_height_m, atol=1e-9)
    assert np.allclose(ref[on, [IVX, IVY]], pred.v_m_s[on], atol=1e-9)
    assert np.allclose(ref[on, ITH], pred.a_m_s2[on, 0] / 9.81, atol=1e-9)
    assert np.allclose(ref[on, IPHI], -pred.a_m_s2[on, 1] / 9.81, atol=1e-9)
    # Faster than the default's offset: at k_c the horizon-long one is still closing.
    slow, *_ = _reference(None, x)
    assert np.hypot(*(slow[k_c, [IX, IY]] - pred.p_m[k_c])) > 1e-3


def test_a_convergence_time_between_knots_ends_the_quintic_between_them():
    ref, pred, _, _ = _reference(0.5)  # 12.5 steps of 0.04 s
    gap = np.hypot(*(ref[:, [IX, IY]] - pred.p_m).T)
    assert gap[12] > 0.0 and np.allclose(gap[13:], 0.0, atol=1e-9)


def test_the_default_and_the_horizon_length_reproduce_todays_plans_bit_for_bit():
    plans = []
    for kw in ({}, {"reference_converge_s": 0.8}):
        p = _planner(reference_path="car_relative", **kw)
        _circle(p)
        pred = p.predictor.predict(1.0)
        x = _off_the_car(pred)
        plans.append((p.reference(x, pred, far=False), p.plan(1.0, x).states))
    assert np.array_equal(plans[0][0], plans[1][0]) and np.array_equal(plans[0][1], plans[1][1])
    # And the basis at the default duration is today's, entry for entry.
    assert np.array_equal(MinJerkBasis(20, 0.04)._basis, MinJerkBasis(20, 0.04, 20 * 0.04)._basis)
    assert PlannerConfig().reference_converge_s is None and PlannerConfig().converge_s() == pytest.approx(0.8)


def test_a_shorter_convergence_changes_the_plan():
    states = []
    for c in (None, 0.4):
        p = _planner(reference_path="car_relative", reference_converge_s=c)
        _circle(p)
        pred = p.predictor.predict(1.0)
        states.append(p.plan(1.0, _off_the_car(pred)).states)
    assert not np.allclose(states[0], states[1], atol=1e-3)


def test_the_basis_holds_the_end_state_after_a_short_quintic_and_samples_a_long_one_over_the_horizon():
    b = MinJerkBasis(10, 0.1, 0.5)
    start, end = np.array([[1.0], [2.0], [3.0]]), np.array([[4.0], [0.0], [0.0]])
    p, v, a, j = b.sample(start, end)
    assert p[0, 0] == pytest.approx(1.0) and v[0, 0] == pytest.approx(2.0) and a[0, 0] == pytest.approx(3.0)
    assert np.allclose(p[5:, 0], 4.0) and np.allclose(v[5:, 0], 0.0) and np.allclose(a[5:, 0], 0.0)
    assert np.allclose(j[6:, 0], 0.0)
    # Longer than the horizon (planner.reference_stretch_max_s, branch pursuit; was refused):
    # the quintic's first knots, not yet at its end.
    p, v, a, _ = MinJerkBasis(10, 0.1, 1.5).sample(start, end)
    assert p[0, 0] == pytest.approx(1.0) and v[0, 0] == pytest.approx(2.0) and a[0, 0] == pytest.approx(3.0)
    assert abs(p[-1, 0] - 4.0) > 0.01 and abs(v[-1, 0]) > 0.01
    with pytest.raises(PlanningError, match="duration"):
        MinJerkBasis(10, 0.1, 0.0)


@pytest.mark.parametrize("value, message", [
    ("0", r"must be in \(0, horizon \* dt\]"),
    ("0.9", r"must be in \(0, horizon \* dt\] = \(0, 0.8\]"),
    ("-0.1", r"must be in \(0, horizon \* dt\]"),
    ("abc", r"expected float"),
])
def test_a_convergence_time_outside_the_horizon_is_refused_naming_the_key(value, message):
    with pytest.raises(ConfigError, match="planner.reference_converge_s: " + message):
        load_config(None, ["planner.reference_path=car_relative", f"planner.reference_converge_s={value}"])


def test_closing_early_needs_the_car_relative_path_and_the_horizon_bounds_it():
    with pytest.raises(ConfigError, match="reference_converge_s: closing before the horizon's end needs reference_path"):
        load_config(None, ["planner.reference_path=min_jerk", "planner.reference_converge_s=0.4"])
    # The horizon itself is always allowed, and a longer horizon allows a longer time.
    assert load_config(None, ["planner.reference_converge_s=0.8"]).planner.converge_s() == pytest.approx(0.8)
    cfg = load_config(None, ["planner.reference_path=car_relative", "planner.mpc.horizon=30",
                             "planner.reference_converge_s=1.0"])
    assert cfg.planner.converge_s() == pytest.approx(1.0)


def test_the_config_file_takes_the_key(tmp_path):
    f = tmp_path / "c.yaml"
    f.write_text("planner:\n  reference_path: car_relative\n  reference_converge_s: 0.4\n")
    assert load_config(str(f), []).planner.reference_converge_s == pytest.approx(0.4)
