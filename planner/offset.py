"""The follow offset: where the quad sits relative to the car (issue 12, "Follow offset").

The planner's reference, terminal set and prediction are built from the *offset point*, the
predicted car plus a per-stage offset ``offset_enu`` (N+1, 3), instead of the car itself:

- ``frame: car``: ``behind_m`` / ``left_m`` follow the car's heading (PX4 FLW_TGT_DST/ANG,
  ArduPilot FOLL_OFS_TYPE 1). The heading is the direction of the car's (filtered, predicted)
  velocity, held while the car is slower than ``heading_min_speed_m_s`` (there the direction is
  noise: a parked car's velocity points anywhere) and rate-limited to ``heading_rate_max_rad_s``
  (`CarHeading`); each stage of the horizon continues the same rule along the predicted
  velocities, so the offset turns with a turning car's prediction.
- ``frame: local``: ``north_m`` / ``east_m`` fixed in the local frame (FOLL_OFS_TYPE 0).
- ``up_m``: height above the car's ground in either frame; unset (None) it is
  ``planner.follow_height_m``, so configs written before offsets behave as before.

A change of offset in flight (``chase offset``) is an `OffsetTransition`: the offset vector moves
on a straight line at most ``speed_max_m_s`` and ``accel_max_m_s2`` (it first brakes any motion
left from an earlier change, then a rest-to-rest trapezoid), a closed-form function of time, so
every stage of the horizon sees where the offset will be at its own time.

Pure: every call takes the time; nothing reads a clock.
"""

from __future__ import annotations

import dataclasses
import functools
import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from planner.bounds_learner import wrap_angle
from planner.config import OFFSET_FRAMES, OffsetConfig
from planner.errors import PlanningError
from planner.types import CarPrediction


def offset_vector(cfg: OffsetConfig, follow_height_m: float) -> tuple[str, np.ndarray]:
    """(frame, vector) of the configured offset: car ``(behind, left, up)``, local ``(north, east, up)``."""
    up = follow_height_m if cfg.up_m is None else cfg.up_m
    if cfg.frame == "car":
        return "car", np.array([cfg.behind_m, cfg.left_m, up], dtype=float)
    return "local", np.array([cfg.north_m, cfg.east_m, up], dtype=float)


def check_offset(frame: str, vector: ArrayLike, cfg: OffsetConfig) -> np.ndarray:
    """The offset ``vector`` as a (3,) array, or `PlanningError` saying what is wrong with it.

    Finite, horizontal length <= ``horizontal_max_m``, ``up`` within ``[up_min_m, up_max_m]``.
    """
    if frame not in OFFSET_FRAMES:
        raise PlanningError(f"offset frame: expected one of {', '.join(OFFSET_FRAMES)}, got {frame!r}")
    try:
        v = np.asarray(vector, dtype=float)
    except (TypeError, ValueError) as exc:
        raise PlanningError(f"offset: expected 3 numbers, got {vector!r}") from exc
    if v.shape != (3,):
        raise PlanningError(f"offset: expected 3 numbers, got {v.size}")
    if not np.all(np.isfinite(v)):
        raise PlanningError(f"offset: every value must be finite, got {v.tolist()}")
    horizontal = float(np.hypot(v[0], v[1]))
    if horizontal > cfg.horizontal_max_m + 1e-9:
        raise PlanningError(f"offset: horizontal distance {horizontal:.2f} m exceeds planner.offset.horizontal_max_m "
                            f"({cfg.horizontal_max_m:g} m)")
    if not cfg.up_min_m - 1e-9 <= v[2] <= cfg.up_max_m + 1e-9:
        raise PlanningError(f"offset: up {v[2]:g} m outside planner.offset.up_min_m..up_max_m "
                            f"[{cfg.up_min_m:g}, {cfg.up_max_m:g}] m")
    return v


def _profile_1d(d: float, v0: float, v_max: float, a_max: float, tau: float) -> tuple[float, float]:
    """(distance, speed) at ``tau`` along a move of length ``d`` >= 0 starting at speed ``v0``
    (0 <= v0 <= v_max, stopping distance <= d), ending at rest: accelerate, cruise, brake."""
    if d <= 0.0 and v0 <= 0.0:
        return 0.0, 0.0
    # Peak speed: reached from v0 then braked to 0 within d, at most v_max.
    v_peak = min(v_max, math.sqrt(max(a_max * d + 0.5 * v0 * v0, v0 * v0)))
    t1 = (v_peak - v0) / a_max
    d1 = (v0 + v_peak) * 0.5 * t1
    t3 = v_peak / a_max
    d3 = 0.5 * v_peak * t3
    t2 = max(d - d1 - d3, 0.0) / v_peak if v_peak > 0.0 else 0.0
    if tau <= 0.0:
        return 0.0, v0
    if tau < t1:
        return v0 * tau + 0.5 * a_max * tau * tau, v0 + a_max * tau
    if tau < t1 + t2:
        return d1 + v_peak * (tau - t1), v_peak
    s = tau - t1 - t2
    if s < t3:
        return d1 + v_peak * t2 + v_peak * s - 0.5 * a_max * s * s, v_peak - a_max * s
    return d, 0.0


@dataclass(frozen=True)
class OffsetTransition:
    """The offset vector over time: from ``start`` (moving at ``v0``) at ``t0_s`` to ``target``.

    Components are the frame's (car: behind, left, up; local: north, east, up), metres. The
    path brakes ``v0`` to rest along its own direction at ``accel_max_m_s2``, then moves on a
    straight line to ``target`` with speed <= ``speed_max_m_s`` and acceleration
    <= ``accel_max_m_s2``, ending at rest: position and velocity are continuous, also across
    `retarget`. A transition whose start is its target is a constant offset.
    """

    frame: str
    t0_s: float
    start: np.ndarray
    v0: np.ndarray
    target: np.ndarray
    speed_max_m_s: float
    accel_max_m_s2: float

    @staticmethod
    def constant(frame: str, vector: ArrayLike, t_s: float, cfg: OffsetConfig) -> OffsetTransition:
        v = np.asarray(vector, dtype=float).copy()
        return OffsetTransition(frame, float(t_s), v, np.zeros(3), v.copy(), cfg.speed_max_m_s, cfg.accel_max_m_s2)

    def _brake(self) -> tuple[float, np.ndarray, np.ndarray]:
        """(braking time, where the braking ends, unit direction of v0)."""
        return self._shape[1:4]

    @functools.cached_property
    def _shape(self) -> tuple[float, float, np.ndarray, np.ndarray, float, np.ndarray | None]:
        """(|v0|, braking time, where the braking ends, unit direction of v0, length of the move
        after it, its unit direction or None): fixed per transition, computed once (`at` runs
        22 times a planning cycle; recomputing them was ~1 s CPU per simulated minute, issue 10)."""
        s0 = float(np.linalg.norm(self.v0))
        if s0 <= 1e-12:
            tb, p_stop, u = 0.0, self.start, np.zeros(3)
        else:
            u = self.v0 / s0
            tb = s0 / self.accel_max_m_s2
            p_stop = self.start + u * (0.5 * s0 * tb)
        rest = self.target - p_stop
        d = float(np.linalg.norm(rest))
        return s0, tb, p_stop, u, d, (rest / d if d > 1e-12 else None)

    def at(self, t_s: float) -> tuple[np.ndarray, np.ndarray]:
        """(offset, its rate) at ``t_s`` (before ``t0_s``: the start)."""
        tau = max(float(t_s) - self.t0_s, 0.0)
        a = self.accel_max_m_s2
        s0, tb, p_stop, u, d, w = self._shape
        if tau < tb:
            return self.start + u * (s0 * tau - 0.5 * a * tau * tau), u * (s0 - a * tau)
        if w is None:
            return self.target.copy(), np.zeros(3)
        dist, speed = _profile_1d(d, 0.0, self.speed_max_m_s, a, tau - tb)
        return p_stop + w * dist, w * speed

    def end_s(self) -> float:
        """When the offset reaches its target and rests."""
        return self._end_s

    @functools.cached_property
    def _end_s(self) -> float:
        """`end_s`, fixed per transition: computed once (it runs every planning cycle, issue 11)."""
        tb, p_stop, _ = self._brake()
        d = float(np.linalg.norm(self.target - p_stop))
        a, v = self.accel_max_m_s2, self.speed_max_m_s
        v_peak = min(v, math.sqrt(a * d))
        t_move = 2.0 * v_peak / a + (max(d - v_peak * v_peak / a, 0.0) / v_peak if v_peak > 0.0 else 0.0)
        return self.t0_s + tb + t_move

    def retarget(self, t_s: float, target: ArrayLike, frame: str | None = None, heading_rad: float = 0.0) -> OffsetTransition:
        """A new transition from where this one is at ``t_s`` (same velocity) to ``target``.

        ``frame`` other than this one's: the current offset and rate are expressed in the new
        frame first, with the car's heading ``heading_rad`` (ENU) at ``t_s``.
        """
        p, v = self.at(t_s)
        frame = self.frame if frame is None else frame
        if frame != self.frame:
            p = convert_frame(p, self.frame, frame, heading_rad)
            v = convert_frame(v, self.frame, frame, heading_rad)
        return OffsetTransition(frame, float(t_s), p, v, np.asarray(target, dtype=float).copy(),
                                self.speed_max_m_s, self.accel_max_m_s2)


def _car_to_enu(vec: np.ndarray, heading_rad: np.ndarray) -> np.ndarray:
    """(…, 3) car-frame (behind, left, up) to ENU (east, north, up) at ``heading_rad`` (…,)."""
    c, s = np.cos(heading_rad), np.sin(heading_rad)
    back, left = vec[..., 0], vec[..., 1]
    # forward = (c, s), left = (-s, c): offset = -behind * forward + left * left_unit
    return np.stack([-back * c - left * s, -back * s + left * c, vec[..., 2]], axis=-1)


def convert_frame(vector: ArrayLike, frm: str, to: str, heading_rad: float) -> np.ndarray:
    """One offset vector from frame ``frm`` to ``to`` (car: behind, left, up; local: north, east, up)."""
    vec = np.asarray(vector, dtype=float)
    if frm == to:
        return vec.copy()
    if frm == "car":
        e = _car_to_enu(vec, np.asarray(heading_rad))
        return np.array([e[1], e[0], e[2]])
    east, north = vec[1], vec[0]
    c, s = math.cos(heading_rad), math.sin(heading_rad)
    return np.array([-(east * c + north * s), -east * s + north * c, vec[2]])


def orbit_limits(cfg: OffsetConfig, lever_m: float) -> tuple[float, float, float]:
    """(heading rate, heading acceleration, heading jerk) limits for an offset ``lever_m`` from the car.

    Turning the car frame swings the offset point around the car at ``rate * lever`` with a
    centripetal acceleration ``rate^2 * lever``: the rate is held to ``orbit_speed_max_m_s /
    lever`` and ``sqrt(orbit_accel_max_m_s2 / lever)``, its change to ``orbit_accel_max_m_s2 /
    lever`` (PX4 Follow-Me limits its orbit the same way), never above
    ``heading_rate_max_rad_s``; the change of that change to ``orbit_jerk_max_m_s3 / lever`` (the
    offset point's tangential jerk: the autopilot's own jerk limit, ArduPilot PSC_JERK_XY, PX4
    MPC_JERK_AUTO, cannot follow an orbit acceleration that steps; 0: no jerk limit). Next to the
    car (no lever) only the rate limit applies. A car turning faster than that is followed with a
    lag: behind it means behind where it was heading.
    """
    if lever_m <= 1e-6:
        return cfg.heading_rate_max_rad_s, math.inf, math.inf
    a = cfg.orbit_accel_max_m_s2 / lever_m
    j = cfg.orbit_jerk_max_m_s3 / lever_m if cfg.orbit_jerk_max_m_s3 > 0.0 else math.inf
    return min(cfg.heading_rate_max_rad_s, cfg.orbit_speed_max_m_s / lever_m, math.sqrt(a)), a, j


def heading_spread_m(cfg: OffsetConfig, lever_m: float, dt_s: float, stages: int) -> float:
    """How far (m) the car-frame offset point can end from its predicted place after ``stages``
    steps of ``dt_s`` (the horizon).

    The prediction turns the offset with the tracker run along the car's predicted turn
    (`stage_headings`); the car's real turn may differ in any way, but the tracker's angular
    acceleration changes by at most ``j = orbit_jerk_max / lever`` per second (without a jerk
    limit its rate by ``a = orbit_accel_max / lever``) and its rate stays within ``w_max``
    (`orbit_limits`), so two futures part by at most ``2 j h^3 n (n+1) (n+2) / 6`` in angle
    (``j T^3 / 3`` as the tracker's ``n`` sub-steps ``h`` get finer; ``a h^2 n (n+1)``
    without a jerk limit) and ``2 w_max T``: the chord of that at ``lever_m``.

    The terminal set of the offset point is ``B_f`` (the car's reachable disk, ``V-bar N dt``)
    moved by the predicted offset and widened by this: without it the set holds the car's future
    but not the offset's, and on a car driving at V-bar (the inscribed polygon's apothem is 0.981
    V-bar N dt, the circle car's chord 0.994) the terminal rows bind every cycle and pull the
    plan's end back along the car's path, which 5 m behind a circling car is outward across the
    offset point's own circle (issue 12, offset4).
    """
    if lever_m <= 1e-6 or stages <= 0 or dt_s <= 0.0:
        return 0.0
    w_max, a_max, j_max = orbit_limits(cfg, lever_m)
    sub = max(1, math.ceil(dt_s / 0.05 - 1e-9))  # `track_heading`'s sub-steps
    h, n = dt_s / sub, stages * sub
    angle = 2.0 * w_max * n * h
    if math.isfinite(j_max):
        angle = min(angle, 2.0 * j_max * h ** 3 * n * (n + 1) * (n + 2) / 6.0)
    elif math.isfinite(a_max):
        angle = min(angle, a_max * h * h * n * (n + 1))
    return 2.0 * lever_m * math.sin(0.5 * min(angle, math.pi))


def _closing_limit(err: float, a_max: float, j_max: float, tau_w: float) -> float:
    """The fastest rate (>= 0) from which the heading still stops within ``|err|``: braking at
    ``a_max`` (``w^2 / 2a``), plus, under a jerk limit, the ramp of the braking itself (``w a / 2j``)
    and the rate's lag behind its demand (``2 w tau_w``: measured, no overshoot of a half-turn)."""
    e = abs(err)
    if not math.isfinite(j_max):
        return math.sqrt(2.0 * a_max * e)
    b = 0.5 * a_max / j_max + 2.0 * tau_w
    return a_max * (math.sqrt(b * b + 2.0 * e / a_max) - b)


def track_heading(h: float, w: float, target: float, turn_ff: float, dt: float, cfg: OffsetConfig,
                  lever_m: float, alpha: float = 0.0) -> tuple[float, float, float]:
    """One step of the heading tracker: (heading, rate, angular acceleration) after ``dt`` toward
    ``target`` turning at ``turn_ff`` (feed-forward), rate, its change and (``orbit_jerk_max_m_s3``)
    the change of that inside `orbit_limits`. A steady turn inside the limits is followed
    without lag; a sharp one is rounded off.

    Under a jerk limit the angular acceleration ``alpha`` is a state: it moves toward what
    would bring the rate onto its demand and stop there (``sqrt(2 j |rate error|)``, at most
    ``a_max``) by at most ``j dt``, so the offset point's acceleration around the car is
    continuous; without one the rate itself steps by at most ``a_max dt`` (and ``alpha`` is
    the last step's).
    """
    w_max, a_max, j_max = orbit_limits(cfg, lever_m)
    jerk_limited = math.isfinite(a_max) and math.isfinite(j_max)
    if jerk_limited and dt <= 0.0:
        return h, w, alpha
    steps = max(1, math.ceil(dt / 0.05 - 1e-9))
    h_dt = dt / steps
    tau_w = max(0.25 * cfg.heading_track_s, h_dt)  # the rate's own time constant: the loop critically damped
    for _ in range(steps):
        err = wrap_angle(target - h)
        if err * w < 0.0 and abs(err) > 0.5 * math.pi and abs(w) >= 0.5 * w_max:
            # Turning hard and more than half a turn behind (a car that turns faster than the orbit
            # limits): keep turning the same way, not back the short way round. The flip is where two
            # trackers fed slightly different headings (the estimate, the truth) part for good.
            err += math.copysign(2.0 * math.pi, w)
        closing = err / cfg.heading_track_s
        if math.isfinite(a_max):  # slow enough to stop on the target at the limited rate change
            closing = math.copysign(min(abs(closing), _closing_limit(err, a_max, j_max, tau_w)), err)
        w_des = min(max(turn_ff + closing, -w_max), w_max)
        if jerk_limited:
            e_w = w_des - w
            # ~ |e_w| / tau_w when small, ~ sqrt(2 j |e_w|) when large; it falls no faster than the jerk limit
            # lets alpha fall as the rate closes in (d a_des/dt = -j alpha / (alpha + j tau_w)): no overshoot.
            jt = j_max * tau_w
            a_des = math.copysign(min(a_max, math.sqrt(2.0 * j_max * abs(e_w) + jt * jt) - jt), e_w)
            alpha += min(max(a_des - alpha, -j_max * h_dt), j_max * h_dt)
            alpha = min(max(alpha, -a_max), a_max)
            w_new = min(max(w + alpha * h_dt, -w_max), w_max)
        else:
            w_new = w + min(max(w_des - w, -a_max * h_dt), a_max * h_dt)
            alpha = (w_new - w) / h_dt if h_dt > 0.0 else 0.0
        h = wrap_angle(h + w_new * h_dt)
        w = w_new
        target = target + turn_ff * h_dt
    return h, w, alpha


def stage_headings(heading: CarHeading, v_m_s: np.ndarray, dt_s: float, lever_m: ArrayLike) -> np.ndarray:
    """The car-frame heading at each stage: the tracker's state now (``heading``) at stage 0,
    then the same tracker run along the prediction's turn (velocities ``v_m_s`` (N+1, 2)).

    The target turns as the predicted velocity turns, starting from the smoothed target: the
    predicted *direction* would put the velocity's noise, which the smoothing removed, back into
    every later stage (and into the reference's end point). ``lever_m`` (N+1,) the offset's
    horizontal length per stage.
    """
    cfg = heading.cfg
    v = np.asarray(v_m_s, dtype=float)
    n1 = v.shape[0]
    lever = np.broadcast_to(np.asarray(lever_m, dtype=float), (n1,))
    out = np.empty(n1)
    if heading.heading_rad is None:  # FollowOffset.goal updates it first; offset_enu starts one from an angle
        raise PlanningError("stage_headings: the heading tracker has not started (no CarHeading.update yet)")
    h, w, alpha, target = heading.heading_rad, heading.rate_rad_s, heading.accel_rad_s2, heading.target_rad
    out[0] = h
    speed = np.hypot(v[:, 0], v[:, 1])
    direction = np.arctan2(v[:, 1], v[:, 0])
    moving = speed >= cfg.heading_min_speed_m_s
    for k in range(1, n1):
        turn = (wrap_angle(direction[k] - direction[k - 1]) / dt_s - heading.turn_bias_rad_s
                if moving[k] and moving[k - 1] else 0.0)
        h, w, alpha = track_heading(h, w, target, turn, dt_s, cfg, float(lever[k]), alpha)
        target = target + turn * dt_s
        out[k] = h
    return out


def offset_enu(prediction: CarPrediction, transition: OffsetTransition, heading: CarHeading | float,
               cfg: OffsetConfig) -> np.ndarray:
    """The offset (east, north, up) at each stage ``k = 0..N`` of ``prediction``, (N+1, 3), m.

    Stage ``k`` is at ``prediction.t_s + k*dt``: the transition is evaluated there, and in the
    car frame it is turned by that stage's heading (`stage_headings` from ``heading``, the
    `CarHeading` at ``prediction.t_s``; a bare angle is a heading at rest on its target).
    """
    n1 = prediction.p_m.shape[0]
    resting = prediction.t_s >= transition.end_s()  # the same vector at every stage (the usual case)
    if resting:
        vec = np.tile(transition.target, (n1, 1))
    else:
        t = prediction.t_s + prediction.dt_s * np.arange(n1)
        vec = np.array([transition.at(tk)[0] for tk in t])
    if resting and vec[0, 0] == 0.0 and vec[0, 1] == 0.0:  # straight above: no heading to turn by (issue 11: time)
        out = np.zeros((n1, 3))
        out[:, 2] = vec[:, 2]
        return out
    if transition.frame == "local":
        return np.stack([vec[:, 1], vec[:, 0], vec[:, 2]], axis=1)
    if not isinstance(heading, CarHeading):
        angle = float(heading)
        heading = CarHeading(cfg)
        heading.heading_rad = heading.target_rad = angle
    lever = np.hypot(vec[:, 0], vec[:, 1])
    if not lever.any():  # straight above the car: the heading turns nothing (skipping its tracker: issue 10)
        return _car_to_enu(vec, np.zeros(n1))
    return _car_to_enu(vec, stage_headings(heading, prediction.v_m_s, prediction.dt_s, lever))


def predicted_turn_rate(prediction: CarPrediction) -> float:
    """The turn rate of the predicted velocity over the first step (rad/s; 0 when too slow)."""
    v = np.asarray(prediction.v_m_s, dtype=float)
    if v.shape[0] < 2:
        return 0.0
    (x0, y0), (x1, y1) = v[:2].tolist()  # Python floats: math on numpy scalars costs more (issue 11)
    if min(math.hypot(x0, y0), math.hypot(x1, y1)) < 1e-6:
        return 0.0
    return wrap_angle(math.atan2(y1, x1) - math.atan2(y0, x0)) / prediction.dt_s


class CarHeading:
    """The car-frame offset's heading: the car's velocity direction, smoothed and orbit-limited.

    The *target* is the velocity's direction, low-passed over ``heading_smoothing_s`` around the
    predicted turn (its noise times the offset's lever arm is position error), held while the
    car is slower than ``heading_min_speed_m_s``; before the car ever moved fast enough, its
    body heading when known, else +x (East). The *heading* follows the target through
    `track_heading` (time constant ``heading_track_s``, turn feed-forward, `orbit_limits`).
    """

    def __init__(self, cfg: OffsetConfig) -> None:
        self.cfg = cfg
        self.heading_rad: float | None = None
        self.rate_rad_s = 0.0
        self.accel_rad_s2 = 0.0  # the tracker's angular acceleration (a state under the jerk limit)
        self.turn_rad_s = math.nan  # the low-passed turn rate (turn_smoothing_s), NaN until moving
        self.turn_bias_rad_s = 0.0  # the raw turn rate minus that: taken off the prediction's turns
        self.target_rad = 0.0
        self._t_s = math.nan

    def update(self, t_s: float, v_m_s: ArrayLike, body_heading_rad: float = math.nan, turn_rate_rad_s: float = math.nan,
               smoothing_s: float | None = None, lever_m: float = 0.0) -> float:
        """The heading at ``t_s`` (ENU, rad) from the car's velocity ``v_m_s`` (2,), turning at
        ``turn_rate_rad_s`` (NaN: from the direction's own change), ``lever_m`` from the car."""
        vx, vy = np.asarray(v_m_s, dtype=float)[:2].tolist()  # Python floats (issue 11: time)
        speed = math.hypot(vx, vy) if math.isfinite(vx) and math.isfinite(vy) else 0.0
        direction = math.atan2(vy, vx) if speed > 0.0 else math.nan
        moving = speed >= self.cfg.heading_min_speed_m_s
        tau = self.cfg.heading_smoothing_s if smoothing_s is None else smoothing_s
        if self.heading_rad is None:
            start = direction if moving else body_heading_rad if math.isfinite(body_heading_rad) else 0.0
            self.heading_rad = self.target_rad = start
            self._t_s = float(t_s)
            self._direction = direction if moving else math.nan
            return self.heading_rad
        dt = max(t_s - self._t_s, 0.0)
        turn = 0.0
        if moving:
            if math.isfinite(turn_rate_rad_s):
                turn = turn_rate_rad_s
            elif math.isfinite(self._direction) and dt > 0.0:
                turn = wrap_angle(direction - self._direction) / dt
            tau_turn = self.cfg.turn_smoothing_s if smoothing_s is None else 0.0
            if tau_turn > 0.0:
                # The turn rate's own noise (the car filter's yaw rate: ~0.013 rad/s on the circle) turns
                # the offset's feed-forward and every stage of its prediction: low-passed, and the
                # prediction's turns shifted by what it removed (`stage_headings`).
                raw = turn
                self.turn_rad_s = turn if not math.isfinite(self.turn_rad_s) else (
                    self.turn_rad_s + min(dt / tau_turn, 1.0) * (turn - self.turn_rad_s))
                turn = self.turn_rad_s
                self.turn_bias_rad_s = raw - turn
            if tau > 0.0:
                predicted = self.target_rad + turn * dt
                self.target_rad = wrap_angle(predicted + min(dt / tau, 1.0) * wrap_angle(direction - predicted))
            else:
                self.target_rad = direction
        else:
            self.turn_rad_s = math.nan
            self.turn_bias_rad_s = 0.0
        self._direction = direction if moving else math.nan
        # The tracker runs toward the new target (already advanced by the turn): no feed-forward
        # drift of the target inside the step.
        self.heading_rad, self.rate_rad_s, self.accel_rad_s2 = track_heading(
            self.heading_rad, self.rate_rad_s, self.target_rad - turn * dt, turn, dt, self.cfg, lever_m,
            self.accel_rad_s2)
        self._t_s = float(t_s)
        return self.heading_rad


@dataclass(frozen=True)
class OffsetGoal:
    """What the planner aims at: the offset point over the horizon.

    ``prediction`` is the car's prediction moved by the offset (p, v, a of the offset point,
    (N+1, 2); the derivatives of a turning or changing offset included); ``up_m``, ``up_v_m_s``,
    ``up_a_m_s2`` (N+1,) its height; ``offset_enu_m`` (N+1, 3) the offset itself;
    ``terminal_centre_m`` (2,) the centre of the terminal set: the car now plus the offset at
    the horizon's end (``B_f`` holds the car at ``t + N*dt``, so ``B_f`` + that offset holds the
    offset point); ``terminal_margin_m`` how much wider than ``B_f`` it is: the car-frame
    offset's own spread over the horizon (`heading_spread_m`), 0 for a local or no lever.
    """

    prediction: CarPrediction
    up_m: np.ndarray
    up_v_m_s: np.ndarray
    up_a_m_s2: np.ndarray
    offset_enu_m: np.ndarray
    terminal_centre_m: np.ndarray
    terminal_margin_m: float = 0.0


def goal_from(prediction: CarPrediction, off: np.ndarray, terminal_margin_m: float = 0.0) -> OffsetGoal:
    """The `OffsetGoal` of ``prediction`` moved by the per-stage offset ``off`` (N+1, 3), its
    terminal set ``terminal_margin_m`` wider than ``B_f``."""
    dt = prediction.dt_s
    n1 = off.shape[0]
    if not (off[1:] - off[:1]).any():  # a resting offset: no rates (issue 11: the gradients cost ~10 % of a cycle)
        d1 = d2 = np.zeros_like(off)
    elif n1 >= 3:
        # Second-order edges: the reference's end state is the last stage's, and first-order edge
        # differences of a turning offset miss its centripetal acceleration by half.
        d1 = np.gradient(off, dt, axis=0, edge_order=2)
        d2 = np.gradient(d1, dt, axis=0, edge_order=2)
    elif n1 == 2:
        d1 = np.repeat((off[1:] - off[:1]) / dt, 2, axis=0)
        d2 = np.zeros_like(off)
    else:
        d1 = d2 = np.zeros_like(off)
    moved = dataclasses.replace(
        prediction,
        p_m=prediction.p_m + off[:, :2],
        v_m_s=prediction.v_m_s + d1[:, :2],
        a_m_s2=prediction.a_m_s2 + d2[:, :2],
        centre_m=prediction.centre_m + off[-1, :2],
    )
    return OffsetGoal(moved, off[:, 2].copy(), d1[:, 2].copy(), d2[:, 2].copy(), off, prediction.p_m[0] + off[-1, :2],
                      float(terminal_margin_m))


@functools.lru_cache(maxsize=8)
def _above_constants(n1: int, up_m: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(offset (n1, 3), its height (n1,), zeros (n1,)) of an offset resting ``up_m`` straight above
    the car: read-only, shared by every cycle's goal (issue 11: time)."""
    off = np.zeros((n1, 3))
    off[:, 2] = up_m
    up, zero = off[:, 2].copy(), np.zeros(n1)
    for a in (off, up, zero):
        a.flags.writeable = False
    return off, up, zero


def _goal_above(prediction: CarPrediction, up_m: float) -> OffsetGoal:
    """`goal_from` for an offset resting ``up_m`` straight above the car, without its general steps:
    the offset point's prediction is the car's own (`goal_from` adds zeros to it, which changes no
    value but a -0.0 to +0.0); the offset's arrays are read-only and shared."""
    off, up, zero = _above_constants(prediction.p_m.shape[0], up_m)
    return OffsetGoal(prediction, up, zero, zero, off, prediction.p_m[0])


class FollowOffset:
    """The planner's offset state: the current transition and the car-frame heading.

    ``goal(t_s, prediction, body_heading_rad)`` once per planning cycle; ``set(t_s, frame,
    vector)`` changes the offset (validated first: nothing changes on bad input).
    """

    def __init__(self, cfg: OffsetConfig, follow_height_m: float) -> None:
        frame, vec = offset_vector(cfg, follow_height_m)
        self.cfg = cfg
        self.transition = OffsetTransition.constant(frame, check_offset(frame, vec, cfg), -math.inf, cfg)
        self.heading = CarHeading(cfg)
        self.history: list[OffsetTransition] = [self.transition]  # every transition, in time order

    def goal(self, t_s: float, prediction: CarPrediction, body_heading_rad: float = math.nan) -> OffsetGoal:
        tr = self.transition
        target = tr.target
        if prediction.t_s >= tr.end_s() and target[0] == 0.0 and target[1] == 0.0:
            # Resting straight above the car (the default): no lever, nothing to turn (issue 11:
            # time). The heading still tracks the car, for a later car-frame offset to start from.
            self.heading.update(t_s, prediction.v_m_s[0], body_heading_rad, predicted_turn_rate(prediction), lever_m=0.0)
            return _goal_above(prediction, float(target[2]))
        vec, _ = tr.at(t_s)
        lever = math.hypot(vec[0], vec[1]) if tr.frame == "car" else 0.0
        self.heading.update(t_s, prediction.v_m_s[0], body_heading_rad, predicted_turn_rate(prediction), lever_m=lever)
        off = offset_enu(prediction, tr, self.heading, self.cfg)
        margin = 0.0
        if tr.frame == "car":
            margin = heading_spread_m(self.cfg, math.hypot(off[-1, 0], off[-1, 1]), prediction.dt_s, off.shape[0] - 1)
        return goal_from(prediction, off, margin)

    def set(self, t_s: float, frame: str, vector: ArrayLike) -> OffsetTransition:
        """Move to ``vector`` in ``frame`` from now (``t_s``) on; `PlanningError` on bad input."""
        target = check_offset(frame, vector, self.cfg)
        heading = self.heading.heading_rad if self.heading.heading_rad is not None else 0.0
        self.transition = self.transition.retarget(t_s, target, frame, heading)
        self.history.append(self.transition)
        return self.transition

    def current(self, t_s: float) -> tuple[str, np.ndarray, np.ndarray]:
        """(frame, offset now, target) in the transition's frame."""
        p, _ = self.transition.at(t_s)
        return self.transition.frame, p, self.transition.target.copy()


def offset_points(t_s: ArrayLike, car_p_m: ArrayLike, car_v_m_s: ArrayLike, history: list[OffsetTransition],
                  cfg: OffsetConfig, body_heading_rad: Sequence[float] | np.ndarray | None = None) -> np.ndarray:
    """The offset point (east, north, up) of a car track, (n, 3): for the tracking error.

    ``t_s`` (n,) increasing, ``car_p_m`` / ``car_v_m_s`` (n, 2) the (true) car; ``history`` the
    transitions in force (`FollowOffset.history`: at each time the latest that started by then).
    The car frame turns with the car's own velocity direction under the `CarHeading` rule, so
    a heading the planner estimated wrong shows as error, not as a moved target.
    """
    t = np.asarray(t_s, dtype=float)
    p = np.asarray(car_p_m, dtype=float)
    v = np.asarray(car_v_m_s, dtype=float)
    if p.shape != (t.size, 2) or v.shape != (t.size, 2):
        raise PlanningError(f"offset_points: expected car (n, 2) for n = {t.size} times, got {p.shape}, {v.shape}")
    starts = np.array([tr.t0_s for tr in history])
    heading = CarHeading(cfg)
    out = np.empty((t.size, 3))
    for i in range(t.size):
        tr = history[max(int(np.searchsorted(starts, t[i], side="right")) - 1, 0)]
        hint = math.nan if body_heading_rad is None else float(body_heading_rad[i])
        vec, _ = tr.at(t[i])
        # The true heading needs no smoothing; the orbit limits define the offset point.
        h = heading.update(t[i], v[i], hint, smoothing_s=0.0, lever_m=math.hypot(vec[0], vec[1]))
        off = np.array([vec[1], vec[0], vec[2]]) if tr.frame == "local" else _car_to_enu(vec, np.asarray(h))
        out[i, :2] = p[i] + off[:2]
        out[i, 2] = off[2]
    return out
