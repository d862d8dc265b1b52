"""The predicted set C_f and its Chebyshev centre in closed form (paper III-D, DESIGN.md §3).

C_f is the sector of radius R between two directions, joined with the triangle of its apex and
arc end points (the paper's C_f1 ∪ C_f2). With half-angle ``alpha <= pi/2`` the triangle lies
in the sector and C_f is the sector; with ``alpha > pi/2`` the triangle fills the sector's notch
and C_f is the circular segment cut from the disk by the chord through the arc end points.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from planner.bounds_learner import wrap_angle
from planner.errors import PlanningError

_TWO_PI = 2.0 * math.pi


@dataclass(frozen=True)
class PredictedSet:
    """The paper's set C_f (local ENU).

    ``apex_m`` (2,) is the car's position (m); the set spans counter-clockwise from
    ``angle_lo_rad`` to ``angle_hi_rad`` (rad, ``0 <= hi - lo <= 2*pi``, ``lo`` in (-pi, pi]);
    ``radius_m`` is R = v_bar*N*dt (m).
    """

    apex_m: np.ndarray
    angle_lo_rad: float
    angle_hi_rad: float
    radius_m: float

    def __post_init__(self) -> None:
        apex = np.array(self.apex_m, dtype=float)
        if apex.shape != (2,) or not np.isfinite(apex).all():
            raise PlanningError(f"apex_m must be a finite (2,) array, got {apex.tolist()}")
        lo, hi, r = float(self.angle_lo_rad), float(self.angle_hi_rad), float(self.radius_m)
        # An ulp of slack: lo + 2*pi - lo can round above 2*pi.
        if not (math.isfinite(lo) and math.isfinite(hi) and 0.0 <= hi - lo <= _TWO_PI + 1e-12):
            raise PlanningError(f"need finite angles with 0 <= hi - lo <= 2*pi, got {lo!r}, {hi!r}")
        if not (math.isfinite(r) and r >= 0.0):
            raise PlanningError(f"radius_m must be finite and >= 0, got {r!r}")
        apex.flags.writeable = False
        # Frozen: the validated, read-only copy replaces the caller's array once, here.
        object.__setattr__(self, "apex_m", apex)

    @property
    def half_angle_rad(self) -> float:
        """alpha = (hi - lo)/2 in [0, pi], rad."""
        return min(0.5 * (self.angle_hi_rad - self.angle_lo_rad), math.pi)

    @property
    def bisector_rad(self) -> float:
        """Direction of the set's axis of symmetry, wrapped to (-pi, pi], rad."""
        return wrap_angle(self.angle_lo_rad + self.half_angle_rad)


def predicted_set(apex_m: ArrayLike, dir_lo_rad: float, dir_hi_rad: float, radius_m: float) -> PredictedSet:
    """Build C_f from its apex, its two bounding directions and its radius.

    Parameters
    ----------
    apex_m : array_like, shape (2,)
        The apex (the car's position), m.
    dir_lo_rad, dir_hi_rad : float
        The directions of the two rolled-out paths (``psi + delta_lo``, ``psi + delta_hi``),
        rad. The set spans counter-clockwise from ``dir_lo_rad`` to ``dir_hi_rad``: when
        ``0 <= hi - lo <= 2*pi`` that difference is the span (so ``hi - lo = 2*pi`` is the
        whole disk), otherwise the span is ``(hi - lo) mod 2*pi`` (wrapped inputs).
    radius_m : float
        R >= 0, m.

    Returns
    -------
    PredictedSet

    Raises
    ------
    PlanningError
        On a mis-shaped or non-finite apex, non-finite directions, or a negative radius.
    """
    lo, hi = float(dir_lo_rad), float(dir_hi_rad)
    if not (math.isfinite(lo) and math.isfinite(hi)):
        raise PlanningError(f"directions must be finite, got {lo!r}, {hi!r}")
    span = hi - lo
    if not 0.0 <= span <= _TWO_PI:
        span = math.fmod(span, _TWO_PI)
        if span < 0.0:
            span += _TWO_PI
    lo_wrapped = wrap_angle(lo)
    return PredictedSet(np.asarray(apex_m, dtype=float), lo_wrapped, lo_wrapped + span, radius_m)


def chebyshev_centre(s: PredictedSet) -> tuple[np.ndarray, float]:
    """The largest disk inside C_f, in closed form (DESIGN.md §3).

    Along the bisector, with ``a`` the half-angle:

    - ``a <= pi/2`` (a convex sector): the disk touches both edges and the arc, so
      ``r = d sin a`` and ``d + r = R``: distance from the apex ``d = R/(1+sin a)``,
      radius ``R sin a/(1+sin a)``;
    - ``a > pi/2`` (a circular segment, chord at signed distance ``R cos a`` from the apex):
      the disk touches the arc and the chord, ``d + r = R`` and ``d - r = R cos a``:
      ``d = R(1+cos a)/2``, radius ``R(1-cos a)/2``.

    Both give ``d = r = R/2`` at ``a = pi/2``; ``a = 0`` gives the end of the ray with radius 0,
    ``a = pi`` the apex with radius R (the whole disk B_f). Checked against an LP on a fine
    polygon in the unit tests.

    Returns
    -------
    (centre_m, radius_m) : (np.ndarray of shape (2,), float)
    """
    a = s.half_angle_rad
    big_r = s.radius_m
    if a <= 0.5 * math.pi:
        sin_a = math.sin(a)
        dist = big_r / (1.0 + sin_a)
        rad = big_r * sin_a / (1.0 + sin_a)
    else:
        cos_a = math.cos(a)
        dist = 0.5 * big_r * (1.0 + cos_a)
        rad = 0.5 * big_r * (1.0 - cos_a)
    b = s.bisector_rad
    centre = s.apex_m + dist * np.array([math.cos(b), math.sin(b)])
    return centre, rad


def polygon(s: PredictedSet, n: int = 720) -> np.ndarray:
    """Vertices of C_f, counter-clockwise, for tests and plots.

    For ``a <= pi/2`` the apex followed by ``n-1`` points on the arc; for ``a > pi/2`` ``n``
    points on the arc (the chord closes the polygon). All vertices lie on the boundary of C_f,
    so the polygon is inside it.

    Parameters
    ----------
    s : PredictedSet
    n : int
        Number of vertices, >= 3.

    Returns
    -------
    np.ndarray, shape (n, 2), m
    """
    if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < 3:
        raise PlanningError(f"polygon needs an int n >= 3, got {n!r}")
    with_apex = s.half_angle_rad <= 0.5 * math.pi
    n_arc = n - 1 if with_apex else n
    angles = np.linspace(s.angle_lo_rad, s.angle_hi_rad, n_arc)
    arc = s.apex_m + s.radius_m * np.column_stack([np.cos(angles), np.sin(angles)])
    if with_apex:
        return np.vstack([s.apex_m[None, :], arc])
    return arc


def contains(s: PredictedSet, p: ArrayLike, tol: float = 1e-9) -> bool:
    """Whether point ``p`` (m, shape (2,)) lies in C_f, allowing a distance ``tol`` (m) outside.

    C_f is the disk of radius R intersected, for ``a <= pi/2``, with the two half-planes of
    the sector's edges and the half-plane ahead of the apex, and for ``a > pi/2`` with the
    half-plane beyond the chord.
    """
    q = np.array(p, dtype=float)
    if q.shape != (2,) or not np.isfinite(q).all():
        raise PlanningError(f"p must be a finite (2,) array, got {q.tolist()}")
    d = q - s.apex_m
    if math.hypot(d[0], d[1]) > s.radius_m + tol:
        return False
    a = s.half_angle_rad
    b = s.bisector_rad
    u = np.array([math.cos(b), math.sin(b)])
    along = float(u @ d)
    if a > 0.5 * math.pi:
        return along >= s.radius_m * math.cos(a) - tol
    e_lo = np.array([math.cos(s.angle_lo_rad), math.sin(s.angle_lo_rad)])
    e_hi = np.array([math.cos(s.angle_hi_rad), math.sin(s.angle_hi_rad)])
    left_of_lo = e_lo[0] * d[1] - e_lo[1] * d[0]
    right_of_hi = d[0] * e_hi[1] - d[1] * e_hi[0]
    # The ahead-of-apex test only matters at a = 0, where the two edge tests admit a whole line.
    return left_of_lo >= -tol and right_of_hi >= -tol and along >= -tol
