"""One planning cycle: prediction -> minimum-jerk reference -> MPC -> fallbacks (paper III).

Pure and deterministic: every call takes the time ``t_s`` and the planner reads no clock, so the
same inputs give the same plan whatever the machine's load. The solve time it reports is the QP
solver's own measurement (PIQP's ``info.run_time``), for logs; whether a plan came too late is the
companion's decision, on the run's clock (`companion.plan_budget`).
"""

from __future__ import annotations

import dataclasses
import logging
import math

import numpy as np
from numpy.typing import ArrayLike

from planner.approach import approach_xy, far_from_car
from planner.config import MpcConfig, PlannerConfig
from planner.convergence import ConvergenceMonitor
from planner.errors import PlanningError
from planner.fallback import all_finite, hold_plan, shifted_plan, terminal_plan
from planner.min_jerk import MinJerkBasis, reference_from_samples, reference_from_stacked, split_samples
from planner.model import discrete_model
from planner.mpc import DEFAULT_KKT_SOLVER, SLACK_TOL, TrackingMpc
from planner.offset import FollowOffset, OffsetGoal, goal_from
from planner.predictors import make_predictor
from planner.types import IPHI, ITH, IVX, IVY, IVZ, IX, IY, IZ, N_STATES, CarMeasurement, CarPrediction, PlanResult, PlanStatus

_log = logging.getLogger("planner")
_IPOS_VEL = np.array([IX, IVX, IY, IVY, IZ, IVZ])
# planner.reference_stretch_max_s stretches only while the car's own predicted acceleration is
# at least this fraction of the plan's limit (a turn near the limit; not on a straight, where a
# pursuit at full tilt is the fastest catch-up) and at most the limit.
STRETCH_TURN_FRACTION = 0.5


def autopilot_bounded(cfg: PlannerConfig) -> MpcConfig:
    """The MPC config with its boxes inside the autopilot's limits (``planner.autopilot``).

    Horizontal speed <= speed_max; tilt and tilt command <= atan(accel_max / g) and the tilt
    limit; tilt rate <= jerk_max / g. A plan the autopilot cannot fly is tracked with a lag
    that grows with the plan: never ask for more than its own shaper allows.
    """
    ap, lim, g = cfg.autopilot, cfg.mpc.limits, cfg.model.g_m_s2
    tilt = min(lim.tilt_max_rad, ap.tilt_max_rad, math.atan(ap.accel_max_m_s2 / g))
    bounded = dataclasses.replace(
        lim,
        v_xy_max_m_s=min(lim.v_xy_max_m_s, ap.speed_max_m_s),
        tilt_max_rad=tilt,
        tilt_cmd_max_rad=min(lim.tilt_cmd_max_rad, tilt),
        tilt_rate_max_rad_s=min(lim.tilt_rate_max_rad_s, ap.jerk_max_m_s3 / g),
    )
    return dataclasses.replace(cfg.mpc, limits=bounded)


def _pull(plan: np.ndarray, meas: np.ndarray, leash: float) -> np.ndarray:
    """``plan`` moved toward ``meas`` until it is within ``leash`` of it (unchanged when already)."""
    d = meas - plan
    n = float(np.linalg.norm(d))
    return plan if n <= leash else plan + d * (1.0 - leash / n)


def leashed(x_plan: np.ndarray, x_measured: np.ndarray, leash_m: float, leash_m_s: float) -> np.ndarray:
    """The plan's state pulled to within ``leash_m`` (horizontal position, altitude) and
    ``leash_m_s`` (horizontal, vertical velocity) of the measurement; tilt and tilt rate the plan's.

    Where a solve starts once the vehicle lags its plan beyond the reset thresholds (issue 9).
    Restarting from the measurement itself stepped the setpoint back by the whole lag (3 m and
    more on ArduCopter GUIDED, whose shaper lags a fast car's turns at WPNAV_ACCEL): the setpoint
    gate refused the step and the mission cycled chasing -> safe_hold. On the leash the setpoint
    moves with the vehicle, never jumps, and the plan still starts where the vehicle can fly from.
    """
    x = x_plan.copy()
    x[[IX, IY]] = _pull(x_plan[[IX, IY]], x_measured[[IX, IY]], leash_m)
    x[[IZ]] = _pull(x_plan[[IZ]], x_measured[[IZ]], leash_m)
    x[[IVX, IVY]] = _pull(x_plan[[IVX, IVY]], x_measured[[IVX, IVY]], leash_m_s)
    x[[IVZ]] = _pull(x_plan[[IVZ]], x_measured[[IVZ]], leash_m_s)
    return x


def stretch_times(cfg: PlannerConfig) -> list[float]:
    """The offset's closing times `Planner` may stretch to (``planner.reference_stretch_max_s``):
    the convergence time times 1.25, 1.5, 2, 2.5, 3, 4, ... up to the maximum (which is always
    the last); none when the maximum is not above the convergence time."""
    c, top = cfg.converge_s(), cfg.reference_stretch_max_s
    times = [c * f for f in (1.25, 1.5, 2.0, 2.5, 3.0, 4.0, 6.0, 8.0) if c * f < top * (1 - 1e-9)]
    return times + [top] if top > c * (1 + 1e-9) else []


def _peak_xy(a: np.ndarray) -> float:
    """The largest horizontal norm over the rows of ``a`` (N+1, 3)."""
    return float(np.sqrt((a[:, 0] ** 2 + a[:, 1] ** 2).max()))


def plan_state_at(plan: PlanResult | None, t_s: float) -> np.ndarray | None:
    """The state ``plan`` has at ``t_s``, linear between its stages; None without a plan or
    outside its horizon. Where the next solve (or the follower's approach) continues from."""
    x = _plan_state_floats(plan, t_s)
    return None if x is None else np.array(x)


def _plan_state_floats(plan: PlanResult | None, t_s: float) -> list[float] | None:
    """`plan_state_at` as Python floats: ``(1 - s) x_k + s x_{k+1}`` element by element, the same
    operations as on the rows (issue 11: time)."""
    if plan is None:
        return None
    tau = (t_s - plan.t0_s) / plan.dt_s
    n = plan.states.shape[0] - 1
    if not 0.0 <= tau <= n:
        return None
    k = min(int(tau), n - 1)
    s = tau - k
    r = 1.0 - s
    return [r * a + s * b for a, b in zip(plan.states[k].tolist(), plan.states[k + 1].tolist())]


class Planner:
    """The paper's planner with one configuration; keeps the previous plan for fallbacks."""

    def __init__(self, cfg: PlannerConfig, kkt_solver: str = DEFAULT_KKT_SOLVER) -> None:
        # cfg is a checked config (companion.config.check): ranges and choices hold.
        self.cfg = cfg
        self.model = discrete_model(cfg.model, cfg.mpc.dt_s)
        self.mpc = TrackingMpc(self.model, autopilot_bounded(cfg), kkt_solver=kkt_solver)
        self.predictor = make_predictor(cfg)
        self._min_jerk = MinJerkBasis(cfg.mpc.horizon, cfg.mpc.dt_s)
        # The car_relative offset's quintic (planner.reference_converge_s): the same basis at the default.
        converge = cfg.reference_converge_s
        self._offset_basis = (self._min_jerk if converge is None or converge >= cfg.mpc.horizon * cfg.mpc.dt_s
                              else MinJerkBasis(cfg.mpc.horizon, cfg.mpc.dt_s, float(converge)))
        # The stretched closings (planner.reference_stretch_max_s), shortest first, and the
        # acceleration the reference may ask: the tilt polygon's apothem (or the box's side).
        self._stretch_bases = [MinJerkBasis(cfg.mpc.horizon, cfg.mpc.dt_s, t) for t in stretch_times(cfg)]
        lim = self.mpc.cfg.limits
        sides = lim.disk_polygon_sides
        self._accel_max = cfg.model.g_m_s2 * math.tan(lim.tilt_max_rad) * (math.cos(math.pi / sides) if sides else 1.0)
        self.previous: PlanResult | None = None
        self.last_car: CarMeasurement | None = None
        self.monitor = ConvergenceMonitor()
        # Landing on the car (companion.docking): the reference's height above the car's roof
        # path while descending, None otherwise; the offset point is then the car itself.
        self.docking_height_m: float | None = None
        self.offset = FollowOffset(cfg.offset, cfg.follow_height_m)

    def restart(self) -> None:
        """Forget the previous plan: the next solve starts from the measured state.

        For a chase that (re)starts after a pause (hold, safe hold, failsafe, take-off): the old
        plan may still be inside its horizon but up to ``x0_reset_m`` away from the vehicle, and
        starting from it would step the setpoint by that much.
        """
        self.previous = None

    def update_car(self, car: CarMeasurement) -> None:
        """Feed one car measurement (or filtered estimate) to the predictor."""
        self.predictor.update(car)
        self.last_car = car

    def initial_state(self, t_s: float, x_measured: np.ndarray) -> tuple[np.ndarray, bool]:
        """Where this solve starts (``planner.x0_source``); True when it came from the plan.

        ``plan``: the previous plan's state at ``t_s`` (+ ``x0_blend`` of the difference to the
        measurement). ``measured``: measured position and velocity, the plan's tilt and tilt
        rate. Never the measured tilt while a plan exists: it carries the trim against drag and
        wind, which the model reads as acceleration, and streaming it back as the acceleration
        feed-forward closes a positive loop (measured: the chase diverges at dt = 0.04 s).
        Beyond ``x0_reset_m`` / ``x0_reset_m_s`` from the plan (False is returned) the solve
        starts from the plan pulled to within them of the measurement (`leashed`, ``x0_reset``
        ``leash``) or from the measurement (``restart``); without a plan inside its horizon,
        from the measurement.
        """
        cfg = self.cfg
        xp = _plan_state_floats(self.previous, t_s)
        if xp is None:
            return x_measured, False
        # Python floats for the tests and the blend (issue 11: time; the same operations per element)
        e = [m - p for m, p in zip(np.asarray(x_measured, dtype=float).tolist(), xp)]
        if (math.hypot(e[IX], e[IY]) > cfg.x0_reset_m or abs(e[IZ]) > cfg.x0_reset_m
                or math.hypot(e[IVX], e[IVY]) > cfg.x0_reset_m_s or abs(e[IVZ]) > cfg.x0_reset_m_s):
            if cfg.x0_reset == "restart":
                return x_measured, False
            return leashed(np.array(xp), x_measured, cfg.x0_reset_m, cfg.x0_reset_m_s), False
        if cfg.x0_source == "measured":
            x0 = np.array(xp)
            x0[_IPOS_VEL] = x_measured[_IPOS_VEL]
            return x0, True
        blend = cfg.x0_blend
        return np.array([p + blend * d for p, d in zip(xp, e)]), True

    def plan(self, t_s: float, x_measured: np.ndarray, approach: bool = True) -> PlanResult:
        """Plan at time ``t_s`` given the measured quad state (paper order, ENU).

        ``approach=False`` never uses the bounded approach reference (`planner.approach`), for a
        target that is itself a speed-bounded approach point (the companion's re-acquisition):
        two closing speeds would add up.
        """
        x_measured = np.asarray(x_measured, dtype=float)
        xm = x_measured.tolist() if x_measured.shape == (N_STATES,) else []  # Python floats (issue 11: time)
        if not xm or not all(map(math.isfinite, xm)):
            raise PlanningError(f"x0 must be 10 finite values, got {x_measured!r}")
        if self.last_car is None:
            raise PlanningError("plan() before any car measurement")
        if self.monitor.holding(t_s):
            # Not converging (planner.convergence): hold where the vehicle is, then retry.
            self.previous = self.hold(t_s, x_measured)
            return self.previous
        x0, from_plan = self.initial_state(t_s, x_measured)
        prediction = self.predictor.predict(t_s)
        # Reference, terminal set and fallbacks aim at the offset point (planner/offset.py).
        goal = self.offset.goal(t_s, prediction, self.last_car.heading_rad)
        if self.docking_height_m is not None:  # landing on the car: its roof, whatever the offset
            off = np.zeros((prediction.p_m.shape[0], 3))
            off[:, 2] = self.docking_height_m
            goal = goal_from(prediction, off)
        far = approach and far_from_car(self.cfg, x0, goal.prediction)
        reference = self.reference(x0, goal.prediction, far, goal)
        car_now = goal.prediction.p_m[0]
        centre = goal.terminal_centre_m
        radius = prediction.bf_radius_m + goal.terminal_margin_m  # B_f, widened by a car-frame offset's spread
        if far:
            # Approaching: the terminal set is the disk B_f widened to hold the approach's end
            # point (the car cannot be reached in N*dt within the autopilot's limits).
            end = reference[-1, [IX, IY]]
            radius = max(radius, float(np.hypot(*(end - centre))) + radius)
        sol = self.mpc.solve(x0, reference, centre, radius)
        # A solved QP's plan is finite: TrackingMpc checks x0 and the solver's z (no second test).
        if sol.ok and sol.states is not None and sol.inputs is not None:
            hard = sol.max_slack <= SLACK_TOL
            result = PlanResult(
                t0_s=t_s,
                dt_s=self.cfg.mpc.dt_s,
                status=PlanStatus.OPTIMAL if hard else PlanStatus.SOFT,
                hard_feasible=hard,
                solve_time_s=sol.solve_time_s,
                iterations=sol.iterations,
                states=sol.states,
                inputs=sol.inputs,
                reference=reference,
                prediction=prediction,
                x0_from_plan=from_plan,
                offset_enu_m=goal.offset_enu_m,
            )
        else:
            _log.warning("QP solver status %s at t=%.3f: falling back", sol.status, t_s)
            result = self._fallback(t_s, x0, car_now, reference, prediction, sol.solve_time_s, sol.iterations)
            result = dataclasses.replace(result, offset_enu_m=goal.offset_enu_m)
        cx, cy = car_now.tolist()
        distance = math.hypot(xm[IX] - cx, xm[IY] - cy)
        if self.monitor.update(t_s, distance, result.status is not PlanStatus.OPTIMAL):
            _log.warning("chase not converging at t=%.2f s (%.1f m from the car, most plans soft or "
                         "fallbacks for %.0f s): holding for %.0f s", t_s, distance,
                         self.monitor.cfg.window_s, self.monitor.cfg.hold_s)
            result = self.hold(t_s, x_measured)
        self.previous = result
        return result

    def reference(self, x0: np.ndarray, prediction: CarPrediction, far: bool | None = None,
                  goal: OffsetGoal | None = None) -> np.ndarray:
        """The 10-state reference to the predicted end point: ``prediction`` is the offset
        point's (``goal.prediction``) at height ``goal.up_m``; without a goal, the car's at
        ``follow_height``."""
        g = self.cfg.model.g_m_s2
        x0 = np.asarray(x0, dtype=float)
        x = x0.tolist() if x0.shape == (N_STATES,) else []  # Python floats: the same products, fewer numpy calls
        if not x or not all(map(math.isfinite, x)):
            raise PlanningError(f"x0 must be 10 finite values, got shape {x0.shape}")
        px, py = prediction.p_m[-1].tolist()
        up = self.cfg.follow_height_m if goal is None else float(goal.up_m[-1])
        vx = vy = ax = ay = up_v = up_a = 0.0  # reference_end "paper": the end at rest
        if self.cfg.reference_end == "car":
            vx, vy = prediction.v_m_s[-1].tolist()
            ax, ay = prediction.a_m_s2[-1].tolist()
            if goal is not None:
                up_v, up_a = float(goal.up_v_m_s[-1]), float(goal.up_a_m_s2[-1])
        # The quad's (p, v, a) (`quad_boundary_state`: a from its tilt) over the end's, in one array
        # built from Python floats (issue 11: time; the same values as the two stacks concatenated).
        boundary = np.array([x[IX], x[IY], x[IZ], x[IVX], x[IVY], x[IVZ], g * x[ITH], -g * x[IPHI], 0.0,
                             px, py, up, vx, vy, up_v, ax, ay, up_a]).reshape(6, 3)
        far = far_from_car(self.cfg, x0, prediction) if far is None else far
        if self.cfg.reference_path == "car_relative" and self.cfg.reference_end == "car":
            p, v, a, j = self._car_relative(boundary[:3], prediction, goal)
        else:
            samples = self._min_jerk.samples(boundary)  # [p; v; a; j], (4(N+1), 3)
            if not far:
                return reference_from_stacked(samples, g)
            p, v, a, j = split_samples(samples)
        if far:
            p[:, :2], v[:, :2], a[:, :2], j[:, :2] = approach_xy(self.cfg, x0, prediction)
        return reference_from_samples(p, v, a, j, g)

    def _car_relative(self, start: np.ndarray, prediction: CarPrediction, goal: OffsetGoal | None = None
                      ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """The predicted car (at follow height) at every stage plus a minimum-jerk offset.

        The offset starts at the quad's (position, velocity, acceleration) minus the car's at k = 0
        and ends at zero at ``planner.reference_converge_s`` (default k = N), zero after it: once the
        quad is on the car the reference is the car's own predicted path, stage by stage, and the
        plan a feed-forward follower would fly costs nothing; away from it the offset closes as
        smoothly as the plain minimum-jerk reference (issue 11: faster when converge_s < N * dt).
        """
        n1 = prediction.p_m.shape[0]
        car = [np.zeros((n1, 3)) for _ in range(4)]  # p, v, a, j of the car, ENU, follow height
        car[0][:, :2] = prediction.p_m
        car[0][:, 2] = self.cfg.follow_height_m if goal is None else goal.up_m
        car[1][:, :2] = prediction.v_m_s
        car[2][:, :2] = prediction.a_m_s2
        if goal is not None:  # the offset's height moves too (planner/offset.py)
            car[1][:, 2], car[2][:, 2] = goal.up_v_m_s, goal.up_a_m_s2
        if n1 > 1:
            car[3][:, :2] = np.gradient(prediction.a_m_s2, prediction.dt_s, axis=0)
        car0 = np.stack([car[0][0], car[1][0], car[2][0]])
        offset = self._offset_basis.sample(start - car0, np.zeros((3, 3)))
        car_a = _peak_xy(car[2])
        if (self._stretch_bases and STRETCH_TURN_FRACTION * self._accel_max <= car_a <= self._accel_max
                and _peak_xy(car[2] + offset[2]) > self._accel_max):
            # The car turns near the limit and closing in converge_s asks more than the tilt limit
            # flies: the shortest longer closing that fits, else the longest (docs/RESULTS.md "The
            # pursuit at the acceleration limit").
            for basis in self._stretch_bases:
                offset = basis.sample(start - car0, np.zeros((3, 3)))
                if _peak_xy(car[2] + offset[2]) <= self._accel_max:
                    break
        p, v, a, j = (c + o for c, o in zip(car, offset))
        return p, v, a, j

    def _fallback(self, t_s: float, x0: np.ndarray, car_now: np.ndarray, reference: np.ndarray,
                  prediction: CarPrediction, solve_time_s: float, iterations: int) -> PlanResult:
        n, dt = self.cfg.mpc.horizon, self.cfg.mpc.dt_s
        plan = None
        status = PlanStatus.HOLD
        if self.previous is not None:
            plan = shifted_plan(self.previous, t_s, n, self.model.u_hover)
            status = PlanStatus.FALLBACK_SHIFTED
        if plan is None or not all_finite(*plan):
            plan = terminal_plan(self.model, x0, car_now, n, self.cfg.mpc.limits.tilt_cmd_max_rad)
            status = PlanStatus.FALLBACK_TERMINAL
        if not all_finite(*plan):
            plan = hold_plan(self.model, x0, n)
            status = PlanStatus.HOLD
        states, inputs = plan
        return PlanResult(
            t0_s=t_s,
            dt_s=dt,
            status=status,
            hard_feasible=False,
            solve_time_s=solve_time_s,
            iterations=iterations,
            states=states,
            inputs=inputs,
            reference=reference,
            prediction=prediction,
        )

    @property
    def height_above_car_m(self) -> float:
        """The reference's height above the car now (m): the docking descent's, else the follow height."""
        return self.docking_height_m if self.docking_height_m is not None else self.cfg.follow_height_m

    def set_offset(self, t_s: float, frame: str, vector: ArrayLike) -> None:
        """Change the follow offset from ``t_s`` on (planner/offset.py: a rate-limited move);
        `PlanningError` and nothing changed when ``vector`` is not finite or out of range."""
        self.offset.set(t_s, frame, vector)

    def hold(self, t_s: float, x0: np.ndarray) -> PlanResult:
        """A HOLD plan at ``x0`` (for the companion when it has nothing to chase)."""
        n, dt = self.cfg.mpc.horizon, self.cfg.mpc.dt_s
        states, inputs = hold_plan(self.model, np.asarray(x0, dtype=float), n)
        return PlanResult(t_s, dt, PlanStatus.HOLD, False, 0.0, 0, states, inputs, states.copy(), None)
