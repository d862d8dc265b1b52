"""The car as the planner sees it: measurements -> Kalman filter -> the planner's input type.

`estimation` and `planner` do not know each other (DESIGN.md §1); this is where the car
filter's estimate becomes a `planner.types.CarMeasurement`.
"""

from __future__ import annotations

import math

import numpy as np

from estimation.car_filter import CarFilter
from estimation.config import CarFilterConfig
from estimation.types import CarEstimate, CarObservation, EstimationError, Freshness
from planner.types import CarMeasurement


class CarTrack:
    """Feeds car observations to the filter and hands the planner filtered states."""

    def __init__(self, cfg: CarFilterConfig) -> None:
        self.filter = CarFilter(cfg)
        self.invalid = 0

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
        return self.filter.update(obs)

    @property
    def ready(self) -> bool:
        return self.filter.ready

    def estimate(self, t_s: float) -> CarEstimate:
        return self.filter.estimate(t_s)

    def planner_input(self, t_s: float) -> tuple[CarMeasurement, Freshness]:
        """The filtered car at ``t_s`` as the planner's input, with its freshness."""
        est = self.filter.estimate(t_s)
        return to_planner(est), est.freshness


def to_planner(est: CarEstimate) -> CarMeasurement:
    return CarMeasurement(
        t_s=est.t_s,
        p_m=np.array(est.p_m, dtype=float),
        v_m_s=np.array(est.v_m_s, dtype=float),
        heading_rad=float(est.heading_rad),
        yaw_rate_rad_s=float(est.yaw_rate_rad_s),
    )
