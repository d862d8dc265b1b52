"""A recorded car path as a scenario: ``--car-path FILE.csv`` (issue 2).

The file has a header row naming the columns ``t, x, y`` (seconds, metres ENU; other columns
are ignored) and at least 3 rows with strictly increasing ``t`` at any sample rate. Time is
shifted so the first row is t = 0. Position is a natural cubic spline through the samples, per
axis; velocity and acceleration are its derivatives, heading the direction of the velocity
(held while the car is slower than 5 cm/s, where the direction is undefined). After the last
sample the car stands still at its last position.

Paths of millions of rows (a long recording at a high rate) load in seconds: plain decimal
cells (``-12.345``, what a logger's ``%.Nf`` writes) are parsed by array operations on the file's
bytes a block at a time (`_decimal_values`), anything else by numpy's C reader
(`numpy.loadtxt`), and everything the car needs is computed with array operations; only a file
both readers reject is read again row by row, so the error names the line (issue 13: 200 000
rows took 76 s and 650 MB before, 2 000 000 did not finish; figures in docs/RESULTS.md). A
simulation of a known length (``chase sim``) keeps only the rows it will drive
(``load_car_path(..., keep_until_s=)``), still checking every row of the file.
"""

from __future__ import annotations

import csv
import math
from pathlib import Path

import numpy as np

from sitl_mock.car import CarTrajectory, CarTruth, ScenarioError

# Below this speed the velocity direction is noise: the heading is held instead.
_HEADING_MIN_SPEED_M_S = 0.05


_CHUNK = 262_144  # knots per array operation: bounds the temporaries of a long path to a few MB
_BLOCK_KNOTS = 65_536  # knots per solve of the spline's second derivatives (3 MB; ~5 ms)
_MARGIN_KNOTS = 128  # knots solved on each side of a block and dropped (0.42**128 < 1e-48)
_BLOCKS_KEPT = 4  # solved blocks kept (a replay moves forward through them)
_LINES_PER_READ = 32_768  # lines handed to numpy's reader at a time (their text is the parse's memory)
_BLOCK_BYTES = 1 << 20  # bytes of the file the decimal parser takes at a time (its temporaries: ~15x)
_ODD_CELLS_MAX = 4096  # cells per block the decimal parser hands to float() (exponents, 16+ digits)


def _chunks(n: int):
    for i0 in range(0, n, _CHUNK):
        yield slice(i0, min(i0 + _CHUNK, n))


def _natural_spline_second_derivatives(t: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Second derivatives (n, 2) at the knots of natural cubic splines through ``y`` (n, 2).

    The tridiagonal system (symmetric, diagonally dominant) is solved in place by LAPACK's
    ``dptsv`` (scipy, a project dependency; the Python Thomas loop it replaces took 3 s at
    200 000 knots), one axis at a time into the result: temporaries of 2 arrays of n floats.
    """
    from scipy.linalg import lapack

    n = len(t)
    m = np.zeros((n, 2), order="F")  # each axis contiguous: LAPACK solves into it in place
    if n < 3:
        return m
    for k in range(2):
        rhs = m[1:-1, k]
        for sl in _chunks(n - 2):
            a, b = sl.start, sl.stop
            rhs[sl] = 6.0 * ((y[a + 2:b + 2, k] - y[a + 1:b + 1, k]) / (t[a + 2:b + 2] - t[a + 1:b + 1])
                             - (y[a + 1:b + 1, k] - y[a:b, k]) / (t[a + 1:b + 1] - t[a:b]))
        diag = 2.0 * (t[2:] - t[:-2])
        if n == 3:  # one equation (LAPACK's wrapper wants an off-diagonal of length >= 1)
            rhs[0] /= diag[0]
            continue
        off = t[2:-1] - t[1:-2]  # symmetric positive definite: dptsv needs one off-diagonal
        _, _, x, info = lapack.dptsv(diag, off, rhs[:, None], overwrite_d=1, overwrite_e=1, overwrite_b=1)
        del off, diag
        if info != 0:  # only a singular system fails, and strictly increasing t cannot make one
            raise ScenarioError(f"car path: the spline's system is singular (LAPACK info {info})")
        if not np.shares_memory(x, rhs):  # the wrapper made a copy after all
            rhs[:] = x[:, 0]
    return m


class RecordedCarPath(CarTrajectory):
    """A car replaying recorded samples; the same ``state(t_s)`` interface as ``CarTrajectory``.

    A subclass so a ``Scenario.car`` is always a ``CarTrajectory``; it replaces the unicycle
    (there is no driver to integrate) and keeps ``sample``. ``duration_s`` is the recording's
    length and ``speed_max_m_s`` its top speed (for the planner's V-bar).

    Only the samples are kept (24 bytes a knot: 48 MB for 2 000 000 rows). The spline's second
    derivatives are solved a block of `_BLOCK_KNOTS` knots at a time, when a time in the block is
    asked for (the last few blocks are kept), from the block's knots and `_MARGIN_KNOTS` more on
    each side: the natural spline's system is strictly diagonally dominant, so the influence of a
    knot decays by a factor of at least 0.42 per knot (Demko's bound for its Jacobi-scaled matrix,
    condition number <= 5.8) and the cut at 128 knots changes nothing a double can hold. Each
    block is always solved from the same knots, so a replay gives the same numbers bit for bit
    whatever the order of the queries. The heading held through slow stretches is kept per run of
    slow knots, not per knot.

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
        n = len(t)
        for sl in _chunks(n):
            if not (np.all(np.isfinite(t[sl])) and np.all(np.isfinite(p[sl]))):
                raise ScenarioError("car path: times and positions must be finite")
        for sl in _chunks(n - 1):
            not_after = t[sl.start + 1:sl.stop + 1] <= t[sl]
            if np.any(not_after):
                i = sl.start + int(np.argmax(not_after))
                raise ScenarioError(f"car path: t must increase strictly; sample {i + 1} (t = {t[i + 1]}) "
                                    f"is not after sample {i} (t = {t[i]})")
        self._t = t if t[0] == 0.0 else t - t[0]
        self._p = p
        self._blocks: dict[int, np.ndarray] = {}  # block index -> second derivatives of its knots
        self.duration_s = float(self._t[-1])
        self.rows_read = n  # rows of the file (`load_car_path` with ``keep_until_s`` keeps fewer)
        # The top speed, at the knots and mid-segment, and the runs of knots slower than the heading
        # threshold with the heading each holds (the first moving heading before the first; 0 if
        # nothing moves).
        self.speed_max_m_s = 0.0
        starts: list[np.ndarray] = []
        ends: list[np.ndarray] = []
        held: list[float] = []
        last_heading = math.nan  # of the last moving knot so far
        for w in range(self._n_blocks()):
            a, b = w * _BLOCK_KNOTS, min((w + 1) * _BLOCK_KNOTS, n - 1)
            last = b + 1 if b == n - 1 else b  # knots a .. last - 1 are this block's
            v = self._knot_velocities(a, last)
            speed = np.hypot(v[:, 0], v[:, 1])
            self.speed_max_m_s = max(self.speed_max_m_s, float(np.max(speed)), self._max_mid_segment_speed(a, b))
            moving = speed >= _HEADING_MIN_SPEED_M_S
            if np.all(moving):
                last_heading = math.atan2(v[-1, 1], v[-1, 0])
                continue
            # Runs of slow knots inside the block: [start, end) in block-local indices.
            edges = np.flatnonzero(np.diff(np.concatenate([[True], moving, [True]]).astype(np.int8)))
            run_starts, run_ends = edges[0::2], edges[1::2]
            for r0 in run_starts.tolist():
                if r0 > 0:
                    last_heading = math.atan2(v[r0 - 1, 1], v[r0 - 1, 0])
                held.append(last_heading)
            starts.append(run_starts + a)
            ends.append(run_ends + a)
            if moving[-1]:
                last_heading = math.atan2(v[-1, 1], v[-1, 0])
        self._slow_start = np.concatenate(starts) if starts else np.zeros(0, dtype=np.intp)
        self._slow_end = np.concatenate(ends) if ends else np.zeros(0, dtype=np.intp)
        self._slow_heading = np.array(held, dtype=float)
        self._join_runs_across_blocks()
        if len(held) and math.isnan(self._slow_heading[0]):
            # Before the car first moves: the heading it first moves with (0 if it never does).
            first_moving = int(self._slow_end[0])
            self._slow_heading[0] = self._knot_heading(first_moving) if first_moving < n else 0.0

    def _join_runs_across_blocks(self) -> None:
        """One run for slow knots that a block edge split in two (the second holds the first's heading)."""
        if len(self._slow_start) < 2:
            return
        split = self._slow_start[1:] == self._slow_end[:-1]
        if not np.any(split):
            return
        keep = np.concatenate([[True], ~split])
        self._slow_end = np.maximum.reduceat(self._slow_end, np.flatnonzero(keep))
        self._slow_start = self._slow_start[keep]
        self._slow_heading = self._slow_heading[keep]

    # ------------------------------------------------------------------ the spline, a block at a time
    def _n_blocks(self) -> int:
        return max(1, -(-(len(self._t) - 1) // _BLOCK_KNOTS))

    def _second_derivatives(self, w: int) -> np.ndarray:
        """Second derivatives (k, 2) at knots ``w * _BLOCK_KNOTS`` .. that + k - 1 (the block's
        segments' both ends: one knot more than the block has segments)."""
        m = self._blocks.get(w)
        if m is None:
            n = len(self._t)
            a, b = w * _BLOCK_KNOTS, min((w + 1) * _BLOCK_KNOTS, n - 1)
            lo, hi = max(a - _MARGIN_KNOTS, 0), min(b + _MARGIN_KNOTS, n - 1)
            m = _natural_spline_second_derivatives(self._t[lo:hi + 1], self._p[lo:hi + 1])[a - lo:b - lo + 1]
            m = np.ascontiguousarray(m)
            if len(self._blocks) >= _BLOCKS_KEPT:
                del self._blocks[next(iter(self._blocks))]  # the oldest
            self._blocks[w] = m
        return m

    def _knot_velocities(self, a: int, b: int) -> np.ndarray:
        """Spline velocity at knots ``a .. b - 1`` of one block: from the segment each starts, the
        last knot of the path from the one it ends."""
        n = len(self._t)
        w = a // _BLOCK_KNOTS
        m = self._second_derivatives(w)
        o = w * _BLOCK_KNOTS
        e = min(b, n - 1)
        t, p = self._t, self._p
        h = (t[a + 1:e + 1] - t[a:e])[:, None]
        v = (p[a + 1:e + 1] - p[a:e]) / h - h * (2.0 * m[a - o:e - o] + m[a + 1 - o:e + 1 - o]) / 6.0
        if b == n:  # the last knot, at the end of the last segment
            h1 = t[-1] - t[-2]
            v_end = (p[-1] - p[-2]) / h1 + h1 * (m[n - 2 - o] + 2.0 * m[n - 1 - o]) / 6.0
            v = np.vstack([v, v_end[None, :]])
        return v

    def _max_mid_segment_speed(self, a: int, b: int) -> float:
        """Top speed at the middles of segments ``a .. b - 1`` (one block): there the velocity is the
        chord minus (m1 - m0) h / 24."""
        m = self._second_derivatives(a // _BLOCK_KNOTS)
        t, p = self._t, self._p
        h = (t[a + 1:b + 1] - t[a:b])[:, None]
        v = (p[a + 1:b + 1] - p[a:b]) / h - (m[1:] - m[:-1]) * h / 24.0
        return float(np.max(np.hypot(v[:, 0], v[:, 1])))

    def _knot_heading(self, i: int) -> float:
        """The heading at knot ``i``: its velocity's direction, or the held one on a slow knot."""
        r = int(np.searchsorted(self._slow_start, i, side="right")) - 1
        if r >= 0 and i < self._slow_end[r]:
            return float(self._slow_heading[r])
        v = self._knot_velocities(i, i + 1)[-1] if i < len(self._t) - 1 else self._knot_velocities(i - 1, i + 1)[-1]
        return math.atan2(v[1], v[0])

    def _segment(self, t: float) -> int:
        i = int(np.searchsorted(self._t, t, side="right")) - 1
        return min(max(i, 0), len(self._t) - 2)

    def _eval(self, i: int, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        w = i // _BLOCK_KNOTS
        m = self._second_derivatives(w)
        j = i - w * _BLOCK_KNOTS
        t0, t1 = self._t[i], self._t[i + 1]
        h = t1 - t0
        a, b = (t1 - t), (t - t0)
        m0, m1 = m[j], m[j + 1]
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
                            self._knot_heading(len(self._t) - 1), 0.0)
        i = self._segment(t_s)
        p, v, acc = self._eval(i, t_s)
        speed2 = float(v[0] ** 2 + v[1] ** 2)
        if speed2 >= _HEADING_MIN_SPEED_M_S**2:
            heading = math.atan2(v[1], v[0])
            rate = float(v[0] * acc[1] - v[1] * acc[0]) / speed2
        else:
            heading = self._knot_heading(i)
            rate = 0.0
        return CarTruth(float(t_s), p, v, acc, heading, rate)


def load_car_path(path, keep_until_s: float | None = None) -> RecordedCarPath:
    """Read a ``t, x, y`` CSV (header row) into a ``RecordedCarPath``.

    Every row is read and checked. With ``keep_until_s`` (>= 0, in the path's time: the first row
    is t = 0) only the rows a run that far needs are kept (`_kept_rows`: the path up to that time,
    rounded up to the end of its spline block and `_MARGIN_KNOTS` knots more, so the car's state up
    to ``keep_until_s`` is the whole path's bit for bit); ``duration_s`` and ``speed_max_m_s`` are
    then those of the kept part, and ``rows_read`` says how many rows the file had.

    Raises
    ------
    ScenarioError
        Missing/unreadable file, header without t, x and y, a non-numeric or non-finite cell
        (naming its line), t not strictly increasing (naming the line), or fewer than 3 rows,
        anywhere in the file (kept or not).
    """
    if keep_until_s is not None and not (math.isfinite(keep_until_s) and keep_until_s >= 0.0):
        raise ScenarioError(f"car path: keep_until_s must be finite and >= 0, got {keep_until_s!r}")
    file = Path(path)
    header_line, cols, n_cols = _read_header(file)
    try:
        values = _decimal_values(file, header_line, cols, n_cols, keep_until_s)
        if values is None:
            values = _fast_values(file, header_line, cols, keep_until_s)
    except _BadRow:
        values = None
    if values is None:
        arr, lines = _slow_values(file, header_line, cols)  # the line numbers for the error
        _check_values(file, arr, lines)
        n_read = len(arr)
        k = n_read if keep_until_s is None else _kept_rows(
            int(np.searchsorted(arr[:, 0] - arr[0, 0], keep_until_s, side="right")), n_read)
        values = (arr[:k, 0].copy(), np.ascontiguousarray(arr[:k, 1:3]), n_read)
        del arr
    t, p, n_read = values
    t -= t[0]
    path_ = RecordedCarPath(t, p)
    path_.rows_read = n_read
    return path_


def _kept_rows(inside: int, n: int) -> int:
    """Rows to keep of ``n`` when the first ``inside`` (>= 1) are at or before the time asked for:
    up to the end of the spline block of the segment that time is in and `_MARGIN_KNOTS` knots
    more, so that block is solved from the same knots as in the whole path."""
    if inside >= n:
        return n
    return min(n, ((inside - 1) // _BLOCK_KNOTS + 1) * _BLOCK_KNOTS + _MARGIN_KNOTS + 1)


class _BadRow(Exception):
    """A row a streaming reader refuses (not finite, t not increasing): the row-by-row reader names its line."""


class _Rows:
    """The rows of a streaming reader, a block at a time: every block is checked (finite, t strictly
    increasing, also across blocks); only the first `_kept_rows` are stored (into arrays sized from
    the line count: the pages past the kept rows are never written)."""

    def __init__(self, n_lines: int, keep_until_s: float | None) -> None:
        self.t = np.empty(n_lines)
        self.p = np.empty((n_lines, 2))
        self.n = 0  # rows read so far
        self.limit = n_lines  # rows stored at most (fixed once a row after keep_until_s is read)
        self._keep_until_s = keep_until_s
        self._t0 = math.nan
        self._last_t = -math.inf

    def add(self, t: np.ndarray, p: np.ndarray) -> None:
        if len(t) == 0:
            return
        if not (bool(np.all(np.isfinite(t))) and bool(np.all(np.isfinite(p)))):
            raise _BadRow
        if not (t[0] > self._last_t and bool(np.all(t[1:] > t[:-1]))):
            raise _BadRow
        if self.n == 0:
            self._t0 = float(t[0])
        if self._keep_until_s is not None and self.limit == len(self.t):
            inside = int(np.searchsorted(t - self._t0, self._keep_until_s, side="right"))
            if inside < len(t):
                self.limit = _kept_rows(self.n + inside, len(self.t))
        store = max(0, min(len(t), self.limit - self.n))
        self.t[self.n:self.n + store] = t[:store]
        self.p[self.n:self.n + store] = p[:store]
        self.n += len(t)
        self._last_t = float(t[-1])

    def values(self) -> tuple[np.ndarray, np.ndarray, int] | None:
        """(t, positions, rows read); None with fewer than 3 rows (the row-by-row reader says so)."""
        if self.n < 3:
            return None
        k = min(self.n, self.limit)
        if k < self.n:  # cut: copies, so the arrays sized for every line go
            return self.t[:k].copy(), self.p[:k].copy(), self.n
        return self.t[:k], self.p[:k], self.n


def _open(file: Path):
    try:
        return open(file, newline="", encoding="utf-8")
    except FileNotFoundError:
        raise ScenarioError(f"car path {file}: file not found") from None
    except OSError as exc:
        raise ScenarioError(f"car path {file}: cannot read ({exc})") from None


def _read_header(file: Path) -> tuple[int, list[int], int]:
    """(line number of the header, indices of t, x, y in it, number of columns)."""
    with _open(file) as fh:
        try:
            found = next(((n, r) for n, r in enumerate(csv.reader(fh), start=1) if any(c.strip() for c in r)), None)
            if found is None:
                raise ScenarioError(f"car path {file}: empty file; expected a header row 't,x,y'")
            line_no, row = found
        except (UnicodeDecodeError, csv.Error) as exc:
            raise ScenarioError(f"car path {file}: cannot read ({exc})") from None
    header = [cell.strip().lower() for cell in row]
    missing = [c for c in ("t", "x", "y") if c not in header]
    if missing:
        raise ScenarioError(f"car path {file}: header {row!r} lacks column(s) {', '.join(missing)}; "
                            "expected 't,x,y'")
    return line_no, [header.index(c) for c in ("t", "x", "y")], len(header)


# ---------------------------------------------------------------- decimal cells by array operations
# Eight ASCII digits at once in a uint64 (little-endian, so the first character is the low byte):
# pairs, then quadruples, then the eight combined by multiplications (the "SWAR" digit trick).
_ZEROS = np.uint64(0x3030303030303030)  # b"00000000"
_KEEP_LAST = np.array([0] + [((1 << 64) - 1) ^ ((1 << (8 * (8 - k))) - 1) for k in range(1, 9)], dtype=np.uint64)
_LOW_BYTES = np.uint64(0x000000FF000000FF)
_PAIRS_TO_QUADS = np.uint64(100 + (1_000_000 << 32))
_QUADS_TO_EIGHT = np.uint64(1 + (10_000 << 32))
_POW10 = 10.0 ** np.arange(23)  # exact doubles
_POW10_INT = np.array([10**k for k in range(9)], dtype=np.uint64)
_NOT_DECIMAL = np.ones(256, dtype=bool)  # bytes a plain decimal cell (or a separator) never holds
_NOT_DECIMAL[list(b"0123456789.+-,\n")] = False


def _digits(words: np.ndarray, end: np.ndarray, n: np.ndarray) -> np.ndarray:
    """The integers the ``n`` (0..8) ASCII digits before byte positions ``end`` spell.

    ``words[i]`` is the uint64 of bytes ``i .. i + 7``; the bytes before the digits are
    replaced by "0" (so the subtraction borrows nothing) and the eight combined as integers.
    """
    keep = _KEEP_LAST[n]
    x = (words[end - 8] & keep) | (_ZEROS & ~keep)
    x -= _ZEROS
    x = x * np.uint64(10) + (x >> np.uint64(8))
    return ((x & _LOW_BYTES) * _PAIRS_TO_QUADS + ((x >> np.uint64(16)) & _LOW_BYTES) * _QUADS_TO_EIGHT) >> np.uint64(32)


def _mark(odd: np.ndarray, start: np.ndarray, end: np.ndarray, pos: np.ndarray) -> None:
    """Flag in ``odd`` the cells (``start`` .. ``end``, sorted) that hold any byte position of ``pos``."""
    if len(pos):
        i = np.searchsorted(start, pos, side="right") - 1
        keep = i >= 0
        i, pos = i[keep], pos[keep]
        odd[i[pos < end[i]]] = True


def _fixed_dots(block: bytes, b: np.ndarray, start: np.ndarray, end: np.ndarray, n_used: int) -> np.ndarray | None:
    """Each cell's dot when every cell of a column has exactly one, the same number of places from
    its end (a logger's ``%.Nf``), else None (the cells are searched for their dots instead)."""
    if block.count(b".") != len(start):
        return None
    end2 = end.reshape(-1, n_used)
    dot = np.empty_like(end2)
    for c in range(n_used):
        first = block[start[c] - 8:end[c] - 8]
        if first.count(b".") != 1:
            return None
        dot[:, c] = end2[:, c] - (len(first) - first.index(b"."))
    dot = dot.ravel()
    return dot if bool(np.all(dot >= start)) and bool(np.all(b[dot] == 46)) else None


def _decimal_block(block: bytes, n_cols: int, cols: list[int]) -> np.ndarray | None:
    """The cells ``cols`` of the complete lines in ``block`` as floats (rows, len(cols)), or None.

    A cell ``[+-]digits[.digits]`` with at most 8 digits each side and 15 in all is the integer of
    its digits over a power of ten: both exact doubles, so the one division rounds correctly and
    gives what ``float()`` gives (Clinger's fast path). A few other cells (an exponent, more
    digits) go through ``float()`` itself; a line with another number of cells, an empty cell or
    a cell ``float()`` rejects makes the block None (the general readers then take the file).
    """
    order = sorted(cols)  # the cells in file order (the searches below need them sorted)
    padded = b"00000000" + block  # every cell has 8 bytes before its end
    b = np.frombuffer(padded, dtype=np.uint8)
    sep_at = np.flatnonzero((b == 44) | (b == 10))
    if len(sep_at) == 0 or len(sep_at) % n_cols:
        return None
    rows = len(sep_at) // n_cols
    seps = sep_at.reshape(rows, n_cols)
    del sep_at
    kinds = b[seps]
    if not (bool(np.all(kinds[:, -1] == 10)) and bool(np.all(kinds[:, :-1] == 44))):
        return None  # a line with more or fewer cells than the header
    del kinds
    end = seps[:, order].ravel()
    starts = np.empty_like(seps)
    starts[:, 1:] = seps[:, :-1] + 1
    starts[1:, 0] = seps[:-1, -1] + 1
    starts[0, 0] = 8
    start = starts[:, order].ravel()
    del seps, starts
    odd = np.zeros(len(start), dtype=bool)  # cells float() parses instead
    first = b[start]
    negative = first == 45
    signed = negative | (first == 43)
    if block.translate(None, b"0123456789.+-,\n"):  # some byte no plain decimal has: find its cells
        _mark(odd, start, end, np.flatnonzero(_NOT_DECIMAL[b]))
    if block.count(b"-") + block.count(b"+") != int(np.count_nonzero(signed)):  # a sign inside a cell
        signs = np.flatnonzero((b == 45) | (b == 43))
        _mark(odd, start, end, signs[np.isin(signs, start[signed], assume_unique=True, invert=True)])
    dot = _fixed_dots(block, b, start, end, len(cols))
    if dot is not None:
        n_frac = end - dot - 1
    else:
        dots = np.flatnonzero(b == 46)
        k = np.searchsorted(dots, start)
        dots = np.append(dots, [len(b), len(b)])
        has_dot = dots[k] < end
        odd |= dots[k + 1] < end  # two dots
        dot = np.where(has_dot, dots[k], end)
        n_frac = np.where(has_dot, end - dot - 1, 0)
    n_int = dot - start - signed
    odd |= (n_int > 8) | (n_frac > 8) | (n_int + n_frac < 1) | (n_int + n_frac > 15)
    np.minimum(n_int, 8, out=n_int)
    np.minimum(n_frac, 8, out=n_frac)
    words = np.ndarray(shape=(len(padded) - 7,), dtype="<u8", buffer=padded, strides=(1,))
    mantissa = _digits(words, dot, n_int) * _POW10_INT[n_frac] + _digits(words, end, n_frac)
    values = mantissa.astype(np.float64) / _POW10[n_frac]
    np.negative(values, out=values, where=negative)
    odd_cells = np.flatnonzero(odd)
    if len(odd_cells) > _ODD_CELLS_MAX:
        return None
    for i in odd_cells.tolist():
        try:
            values[i] = float(padded[start[i]:end[i]])
        except ValueError:
            return None
    return values.reshape(rows, len(cols))[:, [order.index(c) for c in cols]]


def _decimal_values(file: Path, header_line: int, cols: list[int], n_cols: int, keep_until_s: float | None = None
                    ) -> tuple[np.ndarray, np.ndarray, int] | None:
    """(t, positions, rows read) of the rows by `_decimal_block`, a block of whole lines at a time
    into `_Rows`; None when a block is not plain decimal cells (`_BadRow`: a bad value)."""
    try:
        with open(file, "rb") as fh:
            n_lines = sum(block.count(b"\n") for block in iter(lambda: fh.read(1 << 20), b"")) + 1
        rows = _Rows(n_lines, keep_until_s)
        with open(file, "rb") as fh:
            for _ in range(header_line):
                fh.readline()
            rest = b""
            while True:
                chunk = fh.read(_BLOCK_BYTES)
                data = rest + chunk if rest else chunk
                if not chunk:  # the end: what is left, its last line perhaps without a newline
                    if not data:
                        break
                    block, rest = (data if data.endswith(b"\n") else data + b"\n"), b""
                else:
                    cut = data.rfind(b"\n") + 1
                    if cut == 0:  # a line longer than a block
                        rest = data
                        continue
                    block, rest = data[:cut], data[cut:]
                if not block.isascii():  # what the row-by-row reader would refuse to decode
                    try:
                        block.decode("utf-8")
                    except UnicodeDecodeError:
                        return None
                if b"\r" in block:  # Windows line ends; a lone CR is a line end to the csv reader
                    if block.count(b"\r") != block.count(b"\r\n"):
                        return None
                    block = block.replace(b"\r\n", b"\n")
                values = _decimal_block(block, n_cols, cols)
                if values is None:
                    return None
                rows.add(values[:, 0], values[:, 1:3])
                if not chunk:
                    break
    except OSError as exc:
        raise ScenarioError(f"car path {file}: cannot read ({exc})") from None
    return rows.values()


def _fast_values(file: Path, header_line: int, cols: list[int], keep_until_s: float | None = None
                 ) -> tuple[np.ndarray, np.ndarray, int] | None:
    """(t, positions, rows read) by numpy's C reader, a block of lines at a time into `_Rows` (no
    second copy of the file's numbers); None when it rejects a line (the slow reader then names it)."""
    from itertools import islice

    try:
        with open(file, "rb") as fh:
            n_lines = sum(block.count(b"\n") for block in iter(lambda: fh.read(1 << 20), b"")) + 1
        rows = _Rows(n_lines, keep_until_s)
        with open(file, newline="", encoding="utf-8") as fh:
            for _ in islice(fh, header_line):
                pass
            while block := list(islice(fh, _LINES_PER_READ)):
                arr = np.loadtxt(block, delimiter=",", usecols=cols, ndmin=2, comments=None, dtype=float)
                rows.add(arr[:, 0], arr[:, 1:3])
    except (ValueError, IndexError, UnicodeDecodeError):
        return None
    except OSError as exc:
        raise ScenarioError(f"car path {file}: cannot read ({exc})") from None
    return rows.values()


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
