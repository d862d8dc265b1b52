"""The ``oracle`` baseline: the MPC given the car's true future (simulation only, issue 11).

The same `planner.planner.Planner` (model, limits, QP, fallbacks) whose predictor is replaced by
the scenario's car trajectory: every cycle it sees where the car will really be over the
horizon, so its error is what the airframe and the autopilot leave, the physical limit of the
chase. The truth is handed in as a function (``future(t_s) -> (p_m, v_m_s, a_m_s2)``, ENU, each
(2,)): `planner` never imports the simulator. Never a flight controller
(`planner.config.BENCH_ONLY_CONTROLLERS`).
"""

from __future__ import annotations

import math
from typing import Callable

import numpy as np

from planner.config import PlannerConfig
from planner.errors import PlanningError
from planner.planner import Planner
from planner.mpc import DEFAULT_KKT_SOLVER
from planner.types import CarMeasurement, CarPrediction

Future = Callable[[float], tuple[np.ndarray, np.ndarray, np.ndarray]]


class TrueFuturePredictor:
    """A predictor (`planner.predictors.Predictor`) that reads the true car trajectory."""

    def __init__(self, cfg: PlannerConfig, future: Future) -> None:
        self._future = future
        self._n = cfg.mpc.horizon
        self._dt_s = cfg.mpc.dt_s
        self._bf_radius_m = cfg.bounds.v_max_m_s * self._n * self._dt_s

    def update(self, car: CarMeasurement) -> None:
        """Measurements are not needed: the truth is known."""

    def predict(self, t_s: float) -> CarPrediction:
        if not math.isfinite(t_s):
            raise PlanningError(f"predict time must be finite, got {t_s!r}")
        rows = [self._future(t_s + k * self._dt_s) for k in range(self._n + 1)]
        p = np.array([r[0] for r in rows], dtype=float)
        v = np.array([r[1] for r in rows], dtype=float)
        a = np.array([r[2] for r in rows], dtype=float)
        return CarPrediction(t_s=float(t_s), dt_s=self._dt_s, p_m=p, v_m_s=v, a_m_s2=a,
                             bf_radius_m=self._bf_radius_m, centre_m=p[-1].copy(), radius_m=0.0)


def make_oracle(cfg: PlannerConfig, future: Future, kkt_solver: str = DEFAULT_KKT_SOLVER) -> Planner:
    """The MPC of ``cfg`` predicting with ``future`` instead of the car filter."""
    planner = Planner(cfg, kkt_solver=kkt_solver)
    planner.predictor = TrueFuturePredictor(cfg, future)
    return planner
