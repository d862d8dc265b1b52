"""Minimum-jerk reference (paper III-D) and the 10-state reference built from it.

A quintic per axis joins the quad's current position, velocity and acceleration to the point
``follow_height`` above the predicted car position at ``t + N*dt``, ending at the car's predicted
velocity and acceleration (``reference_end = "car"``) or at rest (``"paper"``: the paper sets the
terminal angles to zero). Tilt follows from acceleration and tilt rate from jerk (DESIGN.md §2,
``ddx = g*theta``, ``ddy = -g*phi``).
"""

from __future__ import annotations

import numpy as np

from planner.errors import PlanningError
from planner.types import IDPHI, IDTH, IPHI, ITH, IVX, IVY, IVZ, IX, IY, IZ, N_STATES


def quintic_coefficients(p0, v0, a0, pf, vf, af, duration_s: float) -> np.ndarray:
    """Coefficients ``c[0..5]`` (per column) of ``p(s) = sum c_i s^i`` meeting both boundary states.

    All arguments broadcast to the same shape (D,); the result is (6, D).
    """
    if not duration_s > 0.0:
        raise PlanningError(f"min-jerk duration must be positive, got {duration_s}")
    p0, v0, a0, pf, vf, af = (np.atleast_1d(np.asarray(v, dtype=float)) for v in (p0, v0, a0, pf, vf, af))
    t = duration_s
    t2, t3, t4, t5 = t * t, t**3, t**4, t**5
    c0, c1, c2 = p0, v0, 0.5 * a0
    # Closed form of the 3x3 solve for c3..c5 (standard minimum-jerk boundary value problem).
    dp = pf - (c0 + c1 * t + c2 * t2)
    dv = vf - (c1 + 2.0 * c2 * t)
    da = af - 2.0 * c2
    c3 = (10.0 * dp - 4.0 * dv * t + 0.5 * da * t2) / t3
    c4 = (-15.0 * dp + 7.0 * dv * t - da * t2) / t4
    c5 = (6.0 * dp - 3.0 * dv * t + 0.5 * da * t2) / t5
    return np.stack([c0, c1, c2, c3, c4, c5])


def evaluate_quintic(coeffs: np.ndarray, s: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Position, velocity, acceleration and jerk at times ``s`` (K,) -> each (K, D)."""
    c = coeffs
    s = np.asarray(s, dtype=float)[:, None]
    p = c[0] + s * (c[1] + s * (c[2] + s * (c[3] + s * (c[4] + s * c[5]))))
    v = c[1] + s * (2 * c[2] + s * (3 * c[3] + s * (4 * c[4] + s * 5 * c[5])))
    a = 2 * c[2] + s * (6 * c[3] + s * (12 * c[4] + s * 20 * c[5]))
    j = 6 * c[3] + s * (24 * c[4] + s * 60 * c[5])
    return p, v, a, j


def min_jerk_reference(
    x0: np.ndarray,
    end_p_m: np.ndarray,
    end_v_m_s: np.ndarray,
    end_a_m_s2: np.ndarray,
    horizon: int,
    dt_s: float,
    g_m_s2: float,
) -> np.ndarray:
    """The (N+1, 10) reference from the quad state ``x0`` to the 3-D end state at ``N*dt``.

    The quad's current acceleration is read from its tilt (``g*theta``, ``-g*phi``); vertical
    acceleration starts at zero (the model's thrust is an input, not a state).
    """
    x0 = np.asarray(x0, dtype=float)
    if x0.shape != (N_STATES,) or not np.all(np.isfinite(x0)):
        raise PlanningError(f"x0 must be 10 finite values, got shape {x0.shape}")
    if horizon < 1:
        raise PlanningError(f"horizon must be >= 1, got {horizon}")
    p0 = x0[[IX, IY, IZ]]
    v0 = x0[[IVX, IVY, IVZ]]
    a0 = np.array([g_m_s2 * x0[ITH], -g_m_s2 * x0[IPHI], 0.0])
    coeffs = quintic_coefficients(p0, v0, a0, end_p_m, end_v_m_s, end_a_m_s2, horizon * dt_s)
    s = np.arange(horizon + 1) * dt_s
    p, v, a, j = evaluate_quintic(coeffs, s)
    ref = np.empty((horizon + 1, N_STATES))
    ref[:, IX], ref[:, IY], ref[:, IZ] = p[:, 0], p[:, 1], p[:, 2]
    ref[:, IVX], ref[:, IVY], ref[:, IVZ] = v[:, 0], v[:, 1], v[:, 2]
    ref[:, ITH] = a[:, 0] / g_m_s2
    ref[:, IDTH] = j[:, 0] / g_m_s2
    ref[:, IPHI] = -a[:, 1] / g_m_s2
    ref[:, IDPHI] = -j[:, 1] / g_m_s2
    return ref
