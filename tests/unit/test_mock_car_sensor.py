"""sitl_mock's car sensor: rate, latency and jitter, loss, noise, delivery order."""

from __future__ import annotations

import math

import numpy as np
import pytest

from link.frames import wrap_angle
from sitl_mock.car_sensor import CarSensor
from sitl_mock.scenarios import MeasurementModel, ScenarioError, make_scenario

CIRCLE = make_scenario("circle").car


def _collect(sensor, until_s, poll_dt_s):
    out = []
    for k in range(1, int(round(until_s / poll_dt_s)) + 1):
        out.extend(sensor.poll(k * poll_dt_s))
    return out


def test_samples_come_at_the_sensor_rate_stamped_with_their_sample_time():
    sensor = CarSensor(MeasurementModel(20.0, 0.0, 0.0, 0.0), CIRCLE, seed=0)
    got = _collect(sensor, 10.0, 0.01)
    stamps = np.array([s.t_stamp_s for s in got])
    assert len(got) == 201
    assert np.allclose(np.diff(stamps), 0.05)
    # Without noise or delay a sample is the truth at its stamp.
    s = got[37]
    assert s.t_arrival_s == s.t_stamp_s
    assert np.allclose(s.p_enu_m, CIRCLE.state(s.t_stamp_s).p_enu_m, atol=1e-12)
    assert math.isnan(s.yaw_rate_rad_s)


def test_latency_delays_delivery_and_jitter_spreads_it_but_never_before_the_stamp():
    fixed = _collect(CarSensor(MeasurementModel(10.0, 0.0, 0.0, 0.0, latency_s=0.05), CIRCLE), 30.0, 0.001)
    delays = np.array([s.t_arrival_s - s.t_stamp_s for s in fixed])
    assert np.allclose(delays, 0.05)
    model = MeasurementModel(10.0, 0.0, 0.0, 0.0, latency_s=0.05, jitter_s=0.01)
    jittered = _collect(CarSensor(model, CIRCLE, seed=4), 200.0, 0.01)
    delays = np.array([s.t_arrival_s - s.t_stamp_s for s in jittered])
    assert delays.min() >= 0.0
    assert delays.mean() == pytest.approx(0.05, abs=0.002)
    assert delays.std() == pytest.approx(0.01, rel=0.1)


def test_heavy_jitter_reorders_samples_and_poll_returns_them_in_arrival_order():
    model = MeasurementModel(50.0, 0.0, 0.0, 0.0, latency_s=0.05, jitter_s=0.03)
    sensor = CarSensor(model, CIRCLE, seed=1)
    got = []
    for k in range(1, 2001):
        batch = sensor.poll(0.005 * k)
        arrivals = [s.t_arrival_s for s in batch]
        assert arrivals == sorted(arrivals)
        assert all(0.005 * (k - 1) < a <= 0.005 * k + 1e-9 for a in arrivals)
        got.extend(batch)
    stamps = [s.t_stamp_s for s in got]
    assert stamps != sorted(stamps)
    assert len(set(stamps)) == len(stamps)  # reordered, never duplicated


def test_loss_drops_the_stated_fraction_of_samples():
    model = MeasurementModel(100.0, 0.005, 0.0, 0.0, loss=0.05)
    sensor = CarSensor(model, CIRCLE, seed=2)
    got = _collect(sensor, 200.0, 0.1)
    taken = 20001
    assert sensor.samples_taken == taken
    assert sensor.samples_lost + len(got) == taken
    assert sensor.samples_lost / taken == pytest.approx(0.05, abs=0.006)


def test_noise_has_the_stated_standard_deviation():
    model = MeasurementModel(100.0, pos_noise_m=0.5, vel_noise_m_s=0.1, heading_noise_rad=0.05,
                             reports_yaw_rate=True, yaw_rate_noise_rad_s=0.02)
    got = _collect(CarSensor(model, CIRCLE, seed=3), 100.0, 0.05)
    truth = [CIRCLE.state(s.t_stamp_s) for s in got]
    dp = np.array([s.p_enu_m - t.p_enu_m for s, t in zip(got, truth)])
    dv = np.array([s.v_enu_m_s - t.v_enu_m_s for s, t in zip(got, truth)])
    dh = np.array([wrap_angle(s.heading_rad - t.heading_rad) for s, t in zip(got, truth)])
    dr = np.array([s.yaw_rate_rad_s - t.yaw_rate_rad_s for s, t in zip(got, truth)])
    assert np.allclose(dp.std(axis=0), 0.5, rtol=0.05)
    assert np.allclose(dp.mean(axis=0), 0.0, atol=0.03)
    assert np.allclose(dv.std(axis=0), 0.1, rtol=0.05)
    assert dh.std() == pytest.approx(0.05, rel=0.05)
    assert dr.std() == pytest.approx(0.02, rel=0.05)
    assert all(-math.pi < s.heading_rad <= math.pi for s in got)


def test_what_is_delivered_does_not_depend_on_how_often_it_is_polled():
    model = make_scenario("rc-driver").measurement
    car = make_scenario("rc-driver", seed=1).car
    fast = _collect(CarSensor(model, car, seed=9), 20.0, 0.002)
    slow = _collect(CarSensor(model, car, seed=9), 20.0, 0.25)
    key = lambda s: (s.t_stamp_s, s.t_arrival_s, tuple(s.p_enu_m))  # noqa: E731
    assert sorted(map(key, fast)) == sorted(map(key, slow))
    other = _collect(CarSensor(model, car, seed=10), 20.0, 0.25)
    assert sorted(map(key, other)) != sorted(map(key, slow))


def test_polling_back_in_time_is_an_error():
    sensor = CarSensor(MeasurementModel(10.0, 0.0, 0.0, 0.0), CIRCLE)
    sensor.poll(1.0)
    with pytest.raises(ScenarioError, match="backwards"):
        sensor.poll(0.5)
    assert sensor.poll(1.0) == []


@pytest.mark.parametrize("kwargs, match", [({"rate_hz": 0.0}, "rate_hz"), ({"loss": 1.0}, "loss"),
                                           ({"latency_s": -0.1}, "latency_s")])
def test_bad_measurement_models_are_rejected(kwargs, match):
    base = {"rate_hz": 10.0, "pos_noise_m": 0.0, "vel_noise_m_s": 0.0, "heading_noise_rad": 0.0}
    with pytest.raises(ScenarioError, match=match):
        MeasurementModel(**{**base, **kwargs})
