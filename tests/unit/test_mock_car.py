"""sitl_mock's unicycle car: exactness, limits, determinism, interpolation."""

from __future__ import annotations

import math

import numpy as np
import pytest

from sitl_mock.car import CarLimits, CarTrajectory, ScenarioError

WIDE = CarLimits(speed_max_m_s=5.0, accel_max_m_s2=2.0, decel_max_m_s2=3.0, yaw_rate_max_rad_s=2.0,
                 yaw_accel_max_rad_s2=4.0)


class Constant:
    def __init__(self, speed, rate):
        self.cmd = (speed, rate)

    def command(self, state, dt_s):
        return self.cmd


class Seeded:
    """Random commands from a seeded generator, as scenario drivers are."""

    def __init__(self, seed):
        self.rng = np.random.default_rng(seed)

    def command(self, state, dt_s):
        return float(self.rng.uniform(-2.0, 8.0)), float(self.rng.uniform(-5.0, 5.0))


def test_constant_speed_and_turn_rate_give_an_exact_circle():
    car = CarTrajectory(Constant(1.5, 0.5), WIDE, p0_enu_m=(1.0, -1.0), heading0_rad=0.0,
                        speed0_m_s=1.5, yaw_rate0_rad_s=0.5)
    r = 1.5 / 0.5
    for t in (0.0, 0.0037, 7.1, 59.99):
        s = car.state(t)
        psi = 0.5 * t
        expected = np.array([1.0 + r * math.sin(psi), -1.0 + r * (1.0 - math.cos(psi))])
        assert np.allclose(s.p_enu_m, expected, atol=1e-9)
        assert np.allclose(s.v_enu_m_s, 1.5 * np.array([math.cos(psi), math.sin(psi)]), atol=1e-9)
        assert np.allclose(s.a_enu_m_s2, 0.75 * np.array([-math.sin(psi), math.cos(psi)]), atol=1e-9)
        assert s.heading_rad == pytest.approx(math.remainder(psi, 2 * math.pi), abs=1e-9)
        assert s.yaw_rate_rad_s == pytest.approx(0.5)


def test_heading_is_wrapped_to_minus_pi_pi():
    car = CarTrajectory(Constant(1.0, 2.0), WIDE, speed0_m_s=1.0, yaw_rate0_rad_s=2.0)
    headings = np.array([car.state(t).heading_rad for t in np.linspace(0.0, 20.0, 2001)])
    assert np.all(headings > -math.pi) and np.all(headings <= math.pi)
    assert headings.max() > 3.0 and headings.min() < -3.0


def test_speed_acceleration_and_turn_rate_limits_hold_whatever_the_driver_asks():
    limits = CarLimits(speed_max_m_s=2.0, accel_max_m_s2=1.0, decel_max_m_s2=2.0, yaw_rate_max_rad_s=1.0,
                       yaw_accel_max_rad_s2=3.0, lateral_accel_max_m_s2=1.5)
    car = CarTrajectory(Seeded(3), limits)
    h = car.step_s
    ts = np.arange(0.0, 30.0, h)
    states = [car.state(t) for t in ts]
    speed = np.array([np.hypot(*s.v_enu_m_s) for s in states])
    rate = np.array([s.yaw_rate_rad_s for s in states])
    assert speed.min() >= 0.0 and speed.max() <= 2.0 + 1e-9
    dv = np.diff(speed) / h
    assert dv.max() <= 1.0 + 1e-6 and dv.min() >= -2.0 - 1e-6
    assert np.abs(rate).max() <= 1.0 + 1e-9
    assert np.abs(np.diff(rate) / h).max() <= 3.0 + 1e-6
    assert np.max(np.abs(speed * rate)) <= 1.5 + 0.02  # lateral acceleration, at the mid-step speed


def test_trajectory_does_not_depend_on_the_order_it_is_queried_in():
    a = CarTrajectory(Seeded(7), WIDE)
    b = CarTrajectory(Seeded(7), WIDE)
    late = a.state(40.0)
    early_b = b.state(1.234)
    assert np.array_equal(a.state(1.234).p_enu_m, early_b.p_enu_m)
    assert np.array_equal(b.state(40.0).p_enu_m, late.p_enu_m)
    c = CarTrajectory(Seeded(8), WIDE)
    assert not np.allclose(c.state(40.0).p_enu_m, late.p_enu_m)


def test_interpolated_positions_are_consistent_with_velocities():
    car = CarTrajectory(Seeded(1), WIDE)
    ts = np.linspace(2.0, 4.0, 1601)  # not on the integration grid
    p = np.array([car.state(t).p_enu_m for t in ts])
    v = np.array([car.state(t).v_enu_m_s for t in ts])
    fd = np.gradient(p, ts, axis=0)
    assert np.max(np.abs(fd[1:-1] - v[1:-1])) < 0.02


def test_bad_inputs_are_clear_errors():
    car = CarTrajectory(Constant(1.0, 0.0), WIDE)
    with pytest.raises(ScenarioError, match=">= 0"):
        car.state(-1.0)
    with pytest.raises(ScenarioError, match="speed_max_m_s"):
        CarLimits(speed_max_m_s=0.0, accel_max_m_s2=1.0, decel_max_m_s2=1.0, yaw_rate_max_rad_s=1.0,
                  yaw_accel_max_rad_s2=1.0)
    with pytest.raises(ScenarioError, match="speed0_m_s"):
        CarTrajectory(Constant(1.0, 0.0), WIDE, speed0_m_s=9.0)
    with pytest.raises(ScenarioError, match="p0_enu_m"):
        CarTrajectory(Constant(1.0, 0.0), WIDE, p0_enu_m=(0.0, 0.0, 0.0))
    assert issubclass(ScenarioError, ValueError)


def test_a_parked_car_waits_at_its_start_until_released_then_drives_its_path_from_there():
    from sitl_mock.car import ParkedCar
    from sitl_mock.scenarios import make_scenario

    car = make_scenario("outdoor", seed=0).car
    parked = ParkedCar(make_scenario("outdoor", seed=0).car)
    start = car.state(0.0)
    for t in (0.0, 3.0, 7.9):
        s = parked.state(t)
        assert np.allclose(s.p_enu_m, start.p_enu_m) and np.allclose(s.v_enu_m_s, 0.0) and s.t_s == t
    parked.release(8.0)
    parked.release(20.0)  # only the first release counts
    for t in (8.0, 9.5, 30.0):
        s, ref = parked.state(t), car.state(t - 8.0)
        assert np.allclose(s.p_enu_m, ref.p_enu_m) and np.allclose(s.v_enu_m_s, ref.v_enu_m_s)
        assert s.heading_rad == ref.heading_rad and s.t_s == t
