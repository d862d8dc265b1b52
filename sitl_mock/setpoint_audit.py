"""An independent audit of every SET_POSITION_TARGET_LOCAL_NED the mock receives (issue 8).

The companion's own gate decides what it sends; this audit, on the vehicle's side and sharing
none of its code, checks what arrived: every field the type_mask does not ignore is finite; the
position is inside the fence (a cylinder of ``fence_radius_m`` around home, the local origin,
and ``alt_min_m``..``alt_max_m`` above it); horizontal and vertical speed and the acceleration
feed-forward are within limits; and the position does not step more than ``max_step_m`` from
the previous setpoint when that one is less than ``step_window_s`` old (after a longer gap the
stream restarts from wherever the vehicle is: the step is then measured from the vehicle).

It also keeps the gaps between consecutive setpoints (in the simulated time of their
arrival): a fixed 1 ms histogram for the percentiles and the exact maximum, and the longest
gaps with their end times, so a host can leave out the gaps it meant (a failsafe that stops the
stream). Memory stays flat however long the run: a soak of hours keeps the same few arrays.

The bounds are parameters (`AuditLimits`), defaults for the project's stock config; the lead
wires them to the companion's ``safety:`` section.
"""

from __future__ import annotations

import heapq
import math
from collections import Counter
from dataclasses import dataclass

import numpy as np

from sitl_mock import codec

MAX_EXAMPLES = 20  # violations kept verbatim (the rest are counted)
MAX_LONG_GAPS = 200  # longest gaps kept with their times
GAP_BIN_S = 0.001
GAP_BINS = 10_000  # 0..10 s in 1 ms bins; longer gaps land in the last bin (and in max)


class AuditError(ValueError):
    """Bad audit limits."""


@dataclass(frozen=True)
class AuditLimits:
    """What a setpoint may be (NED local frame around home; units in the names).

    Defaults: the planner's default limits (``planner.mpc.limits``: 12 m/s horizontal, 3 m/s
    vertical; acceleration boxes of g * 0.35 rad per horizontal axis, so up to 4.8 m/s^2 on a
    diagonal, 5.8 with the companion gate's 20 % clamp band, rounded up to 6; thrust up to 1.6 g,
    so 5.9 m/s^2 up, 7.1 with the band) and a 100 m fence from 0.5 to 30 m above home.
    """

    fence_radius_m: float = 100.0
    alt_min_m: float = 0.5
    alt_max_m: float = 30.0
    max_speed_xy_m_s: float = 12.0
    max_speed_z_m_s: float = 3.0
    max_accel_m_s2: float = 6.0  # horizontal magnitude of the acceleration feed-forward
    max_accel_z_m_s2: float = 7.1  # vertical
    max_step_m: float = 1.0
    step_window_s: float = 0.5
    max_lead_m: float = 10.0  # first setpoint after a gap: at most this far from the vehicle

    def __post_init__(self) -> None:
        for k in self.__dataclass_fields__:
            v = getattr(self, k)
            if not (math.isfinite(v) and v >= 0.0):
                raise AuditError(f"audit limit {k} must be finite and >= 0, got {v}")
        if self.alt_min_m >= self.alt_max_m:
            raise AuditError(f"alt_min_m ({self.alt_min_m}) must be below alt_max_m ({self.alt_max_m})")


@dataclass(frozen=True)
class Violation:
    t_s: float
    reason: str
    detail: str


@dataclass(frozen=True)
class AuditReport:
    """What the audit saw: setpoint count, violations by reason, a few examples, gap figures."""

    setpoints: int
    violations: dict
    examples: tuple
    gap_p99_s: float
    gap_max_s: float
    max_speed_xy_m_s: float
    max_accel_m_s2: float
    max_step_m: float

    @property
    def clean(self) -> bool:
        return not self.violations


_MASK = {
    "pos": (codec.POSITION_TARGET_TYPEMASK_X_IGNORE, codec.POSITION_TARGET_TYPEMASK_Y_IGNORE,
            codec.POSITION_TARGET_TYPEMASK_Z_IGNORE),
    "vel": (codec.POSITION_TARGET_TYPEMASK_VX_IGNORE, codec.POSITION_TARGET_TYPEMASK_VY_IGNORE,
            codec.POSITION_TARGET_TYPEMASK_VZ_IGNORE),
    "acc": (codec.POSITION_TARGET_TYPEMASK_AX_IGNORE, codec.POSITION_TARGET_TYPEMASK_AY_IGNORE,
            codec.POSITION_TARGET_TYPEMASK_AZ_IGNORE),
}
_FIELDS = {"pos": ("x", "y", "z"), "vel": ("vx", "vy", "vz"), "acc": ("afx", "afy", "afz")}


class SetpointAudit:
    """Checks each setpoint as it arrives (`observe`); `report` sums up."""

    def __init__(self, limits: AuditLimits = AuditLimits()) -> None:
        self.limits = limits
        self._n = 0
        self._violations: Counter = Counter()
        self._examples: list[Violation] = []
        self._prev_t = -math.inf
        self._prev_p: np.ndarray | None = None
        self._hist = np.zeros(GAP_BINS, dtype=np.int64)
        self._gap_max = 0.0
        self._long: list[tuple[float, float]] = []  # min-heap of (gap, end time)
        self._max_speed = 0.0
        self._max_acc = 0.0
        self._max_step = 0.0

    @property
    def count(self) -> int:
        """Setpoints observed so far."""
        return self._n

    def _flag(self, t_s: float, reason: str, detail: str) -> None:
        self._violations[reason] += 1
        if len(self._examples) < MAX_EXAMPLES:
            self._examples.append(Violation(t_s, reason, detail))

    def observe(self, t_s: float, fields, vehicle_p_ned_m=None) -> None:
        """One SET_POSITION_TARGET_LOCAL_NED's fields (a mapping) received at ``t_s``."""
        lim = self.limits
        self._n += 1
        if math.isfinite(self._prev_t):
            self._gap(t_s, t_s - self._prev_t)
        mask = int(fields["type_mask"])
        parts = {}
        for part, bits in _MASK.items():
            vals = [math.nan if mask & b else float(fields[n]) for b, n in zip(bits, _FIELDS[part])]
            parts[part] = np.array(vals)
            used = [v for b, v in zip(bits, vals) if not mask & b]
            if any(not math.isfinite(v) for v in used):
                self._flag(t_s, "not_finite", f"{part} {vals}")
        yaw_used = not mask & codec.POSITION_TARGET_TYPEMASK_YAW_IGNORE
        if yaw_used and not math.isfinite(float(fields["yaw"])):
            self._flag(t_s, "not_finite", f"yaw {fields['yaw']}")
        p, v, a = parts["pos"], parts["vel"], parts["acc"]
        if np.all(np.isfinite(p)):
            r = math.hypot(p[0], p[1])
            alt = -p[2]
            if r > lim.fence_radius_m:
                self._flag(t_s, "outside_fence", f"{r:.2f} m from home")
            if not lim.alt_min_m <= alt <= lim.alt_max_m:
                self._flag(t_s, "outside_altitude_band", f"{alt:.2f} m above home")
            recent = self._prev_p is not None and t_s - self._prev_t <= lim.step_window_s
            if recent:
                step = float(np.linalg.norm(p - self._prev_p))
                self._max_step = max(self._max_step, step)
                if step > lim.max_step_m:
                    self._flag(t_s, "step", f"{step:.2f} m in {t_s - self._prev_t:.3f} s")
            elif vehicle_p_ned_m is not None:
                lead = float(np.linalg.norm(p - np.asarray(vehicle_p_ned_m, dtype=float)))
                if lead > lim.max_lead_m:
                    self._flag(t_s, "lead", f"{lead:.2f} m from the vehicle after a gap")
            self._prev_p = p
        if np.all(np.isfinite(v[:2])):
            s = math.hypot(v[0], v[1])
            self._max_speed = max(self._max_speed, s)
            if s > lim.max_speed_xy_m_s:
                self._flag(t_s, "speed_xy", f"{s:.2f} m/s")
        if math.isfinite(v[2]) and abs(v[2]) > lim.max_speed_z_m_s:
            self._flag(t_s, "speed_z", f"{v[2]:.2f} m/s")
        if np.all(np.isfinite(a)):
            acc = math.hypot(a[0], a[1])
            self._max_acc = max(self._max_acc, acc)
            if acc > lim.max_accel_m_s2:
                self._flag(t_s, "accel", f"{acc:.2f} m/s^2")
            if abs(a[2]) > lim.max_accel_z_m_s2:
                self._flag(t_s, "accel_z", f"{a[2]:.2f} m/s^2")
        self._prev_t = t_s

    def _gap(self, end_s: float, gap_s: float) -> None:
        self._hist[min(int(gap_s / GAP_BIN_S), GAP_BINS - 1)] += 1
        self._gap_max = max(self._gap_max, gap_s)
        item = (gap_s, end_s)
        if len(self._long) < MAX_LONG_GAPS:
            heapq.heappush(self._long, item)
        elif item > self._long[0]:
            heapq.heapreplace(self._long, item)

    def long_gaps(self, min_s: float = 0.0) -> list[tuple[float, float]]:
        """The longest gaps kept, as ``(start_s, end_s)``, at least ``min_s`` long, in time order."""
        return sorted((end - g, end) for g, end in self._long if g >= min_s)

    def report(self, excused=None) -> AuditReport:
        """The figures so far; ``excused(start_s, end_s) -> bool`` leaves meant gaps out of p99/max."""
        hist = self._hist.copy()
        gap_max = self._gap_max
        if excused is not None:
            kept = []
            for g, end in self._long:
                if excused(end - g, end):
                    hist[min(int(g / GAP_BIN_S), GAP_BINS - 1)] -= 1
                else:
                    kept.append(g)
            gap_max = max(kept, default=0.0)
            if len(self._long) == MAX_LONG_GAPS and not kept:
                # Every kept long gap was excused: the longest left is at most the shortest kept.
                gap_max = min(g for g, _ in self._long)
        total = int(hist.sum())
        p99 = math.nan
        if total:
            k = int(np.searchsorted(np.cumsum(hist), 0.99 * total))
            p99 = min((k + 1) * GAP_BIN_S, gap_max)  # the bin's upper edge, never above the largest gap
        return AuditReport(self._n, dict(self._violations), tuple(self._examples), p99, gap_max,
                           self._max_speed, self._max_acc, self._max_step)
