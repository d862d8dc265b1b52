"""A recorded car path as a scenario: ``--car-path FILE.csv`` (issue 2).

The file has a header row naming the columns ``t, x, y`` (seconds, metres ENU; other columns
are ignored) and at least 3 rows with strictly increasing ``t`` at any sample rate. Time is
shifted so the first row is t = 0. Position is a natural cubic spline through the samples, per
axis; velocity and acceleration are its derivatives, heading the direction of the velocity
(held while the car is slower than 5 cm/s, where the direction is undefined). After the last
sample the car stands still at its last position.
"""

from __future__ import annotations

import csv
import math
from pathlib import Path

import numpy as np

from sitl_mock.car import CarTrajectory, CarTruth, ScenarioError

# Below this speed the velocity direction is noise: the heading is held instead.
_HEADING_MIN_SPEED_M_S = 0.05


def _natural_spline_second_derivatives(t: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Second derivatives (n, k) at the knots of natural cubic splines through ``y`` (n, k).

    Thomas algorithm on the tridiagonal system; numpy only (sitl_mock needs no scipy).
    """
    n = len(t)
    h = np.diff(t)
    m = np.zeros_like(y)
    if n < 3:
        return m
    sub = h[:-1].copy()
    diag = 2.0 * (h[:-1] + h[1:])
    sup = h[1:].copy()
    slope = np.diff(y, axis=0) / h[:, None]
    rhs = 6.0 * (slope[1:] - slope[:-1])
    k = n - 2
    c = np.zeros(k)
    d = np.zeros_like(rhs)
    c[0] = sup[0] / diag[0]
    d[0] = rhs[0] / diag[0]
    for i in range(1, k):
        denom = diag[i] - sub[i] * c[i - 1]
        c[i] = sup[i] / denom
        d[i] = (rhs[i] - sub[i] * d[i - 1]) / denom
    m_inner = np.zeros_like(rhs)
    m_inner[-1] = d[-1]
    for i in range(k - 2, -1, -1):
        m_inner[i] = d[i] - c[i] * m_inner[i + 1]
    m[1:-1] = m_inner
    return m


class RecordedCarPath(CarTrajectory):
    """A car replaying recorded samples; the same ``state(t_s)`` interface as ``CarTrajectory``.

    A subclass so a ``Scenario.car`` is always a ``CarTrajectory``; it replaces the unicycle
    (there is no driver to integrate) and keeps ``sample``. ``duration_s`` is the recording's
    length and ``speed_max_m_s`` its top speed (for the planner's V-bar).

    Parameters
    ----------
    t_s : (n,) strictly increasing sample times [s] (shifted so the first is 0).
    p_enu_m : (n, 2) positions [m ENU].
    """

    def __init__(self, t_s, p_enu_m) -> None:
        t = np.asarray(t_s, dtype=float).reshape(-1)
        p = np.asarray(p_enu_m, dtype=float)
        if p.shape != (len(t), 2):
            raise ScenarioError(f"car path: positions must be ({len(t)}, 2), got {p.shape}")
        if len(t) < 3:
            raise ScenarioError(f"car path: needs at least 3 samples, got {len(t)}")
        if not (np.all(np.isfinite(t)) and np.all(np.isfinite(p))):
            raise ScenarioError("car path: times and positions must be finite")
        dt = np.diff(t)
        if np.any(dt <= 0.0):
            i = int(np.argmax(dt <= 0.0))
            raise ScenarioError(f"car path: t must increase strictly; sample {i + 1} (t = {t[i + 1]}) "
                                f"is not after sample {i} (t = {t[i]})")
        self._t = t - t[0]
        self._p = p
        self._h = np.diff(self._t)
        self._m = _natural_spline_second_derivatives(self._t, p)
        self.duration_s = float(self._t[-1])
        # Headings at the knots, held through slow stretches (first moving heading before it).
        v_knots = np.array([self._eval(i, float(self._t[i]))[1] for i in range(len(t) - 1)]
                           + [self._eval(len(t) - 2, float(self._t[-1]))[1]])
        speed = np.hypot(v_knots[:, 0], v_knots[:, 1])
        moving = speed >= _HEADING_MIN_SPEED_M_S
        heading = np.arctan2(v_knots[:, 1], v_knots[:, 0])
        first = int(np.argmax(moving)) if np.any(moving) else 0
        held = np.empty(len(t))
        last = float(heading[first]) if np.any(moving) else 0.0
        for i in range(len(t)):
            if moving[i]:
                last = float(heading[i])
            held[i] = last
        self._heading_knots = held
        fine = np.linspace(0.0, self.duration_s, max(10 * len(t), 200))
        self.speed_max_m_s = float(max(np.max(np.hypot(*self._velocity_many(fine).T)), np.max(speed)))

    def _segment(self, t: float) -> int:
        return int(min(max(np.searchsorted(self._t, t, side="right") - 1, 0), len(self._t) - 2))

    def _eval(self, i: int, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        t0, h = self._t[i], self._h[i]
        a, b = (self._t[i + 1] - t), (t - t0)
        m0, m1 = self._m[i], self._m[i + 1]
        y0, y1 = self._p[i], self._p[i + 1]
        c0 = y0 / h - m0 * h / 6.0
        c1 = y1 / h - m1 * h / 6.0
        p = m0 * a**3 / (6.0 * h) + m1 * b**3 / (6.0 * h) + c0 * a + c1 * b
        v = -m0 * a**2 / (2.0 * h) + m1 * b**2 / (2.0 * h) - c0 + c1
        acc = (m0 * a + m1 * b) / h
        return p, v, acc

    def _velocity_many(self, ts: np.ndarray) -> np.ndarray:
        return np.array([self._eval(self._segment(float(t)), float(t))[1] for t in ts])

    def state(self, t_s: float) -> CarTruth:
        """The recorded car at ``t_s`` >= 0 [s] (interpolated; standing still after the end)."""
        if not (math.isfinite(t_s) and t_s >= 0.0):
            raise ScenarioError(f"car state asked for t = {t_s!r} s; must be finite and >= 0")
        if t_s >= self.duration_s:
            return CarTruth(float(t_s), self._p[-1].copy(), np.zeros(2), np.zeros(2),
                            float(self._heading_knots[-1]), 0.0)
        i = self._segment(t_s)
        p, v, acc = self._eval(i, t_s)
        speed2 = float(v[0] ** 2 + v[1] ** 2)
        if speed2 >= _HEADING_MIN_SPEED_M_S**2:
            heading = math.atan2(v[1], v[0])
            rate = float(v[0] * acc[1] - v[1] * acc[0]) / speed2
        else:
            heading = float(self._heading_knots[i])
            rate = 0.0
        return CarTruth(float(t_s), p, v, acc, heading, rate)


def load_car_path(path) -> RecordedCarPath:
    """Read a ``t, x, y`` CSV (header row) into a ``RecordedCarPath``.

    Raises
    ------
    ScenarioError
        Missing/unreadable file, header without t, x and y, a non-numeric cell (with its row),
        t not strictly increasing, or fewer than 3 rows.
    """
    file = Path(path)
    try:
        text = file.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise ScenarioError(f"car path {file}: file not found") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise ScenarioError(f"car path {file}: cannot read ({exc})") from None
    rows = [r for r in csv.reader(text.splitlines()) if any(cell.strip() for cell in r)]
    if not rows:
        raise ScenarioError(f"car path {file}: empty file; expected a header row 't,x,y'")
    header = [cell.strip().lower() for cell in rows[0]]
    missing = [c for c in ("t", "x", "y") if c not in header]
    if missing:
        raise ScenarioError(f"car path {file}: header {rows[0]!r} lacks column(s) {', '.join(missing)}; "
                            "expected 't,x,y'")
    cols = [header.index(c) for c in ("t", "x", "y")]
    values = []
    for line_no, row in enumerate(rows[1:], start=2):
        try:
            values.append([float(row[c]) for c in cols])
        except (ValueError, IndexError):
            raise ScenarioError(f"car path {file}: line {line_no}: expected numbers in t, x, y, got {row!r}") from None
    if len(values) < 3:
        raise ScenarioError(f"car path {file}: needs at least 3 data rows, got {len(values)}")
    arr = np.array(values)
    if not np.all(np.isfinite(arr)):
        bad = int(np.argmax(~np.all(np.isfinite(arr), axis=1)))
        raise ScenarioError(f"car path {file}: line {bad + 2}: values must be finite, got {values[bad]!r}")
    dt = np.diff(arr[:, 0])
    if np.any(dt <= 0.0):
        i = int(np.argmax(dt <= 0.0))
        raise ScenarioError(f"car path {file}: line {i + 3}: t = {arr[i + 1, 0]} is not after the previous "
                            f"t = {arr[i, 0]}; t must increase strictly")
    return RecordedCarPath(arr[:, 0], arr[:, 1:3])
