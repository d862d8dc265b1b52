"""Range and choice checks for the planner's config sections (DESIGN.md §5 "Config").

`planner/` may not import `companion`, so its config dataclasses define no ``validate()``;
`companion.config`'s loader runs these instead (`EXTERNAL_CHECKS`, by section type). Each
raises ``ValueError("<field>: <what is wrong>")``; the loader prefixes the section's key path.

Every number has a physical range (`RANGES`, issue 8): beyond it no multirotor flies, and a
value there would make the QP huge (horizon), the loop spin (dt) or a solve never end
(max_iter), so it is refused before anything starts.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any, Callable

from planner.config import (
    PREDICTORS,
    AxisLoop,
    QuadModelConfig,
    REFERENCE_ENDS,
    X0_SOURCES,
    YAW_MODES,
    OFFSET_FRAMES,
    OffsetConfig,
    ApproachConfig,
    AutopilotLimitsConfig,
    BoundsConfig,
    CostConfig,
    LimitsConfig,
    MpcConfig,
    PlannerConfig,
    SolverConfig,
)


# (low, high, low excluded) per numeric field, by section type.
RANGES: dict[type, dict[str, tuple[float, float, bool]]] = {
    PlannerConfig: {
        "follow_height_m": (0.0, 500.0, True),
        "yaw_rate_smoothing_s": (0.0, 60.0, True),
        "yaw_min_distance_m": (0.0, 1000.0, False),
        "yaw_rate_max_rad_s": (0.0, 20.0, True),
        "x0_reset_m": (0.0, 1000.0, True),
        "x0_reset_m_s": (0.0, 100.0, True),
    },
    AxisLoop: {"a": (0.0, 1e4, True), "b0": (0.0, 1e4, True), "b1": (0.0, 1e3, True)},
    QuadModelConfig: {"mass_kg": (0.0, 100.0, True), "g_m_s2": (1.0, 30.0, False)},
    BoundsConfig: {
        "window": (1, 10_000, False),
        "v_max_m_s": (0.0, 100.0, True),
        "theta_lo_rad": (-math.pi, math.pi, False),
        "theta_hi_rad": (-math.pi, math.pi, False),
        "min_speed_m_s": (0.0, 10.0, False),
    },
    MpcConfig: {"horizon": (1, 200, False), "dt_s": (0.005, 1.0, False), "terminal_polygon_sides": (3, 64, False)},
    LimitsConfig: {
        "v_xy_max_m_s": (0.0, 50.0, True),
        "v_z_max_m_s": (0.0, 20.0, True),
        "tilt_max_rad": (0.0, 1.2, True),
        "tilt_rate_max_rad_s": (0.0, 20.0, True),
        "tilt_cmd_max_rad": (0.0, 1.2, True),
        "thrust_max_ratio": (1.0, 10.0, True),
        "z_max_m": (0.0, 500.0, True),
    },
    CostConfig: {**{f.name: (0.0, 1e9, False) for f in dataclasses.fields(CostConfig)},
                 "slack_l1": (0.0, 1e10, True), "slack_l2": (0.0, 1e10, False)},
    AutopilotLimitsConfig: {
        "speed_max_m_s": (0.0, 50.0, True),
        "accel_max_m_s2": (0.0, 30.0, True),
        "jerk_max_m_s3": (0.0, 1000.0, True),
        "tilt_max_rad": (0.0, 1.2, True),
    },
    ApproachConfig: {"distance_m": (0.0, 1000.0, True), "speed_m_s": (0.0, 50.0, True),
                     "accel_fraction": (0.0, 1.0, True)},
    OffsetConfig: {
        "behind_m": (-100.0, 100.0, False), "left_m": (-100.0, 100.0, False),
        "north_m": (-100.0, 100.0, False), "east_m": (-100.0, 100.0, False),
        "heading_min_speed_m_s": (0.0, 50.0, False), "heading_rate_max_rad_s": (0.0, 20.0, True),
        "heading_smoothing_s": (0.0, 10.0, False), "heading_track_s": (0.0, 10.0, True),
        "orbit_speed_max_m_s": (0.0, 50.0, True), "orbit_accel_max_m_s2": (0.0, 50.0, True),
        "speed_max_m_s": (0.0, 20.0, True), "accel_max_m_s2": (0.0, 20.0, True),
        "horizontal_max_m": (0.0, 100.0, False), "up_min_m": (0.0, 500.0, False), "up_max_m": (0.0, 500.0, True),
    },
    SolverConfig: {
        **{f.name: (0.0, 1.0, True) for f in dataclasses.fields(SolverConfig) if f.name.startswith("eps_")},
        "max_iter": (1, 10_000, False),
        "preconditioner_iter": (0, 100, False),
        "time_budget_s": (0.0, 1.0, False),
    },
}


def check_ranges(cfg: object, ranges: dict[str, tuple[float, float, bool]]) -> None:
    """``ValueError("<field>: must be in [lo, hi], got v")`` for the first field outside its range."""
    for name, (lo, hi, lo_open) in ranges.items():
        value = getattr(cfg, name)
        ok = math.isfinite(value) and (value > lo if lo_open else value >= lo) and value <= hi
        if not ok:
            raise ValueError(f"{name}: must be in {'(' if lo_open else '['}{lo:g}, {hi:g}], got {value}")


def _ranged(check: Callable[[Any], None] | None, ranges: dict) -> Callable[[Any], None]:
    def run(cfg: Any) -> None:
        if check is not None:
            check(cfg)
        check_ranges(cfg, ranges)
    return run


def _check_planner(cfg: PlannerConfig) -> None:
    if cfg.predictor not in PREDICTORS:
        raise ValueError(f"predictor: expected one of {', '.join(PREDICTORS)}, got {cfg.predictor!r}")
    if cfg.reference_end not in REFERENCE_ENDS:
        raise ValueError(f"reference_end: expected one of {', '.join(REFERENCE_ENDS)}, got {cfg.reference_end!r}")
    if cfg.x0_source not in X0_SOURCES:
        raise ValueError(f"x0_source: expected one of {', '.join(X0_SOURCES)}, got {cfg.x0_source!r}")
    if cfg.yaw_mode not in YAW_MODES:
        raise ValueError(f"yaw_mode: expected one of {', '.join(YAW_MODES)}, got {cfg.yaw_mode!r}")
    if not (math.isfinite(cfg.yaw_min_distance_m) and cfg.yaw_min_distance_m >= 0.0):
        raise ValueError(f"yaw_min_distance_m: expected a finite number >= 0, got {cfg.yaw_min_distance_m!r}")
    if not 0.0 <= cfg.x0_blend <= 1.0:
        raise ValueError(f"x0_blend: must be in [0, 1], got {cfg.x0_blend}")
    _positive(cfg, "follow_height_m", "yaw_rate_smoothing_s", "x0_reset_m", "x0_reset_m_s")


def _check_mpc(cfg: MpcConfig) -> None:
    _positive(cfg, "horizon", "dt_s")
    if cfg.terminal_polygon_sides < 3:
        raise ValueError(f"terminal_polygon_sides: must be >= 3, got {cfg.terminal_polygon_sides}")


def _check_bounds(cfg: BoundsConfig) -> None:
    _positive(cfg, "window", "v_max_m_s")
    for name in ("beta_v", "beta_lo", "beta_hi"):
        value = getattr(cfg, name)
        if not 0.0 <= value <= 1.0:
            raise ValueError(f"{name}: must be in [0, 1], got {value}")
    if cfg.theta_lo_rad > cfg.theta_hi_rad:
        raise ValueError(f"theta_lo_rad: must be <= theta_hi_rad ({cfg.theta_hi_rad}), got {cfg.theta_lo_rad}")
    if cfg.min_speed_m_s < 0.0:
        raise ValueError(f"min_speed_m_s: must be >= 0, got {cfg.min_speed_m_s}")


def _check_limits(cfg: LimitsConfig) -> None:
    _positive(cfg, "v_xy_max_m_s", "v_z_max_m_s", "tilt_max_rad", "tilt_rate_max_rad_s", "tilt_cmd_max_rad")
    if not 0.0 <= cfg.thrust_min_ratio < 1.0 < cfg.thrust_max_ratio:
        raise ValueError(
            "thrust_min_ratio: need 0 <= thrust_min_ratio < 1 < thrust_max_ratio so hover is admissible, "
            f"got {cfg.thrust_min_ratio} and {cfg.thrust_max_ratio}"
        )
    if not 0.0 <= cfg.z_min_m < cfg.z_max_m:
        raise ValueError(f"z_min_m: need 0 <= z_min_m < z_max_m, got {cfg.z_min_m} and {cfg.z_max_m}")


def _check_autopilot(cfg: AutopilotLimitsConfig) -> None:
    _positive(cfg, "speed_max_m_s", "accel_max_m_s2", "jerk_max_m_s3", "tilt_max_rad")
    if not (math.isfinite(cfg.tilt_max_rad) and cfg.tilt_max_rad < math.pi / 2.0):
        raise ValueError(f"tilt_max_rad: must be below pi/2, got {cfg.tilt_max_rad}")


def _check_approach(cfg: ApproachConfig) -> None:
    _positive(cfg, "distance_m", "speed_m_s")
    if not 0.0 < cfg.accel_fraction <= 1.0:
        raise ValueError(f"accel_fraction: must be in (0, 1], got {cfg.accel_fraction}")


def _check_cost(cfg: CostConfig) -> None:
    for f in dataclasses.fields(cfg):
        if getattr(cfg, f.name) < 0.0:
            raise ValueError(f"{f.name}: must be >= 0, got {getattr(cfg, f.name)}")
    _positive(cfg, "slack_l1")


def _check_solver(cfg: SolverConfig) -> None:
    _positive(cfg, *(f.name for f in dataclasses.fields(cfg) if f.name.startswith("eps_")), "max_iter")
    if cfg.time_budget_s < 0.0:  # 0 means "no budget" (lock-step simulation)
        raise ValueError(f"time_budget_s: must be >= 0, got {cfg.time_budget_s}")


def _check_offset(cfg: OffsetConfig) -> None:
    if cfg.frame not in OFFSET_FRAMES:
        raise ValueError(f"frame: expected one of {', '.join(OFFSET_FRAMES)}, got {cfg.frame!r}")
    if cfg.up_min_m > cfg.up_max_m:
        raise ValueError(f"up_min_m: must be <= up_max_m ({cfg.up_max_m}), got {cfg.up_min_m}")
    if cfg.up_m is not None and not (math.isfinite(cfg.up_m) and cfg.up_min_m <= cfg.up_m <= cfg.up_max_m):
        raise ValueError(f"up_m: must be in [up_min_m, up_max_m] = [{cfg.up_min_m:g}, {cfg.up_max_m:g}], got {cfg.up_m}")
    horizontal = math.hypot(cfg.behind_m, cfg.left_m) if cfg.frame == "car" else math.hypot(cfg.north_m, cfg.east_m)
    if horizontal > cfg.horizontal_max_m:
        raise ValueError(f"horizontal_max_m: the {cfg.frame} offset is {horizontal:g} m from the car, more than "
                         f"horizontal_max_m ({cfg.horizontal_max_m:g})")


def _positive(cfg: object, *names: str) -> None:
    for name in names:
        value = getattr(cfg, name)
        if not value > 0:
            raise ValueError(f"{name}: must be > 0, got {value}")


_CHECKS: dict[type, Callable[[Any], None] | None] = {
    PlannerConfig: _check_planner,
    AxisLoop: None,
    QuadModelConfig: None,
    MpcConfig: _check_mpc,
    BoundsConfig: _check_bounds,
    LimitsConfig: _check_limits,
    AutopilotLimitsConfig: _check_autopilot,
    ApproachConfig: _check_approach,
    CostConfig: _check_cost,
    SolverConfig: _check_solver,
    OffsetConfig: _check_offset,
}
EXTERNAL_CHECKS: dict[type, Callable[[Any], None]] = {t: _ranged(check, RANGES.get(t, {})) for t, check in _CHECKS.items()}
