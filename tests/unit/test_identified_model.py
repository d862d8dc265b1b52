"""Issue 11's model levers: the drag term, the per-flavour identified presets, the drag fit."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from companion.config import load_config
from companion.errors import ConfigError
from planner.config import (FLAVOUR_MODELS, NAMED_MODELS, NAMED_TUNING, MpcConfig, PlannerConfig, QuadModelConfig,
                            preset_tuning_changes, with_model_preset)
from planner.model import continuous_model, discrete_model
from planner.types import ITH, IVX, IVY


# companion.identify loads scipy.signal and scipy.optimize (~0.9 s of CPU): imported by the tests
# that fit, not by every xdist worker that collects this module; the two modules that fit share
# one xdist group, so one worker pays for it.
pytestmark = pytest.mark.xdist_group("identify")


def fit_axis(*args, **kwargs):
    from companion.identify import fit_axis
    return fit_axis(*args, **kwargs)


def simulate_first(*args, **kwargs):
    from companion.identify import simulate_first
    return simulate_first(*args, **kwargs)



def test_drag_decelerates_the_model_and_a_held_tilt_balances_it():
    cfg = QuadModelConfig(drag_1_s=0.1)
    a, _, _ = continuous_model(cfg)
    assert a[IVX, IVX] == -0.1 and a[IVY, IVY] == -0.1
    m = discrete_model(cfg, 0.04)
    x = np.zeros(10)
    x[IVX] = 2.0
    x[ITH] = 0.1 * 2.0 / cfg.g_m_s2  # the tilt that holds 2 m/s against the drag
    u = np.array([x[ITH], 0.0, cfg.mass_kg * cfg.g_m_s2])
    for _ in range(50):
        x = m.step(x, u)
    assert x[IVX] == pytest.approx(2.0, abs=1e-9)


def test_without_drag_the_model_is_the_papers():
    a, _, _ = continuous_model(QuadModelConfig())
    assert a[IVX, IVX] == 0.0 and a[IVY, IVY] == 0.0


def test_auto_preset_flies_the_flavours_identified_model_and_keeps_mass_and_gravity():
    cfg = PlannerConfig(model=dataclasses.replace(QuadModelConfig(), mass_kg=2.0))
    px4 = with_model_preset(cfg, "px4")
    assert px4.model.pitch == FLAVOUR_MODELS["px4"].pitch and px4.model.drag_1_s == FLAVOUR_MODELS["px4"].drag_1_s
    assert px4.model.mass_kg == 2.0
    assert with_model_preset(cfg, "ardupilot").model == cfg.model  # no ArduCopter preset (planner/config.py)
    assert FLAVOUR_MODELS["px4"].pitch.b0 > QuadModelConfig().pitch.b0  # the stock autopilot is faster than 8 rad/s


def test_preset_none_or_an_unknown_flavour_keeps_the_configured_model():
    cfg = PlannerConfig()
    assert with_model_preset(dataclasses.replace(cfg, model_preset="none"), "px4").model == cfg.model
    assert with_model_preset(cfg, None).model == cfg.model
    assert with_model_preset(cfg, "betaflight").model == cfg.model


def test_a_named_preset_flies_its_model_whatever_the_flavour():
    cfg = PlannerConfig(model_preset="stiff", model=dataclasses.replace(QuadModelConfig(), mass_kg=2.0))
    for flavour in ("px4", "ardupilot", None):
        m = with_model_preset(cfg, flavour).model
        assert (m.pitch, m.roll, m.drag_1_s) == (NAMED_MODELS["stiff"].pitch, NAMED_MODELS["stiff"].roll,
                                                 NAMED_MODELS["stiff"].drag_1_s)
        assert m.mass_kg == 2.0
    # The stiff cascade lags less than PX4 stock's loop: mean lag 2 zeta / wn = b1 / b0.
    stiff, stock = NAMED_MODELS["stiff"].pitch, FLAVOUR_MODELS["px4"].pitch
    assert stiff.b1 / stiff.b0 < stock.b1 / stock.b0


def test_the_stiff_preset_carries_its_reference_tuning_and_the_operators_keys_win():
    tuned = with_model_preset(PlannerConfig(model_preset="stiff"), "px4")
    assert tuned.reference_path == "car_relative"
    assert tuned.reference_converge_s == NAMED_TUNING["stiff"]["reference_converge_s"]
    assert tuned.converge_s() < tuned.mpc.horizon * tuned.mpc.dt_s  # closes before the horizon's end
    tuned.validate()
    # A key the operator set keeps its value; the rest of the preset's tuning still applies.
    own = with_model_preset(PlannerConfig(model_preset="stiff", reference_converge_s=0.6,
                                          reference_path="car_relative"), "px4")
    assert own.reference_converge_s == 0.6
    # A tuning that would not validate with the operator's keys is left out whole (their reference wins).
    paper = PlannerConfig(model_preset="stiff", reference_end="paper")
    assert preset_tuning_changes(paper) == {}
    assert with_model_preset(paper, "px4").reference_path == "min_jerk"
    assert with_model_preset(paper, "px4").model.pitch == NAMED_MODELS["stiff"].pitch  # the model still does
    short = PlannerConfig(model_preset="stiff", mpc=MpcConfig(horizon=4))  # 0.16 s of horizon
    assert with_model_preset(short, "px4").reference_converge_s is None


def test_the_default_world_keeps_its_planner_settings_bit_for_bit():
    # auto and none name no tuning: the stock world's planner is the config's own but for the model.
    cfg = PlannerConfig()
    for preset in ("auto", "none"):
        for flavour in ("px4", "ardupilot", None):
            c = dataclasses.replace(cfg, model_preset=preset)
            assert dataclasses.replace(with_model_preset(c, flavour), model=c.model) == c


def test_the_named_preset_is_a_config_choice():
    assert load_config(None, ["planner.model_preset=stiff"]).planner.model_preset == "stiff"
    with pytest.raises(ConfigError, match="planner.model_preset"):
        load_config(None, ["planner.model_preset=stif"])


def test_a_known_drag_is_recovered_beside_the_lag():
    dt = 0.04
    t = dt * np.arange(1500)
    rng = np.random.default_rng(7)
    kernel = np.exp(-0.5 * (np.arange(-12, 13) / 4.0) ** 2)
    u = np.convolve(rng.normal(size=t.size), kernel / kernel.sum(), mode="same") * 3.0
    v = np.cumsum(u) * dt
    v -= np.convolve(v, np.ones(75) / 75, mode="same")  # a velocity that wanders about zero
    y = simulate_first(t, u, 0.0, 0.06, 0.08) - 0.05 * v + rng.normal(0.0, 0.02, t.size)
    fit = fit_axis(t, u, y, v=v)
    assert fit.drag_1_s == pytest.approx(0.05, abs=0.01)
    assert fit.delay1_s == pytest.approx(0.06, abs=0.01)
    assert fit_axis(t, u, y).drag_1_s == 0.0  # no velocity given: no drag fitted
