"""The car's speed and slip bounds learned from a window of samples (paper III-D, "Updating B_v").

DESIGN.md §3 makes the paper precise: the slip angle is ``delta = wrap(atan2(vy, vx) - psi)``
(the paper's ``arcsin`` of a ratio loses the quadrant), samples too slow to have a direction
are skipped, and the learned bounds are kept ordered.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

import numpy as np

from planner.config import BoundsConfig
from planner.errors import PlanningError
from planner.types import CarMeasurement


def wrap_angle(a: float) -> float:
    """Wrap an angle to (-pi, pi] (DESIGN.md §2).

    The planner may not import ``link.frames``, so it keeps its own copy of the rule.

    Parameters
    ----------
    a : float
        Angle, rad.

    Returns
    -------
    float
        The same direction in (-pi, pi], rad.
    """
    w = math.fmod(a + math.pi, 2.0 * math.pi)
    if w <= 0.0:
        w += 2.0 * math.pi
    return w - math.pi


def check_car_measurement(car: CarMeasurement) -> tuple[np.ndarray, np.ndarray]:
    """Validate a car measurement at the planner's boundary.

    Parameters
    ----------
    car : CarMeasurement
        ``t_s``, ``p_m`` (2,) and ``v_m_s`` (2,) must be finite; ``heading_rad`` and
        ``yaw_rate_rad_s`` finite or NaN ("unknown"), never infinite.

    Returns
    -------
    (p_m, v_m_s) : tuple of np.ndarray
        Float copies of position (m) and velocity (m/s), shape (2,).

    Raises
    ------
    PlanningError
        On a wrong shape or a non-finite value, naming the field.
    """
    if not isinstance(car, CarMeasurement):
        raise PlanningError(f"expected a CarMeasurement, got {type(car).__name__}")
    if not math.isfinite(car.t_s):
        raise PlanningError(f"car measurement t_s must be finite, got {car.t_s!r}")
    p, v = np.array(car.p_m, dtype=float), np.array(car.v_m_s, dtype=float)
    for name, arr in (("p_m", p), ("v_m_s", v)):
        if arr.shape != (2,):
            raise PlanningError(f"car measurement {name} must have shape (2,), got {arr.shape}")
        x, y = arr.tolist()  # two Python floats: math.isfinite beats np.isfinite on a 2-vector (issue 11)
        if not (math.isfinite(x) and math.isfinite(y)):
            raise PlanningError(f"car measurement {name} must be finite, got {arr.tolist()}")
    for name, value in (("heading_rad", float(car.heading_rad)), ("yaw_rate_rad_s", float(car.yaw_rate_rad_s))):
        if math.isinf(value):
            raise PlanningError(f"car measurement {name} must be finite or NaN, got {value!r}")
    return p, v


@dataclass(frozen=True)
class CarBounds:
    """The learned bounds B_v: speed bound and slip interval.

    ``v_bar_m_s`` is the paper's v-bar (m/s), ``delta_lo_rad <= delta_hi_rad`` its slip bounds
    (rad, relative to the car's heading), ``samples`` how many window samples they rest on
    (0: the priors).
    """

    v_bar_m_s: float
    delta_lo_rad: float
    delta_hi_rad: float
    samples: int


class BoundsLearner:
    """Learn the car's bounds from the last L accepted samples (paper III-D, "Updating B_v").

    Parameters
    ----------
    cfg : BoundsConfig
        Window L (``window >= 1``), weights ``beta_v, beta_lo, beta_hi`` in [0, 1], priors
        ``v_max_m_s > 0`` (V-bar) and ``theta_lo_rad <= theta_hi_rad`` (Theta), and
        ``min_speed_m_s``: slower samples have no direction and are skipped.

    ``cfg`` is a checked config (`companion.config.check`).
    """

    def __init__(self, cfg: BoundsConfig) -> None:
        self._cfg = cfg
        self._speeds_m_s: deque[float] = deque(maxlen=cfg.window)
        self._slips_rad: deque[float] = deque(maxlen=cfg.window)

    def update(self, car: CarMeasurement) -> None:
        """Add one sample: speed ``|v|`` and slip ``wrap(atan2(vy, vx) - heading)``.

        A sample slower than ``min_speed_m_s`` is skipped (its direction is noise). With an
        unknown heading (NaN) the slip is 0: the heading is taken to be the velocity direction.
        The oldest sample leaves once L samples are held.

        Raises
        ------
        PlanningError
            On a non-finite or mis-shaped measurement; the window is then unchanged.
        """
        _, v = check_car_measurement(car)
        speed = float(math.hypot(v[0], v[1]))
        if speed < self._cfg.min_speed_m_s:
            return
        if math.isnan(car.heading_rad):
            slip = 0.0
        else:
            slip = wrap_angle(math.atan2(v[1], v[0]) - car.heading_rad)
        self._speeds_m_s.append(speed)
        self._slips_rad.append(slip)

    def bounds(self) -> CarBounds:
        """The paper's bounds from the window means.

        ``v~`` is the arithmetic mean speed; ``delta~`` the circular mean of the slips,
        ``atan2(mean sin, mean cos)``, so a window straddling +-pi does not average to 0. Then
        ``v_bar = V(1-beta_v) + beta_v v~``, ``delta_lo = Theta_lo(1-beta_lo) + beta_lo delta~``,
        ``delta_hi = Theta_hi(1-beta_hi) + beta_hi delta~``; if unequal weights cross the slip
        bounds (``delta_lo > delta_hi``) both become their mean. With no accepted sample the
        priors ``(V, Theta_lo, Theta_hi)`` are returned.

        Returns
        -------
        CarBounds
        """
        cfg = self._cfg
        n = len(self._speeds_m_s)
        if n == 0:
            return CarBounds(cfg.v_max_m_s, cfg.theta_lo_rad, cfg.theta_hi_rad, 0)
        v_mean = float(np.mean(self._speeds_m_s))
        slips = np.asarray(self._slips_rad)
        delta_mean = math.atan2(float(np.mean(np.sin(slips))), float(np.mean(np.cos(slips))))
        v_bar = cfg.v_max_m_s * (1.0 - cfg.beta_v) + cfg.beta_v * v_mean
        lo = cfg.theta_lo_rad * (1.0 - cfg.beta_lo) + cfg.beta_lo * delta_mean
        hi = cfg.theta_hi_rad * (1.0 - cfg.beta_hi) + cfg.beta_hi * delta_mean
        if lo > hi:
            lo = hi = 0.5 * (lo + hi)
        return CarBounds(v_bar, lo, hi, n)
