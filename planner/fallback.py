"""Plans to fly when the QP fails or is late (DESIGN.md §3): never a NaN, never silence.

In order: the previous plan shifted to now; the terminal controller of the paper's Lemma 2
(steer straight at the car with the largest admissible tilt, hover thrust); hold position.
"""

from __future__ import annotations

import math

import numpy as np

from planner.model import DiscreteModel
from planner.types import IDPHI, IDTH, IPHI, ITH, IVX, IVY, IVZ, IX, IY, IZ, N_INPUTS, N_STATES, PlanResult

_IPOS = np.array([IX, IY])
_ITILT_CMD = np.array([0, 1])  # the two tilt-command inputs


def shifted_plan(
    previous: PlanResult, t_s: float, horizon: int, u_hover: np.ndarray
) -> tuple[np.ndarray, np.ndarray] | None:
    """The previous plan from ``t_s`` on, padded with its last input; None when too old.

    The shift is the whole number of steps since the previous plan started; states beyond its
    end coast at the last state's velocity, level, under hover input.
    """
    steps = int(round((t_s - previous.t0_s) / previous.dt_s))
    if steps < 0 or steps >= horizon or previous.states.shape[0] != horizon + 1:
        return None
    states = np.empty_like(previous.states)
    inputs = np.empty_like(previous.inputs)
    states[: horizon + 1 - steps] = previous.states[steps:]
    inputs[: horizon - steps] = previous.inputs[steps:]
    # Pad: keep the last state's position and velocity coasting, tilt to zero (hover input).
    last = previous.states[-1]
    for i in range(horizon + 1 - steps, horizon + 1):
        dt = (i - (horizon - steps)) * previous.dt_s
        x = last.copy()
        x[IX] += last[IVX] * dt
        x[IY] += last[IVY] * dt
        x[IZ] += last[IVZ] * dt
        x[[ITH, IDTH, IPHI, IDPHI]] = 0.0
        states[i] = x
    inputs[horizon - steps :] = u_hover
    return states, inputs


def terminal_controller_input(
    model: DiscreteModel, x: np.ndarray, car_p_m: np.ndarray, tilt_cmd_max_rad: float
) -> np.ndarray:
    """Lemma 2's ``U_f``: tilt commands that move the quad straight at the car, hover thrust.

    With ``B_dag`` the 2x2 map from tilt commands to the one-step horizontal displacement, pick
    ``u = B_dag^-1 (lam*d - w)`` with ``d`` the unit direction to the car, ``w`` the drift
    ``[(A - I) x]_xy``, and the largest ``lam`` keeping ``|u| <= tilt_cmd_max``. Unlike the
    paper's plain supremum, ``lam`` is also capped at the one-step distance from which the quad
    can still brake at half its tilt authority (``dt * sqrt(2 a_brake d)``): the supremum makes a
    second-order vehicle overshoot a close target and oscillate. The paper's zero thrust would
    be free fall; we hold hover thrust (zero vertical change).
    """
    b_dag = model.b[np.ix_(_IPOS, _ITILT_CMD)]
    drift = (model.a @ x - x)[_IPOS]
    to_car = np.asarray(car_p_m, dtype=float) - x[_IPOS]
    dist = float(np.hypot(*to_car))
    u = np.zeros(N_INPUTS)
    u[2] = model.u_hover[2]
    if dist < 1e-9:
        direction = np.zeros(2)
        lam_cap = 0.0
    else:
        direction = to_car / dist
        a_brake = 0.5 * model.g_m_s2 * np.tan(tilt_cmd_max_rad)
        lam_cap = min(dist, model.dt_s * np.sqrt(2.0 * a_brake * dist))
    inv = np.linalg.inv(b_dag)
    base = -inv @ drift  # u at lam = 0
    slope = inv @ direction  # du/dlam
    lam_hi = lam_cap
    for i in range(2):
        if abs(slope[i]) > 1e-12:
            bounds = sorted(((-tilt_cmd_max_rad - base[i]) / slope[i], (tilt_cmd_max_rad - base[i]) / slope[i]))
            lam_hi = min(lam_hi, bounds[1])
    lam = max(0.0, lam_hi)
    u[:2] = np.clip(base + lam * slope, -tilt_cmd_max_rad, tilt_cmd_max_rad)
    return u


def terminal_plan(
    model: DiscreteModel, x0: np.ndarray, car_p_m: np.ndarray, horizon: int, tilt_cmd_max_rad: float
) -> tuple[np.ndarray, np.ndarray]:
    """Roll the model out for ``horizon`` steps under the terminal controller."""
    states = np.empty((horizon + 1, N_STATES))
    inputs = np.empty((horizon, N_INPUTS))
    states[0] = x0
    for k in range(horizon):
        inputs[k] = terminal_controller_input(model, states[k], car_p_m, tilt_cmd_max_rad)
        states[k + 1] = model.step(states[k], inputs[k])
    return states, inputs


def hold_plan(model: DiscreteModel, x0: np.ndarray, horizon: int) -> tuple[np.ndarray, np.ndarray]:
    """Hold the current position: every state at x0's position, at rest and level."""
    hold = np.zeros(N_STATES)
    hold[[IX, IY, IZ]] = x0[[IX, IY, IZ]]
    states = np.tile(hold, (horizon + 1, 1))
    inputs = np.tile(model.u_hover, (horizon, 1))
    return states, inputs


def finite(a: np.ndarray) -> bool:
    """Every value of the float array ``a`` finite: a finite sum says so in one reduction (issue 11:
    time; NaN or inf anywhere makes it non-finite), else the elementwise test (the sum may overflow).
    Only a non-finite or huge ``a`` gets there, and numpy's overflow or invalid-value warning of the sum with it."""
    return math.isfinite(np.add.reduce(a, axis=None)) or bool(np.isfinite(a).all())


def all_finite(*arrays: np.ndarray) -> bool:
    return all(a is not None and finite(a) for a in arrays)

