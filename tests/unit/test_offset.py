"""planner/offset.py: the follow offset's math, its transition and the planner aiming at it."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from planner.config import OffsetConfig, PlannerConfig, with_flavour_tuning
from planner.errors import PlanningError
from planner.offset import (
    CarHeading,
    FollowOffset,
    OffsetTransition,
    check_offset,
    convert_frame,
    goal_from,
    heading_spread_m,
    offset_enu,
    orbit_limits,
    track_heading,
)
from planner.planner import Planner
from planner.types import IVX, IX, IY, IZ, CarMeasurement, CarPrediction

CFG = OffsetConfig()


def _prediction(v=(1.0, 0.0), n=20, dt=0.04, t=0.0, omega=0.0):
    """A car at the origin driving at ``v`` (turning at ``omega``), as a predictor returns it."""
    k = np.arange(n + 1)
    speed = math.hypot(*v)
    h0 = math.atan2(v[1], v[0])
    h = h0 + omega * k * dt
    vel = np.stack([speed * np.cos(h), speed * np.sin(h)], axis=1)
    p = np.cumsum(np.vstack([np.zeros((1, 2)), vel[:-1] * dt]), axis=0)
    acc = np.stack([-omega * vel[:, 1], omega * vel[:, 0]], axis=1)
    return CarPrediction(t, dt, p, vel, acc, 2.0, np.full(2, math.nan), math.nan)


def test_car_frame_offset_behind_points_against_the_heading():
    tr = OffsetTransition.constant("car", [5.0, 0.0, 3.0], 0.0, CFG)
    off = offset_enu(_prediction(v=(0.0, 2.0)), tr, math.pi / 2, CFG)  # driving north
    np.testing.assert_allclose(off[0], [0.0, -5.0, 3.0], atol=1e-12)
    np.testing.assert_allclose(off[-1], [0.0, -5.0, 3.0], atol=1e-12)


def test_car_frame_offset_left_is_left_of_the_heading():
    tr = OffsetTransition.constant("car", [0.0, 4.0, 2.0], 0.0, CFG)
    off = offset_enu(_prediction(v=(2.0, 0.0)), tr, 0.0, CFG)  # driving east: left is north
    np.testing.assert_allclose(off[0], [0.0, 4.0, 2.0], atol=1e-12)


def test_local_frame_offset_ignores_the_heading():
    tr = OffsetTransition.constant("local", [1.0, -2.0, 3.0], 0.0, CFG)  # north 1, east -2
    off = offset_enu(_prediction(v=(0.0, 2.0)), tr, 1.0, CFG)
    np.testing.assert_allclose(off, np.tile([-2.0, 1.0, 3.0], (21, 1)))


def _heading_at(angle, rate, cfg):
    h = CarHeading(cfg)
    h.heading_rad = h.target_rad = angle
    h.rate_rad_s = rate
    return h


@pytest.mark.parametrize("jerk", [CFG.orbit_jerk_max_m_s3, 0.0, 2.0])
def test_a_steady_turn_inside_the_orbit_limits_is_followed_without_lag(jerk):
    # 5 m behind a car turning at 0.3 rad/s: 1.5 m/s and 0.45 m/s^2 around it, inside 3 m/s and 1.5 m/s^2;
    # with or without the orbit's jerk limit.
    cfg = dataclasses.replace(CFG, orbit_jerk_max_m_s3=jerk)
    tr = OffsetTransition.constant("car", [5.0, 0.0, 3.0], 0.0, cfg)
    off = offset_enu(_prediction(v=(1.0, 0.0), omega=0.3), tr, _heading_at(0.0, 0.3, cfg), cfg)
    heading = np.unwrap(np.arctan2(-off[:, 1], -off[:, 0]))
    np.testing.assert_allclose(heading, 0.3 * 0.04 * np.arange(21), atol=1e-9)


def test_a_sharp_turn_swings_the_offset_point_no_faster_than_the_orbit_limits():
    cfg = dataclasses.replace(CFG, orbit_speed_max_m_s=2.0, orbit_accel_max_m_s2=1.0)
    tr = OffsetTransition.constant("car", [5.0, 0.0, 3.0], 0.0, cfg)
    h = CarHeading(cfg)
    h.update(0.0, [1.0, 0.0], lever_m=5.0)
    headings = []
    for k in range(1, 1200):  # the car turns around at once: it now drives west
        headings.append(h.update(0.01 * k, [-1.0, 0.0], smoothing_s=0.0, lever_m=5.0))
    w = np.diff(np.unwrap(headings)) / 0.01
    assert np.abs(w).max() <= 2.0 / 5.0 + 1e-9  # orbit speed / lever
    assert np.abs(np.diff(w)).max() / 0.01 <= 1.0 / 5.0 + 1e-6  # orbit acceleration / lever
    assert abs(abs(headings[-1]) - math.pi) < 0.01  # and it gets there (pi * 5 / 2 s plus the ramps)
    off = offset_enu(_prediction(v=(-1.0, 0.0), omega=2.0), tr, h, cfg)
    speed = np.hypot(*np.diff(off[:, :2], axis=0).T) / 0.04
    assert speed.max() <= 2.0 + 1e-6


def test_a_jerk_limited_heading_changes_its_orbit_acceleration_no_faster_than_the_jerk_limit():
    # The same about-turn under orbit_jerk_max_m_s3: rate, acceleration and now its change inside
    # the limits / lever, no overshoot of the half-turn worth a centimetre, and it still gets there.
    for jerk in (1.0, 2.0, 5.0):
        cfg = dataclasses.replace(CFG, orbit_speed_max_m_s=2.0, orbit_accel_max_m_s2=1.0, orbit_jerk_max_m_s3=jerk)
        h = CarHeading(cfg)
        h.update(0.0, [1.0, 0.0], lever_m=5.0)
        headings = np.unwrap([h.update(0.01 * k, [-1.0, 0.0], smoothing_s=0.0, lever_m=5.0) for k in range(1, 1500)])
        w = np.diff(headings) / 0.01
        a = np.diff(w) / 0.01
        assert np.abs(w).max() <= 2.0 / 5.0 + 1e-9
        assert np.abs(a).max() <= 1.0 / 5.0 + 1e-6
        assert np.abs(np.diff(a)).max() / 0.01 <= jerk / 5.0 + 1e-6
        assert np.abs(headings).max() - math.pi < 0.01  # 5 cm at the 5 m lever
        assert abs(abs(headings[-1]) - math.pi) < 1e-3
    # Without the jerk limit the same turn steps its acceleration (what the limit is for).
    h = CarHeading(dataclasses.replace(CFG, orbit_speed_max_m_s=2.0, orbit_accel_max_m_s2=1.0, orbit_jerk_max_m_s3=0.0))
    h.update(0.0, [1.0, 0.0], lever_m=5.0)
    w = np.diff(np.unwrap([h.update(0.01 * k, [-1.0, 0.0], smoothing_s=0.0, lever_m=5.0) for k in range(1, 400)])) / 0.01
    assert np.abs(np.diff(np.diff(w) / 0.01)).max() / 0.01 > 10.0


def test_a_car_turning_faster_than_the_orbit_is_followed_the_same_way_round_and_two_trackers_stay_together():
    # 4 m beside a car turning at 1 rad/s for 20 s, the orbit limited to 0.5 rad/s: the heading falls
    # behind by more than half a turn. It keeps turning the car's way (no flip back the short way
    # round), and a second tracker fed the same headings with 5 mrad of noise stays within 0.3 rad
    # of it (with the flip they parted by 1.9 rad: the offset frame's metres on the random car).
    cfg = dataclasses.replace(CFG, orbit_accel_max_m_s2=1.0, heading_smoothing_s=0.0)
    rng = np.random.default_rng(0)
    trackers, out = (CarHeading(cfg), CarHeading(cfg)), ([], [])
    for k in range(3000):
        t = 0.01 * k
        angle = min(t, 20.0)
        for i, h in enumerate(trackers):
            a = angle + (0.005 * rng.standard_normal() if i else 0.0)
            out[i].append(h.update(t, [2.0 * math.cos(a), 2.0 * math.sin(a)], smoothing_s=0.0, lever_m=4.0))
    u0, u1 = np.unwrap(out[0]), np.unwrap(out[1])
    assert (np.diff(u0) / 0.01).min() > -0.01  # never back the other way
    assert np.abs(np.angle(np.exp(1j * (u0 - u1)))).max() < 0.3


def test_turn_smoothing_takes_the_turn_rates_noise_out_of_the_heading_and_its_prediction():
    # A car on a steady 0.5 rad/s turn whose reported turn rate carries 0.013 rad/s of noise (the
    # car filter's, on the circle): the low-passed turn rate moves the heading's rate less, and the
    # predicted stages turn at the smoothed rate (the prediction's turns shifted by the bias).
    def run(tau):
        cfg = dataclasses.replace(CFG, turn_smoothing_s=tau, orbit_jerk_max_m_s3=0.0)
        h, rng, rates = CarHeading(cfg), np.random.default_rng(1), []
        for k in range(400):
            t = 0.04 * k
            a = 0.5 * t
            h.update(t, [math.cos(a), math.sin(a)],
                     turn_rate_rad_s=0.5 + 0.013 * rng.standard_normal(), lever_m=5.0)
            rates.append(h.rate_rad_s)
        return h, np.std(rates[100:])
    smooth, noisy = run(1.0), run(0.0)
    assert smooth[1] < 0.5 * noisy[1]
    h = smooth[0]
    h.update(16.0, [math.cos(8.0), math.sin(8.0)], turn_rate_rad_s=0.6, lever_m=5.0)  # one outlier of 0.1 rad/s
    assert abs(h.turn_rad_s - 0.5) < 0.015 and h.turn_bias_rad_s > 0.08
    tr = OffsetTransition.constant("car", [5.0, 0.0, 3.0], 0.0, h.cfg)
    off = offset_enu(_prediction(v=(math.cos(h.heading_rad), math.sin(h.heading_rad)), omega=0.5 + h.turn_bias_rad_s),
                     tr, h, h.cfg)
    turn = np.diff(np.unwrap(np.arctan2(-off[:, 1], -off[:, 0]))) / 0.04
    assert np.abs(turn[-5:] - h.turn_rad_s).max() < 0.02  # the stages turn at the smoothed rate


def test_heading_is_held_below_the_speed_threshold_and_follows_above():
    h = CarHeading(dataclasses.replace(CFG, heading_min_speed_m_s=0.5))
    assert h.update(0.0, [2.0, 0.0]) == pytest.approx(0.0)
    for k in range(1, 50):
        assert h.update(0.1 * k, [0.0, 0.1]) == pytest.approx(0.0)  # slow: the direction is noise, held
    for k in range(50, 200):
        h.update(0.1 * k, [0.0, 2.0])
    assert h.heading_rad == pytest.approx(math.pi / 2, abs=1e-3)


def test_heading_starts_from_the_body_heading_while_the_car_is_parked():
    h = CarHeading(CFG)
    assert h.update(0.0, [0.0, 0.0], body_heading_rad=1.2) == pytest.approx(1.2)


def test_frame_conversion_round_trips():
    v = np.array([5.0, -3.0, 2.0])
    for heading in (0.0, 0.7, -2.5):
        local = convert_frame(v, "car", "local", heading)
        np.testing.assert_allclose(convert_frame(local, "local", "car", heading), v, atol=1e-12)
    np.testing.assert_allclose(convert_frame(v, "car", "local", 0.0), [-3.0, -5.0, 2.0], atol=1e-12)


@pytest.mark.parametrize("vec, why", [([math.nan, 0, 3], "finite"), ([30.0, 0, 3], "horizontal"),
                                      ([0, 0, 0.2], "up"), ([0, 0, 99], "up"), ([1, 2], "3 numbers"),
                                      (["a", 1, 2], "3 numbers")])
def test_bad_offsets_are_refused_with_a_reason(vec, why):
    with pytest.raises(PlanningError, match=why):
        check_offset("car", vec, CFG)


def test_unknown_frame_is_refused():
    with pytest.raises(PlanningError, match="frame"):
        check_offset("body", [0, 0, 3], CFG)


def test_follow_offset_unchanged_on_bad_input():
    fo = FollowOffset(CFG, 2.0)
    before = fo.transition
    with pytest.raises(PlanningError):
        fo.set(1.0, "car", [math.inf, 0.0, 3.0])
    assert fo.transition is before


def test_up_defaults_to_follow_height():
    fo = FollowOffset(CFG, 2.5)
    frame, now, _ = fo.current(0.0)
    assert frame == "car"
    np.testing.assert_allclose(now, [0.0, 0.0, 2.5])
    fo = FollowOffset(dataclasses.replace(CFG, up_m=4.0, frame="local", north_m=1.0), 2.5)
    np.testing.assert_allclose(fo.current(0.0)[1], [1.0, 0.0, 4.0])


def _sampled(tr, t_end, dt=0.01):
    t = np.arange(0.0, t_end, dt)
    p = np.array([tr.at(x)[0] for x in t])
    v = np.array([tr.at(x)[1] for x in t])
    return t, p, v


def test_transition_respects_speed_and_acceleration_limits_and_ends_at_target():
    tr = OffsetTransition.constant("car", [0.0, 0.0, 2.0], 0.0, CFG).retarget(1.0, [5.0, 0.0, 3.0])
    _, p, v = _sampled(tr, tr.end_s() + 1.0)
    speed = np.linalg.norm(v, axis=1)
    assert speed.max() <= CFG.speed_max_m_s + 1e-9
    assert speed.max() > 0.99 * CFG.speed_max_m_s  # long enough to cruise
    acc = np.linalg.norm(np.diff(v, axis=0), axis=1) / 0.01
    assert acc.max() <= CFG.accel_max_m_s2 + 1e-6
    np.testing.assert_allclose(p[-1], [5.0, 0.0, 3.0], atol=1e-12)
    # The velocity is the position's derivative (the planner differentiates the offset).
    np.testing.assert_allclose(np.diff(p, axis=0) / 0.01, 0.5 * (v[1:] + v[:-1]), atol=1e-3)


def test_retarget_mid_move_is_continuous_and_bounded():
    tr = OffsetTransition.constant("car", [0.0, 0.0, 2.0], 0.0, CFG).retarget(0.0, [5.0, 0.0, 3.0])
    p_mid, v_mid = tr.at(3.0)
    tr2 = tr.retarget(3.0, [0.0, 4.0, 2.0])
    p2, v2 = tr2.at(3.0)
    np.testing.assert_allclose(p2, p_mid)
    np.testing.assert_allclose(v2, v_mid)
    _, _, v = _sampled(tr2, tr2.end_s() + 0.5)
    assert np.linalg.norm(v, axis=1).max() <= CFG.speed_max_m_s + 1e-9
    acc = np.linalg.norm(np.diff(v, axis=0), axis=1) / 0.01
    assert acc.max() <= CFG.accel_max_m_s2 + 1e-6
    np.testing.assert_allclose(tr2.at(tr2.end_s() + 0.1)[0], [0.0, 4.0, 2.0], atol=1e-12)


def test_retarget_across_frames_keeps_the_point_where_it_is():
    tr = OffsetTransition.constant("car", [5.0, 0.0, 3.0], 0.0, CFG)
    tr2 = tr.retarget(0.0, [0.0, 0.0, 3.0], frame="local", heading_rad=0.0)
    np.testing.assert_allclose(tr2.at(0.0)[0], [0.0, -5.0, 3.0], atol=1e-12)  # 5 m behind an east-bound car


def test_goal_moves_prediction_and_terminal_centre_by_the_offset():
    pred = _prediction(v=(1.0, 0.0))
    off = np.tile([-5.0, 0.0, 3.0], (21, 1))
    g = goal_from(pred, off)
    np.testing.assert_allclose(g.prediction.p_m, pred.p_m + [-5.0, 0.0])
    np.testing.assert_allclose(g.prediction.v_m_s, pred.v_m_s)  # a constant offset adds no velocity
    np.testing.assert_allclose(g.terminal_centre_m, pred.p_m[0] + [-5.0, 0.0])
    np.testing.assert_allclose(g.up_m, 3.0)


def test_goal_of_a_turning_car_adds_the_offsets_rotation_rate():
    cfg = CFG
    pred = _prediction(v=(1.0, 0.0), omega=0.5)
    tr = OffsetTransition.constant("car", [4.0, 0.0, 3.0], 0.0, cfg)
    g = goal_from(pred, offset_enu(pred, tr, _heading_at(0.0, 0.5, cfg), cfg))
    # Offset behind a car turning left at 0.5 rad/s moves at omega x r = 0.5 * 4 m/s to the right (-y) at k = 0,
    # with the centripetal acceleration omega^2 r = 1 m/s^2 toward the car, up to the horizon's end.
    for k in (0, 10, 20):
        o = g.offset_enu_m[k, :2]
        np.testing.assert_allclose(g.prediction.v_m_s[k] - pred.v_m_s[k], 0.5 * np.array([-o[1], o[0]]), atol=2e-3)
        np.testing.assert_allclose(g.prediction.a_m_s2[k] - pred.a_m_s2[k], -0.25 * o, atol=0.03)


def _planner(**offset) -> Planner:
    cfg = PlannerConfig(offset=dataclasses.replace(OffsetConfig(), **offset))
    return Planner(cfg)


def _hover_over(p):
    x = np.zeros(10)
    x[IX], x[IY], x[IZ] = p
    return x


def test_planner_with_zero_offset_plans_exactly_as_before():
    car = CarMeasurement(0.0, np.zeros(2), np.array([1.0, 0.0]))
    a, b = Planner(PlannerConfig()), _planner()
    for pl in (a, b):
        pl.update_car(car)
    ra = a.plan(0.0, _hover_over([0.0, 0.0, 2.0]))
    rb = b.plan(0.0, _hover_over([0.0, 0.0, 2.0]))
    np.testing.assert_array_equal(ra.states, rb.states)
    np.testing.assert_allclose(rb.offset_enu_m, np.tile([0.0, 0.0, 2.0], (21, 1)))


def test_planner_aims_reference_and_terminal_set_at_the_offset_point():
    pl = _planner(behind_m=5.0, up_m=3.0)
    pl.update_car(CarMeasurement(0.0, np.zeros(2), np.array([1.0, 0.0])))
    res = pl.plan(0.0, _hover_over([-5.0, 0.0, 3.0]))
    end_car = res.prediction.p_m[-1]
    assert res.reference[-1, IX] == pytest.approx(end_car[0] - 5.0, abs=1e-6)
    assert res.reference[-1, IY] == pytest.approx(end_car[1], abs=1e-6)
    assert res.reference[-1, IZ] == pytest.approx(3.0)
    assert res.status.value == "optimal"  # at the offset point: the terminal set holds it
    # Planned end is behind the car, not over it.
    assert res.states[-1, IX] < end_car[0] - 4.0


def test_planner_set_offset_moves_the_goal_at_the_transition_rate():
    pl = _planner()
    pl.update_car(CarMeasurement(0.0, np.zeros(2), np.array([1.0, 0.0])))
    pl.plan(0.0, _hover_over([0.0, 0.0, 2.0]))
    pl.set_offset(0.0, "car", [5.0, 0.0, 3.0])
    res = pl.plan(0.04, _hover_over([0.04, 0.0, 2.0]))
    # One stage of 0.04 s at 0.5 m/s^2 from rest: millimetres, not 5 m.
    assert np.linalg.norm(res.offset_enu_m[0] - [0.0, 0.0, 2.0]) < 0.01
    with pytest.raises(PlanningError):
        pl.set_offset(0.1, "car", [5.0, 0.0, 0.0])


@pytest.mark.parametrize("lever_m,jerk", [(4.0, 2.0), (5.0, 2.0), (10.0, 2.0), (5.0, 0.0), (5.0, 1.0)])
def test_the_terminal_margin_holds_every_heading_the_orbit_limits_allow_over_the_horizon(lever_m, jerk):
    cfg = dataclasses.replace(CFG, orbit_jerk_max_m_s3=jerk)
    spread = heading_spread_m(cfg, lever_m, 0.04, 20)
    w_max = orbit_limits(cfg, lever_m)[0]
    for w0 in (0.0, 0.5 * w_max, -w_max):
        ends = []
        for sign in (1.0, -1.0):  # the car turning hard one way, and the other
            h, w, alpha, target = 0.0, w0, 0.0, 0.0
            for _ in range(20):
                target += sign * 3.0 * 0.04
                h, w, alpha = track_heading(h, w, target, sign * 3.0, 0.04, cfg, lever_m, alpha)
            ends.append(h)
        chord = 2.0 * lever_m * abs(math.sin(0.5 * (ends[0] - ends[1])))
        assert chord <= spread + 1e-9
        if w0 == 0.0:
            assert chord >= 0.9 * spread  # and it is not a loose bound
    assert heading_spread_m(cfg, 0.0, 0.04, 20) == 0.0


def test_a_car_frame_goal_widens_its_terminal_set_and_a_local_or_overhead_one_does_not():
    pred = _prediction(v=(1.0, 0.0))
    for offset, margin in (({"behind_m": 5.0, "up_m": 3.0}, heading_spread_m(CFG, 5.0, 0.04, 20)),
                           ({"frame": "local", "north_m": -5.0, "up_m": 3.0}, 0.0), ({}, 0.0)):
        fo = FollowOffset(dataclasses.replace(CFG, **offset), 2.0)
        assert fo.goal(0.0, pred).terminal_margin_m == pytest.approx(margin)
    assert heading_spread_m(CFG, 5.0, 0.04, 20) > 0.3


def test_a_car_at_its_top_speed_5_m_behind_is_planned_onto_the_offset_point_not_held_back_by_b_f():
    """B_f's inscribed polygon (apothem 0.981 V-bar N dt) is shorter than a car at V-bar drives in N dt:
    overhead (the paper's set) the plan's end falls ~1.5 cm short; the offset point's set is wider."""
    short = {}
    for name, offset in (("overhead", {}), ("behind", {"behind_m": 5.0, "up_m": 3.0})):
        pc = PlannerConfig(offset=dataclasses.replace(OffsetConfig(), **offset))
        pl = Planner(dataclasses.replace(pc, bounds=dataclasses.replace(pc.bounds, v_max_m_s=1.0)))
        for k in range(30):
            pl.update_car(CarMeasurement(0.04 * k, np.array([0.04 * k, 0.0]), np.array([1.0, 0.0])))
        x = _hover_over([0.04 * 29 - offset.get("behind_m", 0.0), 0.0, offset.get("up_m", 2.0)])
        x[IVX] = 1.0
        res = pl.plan(0.04 * 29, x)
        short[name] = float(np.hypot(*(res.states[-1, [IX, IY]] - res.reference[-1, [IX, IY]])))
    assert short["overhead"] > 0.01
    assert short["behind"] < 1e-4


@pytest.mark.parametrize("lever_m", [5.0, 4.0])
def test_the_ardupilot_orbit_still_gets_behind_a_car_circling_at_half_a_radian_per_second(lever_m):
    ap = with_flavour_tuning(PlannerConfig(), "ardupilot").offset
    assert (ap.orbit_accel_max_m_s2, ap.orbit_jerk_max_m_s3) == (1.5, 1.0)
    slow = dataclasses.replace(ap, orbit_accel_max_m_s2=1.0)  # the old presets' recipe
    lags = {}
    for name, cfg in (("ardupilot", ap), ("recipe 1.0", slow)):
        h = CarHeading(cfg)
        for k in range(1001):  # 40 s of a car at 1 m/s turning left at 0.5 rad/s, 25 Hz
            t = 0.04 * k
            course = 0.5 * t
            h.update(t, [math.cos(course), math.sin(course)], turn_rate_rad_s=0.5, lever_m=lever_m)
        lags[name] = abs(math.remainder(course - h.heading_rad, 2.0 * math.pi))
    assert lags["ardupilot"] < 0.02
    if lever_m == 5.0:
        assert lags["recipe 1.0"] > 0.3  # sqrt(1.0 / 5) = 0.45 rad/s: it slips round the car
