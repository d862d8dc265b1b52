"""Vehicle filter (estimation.vehicle_filter): X0 in the paper's order, smoothed and predicted."""

from __future__ import annotations

import math

import numpy as np
import pytest

from estimation.config import VehicleFilterConfig
from estimation.types import (
    IDPHI,
    IDTH,
    IPHI,
    ITH,
    IVX,
    IVY,
    IVZ,
    IX,
    IY,
    IZ,
    EstimationError,
    Freshness,
    VehicleObservation,
)
from estimation.vehicle_filter import VehicleFilter, vehicle_process_noise, vehicle_transition
from companion.config import ConfigKeyError, check

G = 9.81
SIGMAS = np.array([0.02, 0.05, 0.01, 0.05, 0.02, 0.05, 0.01, 0.05, 0.02, 0.05])  # the defaults


def manoeuvre(t: np.ndarray) -> np.ndarray:
    """A smooth figure-eight with altitude changes; tilts consistent with ddx = g*theta, ddy = -g*phi."""
    ax_, wx, ay_, wy = 3.0, 1.0, 2.0, 1.5
    x = np.stack(
        [
            ax_ * np.sin(wx * t),
            ax_ * wx * np.cos(wx * t),
            -ax_ * wx**2 * np.sin(wx * t) / G,
            -ax_ * wx**3 * np.cos(wx * t) / G,
            ay_ * np.cos(wy * t),
            -ay_ * wy * np.sin(wy * t),
            ay_ * wy**2 * np.cos(wy * t) / G,  # phi = -ddy / g
            -ay_ * wy**3 * np.sin(wy * t) / G,
            2.0 + 0.3 * np.sin(0.5 * t),
            0.15 * np.cos(0.5 * t),
        ],
        axis=-1,
    )
    return x


def observation(t_s: float, s: np.ndarray) -> VehicleObservation:
    return VehicleObservation(
        t_s, [s[IX], s[IY], s[IZ]], [s[IVX], s[IVY], s[IVZ]], s[ITH], s[IDTH], s[IPHI], s[IDPHI]
    )


def test_noiseless_input_passes_through():
    t = np.arange(0.0, 10.0, 0.02)  # 50 Hz
    truth = manoeuvre(t)
    f = VehicleFilter(VehicleFilterConfig())
    worst = np.zeros(10)
    for tk, s in zip(t, truth):
        assert f.update(observation(tk, s))
        worst = np.maximum(worst, np.abs(f.estimate(tk).x - s))
    # x0 equals the truth to well below anything the MPC could notice (the data are exact).
    assert worst.max() < 1e-4, worst


@pytest.mark.parametrize("tilt_rate", [0.0, 0.05])
def test_latency_compensation_is_exact_on_a_constant_acceleration_track(tilt_rate):
    theta0, phi0 = 0.1, -0.05
    p0, v0 = np.array([1.0, -2.0, 3.0]), np.array([0.5, 1.0, -0.2])

    def truth(t: float) -> np.ndarray:
        theta, phi = theta0 + tilt_rate * t, phi0 - tilt_rate * t
        ax = G * (theta0 * t + tilt_rate * t * t / 2.0)  # integral of g*theta
        ay = -G * (phi0 * t - tilt_rate * t * t / 2.0)  # integral of -g*phi
        x = p0[0] + v0[0] * t + G * (theta0 * t**2 / 2.0 + tilt_rate * t**3 / 6.0)
        y = p0[1] + v0[1] * t - G * (phi0 * t**2 / 2.0 - tilt_rate * t**3 / 6.0)
        z = p0[2] + v0[2] * t
        return np.array([x, v0[0] + ax, theta, tilt_rate, y, v0[1] + ay, phi, -tilt_rate, z, v0[2]])

    f = VehicleFilter(VehicleFilterConfig())
    rng = np.random.default_rng(0)
    t = 0.0
    for _ in range(60):
        t += rng.uniform(0.015, 0.035)  # irregular stamps
        f.update(observation(t, truth(t)))
        for latency in (0.0, 0.05, 0.2):
            assert np.allclose(f.estimate(t + latency).x, truth(t + latency), rtol=0.0, atol=1e-9)


def test_tilt_signs_follow_the_paper_positive_theta_east_positive_phi_south():
    f = VehicleFilter(VehicleFilterConfig())
    hover = np.zeros(10)
    hover[ITH], hover[IPHI] = 0.1, 0.1
    f.update(observation(0.0, hover))
    ahead = f.estimate(1.0).x
    assert ahead[IX] == pytest.approx(G * 0.1 / 2.0) and ahead[IVX] == pytest.approx(G * 0.1)
    assert ahead[IY] == pytest.approx(-G * 0.1 / 2.0) and ahead[IVY] == pytest.approx(-G * 0.1)


def test_noise_is_reduced_without_lagging_the_state():
    t = np.arange(0.0, 20.0, 0.02)
    truth = manoeuvre(t)
    rng = np.random.default_rng(1)
    noise = rng.normal(0.0, 1.0, truth.shape) * SIGMAS
    f = VehicleFilter(VehicleFilterConfig())
    est = []
    for tk, s, n in zip(t, truth, noise):
        f.update(observation(tk, s + n))
        est.append(f.estimate(tk).x)
    err = np.array(est)[50:] - truth[50:]
    ratio = np.sqrt(np.mean(err**2, axis=0)) / np.sqrt(np.mean(noise[50:] ** 2, axis=0))
    for i in (IX, IY, IZ):
        assert ratio[i] < 0.5
    for i in (IVX, IVY, ITH, IPHI):
        assert ratio[i] < 0.95
    for i in (IDTH, IDPHI, IVZ):
        assert ratio[i] < 1.05  # rates are kept responsive, never made worse
    assert np.abs(err.mean(axis=0)).max() < 0.01  # no bias: no lag on a turning track


@pytest.mark.parametrize(
    "field, value",
    [("p_m", [0.0, math.nan, 0.0]), ("v_m_s", [math.inf, 0.0, 0.0]), ("theta_rad", math.nan), ("t_s", math.nan)],
)
def test_non_finite_input_is_dropped_counted_and_changes_nothing(field, value):
    f = VehicleFilter(VehicleFilterConfig())
    truth = manoeuvre(np.array([0.0, 0.02]))
    f.update(observation(0.0, truth[0]))
    f.update(observation(0.02, truth[1]))
    before = f.estimate(0.1)
    good = dict(t_s=0.04, p_m=[0.0] * 3, v_m_s=[0.0] * 3, theta_rad=0.0, dtheta_rad_s=0.0, phi_rad=0.0, dphi_rad_s=0.0)
    good[field] = value
    assert f.update(VehicleObservation(**good)) is False
    after = f.estimate(0.1)
    assert f.counters.invalid == 1 and f.counters.accepted == 2
    assert np.array_equal(before.x, after.x) and np.array_equal(before.cov, after.cov)


def test_out_of_order_and_duplicate_stamps_are_dropped_and_counted():
    f = VehicleFilter(VehicleFilterConfig())
    truth = manoeuvre(np.arange(0.0, 1.0, 0.02))
    for k, s in enumerate(truth):
        f.update(observation(0.02 * k, s))
    before = f.estimate(1.0)
    assert not f.update(observation(0.02 * (len(truth) - 1), truth[0]))
    assert not f.update(observation(0.1, truth[0]))
    after = f.estimate(1.0)
    assert (f.counters.duplicates, f.counters.out_of_order) == (1, 1)
    assert np.array_equal(before.x, after.x)


def test_staleness_follows_the_thresholds_and_a_lost_track_restarts_from_the_next_sample():
    cfg = VehicleFilterConfig(stale_after_s=0.3, lost_after_s=1.0)
    f = VehicleFilter(cfg)
    f.update(observation(0.0, np.zeros(10)))
    assert f.estimate(0.3).freshness is Freshness.FRESH
    assert f.estimate(0.31).freshness is Freshness.STALE
    assert f.estimate(1.0).freshness is Freshness.STALE
    assert f.estimate(1.01).freshness is Freshness.LOST
    far = np.arange(10.0)
    f.update(observation(5.0, far))
    est = f.estimate(5.0)
    assert f.counters.reinitialised == 1 and est.freshness is Freshness.FRESH
    assert np.array_equal(est.x, far)  # restarted from the sample, not blended with 5 s old state


def test_estimate_before_any_measurement_and_bad_inputs_are_errors():
    f = VehicleFilter(VehicleFilterConfig())
    with pytest.raises(EstimationError, match="no vehicle measurement"):
        f.estimate(0.0)
    with pytest.raises(EstimationError, match="p_m"):
        VehicleObservation(0.0, [0.0, 0.0], [0.0, 0.0, 0.0], 0.0, 0.0, 0.0, 0.0)
    with pytest.raises(EstimationError, match="theta_rad"):
        VehicleObservation(0.0, [0.0] * 3, [0.0] * 3, "level", 0.0, 0.0, 0.0)
    f.update(observation(0.0, np.zeros(10)))
    with pytest.raises(EstimationError, match="finite"):
        f.estimate(math.inf)


@pytest.mark.parametrize("field", ["pos_sigma_m", "tilt_jerk_psd_rad2_s5", "g_m_s2", "stale_after_s"])
def test_vehicle_config_rejects_non_positive_values_naming_the_field(field):
    with pytest.raises(ConfigKeyError, match=f"^vehicle.{field}: must be in"):
        check(VehicleFilterConfig(**{field: 0.0}), "vehicle")


def test_process_noise_is_the_exact_integral_of_the_tilt_jerk_and_acceleration_noise():
    cfg = VehicleFilterConfig(tilt_jerk_psd_rad2_s5=3.0, accel_psd_m2_s3=0.7, vert_accel_psd_m2_s3=1.3)
    dt = 0.04
    # Q = integral_0^dt Phi(s) G W G' Phi(s)' ds, by the midpoint rule on a fine grid.
    n = 4000
    s_grid = (np.arange(n) + 0.5) * dt / n
    Q = np.zeros((10, 10))
    for s in s_grid:
        F = vehicle_transition(s, cfg.g_m_s2)
        for col, q in ((IDTH, 3.0), (IDPHI, 3.0), (IVX, 0.7), (IVY, 0.7), (IVZ, 1.3)):
            g = F[:, col]
            Q += q * np.outer(g, g) * dt / n
    assert np.allclose(vehicle_process_noise(dt, cfg), Q, rtol=1e-5, atol=1e-14)


# --- hostile input (issue 8): time jumps, implausible innovations, and how a real jump recovers


def _at(t_s: float, s: np.ndarray, arrival_s: float | None = None, dp=(0.0, 0.0, 0.0)) -> VehicleObservation:
    o = observation(t_s, s)
    p = np.array(o.p_m) + dp
    return VehicleObservation(t_s, p, o.v_m_s, o.theta_rad, o.dtheta_rad_s, o.phi_rad, o.dphi_rad_s,
                              t_arrival_s=t_s if arrival_s is None else arrival_s)


def _tracked(t_end: float = 2.0) -> tuple[VehicleFilter, np.ndarray]:
    f = VehicleFilter(VehicleFilterConfig())
    t = np.arange(0.0, t_end, 0.02)
    for tk, s in zip(t, manoeuvre(t)):
        assert f.update(_at(tk, s))
    return f, t


def test_a_flood_stamped_far_ahead_of_its_arrival_is_dropped_and_the_real_stream_goes_on():
    f, t = _tracked()
    t_end = t[-1]
    # 300 finite frames stamped 1000 s ahead (time_boot_ms far ahead), at a wild position
    for k in range(300):
        arrival = t_end + 0.001 * (k + 1)
        assert not f.update(_at(arrival + 1000.0, np.full(10, 1e6), arrival_s=arrival))
    assert f.counters.time_jumps == 300 and f.last_measurement_t_s == t_end
    # the real stream is neither out of order nor disturbed
    t_more = t_end + 0.02 * np.arange(1, 50)
    truth = manoeuvre(t_more)
    assert all(f.update(_at(tk, s)) for tk, s in zip(t_more, truth))
    assert np.linalg.norm(f.estimate(t_more[-1]).x[[IX, IY, IZ]] - truth[-1][[IX, IY, IZ]]) < 0.01


def test_a_stamp_advancing_faster_than_its_arrivals_is_a_time_jump():
    f, t = _tracked()
    # stamped 2 s after the last one, but it arrived 0.02 s after it (no TIMESYNC check needed)
    assert not f.update(_at(t[-1] + 2.0, manoeuvre(np.array([t[-1] + 2.0]))[0], arrival_s=t[-1] + 0.02))
    assert f.counters.time_jumps == 1


@pytest.mark.parametrize("dp", [(12.0, 0.0, 0.0), (0.0, -3.0, 0.0), (0.0, 0.0, 2.0)])
def test_a_position_spoof_at_the_current_time_is_gated(dp):
    f, t = _tracked()
    t_next = t[-1] + 0.02
    s = manoeuvre(np.array([t_next]))[0]
    assert not f.update(_at(t_next, s, dp=dp))
    assert f.counters.gated == 1
    assert np.linalg.norm(f.estimate(t_next).x[[IX, IY, IZ]] - s[[IX, IY, IZ]]) < 0.01


def test_a_spoof_flood_interleaved_with_the_real_stream_never_takes_the_estimate():
    f, t = _tracked()
    t_more = t[-1] + 0.02 * np.arange(1, 250)
    truth = manoeuvre(t_more)
    for tk, s in zip(t_more, truth):
        for j in range(1, 4):  # three spoofs 12 m off between two real frames
            ts = tk - 0.02 + 0.005 * j
            f.update(_at(ts, manoeuvre(np.array([ts]))[0], dp=(12.0, 0.0, 0.0)))
        assert f.update(_at(tk, s))
    assert f.counters.gated == 3 * len(t_more) and f.counters.reinitialised == 0
    assert np.linalg.norm(f.estimate(t_more[-1]).x[[IX, IY, IZ]] - truth[-1][[IX, IY, IZ]]) < 0.01


def test_a_real_jump_is_taken_after_a_consistent_run_of_rejections():
    # An EKF reset moves the reported track by 5 m for good: after reinit_after_rejections agreeing
    # frames over reinit_min_span_s the filter follows it, and says so in its counters.
    cfg = VehicleFilterConfig()
    f, t = _tracked()
    t_more = t[-1] + 0.02 * np.arange(1, 100)
    results = [f.update(_at(tk, s, dp=(5.0, 0.0, 0.0))) for tk, s in zip(t_more, manoeuvre(t_more))]
    first = results.index(True)
    assert first >= cfg.reinit_after_rejections - 1
    assert t_more[first] - t_more[0] == pytest.approx(cfg.reinit_min_span_s, abs=0.021)
    assert all(results[first:])
    assert f.counters.jump_reinits == 1 and f.counters.reinitialised == 1


def test_a_scattered_flood_at_the_current_time_never_re_initialises():
    f, t = _tracked()
    rng = np.random.default_rng(1)
    t0 = t[-1]
    for k in range(300):
        tk = t0 + 0.002 * (k + 1)
        f.update(_at(tk, manoeuvre(np.array([tk]))[0], dp=rng.uniform(-50.0, 50.0, 3)))
    assert f.counters.reinitialised == 0 and f.counters.gated >= 295  # a draw within the gate may pass
    truth = manoeuvre(np.array([t0 + 0.6]))[0][[IX, IY, IZ]]
    assert np.linalg.norm(f.estimate(t0 + 0.6).x[[IX, IY, IZ]] - truth) < 0.1  # 0.6 s of prediction


@pytest.mark.parametrize("field", ["gate_position_m", "gate_velocity_m_s", "max_stamp_lead_s", "reinit_min_span_s"])
def test_vehicle_gate_settings_must_be_positive(field):
    with pytest.raises(ConfigKeyError, match=field):
        check(VehicleFilterConfig(**{field: 0.0}))
    with pytest.raises(ConfigKeyError, match="reinit_after_rejections"):
        check(VehicleFilterConfig(reinit_after_rejections=0))


def test_correction_gives_filterpys_numbers_bit_for_bit():
    # The update is written out for H = I (speed, issue 10); it must stay filterpy's KalmanFilter.update.
    from filterpy.kalman import KalmanFilter

    rng = np.random.default_rng(3)
    f = VehicleFilter(VehicleFilterConfig())
    for _ in range(20):
        a = rng.normal(size=(10, 10))
        P = a @ a.T * 1e-3 + np.eye(10) * 1e-4
        x, z = rng.normal(size=10), rng.normal(size=10)
        kf = KalmanFilter(dim_x=10, dim_z=10)
        kf.H, kf.R, kf.x, kf.P = np.eye(10), np.diag(f._r_diag), x.copy(), P.copy()
        kf.update(z)
        x_new, P_new = f._correct(x, P, z)
        assert np.array_equal(x_new, kf.x) and np.array_equal(P_new, kf.P)


def test_cached_transition_and_noise_are_copies_of_read_only_tables():
    F = vehicle_transition(0.02, G)
    F[0, 0] = 7.0  # the caller's copy; the cache is untouched
    assert vehicle_transition(0.02, G)[0, 0] == 1.0
    Q = vehicle_process_noise(0.02, VehicleFilterConfig())
    Q[0, 0] = 7.0
    assert vehicle_process_noise(0.02, VehicleFilterConfig())[0, 0] != 7.0


def test_an_estimate_is_reused_at_the_same_time_and_recomputed_after_an_update():
    f = VehicleFilter(VehicleFilterConfig())
    x = np.zeros(10)
    x[IVX] = 1.0
    f.update(observation(0.0, x))
    first = f.estimate(0.05)
    assert f.estimate(0.05) is first
    x[IX] = 0.02
    f.update(observation(0.02, x))
    assert f.estimate(0.05) is not first
