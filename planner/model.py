"""The paper's quadrotor model (section III-A) and its exact zero-order-hold discretisation.

State ``X = [x, vx, theta, dtheta, y, vy, phi, dphi, z, vz]``, input ``U = [theta_cmd, phi_cmd,
Tz]``, ``dX/dt = A X + B U + G``. Signs as DESIGN.md §2: ``ddx = g*theta``, ``ddy = -g*phi``,
``dd_angle = -b0*angle - b1*d_angle + a*cmd`` with ``a > 0``, ``ddz = Tz/m - g``; optionally a
horizontal linear drag ``- drag_1_s * v`` on ``ddx``, ``ddy`` (`QuadModelConfig.drag_1_s`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.linalg import expm

from planner.config import QuadModelConfig
from planner.errors import PlanningError
from planner.types import IDPHI, IDTH, IPHI, ITH, IVX, IVY, IVZ, IX, IY, IZ, N_INPUTS, N_STATES


def continuous_model(cfg: QuadModelConfig) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Continuous-time ``(A, B, G)`` of the paper's model, shapes (10,10), (10,3), (10,)."""
    for name, loop in (("pitch", cfg.pitch), ("roll", cfg.roll)):
        if not (loop.a > 0.0 and loop.b0 > 0.0 and loop.b1 > 0.0):
            raise PlanningError(f"model.{name}: a, b0, b1 must be positive (got {loop})")
    if not (cfg.mass_kg > 0.0 and cfg.g_m_s2 > 0.0):
        raise PlanningError("model: mass_kg and g_m_s2 must be positive")
    g = cfg.g_m_s2
    a = np.zeros((N_STATES, N_STATES))
    b = np.zeros((N_STATES, N_INPUTS))
    a[IX, IVX] = 1.0
    a[IVX, ITH] = g
    a[IVX, IVX] = -cfg.drag_1_s
    a[ITH, IDTH] = 1.0
    a[IDTH, ITH] = -cfg.pitch.b0
    a[IDTH, IDTH] = -cfg.pitch.b1
    a[IY, IVY] = 1.0
    a[IVY, IPHI] = -g
    a[IVY, IVY] = -cfg.drag_1_s
    a[IPHI, IDPHI] = 1.0
    a[IDPHI, IPHI] = -cfg.roll.b0
    a[IDPHI, IDPHI] = -cfg.roll.b1
    a[IZ, IVZ] = 1.0
    b[IDTH, 0] = cfg.pitch.a
    b[IDPHI, 1] = cfg.roll.a
    b[IVZ, 2] = 1.0 / cfg.mass_kg
    gvec = np.zeros(N_STATES)
    gvec[IVZ] = -g
    return a, b, gvec


def discretize(a: np.ndarray, b: np.ndarray, g: np.ndarray, dt_s: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Exact ZOH of ``dX/dt = A X + B U + G``: ``X+ = A_T X + B_T U + G_T``.

    One matrix exponential of the block matrix ``[[A, B, G], [0, 0, 0]] * dt`` gives all three
    (the paper's ``A_T = e^{A dt}``, ``B_T = int e^{A s} ds B``, ``G_T = int e^{A s} ds G``).
    """
    if not dt_s > 0.0:
        raise PlanningError(f"dt_s must be positive, got {dt_s}")
    a = np.asarray(a, dtype=float)
    b = np.asarray(b, dtype=float)
    g = np.asarray(g, dtype=float).reshape(-1)
    n, m = a.shape[0], b.shape[1]
    if a.shape != (n, n) or b.shape[0] != n or g.shape != (n,):
        raise PlanningError(f"discretize: inconsistent shapes A{a.shape} B{b.shape} G{g.shape}")
    block = np.zeros((n + m + 1, n + m + 1))
    block[:n, :n] = a
    block[:n, n : n + m] = b
    block[:n, n + m] = g
    e = expm(block * dt_s)
    return e[:n, :n].copy(), e[:n, n : n + m].copy(), e[:n, n + m].copy()


@dataclass(frozen=True)
class DiscreteModel:
    """``X+ = A X + B U + c`` at step ``dt_s``, with the hover input ``u_hover``."""

    dt_s: float
    a: np.ndarray
    b: np.ndarray
    c: np.ndarray
    u_hover: np.ndarray
    g_m_s2: float

    def step(self, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        x_next: np.ndarray = self.a @ x + self.b @ u + self.c
        return x_next


def discrete_model(cfg: QuadModelConfig, dt_s: float) -> DiscreteModel:
    a, b, g = continuous_model(cfg)
    ad, bd, cd = discretize(a, b, g, dt_s)
    u_hover = np.array([0.0, 0.0, cfg.mass_kg * cfg.g_m_s2])
    return DiscreteModel(dt_s=dt_s, a=ad, b=bd, c=cd, u_hover=u_hover, g_m_s2=cfg.g_m_s2)
