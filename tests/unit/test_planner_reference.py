"""planner.reference_path (issue 11): the predicted car at every stage plus a closing offset."""

import dataclasses
import math

import numpy as np
import pytest

from planner.config import PlannerConfig
from planner.planner import Planner
from planner.types import IPHI, ITH, IVX, IVY, IX, IY, IZ, CarMeasurement


def _planner(**kw):
    return Planner(dataclasses.replace(PlannerConfig(), **kw))


def _circle(p, r=2.0, w=0.8, until=1.0):
    for k in range(round(until / 0.1) + 1):
        t = 0.1 * k
        p.update_car(CarMeasurement(t, np.array([r * math.cos(w * t), r * math.sin(w * t)]),
                                    np.array([-r * w * math.sin(w * t), r * w * math.cos(w * t)]),
                                    heading_rad=w * t + math.pi / 2, yaw_rate_rad_s=w))


def _on_the_car(pred, height):
    x = np.zeros(10)
    x[[IX, IY, IZ]] = [*pred.p_m[0], height]
    x[[IVX, IVY]] = pred.v_m_s[0]
    x[ITH] = pred.a_m_s2[0, 0] / 9.81
    x[IPHI] = -pred.a_m_s2[0, 1] / 9.81
    return x


def test_on_the_car_the_reference_is_the_predicted_car_at_every_stage():
    p = _planner(reference_path="car_relative")
    _circle(p)
    pred = p.predictor.predict(1.0)
    ref = p.reference(_on_the_car(pred, p.cfg.follow_height_m), pred, far=False)
    assert np.allclose(ref[:, [IX, IY]], pred.p_m, atol=1e-9)
    assert np.allclose(ref[:, [IVX, IVY]], pred.v_m_s, atol=1e-9)
    assert np.allclose(ref[:, ITH], pred.a_m_s2[:, 0] / 9.81, atol=1e-9)
    # Measured finding: with reference_end "car" the single quintic to the end state (matched
    # p, v, a at both ends) already lies within microns of the arc (0.8 s of a 0.8 rad/s turn),
    # which is why the lever changes little (docs/RESULTS.md "MPC levers").
    plain = _planner()
    _circle(plain)
    chord = plain.reference(_on_the_car(pred, 2.0), pred, far=False)
    gap = np.max(np.hypot(*(chord[:, [IX, IY]] - pred.p_m).T))
    assert 0.0 < gap < 1e-5


def test_away_from_the_car_the_offset_closes_to_the_car_at_the_horizon():
    p = _planner(reference_path="car_relative")
    _circle(p)
    pred = p.predictor.predict(1.0)
    x = _on_the_car(pred, 1.5)
    x[IX] += 0.5  # half a metre off, below the follow height: not "far" (approach) yet
    ref = p.reference(x, pred, far=False)
    assert np.allclose(ref[0, [IX, IY, IZ]], x[[IX, IY, IZ]], atol=1e-9)
    assert np.allclose(ref[-1, [IX, IY]], pred.p_m[-1], atol=1e-9) and abs(ref[-1, IZ] - 2.0) < 1e-9
    assert p.plan(1.0, x).status.value in ("optimal", "soft")


def test_an_unknown_reference_path_or_a_negative_lead_is_refused_naming_the_key():
    from companion.config import ConfigKeyError, check

    with pytest.raises(ConfigKeyError, match="reference_path: expected one of min_jerk, car_relative"):
        check(dataclasses.replace(PlannerConfig(), reference_path="zigzag"))
    with pytest.raises(ConfigKeyError, match="setpoint_accel_lead_s"):
        check(dataclasses.replace(PlannerConfig(), setpoint_accel_lead_s=-0.1))


def test_the_config_file_takes_the_key_and_refuses_a_bad_value(tmp_path):
    from companion.config import load_config
    from companion.errors import ConfigError

    f = tmp_path / "c.yaml"
    f.write_text("planner:\n  reference_path: car_relative\n")
    assert load_config(str(f), []).planner.reference_path == "car_relative"
    f.write_text("planner:\n  reference_path: zigzag\n")
    with pytest.raises(ConfigError, match="planner.reference_path: expected one of min_jerk, car_relative"):
        load_config(str(f), [])


def test_the_acceleration_lead_samples_only_the_feed_forward_later_in_the_plan():
    from planner.setpoint import sample_plan

    p = _planner()
    _circle(p)
    pred = p.predictor.predict(1.0)
    res = p.plan(1.0, _on_the_car(pred, 2.0))
    m, g = p.cfg.model.mass_kg, p.cfg.model.g_m_s2
    now = sample_plan(res, 1.05, m, g)
    led = sample_plan(res, 1.05, m, g, accel_lead_s=0.12)
    later = sample_plan(res, 1.17, m, g)
    assert np.array_equal(led.p_m, now.p_m) and np.array_equal(led.v_m_s, now.v_m_s)
    assert np.allclose(led.a_m_s2[:2], later.a_m_s2[:2]) and not np.allclose(led.a_m_s2[:2], now.a_m_s2[:2])
    assert np.array_equal(sample_plan(res, 1.05, m, g, accel_lead_s=0.0).a_m_s2, now.a_m_s2)
