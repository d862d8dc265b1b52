"""The paper's "Updating B_v" (DESIGN.md §3) on windows whose bounds are computed by hand."""

import math

import numpy as np
import pytest

from planner.bounds_learner import BoundsLearner, CarBounds, wrap_angle
from planner.config import BoundsConfig
from planner.errors import PlanningError
from planner.types import CarMeasurement
from companion.config import ConfigKeyError, check

# V = 4, Theta = [-0.4, 0.4], unequal weights so a swapped weight would show.
CFG = BoundsConfig(
    window=2,
    beta_v=0.25,
    beta_lo=0.5,
    beta_hi=0.75,
    v_max_m_s=4.0,
    theta_lo_rad=-0.4,
    theta_hi_rad=0.4,
    min_speed_m_s=0.05,
)


def car(speed, direction, heading=math.nan, t=0.0):
    v = speed * np.array([math.cos(direction), math.sin(direction)])
    return CarMeasurement(t_s=t, p_m=np.zeros(2), v_m_s=v, heading_rad=heading)


# Sample A: heading 0.5, velocity direction 0.8, speed 1 -> slip 0.3.
A = car(1.0, 0.8, heading=0.5)
# Sample B: heading -1.0, velocity direction -0.9, speed 3 -> slip 0.1.
B = car(3.0, -0.9, heading=-1.0)
# Sample C: heading 0, velocity direction -0.5, speed 1 -> slip -0.5.
C = car(1.0, -0.5, heading=0.0)


def test_no_samples_gives_the_priors():
    b = BoundsLearner(CFG).bounds()
    assert b == CarBounds(4.0, -0.4, 0.4, 0)


def test_two_sample_window_gives_the_hand_computed_bounds():
    learner = BoundsLearner(CFG)
    learner.update(A)
    learner.update(B)
    b = learner.bounds()
    # v~ = (1 + 3)/2 = 2; delta~ = circular mean of 0.3 and 0.1 = 0.2 (midpoint of two angles).
    # v_bar = 4*0.75 + 0.25*2 = 3.5; lo = -0.4*0.5 + 0.5*0.2 = -0.1;
    # hi = 0.4*0.25 + 0.75*0.2 = 0.25.
    assert b.samples == 2
    assert b.v_bar_m_s == pytest.approx(3.5, abs=1e-12)
    assert b.delta_lo_rad == pytest.approx(-0.1, abs=1e-12)
    assert b.delta_hi_rad == pytest.approx(0.25, abs=1e-12)


def test_window_evicts_the_oldest_sample():
    learner = BoundsLearner(CFG)
    for sample in (A, B, C):
        learner.update(sample)
    b = learner.bounds()
    # Window [B, C]: v~ = (3 + 1)/2 = 2; delta~ = midpoint of 0.1 and -0.5 = -0.2.
    # v_bar = 3 + 0.5 = 3.5; lo = -0.2 + 0.5*(-0.2) = -0.3; hi = 0.1 + 0.75*(-0.2) = -0.05.
    assert b.samples == 2
    assert b.v_bar_m_s == pytest.approx(3.5, abs=1e-12)
    assert b.delta_lo_rad == pytest.approx(-0.3, abs=1e-12)
    assert b.delta_hi_rad == pytest.approx(-0.05, abs=1e-12)


def test_samples_slower_than_min_speed_are_skipped_and_evict_nothing():
    learner = BoundsLearner(CFG)
    learner.update(car(0.04, 2.0, heading=0.0))
    assert learner.bounds() == CarBounds(4.0, -0.4, 0.4, 0)
    learner.update(A)
    learner.update(B)
    learner.update(car(0.01, 1.0, heading=-2.0))
    assert learner.bounds().delta_lo_rad == pytest.approx(-0.1, abs=1e-12)
    assert learner.bounds().samples == 2


def test_unknown_heading_counts_as_zero_slip():
    learner = BoundsLearner(CFG)
    learner.update(car(2.0, 1.3))
    b = learner.bounds()
    # v~ = 2, delta~ = 0: v_bar = 3 + 0.5 = 3.5, lo = -0.2, hi = 0.1.
    assert b.v_bar_m_s == pytest.approx(3.5, abs=1e-12)
    assert b.delta_lo_rad == pytest.approx(-0.2, abs=1e-12)
    assert b.delta_hi_rad == pytest.approx(0.1, abs=1e-12)


def test_slip_is_wrapped_across_pi():
    cfg = BoundsConfig(beta_lo=1.0, beta_hi=1.0, theta_lo_rad=-3.0, theta_hi_rad=3.0)
    learner = BoundsLearner(cfg)
    # Heading 3.0, velocity direction -3.0: the raw difference -6.0 is a slip of 2*pi - 6.
    learner.update(car(1.0, -3.0, heading=3.0))
    b = learner.bounds()
    assert b.delta_lo_rad == pytest.approx(2.0 * math.pi - 6.0, abs=1e-12)
    assert b.delta_hi_rad == pytest.approx(2.0 * math.pi - 6.0, abs=1e-12)


def test_slip_mean_is_circular_so_slips_near_plus_and_minus_pi_average_to_pi():
    cfg = BoundsConfig(beta_lo=1.0, beta_hi=1.0, theta_lo_rad=-3.0, theta_hi_rad=3.0)
    learner = BoundsLearner(cfg)
    learner.update(car(1.0, math.pi - 0.1, heading=0.0))
    learner.update(car(1.0, -(math.pi - 0.1), heading=0.0))
    b = learner.bounds()
    # An arithmetic mean would give 0 (the car driving forwards); it is driving backwards.
    assert abs(b.delta_lo_rad) == pytest.approx(math.pi, abs=1e-12)


def test_crossed_slip_bounds_are_both_set_to_their_mean():
    cfg = BoundsConfig(beta_lo=1.0, beta_hi=0.0, theta_lo_rad=-0.4, theta_hi_rad=0.4)
    learner = BoundsLearner(cfg)
    learner.update(car(1.0, 0.6, heading=0.0))  # slip 0.6: lo = 0.6 > hi = 0.4
    b = learner.bounds()
    assert b.delta_lo_rad == pytest.approx(0.5, abs=1e-12)
    assert b.delta_hi_rad == pytest.approx(0.5, abs=1e-12)


@pytest.mark.parametrize(
    "bad",
    [
        CarMeasurement(0.0, np.zeros(2), np.array([math.nan, 1.0])),
        CarMeasurement(0.0, np.zeros(2), np.array([math.inf, 1.0])),
        CarMeasurement(0.0, np.array([0.0, math.nan]), np.ones(2)),
        CarMeasurement(math.nan, np.zeros(2), np.ones(2)),
        CarMeasurement(0.0, np.zeros(2), np.ones(2), heading_rad=math.inf),
        CarMeasurement(0.0, np.zeros(3), np.ones(2)),
    ],
)
def test_non_finite_measurement_is_rejected_and_changes_nothing(bad):
    learner = BoundsLearner(CFG)
    learner.update(A)
    before = learner.bounds()
    with pytest.raises(PlanningError):
        learner.update(bad)
    assert learner.bounds() == before


@pytest.mark.parametrize(
    "changes",
    [
        {"window": 0},
        {"window": 2.5},
        {"beta_v": 1.5},
        {"beta_lo": -0.1},
        {"beta_hi": math.nan},
        {"v_max_m_s": 0.0},
        {"theta_lo_rad": 0.5, "theta_hi_rad": 0.4},
    ],
)
def test_invalid_config_is_rejected_naming_the_key(changes):
    with pytest.raises(ConfigKeyError, match=f"^bounds.{next(iter(changes))}"):
        check(BoundsConfig(**changes), "bounds")


def test_wrap_angle_maps_to_minus_pi_exclusive_plus_pi_inclusive():
    assert wrap_angle(math.pi) == pytest.approx(math.pi)
    assert wrap_angle(-math.pi) == pytest.approx(math.pi)
    assert wrap_angle(3.0 * math.pi / 2.0) == pytest.approx(-math.pi / 2.0)
    assert wrap_angle(-6.0) == pytest.approx(2.0 * math.pi - 6.0)
