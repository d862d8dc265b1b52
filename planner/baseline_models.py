"""Bench-only approximations of two autopilots' own follow modes (issue 11, "Baselines").

Each runs behind the planner's interface (`planner.follow.SetpointPlanner`) and streams what
that mode would command its position controller, so the bench compares control laws on the
same car, filters, link and vehicle. They are *approximations*, not ports:

* the target estimate is the companion's car filter (the modes have their own: PX4's
  ``TargetEstimator``, ArduPilot's velocity extrapolation of the last GLOBAL_POSITION_INT), which
  flatters them a little;
* the follow offset is zero (directly above the car, as the chase is measured): PX4's
  ``FLW_TGT_DST`` is >= 1 m and ArduPilot's zero ``FOLL_OFS_*`` means "keep the entry offset";
* beyond `APPROACH_BEYOND_M` (5 m) from the car they use the follower's bounded approach
  (`planner.approach`); neither mode has one, and the setpoint gate would refuse their jump to
  a car that far. Within it they fly their own law.
  The bench measures steady state (from 10 s after the chase starts), after the approach.

Not selectable in a flight config (`planner.config.BENCH_ONLY_CONTROLLERS`).

PX4 (FlightTaskAutoFollowTarget, PX4 v1.14+, flight_mode_manager/tasks/AutoFollowTarget): the
target's estimated position and velocity drive a second-order reference model (natural
frequency ``TARGET_POSE_FILTER_NATURAL_FREQUENCY`` = 1 rad/s, damping 0.7071, velocity fed
forward); the position setpoint is the filtered position (+ the orbit offset), the velocity
setpoint the filtered velocity ("follow target velocity directly"), no acceleration setpoint;
altitude held at ``FLW_TGT_HT``.

ArduPilot (ModeFollow, ArduCopter 4.1+, with AP_Follow): relative velocity
``FOLL_POS_P`` (default 0.1 /s) x the distance to the target (+ ``FOLL_OFS_*``), its speed
toward the target capped by the square-root controller (``PSC_POSXY_P`` 1.0, half of
``WPNAV_ACCEL``), plus the target's velocity, capped at ``WPNAV_SPEED``; sent as a GUIDED
velocity command, which ArduPilot's position controller integrates into its position target.
"""

from __future__ import annotations

import math

import numpy as np

from planner.config import PlannerConfig
from planner.follow import Horizontal, SetpointPlanner
from planner.types import IX, IY, CarPrediction

PX4_POSE_FILTER_OMEGA_RAD_S = 1.0  # TARGET_POSE_FILTER_NATURAL_FREQUENCY
PX4_POSE_FILTER_DAMPING = 0.7071  # TARGET_POSE_FILTER_DAMPING_RATIO
PX4_FILTER_SUBSTEP_S = 0.01  # the flight task's rate (~100 Hz): the filter is integrated at it
ARDUPILOT_FOLL_POS_P = 0.1  # FOLL_POS_P default (AP_FOLLOW_POS_P_DEFAULT)
ARDUPILOT_PSC_POSXY_P = 1.0  # PSC_POSXY_P default: the square-root controller's gain
# The modes fly their own law within this distance of the car (m): their lag on a sharp car is
# metres, and the follower's 1 m approach threshold would fly that lag as the follower does.
APPROACH_BEYOND_M = 5.0


def _constant_velocity(n: int, dt: float, p0: np.ndarray, v0: np.ndarray) -> Horizontal:
    tau = dt * np.arange(n + 1)[:, None]
    return p0 + tau * v0, np.tile(v0, (n + 1, 1)), np.zeros((n + 1, 2))


def sqrt_controller_speed(distance_m: float, p_gain: float, accel_m_s2: float) -> float:
    """ArduPilot's ``sqrt_controller`` magnitude: linear ``p*d`` near, ``sqrt(2 a (d - a/(2p^2)))`` beyond."""
    if accel_m_s2 <= 0.0 or p_gain <= 0.0:
        return p_gain * distance_m
    linear = accel_m_s2 / (p_gain * p_gain)
    if distance_m > linear:
        return math.sqrt(2.0 * accel_m_s2 * (distance_m - 0.5 * linear))
    return p_gain * distance_m


class Px4FollowMeModel(SetpointPlanner):
    """PX4 Follow-Me (approximation, module docstring): second-order filtered target, velocity ff."""

    name = "px4-like"
    approach_beyond_m = APPROACH_BEYOND_M

    def __init__(self, cfg: PlannerConfig) -> None:
        super().__init__(cfg)
        self._t_s = math.nan
        self._p = np.zeros(2)
        self._v = np.zeros(2)

    def restart(self) -> None:
        super().restart()
        self._t_s = math.nan  # PX4 resets the pose filter when the task activates

    def filter_step(self, t_s: float, p_m: np.ndarray, v_m_s: np.ndarray) -> None:
        """Advance the reference model to ``t_s`` toward the target's ``p_m`` with rate ``v_m_s``."""
        if not math.isfinite(self._t_s) or t_s - self._t_s > 1.5:  # TARGET_ESTIMATOR_TIMEOUT: reset
            self._t_s, self._p, self._v = t_s, p_m.copy(), v_m_s.copy()
            return
        w, z = PX4_POSE_FILTER_OMEGA_RAD_S, PX4_POSE_FILTER_DAMPING
        span = max(t_s - self._t_s, 0.0)
        steps = max(1, int(math.ceil(span / PX4_FILTER_SUBSTEP_S - 1e-9)))
        h = span / steps
        for i in range(steps):
            # The target where it was at this substep (moving at its velocity), not where it is
            # at t_s: held at the end value the filter would lead a ramp by half the span.
            u = p_m - v_m_s * (span - i * h)
            acc = w * w * (u - self._p) + 2.0 * z * w * (v_m_s - self._v)
            self._v = self._v + h * acc  # semi-implicit Euler: stable at these rates
            self._p = self._p + h * self._v
        self._t_s = t_s

    def horizontal(self, t_s: float, x0: np.ndarray, prediction: CarPrediction, far: bool) -> Horizontal:
        self.filter_step(t_s, np.asarray(prediction.p_m[0], dtype=float), np.asarray(prediction.v_m_s[0], dtype=float))
        if far:
            return self.approach(t_s, x0, prediction)
        return _constant_velocity(self.cfg.mpc.horizon, self.cfg.mpc.dt_s, self._p, self._v)


class ArduPilotFollowModel(SetpointPlanner):
    """ArduPilot Follow (approximation, module docstring): ``v_target + FOLL_POS_P * distance``."""

    name = "ardupilot-like"
    approach_beyond_m = APPROACH_BEYOND_M

    def __init__(self, cfg: PlannerConfig, pos_p: float = ARDUPILOT_FOLL_POS_P) -> None:
        super().__init__(cfg)
        self.pos_p = float(pos_p)
        self._t_s = math.nan
        self._target = np.zeros(2)  # the position controller's target, integrated from the velocity
        self._v_cmd = np.zeros(2)

    def restart(self) -> None:
        super().restart()
        self._t_s = math.nan

    def velocity_command(self, quad_xy: np.ndarray, car_xy: np.ndarray, car_v: np.ndarray) -> np.ndarray:
        """ModeFollow's horizontal velocity command (m/s, ENU) for the quad at ``quad_xy``."""
        dist = car_xy - quad_xy
        rel = self.pos_p * dist
        speed = float(np.hypot(*rel))
        d = float(np.hypot(*dist))
        cap = sqrt_controller_speed(d, ARDUPILOT_PSC_POSXY_P, 0.5 * self.cfg.autopilot.accel_max_m_s2)
        if speed > cap > 0.0 or cap == 0.0:
            rel = rel * (cap / speed) if speed > 0.0 else rel
        v = rel + car_v
        n = float(np.hypot(*v))
        vmax = self.speed_max_m_s
        out: np.ndarray = v * (vmax / n) if n > vmax else v
        return out

    def horizontal(self, t_s: float, x0: np.ndarray, prediction: CarPrediction, far: bool) -> Horizontal:
        quad = np.array([x0[IX], x0[IY]])
        if far:
            self._t_s = math.nan
            return self.approach(t_s, x0, prediction)
        if not math.isfinite(self._t_s):
            self._target = quad.copy()  # GUIDED's position target starts where the vehicle is
        else:
            self._target = self._target + self._v_cmd * max(t_s - self._t_s, 0.0)
        self._t_s = t_s
        self._v_cmd = self.velocity_command(quad, np.asarray(prediction.p_m[0], dtype=float),
                                            np.asarray(prediction.v_m_s[0], dtype=float))
        return _constant_velocity(self.cfg.mpc.horizon, self.cfg.mpc.dt_s, self._target, self._v_cmd)
