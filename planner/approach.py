"""The approach reference: far from the car, close in at bounded speed, acceleration and jerk (issue 9).

The paper's reference (III-D) is a minimum-jerk path to the car's predicted position ``N*dt``
ahead: from metres away that asks for metres in 0.8 s, far beyond what an autopilot's own
limits let it fly, and the MPC, whose horizon is too short to see the braking distance, chases
it at full tilt and overshoots. Beyond ``approach.distance_m`` the horizontal reference is
instead the car's predicted trajectory plus a relative state that closes the gap the way
ArduCopter's shaper does: relative speed toward the car at most
``min(approach.speed_m_s, sqrt(2 a_b d))`` (``a_b = approach.accel_fraction * accel_max``, so it
can brake within the distance left, with room for the autopilot's lag), reached with the
relative acceleration's change limited by the autopilot's jerk, total speed and acceleration
inside the autopilot's limits (``planner.autopilot``). It meets the near-car reference where
``d`` is small: the switch back is continuous in position and velocity.
"""

from __future__ import annotations

import math

import numpy as np

from planner.config import PlannerConfig
from planner.types import ITH, IPHI, IVX, IVY, IX, IY, CarPrediction


def _clip(v: np.ndarray, m: float) -> np.ndarray:
    n = float(np.hypot(v[0], v[1]))
    return v * (m / n) if n > m > 0.0 else v


def approach_xy(cfg: PlannerConfig, x0: np.ndarray, prediction: CarPrediction
                ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Horizontal p, v, a, j (each (N+1, 2)) of the approach from ``x0`` to the predicted car."""
    n, dt, g = cfg.mpc.horizon, cfg.mpc.dt_s, cfg.model.g_m_s2
    lim, ap = cfg.autopilot, cfg.approach
    a_max = lim.accel_max_m_s2
    a_b = ap.accel_fraction * a_max
    # Gain of the relative velocity loop, as ArduCopter's shaper: jerk / acceleration.
    k_v = lim.jerk_max_m_s3 / a_max
    cp = np.asarray(prediction.p_m, dtype=float)
    cv = np.asarray(prediction.v_m_s, dtype=float)
    ca = np.asarray(prediction.a_m_s2, dtype=float)
    r = np.array([x0[IX], x0[IY]]) - cp[0]
    w = np.array([x0[IVX], x0[IVY]]) - cv[0]
    a_q = np.array([g * x0[ITH], -g * x0[IPHI]])
    p = np.empty((n + 1, 2))
    v = np.empty((n + 1, 2))
    a = np.empty((n + 1, 2))
    p[0], v[0], a[0] = cp[0] + r, cv[0] + w, a_q
    for k in range(n):
        d = float(np.hypot(r[0], r[1]))
        # Relative speed toward the car: sqrt profile (brakes within d at a_b), linear near 0.
        lin = a_b / (k_v * k_v)
        speed = math.sqrt(2.0 * a_b * (d - 0.5 * lin)) if d > lin else k_v * d
        speed = min(speed, ap.speed_m_s)
        w_des = -r / d * speed if d > 1e-9 else np.zeros(2)
        # Never faster than the autopilot's speed limit over ground.
        w_des = _clip(cv[k + 1] + w_des, lim.speed_max_m_s) - cv[k + 1]
        a_des = ca[k] + _clip((w_des - w) * k_v, a_max)
        a_des = _clip(a_des, a_max)
        a_new = a[k] + _clip(a_des - a[k], lim.jerk_max_m_s3 * dt)
        a_rel = a_new - ca[k]
        r = r + w * dt + 0.5 * a_rel * dt * dt
        w = w + a_rel * dt
        a[k + 1] = a_new
        p[k + 1] = cp[k + 1] + r
        v[k + 1] = cv[k + 1] + w
    j = np.vstack([np.diff(a, axis=0) / dt, np.zeros((1, 2))])
    return p, v, a, j


def far_from_car(cfg: PlannerConfig, x0: np.ndarray, prediction: CarPrediction) -> bool:
    """True when the quad is farther than ``approach.distance_m`` from the car (horizontally)."""
    c = prediction.p_m[0]
    return math.hypot(x0[IX] - c[0], x0[IY] - c[1]) > cfg.approach.distance_m
