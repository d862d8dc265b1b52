"""Minimum-jerk reference (paper III-D) and the 10-state reference built from it.

A quintic per axis joins the quad's current position, velocity and acceleration to the point
``follow_height`` above the predicted car position at ``t + N*dt``, ending at the car's predicted
velocity and acceleration (``reference_end = "car"``) or at rest (``"paper"``: the paper sets the
terminal angles to zero). Tilt follows from acceleration and tilt rate from jerk (DESIGN.md §2,
``ddx = g*theta``, ``ddy = -g*phi``).
"""

from __future__ import annotations

import functools
import math

import numpy as np
from numpy.typing import ArrayLike

from planner.errors import PlanningError
from planner.types import IDPHI, IDTH, IPHI, ITH, IVX, IVY, IVZ, IX, IY, IZ, N_STATES

# The reference's columns of (x, y, z), (vx, vy, vz), (theta, phi) and their rates: every 4th
# column in the paper's order, so plain slices (fancy indexing costs more than the copies).
_POS, _VEL = slice(IX, IZ + 1, 4), slice(IVX, IVZ + 1, 4)
_TILT, _TILT_RATE = slice(ITH, IPHI + 1, 4), slice(IDTH, IDPHI + 1, 4)
if ((IY - IX, IZ - IY, IVY - IVX, IVZ - IVY, IPHI - ITH, IDPHI - IDTH) != (4,) * 6
        or (IX, IVX, ITH, IDTH) != (0, 1, 2, 3)):  # pragma: no cover
    raise ImportError("planner.min_jerk: the state order changed, the reference's column slices are wrong")


def quintic_coefficients(
    p0: ArrayLike, v0: ArrayLike, a0: ArrayLike, pf: ArrayLike, vf: ArrayLike, af: ArrayLike, duration_s: float
) -> np.ndarray:
    """Coefficients ``c[0..5]`` (per column) of ``p(s) = sum c_i s^i`` meeting both boundary states.

    All arguments broadcast to the same shape (D,); the result is (6, D).
    """
    if not duration_s > 0.0:
        raise PlanningError(f"min-jerk duration must be positive, got {duration_s}")
    p0_, v0_, a0_, pf_, vf_, af_ = (np.atleast_1d(np.asarray(v, dtype=float)) for v in (p0, v0, a0, pf, vf, af))
    t = duration_s
    t2, t3, t4, t5 = t * t, t**3, t**4, t**5
    c0, c1, c2 = p0_, v0_, 0.5 * a0_
    # Closed form of the 3x3 solve for c3..c5 (standard minimum-jerk boundary value problem).
    dp = pf_ - (c0 + c1 * t + c2 * t2)
    dv = vf_ - (c1 + 2.0 * c2 * t)
    da = af_ - 2.0 * c2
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


class MinJerkBasis:
    """Precomputed linear map from boundary states to the sampled quintic, for a fixed horizon.

    The quintic is linear in its boundary values, so ``[p, v, a, j]`` at the N+1 knots are one
    (4(N+1), 6) matrix times ``[p0, v0, a0, pf, vf, af]`` per axis: the planner's hot path pays
    one small matrix product per cycle instead of solving and evaluating polynomials.

    ``duration_s`` (default ``horizon * dt_s``) is the quintic's length: a shorter one reaches the
    end state at ``duration_s`` and the knots after it hold that state (its p, v, a with zero
    jerk; `Planner` samples only offsets that end at zero, issue 11 ``reference_converge_s``); a
    longer one is sampled over the horizon only (its end lies beyond it).
    """

    def __init__(self, horizon: int, dt_s: float, duration_s: float | None = None):
        if horizon < 1:
            raise PlanningError(f"horizon must be >= 1, got {horizon}")
        self.horizon = horizon
        self.dt_s = dt_s
        duration = horizon * dt_s if duration_s is None else duration_s
        if not 0.0 < duration:
            raise PlanningError(f"min-jerk duration must be positive, got {duration}")
        self.duration_s = duration
        s = np.arange(horizon + 1) * dt_s
        basis = np.empty((4 * (horizon + 1), 6))
        for i in range(6):
            p0, v0, a0, pf, vf, af = (1.0 if k == i else 0.0 for k in range(6))
            c = quintic_coefficients(p0, v0, a0, pf, vf, af, duration)
            basis[:, i] = np.concatenate(evaluate_quintic(c, s))[:, 0]
        after = s > duration * (1.0 + 1e-9)  # knots past the quintic's end: hold the end state
        if after.any():
            k = horizon + 1
            for block in range(4):
                rows = basis[block * k : (block + 1) * k]
                rows[after] = 0.0
                if block < 3:  # p, v, a = the end's (columns 3..5 of [p0, v0, a0, pf, vf, af])
                    rows[after, 3 + block] = 1.0
        self._basis = basis

    def sample(self, start: np.ndarray, end: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """``start``/``end`` are (3, D) stacks of (p, v, a); returns p, v, a, j each (N+1, D)."""
        return split_samples(self.samples(np.concatenate([start, end])))

    def samples(self, boundary: np.ndarray) -> np.ndarray:
        """``[p; v; a; j]`` stacked, (4(N+1), D), from the (6, D) stack ``[p0, v0, a0, pf, vf, af]``."""
        out: np.ndarray = self._basis @ boundary
        return out


def split_samples(samples: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """`MinJerkBasis.samples`' ``[p; v; a; j]`` stack (4(N+1), D) as its four (N+1, D) views."""
    k = samples.shape[0] // 4
    return samples[:k], samples[k : 2 * k], samples[2 * k : 3 * k], samples[3 * k :]


def reference_from_samples(p: np.ndarray, v: np.ndarray, a: np.ndarray, j: np.ndarray, g_m_s2: float) -> np.ndarray:
    """The (N+1, 10) state reference from sampled 3-D position, velocity, acceleration, jerk."""
    # Four block writes instead of fourteen column writes (issue 11: time): -a / g is a / (-g) exactly.
    ref = np.empty((p.shape[0], N_STATES))
    ref[:, _POS] = p[:, :3]
    ref[:, _VEL] = v[:, :3]
    g = np.array([g_m_s2, -g_m_s2])
    ref[:, _TILT] = a[:, :2] / g
    ref[:, _TILT_RATE] = j[:, :2] / g
    return ref


def reference_from_stacked(samples: np.ndarray, g_m_s2: float) -> np.ndarray:
    """`reference_from_samples` of `MinJerkBasis.samples`' ``[p; v; a; j]`` (4(N+1), 3): the same
    values from one division (issue 11: time). Read as (N+1, axis, [p, v, a, j]) the stack is the
    paper's state order ``[x, vx, theta, dtheta, y, vy, phi, dphi, z, vz]`` (plus z's a and j, dropped):
    divided by ``[[1, 1, g, g], [1, 1, -g, -g], [1, 1, 1, 1]]`` (x / 1 is x) it is the reference."""
    k = samples.shape[0] // 4
    out = np.empty((k, 3, 4))
    np.divide(samples.reshape(4, k, 3).transpose(1, 2, 0), _divisor(g_m_s2), out=out)
    return out.reshape(k, 12)[:, :N_STATES].copy()


@functools.lru_cache(maxsize=4)
def _divisor(g_m_s2: float) -> np.ndarray:
    d = np.ones((3, 4))
    d[0, 2:] = g_m_s2
    d[1, 2:] = -g_m_s2
    d.flags.writeable = False
    return d


def quad_boundary_state(x0: np.ndarray, g_m_s2: float) -> np.ndarray:
    """(3, 3) stack of the quad's position, velocity and acceleration (read from its tilt)."""
    x0 = np.asarray(x0, dtype=float)
    x = x0.tolist() if x0.shape == (N_STATES,) else []  # Python floats (issue 11: time; the same products)
    if not x or not all(map(math.isfinite, x)):
        raise PlanningError(f"x0 must be 10 finite values, got shape {x0.shape}")
    return np.array(
        [
            [x[IX], x[IY], x[IZ]],
            [x[IVX], x[IVY], x[IVZ]],
            [g_m_s2 * x[ITH], -g_m_s2 * x[IPHI], 0.0],
        ]
    )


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
    if horizon < 1:
        raise PlanningError(f"horizon must be >= 1, got {horizon}")
    start = quad_boundary_state(x0, g_m_s2)
    coeffs = quintic_coefficients(start[0], start[1], start[2], end_p_m, end_v_m_s, end_a_m_s2, horizon * dt_s)
    p, v, a, j = evaluate_quintic(coeffs, np.arange(horizon + 1) * dt_s)
    return reference_from_samples(p, v, a, j, g_m_s2)
