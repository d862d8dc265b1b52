"""Filter configuration: frozen dataclasses, defaults with units in one place.

`companion.config` loads YAML into these; nothing here reads files. Every value is checked
when the object is built, so a bad setting fails at start-up with the field's name.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, fields

from estimation.types import EstimationError

CAR_MODELS = ("ctrv", "cv")


def _check_positive(obj: object, *names: str) -> None:
    for name in names:
        value = getattr(obj, name)
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value) or value <= 0:
            raise EstimationError(f"{type(obj).__name__}.{name}: expected a finite number > 0, got {value!r}")


def _check_count(obj: object, name: str) -> None:
    n = getattr(obj, name)
    if isinstance(n, bool) or not isinstance(n, int) or n < 1:
        raise EstimationError(f"{type(obj).__name__}.{name}: expected an int >= 1, got {n!r}")


def _check_at_most(obj: object, limits: dict[str, float]) -> None:
    # Physical ranges (issue 8): a sigma of 1e12 m or a 1e12 s timeout is a typo, not a tuning.
    for name, hi in limits.items():
        value = getattr(obj, name)
        if isinstance(value, (int, float)) and not isinstance(value, bool) and value > hi:
            raise EstimationError(f"{type(obj).__name__}.{name}: expected at most {hi:g}, got {value!r}")


SIGMA_MAX = 1e3  # m, m/s, rad, rad/s: no sensor is this bad
PSD_MAX = 1e6  # process noise spectral densities
STALE_MAX_S = 60.0
LOST_MAX_S = 600.0


def _check_thresholds(obj: object) -> None:
    _check_positive(obj, "stale_after_s", "lost_after_s")
    _check_at_most(obj, {"stale_after_s": STALE_MAX_S, "lost_after_s": LOST_MAX_S})
    if obj.lost_after_s <= obj.stale_after_s:  # type: ignore[attr-defined]
        raise EstimationError(
            f"{type(obj).__name__}.lost_after_s: must exceed stale_after_s "
            f"({obj.stale_after_s}), got {obj.lost_after_s}"  # type: ignore[attr-defined]
        )


@dataclass(frozen=True)
class CarFilterConfig:
    """The car filter (constant velocity or constant turn rate and velocity).

    Process noise is continuous white noise: ``accel_psd_m2_s3`` on the acceleration (per
    axis for CV, along the track for CTRV), ``yaw_accel_psd_rad2_s5`` on the yaw acceleration
    (CTRV). The default sigmas apply when an observation does not bring its own. The gate
    rejects a measurement whose squared Mahalanobis distance exceeds the chi-square quantile
    ``gate_probability`` for its dimension (1.0 disables gating), and one farther than
    ``max_innovation_m`` plus ``reinit_max_speed_m_s`` times its time step from the prediction
    at any noise level (a jump, not a manoeuvre); after ``reinit_after_rejections`` consecutive
    rejections that agree with each other (each within
    ``reinit_agree_m`` of the previous one moved at up to ``reinit_max_speed_m_s``) and span at
    least ``reinit_min_span_s``, or once the track is lost, a measurement that agrees with them
    re-initialises the filter: a real jump is not gated forever, a flood of scattered or
    interleaved fixes never takes the track.
    """

    model: str = "ctrv"  # "ctrv" | "cv"
    accel_psd_m2_s3: float = 0.2
    lateral_accel_psd_m2_s3: float = 0.02  # CTRV: across-track, outside the turn model
    yaw_accel_psd_rad2_s5: float = 0.002
    yaw_noise_ref_speed_m_s: float = 2.0  # CTRV: yaw noise falls as (ref / speed)^2 above it
    pos_sigma_m: float = 0.05
    vel_sigma_m_s: float = 0.1
    heading_sigma_rad: float = 0.05
    yaw_rate_sigma_rad_s: float = 0.05
    # The CTRV state's angle is the course (direction of motion); a body heading differs from
    # it by the slip angle. Fused by default: a ground vehicle at chase speeds barely slips, and
    # the heading keeps the course (hence the yaw rate) defined when the car stops (closed loop,
    # random scenario: p95 0.090 -> 0.081 m; rc-driver yaw-rate error p95 3.3 -> 1.2 rad/s).
    # Turn off for a car that drifts.
    fuse_heading_as_course: bool = True
    gate_probability: float = 0.999
    reinit_after_rejections: int = 5
    reinit_min_span_s: float = 0.5
    max_innovation_m: float = 3.0  # a fix this far (+ top speed x dt) from the prediction: never a manoeuvre
    reinit_agree_m: float = 1.0
    reinit_max_speed_m_s: float = 15.0
    maneuver_q_factor: float = 1000.0  # manoeuvre / quiet process noise (1 disables switching)
    maneuver_nis_threshold: float = 3.0  # fading-memory NIS per dimension that means "manoeuvre"
    maneuver_hold_s: float = 1.0
    nis_memory: float = 0.8  # fading factor of the NIS average (effective window 1/(1-a))
    stale_after_s: float = 0.5
    lost_after_s: float = 3.0
    init_speed_sigma_m_s: float = 10.0  # before the track gives a velocity
    init_yaw_rate_sigma_rad_s: float = 1.0

    def __post_init__(self) -> None:
        if self.model not in CAR_MODELS:
            raise EstimationError(f"CarFilterConfig.model: expected one of {CAR_MODELS}, got {self.model!r}")
        _check_positive(
            self,
            "accel_psd_m2_s3",
            "lateral_accel_psd_m2_s3",
            "yaw_accel_psd_rad2_s5",
            "yaw_noise_ref_speed_m_s",
            "pos_sigma_m",
            "vel_sigma_m_s",
            "heading_sigma_rad",
            "yaw_rate_sigma_rad_s",
            "init_speed_sigma_m_s",
            "init_yaw_rate_sigma_rad_s",
            "maneuver_nis_threshold",
            "maneuver_hold_s",
            "reinit_min_span_s",
            "max_innovation_m",
            "reinit_agree_m",
            "reinit_max_speed_m_s",
        )
        _check_at_most(self, {
            "accel_psd_m2_s3": PSD_MAX, "lateral_accel_psd_m2_s3": PSD_MAX, "yaw_accel_psd_rad2_s5": PSD_MAX,
            "yaw_noise_ref_speed_m_s": 100.0, "pos_sigma_m": SIGMA_MAX, "vel_sigma_m_s": SIGMA_MAX,
            "heading_sigma_rad": SIGMA_MAX, "yaw_rate_sigma_rad_s": SIGMA_MAX, "init_speed_sigma_m_s": SIGMA_MAX,
            "init_yaw_rate_sigma_rad_s": SIGMA_MAX, "maneuver_nis_threshold": 1e3, "maneuver_hold_s": STALE_MAX_S,
            "maneuver_q_factor": 1e6, "reinit_after_rejections": 1000, "reinit_min_span_s": STALE_MAX_S,
            "max_innovation_m": SIGMA_MAX, "reinit_agree_m": SIGMA_MAX, "reinit_max_speed_m_s": SIGMA_MAX,
        })
        f = self.maneuver_q_factor
        if isinstance(f, bool) or not isinstance(f, (int, float)) or not math.isfinite(f) or f < 1.0:
            raise EstimationError(f"CarFilterConfig.maneuver_q_factor: expected a finite number >= 1, got {f!r}")
        a = self.nis_memory
        if isinstance(a, bool) or not isinstance(a, (int, float)) or not 0.0 <= a < 1.0:
            raise EstimationError(f"CarFilterConfig.nis_memory: expected 0 <= a < 1, got {a!r}")
        p = self.gate_probability
        if isinstance(p, bool) or not isinstance(p, (int, float)) or not 0.0 < p <= 1.0:
            raise EstimationError(f"CarFilterConfig.gate_probability: expected 0 < p <= 1, got {p!r}")
        n = self.reinit_after_rejections
        if isinstance(n, bool) or not isinstance(n, int) or n < 1:
            raise EstimationError(f"CarFilterConfig.reinit_after_rejections: expected an int >= 1, got {n!r}")
        if not isinstance(self.fuse_heading_as_course, bool):
            raise EstimationError(
                f"CarFilterConfig.fuse_heading_as_course: expected a bool, got {self.fuse_heading_as_course!r}"
            )
        _check_thresholds(self)


@dataclass(frozen=True)
class VehicleFilterConfig:
    """The vehicle's 10-state smoother (see `estimation.vehicle_filter` for the model).

    ``tilt_jerk_psd_rad2_s5`` is the white noise on the tilt acceleration of each horizontal
    axis, ``vert_accel_psd_m2_s3`` on the vertical acceleration; the sigmas are the noise the
    filter assumes on what the autopilot reports. ``g_m_s2`` must equal the planner's model
    gravity (the tilt -> acceleration gain of DESIGN.md §2).

    Gates (issue 8, `estimation.vehicle_filter`): a stamp more than ``max_stamp_lead_s`` ahead
    of its arrival (or advancing that much faster than the arrivals) is a time jump; a position
    or velocity innovation beyond ``gate_position_m`` / ``gate_velocity_m_s`` (plus three
    predicted sigmas) is gated. ``reinit_after_rejections`` gated measurements in a row that
    agree with each other over at least ``reinit_min_span_s`` re-initialise the filter.
    """

    g_m_s2: float = 9.81
    pos_sigma_m: float = 0.02
    vel_sigma_m_s: float = 0.05
    tilt_sigma_rad: float = 0.01
    tilt_rate_sigma_rad_s: float = 0.05
    tilt_jerk_psd_rad2_s5: float = 400.0
    accel_psd_m2_s3: float = 1.0  # horizontal acceleration the tilt does not explain (drag, ...)
    vert_accel_psd_m2_s3: float = 4.0
    stale_after_s: float = 0.5
    lost_after_s: float = 3.0
    gate_position_m: float = 1.0
    gate_velocity_m_s: float = 5.0
    max_stamp_lead_s: float = 0.5
    reinit_after_rejections: int = 10
    reinit_min_span_s: float = 0.5

    def __post_init__(self) -> None:
        _check_positive(self, *(f.name for f in fields(self)
                                if f.name not in ("stale_after_s", "lost_after_s", "reinit_after_rejections")))
        _check_at_most(self, {"g_m_s2": 30.0, "pos_sigma_m": SIGMA_MAX, "vel_sigma_m_s": SIGMA_MAX,
                              "tilt_sigma_rad": SIGMA_MAX, "tilt_rate_sigma_rad_s": SIGMA_MAX,
                              "tilt_jerk_psd_rad2_s5": PSD_MAX, "accel_psd_m2_s3": PSD_MAX,
                              "vert_accel_psd_m2_s3": PSD_MAX, "gate_position_m": SIGMA_MAX,
                              "gate_velocity_m_s": SIGMA_MAX, "max_stamp_lead_s": STALE_MAX_S,
                              "reinit_after_rejections": 1000, "reinit_min_span_s": STALE_MAX_S})
        _check_thresholds(self)
        _check_count(self, "reinit_after_rejections")


@dataclass(frozen=True)
class EstimationConfig:
    """Both filters plus the latency compensation rule the companion applies when it queries.

    The filters predict to whatever time they are asked for; the companion asks for
    ``query_time_s(now, measured one-way latency)``: ``now + measured + latency_s`` when
    ``compensate_latency``, else ``now`` (DESIGN.md §3, "Setpoints").
    """

    car: CarFilterConfig = field(default_factory=CarFilterConfig)
    vehicle: VehicleFilterConfig = field(default_factory=VehicleFilterConfig)
    compensate_latency: bool = True
    latency_s: float = 0.0  # fixed one-way latency added to the TIMESYNC estimate (s)

    def __post_init__(self) -> None:
        if not isinstance(self.car, CarFilterConfig) or not isinstance(self.vehicle, VehicleFilterConfig):
            raise EstimationError("EstimationConfig.car / .vehicle: expected CarFilterConfig / VehicleFilterConfig")
        if not isinstance(self.compensate_latency, bool):
            raise EstimationError(
                f"EstimationConfig.compensate_latency: expected a bool, got {self.compensate_latency!r}"
            )
        lat = self.latency_s
        if isinstance(lat, bool) or not isinstance(lat, (int, float)) or not math.isfinite(lat) or not 0 <= lat <= 2.0:
            raise EstimationError(f"EstimationConfig.latency_s: expected a number in [0, 2] s, got {lat!r}")

    def query_time_s(self, now_s: float, measured_latency_s: float = 0.0) -> float:
        """The time (s) to ask the filters for: now plus the link latency when compensating.

        A non-finite or negative ``measured_latency_s`` (no TIMESYNC yet) counts as zero.
        """
        if not self.compensate_latency:
            return now_s
        measured = measured_latency_s if math.isfinite(measured_latency_s) and measured_latency_s > 0 else 0.0
        return now_s + measured + self.latency_s
