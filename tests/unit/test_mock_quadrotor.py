"""sitl_mock rigid body and VehicleSim basics: equilibrium, free fall, limits, ground, time."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from sitl_mock.params import GRAVITY_M_S2, QUAD_PRESETS, QuadParams, QuadParamsError
from sitl_mock.quadrotor import QuadrotorBody
from sitl_mock.vehicle import LocalSetpoint, VehicleSim, VehicleSimError

PX4 = QUAD_PRESETS["px4"]


def _run_body(body: QuadrotorBody, f_cmd, duration_s: float, h: float = 0.002, wind=(0.0, 0.0, 0.0)):
    for _ in range(int(round(duration_s / h))):
        body.step(h, list(f_cmd), *wind)


@pytest.mark.parametrize("name", sorted(QUAD_PRESETS))
def test_body_at_hover_thrust_stays_in_equilibrium(name):
    params = QUAD_PRESETS[name]
    body = QuadrotorBody(params)
    hover = params.hover_thrust_n / 4.0
    body.place(1.0, -2.0, -5.0, 0.7, rotor_thrust_n=hover)
    _run_body(body, [hover] * 4, 2.0)
    assert np.allclose([body.px, body.py, body.pz], [1.0, -2.0, -5.0], atol=1e-9)
    assert np.allclose([body.vx, body.vy, body.vz, body.wx, body.wy, body.wz], 0.0, atol=1e-9)
    assert body.yaw_rad() == pytest.approx(0.7, abs=1e-12)


def test_body_without_thrust_falls_freely():
    params = dataclasses.replace(PX4, drag_coeff_n_s_m=0.0)
    body = QuadrotorBody(params)
    body.place(0.0, 0.0, -100.0, 0.0)
    _run_body(body, [0.0] * 4, 2.0)
    assert body.vz == pytest.approx(GRAVITY_M_S2 * 2.0, rel=1e-9)
    # Semi-implicit Euler over-travels by g*t*h/2 = 0.02 m at h = 2 ms.
    assert body.pz == pytest.approx(-100.0 + 0.5 * GRAVITY_M_S2 * 4.0, abs=0.03)


def test_body_with_drag_approaches_terminal_velocity():
    body = QuadrotorBody(PX4)
    body.place(0.0, 0.0, -1.0e5, 0.0)
    _run_body(body, [0.0] * 4, 60.0, h=0.01)
    assert body.vz == pytest.approx(PX4.mass_kg * GRAVITY_M_S2 / PX4.drag_coeff_n_s_m, rel=0.01)


def test_rotor_thrust_is_limited_and_lags_its_command():
    body = QuadrotorBody(PX4)
    body.place(0.0, 0.0, -50.0, 0.0)
    f_max = body.rotor_thrust_max_n
    _run_body(body, [10.0 * f_max] * 4, PX4.motor_tau_s)
    # One time constant of a first-order lag: 63 % of the (clipped) command.
    assert body.f[0] == pytest.approx(f_max * (1.0 - math.exp(-1.0)), rel=1e-6)
    _run_body(body, [10.0 * f_max] * 4, 1.0)
    assert max(body.f) <= f_max + 1e-12
    _run_body(body, [-5.0] * 4, 1.0)
    assert min(body.f) >= 0.0


def test_body_cannot_go_below_ground_and_rests_there():
    body = QuadrotorBody(PX4)
    body.place(3.0, 4.0, -0.5, 1.0)
    body.vx = 2.0
    _run_body(body, [0.0] * 4, 2.0)
    assert body.on_ground
    assert body.pz == 0.0
    assert (body.vx, body.vy, body.vz) == (0.0, 0.0, 0.0)
    assert body.yaw_rad() == pytest.approx(1.0, abs=1e-9)


def test_vehicle_thrust_and_tilt_stay_within_limits_on_a_large_step():
    sim = VehicleSim(PX4)
    sim.reset(0.0, [0.0, 0.0, -10.0], airborne=True)
    sim.set_setpoint(LocalSetpoint(position_ned_m=[30.0, -20.0, -15.0]))
    tilts, thrusts = [], []
    for k in range(1, 801):
        sim.advance(0.01 * k)
        tr = sim.truth()
        tilts.append(math.acos(math.cos(tr.roll_rad) * math.cos(tr.pitch_rad)))
        thrusts.append(tr.thrust_ratio)
    assert max(tilts) <= PX4.max_tilt_rad + math.radians(2.0)
    assert max(tilts) > PX4.max_tilt_rad - math.radians(5.0)  # the step does saturate the tilt
    assert 0.0 <= min(thrusts) and max(thrusts) <= 1.0 + 1e-12


def test_armed_vehicle_on_ground_idles_until_asked_to_climb_then_lands_again():
    sim = VehicleSim(PX4)
    sim.reset(0.0, [0.0, 0.0, 0.0])
    sim.arm()
    sim.advance(2.0)
    tr = sim.truth()
    assert tr.on_ground and tr.armed and tr.p_ned_m[2] == 0.0
    assert tr.thrust_ratio == pytest.approx(PX4.min_thrust_ratio, abs=1e-6)
    sim.set_setpoint(LocalSetpoint(position_ned_m=[0.0, 0.0, -2.0]))
    sim.advance(8.0)
    assert not sim.on_ground
    assert sim.truth().p_ned_m[2] == pytest.approx(-2.0, abs=0.02)
    sim.set_setpoint(LocalSetpoint(velocity_ned_m_s=[0.0, 0.0, 0.5]))
    sim.advance(14.0)
    assert sim.on_ground
    assert sim.truth().p_ned_m[2] == 0.0


def test_disarmed_vehicle_falls_from_the_air_and_stops_its_motors():
    sim = VehicleSim(PX4)
    sim.reset(0.0, [0.0, 0.0, -20.0], airborne=True)
    sim.disarm()
    sim.advance(1.0)
    tr = sim.truth()
    assert not tr.armed
    assert tr.v_ned_m_s[2] > 0.8 * GRAVITY_M_S2
    assert tr.thrust_ratio < 1e-6
    sim.advance(10.0)
    assert sim.on_ground


def test_airborne_reset_hovers_in_place():
    sim = VehicleSim(QUAD_PRESETS["crazyflie"])
    sim.reset(5.0, [1.0, 2.0, -1.5], yaw_rad=0.3, airborne=True)
    sim.advance(15.0)
    tr = sim.truth()
    assert tr.t_s == 15.0 and tr.armed and not tr.on_ground
    assert np.allclose(tr.p_ned_m, [1.0, 2.0, -1.5], atol=1e-3)
    assert tr.yaw_rad == pytest.approx(0.3, abs=1e-3)


def test_advance_reaches_times_off_the_physics_grid_exactly():
    sim = VehicleSim(PX4)
    sim.reset(0.0, [0.0, 0.0, -1.0], airborne=True)
    sim.advance(0.0123)
    assert sim.truth().t_s == 0.0123
    sim.advance(0.0123)  # no time passes: nothing happens, no error
    assert sim.t_s == 0.0123


def test_advance_backwards_is_an_error_and_changes_nothing():
    sim = VehicleSim(PX4)
    sim.reset(1.0, [0.0, 0.0, -1.0], airborne=True)
    sim.advance(2.0)
    before = sim.truth()
    with pytest.raises(VehicleSimError, match="not before now"):
        sim.advance(1.5)
    assert sim.truth().t_s == before.t_s
    assert np.array_equal(sim.truth().p_ned_m, before.p_ned_m)


@pytest.mark.parametrize(
    "p, airborne, match",
    [([0.0, 0.0, -1.0], False, "z = 0"), ([0.0, 0.0, 0.0], True, "above the ground"),
     ([0.0, 0.0], False, "3 finite"), ([0.0, math.nan, -1.0], True, "3 finite")],
)
def test_reset_rejects_bad_positions_and_changes_nothing(p, airborne, match):
    sim = VehicleSim(PX4)
    sim.reset(0.0, [1.0, 1.0, -3.0], airborne=True)
    with pytest.raises(VehicleSimError, match=match):
        sim.reset(0.0, p, airborne=airborne)
    assert np.array_equal(sim.truth().p_ned_m, [1.0, 1.0, -3.0])


def test_setpoint_with_wrong_shape_or_infinite_values_is_rejected():
    with pytest.raises(VehicleSimError, match="3 elements"):
        LocalSetpoint(position_ned_m=[1.0, 2.0])
    with pytest.raises(VehicleSimError, match="finite"):
        LocalSetpoint(velocity_ned_m_s=[1.0, math.inf, 0.0])
    with pytest.raises(VehicleSimError, match="yaw_rad"):
        LocalSetpoint(yaw_rad=math.inf)
    sim = VehicleSim(PX4)
    with pytest.raises(VehicleSimError, match="LocalSetpoint"):
        sim.set_setpoint({"position_ned_m": [0, 0, -1]})


def test_bad_parameters_are_rejected_with_the_field_name():
    with pytest.raises(QuadParamsError, match="mass_kg"):
        dataclasses.replace(PX4, mass_kg=-1.0)
    with pytest.raises(QuadParamsError, match="max_thrust_ratio"):
        dataclasses.replace(PX4, max_thrust_ratio=0.9)
    with pytest.raises(QuadParamsError, match="max_tilt_rad"):
        dataclasses.replace(PX4, max_tilt_rad=2.0)
    with pytest.raises(VehicleSimError, match="physics_dt_s"):
        VehicleSim(PX4, physics_dt_s=0.0)
    assert isinstance(PX4, QuadParams)


def test_a_setpoint_streamed_before_arming_is_flown_once_armed():
    sim = VehicleSim(PX4)
    sim.reset(0.0, [0.0, 0.0, 0.0])
    sim.set_setpoint(LocalSetpoint(position_ned_m=[0.0, 0.0, -1.5]))
    sim.advance(1.0)
    assert sim.on_ground and sim.truth().thrust_ratio == 0.0  # disarmed: nothing happens
    sim.arm()
    sim.advance(6.0)
    assert sim.truth().p_ned_m[2] == pytest.approx(-1.5, abs=0.02)
