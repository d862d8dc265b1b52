"""Sampling a plan between its knots: the setpoint streamed at >= 20 Hz (DESIGN.md §3).

Position and velocity come from cubic Hermite interpolation of the plan's knots (position with
velocity slopes, velocity with acceleration slopes), acceleration from the planned tilt
(``g*theta``, ``-g*phi``) and thrust (``Tz/m - g``), held constant over each step as the model's
zero-order hold makes it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Sequence

import numpy as np

from planner.types import IPHI, ITH, IVX, IVY, IVZ, IX, IY, IZ, PlanResult


@dataclass(frozen=True)
class PlanSample:
    """The plan at one instant, local ENU."""

    t_s: float
    p_m: np.ndarray  # (3,)
    v_m_s: np.ndarray  # (3,)
    a_m_s2: np.ndarray  # (3,)


def _hermite(y0: np.ndarray, m0: np.ndarray, y1: np.ndarray, m1: np.ndarray, h: float, s: float) -> np.ndarray:
    """Cubic Hermite on [0, h] at fraction ``s`` in [0, 1]."""
    s2, s3 = s * s, s * s * s
    return (2 * s3 - 3 * s2 + 1) * y0 + (s3 - 2 * s2 + s) * h * m0 + (-2 * s3 + 3 * s2) * y1 + (s3 - s2) * h * m1


def _knot(plan: PlanResult, t_s: float) -> tuple[int, float]:
    """The step ``k`` holding ``t_s`` and the fraction ``s`` of it (clamped to the plan's span)."""
    n, h = plan.inputs.shape[0], plan.dt_s
    tau = min(max(t_s - plan.t0_s, 0.0), n * h)
    k = min(int(tau // h), n - 1)
    return k, (tau - k * h) / h


def sample_plan(plan: PlanResult, t_s: float, mass_kg: float, g_m_s2: float, accel_lead_s: float = 0.0) -> PlanSample:
    """The planned position, velocity and acceleration at ``t_s`` (clamped to the plan's span).

    ``accel_lead_s`` (``planner.setpoint_accel_lead_s``) samples the acceleration feed-forward
    that much later in the plan, for an autopilot whose acceleration responds to its setpoint
    that much late (its attitude loop); position and velocity stay at ``t_s``.
    """
    x = plan.states
    n = plan.inputs.shape[0]
    h = plan.dt_s
    k, s = _knot(plan, t_s)
    acc = np.empty((n + 1, 3))
    acc[:, 0] = g_m_s2 * x[:, ITH]
    acc[:, 1] = -g_m_s2 * x[:, IPHI]
    az = plan.inputs[:, 2] / mass_kg - g_m_s2
    acc[:n, 2] = az
    acc[n, 2] = az[-1]
    p0, p1 = x[k, [IX, IY, IZ]], x[k + 1, [IX, IY, IZ]]
    v0, v1 = x[k, [IVX, IVY, IVZ]], x[k + 1, [IVX, IVY, IVZ]]
    p = _hermite(p0, v0, p1, v1, h, s)
    v = _hermite(v0, acc[k], v1, acc[k + 1], h, s)
    if accel_lead_s != 0.0:
        k, s = _knot(plan, t_s + accel_lead_s)
    a = (1.0 - s) * acc[k] + s * acc[k + 1]
    a[2] = acc[k, 2]
    return PlanSample(t_s=t_s, p_m=p, v_m_s=v, a_m_s2=a)


def yaw_toward(
    quad_xy_m: Sequence[float] | np.ndarray, car_xy_m: Sequence[float] | np.ndarray, previous_yaw_rad: float,
    min_distance_m: float,
) -> float:
    """Yaw (ENU, from +x counter-clockwise) pointing from the quad at the car.

    Closer than ``min_distance_m`` the direction is dominated by noise (the quad is over the
    car), so ``previous_yaw_rad`` is kept.
    """
    dx = float(car_xy_m[0]) - float(quad_xy_m[0])
    dy = float(car_xy_m[1]) - float(quad_xy_m[1])
    if dx * dx + dy * dy < min_distance_m * min_distance_m or not (math.isfinite(dx) and math.isfinite(dy)):
        return previous_yaw_rad
    return math.atan2(dy, dx)
