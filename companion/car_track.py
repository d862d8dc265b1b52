"""The car as the planner sees it: measurements -> Kalman filter -> the planner's input type.

`estimation` and `planner` do not know each other (DESIGN.md §1); this is where the car
filter's estimate becomes a `planner.types.CarMeasurement`.

**Re-acquisition and the bounded approach (issue 8).** When the filter accepts a fix (a
confirmed jump, a track lost and back, or a fix its gates let through) more than
``reacquire_distance_m`` from where its last estimate put the car at that time,
`CarTrack.reacquired` is set; the loop then holds
(``safe_hold``) and, when the chase resumes, calls `CarTrack.start_approach` from the
vehicle's position. Until the approach ends, the planner is not given the car but an
`Approach` point that starts at the vehicle, at rest, and moves with the car's velocity plus a
closing speed of at most ``approach_speed_m_s`` (braking near the car), its velocity changing
by at most ``approach_accel_m_s2``: the vehicle's speed stays near ``|v_car| +
approach_speed_m_s`` (never the planner's top speed), the MPC tracks a point that never jumps,
and it arrives with the car's velocity; once the point moves with the car within
``approach_done_m`` of it, the car itself is chased.
"""

from __future__ import annotations

import logging
import math

import numpy as np

from estimation.car_filter import CarFilter
from estimation.config import CarFilterConfig
from estimation.types import CarEstimate, CarObservation, EstimationError, Freshness
from planner.types import CarMeasurement

_log = logging.getLogger("companion")


APPROACH_DONE_REL_SPEED_M_S = 0.5  # the approach hands over only once the point moves with the car


class Approach:
    """A point closing on the car at bounded speed and acceleration (module docstring).

    Its velocity goes toward the car's velocity plus a closing speed of at most ``speed_m_s``
    that brakes as ``sqrt(2 a d)`` near the car, changing by at most ``accel_m_s2`` (so the
    vehicle is never asked for a velocity step, and arrives with the car's velocity instead of
    flying past it), and is at most the gap over ``lookahead_s`` (the planner's horizon: its
    constant-velocity prediction of the point then never passes the car); it hands over to the car within ``done_m`` and
    `APPROACH_DONE_REL_SPEED_M_S` of it. Pure given its inputs (times come with the estimates).
    """

    def __init__(self, t_s: float, p_m, speed_m_s: float, done_m: float, accel_m_s2: float,
                 lookahead_s: float = 0.0) -> None:
        self.t_s = float(t_s)
        self.lookahead_s = float(lookahead_s)
        self.p_m = np.array(p_m, dtype=float)[:2]
        self.v_m_s = np.zeros(2)
        self.speed_m_s = float(speed_m_s)
        self.done_m = float(done_m)
        self.accel_m_s2 = float(accel_m_s2)
        self.done = False

    def advance(self, est: CarEstimate) -> CarMeasurement:
        """The approach point at ``est.t_s``, as the planner's car; sets `done` when it reached the car."""
        dt = max(0.0, est.t_s - self.t_s)
        self.t_s = est.t_s
        car_p = np.array(est.p_m, dtype=float)
        car_v = np.array(est.v_m_s, dtype=float)
        gap = car_p - self.p_m
        d = float(np.linalg.norm(gap))
        left = max(d - 0.5 * self.done_m, 0.0)
        # The braking curve v(d) = a T (sqrt(1 + 2 d / (a T^2)) - 1): sqrt(2 a d) far from the car
        # (braking at a), d / T close to it (the planner predicts this point T = lookahead_s ahead
        # at its velocity: that prediction must not pass the car either), never more than a.
        a, T = self.accel_m_s2, self.lookahead_s
        braking = a * T * (math.sqrt(1.0 + 2.0 * left / (a * T * T)) - 1.0) if T > 0.0 else math.sqrt(2.0 * a * left)
        closing = min(self.speed_m_s, braking)
        want = car_v + (gap / d * closing if d > 1e-9 else 0.0)
        dv = want - self.v_m_s
        n = float(np.linalg.norm(dv))
        limit = self.accel_m_s2 * dt
        self.v_m_s = self.v_m_s + (dv * (limit / n) if n > limit else dv)
        self.p_m = self.p_m + self.v_m_s * dt
        self.done = (float(np.linalg.norm(car_p - self.p_m)) <= self.done_m
                     and float(np.linalg.norm(self.v_m_s - car_v)) <= APPROACH_DONE_REL_SPEED_M_S)
        speed = float(np.linalg.norm(self.v_m_s))
        heading = math.atan2(self.v_m_s[1], self.v_m_s[0]) if speed > 1e-6 else float(est.heading_rad)
        return CarMeasurement(t_s=est.t_s, p_m=self.p_m.copy(), v_m_s=self.v_m_s.copy(), heading_rad=heading,
                              yaw_rate_rad_s=0.0)


class CarTrack:
    """Feeds car observations to the filter and hands the planner filtered states.

    Parameters
    ----------
    cfg : CarFilterConfig
    reacquire_distance_m, approach_speed_m_s, approach_done_m, approach_accel_m_s2 : float
        ``safety`` settings of the re-acquisition rule (module docstring).
    lookahead_s : float
        The planner's horizon (s), see `Approach`.
    """

    def __init__(self, cfg: CarFilterConfig, reacquire_distance_m: float = math.inf,
                 approach_speed_m_s: float = 3.0, approach_done_m: float = 0.5,
                 approach_accel_m_s2: float = 1.5, lookahead_s: float = 0.0) -> None:
        self.filter = CarFilter(cfg)
        self.invalid = 0
        self.reacquire_distance_m = reacquire_distance_m
        self.approach_speed_m_s = approach_speed_m_s
        self.approach_done_m = approach_done_m
        self.approach_accel_m_s2 = approach_accel_m_s2
        self.lookahead_s = lookahead_s
        self.reacquired = False  # set on a far re-acquisition; the loop clears it
        self.reacquisitions = 0
        self.last_jump_m = math.nan
        self.approach: Approach | None = None

    def observe(self, t_s: float, p_m, v_m_s=None, heading_rad=math.nan, yaw_rate_rad_s=math.nan) -> bool:
        """One measurement (local ENU, stamped on our clock); False when dropped."""
        try:
            obs = CarObservation(
                t_s=float(t_s),
                p_m=np.asarray(p_m, dtype=float),
                v_m_s=None if v_m_s is None else np.asarray(v_m_s, dtype=float),
                heading_rad=float(heading_rad),
                yaw_rate_rad_s=float(yaw_rate_rad_s),
            )
        except EstimationError:
            self.invalid += 1
            return False
        f = self.filter
        before = f.estimate(obs.t_s).p_m if f.ready and math.isfinite(obs.t_s) else None
        accepted = f.update(obs)
        if accepted and before is not None:
            # However the filter took it (a confirmed jump, a lost track, a wide gate), a fix this
            # far from where the track put the car is a re-acquisition.
            jump = float(np.linalg.norm(obs.p_m - before))
            if jump > self.reacquire_distance_m:
                self.reacquired = True
                self.reacquisitions += 1
                self.last_jump_m = jump
                self.approach = None
                _log.warning("car re-acquired %.1f m from its last estimate: hold, then a bounded approach", jump)
        return accepted

    def start_approach(self, t_s: float, from_p_m) -> None:
        """Chase an `Approach` point from ``from_p_m`` (the vehicle) until it reaches the car."""
        self.approach = Approach(t_s, from_p_m, self.approach_speed_m_s, self.approach_done_m, self.approach_accel_m_s2,
                                 self.lookahead_s)
        _log.info("approach from (%.1f, %.1f) m at up to %.1f m/s on top of the car's speed",
                  self.approach.p_m[0], self.approach.p_m[1], self.approach_speed_m_s)

    @property
    def ready(self) -> bool:
        return self.filter.ready

    def estimate(self, t_s: float) -> CarEstimate:
        return self.filter.estimate(t_s)

    def planner_input(self, t_s: float) -> tuple[CarMeasurement, Freshness]:
        """The filtered car at ``t_s`` as the planner's input (the approach point while one runs), with its freshness."""
        est = self.filter.estimate(t_s)
        if self.approach is not None:
            car = self.approach.advance(est)
            if self.approach.done:
                _log.info("approach done at t=%.2f s: chasing the car", t_s)
                self.approach = None
            return car, est.freshness
        return to_planner(est), est.freshness


def to_planner(est: CarEstimate) -> CarMeasurement:
    return CarMeasurement(
        t_s=est.t_s,
        p_m=np.array(est.p_m, dtype=float),
        v_m_s=np.array(est.v_m_s, dtype=float),
        heading_rad=float(est.heading_rad),
        yaw_rate_rad_s=float(est.yaw_rate_rad_s),
    )
