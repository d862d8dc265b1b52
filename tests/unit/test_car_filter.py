"""Car filter (estimation.car_filter) on seeded synthetic tracks, simulated time only."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from estimation.car_filter import CarFilter
from estimation.car_models import ctrv_process_noise, ctrv_transition, wrap_angle
from estimation.config import CarFilterConfig, EstimationConfig
from estimation.types import CarObservation, EstimationError, Freshness
from companion.config import ConfigKeyError, check
from sitl_mock.scenarios import make_scenario

MOCAP_SIGMA_M = 0.005


def circle(t: np.ndarray, radius_m: float = 2.0, speed_m_s: float = 1.0):
    """The paper's circle scenario: position, velocity, course and yaw rate at ``t``."""
    w = speed_m_s / radius_m
    p = np.stack([radius_m * np.cos(w * t), radius_m * np.sin(w * t)], axis=-1)
    v = np.stack([-speed_m_s * np.sin(w * t), speed_m_s * np.cos(w * t)], axis=-1)
    course = np.array([wrap_angle(w * tk + math.pi / 2) for tk in t])
    return p, v, course, w


def feed(f: CarFilter, t: np.ndarray, p: np.ndarray, sigma_m: float, seed: int, v=None, v_sigma=0.0):
    """Noisy observations of ``p`` (and ``v``) into ``f``; the estimates at each stamp."""
    rng = np.random.default_rng(seed)
    out = []
    for k, tk in enumerate(t):
        vel = None if v is None else v[k] + rng.normal(0.0, v_sigma, 2)
        f.update(CarObservation(tk, p[k] + rng.normal(0.0, sigma_m, 2), vel, pos_sigma_m=sigma_m))
        out.append(f.estimate(tk))
    return out


def sharp_track(duration_s: float = 20.0, dt_s: float = 0.01, seed: int = 3):
    """An RC-car-like track: bursts of acceleration and sharp turns behind a 0.15 s steering lag."""
    rng = np.random.default_rng(seed)
    n = int(duration_s / dt_s)
    w_cmd, a_cmd = np.zeros(n), np.zeros(n)
    k = 0
    while k < n:
        length = int(rng.uniform(0.5, 1.5) / dt_s)
        w_cmd[k : k + length] = rng.choice([0.0, 0.0, rng.uniform(-2.0, 2.0)])
        a_cmd[k : k + length] = rng.uniform(-2.0, 2.0)
        k += length
    w, s, h, p = 0.0, 1.0, 0.0, np.zeros(2)
    ps = np.zeros((n, 2))
    for i in range(1, n):
        w += (w_cmd[i] - w) * dt_s / 0.15
        s = min(max(s + a_cmd[i] * dt_s, 0.3), 2.5)
        h += w * dt_s
        p = p + s * dt_s * np.array([math.cos(h), math.sin(h)])
        ps[i] = p
    return np.arange(n) * dt_s, ps


@pytest.mark.parametrize("with_velocity", [False, True])
def test_ctrv_on_the_circle_beats_mocap_noise_and_finds_the_yaw_rate(with_velocity):
    t = np.arange(0.0, 20.0, 0.1)
    p, v, course, w = circle(t)
    f = CarFilter(CarFilterConfig(model="ctrv"))
    est = feed(f, t, p, MOCAP_SIGMA_M, seed=0, v=v if with_velocity else None, v_sigma=0.02)
    after = t >= 3.0
    err = np.array([e.p_m for e in est]) - p
    rmse_per_axis = np.sqrt(np.mean(err[after] ** 2))
    yaw_err = np.abs([e.yaw_rate_rad_s - w for e in est])[after]
    heading_err = np.abs([wrap_angle(e.heading_rad - c) for e, c in zip(est, course)])[after]
    assert rmse_per_axis < 0.9 * MOCAP_SIGMA_M
    assert yaw_err.max() < 0.05
    assert heading_err.max() < 0.03  # course from the track: the car sent no heading
    assert f.counters.accepted == len(t) and f.counters.gated == 0


def test_ctrv_acceleration_is_omega_cross_v_on_the_circle():
    t = np.arange(0.0, 10.0, 0.1)
    p, v, _, w = circle(t)
    f = CarFilter(CarFilterConfig())
    est = feed(f, t, p, MOCAP_SIGMA_M, seed=1)[-1]
    a_true = -w * w * p[-1]  # centripetal: omega^2 * r towards the centre
    assert np.linalg.norm(est.a_m_s2 - a_true) < 0.05
    assert est.speed_m_s == pytest.approx(1.0, abs=0.02)


def test_gating_rejects_5_m_outliers_without_pulling_the_estimate():
    t = np.arange(0.0, 15.0, 0.1)
    p, _, _, _ = circle(t)
    rng = np.random.default_rng(2)
    f = CarFilter(CarFilterConfig())
    outlier_steps = set(range(35, len(t), 10))
    worst = 0.0
    for k, tk in enumerate(t):
        z = p[k] + rng.normal(0.0, MOCAP_SIGMA_M, 2)
        if k in outlier_steps:
            angle = rng.uniform(-math.pi, math.pi)
            z = p[k] + 5.0 * np.array([math.cos(angle), math.sin(angle)])
        accepted = f.update(CarObservation(tk, z, pos_sigma_m=MOCAP_SIGMA_M))
        assert accepted is (k not in outlier_steps)
        if tk >= 3.0:
            worst = max(worst, float(np.linalg.norm(f.estimate(tk).p_m - p[k])))
    assert f.counters.gated == len(outlier_steps)
    assert f.counters.reinitialised == 0
    assert worst < 0.02  # a 5 m pull would show as metres, not centimetres


def test_a_real_jump_is_accepted_after_consecutive_rejections():
    # Without noise-level switching, which could otherwise take a persisting jump as a manoeuvre.
    cfg = CarFilterConfig(model="cv", reinit_after_rejections=3, reinit_min_span_s=0.3, maneuver_q_factor=1.0)
    f = CarFilter(cfg)
    t = np.arange(0.0, 6.0, 0.1)
    p = np.stack([1.0 * t, np.zeros_like(t)], axis=-1)
    p[t >= 3.0] += [0.0, 4.0]  # the source jumps (e.g. a new origin): real, not an outlier
    results = [f.update(CarObservation(tk, pk, pos_sigma_m=0.01)) for tk, pk in zip(t, p)]
    jump = int(np.argmax(t >= 3.0))
    assert results[jump : jump + 3] == [False, False, False]
    assert results[jump + 3] is True
    assert f.counters.reinitialised == 1 and f.counters.jump_reinits == 1
    final = f.estimate(t[-1])
    assert np.linalg.norm(final.p_m - p[-1]) < 0.03
    assert np.linalg.norm(final.v_m_s - [1.0, 0.0]) < 0.1


def test_a_jump_is_not_taken_before_reinit_min_span_s_even_after_many_rejections():
    cfg = CarFilterConfig(model="cv", reinit_after_rejections=3, reinit_min_span_s=1.0, maneuver_q_factor=1.0)
    f = CarFilter(cfg)
    t = np.arange(0.0, 6.0, 0.04)
    p = np.stack([1.0 * t, np.zeros_like(t)], axis=-1)
    p[t >= 3.0] += [0.0, 50.0]
    results = [f.update(CarObservation(tk, pk, pos_sigma_m=0.01)) for tk, pk in zip(t, p)]
    first = int(np.argmax(t >= 3.0))
    taken = first + results[first:].index(True)
    assert t[taken] - t[first] == pytest.approx(1.0, abs=0.041)
    assert f.counters.jump_reinits == 1


@pytest.mark.parametrize("model", ["cv", "ctrv"])
def test_a_scattered_spoof_flood_never_takes_the_track(model):
    # 300 spoofed fixes, each 20-60 m from the car in a random direction: they do not agree with
    # each other, so no run ever grows long enough to re-initialise.
    f = CarFilter(CarFilterConfig(model=model))
    rng = np.random.default_rng(4)
    t = np.arange(0.0, 2.0, 0.04)
    for tk in t:
        assert f.update(CarObservation(tk, [1.0 * tk, 0.0], pos_sigma_m=0.05))
    t_flood = t[-1] + 0.001 * np.arange(1, 301)
    for tk in t_flood:
        angle, r = rng.uniform(-math.pi, math.pi), rng.uniform(20.0, 60.0)
        f.update(CarObservation(tk, [tk + r * math.cos(angle), r * math.sin(angle)], pos_sigma_m=0.05))
    assert f.counters.reinitialised == 0 and f.counters.gated == 300
    assert np.linalg.norm(f.estimate(t_flood[-1]).p_m - [t_flood[-1], 0.0]) < 0.1


@pytest.mark.parametrize("model", ["cv", "ctrv"])
def test_a_consistent_spoof_interleaved_with_the_real_car_never_takes_the_track(model):
    # The spoofer sends a steady fake car 30 m away, 4 fixes per real one, for 10 s: every real
    # fix is accepted and breaks the run of rejections.
    f = CarFilter(CarFilterConfig(model=model))
    t = np.arange(0.0, 12.0, 0.04)
    for tk in t:
        real = np.array([1.0 * tk, 0.0])
        if tk >= 2.0:
            for j in range(1, 5):
                ts = tk - 0.04 + 0.008 * j
                f.update(CarObservation(ts, [1.0 * ts, 30.0], pos_sigma_m=0.05))
        assert f.update(CarObservation(tk, real, pos_sigma_m=0.05))
    assert f.counters.reinitialised == 0 and f.counters.gated == 4 * int(np.sum(t >= 2.0))


def test_a_2_s_gap_makes_the_track_stale_then_lost_at_the_configured_times():
    cfg = CarFilterConfig(stale_after_s=0.5, lost_after_s=1.5)
    f = CarFilter(cfg)
    t = np.arange(0.0, 5.0, 0.1)
    p, _, _, _ = circle(t)
    feed(f, t, p, MOCAP_SIGMA_M, seed=3)
    t_last = t[-1]
    assert f.estimate(t_last + 0.49).freshness is Freshness.FRESH
    assert f.estimate(t_last + 0.51).freshness is Freshness.STALE
    assert f.estimate(t_last + 1.49).freshness is Freshness.STALE
    assert f.estimate(t_last + 1.51).freshness is Freshness.LOST
    # Coasting follows the turn: 0.5 s into the gap the prediction is still on the circle.
    p_gap, _, _, _ = circle(np.array([t_last + 0.5]))
    assert np.linalg.norm(f.estimate(t_last + 0.5).p_m - p_gap[0]) < 0.02
    # After the 2 s gap the next measurement re-initialises the lost track.
    t_back = t_last + 2.0
    p_back, _, _, _ = circle(np.array([t_back]))
    assert f.update(CarObservation(t_back, p_back[0], pos_sigma_m=MOCAP_SIGMA_M))
    assert f.counters.reinitialised == 1
    back = f.estimate(t_back)
    assert back.freshness is Freshness.FRESH and back.age_s == 0.0
    assert np.allclose(back.p_m, p_back[0])


def test_out_of_order_and_duplicate_stamps_are_dropped_and_counted():
    f = CarFilter(CarFilterConfig())
    t = np.arange(0.0, 2.0, 0.1)
    p, _, _, _ = circle(t)
    feed(f, t, p, MOCAP_SIGMA_M, seed=4)
    before = f.estimate(2.5)
    assert not f.update(CarObservation(t[-1], p[-1] + 0.01))  # duplicate stamp
    assert not f.update(CarObservation(t[-5], p[-5]))  # older than the last accepted
    assert not f.update(CarObservation(t[-2], p[-2]))
    after = f.estimate(2.5)
    counts = f.counters
    assert (counts.duplicates, counts.out_of_order, counts.accepted) == (1, 2, len(t))
    assert np.array_equal(before.p_m, after.p_m) and np.array_equal(before.cov, after.cov)


@pytest.mark.parametrize(
    "bad",
    [
        dict(t_s=math.nan, p_m=[1.0, 0.0]),
        dict(t_s=3.0, p_m=[math.nan, 0.0]),
        dict(t_s=3.0, p_m=[1.0, math.inf]),
        dict(t_s=3.0, p_m=[1.0, 0.0], v_m_s=[math.nan, 0.0]),
        dict(t_s=3.0, p_m=[1.0, 0.0], heading_rad=math.inf),
        dict(t_s=3.0, p_m=[1.0, 0.0], yaw_rate_rad_s=-math.inf),
        dict(t_s=3.0, p_m=[1.0, 0.0], pos_sigma_m=-0.1),
        dict(t_s=3.0, p_m=[1.0, 0.0], pos_sigma_m=math.inf),
    ],
)
def test_non_finite_input_is_dropped_counted_and_changes_nothing(bad):
    f = CarFilter(CarFilterConfig())
    t = np.arange(0.0, 2.0, 0.1)
    p, _, _, _ = circle(t)
    feed(f, t, p, MOCAP_SIGMA_M, seed=5)
    before = f.estimate(2.5)
    assert f.update(CarObservation(**bad)) is False
    after = f.estimate(2.5)
    assert f.counters.invalid == 1 and f.last_measurement_t_s == t[-1]
    assert np.array_equal(before.p_m, after.p_m) and np.array_equal(before.cov, after.cov)


def test_cv_tracks_a_straight_line():
    t = np.arange(0.0, 10.0, 0.1)
    v_true = np.array([1.5, -0.8])
    p = np.array([3.0, 1.0]) + t[:, None] * v_true
    f = CarFilter(CarFilterConfig(model="cv"))
    est = feed(f, t, p, 0.01, seed=6)
    after = t >= 3.0
    err = np.array([e.p_m for e in est]) - p
    assert np.sqrt(np.mean(err[after] ** 2)) < 0.01
    v_err = np.array([e.v_m_s for e in est])[after] - v_true
    # Finite differences of the positions would scatter by 0.2 m/s (2-D) and the mean would lag.
    assert np.sqrt(np.mean(np.sum(v_err**2, axis=1))) < 0.12
    assert np.linalg.norm(v_err.mean(axis=0)) < 0.03
    last = est[-1]
    assert last.heading_rad == pytest.approx(math.atan2(v_true[1], v_true[0]), abs=0.02)
    assert last.yaw_rate_rad_s == 0.0 and np.array_equal(last.a_m_s2, [0.0, 0.0])
    assert last.cov.shape == (4, 4) and last.model == "cv"
    # Prediction to "now + latency" moves along the line.
    ahead = f.estimate(t[-1] + 0.2)
    assert np.linalg.norm(ahead.p_m - (p[-1] + 0.2 * v_true)) < 0.02


def test_irregular_stamps_still_converge():
    rng = np.random.default_rng(7)
    t = np.cumsum(rng.uniform(0.04, 0.16, 200))
    p, _, _, w = circle(t)
    f = CarFilter(CarFilterConfig())
    est = feed(f, t, p, MOCAP_SIGMA_M, seed=8)
    after = t >= t[0] + 3.0
    err = np.array([e.p_m for e in est]) - p
    assert np.sqrt(np.mean(err[after] ** 2)) < MOCAP_SIGMA_M
    assert np.abs([e.yaw_rate_rad_s - w for e in est])[after].max() < 0.05


@pytest.mark.parametrize("model", ["ctrv", "cv"])
def test_gps_like_noise_on_a_10_m_s_track_is_smoothed(model):
    t = np.arange(0.0, 30.0, 0.2)  # 5 Hz
    p = np.stack([10.0 * t, np.zeros_like(t)], axis=-1)
    f = CarFilter(CarFilterConfig(model=model, pos_sigma_m=0.5))
    rng = np.random.default_rng(9)
    est = []
    for tk, pk in zip(t, p):
        f.update(CarObservation(tk, pk + rng.normal(0.0, 0.5, 2)))  # sigma from the config
        est.append(f.estimate(tk))
    after = t >= 10.0  # the speed takes a few seconds to settle from a two-point start
    err = np.array([e.p_m for e in est]) - p
    assert np.sqrt(np.mean(err[after] ** 2)) < 0.3  # per axis, against 0.5 m of noise
    speed_err = np.abs([e.speed_m_s - 10.0 for e in est])[after]
    assert np.sqrt(np.mean(speed_err**2)) < 0.3
    assert f.counters.gated <= 1  # 0.1 % false alarms expected at the 0.999 gate


def test_sharp_turns_are_followed_because_the_noise_level_switches():
    t, p = sharp_track()
    every = slice(0, len(t), 10)  # 10 Hz of a 100 Hz truth
    ts, ps = t[every], p[every]
    quiet_only = CarFilter(CarFilterConfig(maneuver_q_factor=1.0))
    switching = CarFilter(CarFilterConfig())
    est = feed(switching, ts, ps, MOCAP_SIGMA_M, seed=10)
    feed(quiet_only, ts, ps, MOCAP_SIGMA_M, seed=10)
    err = np.array([e.p_m for e in est]) - ps
    assert switching.counters.gated == 0 and switching.counters.reinitialised == 0
    assert np.sqrt(np.mean(err[20:] ** 2)) < 1.5 * MOCAP_SIGMA_M
    assert quiet_only.counters.gated > 5  # the quiet level alone cannot follow these turns


def test_estimate_predicts_without_changing_the_filter():
    t = np.arange(0.0, 4.0, 0.1)
    p, _, _, _ = circle(t)
    probed, twin = CarFilter(CarFilterConfig()), CarFilter(CarFilterConfig())
    rng_a, rng_b = np.random.default_rng(11), np.random.default_rng(11)
    for tk, pk in zip(t, p):
        probed.update(CarObservation(tk, pk + rng_a.normal(0.0, MOCAP_SIGMA_M, 2)))
        probed.estimate(tk + 5.0)
        probed.estimate(tk - 0.05)
        twin.update(CarObservation(tk, pk + rng_b.normal(0.0, MOCAP_SIGMA_M, 2)))
    a, b = probed.estimate(t[-1] + 0.1), twin.estimate(t[-1] + 0.1)
    assert np.array_equal(a.p_m, b.p_m) and np.array_equal(a.cov, b.cov)
    with pytest.raises(ValueError):
        a.p_m[0] = 0.0  # estimates are read-only snapshots


def test_a_sent_body_heading_is_reported_and_turned_by_the_yaw_rate():
    t = np.arange(0.0, 6.0, 0.1)
    p, _, course, w = circle(t)
    slip = 0.2  # body points 0.2 rad off the direction of motion
    f = CarFilter(CarFilterConfig(fuse_heading_as_course=False))  # a slipping car: heading != course
    rng = np.random.default_rng(12)
    for k, tk in enumerate(t):
        f.update(CarObservation(tk, p[k] + rng.normal(0.0, MOCAP_SIGMA_M, 2), heading_rad=course[k] + slip))
    est = f.estimate(t[-1] + 0.2)
    assert est.heading_rad == pytest.approx(wrap_angle(course[-1] + slip + 0.2 * w), abs=0.02)
    # The slip stays visible to the planner: velocity direction is the course, not the heading.
    assert wrap_angle(math.atan2(est.v_m_s[1], est.v_m_s[0]) - est.heading_rad) == pytest.approx(-slip, abs=0.03)


def test_a_sent_yaw_rate_and_a_fused_heading_sharpen_the_ctrv_state_across_the_pi_seam():
    t = np.arange(0.0, 15.0, 0.1)  # the course sweeps through +-pi at about 9.4 s
    p, _, course, w = circle(t)
    cfg = CarFilterConfig(pos_sigma_m=0.2, fuse_heading_as_course=True, heading_sigma_rad=0.01)
    fused, plain = CarFilter(cfg), CarFilter(CarFilterConfig(pos_sigma_m=0.2))
    rng = np.random.default_rng(15)
    worst_fused = worst_plain = 0.0
    for k, tk in enumerate(t):
        z = p[k] + rng.normal(0.0, 0.2, 2)
        heading = wrap_angle(course[k] + rng.normal(0.0, 0.01))
        yaw_rate = w + rng.normal(0.0, 0.05)
        fused.update(CarObservation(tk, z, heading_rad=heading, yaw_rate_rad_s=yaw_rate))
        plain.update(CarObservation(tk, z))
        if tk >= 2.0:
            worst_fused = max(worst_fused, abs(wrap_angle(fused.estimate(tk).heading_rad - course[k])))
            worst_plain = max(worst_plain, abs(wrap_angle(plain.estimate(tk).heading_rad - course[k])))
    assert worst_fused < 0.03 < worst_plain
    assert abs(fused.estimate(t[-1]).yaw_rate_rad_s - w) < 0.03
    assert fused.counters.gated <= 1 and fused.counters.reinitialised == 0


def test_a_heading_that_stops_arriving_gives_way_to_the_course():
    t = np.arange(0.0, 6.0, 0.1)
    p, _, course, _ = circle(t)
    f = CarFilter(CarFilterConfig(stale_after_s=0.5, fuse_heading_as_course=False))
    rng = np.random.default_rng(13)
    for k, tk in enumerate(t):
        heading = course[k] + 0.3 if tk < 3.0 else math.nan  # the source drops its heading at 3 s
        f.update(CarObservation(tk, p[k] + rng.normal(0.0, MOCAP_SIGMA_M, 2), heading_rad=heading))
    assert f.estimate(t[-1]).heading_rad == pytest.approx(course[-1], abs=0.03)


def test_a_reversing_car_keeps_a_non_negative_speed_and_turns_its_course_around():
    t = np.arange(0.0, 10.0, 0.1)
    x = t - t * t / 8.0  # 1 m/s forwards, stops at 4 s, then backs up
    f = CarFilter(CarFilterConfig())
    rng = np.random.default_rng(14)
    for tk, xk in zip(t, x):
        f.update(CarObservation(tk, [xk, 0.0] + rng.normal(0.0, MOCAP_SIGMA_M, 2), pos_sigma_m=MOCAP_SIGMA_M))
    est = f.estimate(t[-1])
    v_true = 1.0 - t[-1] / 4.0
    assert est.speed_m_s >= 0.0 and abs(abs(est.heading_rad) - math.pi) < 0.05
    assert np.linalg.norm(est.v_m_s - [v_true, 0.0]) < 0.1
    assert f.counters.gated == 0


@pytest.mark.parametrize("w", [0.0, 1e-9, 1e-4, 0.7, -2.0])
def test_ctrv_jacobian_matches_finite_differences_through_zero_yaw_rate(w):
    x = np.array([1.0, -2.0, 0.4, 1.3, w])
    dt = 0.1
    _, F = ctrv_transition(x, dt)
    eps = 1e-6
    for j in range(5):
        dx = np.zeros(5)
        dx[j] = eps
        hi, _ = ctrv_transition(x + dx, dt)
        lo, _ = ctrv_transition(x - dx, dt)
        diff = hi - lo
        diff[2] = wrap_angle(diff[2])
        assert np.allclose(diff / (2 * eps), F[:, j], atol=1e-7), j


def test_ctrv_step_is_exact_on_a_constant_turn_and_continuous_at_zero_yaw_rate():
    p, _, course, w = circle(np.array([0.0, 0.7]))
    x0 = np.array([p[0, 0], p[0, 1], course[0], 1.0, w])
    x1, _ = ctrv_transition(x0, 0.7)
    assert np.allclose(x1[:2], p[1], atol=1e-12) and x1[2] == pytest.approx(course[1], abs=1e-12)
    straight, _ = ctrv_transition(np.array([0.0, 0.0, 0.3, 2.0, 0.0]), 1.0)
    nearly, _ = ctrv_transition(np.array([0.0, 0.0, 0.3, 2.0, 1e-7]), 1.0)
    assert np.allclose(straight[:2], [2.0 * math.cos(0.3), 2.0 * math.sin(0.3)], atol=1e-15)
    assert np.allclose(straight[:2], nearly[:2], atol=1e-6)


def test_ctrv_process_noise_is_the_integral_of_the_linearised_noise_on_a_straight_track():
    from scipy.linalg import expm

    h, s, dt, qa, qw = 0.6, 1.5, 0.2, 0.3, 0.05
    x = np.array([0.0, 0.0, h, s, 0.0])
    A = np.zeros((5, 5))  # continuous Jacobian at zero yaw rate
    A[0, 2], A[1, 2] = -s * math.sin(h), s * math.cos(h)
    A[0, 3], A[1, 3] = math.cos(h), math.sin(h)
    A[2, 4] = 1.0
    G = np.zeros((5, 2))
    G[3, 0] = G[4, 1] = 1.0  # white speed and yaw-rate derivatives
    n = 2000  # midpoint rule over [0, dt]
    # expm(A tau_k) at the midpoints tau_k = (k + 1/2) dt/n by the semigroup property, one step
    # expm(A dt/n) at a time (2000 calls of expm took 13 s on a loaded machine; this, milliseconds).
    step = expm(A * dt / n)
    phi = np.empty((n, 5, 5))
    phi[0] = expm(A * 0.5 * dt / n)
    for k in range(1, n):
        phi[k] = phi[k - 1] @ step
    Phi_G = phi @ G  # (n, 5, 2)
    Q = np.einsum("kia,a,kja->ij", Phi_G, np.array([qa, qw]), Phi_G) * dt / n
    got = ctrv_process_noise(x, dt, qa, 0.0, qw)
    assert np.allclose(got, Q, rtol=1e-5, atol=1e-12)
    assert np.all(np.linalg.eigvalsh(ctrv_process_noise(np.array([0, 0, 1.0, 4.0, 0.8]), 0.1, qa, 0.02, qw, 2.0)) > 0)


def test_estimate_before_any_measurement_is_an_error_and_bad_types_are_refused():
    f = CarFilter(CarFilterConfig())
    assert not f.ready
    with pytest.raises(EstimationError, match="no car measurement"):
        f.estimate(0.0)
    with pytest.raises(EstimationError):
        f.update((0.0, [1.0, 2.0]))
    with pytest.raises(EstimationError, match="p_m"):
        CarObservation(0.0, [1.0, 2.0, 3.0])
    with pytest.raises(EstimationError, match="v_m_s"):
        CarObservation(0.0, [1.0, 2.0], v_m_s=[1.0])
    assert f.counters.invalid == 0 and not f.ready


@pytest.mark.parametrize(
    "field, value",
    [
        ("model", "kinematic"),
        ("accel_psd_m2_s3", 0.0),
        ("pos_sigma_m", -1.0),
        ("gate_probability", 0.0),
        ("gate_probability", 1.5),
        ("reinit_after_rejections", 0),
        ("stale_after_s", math.nan),
        ("lost_after_s", 0.4),  # not above stale_after_s
        ("maneuver_q_factor", 0.5),
        ("nis_memory", 1.0),
        ("trend_lead_s", -0.1),
        ("trend_lead_s", 2.0),
    ],
)
def test_car_config_rejects_bad_values_naming_the_field(field, value):
    with pytest.raises(ConfigKeyError, match=f"^car.{field}: "):
        check(CarFilterConfig(**{field: value}), "car")


def test_query_time_adds_the_link_latency_only_when_compensating():
    cfg = EstimationConfig(latency_s=0.02)
    assert cfg.query_time_s(10.0, 0.05) == pytest.approx(10.07)
    assert cfg.query_time_s(10.0, math.nan) == pytest.approx(10.02)
    assert EstimationConfig(compensate_latency=False, latency_s=0.02).query_time_s(10.0, 0.05) == 10.0
    with pytest.raises(ConfigKeyError, match="latency_s"):
        check(EstimationConfig(latency_s=-0.01))


def test_a_sharp_turn_is_followed_not_gated_when_only_velocity_and_heading_jump():
    # An RC car: straight, a 2.5 rad/s turn for 1 s, then straight with a burst from 1 to 2 m/s
    # (yaw rate changing at 8 rad/s^2, speed at 3 m/s^2). The position stays continuous while
    # velocity and heading swing far outside the quiet model's prediction; gating the whole
    # vector used to reject 10 of these real fixes.
    cfg = CarFilterConfig(pos_sigma_m=0.005, vel_sigma_m_s=0.02, heading_sigma_rad=0.01)
    f = CarFilter(cfg)
    rng = np.random.default_rng(0)
    p, psi, w, v, dt = np.zeros(2), 0.0, 0.0, 1.0, 0.01
    for k in range(600):
        t = k * dt
        w += np.clip((2.5 if 1.0 <= t < 2.0 else 0.0) - w, -8.0 * dt, 8.0 * dt)
        v += np.clip((2.0 if t >= 2.0 else 1.0) - v, -5.0 * dt, 3.0 * dt)
        psi += w * dt
        p = p + v * dt * np.array([np.cos(psi), np.sin(psi)])
        if k % 10 == 0:
            vel = v * np.array([np.cos(psi), np.sin(psi)]) + rng.normal(0.0, 0.02, 2)
            f.update(CarObservation(t, p + rng.normal(0.0, 0.005, 2), vel, heading_rad=psi + rng.normal(0.0, 0.01)))
    assert f.counters.gated == 0
    assert np.hypot(*(f.estimate(t).p_m - p)) < 0.02


def test_a_position_jump_is_still_gated_during_a_turn():
    cfg = CarFilterConfig(pos_sigma_m=0.005, vel_sigma_m_s=0.02, heading_sigma_rad=0.01)
    f = CarFilter(cfg)
    for k in range(40):
        t = 0.1 * (k + 1)
        f.update(CarObservation(t, np.array([t, 0.0]), np.array([1.0, 0.0]), heading_rad=0.0))
    assert not f.update(CarObservation(4.1, np.array([4.1, 5.0]), np.array([1.0, 0.0]), heading_rad=0.0))
    assert f.counters.gated == 1


def test_reinitialisation_lines_are_rate_limited_with_a_count(caplog):
    """Issue 9: a burst of re-initialisations is one line per REINIT_LOG_INTERVAL_S, with a count."""
    from estimation.car_filter import REINIT_LOG_INTERVAL_S

    cfg = CarFilterConfig(model="cv", reinit_after_rejections=3, reinit_min_span_s=0.3, maneuver_q_factor=1.0)
    f = CarFilter(cfg)
    t = np.arange(0.0, 12.0, 0.1)
    p = np.stack([1.0 * t, np.zeros_like(t)], axis=-1)
    p[:, 1] += 5.0 * (np.floor(t) % 2)  # the source jumps 5 m every second: a re-init each second
    with caplog.at_level("INFO", logger="estimation"):
        for tk, pk in zip(t, p):
            f.update(CarObservation(tk, pk, pos_sigma_m=0.01))
    lines = [r.getMessage() for r in caplog.records if "re-initialised" in r.getMessage()]
    n = f.counters.reinitialised
    assert n >= 10
    assert len(lines) <= math.ceil(t[-1] / REINIT_LOG_INTERVAL_S) + 1 < n
    assert "not logged" in lines[-1]
    counted = len(lines) + sum(int(line.split("; ")[1].split()[0]) for line in lines[1:] if "not logged" in line)
    assert counted <= n and counted >= n - math.ceil(REINIT_LOG_INTERVAL_S)  # the tail after the last line waits


def test_an_estimate_is_reused_at_the_same_time_and_recomputed_after_an_update():
    f = CarFilter(CarFilterConfig())
    f.update(CarObservation(0.0, np.array([0.0, 0.0]), np.array([1.0, 0.0])))
    first = f.estimate(0.1)
    assert f.estimate(0.1) is first  # memoised: same time, same state
    f.update(CarObservation(0.05, np.array([0.05, 0.0]), np.array([1.0, 0.0])))
    second = f.estimate(0.1)
    assert second is not first and second.t_s == 0.1
    assert CarFilter(CarFilterConfig()).ready is False


@pytest.mark.parametrize("model", ["cv", "ctrv"])
def test_the_written_out_update_gives_filterpys_numbers_bit_for_bit(model):
    # The update is written out so filterpy.kalman (and scipy.stats with it) is not imported (issue 13);
    # it must stay filterpy's KalmanFilter.update (CV) and ExtendedKalmanFilter.update (CTRV).
    from filterpy.kalman import ExtendedKalmanFilter, KalmanFilter

    from estimation.car_models import CtrvRows, cv_h

    t = np.arange(0.0, 3.0, 0.05)
    p, v, course, w = circle(t)
    f = CarFilter(CarFilterConfig(model=model))
    rng = np.random.default_rng(11)
    n = 5 if model == "ctrv" else 4
    compared = 0
    for k, tk in enumerate(t):
        obs = CarObservation(tk, p[k] + rng.normal(0.0, 0.05, 2), v[k] + rng.normal(0.0, 0.05, 2), pos_sigma_m=0.05,
                             heading_rad=course[k], yaw_rate_rad_s=w)
        if k > 0:
            z, r_diag, rows = f._measurement(obs, 0.05)
            R = np.diag(r_diag)
            x0, P0 = f._state()
            kf = ExtendedKalmanFilter(dim_x=n, dim_z=len(z)) if model == "ctrv" else KalmanFilter(dim_x=n, dim_z=len(z))
            kf.x, kf.P = f._predict(x0, P0, tk - t[k - 1], 1.0)
            if model == "ctrv":
                layout = CtrvRows(rows)
                kf.update(z, layout.jacobian, layout.predict, R=R, residual=layout.residual)
            else:
                kf.update(z, R=R, H=cv_h(rows))
            x, P, d2 = f._try_update(tk - t[k - 1], z, R, rows, 1.0)
            assert np.array_equal(x, kf.x) and np.array_equal(P, kf.P)
            assert d2 == float(kf.y @ kf.SI @ kf.y)
            compared += 1
        f.update(obs)
    assert compared == len(t) - 1


def test_the_car_filter_does_not_import_filterpy():
    # filterpy.kalman imports filterpy.stats and so scipy.stats: ~40 MB in every chase process (issue 13).
    import subprocess
    import sys
    from pathlib import Path

    code = ("import sys, estimation.car_filter, estimation.vehicle_filter; "
            "print(sorted(m for m in sys.modules if m.startswith(('filterpy', 'scipy.stats'))))")
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60, check=True,
                         cwd=Path(__file__).resolve().parents[2])
    assert res.stdout.strip() == "[]"



def _rc_car_between_fixes(seed: int, lead_s: float, stamp_lag_s: float = 0.04) -> np.ndarray:
    """The RC driver's car (sitl_mock's rc-driver scenario) at 10 Hz, mocap noise, each fix stamped
    ``stamp_lag_s`` late (CarClockMapper's smallest-transit stamps on its 50 +- 10 ms link); the
    (yaw rate, speed, position) errors of the estimate 20, 50 and 80 ms after each fix, from 5 s."""
    car = make_scenario("rc-driver", seed=seed).car
    rng = np.random.default_rng(seed)
    f = CarFilter(CarFilterConfig(pos_sigma_m=MOCAP_SIGMA_M, vel_sigma_m_s=0.02, heading_sigma_rad=0.01,
                                  trend_lead_s=lead_s))
    out = []
    for i in range(300):
        t = 0.1 * i
        s = car.state(t)
        f.update(CarObservation(t + stamp_lag_s, np.asarray(s.p_enu_m) + rng.normal(0.0, MOCAP_SIGMA_M, 2),
                                np.asarray(s.v_enu_m_s) + rng.normal(0.0, 0.02, 2),
                                heading_rad=s.heading_rad + rng.normal(0.0, 0.01), pos_sigma_m=MOCAP_SIGMA_M))
        for q in (0.02, 0.05, 0.08) if t >= 5.0 else ():
            e, truth = f.estimate(t + stamp_lag_s + q), car.state(t + stamp_lag_s + q)
            out.append((e.yaw_rate_rad_s - truth.yaw_rate_rad_s, e.speed_m_s - math.hypot(*truth.v_enu_m_s),
                        float(np.linalg.norm(e.p_m - truth.p_enu_m))))
    return np.array(out)


def test_between_fixes_the_rc_car_is_followed_along_its_speed_and_turn_trend():
    # CTRV holds the speed and the yaw rate between fixes; through the RC car's turn-ins, stops and
    # bursts they keep changing (issue 11: the filter's lag through the manoeuvres was ~30 % of the
    # chase's error). Measured: yaw rate 0.93-0.97x, speed 0.94-0.97x per seed; position the same.
    held, trend = (np.concatenate([_rc_car_between_fixes(seed, lead) for seed in (0, 1, 2)]) for lead in (0.0, 0.15))
    ratio = np.sqrt(np.mean(trend**2, axis=0)) / np.sqrt(np.mean(held**2, axis=0))
    assert ratio[0] < 0.97 and ratio[1] < 0.97 and ratio[2] < 1.01


def test_a_braking_car_followed_along_its_trend_stops_and_does_not_reverse():
    f = CarFilter(CarFilterConfig(trend_lead_s=0.15))
    f.update(CarObservation(0.0, np.zeros(2), np.array([0.3, 0.0]), heading_rad=0.0))
    f._q_scale, f._trend = 1000.0, np.array([-5.0, 1.0])  # braking at 5 m/s^2, turning in at 1 rad/s^2
    e = f.estimate(0.1)
    assert e.speed_m_s == 0.0 and e.yaw_rate_rad_s == pytest.approx(0.1)
    assert f.estimate(0.04).speed_m_s == pytest.approx(0.3 - 5.0 * 0.04)
    assert f.estimate(0.3).yaw_rate_rad_s == pytest.approx(0.15)  # followed for trend_lead_s at most
    f._q_scale = 1.0
    assert f.estimate(0.1).speed_m_s == pytest.approx(0.3)  # the quiet level holds them


def test_on_a_steady_circle_the_trend_is_not_followed():
    # At the quiet level the change of the posterior over one update is the sensor's noise
    # differentiated: following it made the circle chase 3 mm worse (p95 0.016 -> 0.019 m).
    t = np.arange(0.0, 20.0, 0.1)
    p, v, course, w = circle(t)
    a, b = CarFilter(CarFilterConfig(trend_lead_s=0.15)), CarFilter(CarFilterConfig(trend_lead_s=0.0))
    feed(a, t, p, MOCAP_SIGMA_M, seed=4, v=v, v_sigma=0.02)
    feed(b, t, p, MOCAP_SIGMA_M, seed=4, v=v, v_sigma=0.02)
    assert a._q_scale == 1.0
    ea, eb = a.estimate(t[-1] + 0.08), b.estimate(t[-1] + 0.08)
    assert np.array_equal(ea.p_m, eb.p_m) and ea.yaw_rate_rad_s == eb.yaw_rate_rad_s


def test_the_trend_lead_is_the_default_but_not_on_ardupilot_unless_the_operator_set_it():
    from estimation.config import car_flavour_tuning_changes

    assert CarFilterConfig().trend_lead_s == 0.05
    assert car_flavour_tuning_changes(CarFilterConfig(), "ardupilot") == {"trend_lead_s": 0.0}
    assert car_flavour_tuning_changes(CarFilterConfig(), "px4") == {} == car_flavour_tuning_changes(CarFilterConfig(), None)
    mine = dataclasses.replace(CarFilterConfig(), trend_lead_s=0.15)
    assert car_flavour_tuning_changes(mine, "ardupilot") == {}  # the operator's own value flies


def test_retune_changes_the_trend_lead_of_a_running_filter_keeps_its_track_and_refuses_other_keys():
    f = CarFilter(CarFilterConfig())
    for k in range(5):
        f.update(CarObservation(0.1 * k, np.array([1.0 * 0.1 * k, 0.0]), np.array([1.0, 0.0])))
    before = f.estimate(0.45)
    f.retune(dataclasses.replace(CarFilterConfig(), trend_lead_s=0.0))
    assert f.config.trend_lead_s == 0.0 and f.ready
    assert np.allclose(f.estimate(0.45).p_m, before.p_m)  # a quiet track: the trend was not followed anyway
    with pytest.raises(ValueError, match="pos_sigma_m"):
        f.retune(dataclasses.replace(CarFilterConfig(), pos_sigma_m=1.0))
