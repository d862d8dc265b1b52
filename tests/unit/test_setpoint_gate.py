"""The setpoint gate (companion.setpoint_gate): what passes, what is clamped, what is never sent."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from companion.config import ChaseConfig, ConfigError, load_config
from companion.setpoint_gate import (
    MARGIN_REFILL_S,
    GateLimits,
    SafetyConfig,
    SetpointGate,
    check_setpoint,
    clamp_into_fence,
)
from link.ports import SetpointEnu
from planner.config import LimitsConfig

G = 9.81
LIMITS = GateLimits.from_config(SafetyConfig(), LimitsConfig(), G)
HOME = np.array([0.0, 0.0, 0.0])
PERIOD = 0.02


def sp(t=1.0, p=(0.0, 0.0, 2.0), v=(0.0, 0.0, 0.0), a=None, yaw=None) -> SetpointEnu:
    return SetpointEnu(t, np.array(p, dtype=float), np.array(v, dtype=float), None if a is None else np.array(a, float), yaw)


def test_the_limits_are_the_planners_own():
    lim = LimitsConfig()
    assert LIMITS.v_xy_max_m_s == lim.v_xy_max_m_s and LIMITS.v_z_max_m_s == lim.v_z_max_m_s
    assert LIMITS.a_xy_max_m_s2 == pytest.approx(G * lim.tilt_max_rad)
    assert (LIMITS.a_z_min_m_s2, LIMITS.a_z_max_m_s2) == pytest.approx(((lim.thrust_min_ratio - 1) * G,
                                                                       (lim.thrust_max_ratio - 1) * G))


def test_a_chase_at_top_speed_passes_every_period():
    # 12 m/s diagonal-free along x, one setpoint per 20 ms, with the planner's largest tilt.
    prev = None
    for k in range(200):
        t = k * PERIOD
        cand = sp(t, (12.0 * t, 0.0, 2.0), (12.0, 0.0, 0.0), (G * LimitsConfig().tilt_max_rad, 0.0, 0.0))
        verdict = check_setpoint(cand, prev, LIMITS, HOME)
        assert verdict.ok and not verdict.clamped, verdict
        prev = verdict.setpoint


@pytest.mark.parametrize("cand, reason", [
    (sp(p=(math.nan, 0.0, 2.0)), "non_finite"),
    (sp(v=(0.0, math.inf, 0.0)), "non_finite"),
    (sp(a=(0.0, 0.0, math.nan)), "non_finite"),
    (sp(yaw=math.nan), "non_finite"),
    (sp(p=(1e12, 0.0, 2.0)), "fence"),
    (sp(p=(400.0, 400.0, 2.0)), "fence"),  # 566 m from home
    (sp(p=(0.0, 0.0, 0.5)), "altitude"),
    (sp(p=(0.0, 0.0, 121.0)), "altitude"),
    (sp(v=(3e7, 0.0, 0.0)), "velocity"),
    (sp(v=(0.0, 0.0, -3.0 * 1.21)), "velocity"),
    (sp(a=(0.0, 1.5 * G * LimitsConfig().tilt_max_rad, 0.0)), "acceleration"),  # beyond the tilt box + tolerance
    (sp(a=(0.0, 0.0, -9.0)), "acceleration"),
])
def test_a_bad_setpoint_is_rejected_with_its_reason(cand, reason):
    verdict = check_setpoint(cand, None, LIMITS, HOME)
    assert not verdict.ok and verdict.reason == reason


def test_the_fence_is_around_home_not_the_origin():
    home = np.array([450.0, 0.0, 10.0])
    assert check_setpoint(sp(p=(900.0, 0.0, 12.0)), None, LIMITS, home).ok
    assert check_setpoint(sp(p=(0.0, 0.0, 12.0)), None, LIMITS, home).ok
    assert check_setpoint(sp(p=(-60.0, 0.0, 12.0)), None, LIMITS, home).reason == "fence"
    assert check_setpoint(sp(p=(450.0, 0.0, 10.5)), None, LIMITS, home).reason == "altitude"
    # unknown home (NaN): the local origin
    assert check_setpoint(sp(p=(0.0, 0.0, 2.0)), None, LIMITS, np.full(3, math.nan)).ok


def test_a_velocity_or_acceleration_within_the_tolerance_is_clamped_to_the_limit():
    a_max = G * LimitsConfig().tilt_max_rad
    verdict = check_setpoint(sp(v=(13.0, -12.5, 0.0), a=(1.05 * a_max, 0.0, 0.0)), None, LIMITS, HOME)
    assert verdict.ok and set(verdict.clamped) == {"velocity", "acceleration"}
    assert np.allclose(verdict.setpoint.velocity_m_s, [12.0, -12.0, 0.0])
    assert verdict.setpoint.accel_m_s2[0] == pytest.approx(a_max)


def test_a_step_beyond_top_speed_times_the_time_plus_the_margin_is_rejected():
    prev = sp(t=1.0, p=(0.0, 0.0, 2.0))
    bound = 12.0 * 1.2 * PERIOD + 1.0
    assert check_setpoint(sp(t=1.0 + PERIOD, p=(bound - 0.01, 0.0, 2.0)), prev, LIMITS, HOME).ok
    assert check_setpoint(sp(t=1.0 + PERIOD, p=(bound + 0.01, 0.0, 2.0)), prev, LIMITS, HOME).reason == "step"
    # the 12 m spoof of issue 8, and a 14 m setpoint step
    assert check_setpoint(sp(t=1.0 + PERIOD, p=(0.0, 12.0, 2.0)), prev, LIMITS, HOME).reason == "step"
    # vertical steps are bounded by the vertical speed
    assert check_setpoint(sp(t=1.0 + PERIOD, p=(0.0, 0.0, 3.2)), prev, LIMITS, HOME).reason == "step"
    # after a long pause (autopilot in charge) the bound grows with the time
    assert check_setpoint(sp(t=11.0, p=(100.0, 0.0, 2.0)), prev, LIMITS, HOME).ok


def test_the_step_margin_is_a_bucket_one_jump_passes_a_creep_faster_than_top_speed_does_not():
    top = 12.0 * 1.2 * PERIOD  # per setpoint at top speed (with the tolerance)
    gate = SetpointGate(LIMITS)
    gate.sent(sp(t=1.0, p=(0.0, 0.0, 2.0)))
    # A setpoint walking 0.4 m per cycle beyond top speed (a slowly diverging estimate: 32 m/s
    # over the planner's 12) passes the per-step bound every time but drains the margin.
    t, x, sent = 1.0, 0.0, 0
    for _ in range(10):
        t, x = t + PERIOD, x + top + 0.4
        verdict = gate.check(sp(t=t, p=(x, 0.0, 2.0)), HOME)
        if not verdict.ok:
            break
        gate.sent(verdict.setpoint)
        sent += 1
    assert 1 <= sent <= 3 and verdict.reason == "step"
    # At top speed the bucket refills (MARGIN_REFILL_S): one legitimate jump passes again later.
    x = gate.last_sent.position_m[0]
    for _ in range(int(MARGIN_REFILL_S / PERIOD) + 1):
        t, x = t + PERIOD, x + 0.9 * top
        verdict = gate.check(sp(t=t, p=(x, 0.0, 2.0)), HOME)
        assert verdict.ok
        gate.sent(verdict.setpoint)
    assert gate.margin_m == pytest.approx(LIMITS.step_margin_m)
    assert gate.check(sp(t=t + PERIOD, p=(x + top + 0.9, 0.0, 2.0)), HOME).ok


def test_the_gate_counts_logs_once_per_reason_and_holds_the_last_good_setpoint(caplog):
    gate = SetpointGate(LIMITS)
    good = sp(t=0.0, p=(10.0, 5.0, 2.0), v=(1.0, 0.0, 0.0))
    gate.sent(gate.check(good, HOME).setpoint)
    with caplog.at_level("ERROR", logger="companion"):
        for k in range(1, 6):
            assert not gate.check(sp(t=k * PERIOD, p=(1e12, 0.0, 2.0)), HOME).ok
        assert not gate.check(sp(t=6 * PERIOD, v=(3e7, 0.0, 0.0), p=(10.0, 5.0, 2.0)), HOME).ok
    assert gate.rejected["fence"] == 5 and gate.rejected["velocity"] == 1 and gate.rejections == 6
    assert caplog.text.count("setpoint gate: rejected") == 2  # once per reason
    assert gate.streak_s(6 * PERIOD) == pytest.approx(5 * PERIOD)
    hold = gate.safe_hold(6 * PERIOD, None, HOME, 0.3)
    assert np.array_equal(hold.position_m, good.position_m) and not np.any(hold.velocity_m_s) and hold.accel_m_s2 is None
    assert hold.yaw_rad == 0.3
    gate.sent(hold, accepted=False)
    assert gate.streak_s(7 * PERIOD) > 0.0  # a hold does not end the streak ...
    gate.sent(gate.check(sp(t=8 * PERIOD, p=(10.0, 5.0, 2.0)), HOME).setpoint)
    assert gate.streak_s(8 * PERIOD) == 0.0  # ... a setpoint that passed does
    status = gate.status()
    assert status["gate_rejections"] == 6 and status["gate_last_reason"] == "velocity"
    assert status["gate_rejected_by_reason"] == {"fence": 5, "velocity": 1}


def test_the_safe_hold_is_clamped_into_the_fence():
    assert np.allclose(clamp_into_fence([600.0, 0.0, 0.2], LIMITS, HOME), [500.0, 0.0, 1.0])
    assert np.allclose(clamp_into_fence([3.0, 4.0, 200.0], LIMITS, HOME), [3.0, 4.0, 120.0])
    gate = SetpointGate(LIMITS)
    assert np.allclose(gate.safe_hold(0.0, [0.0, 900.0, 2.0], HOME, None).position_m, [0.0, 500.0, 2.0])
    assert gate.safe_hold(0.0, [math.nan, 0.0, 2.0], HOME, None) is None


@pytest.mark.parametrize("key, value", [
    ("fence_radius_m", 0.0), ("alt_max_m", -1.0), ("alt_min_m", 200.0), ("limit_tolerance", 2.0),
    ("step_margin_m", math.inf), ("reject_hold_s", 0.0), ("approach_done_m", 6.0),
    ("safe_hold_resume_m", 0.0), ("safe_hold_resume_m", math.nan),
    ("safe_hold_resume_m", 1.5),  # beyond step_margin_m: the resumed first setpoint would be refused
])
def test_bad_safety_values_are_rejected_naming_the_key(key, value, tmp_path):
    with pytest.raises(ConfigError, match=f"safety.{key}"):
        load_config(None, [f"safety.{key}={value}"])


def test_the_altitude_band_must_hold_the_follow_height_and_the_safe_altitude():
    with pytest.raises(ConfigError, match="safety.alt_min_m"):
        load_config(None, ["safety.alt_min_m=3.0"])  # follow height 2 m
    with pytest.raises(ConfigError, match="safety.alt_max_m"):
        load_config(None, ["safety.alt_max_m=8.0"])  # safe altitude 10 m
    assert dataclasses.replace(ChaseConfig().safety, alt_max_m=10.0).alt_max_m == 10.0


def test_chase_status_shows_the_gates_rejections_and_the_failsafe_cause():
    from companion.operator import format_status

    screen = format_status({"source": "service", "mission": "failsafe", "gate_rejections": 3,
                            "gate_last_reason": "step", "failsafe_cause": "offboard_loss"})
    assert "3 setpoints rejected, last: step" in screen and "offboard_loss" in screen
    assert "gate" not in format_status({"source": "service", "gate_rejections": 0})


ARDU_STOCK_PARAMS = {"WPNAV_SPEED": 1000.0, "WPNAV_ACCEL": 250.0, "PSC_JERK_XY": 5.0, "ANGLE_MAX": 3000.0}


def test_without_autopilot_parameters_the_gate_is_the_planners_boxes_under_the_configured_autopilot_limits():
    cfg = ChaseConfig()
    lim = GateLimits.from_planner(cfg.safety, cfg.planner)
    # PX4 defaults: planner.autopilot (12 m/s, 5.36 m/s^2, 45 deg) is above the boxes: unchanged gate.
    assert (lim.v_xy_max_m_s, lim.a_xy_max_m_s2) == (LIMITS.v_xy_max_m_s, LIMITS.a_xy_max_m_s2)
    assert dict(lim.sources)["v_xy_max_m_s"] == "planner.mpc.limits.v_xy_max_m_s"
    low = dataclasses.replace(cfg.planner, autopilot=dataclasses.replace(cfg.planner.autopilot, speed_max_m_s=4.0,
                                                                         accel_max_m_s2=2.0))
    lim = GateLimits.from_planner(cfg.safety, low)  # configured lower (docs/sitl.md's ArduCopter snippet)
    assert (lim.v_xy_max_m_s, lim.a_xy_max_m_s2) == (4.0, 2.0)
    assert dict(lim.sources)["a_xy_max_m_s2"] == "planner.autopilot.accel_max_m_s2"


def test_the_gate_is_never_above_the_autopilots_limits_read_at_connect_and_status_names_their_parameters(caplog):
    # Issue 9: the gate was built from the configured limits only, so on stock ArduCopter
    # (WPNAV_SPEED 10 m/s, WPNAV_ACCEL 2.5 m/s^2) it passed 12.5 m/s and 5 m/s^2 setpoints the
    # planner itself would never make. Now the resolved limits feed the planner and the gate.
    from test_loop import make_app

    from companion.operator import format_status
    from link.ports import Flavour

    app, clock, ap, car = make_app(flavour=Flavour.ARDUPILOT)
    ap.params = dict(ARDU_STOCK_PARAMS)
    with caplog.at_level("INFO", logger="companion"):
        app.connect(5.0)
    gate = app.loop.stream.gate
    assert gate.limits.v_xy_max_m_s == pytest.approx(10.0) and gate.limits.a_xy_max_m_s2 == pytest.approx(2.5)
    assert app.planner_cfg.autopilot == app.autopilot_limits.limits  # one object feeds both
    src = dict(gate.limits.sources)
    assert (src["v_xy_max_m_s"], src["a_xy_max_m_s2"]) == ("WPNAV_SPEED", "WPNAV_ACCEL")
    assert "setpoint gate limits: v_xy 10 m/s (WPNAV_SPEED), v_z 3 m/s (mpc.limits.v_z_max_m_s), " \
           "a_xy 2.5 m/s^2 (WPNAV_ACCEL)" in caplog.text
    assert gate.check(sp(v=(12.5, 0.0, 0.0)), HOME).reason == "velocity"  # was clamped to 12 and sent
    assert gate.check(sp(t=2.0, a=(3.5, 0.0, 0.0)), HOME).reason == "acceleration"  # was sent as is
    clamped = gate.check(sp(t=3.0, v=(11.0, 0.0, 0.0), a=(2.8, 0.0, 0.0)), HOME)
    assert clamped.ok and clamped.setpoint.velocity_m_s[0] == pytest.approx(10.0)
    assert clamped.setpoint.accel_m_s2[0] == pytest.approx(2.5)
    status = app.status()
    assert status["gate_limits"]["v_xy_max_m_s"] == {"value": 10.0, "source": "WPNAV_SPEED"}
    assert "gate lim   v_xy 10 m/s (WPNAV_SPEED)" in format_status(status)


def test_the_gate_refuses_limits_that_are_not_the_planners():
    from companion.autopilot_limits import resolve_limits
    from link.ports import Flavour

    cfg = ChaseConfig()
    resolved = resolve_limits(cfg.planner.autopilot, Flavour.ARDUPILOT, ARDU_STOCK_PARAMS)
    with pytest.raises(ValueError, match="one source|resolved at connect"):
        GateLimits.from_planner(cfg.safety, cfg.planner, resolved)  # the planner was not given them
    planner = dataclasses.replace(cfg.planner, autopilot=resolved.limits)
    lim = GateLimits.from_planner(cfg.safety, planner, resolved)
    assert dict(lim.sources)["v_xy_max_m_s"] == "WPNAV_SPEED"
    # ANGLE_MAX 30 deg alone (the speed and accel parameters higher than the config): g tan(30 deg) bounds a
    tilted = resolve_limits(cfg.planner.autopilot, Flavour.ARDUPILOT, {"ANGLE_MAX": 1500.0})
    lim = GateLimits.from_planner(cfg.safety, dataclasses.replace(cfg.planner, autopilot=tilted.limits), tilted)
    assert lim.a_xy_max_m_s2 == pytest.approx(G * math.tan(math.radians(15.0)))
    assert dict(lim.sources)["a_xy_max_m_s2"] == "ANGLE_MAX"


def test_the_horizontal_vector_is_held_to_the_autopilots_magnitude_limits_not_only_per_axis():
    # Both autopilots limit the horizontal speed and acceleration as vectors; a plan in a corner of
    # the per-axis boxes is sqrt(2) past them (stiff world planner_fail: 6.36 m/s^2 against 5.36).
    cfg = ChaseConfig()
    lim = GateLimits.from_planner(cfg.safety, cfg.planner)
    ap = cfg.planner.autopilot
    a_norm = min(ap.accel_max_m_s2, G * math.tan(ap.tilt_max_rad))
    assert (lim.v_xy_norm_max_m_s, lim.a_xy_norm_max_m_s2) == (ap.speed_max_m_s, a_norm)
    corner = lim.a_xy_max_m_s2
    verdict = check_setpoint(sp(v=(11.0, -11.0, 0.0), a=(corner, corner, 0.0)), None, lim, HOME)
    assert verdict.ok and set(verdict.clamped) == {"velocity", "acceleration"}
    v, a = verdict.setpoint.velocity_m_s, verdict.setpoint.accel_m_s2
    assert math.hypot(v[0], v[1]) == pytest.approx(ap.speed_max_m_s) and v[0] == pytest.approx(-v[1])  # direction kept
    assert math.hypot(a[0], a[1]) == pytest.approx(a_norm) and a[0] == pytest.approx(a[1])
    inside = check_setpoint(sp(v=(8.0, 8.0, 0.0), a=(3.0, 3.0, 0.0)), None, lim, HOME)
    assert inside.ok and inside.clamped == ()
    # Without an autopilot's limits the gate is the planner's boxes alone (per axis).
    assert check_setpoint(sp(v=(11.0, -11.0, 0.0)), None, LIMITS, HOME).clamped == ()
