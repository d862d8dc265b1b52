"""The pursuit at the acceleration limit (issue 9, branch pursuit): the planner alone, perfect tracking.

With the total-limit polygons (`planner.mpc.limits.disk_polygon_sides` 16) and ArduCopter's stock
limits (2.45 m/s^2 along a face), a car at 2 m/s on a 2 m circle needs 2.0 m/s^2. Knocked off the
car once (a tilt-rate kick at the start, as rc-lab's faults do over MAVLink), the 0.8 s MPC settled
into a pursuit 1.2 m behind on a wider circle, tilt at its limit: its min-jerk reference closes the
gap in 0.8 s, asks 1.1-1.2 rad of tilt, and the saturated plan spends the acceleration toward the
car rather than round the turn. `planner.reference_stretch_max_s` (the ArduPilot flavour's tuning)
gives the car_relative offset longer to close while the car turns near the limit: it comes back.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from companion.config import ConfigError, load_config
from planner.config import ARDUCOPTER_STOCK_LIMITS, FLAVOUR_TUNING, PlannerConfig, flavour_tuning_changes, with_flavour_tuning
from planner.planner import Planner, plan_state_at, stretch_times
from planner.types import IDTH, IVX, IVY, IX, IY, IZ, CarMeasurement


def _chase(cfg: PlannerConfig, speed=2.0, r=2.0, kick=2.0, duration_s=16.0, cycle_s=0.04):
    """RMS and max distance to the car from 10 s on; the quad flies its plans exactly."""
    cfg = dataclasses.replace(cfg, autopilot=ARDUCOPTER_STOCK_LIMITS)
    p = Planner(cfg)
    w = speed / r

    def car(t):
        return (np.array([r * math.cos(w * t), r * math.sin(w * t)]),
                np.array([-speed * math.sin(w * t), speed * math.cos(w * t)]))

    pos, vel = car(0.0)
    x = np.zeros(10)
    x[[IX, IY, IZ]] = [pos[0], pos[1], cfg.follow_height_m]
    x[[IVX, IVY]] = vel
    x[IDTH] = kick  # the knock: 2 rad/s of pitch rate
    errs = []
    for k in range(round(duration_s / cycle_s)):
        t = k * cycle_s
        pos, vel = car(t)
        p.update_car(CarMeasurement(t, pos, vel, w * t + math.pi / 2, w))
        x = plan_state_at(p.plan(t, x), t + cycle_s)
        errs.append(math.hypot(*(x[[IX, IY]] - car(t + cycle_s)[0])))
    e = np.array(errs[round(10.0 / cycle_s):])
    return float(np.sqrt(np.mean(e ** 2))), float(e.max())


def _total(**kw) -> PlannerConfig:
    cfg = PlannerConfig()
    cfg = dataclasses.replace(cfg, mpc=dataclasses.replace(cfg.mpc, limits=dataclasses.replace(
        cfg.mpc.limits, disk_polygon_sides=16)))
    return dataclasses.replace(cfg, **kw)


def test_the_total_limits_alone_settle_into_a_pursuit_behind_the_car_at_the_acceleration_limit():
    # The diagnosis (so the next test can fail): 1.26 m RMS, 1.72 m max, from both reference paths.
    for path in ("min_jerk", "car_relative"):
        rms, top = _chase(_total(reference_path=path))
        assert rms > 1.0 and top > 1.5, (path, rms, top)


def test_the_ardupilot_tuning_comes_back_onto_the_car():
    cfg = with_flavour_tuning(PlannerConfig(), "ardupilot")
    assert cfg.mpc.limits.disk_polygon_sides == 16 and cfg.reference_stretch_max_s > 0.0
    rms, top = _chase(cfg)
    assert rms < 0.01 and top < 0.01, (rms, top)  # measured 0.000 / 0.000 m
    # Unknocked it was on the car already; still is.
    assert _chase(cfg, kick=0.0)[1] < 0.01


def test_the_stretch_never_fires_on_a_slow_circle_so_its_plans_are_todays():
    # 1 m/s on the 2 m circle: 0.5 m/s^2, under half the limit: the same plans with and without it.
    plain = Planner(dataclasses.replace(_total(reference_path="car_relative"), autopilot=ARDUCOPTER_STOCK_LIMITS))
    tuned = Planner(dataclasses.replace(with_flavour_tuning(PlannerConfig(), "ardupilot"), autopilot=ARDUCOPTER_STOCK_LIMITS))
    x = np.zeros(10)
    x[[IX, IY, IZ]] = [2.5, 0.3, 2.0]
    for p in (plain, tuned):
        for k in range(11):
            t = 0.1 * k
            p.update_car(CarMeasurement(t, np.array([2 * math.cos(0.5 * t), 2 * math.sin(0.5 * t)]),
                                        np.array([-math.sin(0.5 * t), math.cos(0.5 * t)]), 0.5 * t + math.pi / 2, 0.5))
    assert np.array_equal(plain.plan(1.0, x).states, tuned.plan(1.0, x).states)


def test_flavour_tuning_applies_the_flavours_values_only_where_the_config_has_the_default():
    cfg = PlannerConfig()
    ap = with_flavour_tuning(cfg, "ardupilot")
    assert (ap.mpc.limits.disk_polygon_sides, ap.reference_path, ap.reference_stretch_max_s) == (16, "car_relative", 3.2)
    assert set(FLAVOUR_TUNING) == {"ardupilot"}
    assert with_flavour_tuning(cfg, "px4") == cfg and with_flavour_tuning(cfg, None) == cfg
    none = dataclasses.replace(cfg, flavour_tuning="none")
    assert with_flavour_tuning(none, "ardupilot") == none
    mine = dataclasses.replace(cfg, reference_stretch_max_s=2.0)  # set by the operator: kept
    assert with_flavour_tuning(mine, "ardupilot").reference_stretch_max_s == 2.0
    # What applies (and what the connect log names): the flavour's values minus the operator's key.
    assert flavour_tuning_changes(mine, "ardupilot") == {"mpc.limits.disk_polygon_sides": 16,
                                                         "reference_path": "car_relative",
                                                         "offset.orbit_accel_max_m_s2": 1.5,
                                                         "offset.orbit_jerk_max_m_s3": 1.0}
    assert flavour_tuning_changes(none, "ardupilot") == {} == flavour_tuning_changes(cfg, "px4")


def test_the_stretch_needs_the_car_relative_path_and_its_times_end_at_the_maximum():
    with pytest.raises(ConfigError, match="reference_stretch_max_s: stretching"):
        load_config(None, ["planner.reference_stretch_max_s=3.2"])
    cfg = load_config(None, ["planner.reference_path=car_relative", "planner.reference_stretch_max_s=3.2"]).planner
    assert stretch_times(cfg) == pytest.approx([1.0, 1.2, 1.6, 2.0, 2.4, 3.2])
    assert stretch_times(PlannerConfig()) == []
    assert load_config(None, ["planner.flavour_tuning=none"]).planner.flavour_tuning == "none"
