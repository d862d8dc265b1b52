"""The planning step's time budget and its failures: the companion's policy, not the planner's.

The planner is deterministic (it reads no clock, issue 10): the same inputs give the same plan on
a quiet or a loaded machine. Whether a plan came too late to fly is decided here, from the time
the companion measured on the run's clock (`companion.clock`): a step slower than
``planner.mpc.solver.time_budget_s`` flies the previous plan shifted to now instead (DESIGN.md §3),
and is counted. A `PlanningError` raised while planning is a counted fallback too (the shifted
plan, else hold where the vehicle is), never the end of the service.

The planner keeps its own chain of plans either way: the next solve starts from its own previous
plan, so a late cycle changes what is flown for one step, never the plans that follow.
"""

from __future__ import annotations

import logging
import re

import numpy as np

from planner.config import PlannerConfig
from planner.fallback import shifted_plan
from planner.types import IX, IY, IZ, N_INPUTS, N_STATES, PlanResult, PlanStatus

_log = logging.getLogger("companion")


def is_late(elapsed_s: float, budget_s: float) -> bool:
    """True when a planning step that took ``elapsed_s`` (s, run's clock) overran ``budget_s``
    (s; 0 = no budget, as in lock-step simulation)."""
    return budget_s > 0.0 and elapsed_s > budget_s


def fallback_plan(previous: PlanResult | None, t_s: float, x_vehicle: np.ndarray, u_hover: np.ndarray,
                  horizon: int, dt_s: float, late: PlanResult | None = None) -> PlanResult | None:
    """What to fly at ``t_s`` instead of a late or failed plan.

    ``previous`` (the plan flown so far) shifted to ``t_s`` (`planner.fallback.shifted_plan`);
    without one (or when it has run out), the ``late`` plan itself if there is one (late, but the
    freshest plan there is); else a hold at ``x_vehicle``'s position (paper order, ENU, m).
    The result's solve time and iterations are the late plan's (0 after a failure).
    """
    solve_s = late.solve_time_s if late is not None else 0.0
    iterations = late.iterations if late is not None else 0
    shifted = shifted_plan(previous, t_s, horizon, u_hover) if previous is not None else None
    if previous is not None and shifted is not None and all(np.all(np.isfinite(a)) for a in shifted):
        states, inputs = shifted
        reference = late.reference if late is not None else previous.reference
        prediction = late.prediction if late is not None else previous.prediction
        return PlanResult(t_s, dt_s, PlanStatus.FALLBACK_SHIFTED, False, solve_s, iterations, states, inputs,
                          reference, prediction)
    if late is not None:
        return late
    x = np.asarray(x_vehicle, dtype=float)
    if x.shape != (N_STATES,) or not np.all(np.isfinite(x[[IX, IY, IZ]])):
        return None  # nothing finite to hold at: the loop streams its latched hold point
    hold = np.zeros(N_STATES)
    hold[[IX, IY, IZ]] = x[[IX, IY, IZ]]
    states = np.tile(hold, (horizon + 1, 1))
    inputs = np.tile(np.asarray(u_hover, dtype=float).reshape(N_INPUTS), (horizon, 1))
    return PlanResult(t_s, dt_s, PlanStatus.HOLD, False, 0.0, 0, states, inputs, states.copy(), None)


def error_kind(exc: Exception) -> str:
    """The kind of a planning error for logging once: its type and message without the numbers."""
    return f"{type(exc).__name__}: " + re.sub(r"[-+]?(\d+\.?\d*([eE][-+]?\d+)?|nan|inf)", "#", str(exc))


class PlanBudget:
    """Applies the budget to each planning step and counts late steps and planning errors.

    Holds no clock: the loop measures the step on its own clock and passes the elapsed time.
    ``budget_s`` is ``planner.mpc.solver.time_budget_s`` (s; 0 = none).
    """

    def __init__(self, budget_s: float, u_hover: np.ndarray, horizon: int, dt_s: float) -> None:
        self.budget_s = budget_s
        self.u_hover = np.asarray(u_hover, dtype=float)
        self.horizon = horizon
        self.dt_s = dt_s
        self.late = 0
        self.errors = 0
        self._kinds: set[str] = set()

    @classmethod
    def from_config(cls, cfg: PlannerConfig) -> PlanBudget:
        u_hover = np.array([0.0, 0.0, cfg.model.mass_kg * cfg.model.g_m_s2])
        return cls(cfg.mpc.solver.time_budget_s, u_hover, cfg.mpc.horizon, cfg.mpc.dt_s)

    def check(self, plan: PlanResult, elapsed_s: float, previous: PlanResult | None,
              x_vehicle: np.ndarray) -> PlanResult | None:
        """``plan`` when it came in time, else the fallback (`fallback_plan`), counted late."""
        budget_s = self.budget_s
        if not is_late(elapsed_s, budget_s):
            return plan
        self.late += 1
        _log.warning("planning step late at t=%.3f s (%.1f ms > %.1f ms budget): flying the previous plan",
                     plan.t0_s, 1e3 * elapsed_s, 1e3 * budget_s)
        return fallback_plan(previous, plan.t0_s, x_vehicle, self.u_hover, self.horizon, self.dt_s, late=plan)

    def failed(self, exc: Exception, t_s: float, previous: PlanResult | None, x_vehicle: np.ndarray) -> PlanResult | None:
        """The fallback after ``exc`` was raised while planning at ``t_s``; logged once per kind."""
        self.errors += 1
        kind = error_kind(exc)
        if kind not in self._kinds:
            self._kinds.add(kind)
            _log.warning("planning failed at t=%.3f s (%s): flying the previous plan or holding; "
                         "further errors of this kind are counted, not logged", t_s, exc)
        return fallback_plan(previous, t_s, x_vehicle, self.u_hover, self.horizon, self.dt_s)

    def status(self) -> dict[str, int]:
        """Counters for ``chase status`` and `companion.loop.LoopStats`."""
        return {"late_plans": self.late, "planning_errors": self.errors}
