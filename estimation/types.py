"""Values that enter and leave the filters: frozen dataclasses, local ENU, SI, units in names.

Frames follow DESIGN.md §2: x East, y North, z Up; headings from +x counter-clockwise, wrapped
to (-pi, pi]. `companion` converts `link`'s decoded messages into the observations below and
hands car estimates to the planner as the planner's own ``CarMeasurement``.

Observations check their *shapes* when built (a wrong shape is a programming error and raises
`EstimationError`); their *values* are checked by the filters, which drop and count non-finite
or out-of-range data instead of raising, so one bad packet never stops the loop.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass
from typing import Any

import numpy as np

# Index of each state in the paper's order X = [x, vx, theta, dtheta, y, vy, phi, dphi, z, vz].
IX, IVX, ITH, IDTH, IY, IVY, IPHI, IDPHI, IZ, IVZ = range(10)
N_VEHICLE_STATES = 10


class EstimationError(ValueError):
    """Bad estimation input or configuration: wrong shape, invalid setting, no estimate yet."""


class Freshness(str, enum.Enum):
    """How old the last accepted measurement is at the query time (staleness is state).

    FRESH up to ``stale_after_s``, STALE up to ``lost_after_s``, LOST beyond (PX4's target
    estimator habit: a target not heard for a while is *lost*, not "old data").
    """

    FRESH = "fresh"
    STALE = "stale"
    LOST = "lost"

    @classmethod
    def from_age(cls, age_s: float, stale_after_s: float, lost_after_s: float) -> Freshness:
        """Classify ``age_s`` (s) by the two thresholds (s); boundaries belong to the fresher side."""
        if age_s <= stale_after_s:
            return cls.FRESH
        if age_s <= lost_after_s:
            return cls.STALE
        return cls.LOST


def _frozen_vector(owner: object, name: str, value: object, n: int) -> None:
    """Store ``value`` on ``owner`` as a read-only float copy of shape (n,), or raise."""
    try:
        arr = np.array(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise EstimationError(f"{type(owner).__name__}.{name}: expected {n} numbers, got {value!r}") from exc
    if arr.shape != (n,):
        raise EstimationError(f"{type(owner).__name__}.{name}: expected shape ({n},), got {arr.shape}")
    arr.setflags(write=False)
    object.__setattr__(owner, name, arr)


def _float_field(owner: object, name: str, value: Any) -> None:
    # Any: the caller's field holds whatever was passed in; float() is the check.
    try:
        object.__setattr__(owner, name, float(value))
    except (TypeError, ValueError) as exc:
        raise EstimationError(f"{type(owner).__name__}.{name}: expected a number, got {value!r}") from exc


@dataclass(frozen=True)
class CarObservation:
    """One car measurement with the sender's time stamp, local ENU.

    Parameters
    ----------
    t_s : float
        Measurement time on the companion's monotonic clock (s), already offset-corrected.
    p_m : (2,) array
        Position, x East and y North (m).
    v_m_s : (2,) array or None
        Velocity (m/s); None when the source does not send it.
    heading_rad : float
        The car body's heading from +x counter-clockwise (rad); NaN when absent.
    yaw_rate_rad_s : float
        Body yaw rate, counter-clockwise positive (rad/s); NaN when absent.
    pos_sigma_m : float
        Position standard deviation per axis (m); NaN means "use the filter's configured value".
    """

    t_s: float
    p_m: np.ndarray
    v_m_s: np.ndarray | None = None
    heading_rad: float = math.nan
    yaw_rate_rad_s: float = math.nan
    pos_sigma_m: float = math.nan

    def __post_init__(self) -> None:
        _float_field(self, "t_s", self.t_s)
        _frozen_vector(self, "p_m", self.p_m, 2)
        if self.v_m_s is not None:
            _frozen_vector(self, "v_m_s", self.v_m_s, 2)
        _float_field(self, "heading_rad", self.heading_rad)
        _float_field(self, "yaw_rate_rad_s", self.yaw_rate_rad_s)
        _float_field(self, "pos_sigma_m", self.pos_sigma_m)


@dataclass(frozen=True)
class CarEstimate:
    """The car filter's state predicted to ``t_s`` (local ENU).

    ``heading_rad`` is the car body's heading when the car sends one (the last received
    heading, turned by the yaw-rate estimate to ``t_s``; used while it is no more than
    ``stale_after_s`` older than the last accepted measurement), otherwise the course
    (direction of motion) estimated from the track. ``a_m_s2`` is the model's acceleration (omega x v for
    CTRV, zero for CV). ``cov`` is the filter's state covariance in the model's state order:
    CV ``[x, y, vx, vy]``, CTRV ``[x, y, course, speed, yaw_rate]``; ``pos_cov_m2`` is its
    position block, common to both. ``age_s`` is ``t_s`` minus the time of the last accepted
    measurement (negative when querying before it).
    """

    t_s: float
    p_m: np.ndarray
    v_m_s: np.ndarray
    a_m_s2: np.ndarray
    heading_rad: float
    yaw_rate_rad_s: float
    speed_m_s: float
    cov: np.ndarray
    freshness: Freshness
    age_s: float
    model: str

    @property
    def pos_cov_m2(self) -> np.ndarray:
        """The (2, 2) position covariance (m^2)."""
        return self.cov[:2, :2]


@dataclass(frozen=True)
class VehicleObservation:
    """One vehicle state from the autopilot (local ENU, tilts in the paper's axes).

    Parameters
    ----------
    t_s : float
        Measurement time on the companion's monotonic clock (s).
    p_m, v_m_s : (3,) arrays
        Position (m) and velocity (m/s), x East, y North, z Up.
    theta_rad, dtheta_rad_s : float
        The tilt that accelerates +x (``ddx = g*theta``) and its rate (DESIGN.md §2).
    phi_rad, dphi_rad_s : float
        The tilt with ``ddy = -g*phi`` and its rate.
    t_arrival_s : float
        When it arrived, on the same clock (s); NaN when unknown. A stamp ahead of its arrival
        (or advancing faster than the arrivals) is a time jump the filter rejects.
    """

    t_s: float
    p_m: np.ndarray
    v_m_s: np.ndarray
    theta_rad: float
    dtheta_rad_s: float
    phi_rad: float
    dphi_rad_s: float
    t_arrival_s: float = math.nan

    def __post_init__(self) -> None:
        _float_field(self, "t_s", self.t_s)
        _float_field(self, "t_arrival_s", self.t_arrival_s)
        _frozen_vector(self, "p_m", self.p_m, 3)
        _frozen_vector(self, "v_m_s", self.v_m_s, 3)
        for name in ("theta_rad", "dtheta_rad_s", "phi_rad", "dphi_rad_s"):
            _float_field(self, name, getattr(self, name))

    def state_vector(self) -> np.ndarray:
        """The observation in the paper's order ``[x, vx, theta, dtheta, y, vy, phi, dphi, z, vz]``."""
        p, v = self.p_m, self.v_m_s
        return np.array(
            [p[0], v[0], self.theta_rad, self.dtheta_rad_s, p[1], v[1], self.phi_rad, self.dphi_rad_s, p[2], v[2]]
        )


@dataclass(frozen=True)
class VehicleEstimate:
    """The MPC's initial state X0 at ``t_s`` in the paper's order (DESIGN.md §2).

    ``x`` is ``[x, vx, theta, dtheta, y, vy, phi, dphi, z, vz]`` (m, m/s, rad, rad/s), ``cov``
    its (10, 10) covariance, ``age_s`` the query time minus the last accepted measurement's.
    """

    t_s: float
    x: np.ndarray
    cov: np.ndarray
    freshness: Freshness
    age_s: float


@dataclass(frozen=True)
class FilterCounters:
    """What happened to every measurement a filter was given (a snapshot).

    ``accepted`` includes re-initialisations; ``gated`` are Mahalanobis rejections;
    ``out_of_order`` are stamps older than the last accepted one, ``duplicates`` equal to it;
    ``invalid`` are non-finite or out-of-range values; ``time_jumps`` stamps ahead of their
    arrival (vehicle filter); ``jump_reinits`` the re-initialisations onto a consistent run of
    gated measurements (a real jump), also counted in ``reinitialised``.
    """

    accepted: int = 0
    gated: int = 0
    out_of_order: int = 0
    duplicates: int = 0
    invalid: int = 0
    reinitialised: int = 0
    time_jumps: int = 0
    jump_reinits: int = 0
