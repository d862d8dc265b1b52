"""Values the planner takes and returns: frozen dataclasses, ENU, SI, units in names."""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass

import numpy as np

# Index of each state in the paper's order X = [x, vx, theta, dtheta, y, vy, phi, dphi, z, vz].
IX, IVX, ITH, IDTH, IY, IVY, IPHI, IDPHI, IZ, IVZ = range(10)
N_STATES = 10
N_INPUTS = 3  # U = [theta_cmd, phi_cmd, Tz]


@dataclass(frozen=True)
class CarMeasurement:
    """One car state as the planner sees it (local ENU).

    ``heading_rad`` is the car body's heading from +x counter-clockwise (NaN when unknown: the
    predictors then use the velocity direction); ``yaw_rate_rad_s`` NaN when not estimated.
    """

    t_s: float
    p_m: np.ndarray  # (2,) x East, y North
    v_m_s: np.ndarray  # (2,)
    heading_rad: float = math.nan
    yaw_rate_rad_s: float = math.nan


@dataclass(frozen=True)
class CarPrediction:
    """The car over the horizon, k = 0..N at ``t_s + k*dt_s``.

    ``p_m``, ``v_m_s``, ``a_m_s2`` are (N+1, 2). The end point ``p_m[-1]`` is what the
    reference aims at. ``centre_m``/``radius_m`` are the Chebyshev ball of the paper's set
    C_f (NaN for predictors that do not build it); ``bf_radius_m`` is V-bar*N*dt (Lemma 1).
    """

    t_s: float
    dt_s: float
    p_m: np.ndarray
    v_m_s: np.ndarray
    a_m_s2: np.ndarray
    bf_radius_m: float
    centre_m: np.ndarray
    radius_m: float


class PlanStatus(str, enum.Enum):
    OPTIMAL = "optimal"  # solved, no slack used: the state is in X_0 (Theorem 1)
    SOFT = "soft"  # solved, slack used: the hard problem was infeasible
    FALLBACK_SHIFTED = "fallback_shifted"  # solve failed or late: previous plan, one step on
    FALLBACK_TERMINAL = "fallback_terminal"  # no previous plan: Lemma 2's terminal controller
    HOLD = "hold"  # nothing else: hold position


@dataclass(frozen=True)
class PlanResult:
    """One planning cycle's outcome: never None, never NaN.

    ``states`` (N+1, 10) and ``inputs`` (N, 3) are the plan at ``t0_s + k*dt_s``.
    """

    t0_s: float
    dt_s: float
    status: PlanStatus
    hard_feasible: bool
    solve_time_s: float
    iterations: int
    states: np.ndarray
    inputs: np.ndarray
    reference: np.ndarray  # (N+1, 10)
    prediction: CarPrediction | None
    x0_from_plan: bool = False  # the solve started from the previous plan (False: no plan, or a reset: planner.x0_reset)
    # The follow offset (east, north, up) at each stage (planner/offset.py), (N+1, 3); None for a
    # hold. ``prediction`` stays the car's: the offset point is ``prediction.p_m + offset[:, :2]``.
    offset_enu_m: np.ndarray | None = None
