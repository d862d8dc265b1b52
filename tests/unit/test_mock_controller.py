"""sitl_mock's PX4-like cascade: feed-forward tracking, setpoint masks, yaw, wind, hold."""

from __future__ import annotations

import math

import numpy as np
import pytest

from sitl_mock.params import QUAD_PRESETS
from sitl_mock.vehicle import LocalSetpoint, VehicleSim

PX4 = QUAD_PRESETS["px4"]
RADIUS_M, OMEGA_RAD_S, ALT_NED_M = 2.0, 0.5, -2.0


def _circle(t: float):
    c, s = math.cos(OMEGA_RAD_S * t), math.sin(OMEGA_RAD_S * t)
    r, w = RADIUS_M, OMEGA_RAD_S
    return (np.array([r * c, r * s, ALT_NED_M]), np.array([-r * w * s, r * w * c, 0.0]),
            np.array([-r * w * w * c, -r * w * w * s, 0.0]))


# Settling, then one whole lap (2 pi / 0.5 rad/s = 12.6 s): every direction of the circle is flown.
CIRCLE_S = 10.0 + 2.0 * math.pi / OMEGA_RAD_S + 0.5


def _circle_errors(params, setpoint_period_s: float, duration_s: float = CIRCLE_S, settle_s: float = 10.0):
    """Distance to the continuous circle, sampled 10x per setpoint period after ``settle_s``."""
    sim = VehicleSim(params)
    sim.reset(0.0, _circle(0.0)[0], airborne=True)
    errors = []
    for k in range(int(round(duration_s / setpoint_period_s))):
        t = k * setpoint_period_s
        p, v, a = _circle(t)
        sim.set_setpoint(LocalSetpoint(position_ned_m=p, velocity_ned_m_s=v, accel_ned_m_s2=a))
        for j in range(1, 11):
            tj = t + 0.1 * j * setpoint_period_s
            sim.advance(tj)
            if tj >= settle_s:
                errors.append(float(np.linalg.norm(sim.truth().p_ned_m - _circle(tj)[0])))
    return np.array(errors)


# The stiff cascade's centimetre claim is for the Iris and Crazyflie presets; arducopter-sitl
# (three times the drag, for the ArduCopter reference replay) is flown by the stock GUIDED model.
@pytest.mark.parametrize("name", ["crazyflie", "px4"])
def test_circle_given_as_position_velocity_acceleration_is_tracked_within_a_centimetre(name):
    errors = _circle_errors(QUAD_PRESETS[name], setpoint_period_s=0.01)
    assert errors.max() < 0.01


def test_circle_without_feed_forward_lags_by_more_than_with_it():
    # The same circle as position-only setpoints: what feed-forward buys (guards the test above).
    sim = VehicleSim(PX4)
    sim.reset(0.0, _circle(0.0)[0], airborne=True)
    errs = []
    for k in range(int(CIRCLE_S / 0.02)):
        t = 0.02 * k
        sim.set_setpoint(LocalSetpoint(position_ned_m=_circle(t)[0]))
        sim.advance(t + 0.02)
        if t > 10.0:
            errs.append(np.linalg.norm(sim.truth().p_ned_m - _circle(t + 0.02)[0]))
    assert min(errs) > 0.1


def test_velocity_only_setpoint_reaches_the_velocity_and_holds_altitude():
    sim = VehicleSim(PX4)
    sim.reset(0.0, [0.0, 0.0, -5.0], airborne=True)
    sim.set_setpoint(LocalSetpoint(velocity_ned_m_s=[2.0, -1.0, 0.0]))
    sim.advance(6.0)
    tr = sim.truth()
    assert np.allclose(tr.v_ned_m_s, [2.0, -1.0, 0.0], atol=0.01)
    assert tr.p_ned_m[2] == pytest.approx(-5.0, abs=0.05)
    assert tr.p_ned_m[0] > 9.0  # it really travelled


def test_velocity_setpoint_is_limited_to_the_maximum_speed():
    sim = VehicleSim(PX4)
    sim.reset(0.0, [0.0, 0.0, -5.0], airborne=True)
    sim.set_setpoint(LocalSetpoint(velocity_ned_m_s=[40.0, 0.0, 0.0]))
    sim.advance(15.0)
    assert np.linalg.norm(sim.truth().v_ned_m_s[:2]) == pytest.approx(PX4.max_vel_xy_m_s, abs=0.05)


@pytest.mark.parametrize("name", sorted(QUAD_PRESETS))
@pytest.mark.parametrize("step_m, overshoot_max_m", [(2.0, 0.05), (10.0, 0.3)])
def test_position_only_step_settles_without_large_overshoot(name, step_m, overshoot_max_m):
    sim = VehicleSim(QUAD_PRESETS[name])
    sim.reset(0.0, [0.0, 0.0, -3.0], airborne=True)
    sim.set_setpoint(LocalSetpoint(position_ned_m=[step_m, 0.0, -3.0]))
    xs = []
    for k in range(1, 1001):
        sim.advance(0.01 * k)
        xs.append(sim.truth().p_ned_m[0])
    assert max(xs) - step_m < overshoot_max_m
    assert xs[-1] == pytest.approx(step_m, abs=0.02)
    assert xs[99] > 0.15 * step_m  # it moved briskly in the first second


def test_axes_without_any_setpoint_hold_their_position():
    sim = VehicleSim(PX4)
    sim.reset(0.0, [1.0, 2.0, -4.0], airborne=True)
    # Only North is commanded: East and Down hold where they were.
    sim.set_setpoint(LocalSetpoint(position_ned_m=[5.0, math.nan, math.nan]))
    sim.advance(10.0)
    assert np.allclose(sim.truth().p_ned_m, [5.0, 2.0, -4.0], atol=0.03)


def test_acceleration_feed_forward_alone_accelerates_the_vehicle():
    sim = VehicleSim(PX4)
    sim.reset(0.0, [0.0, 0.0, -5.0], airborne=True)
    sim.set_setpoint(LocalSetpoint(position_ned_m=[math.nan, math.nan, -5.0], accel_ned_m_s2=[1.0, 0.0, math.nan]))
    sim.advance(2.0)
    # Drag takes a little: v = 2 m/s without it.
    assert 1.6 < sim.truth().v_ned_m_s[0] < 2.05


def test_yaw_setpoint_is_reached_and_yaw_rate_setpoint_turns_at_that_rate():
    sim = VehicleSim(PX4)
    sim.reset(0.0, [0.0, 0.0, -3.0], airborne=True)
    sim.set_setpoint(LocalSetpoint(position_ned_m=[0.0, 0.0, -3.0], yaw_rad=math.pi / 2.0))
    sim.advance(4.0)
    tr = sim.truth()
    assert tr.yaw_rad == pytest.approx(math.pi / 2.0, abs=0.01)
    assert np.allclose(tr.p_ned_m, [0.0, 0.0, -3.0], atol=0.05)  # yaw does not disturb position
    sim.set_setpoint(LocalSetpoint(position_ned_m=[0.0, 0.0, -3.0], yaw_rate_rad_s=0.5))
    sim.advance(6.0)
    y0 = sim.truth().yaw_rad
    sim.advance(7.0)
    assert math.remainder(sim.truth().yaw_rad - y0, 2 * math.pi) == pytest.approx(0.5, abs=0.02)


def test_yaw_half_a_turn_away_is_reached_through_the_short_way_and_wraps():
    sim = VehicleSim(PX4)
    sim.reset(0.0, [0.0, 0.0, -3.0], yaw_rad=3.0, airborne=True)
    sim.set_setpoint(LocalSetpoint(position_ned_m=[0.0, 0.0, -3.0], yaw_rad=-3.0))
    sim.advance(3.0)
    assert math.remainder(sim.truth().yaw_rad + 3.0, 2 * math.pi) == pytest.approx(0.0, abs=0.01)


def test_constant_wind_is_rejected_by_the_integrator():
    sim = VehicleSim(PX4, wind_ned_m_s=[4.0, -3.0, 0.0])
    sim.reset(0.0, [0.0, 0.0, -5.0], airborne=True)
    sim.advance(1.0)
    pushed = np.linalg.norm(sim.truth().p_ned_m[:2])
    sim.advance(15.0)
    tr = sim.truth()
    assert pushed > 0.01  # the wind does push at first
    assert np.linalg.norm(tr.p_ned_m - [0.0, 0.0, -5.0]) < 0.01
    # The vehicle leans into the wind: drag ~ 0.15 N s/m * 5 m/s on 1.5 kg -> ~3 deg.
    assert math.hypot(tr.roll_rad, tr.pitch_rad) > math.radians(2.0)


def test_gusts_are_seeded_and_stay_bounded():
    def run(seed):
        sim = VehicleSim(PX4, seed=seed, wind_ned_m_s=[2.0, 0.0, 0.0], gust_std_m_s=1.5)
        sim.reset(0.0, [0.0, 0.0, -5.0], airborne=True)
        out = []
        for k in range(1, 201):
            sim.advance(0.1 * k)
            out.append(sim.truth().p_ned_m.copy())
        return np.array(out)

    a, b, c = run(1), run(1), run(2)
    assert np.array_equal(a, b)
    assert not np.array_equal(a, c)
    assert np.max(np.linalg.norm(a - [0.0, 0.0, -5.0], axis=1)) < 0.3
    assert np.max(np.linalg.norm(a - [0.0, 0.0, -5.0], axis=1)) > 0.005


def test_hold_brakes_from_speed_and_then_keeps_the_stopping_point():
    sim = VehicleSim(PX4)
    sim.reset(0.0, [0.0, 0.0, -5.0], airborne=True)
    sim.set_setpoint(LocalSetpoint(velocity_ned_m_s=[6.0, 0.0, 0.0]))
    sim.advance(5.0)
    sim.set_setpoint(None)
    sim.advance(8.0)
    stop = sim.truth().p_ned_m.copy()
    sim.advance(15.0)
    tr = sim.truth()
    assert np.linalg.norm(tr.v_ned_m_s) < 0.01
    assert np.linalg.norm(tr.p_ned_m - stop) < 0.1
    assert tr.p_ned_m[2] == pytest.approx(-5.0, abs=0.1)


def test_mixer_produces_the_requested_thrust_and_torques_and_gives_up_yaw_first_when_saturated():
    from sitl_mock.controller import CascadedController
    from sitl_mock.quadrotor import PITCH_SIGNS, ROLL_SIGNS, YAW_SIGNS

    ctrl = CascadedController(PX4)
    d = PX4.arm_length_m / math.sqrt(2.0)

    def wrench(f):
        return (sum(f), d * sum(s * x for s, x in zip(ROLL_SIGNS, f)), d * sum(s * x for s, x in zip(PITCH_SIGNS, f)),
                PX4.yaw_moment_m * sum(s * x for s, x in zip(YAW_SIGNS, f)))

    ctrl._mix(14.0, 0.3, -0.2, 0.05)
    assert np.allclose(wrench(ctrl.f_cmd), (14.0, 0.3, -0.2, 0.05), atol=1e-12)
    # A yaw demand no rotor can give: roll, pitch and thrust kept, yaw reduced, rotors in range.
    ctrl._mix(14.0, 0.3, -0.2, 5.0)
    f = ctrl.f_cmd
    got = wrench(f)
    assert min(f) >= -1e-12 and max(f) <= PX4.max_thrust_n / 4.0 + 1e-12
    assert np.allclose(got[:3], (14.0, 0.3, -0.2), atol=1e-12)
    assert 0.0 < got[3] < 5.0


def test_a_stream_of_partial_setpoints_does_not_let_the_uncommanded_axis_drift():
    # Horizontal velocity only, streamed at 50 Hz while climbing out of a disturbance: the
    # altitude held is the one when the stream started, not re-latched per message.
    sim = VehicleSim(PX4)
    sim.reset(0.0, [0.0, 0.0, -5.0], airborne=True)
    sim.set_setpoint(LocalSetpoint(velocity_ned_m_s=[0.0, 0.0, -1.0]))
    sim.advance(0.5)  # now climbing at ~1 m/s
    z_start = sim.truth().p_ned_m[2]
    for k in range(1, 501):
        sim.set_setpoint(LocalSetpoint(velocity_ned_m_s=[1.0, 0.0, math.nan]))
        sim.advance(0.5 + 0.02 * k)
    assert sim.truth().p_ned_m[2] == pytest.approx(z_start, abs=0.02)


def test_a_stream_of_hold_requests_holds_one_point():
    sim = VehicleSim(PX4)
    sim.reset(0.0, [0.0, 0.0, -5.0], airborne=True)
    sim.set_setpoint(LocalSetpoint(velocity_ned_m_s=[0.2, 0.0, 0.0]))
    sim.advance(3.0)
    start = sim.truth().p_ned_m.copy()
    for k in range(1, 501):
        sim.set_setpoint(None)
        sim.advance(3.0 + 0.02 * k)
    assert np.linalg.norm(sim.truth().p_ned_m - start) < 0.1
    assert np.linalg.norm(sim.truth().v_ned_m_s) < 0.01


def test_setpoints_faster_than_the_outer_loop_do_not_speed_up_the_integrators():
    # The same wind disturbance, setpoints every 2 ms vs every 50 ms: the same response.
    def run(period_s):
        sim = VehicleSim(PX4, wind_ned_m_s=[3.0, 0.0, 0.0])
        sim.reset(0.0, [0.0, 0.0, -5.0], airborne=True)
        xs = []
        for k in range(1, int(round(4.0 / period_s)) + 1):
            sim.set_setpoint(LocalSetpoint(position_ned_m=[0.0, 0.0, -5.0]))
            sim.advance(k * period_s)
            if abs(k * period_s - round(k * period_s, 1)) < 1e-9:
                xs.append(sim.truth().p_ned_m[0])
        return np.array(xs)

    fast, slow = run(0.002), run(0.05)
    assert np.max(np.abs(fast[: len(slow)] - slow[: len(fast)])) < 0.01
    assert np.max(np.abs(slow)) > 0.02  # the wind did push


def test_a_heavier_vehicle_than_the_controller_believes_still_holds_altitude():
    import dataclasses

    heavy = dataclasses.replace(PX4, mass_kg=1.8)
    sim = VehicleSim(heavy, controller_params=PX4)
    sim.reset(0.0, [0.0, 0.0, -5.0], airborne=True)
    sim.advance(1.0)
    sagged = sim.truth().p_ned_m[2] + 5.0
    sim.advance(12.0)
    assert sagged > 0.02  # the extra weight pulls it down at first
    assert sim.truth().p_ned_m[2] == pytest.approx(-5.0, abs=0.01)


# ---------------------------------------------------------------- PX4 offboard at stock gains
def _px4_stock_step(step_m: float, duration_s: float = 8.0, dt: float = 0.02):
    sim = VehicleSim(PX4, flavour="px4", tuning="stock")
    sim.reset(0.0, [0.0, 0.0, ALT_NED_M], airborne=True)
    sim.set_setpoint(LocalSetpoint(position_ned_m=[step_m, 0.0, ALT_NED_M]))
    t, x, tilt = [], [], []
    for k in range(int(duration_s / dt)):
        sim.advance((k + 1) * dt)
        tr = sim.truth()
        t.append(tr.t_s)
        x.append(tr.p_ned_m[0])
        tilt.append(math.hypot(tr.roll_rad, tr.pitch_rad))
    return np.array(t), np.array(x), np.array(tilt)


def _linear_px4_step(step_m: float, duration_s: float = 8.0, dt: float = 0.001):
    """PX4 PositionControl's documented cascade at the stock MPC_* gains with an ideal attitude:
    v_sp = MPC_XY_P e, a = MPC_XY_VEL_P_ACC (v_sp - v) + I - MPC_XY_VEL_D_ACC dv/dt."""
    from sitl_mock.params import PX4_STOCK_GAINS as g

    x = v = a = integ = 0.0
    t, xs = [], []
    for k in range(int(duration_s / dt)):
        ev = g.pos_p_xy_1_s * (step_m - x) - v
        integ += g.vel_i_xy_1_s2 * ev * dt
        a = (g.vel_p_xy_1_s * ev + integ) / (1.0 + g.vel_d_xy)  # D on the measured acceleration
        v += a * dt
        x += v * dt
        t.append((k + 1) * dt)
        xs.append(x)
    return np.array(t), np.array(xs)


def _rise_overshoot(t, x, step):
    rise = t[np.argmax(x >= 0.9 * step)] - t[np.argmax(x >= 0.1 * step)]
    return rise, max(0.0, float(x.max() - step))


def test_px4_stock_small_step_rises_and_overshoots_as_its_documented_cascade_predicts():
    t, x, _ = _px4_stock_step(1.0)
    tl, xl = _linear_px4_step(1.0)
    rise, over = _rise_overshoot(t, x, 1.0)
    rise_l, over_l = _rise_overshoot(tl, xl, 1.0)
    assert abs(rise - rise_l) <= 0.2 * rise_l
    assert abs(over - over_l) <= max(0.2 * over_l, 0.02)


def test_px4_stock_position_only_moving_point_trails_by_speed_over_mpc_xy_p():
    from sitl_mock.params import PX4_STOCK_GAINS as g

    sim = VehicleSim(PX4, flavour="px4", tuning="stock")
    sim.reset(0.0, [0.0, 0.0, ALT_NED_M], airborne=True)
    lags = []
    for k in range(750):
        t = 0.02 * k
        sim.set_setpoint(LocalSetpoint(position_ned_m=[0.0, 1.0 * t, ALT_NED_M]))
        sim.advance(t + 0.02)
        if t > 10.0:
            lags.append(1.0 * (t + 0.02) - sim.truth().p_ned_m[1])
    assert abs(np.mean(lags) - 1.0 / g.pos_p_xy_1_s) <= 0.2 / g.pos_p_xy_1_s


def test_px4_stock_far_step_is_not_shaped_and_stays_inside_mpc_tiltmax_air():
    # Offboard setpoints reach PositionControl unsmoothed: a 20 m step tilts to the limit.
    _, x, tilt = _px4_stock_step(20.0, duration_s=10.0)
    assert math.degrees(tilt.max()) > 30.0
    assert math.degrees(tilt.max()) <= 45.0 + 2.0
    assert x.max() < 20.0 + 3.0


# ---------------------------------------------------------------- ArduCopter GUIDED (sitl_mock.guided)
def test_guided_shapes_a_far_step_inside_wpnav_speed_accel_and_psc_jerk_xy():
    from sitl_mock.guided import GuidedXY
    from sitl_mock.params import ARDUCOPTER_GUIDED as G

    g, dt = GuidedXY(G), 0.01
    g.set_position(50.0, 20.0, 0.0, 0.0, 0.0, 0.0)
    acc_prev = np.zeros(2)
    speeds, accs, jerks = [], [], []
    for _ in range(3000):
        g.update(dt, g.pos_d[0], g.pos_d[1], g.vel_d[0], g.vel_d[1])  # a vehicle on the shaped path
        acc = np.array(g.acc_d)
        speeds.append(np.hypot(*g.vel_d))
        accs.append(np.hypot(*acc))
        jerks.append(np.hypot(*(acc - acc_prev)) / dt)
        acc_prev = acc
    assert max(speeds) <= G.wpnav_speed_m_s + 1e-6 and max(speeds) > 0.8 * G.wpnav_speed_m_s
    assert max(accs) <= G.wpnav_accel_m_s2 + 1e-6
    assert max(jerks) <= G.jerk_xy_m_s3 + 1e-6
    assert np.hypot(g.pos_d[0] - 50.0, g.pos_d[1] - 20.0) < 0.05


def test_guided_carries_a_moving_target_on_between_messages_and_stop_freezes_it():
    from sitl_mock.guided import GuidedXY
    from sitl_mock.params import ARDUCOPTER_GUIDED as G

    g = GuidedXY(G)
    g.set_position(0.0, 0.0, 0.0, 1.0, 0.0, 0.0)
    for _ in range(100):  # 1 s without a message
        g.update(0.01, 0.0, 0.0, 0.0, 0.0)
    assert g.pos_t[1] == pytest.approx(1.0, abs=1e-9)
    g.stop()
    for _ in range(100):
        g.update(0.01, 0.0, 0.0, 0.0, 0.0)
    assert g.pos_t[1] == pytest.approx(1.0, abs=1e-9)


def test_guided_on_a_biased_ekf_velocity_rests_off_its_setpoint_by_bias_over_psc_posxy_p():
    # ArduCopter SITL's hovers rest 1.5-4 cm off the setpoint because its EKF velocity reads ~2 cm/s
    # off (reference/arducopter README): the loop holds the position error PSC_POSXY_P turns into it.
    import dataclasses

    from sitl_mock.params import ARDUCOPTER_GUIDED as G

    bias = (-0.02, 0.01)
    guided = dataclasses.replace(G, ekf_vel_bias_ne_m_s=bias, ekf_pos_bias_ne_m=(0.005, 0.0))
    sim = VehicleSim(PX4, flavour="ardupilot", tuning="stock", guided=guided)
    sim.reset(0.0, [0.0, 0.0, ALT_NED_M], airborne=True)
    sim.set_setpoint(LocalSetpoint(position_ned_m=[0.0, 0.0, ALT_NED_M]))
    sim.advance(30.0)
    p, v = sim.truth().p_ned_m, sim.truth().v_ned_m_s
    # Seen = truth + bias: seen position rests at setpoint - b_v / P, so truth at -b_v / P - b_p.
    assert p[0] == pytest.approx(-bias[0] / G.pos_p_1_s - 0.005, abs=2e-3)
    assert p[1] == pytest.approx(-bias[1] / G.pos_p_1_s, abs=2e-3)
    assert np.hypot(v[0], v[1]) < 1e-3
    with pytest.raises(ValueError):
        dataclasses.replace(G, ekf_vel_bias_ne_m_s=(math.nan, 0.0))


def test_guided_without_a_yaw_turns_the_nose_along_the_track_at_atc_slew_yaw():
    # WP_YAW_BEHAVIOR = 2 (stock): a message that ignores yaw and yaw rate turns the nose along the
    # desired velocity (once above 5 % of WPNAV_SPEED) at most ATC_SLEW_YAW (60 deg/s), as ArduCopter
    # SITL's recorded yaw does (reference 09: -55 -> 92 deg in ~2.5 s); a yaw in the message is kept.
    from sitl_mock.params import ARDUCOPTER_GUIDED as G

    def fly(yaw):
        sim = VehicleSim(QUAD_PRESETS["arducopter-sitl"], flavour="ardupilot", tuning="stock", guided=G)
        sim.reset(0.0, [0.0, 0.0, ALT_NED_M], yaw_rad=-1.0, airborne=True)
        yaws = []
        for k in range(400):  # 8 s at 50 Hz, a point moving east at 2 m/s
            t = 0.02 * k
            sim.set_setpoint(LocalSetpoint(position_ned_m=[0.0, 2.0 * t, ALT_NED_M], velocity_ned_m_s=[0.0, 2.0, 0.0],
                                           yaw_rad=yaw))
            sim.advance(t + 0.02)
            yaws.append(sim.truth().yaw_rad)
        return np.array(yaws)

    free = fly(None)
    assert free[-1] == pytest.approx(math.pi / 2.0, abs=0.02)
    rate = np.abs(np.diff(np.unwrap(free))) / 0.02
    assert rate.max() <= G.yaw_slew_rad_s * 1.15  # the attitude loop's own overshoot on top of the slew
    assert np.argmax(free > math.pi / 2.0 - 0.05) * 0.02 > (math.pi / 2.0 + 1.0 - 0.05) / G.yaw_slew_rad_s
    held = fly(-1.0)
    assert np.max(np.abs(held + 1.0)) < 0.02


def test_guided_a_turn_of_the_heading_leaves_the_lean_and_turns_its_shaped_rate():
    # AC_AttitudeControl keeps the lean as the target's thrust vector and its shaped rate about the
    # target's body axes: yawing (about the thrust axis) does not move the lean, it turns the rate.
    # So a circle flown nose-first trails the turning command as one flown with a fixed nose.
    from sitl_mock.guided import GuidedXY
    from sitl_mock.params import ARDUCOPTER_GUIDED as G

    g = GuidedXY(G)
    g.set_velocity(1.0, 0.0, 0.0, 0.0)
    for _ in range(40):  # mid-way through the speed-up: leaning North, the lean still rising
        g.update(0.0025, 0.0, 0.0, 0.0, 0.0, 0.0)
    ang, rate = list(g._ang), list(g._ang_rate)
    assert ang[0] > 0.01 and rate[0] > 0.05 and abs(ang[1]) < 1e-9
    g._turn_with_heading(math.pi / 2.0)
    assert g._ang == ang
    assert g._ang_rate[0] == pytest.approx(-rate[1], abs=1e-12) and g._ang_rate[1] == pytest.approx(rate[0])

    def lean_lag(yaw_follows: bool) -> float:
        g, dt, w = GuidedXY(G), 0.0025, 0.5
        g.reset(2.0, 0.0, 0.0, 2.0 * w)
        lags = []
        for k in range(int(20.0 / dt)):
            t = k * dt
            c, s = math.cos(w * t), math.sin(w * t)
            # A 2 m circle at 1 m/s flown by a vehicle on the shaped path: the lean asked for is the
            # shaped centripetal acceleration, turning at w.
            g.set_position(2.0 * c, 2.0 * s, -2.0 * w * s, 2.0 * w * c, -2.0 * w * w * c, -2.0 * w * w * s)
            yaw = math.atan2(c, -s) if yaw_follows else None
            # where the shaped path is after this step (the PID then sees no error)
            pd = [g.pos_d[i] + g.vel_d[i] * dt + 0.5 * g.acc_d[i] * dt * dt for i in range(2)]
            vd = [g.vel_d[i] + g.acc_d[i] * dt for i in range(2)]
            an, ae = g.update(dt, pd[0], pd[1], vd[0], vd[1], yaw)
            if t > 15.0:
                ad = g.acc_d
                lags.append(math.remainder(math.atan2(ad[1], ad[0]) - math.atan2(ae, an), 2.0 * math.pi))
        return float(np.mean(lags))

    # The shaping trails the command by about (ATC_INPUT_TC - the rate feed-forward's lead 1/P) x w,
    # nose-first or not.
    assert lean_lag(False) == pytest.approx((G.input_tc_s - 1.0 / G.attitude_p_1_s) * 0.5, rel=0.1)
    assert lean_lag(True) == pytest.approx(lean_lag(False), rel=0.05)
