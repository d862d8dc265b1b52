"""Filter configuration: frozen dataclasses, defaults with units in one place.

`companion.config` loads YAML into these and checks them the one way every section is checked
(`companion.config.check_section`: ``RANGES``, ``Literal`` choices, ``validate()``), so a bad
setting fails at start-up with its key path. Nothing here reads files.
"""

from __future__ import annotations

import math
import typing
from dataclasses import dataclass, field
from typing import ClassVar, Literal


CarModel = Literal["ctrv", "cv"]
CAR_MODELS: tuple[str, ...] = typing.get_args(CarModel)


# Upper ends of the physical ranges (issue 8): a sigma of 1e12 m or a 1e12 s timeout is a typo.
SIGMA_MAX = 1e3  # m, m/s, rad, rad/s: no sensor is this bad
PSD_MAX = 1e6  # process noise spectral densities
STALE_MAX_S = 60.0
LOST_MAX_S = 600.0
_SIGMA = f"(0, {SIGMA_MAX:g}]"
_PSD = f"(0, {PSD_MAX:g}]"
_STALE = f"(0, {STALE_MAX_S:g}]"
_THRESHOLDS = {"stale_after_s": _STALE, "lost_after_s": f"(0, {LOST_MAX_S:g}]"}


def _check_thresholds(cfg: CarFilterConfig | VehicleFilterConfig) -> None:
    if cfg.lost_after_s <= cfg.stale_after_s:
        raise ValueError(f"lost_after_s: must exceed stale_after_s ({cfg.stale_after_s}), got {cfg.lost_after_s}")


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

    model: CarModel = "ctrv"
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
    # CTRV, while manoeuvring: between fixes the estimate's speed and yaw rate keep changing at their
    # rates over the last update, for up to trend_lead_s after the last fix (0 = off: CTRV holds them).
    # 0.05 s: every PX4 row better or the same (random p95 -1..-6 %, rc-driver -1..-6 %); ArduPilot
    # flies 0 (`FLAVOUR_CAR_TUNING`: its p95 +2..+15 % with the trend); docs/RESULTS.md "The car
    # filter through manoeuvres" and "The trend lead per flavour".
    trend_lead_s: float = 0.05
    stale_after_s: float = 0.5
    lost_after_s: float = 3.0
    init_speed_sigma_m_s: float = 10.0  # before the track gives a velocity
    init_yaw_rate_sigma_rad_s: float = 1.0

    RANGES: ClassVar[dict[str, str]] = {
        "accel_psd_m2_s3": _PSD, "lateral_accel_psd_m2_s3": _PSD, "yaw_accel_psd_rad2_s5": _PSD,
        "yaw_noise_ref_speed_m_s": "(0, 100]", "pos_sigma_m": _SIGMA, "vel_sigma_m_s": _SIGMA,
        "heading_sigma_rad": _SIGMA, "yaw_rate_sigma_rad_s": _SIGMA, "gate_probability": "(0, 1]",
        "reinit_after_rejections": "[1, 1000]", "reinit_min_span_s": _STALE, "max_innovation_m": _SIGMA,
        "reinit_agree_m": _SIGMA, "reinit_max_speed_m_s": _SIGMA, "maneuver_q_factor": "[1, 1e6]",
        "maneuver_nis_threshold": "(0, 1e3]", "maneuver_hold_s": _STALE, "nis_memory": "[0, 1)",
        "init_speed_sigma_m_s": _SIGMA, "init_yaw_rate_sigma_rad_s": _SIGMA, "trend_lead_s": "[0, 1]",
        **_THRESHOLDS,
    }

    def validate(self) -> None:
        _check_thresholds(self)


# The car filter's values per autopilot flavour, applied at connect like `planner.config.FLAVOUR_TUNING`
# and under the same switch (``planner.flavour_tuning: auto``) to each key still at its default: on
# ArduPilot the trend lead costs GUIDED more than it gains (its shaped 2.5 m/s^2 follows a car estimate
# that moves more between fixes worse: stock world, seed 0, p95 random 0.137 -> 0.143, rc-driver
# 2.76 -> 2.89, outdoor 5.51 -> 6.34 m with 0.05 s; docs/RESULTS.md "The trend lead per flavour").
FLAVOUR_CAR_TUNING: dict[str, dict[str, float]] = {"ardupilot": {"trend_lead_s": 0.0}}


def car_flavour_tuning_changes(cfg: CarFilterConfig, flavour: str | None) -> dict[str, float]:
    """The `FLAVOUR_CAR_TUNING` values for ``flavour`` that apply to ``cfg``: the keys it still has at
    their default (the caller applies them only with ``planner.flavour_tuning: auto``)."""
    default = CarFilterConfig()
    return {key: value for key, value in FLAVOUR_CAR_TUNING.get(flavour or "", {}).items()
            if getattr(cfg, key) == getattr(default, key)}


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

    RANGES: ClassVar[dict[str, str]] = {
        "g_m_s2": "(0, 30]", "pos_sigma_m": _SIGMA, "vel_sigma_m_s": _SIGMA, "tilt_sigma_rad": _SIGMA,
        "tilt_rate_sigma_rad_s": _SIGMA, "tilt_jerk_psd_rad2_s5": _PSD, "accel_psd_m2_s3": _PSD,
        "vert_accel_psd_m2_s3": _PSD, "gate_position_m": _SIGMA, "gate_velocity_m_s": _SIGMA,
        "max_stamp_lead_s": _STALE, "reinit_after_rejections": "[1, 1000]", "reinit_min_span_s": _STALE,
        **_THRESHOLDS,
    }

    def validate(self) -> None:
        _check_thresholds(self)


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
    # The car link's mean one-way delay (sensor + radio), s, when known (measured, like the car's
    # noise sigmas); 0 = unknown: car samples are stamped at their sender time plus the smallest
    # transit delay seen, which stays in every stamp as a lag (companion.estimates.CarClockMapper).
    car_latency_s: float = 0.0

    RANGES: ClassVar[dict[str, str]] = {"latency_s": "[0, 1]", "car_latency_s": "[0, 1]"}

    def query_time_s(self, now_s: float, measured_latency_s: float = 0.0) -> float:
        """The time (s) to ask the filters for: now plus the link latency when compensating.

        A non-finite or negative ``measured_latency_s`` (no TIMESYNC yet) counts as zero.
        """
        if not self.compensate_latency:
            return now_s
        measured = measured_latency_s if math.isfinite(measured_latency_s) and measured_latency_s > 0 else 0.0
        return now_s + measured + self.latency_s
