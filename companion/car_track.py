"""The car as the planner sees it: measurements -> Kalman filter -> the planner's input type.

`estimation` and `planner` do not know each other (DESIGN.md §1); this is where the car
filter's estimate becomes a `planner.types.CarMeasurement`.

**Re-acquisition and the bounded approach (issue 8).** When the filter restarts its track (a
confirmed jump, or lost and back) more than ``reacquire_distance_m`` from where its last
estimate put the car at that time, `CarTrack.reacquired` is set; the loop then holds
(``safe_hold``) and, when the chase resumes, calls `CarTrack.start_approach` from the
vehicle's position. Until the approach ends, the planner is not given the car but an
`Approach` point that starts at the vehicle and moves with the car's velocity plus at most
``approach_speed_m_s`` toward it, so the vehicle's speed stays near ``|v_car| +
approach_speed_m_s`` (never the planner's top speed) and the MPC tracks a point that never
jumps; once that point is within ``approach_done_m`` of the car, the car itself is chased.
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


class Approach:
    """A point closing on the car at bounded speed (module docstring); pure given its inputs."""

    def __init__(self, t_s: float, p_m, speed_m_s: float, done_m: float) -> None:
        self.t_s = float(t_s)
        self.p_m = np.array(p_m, dtype=float)[:2]
        self.v_m_s = np.zeros(2)
        self.speed_m_s = float(speed_m_s)
        self.done_m = float(done_m)
        self.done = False

    def advance(self, est: CarEstimate) -> CarMeasurement:
        """The approach point at ``est.t_s``, as the planner's car; sets `done` when it reached the car."""
        dt = max(0.0, est.t_s - self.t_s)
        self.t_s = est.t_s
        car_v = np.array(est.v_m_s, dtype=float)
        p = self.p_m + car_v * dt  # ride along with the car ...
        gap = np.array(est.p_m, dtype=float) - p
        d = float(np.linalg.norm(gap))
        close = min(d, self.speed_m_s * dt)  # ... and close on it at the bounded speed, never past it
        p = p + (gap / d * close if d > 0.0 else 0.0)
        self.p_m = p
        closing = gap / d * self.speed_m_s if d > self.done_m else np.zeros(2)
        self.v_m_s = car_v + closing
        self.done = float(np.linalg.norm(np.array(est.p_m) - p)) <= self.done_m
        heading = math.atan2(self.v_m_s[1], self.v_m_s[0]) if np.linalg.norm(self.v_m_s) > 1e-6 else float(est.heading_rad)
        return CarMeasurement(t_s=est.t_s, p_m=p.copy(), v_m_s=self.v_m_s.copy(), heading_rad=heading,
                              yaw_rate_rad_s=0.0)


class CarTrack:
    """Feeds car observations to the filter and hands the planner filtered states.

    Parameters
    ----------
    cfg : CarFilterConfig
    reacquire_distance_m, approach_speed_m_s, approach_done_m : float
        ``safety`` settings of the re-acquisition rule (module docstring).
    """

    def __init__(self, cfg: CarFilterConfig, reacquire_distance_m: float = math.inf,
                 approach_speed_m_s: float = 3.0, approach_done_m: float = 0.5) -> None:
        self.filter = CarFilter(cfg)
        self.invalid = 0
        self.reacquire_distance_m = reacquire_distance_m
        self.approach_speed_m_s = approach_speed_m_s
        self.approach_done_m = approach_done_m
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
        restarts = f.counters.reinitialised
        accepted = f.update(obs)
        if accepted and before is not None and f.counters.reinitialised > restarts:
            jump = float(np.linalg.norm(f.estimate(obs.t_s).p_m - before))
            if jump > self.reacquire_distance_m:
                self.reacquired = True
                self.reacquisitions += 1
                self.last_jump_m = jump
                self.approach = None
                _log.warning("car re-acquired %.1f m from its last estimate: hold, then a bounded approach", jump)
        return accepted

    def start_approach(self, t_s: float, from_p_m) -> None:
        """Chase an `Approach` point from ``from_p_m`` (the vehicle) until it reaches the car."""
        self.approach = Approach(t_s, from_p_m, self.approach_speed_m_s, self.approach_done_m)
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
