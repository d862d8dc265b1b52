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

if (IY - IX, IZ - IY, IVY - IVX, IVZ - IVY) != (4,) * 4:  # pragma: no cover
    raise ImportError("planner.setpoint: the state order changed, the knots' x/y/z strides are wrong")


@dataclass(frozen=True)
class PlanSample:
    """The plan at one instant, local ENU."""

    t_s: float
    p_m: np.ndarray  # (3,)
    v_m_s: np.ndarray  # (3,)
    a_m_s2: np.ndarray  # (3,)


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
    # Only the knots used, as Python floats (issue 10: time; 50 Hz in every flight and simulation):
    # each value takes the same floating-point operations as the whole-plan arrays did.
    h = plan.dt_s
    k, s = _knot(plan, t_s)
    x0, x1 = plan.states[k].tolist(), plan.states[k + 1].tolist()
    acc0, acc1 = _accel(plan, k, x0, mass_kg, g_m_s2), _accel(plan, k + 1, x1, mass_kg, g_m_s2)
    p = _hermite3(x0, x0[IVX::4], x1, x1[IVX::4], h, s, IX)
    v = _hermite3(x0, acc0, x1, acc1, h, s, IVX)
    if accel_lead_s != 0.0:
        k, s = _knot(plan, t_s + accel_lead_s)
        acc0 = _accel(plan, k, plan.states[k].tolist(), mass_kg, g_m_s2)
        acc1 = _accel(plan, k + 1, plan.states[k + 1].tolist(), mass_kg, g_m_s2)
    a = [(1.0 - s) * acc0[0] + s * acc1[0], (1.0 - s) * acc0[1] + s * acc1[1], acc0[2]]
    return PlanSample(t_s=t_s, p_m=np.array(p), v_m_s=np.array(v), a_m_s2=np.array(a))


def _accel(plan: PlanResult, i: int, x: list[float], mass_kg: float, g_m_s2: float) -> list[float]:
    """The planned acceleration at knot ``i`` (state ``x``): ``g*theta``, ``-g*phi`` and ``Tz/m - g``
    of the step it starts (the last knot: of the last step)."""
    tz = float(plan.inputs[min(i, plan.inputs.shape[0] - 1), 2])
    return [g_m_s2 * x[ITH], -g_m_s2 * x[IPHI], tz / mass_kg - g_m_s2]


def _hermite3(y0: list[float], m0: list[float], y1: list[float], m1: list[float], h: float, s: float,
              first: int) -> list[float]:
    """Cubic Hermite on [0, h] at fraction ``s`` in [0, 1] of the x, y, z components of ``y0``/``y1``
    (the states ``first``, ``first + 4``, ``first + 8``: the paper's order) with slopes ``m0``/``m1``."""
    s2, s3 = s * s, s * s * s
    c0, c1, c2, c3 = 2 * s3 - 3 * s2 + 1, (s3 - 2 * s2 + s) * h, -2 * s3 + 3 * s2, (s3 - s2) * h
    return [c0 * y0[first + 4 * i] + c1 * m0[i] + c2 * y1[first + 4 * i] + c3 * m1[i] for i in range(3)]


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
