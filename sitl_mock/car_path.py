"""A recorded car path as a scenario: ``--car-path FILE.csv`` (issue 2).

The file has a header row naming the columns ``t, x, y`` (seconds, metres ENU; other columns
are ignored) and at least 3 rows with strictly increasing ``t`` at any sample rate. Time is
shifted so the first row is t = 0. Position is a natural cubic spline through the samples, per
axis; velocity and acceleration are its derivatives, heading the direction of the velocity
(held while the car is slower than 5 cm/s, where the direction is undefined). After the last
sample the car stands still at its last position.

Paths of millions of rows (a long recording at a high rate) load in seconds: the file is
parsed by numpy's C reader (`numpy.loadtxt`) and everything the car needs is computed with
array operations; only a file the fast reader rejects is read again row by row, so the error
names the line (issue 13: 200 000 rows took 76 s and 650 MB before, 2 000 000 did not finish).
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

    The tridiagonal system is solved by LAPACK's banded solver (scipy, a project dependency):
    the Python Thomas loop it replaces took about 10 s at 2 million knots.
    """
    from scipy.linalg import solve_banded

    n = len(t)
    m = np.zeros_like(y)
    if n < 3:
        return m
    h = np.diff(t)
    ab = np.empty((3, n - 2))
    ab[0, 1:] = h[1:-1]  # super-diagonal
    ab[1] = 2.0 * (h[:-1] + h[1:])
    ab[2, :-1] = h[1:-1]  # sub-diagonal
    ab[0, 0] = ab[2, -1] = 0.0
    slope = np.diff(y, axis=0) / h[:, None]
    rhs = 6.0 * (slope[1:] - slope[:-1])
    del slope
    m[1:-1] = solve_banded((1, 1), ab, rhs, overwrite_ab=True, overwrite_b=True, check_finite=False)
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
        self._m = _natural_spline_second_derivatives(self._t, p)
        self.duration_s = float(self._t[-1])
        # Velocities at the knots (each from the segment it starts; the last from the one it ends).
        h = np.diff(self._t)[:, None]
        dy = np.diff(p, axis=0) / h
        v_knots = np.empty_like(p)
        v_knots[:-1] = dy - h * (2.0 * self._m[:-1] + self._m[1:]) / 6.0
        v_knots[-1] = dy[-1] + h[-1] * (self._m[-2] + 2.0 * self._m[-1]) / 6.0
        del h, dy
        speed = np.hypot(v_knots[:, 0], v_knots[:, 1])
        moving = speed >= _HEADING_MIN_SPEED_M_S
        heading = np.arctan2(v_knots[:, 1], v_knots[:, 0])
        del v_knots
        # Headings held through slow stretches (the first moving heading before it; 0 if none moves).
        if np.any(moving):
            last_moving = np.maximum.accumulate(np.where(moving, np.arange(len(t)), -1))
            last_moving[last_moving < 0] = int(np.argmax(moving))
            self._heading_knots = heading[last_moving]
        else:
            self._heading_knots = np.zeros(len(t))
        self.speed_max_m_s = max(self._max_speed_between_knots(), float(np.max(speed)))

    def _max_speed_between_knots(self) -> float:
        """Top speed at the middle of every segment (with the knots': as dense as 2 samples a segment).

        At the midpoint the spline's velocity is the chord slope minus (m1 - m0) h / 24.
        """
        h = np.diff(self._t)[:, None]
        v_mid = np.diff(self._p, axis=0) / h - np.diff(self._m, axis=0) * h / 24.0
        return float(np.max(np.hypot(v_mid[:, 0], v_mid[:, 1])))

    def _segment(self, t: float) -> int:
        return int(min(max(np.searchsorted(self._t, t, side="right") - 1, 0), len(self._t) - 2))

    def _eval(self, i: int, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        t0, t1 = self._t[i], self._t[i + 1]
        h = t1 - t0
        a, b = (t1 - t), (t - t0)
        m0, m1 = self._m[i], self._m[i + 1]
        y0, y1 = self._p[i], self._p[i + 1]
        c0 = y0 / h - m0 * h / 6.0
        c1 = y1 / h - m1 * h / 6.0
        p = m0 * a**3 / (6.0 * h) + m1 * b**3 / (6.0 * h) + c0 * a + c1 * b
        v = -m0 * a**2 / (2.0 * h) + m1 * b**2 / (2.0 * h) - c0 + c1
        acc = (m0 * a + m1 * b) / h
        return p, v, acc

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
        Missing/unreadable file, header without t, x and y, a non-numeric or non-finite cell
        (naming its line), t not strictly increasing (naming the line), or fewer than 3 rows.
    """
    file = Path(path)
    header_line, cols = _read_header(file)
    arr = _fast_values(file, header_line, cols)
    if arr is None or not _values_ok(arr):
        arr, lines = _slow_values(file, header_line, cols)  # the line numbers for the error
        _check_values(file, arr, lines)
    return RecordedCarPath(arr[:, 0], arr[:, 1:3])


def _open(file: Path):
    try:
        return open(file, newline="", encoding="utf-8")
    except FileNotFoundError:
        raise ScenarioError(f"car path {file}: file not found") from None
    except OSError as exc:
        raise ScenarioError(f"car path {file}: cannot read ({exc})") from None


def _read_header(file: Path) -> tuple[int, list[int]]:
    """(line number of the header, indices of t, x, y in it)."""
    with _open(file) as fh:
        try:
            for line_no, row in enumerate(csv.reader(fh), start=1):
                if any(cell.strip() for cell in row):
                    break
            else:
                raise ScenarioError(f"car path {file}: empty file; expected a header row 't,x,y'")
        except (UnicodeDecodeError, csv.Error) as exc:
            raise ScenarioError(f"car path {file}: cannot read ({exc})") from None
    header = [cell.strip().lower() for cell in row]
    missing = [c for c in ("t", "x", "y") if c not in header]
    if missing:
        raise ScenarioError(f"car path {file}: header {row!r} lacks column(s) {', '.join(missing)}; "
                            "expected 't,x,y'")
    return line_no, [header.index(c) for c in ("t", "x", "y")]


def _fast_values(file: Path, header_line: int, cols: list[int]) -> np.ndarray | None:
    """All (t, x, y) rows by numpy's C reader; None when it rejects the file (the slow reader explains)."""
    try:
        arr = np.loadtxt(file, delimiter=",", skiprows=header_line, usecols=cols, ndmin=2, comments=None,
                         encoding="utf-8", dtype=float)
    except (ValueError, IndexError, UnicodeDecodeError):
        return None
    except OSError as exc:
        raise ScenarioError(f"car path {file}: cannot read ({exc})") from None
    return arr if arr.shape[1] == 3 else None


def _values_ok(arr: np.ndarray) -> bool:
    return len(arr) >= 3 and bool(np.all(np.isfinite(arr))) and bool(np.all(np.diff(arr[:, 0]) > 0.0))


def _slow_values(file: Path, header_line: int, cols: list[int]) -> tuple[np.ndarray, np.ndarray]:
    """The rows one by one with their line numbers; the first bad cell is a `ScenarioError` naming its line."""
    from array import array

    values = array("d")
    lines = array("q")
    with _open(file) as fh:
        try:
            for line_no, row in enumerate(csv.reader(fh), start=1):
                if line_no <= header_line or not any(cell.strip() for cell in row):
                    continue
                try:
                    values.extend([float(row[c]) for c in cols])
                except (ValueError, IndexError):
                    raise ScenarioError(f"car path {file}: line {line_no}: expected numbers in t, x, y, "
                                        f"got {row!r}") from None
                lines.append(line_no)
        except (UnicodeDecodeError, csv.Error) as exc:
            raise ScenarioError(f"car path {file}: cannot read ({exc})") from None
    return np.frombuffer(values, dtype=float).reshape(-1, 3), np.frombuffer(lines, dtype=np.int64)


def _check_values(file: Path, arr: np.ndarray, lines: np.ndarray) -> None:
    if len(arr) < 3:
        raise ScenarioError(f"car path {file}: needs at least 3 data rows, got {len(arr)}")
    finite = np.all(np.isfinite(arr), axis=1)
    if not np.all(finite):
        bad = int(np.argmax(~finite))
        raise ScenarioError(f"car path {file}: line {lines[bad]}: values must be finite, got {arr[bad].tolist()!r}")
    dt = np.diff(arr[:, 0])
    if np.any(dt <= 0.0):
        i = int(np.argmax(dt <= 0.0))
        raise ScenarioError(f"car path {file}: line {lines[i + 1]}: t = {arr[i + 1, 0]} is not after the previous "
                            f"t = {arr[i, 0]} (line {lines[i]}); t must increase strictly")
