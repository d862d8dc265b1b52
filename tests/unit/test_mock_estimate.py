"""sitl_mock's realistic-world parts: the EKF-like estimate, the in-order link, the gusts, the worlds."""

from __future__ import annotations

import math

import numpy as np
import pytest

from sitl_mock.estimate import (
    ESTIMATE_PRESETS,
    EstimateError,
    EstimatePreset,
    StateEstimator,
    estimate_preset,
)
from sitl_mock.link_faults import FaultProfile, FaultyChannel
from sitl_mock.params import QUAD_PRESETS
from sitl_mock.vehicle import VehicleSim
from sitl_mock.worlds import WORLD_NAMES, WorldPresetError, resolve


def _fly_ramp(preset, seconds: float, dt: float = 0.002, v=(1.0, -0.5, 0.0), seed: int = 0):
    est = StateEstimator(preset, seed=seed)
    est.reset(0.0, (0.0, 0.0, 0.0), v)
    t, errs = 0.0, []
    while t < seconds:
        t += dt
        p = (v[0] * t, v[1] * t, v[2] * t)
        est.update(dt, p, v)
        errs.append(np.array(est.p_v[:3]) - np.array(p))
    return np.array(errs)


def test_a_delay_only_estimate_lags_a_ramp_by_exactly_its_delay():
    errs = _fly_ramp(EstimatePreset("d", delay_s=0.05), 1.0)
    assert np.allclose(errs[-1], [-0.05, 0.025, 0.0], atol=1e-9)


@pytest.mark.parametrize("name", ["mocap", "rtk", "gps"])
def test_each_preset_wanders_by_its_stated_sigma(name):
    p = estimate_preset(name)
    # 25 bias correlation times: the sample std of the (bias + noise) error is close to the sum
    # of the two variances, the delay's constant part removed.
    errs = _fly_ramp(p, 25.0 * p.bias_tau_s, dt=0.02, v=(0.0, 0.0, 0.0), seed=1)
    want_xy = math.hypot(p.pos_bias_xy_m, p.pos_noise_xy_m)
    got_xy = float(np.std(errs[:, :2]))
    assert 0.7 * want_xy <= got_xy <= 1.3 * want_xy, (got_xy, want_xy)


def test_the_estimate_is_seeded():
    a = _fly_ramp(estimate_preset("gps"), 2.0, seed=4)
    b = _fly_ramp(estimate_preset("gps"), 2.0, seed=4)
    c = _fly_ramp(estimate_preset("gps"), 2.0, seed=5)
    assert np.array_equal(a, b) and not np.array_equal(a, c)


def test_bad_presets_are_refused_with_the_field_named():
    with pytest.raises(EstimateError, match="delay_s"):
        EstimatePreset("x", delay_s=-0.1)
    with pytest.raises(EstimateError, match="known: truth"):
        estimate_preset("nope")


def test_the_vehicle_flies_on_and_reports_its_estimate_and_keeps_the_truth_apart():
    sim = VehicleSim(QUAD_PRESETS["px4"], seed=2, flavour="px4", tuning="stock", estimate="gps")
    sim.reset(0.0, np.array([0.0, 0.0, -2.0]), airborne=True)
    sim.advance(20.0)
    off = sim.reported().p_ned_m - sim.truth().p_ned_m
    # Holding "here" on a wandering estimate: the truth moves by the estimate's error.
    assert 0.05 < float(np.linalg.norm(off[:2])) < 2.5
    assert VehicleSim(QUAD_PRESETS["px4"]).reported() is not None
    plain = VehicleSim(QUAD_PRESETS["px4"], estimate="truth")
    assert np.array_equal(plain.reported().p_ned_m, plain.truth().p_ned_m)


def test_an_in_order_link_jitters_but_never_reorders():
    ch = FaultyChannel(FaultProfile(latency_s=0.003, jitter_s=0.002, in_order=True), seed=0)
    free = FaultyChannel(FaultProfile(latency_s=0.003, jitter_s=0.002), seed=0)
    sent = [(0.001 * k, bytes([k % 256, k // 256])) for k in range(2000)]
    got, got_free = [], []
    for t, d in sent:
        ch.submit(t, d)
        free.submit(t, d)
        got += ch.deliver(t)
        got_free += free.deliver(t)
    got += ch.deliver(10.0)
    got_free += free.deliver(10.0)
    assert got == [d for _, d in sent]
    assert got_free != [d for _, d in sent]  # plain Gaussian jitter at 1 kHz does reorder


def test_outdoor_stock_world_has_wind_and_gusts_indoor_and_stiff_have_still_air():
    out = resolve("stock", "outdoor", seed=3)
    assert out.estimate == "rtk" and np.linalg.norm(out.wind_ned_m_s) == pytest.approx(4.0) and out.gust_xy_m_s > 0
    assert "rtk estimate" in out.describe() and "wind 4.0 m/s" in out.describe()
    assert not np.array_equal(out.wind_ned_m_s, resolve("stock", "outdoor", seed=4).wind_ned_m_s)
    indoor = resolve("stock", "indoor")
    assert indoor.estimate == "mocap" and indoor.gust_xy_m_s == 0 and not np.any(indoor.wind_ned_m_s)
    stiff = resolve("stiff", "outdoor")
    assert stiff.estimate == "truth" and stiff.link.is_clean and stiff.gust_xy_m_s == 0 and stiff.tuning == "stiff"
    assert WORLD_NAMES == ("stock", "stiff")
    with pytest.raises(WorldPresetError, match="known: stock, stiff"):
        resolve("nope")


def test_gusts_have_their_stated_sigma_per_axis():
    sim = VehicleSim(QUAD_PRESETS["px4"], seed=1, gust_std_m_s=0.8, gust_std_z_m_s=0.4, gust_tau_s=3.0)
    g = np.array([sim._gust_step(0.01).copy() for _ in range(60000)])  # 600 s, 200 correlation times
    assert 0.8 * 0.8 < np.std(g[:, 0]) < 1.2 * 0.8 and 0.8 * 0.4 < np.std(g[:, 2]) < 1.2 * 0.4


def test_every_preset_is_listed():
    assert set(ESTIMATE_PRESETS) == {"truth", "mocap", "rtk", "gps"}
