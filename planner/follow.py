"""``planner.controller: follow``: the feed-forward follower (issue 11, "Baselines").

The setpoint is the filtered car estimate's position (+ ``follow_height_m``), velocity and
acceleration: the "plan" is the predictor's car trajectory over the horizon (``k = 0..N`` at
``t + k*dt``), so the loop's usual sampling at ``now + latency lead`` streams the car estimate
at that instant, through the same setpoint gate as the MPC. No optimisation: the autopilot's
own position controller does the tracking. Far from the car (``approach.distance_m``) the
horizontal plan is the bounded approach of `planner.approach` (never a sprint at a point metres
away). Velocity and acceleration are kept inside ``planner.autopilot`` and the planner's boxes
(`planner.planner.autopilot_bounded`); altitude goes to ``follow_height_m`` along a
minimum-jerk path from the vehicle's own (paper III-D, the MPC's vertical reference).

Same interface as `planner.planner.Planner` (``update_car``, ``plan``, ``restart``, ``hold``),
so the loop builds either with `planner.controllers.make_controller`.
"""

from __future__ import annotations

import abc
import math

import numpy as np

from planner.approach import approach_xy
from planner.config import PlannerConfig
from planner.errors import PlanningError
from planner.fallback import hold_plan
from planner.min_jerk import MinJerkBasis, quad_boundary_state, reference_from_samples
from planner.model import discrete_model
from planner.planner import autopilot_bounded, leashed, plan_state_at
from planner.predictors import make_predictor
from planner.types import IVX, IVY, IX, IY, N_STATES, CarMeasurement, CarPrediction, PlanResult, PlanStatus


Horizontal = tuple[np.ndarray, np.ndarray, np.ndarray]  # p, v, a: each (N+1, 2) at t + k*dt


def _clip_rows(v: np.ndarray, m: float) -> np.ndarray:
    """Each row of ``v`` (k, 2) scaled down to norm <= ``m``."""
    n = np.hypot(v[:, 0], v[:, 1])
    scale = np.where(n > m, m / np.maximum(n, 1e-12), 1.0)
    return v * scale[:, None]


class SetpointPlanner(abc.ABC):
    """Shared by the non-MPC controllers: a horizontal trajectory in, a `PlanResult` out.

    Subclasses implement ``horizontal(t_s, x0, prediction, far)`` returning ``(p, v, a)``, each
    (N+1, 2) at ``t_s + k*dt``. This class adds the vertical path, the limits and the
    `PlanResult` the loop samples (tilt = acceleration / g with DESIGN.md §2 signs, so
    ``sample_plan`` streams the acceleration as its feed-forward).
    """

    name = "setpoint"
    # Beyond this distance from the car (m; None: planner.approach.distance_m) the bounded approach.
    approach_beyond_m: float | None = None

    def __init__(self, cfg: PlannerConfig) -> None:
        # cfg is a checked config (companion.config.check): horizon >= 1, dt_s > 0.
        self.cfg = cfg
        self.model = discrete_model(cfg.model, cfg.mpc.dt_s)
        self.predictor = make_predictor(cfg)
        self._min_jerk = MinJerkBasis(cfg.mpc.horizon, cfg.mpc.dt_s)
        lim = autopilot_bounded(cfg).limits
        self.speed_max_m_s = lim.v_xy_max_m_s
        self.accel_max_m_s2 = min(cfg.autopilot.accel_max_m_s2, cfg.model.g_m_s2 * math.tan(lim.tilt_max_rad))
        self.approach_distance_m = max(cfg.approach.distance_m, self.approach_beyond_m or 0.0)
        self.previous: PlanResult | None = None
        self.last_car: CarMeasurement | None = None
        self.monitor = None  # no convergence watch: nothing here can fail to converge

    def restart(self) -> None:
        """Forget the previous plan (the loop calls it when a chase (re)starts)."""
        self.previous = None

    def update_car(self, car: CarMeasurement) -> None:
        """Feed one car estimate to the predictor (the same filters as the MPC)."""
        self.predictor.update(car)
        self.last_car = car

    @abc.abstractmethod
    def horizontal(self, t_s: float, x0: np.ndarray, prediction: CarPrediction, far: bool) -> Horizontal:
        """The horizontal ``(p, v, a)``, each (N+1, 2) at ``t_s + k*dt`` (``far``: beyond the approach distance)."""

    def approach(self, t_s: float, x_measured: np.ndarray, prediction: CarPrediction) -> Horizontal:
        """The bounded approach's horizontal (p, v, a) (`planner.approach`), from `_approach_start`."""
        p, v, a, _ = approach_xy(self.cfg, self._approach_start(t_s, x_measured), prediction)
        return p, v, a

    def _approach_start(self, t_s: float, x_measured: np.ndarray) -> np.ndarray:
        """The previous plan's horizontal state at ``t_s`` (as the MPC's ``x0_source: plan``);
        beyond ``x0_reset_m`` / ``x0_reset_m_s`` of the vehicle, the plan pulled to within them
        of it (`planner.planner.leashed`, ``x0_reset: leash``) or the measurement (``restart``).

        Restarted from the measurement every cycle, the approach's setpoint sits on the vehicle
        with the vehicle's own velocity: nothing brakes it, and a vehicle flying away from the car
        keeps flying away (measured: the ArduPilot model left an rc-driver car at 12 m/s).
        Restarted from the measurement beyond the thresholds, the setpoint stepped back by the
        whole gap in one cycle, a step the setpoint gate rejects: crossing from the near-car
        reference (the car's own state, with the car's velocity) into the approach while the
        vehicle still lags it (outdoor, follow, PX4, seed 0 over MAVLink: 1.03 m in 20 ms at the
        chase's start), and ArduCopter GUIDED lagging the approach by more than 3 m (ArduPilot,
        same run: 3 m). On the leash the setpoint moves with the vehicle and never jumps.
        """
        prev = self.previous
        x_plan = None if prev is None or prev.status is PlanStatus.HOLD else plan_state_at(prev, t_s)
        if x_plan is None:
            return x_measured
        err = x_measured - x_plan
        if (math.hypot(err[IX], err[IY]) > self.cfg.x0_reset_m
                or math.hypot(err[IVX], err[IVY]) > self.cfg.x0_reset_m_s):
            if self.cfg.x0_reset == "restart":
                return x_measured
            x_plan = leashed(x_plan, x_measured, self.cfg.x0_reset_m, self.cfg.x0_reset_m_s)
        x0 = x_measured.copy()
        x0[[IX, IVX, IY, IVY]] = x_plan[[IX, IVX, IY, IVY]]
        x0[[2, 3, 6, 7]] = x_plan[[2, 3, 6, 7]]
        return x0

    def plan(self, t_s: float, x_measured: np.ndarray, approach: bool = True) -> PlanResult:
        """The setpoint trajectory at ``t_s`` from the measured quad state (paper order, ENU)."""
        x = np.asarray(x_measured, dtype=float)
        if x.shape != (N_STATES,) or not np.all(np.isfinite(x)):
            raise PlanningError(f"x0 must be 10 finite values, got {x_measured!r}")
        if self.last_car is None:
            raise PlanningError("plan() before any car measurement")
        prediction = self.predictor.predict(t_s)
        c = prediction.p_m[0]
        far = approach and math.hypot(x[IX] - c[0], x[IY] - c[1]) > self.approach_distance_m
        p_xy, v_xy, a_xy = self.horizontal(t_s, x, prediction, far)
        v_xy = _clip_rows(np.asarray(v_xy, dtype=float), self.speed_max_m_s)
        a_xy = _clip_rows(np.asarray(a_xy, dtype=float), self.accel_max_m_s2)
        g = self.cfg.model.g_m_s2
        end = np.zeros((3, 3))
        end[0, :2] = p_xy[-1]
        end[0, 2] = self.cfg.follow_height_m
        p, v, a, j = self._min_jerk.sample(quad_boundary_state(x, g), end)
        p[:, :2], v[:, :2], a[:, :2] = p_xy, v_xy, a_xy
        dt = self.cfg.mpc.dt_s
        j[:, :2] = np.vstack([np.diff(a_xy, axis=0) / dt, np.zeros((1, 2))])
        states = reference_from_samples(p, v, a, j, g)
        n = self.cfg.mpc.horizon
        inputs = np.empty((n, 3))
        inputs[:, 0] = states[:n, 2]  # theta_cmd = theta: the attitude loop's steady state
        inputs[:, 1] = states[:n, 6]
        inputs[:, 2] = self.cfg.model.mass_kg * (g + a[:n, 2])
        result = PlanResult(t0_s=t_s, dt_s=dt, status=PlanStatus.OPTIMAL, hard_feasible=True,
                            solve_time_s=0.0, iterations=0, states=states, inputs=inputs,
                            reference=states.copy(), prediction=prediction)
        self.previous = result
        return result

    def hold(self, t_s: float, x0: np.ndarray) -> PlanResult:
        """A HOLD plan at ``x0`` (for the companion when it has nothing to chase)."""
        n, dt = self.cfg.mpc.horizon, self.cfg.mpc.dt_s
        states, inputs = hold_plan(self.model, np.asarray(x0, dtype=float), n)
        return PlanResult(t_s, dt, PlanStatus.HOLD, False, 0.0, 0, states, inputs, states.copy(), None)


class FollowController(SetpointPlanner):
    """The feed-forward follower: the car estimate's trajectory, or the bounded approach when far."""

    name = "follow"

    def horizontal(self, t_s: float, x0: np.ndarray, prediction: CarPrediction, far: bool) -> Horizontal:
        if far:
            return self.approach(t_s, x0, prediction)
        return (np.array(prediction.p_m, dtype=float), np.array(prediction.v_m_s, dtype=float),
                np.array(prediction.a_m_s2, dtype=float))
