"""Ground truth for the metrics (DESIGN.md §4): the true quad and car, both in ENU.

The tracking error the paper plots is the horizontal distance between the *true* quad and the
*true* car, not estimates; ``TruthRecorder`` keeps both at every ``record(t)`` call.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from link.frames import ned_to_enu_floats
from sitl_mock.car import CarTrajectory
from sitl_mock.vehicle import VehicleSim, VehicleSimError


@dataclass(frozen=True)
class TruthArrays:
    """Recorded truth, one row per ``record`` call.

    Attributes
    ----------
    t_s : (n,) times [s].
    quad_p_enu_m, quad_v_enu_m_s : (n, 3) quad position [m] and velocity [m/s], ENU.
    car_p_enu_m, car_v_enu_m_s : (n, 2) car position [m] and velocity [m/s], ENU.
    car_heading_rad : (n,) car heading.
    horizontal_error_m : (n,) horizontal distance quad-car [m].
    """

    t_s: np.ndarray
    quad_p_enu_m: np.ndarray
    quad_v_enu_m_s: np.ndarray
    car_p_enu_m: np.ndarray
    car_v_enu_m_s: np.ndarray
    car_heading_rad: np.ndarray
    horizontal_error_m: np.ndarray


class TruthRecorder:
    """Records the vehicle's and the car's true states at the times it is told."""

    def __init__(self, vehicle: VehicleSim, car: CarTrajectory) -> None:
        self.vehicle = vehicle
        self.car = car
        self._rows: list[tuple[float, ...]] = []

    def __len__(self) -> int:
        return len(self._rows)

    def record(self, t_s: float) -> None:
        """Record both at ``t_s``; the vehicle must have been advanced to exactly that time."""
        tr = self.vehicle.truth()
        if not (math.isfinite(t_s) and abs(tr.t_s - t_s) <= 1e-6):
            raise VehicleSimError(f"truth record at t = {t_s!r} s but the vehicle is at t = {tr.t_s} s; "
                                  "advance the vehicle first")
        if self._rows and t_s < self._rows[-1][0]:
            raise VehicleSimError(f"truth record at t = {t_s} s is before the previous record ({self._rows[-1][0]} s)")
        car = self.car.state(t_s)
        # Floats, not arrays: the MAVLink lock-step records every tick.
        p, v = ned_to_enu_floats(tr.p_ned_m), ned_to_enu_floats(tr.v_ned_m_s)
        self._rows.append((float(t_s), *p, *v, *car.p_enu_m, *car.v_enu_m_s, car.heading_rad))

    def arrays(self) -> TruthArrays:
        """Everything recorded so far as arrays."""
        a = np.array(self._rows, dtype=float).reshape(-1, 12)
        quad_p, car_p = a[:, 1:4], a[:, 7:9]
        return TruthArrays(
            t_s=a[:, 0],
            quad_p_enu_m=quad_p,
            quad_v_enu_m_s=a[:, 4:7],
            car_p_enu_m=car_p,
            car_v_enu_m_s=a[:, 9:11],
            car_heading_rad=a[:, 11],
            horizontal_error_m=np.hypot(quad_p[:, 0] - car_p[:, 0], quad_p[:, 1] - car_p[:, 1]),
        )
