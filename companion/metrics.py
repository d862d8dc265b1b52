"""Tracking-error figures as DESIGN.md §4 defines them.

The error is the horizontal distance between the TRUE quad and the TRUE car (the simulator's
ground truth, never estimates); steady state starts ``steady_after_s`` after the chase starts.
With a follow offset (planner/offset.py, issue 12) it is measured against the *offset point*
(`offset_target_xy`): the TRUE car plus the offset the planner had in force at that instant
(in the car frame, turned by the companion's own smoothed, orbit-limited heading of the car).
How far that heading was from the true car's is a separate figure (`offset_frame_summary`):
the lever arm times the heading's estimation error, which no tracking can remove. With no
offset the point is the car, and the figures are today's.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np

from planner.offset import FollowOffset, offset_points


@dataclass(frozen=True)
class TrackingSummary:
    steady_after_s: float
    rms_m: float
    p95_m: float
    max_m: float
    solve_median_ms: float
    solve_p99_ms: float
    infeasible_fraction: float  # cycles whose hard problem needed slack (or fell back)
    fallback_fraction: float
    cycles: int
    duration_s: float

    def one_line(self, name: str = "") -> str:
        """One line for the terminal; a figure without data (e.g. a run shorter than
        ``steady_after_s``: no steady-state window) reads "n/a", never "nan"."""
        head = f"{name}: " if name else ""
        return (
            f"{head}steady-state (t>={self.steady_after_s:g}s) RMS {_fmt(self.rms_m, 3, ' m')}, "
            f"p95 {_fmt(self.p95_m, 3, ' m')}, max {_fmt(self.max_m, 3, ' m')} | "
            f"solve median {_fmt(self.solve_median_ms, 2, ' ms')}, p99 {_fmt(self.solve_p99_ms, 2, ' ms')} | "
            f"infeasible w/o slack {_fmt(100 * self.infeasible_fraction, 1, ' %')} of {self.cycles} cycles"
        )

    def as_dict(self) -> dict:
        """The fields; undefined figures stay NaN here (JSON writers turn them into null:
        `companion.runlog.write_summary_json`)."""
        return asdict(self)


def _fmt(value: float, digits: int, unit: str) -> str:
    return f"{value:.{digits}f}{unit}" if math.isfinite(value) else "n/a"


def horizontal_error_m(quad_xy: np.ndarray, car_xy: np.ndarray) -> np.ndarray:
    q = np.asarray(quad_xy, dtype=float)
    c = np.asarray(car_xy, dtype=float)
    return np.hypot(q[:, 0] - c[:, 0], q[:, 1] - c[:, 1])


def tracking_summary(
    t_s: np.ndarray,
    quad_xy: np.ndarray,
    car_xy: np.ndarray,
    solve_ms: np.ndarray,
    hard_feasible: np.ndarray,
    fallback: np.ndarray,
    steady_after_s: float = 10.0,
) -> TrackingSummary:
    """Summary over the truth samples ``t_s`` (any rate) and the planning cycles' solve data."""
    t = np.asarray(t_s, dtype=float)
    err = horizontal_error_m(quad_xy, car_xy)
    steady = err[t >= t[0] + steady_after_s] if t.size else err
    if steady.size == 0:
        rms = p95 = mx = math.nan
    else:
        rms = float(np.sqrt(np.mean(steady**2)))
        p95 = float(np.percentile(steady, 95))
        mx = float(np.max(steady))
    solve = np.asarray(solve_ms, dtype=float)
    n = int(solve.size)
    return TrackingSummary(
        steady_after_s=steady_after_s,
        rms_m=rms,
        p95_m=p95,
        max_m=mx,
        solve_median_ms=float(np.median(solve)) if n else math.nan,
        solve_p99_ms=float(np.percentile(solve, 99)) if n else math.nan,
        infeasible_fraction=float(np.mean(~np.asarray(hard_feasible, dtype=bool))) if n else math.nan,
        fallback_fraction=float(np.mean(np.asarray(fallback, dtype=bool))) if n else math.nan,
        cycles=n,
        duration_s=float(t[-1] - t[0]) if t.size else 0.0,
    )


def summary_from_rows(
    t_s: np.ndarray,
    quad_xy: np.ndarray,
    car_xy: np.ndarray,
    planned_rows: list[dict],
    steady_after_s: float = 10.0,
) -> TrackingSummary:
    """`tracking_summary` with the solve data read from planning-cycle log rows.

    Each row needs ``solve_ms``, ``hard_feasible`` and ``status`` (a ``fallback_*`` status or
    ``hold`` counts as a fallback).
    """
    return tracking_summary(
        t_s,
        quad_xy,
        car_xy,
        np.array([r["solve_ms"] for r in planned_rows]),
        np.array([bool(r["hard_feasible"]) for r in planned_rows]),
        np.array([r["status"].startswith("fallback") or r["status"] == "hold" for r in planned_rows]),
        steady_after_s=steady_after_s,
    )


def planner_offset_xy(t_s, rows: list[dict]) -> np.ndarray:
    """The planner's horizontal offset (n, 2) at the times ``t_s``: the rows' ``off_x``/``off_y``
    (the offset each plan aimed at, `companion.sim.offset_columns`) interpolated, held beyond
    the first and last; zero when no row has one (a run without offsets, or an old log)."""
    t = np.asarray(t_s, dtype=float)
    rt = np.array([r["t"] for r in rows], dtype=float)
    ox = np.array([r.get("off_x", math.nan) for r in rows], dtype=float)
    oy = np.array([r.get("off_y", math.nan) for r in rows], dtype=float)
    ok = np.isfinite(rt) & np.isfinite(ox) & np.isfinite(oy)
    if not np.any(ok):
        return np.zeros((t.size, 2))
    return np.stack([np.interp(t, rt[ok], ox[ok]), np.interp(t, rt[ok], oy[ok])], axis=1)


def offset_known(t_s, rows: list[dict]) -> np.ndarray:
    """(n,) bool: where the planner's offset at ``t_s`` is known, no later than the last row with one.

    A horizontal offset turns with the car: held past the last planning row, it stays where
    that row had it while the true car moves on, and the few truth samples after the chase's
    last step read the offset point's own speed times the gap (PX4 circle 5 m behind: 0.099 m
    "max" 35 ms after the last row, against 0.035 m within the chase; issue 12, offset4).
    Everywhere True without a horizontal offset (overhead figures unchanged) or offset columns.
    """
    t = np.asarray(t_s, dtype=float)
    rt = np.array([r["t"] for r in rows], dtype=float)
    ox = np.array([r.get("off_x", math.nan) for r in rows], dtype=float)
    oy = np.array([r.get("off_y", math.nan) for r in rows], dtype=float)
    ok = np.isfinite(rt) & np.isfinite(ox) & np.isfinite(oy)
    if not np.any(ok) or not np.any(np.hypot(ox[ok], oy[ok]) > 0.0):
        return np.ones(t.shape, dtype=bool)
    return t <= rt[ok].max()


def offset_target_xy(t_s, car_xy, rows: list[dict]) -> np.ndarray:
    """Where the quad should be (n, 2): the TRUE car plus the offset the planner had in force
    (`planner_offset_xy`); the car itself without an offset."""
    car = np.asarray(car_xy, dtype=float)
    if car.size == 0:
        return car
    return car + planner_offset_xy(t_s, rows)


@dataclass(frozen=True)
class OffsetFrameSummary:
    """How far the planner's offset point was from the ideal one, the same offset turned by the
    TRUE car's heading (`planner.offset.offset_points`): the car-frame heading's estimation error
    times the lever arm, steady state, m. Not part of the tracking error (module docstring)."""

    rms_m: float
    p95_m: float
    max_m: float

    def one_line(self) -> str:
        return (f"offset frame vs the true heading (steady state): RMS {_fmt(self.rms_m, 3, ' m')}, "
                f"p95 {_fmt(self.p95_m, 3, ' m')}, max {_fmt(self.max_m, 3, ' m')}")

    def as_dict(self) -> dict:
        return {f"offset_frame_{k}": v for k, v in asdict(self).items()}


def offset_frame_summary(t_s, car_xy, car_v_m_s, rows: list[dict], offset: FollowOffset | None, t_from_s: float,
                         car_heading_rad=None) -> OffsetFrameSummary | None:
    """`OffsetFrameSummary` from ``t_from_s`` on; None without a car-frame offset (nothing to turn)."""
    if not isinstance(offset, FollowOffset) or not any(
            tr.frame == "car" and (np.any(tr.start[:2] != 0.0) or np.any(tr.target[:2] != 0.0)) for tr in offset.history):
        return None
    t = np.asarray(t_s, dtype=float)
    car = np.asarray(car_xy, dtype=float)
    ideal = offset_points(t, car, np.asarray(car_v_m_s, dtype=float)[:, :2], offset.history, offset.cfg,
                          car_heading_rad)[:, :2]
    err = np.hypot(*(car + planner_offset_xy(t, rows) - ideal).T)[t >= t_from_s]
    if err.size == 0:
        return OffsetFrameSummary(math.nan, math.nan, math.nan)
    return OffsetFrameSummary(float(np.sqrt(np.mean(err**2))), float(np.percentile(err, 95)), float(np.max(err)))


@dataclass(frozen=True)
class PointingSummary:
    """The camera's pointing error (angle between its axis and the true car, issue 12) in the
    steady state: RMS, p95 and max in degrees over ``samples`` planning cycles."""

    rms_deg: float
    p95_deg: float
    max_deg: float
    samples: int

    def one_line(self) -> str:
        return (f"pointing error (steady state): RMS {_fmt(self.rms_deg, 2, ' deg')}, p95 {_fmt(self.p95_deg, 2, ' deg')}, "
                f"max {_fmt(self.max_deg, 2, ' deg')} over {self.samples} cycles")

    def as_dict(self) -> dict:
        return {f"pointing_{k}": v for k, v in asdict(self).items()}


def pointing_summary(rows: list[dict], t_chase_s: float, steady_after_s: float = 10.0) -> PointingSummary | None:
    """`PointingSummary` of the rows' ``pointing_err_deg`` from ``steady_after_s`` after the chase
    started; None when no row has one (no gimbal in the run)."""
    t = np.array([r["t"] for r in rows], dtype=float)
    e = np.array([r.get("pointing_err_deg", math.nan) for r in rows], dtype=float)
    if not np.any(np.isfinite(e)):
        return None
    e = e[(t >= t_chase_s + steady_after_s) & np.isfinite(e)]
    if e.size == 0:
        return PointingSummary(math.nan, math.nan, math.nan, 0)
    return PointingSummary(float(np.sqrt(np.mean(e**2))), float(np.percentile(e, 95)), float(np.max(e)), int(e.size))
