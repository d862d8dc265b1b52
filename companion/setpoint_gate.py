"""The last gate before every setpoint goes to the autopilot (DESIGN.md §4 "Safety"; issue 8).

Every setpoint the loop streams (MPC samples, the hold and climb points) passes `check_setpoint`
right before `link.ports.Autopilot.send_setpoint`. The gate knows nothing of how the setpoint
was made; it only knows the vehicle's physical envelope and the geofence:

- **finite**: every field a number;
- **fence**: horizontally within ``safety.fence_radius_m`` of home, and between
  ``safety.alt_min_m`` and ``safety.alt_max_m`` above home (a cylinder; home is
  HOME_POSITION, the local origin until it is known);
- **limits**: velocity and acceleration within the planner's own boxes and never above the
  autopilot's limits in force (`GateLimits.from_planner`): ``|vx|, |vy| <= min(v_xy_max_m_s,
  planner.autopilot.speed_max_m_s)``, ``|vz| <= v_z_max_m_s``, ``|ax|, |ay| <= min(g*tilt_max_rad,
  planner.autopilot.accel_max_m_s2, g*tan(planner.autopilot.tilt_max_rad))``, ``az`` inside the
  thrust range; and the horizontal magnitudes, which is how the autopilots limit them (PX4 offboard:
  MPC_XY_VEL_MAX, MPC_TILTMAX_AIR; ArduCopter: WPNAV_SPEED, WPNAV_ACCEL, ANGLE_MAX), ``hypot(vx, vy)
  <= planner.autopilot.speed_max_m_s`` and ``hypot(ax, ay) <= min(planner.autopilot.accel_max_m_s2,
  g*tan(planner.autopilot.tilt_max_rad))``: a plan in a corner of the per-axis boxes is sqrt(2) past
  them (the stiff world's planner_fail case sent 6.36 m/s^2 against 5.36 m/s^2, PX4's default
  ``accel_max_m_s2``: g*tan(0.5), the planner's tilt box as a total tilt).
  ``planner.autopilot`` is what `companion.autopilot_limits` resolved at connect
  (``min(config, autopilot parameters)``): the one object the planner is built from too, so the
  gate and the plans never disagree about WPNAV_SPEED or ANGLE_MAX (issue 9);
- **step**: per axis, the position moved at most ``v_max * (1 + limit_tolerance) * dt +
  margin`` from the previous setpoint sent ``dt`` seconds earlier, so a fast chase at the
  planner's top speed always passes and a jump of the estimate or the target never does. The
  margin is a bucket of ``step_margin_m`` that each step beyond top speed drains and that
  refills in `MARGIN_REFILL_S`: one small jump passes (a new plan's first sample), a setpoint
  creeping faster than top speed cycle after cycle (a slowly diverging estimate) does not.

**Clamped vs rejected.** A velocity or acceleration above its limit by at most
``limit_tolerance`` (a fraction) is the MPC's soft constraints and the plan's interpolation at
work, not a fault: it is *clamped* to the limit, sent, and counted (``clamped``). A horizontal
magnitude past the autopilot's (each axis already inside its box) is scaled down to it, keeping its
direction: clamped too. Anything else that fails (non-finite, outside the fence, a limit exceeded
by more than the tolerance, a step too large) is *rejected*: never sent. The loop then sends the gate's `safe_hold` instead (the
last good setpoint's position clamped into the fence, zero velocity) and counts the reason;
each reason is logged once (and the count in ``chase status``). A rejection streak of
``reject_hold_s`` sends the mission to ``safe_hold`` (`companion.mission`).

`check_setpoint` is pure; `SetpointGate` holds the previous setpoint and the counters.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass
from typing import ClassVar, Mapping

import numpy as np

from link.ports import SetpointEnu

_log = logging.getLogger("companion")

REASONS = ("non_finite", "fence", "altitude", "velocity", "acceleration", "step")
MARGIN_REFILL_S = 1.0  # the step margin, once spent, is back in full after this long


@dataclass(frozen=True)
class SafetyConfig:
    """The geofence and the step bound of the setpoint gate (section ``safety``).

    The velocity and acceleration limits are the planner's (``planner.mpc.limits``): one source.
    """

    fence_radius_m: float = 500.0  # horizontal distance from home
    alt_min_m: float = 1.0  # lowest setpoint above home
    alt_max_m: float = 120.0  # highest setpoint above home
    limit_tolerance: float = 0.2  # above a v/a limit by at most this fraction: clamped; beyond: rejected
    step_margin_m: float = 1.0  # allowed step beyond top speed x time since the previous setpoint
    reject_hold_s: float = 0.5  # a rejection streak this long: mission safe_hold
    safe_hold_s: float = 2.0  # least time in safe_hold before the chase may resume
    # ... and only with the vehicle this close to its hold point, per axis: the resumed plan starts
    # from the vehicle, so its first setpoint steps from the held one by about this (<= step_margin_m).
    safe_hold_resume_m: float = 1.0
    reacquire_distance_m: float = 5.0  # a car track restarting this far from its old estimate: re-acquisition
    approach_speed_m_s: float = 3.0  # after a re-acquisition: closing speed on top of the car's velocity
    approach_done_m: float = 0.5  # the approach ends this close to the car
    approach_accel_m_s2: float = 1.5  # ... and its point's velocity changes by at most this

    RANGES: ClassVar[dict[str, str]] = {
        "fence_radius_m": "(0, 100000]", "alt_min_m": "[0, 10000]", "alt_max_m": "(0, 10000]",
        "limit_tolerance": "[0, 1]", "step_margin_m": "(0, 100]", "reject_hold_s": "(0, 60]",
        "safe_hold_s": "(0, 600]", "safe_hold_resume_m": "(0, 100]",
        "reacquire_distance_m": "(0, 10000]", "approach_speed_m_s": "(0, 50]",
        "approach_done_m": "(0, 1000]", "approach_accel_m_s2": "(0, 30]",
    }

    def validate(self) -> None:
        if self.alt_min_m >= self.alt_max_m:
            raise ValueError(f"alt_min_m: must be below alt_max_m ({self.alt_max_m}), got {self.alt_min_m!r}")
        if self.safe_hold_resume_m > self.step_margin_m:
            # A resume from farther is a first setpoint the gate refuses: safe_hold again, and again.
            raise ValueError(f"safe_hold_resume_m: must be at most step_margin_m ({self.step_margin_m}), "
                             f"got {self.safe_hold_resume_m}")
        if self.approach_done_m >= self.reacquire_distance_m:
            raise ValueError(f"approach_done_m: must be below reacquire_distance_m ({self.reacquire_distance_m}), "
                             f"got {self.approach_done_m}")


@dataclass(frozen=True)
class GateLimits:
    """Everything `check_setpoint` compares against (local ENU, SI)."""

    fence_radius_m: float
    alt_min_m: float
    alt_max_m: float
    v_xy_max_m_s: float
    v_z_max_m_s: float
    a_xy_max_m_s2: float
    a_z_min_m_s2: float
    a_z_max_m_s2: float
    tolerance: float
    step_margin_m: float
    # Where each velocity / acceleration limit came from: (field, config key or autopilot parameter).
    sources: tuple[tuple[str, str], ...] = ()
    # The horizontal magnitudes (the autopilot's; inf without one): the vector is scaled down to them.
    v_xy_norm_max_m_s: float = math.inf
    a_xy_norm_max_m_s2: float = math.inf

    @classmethod
    def from_config(cls, safety: SafetyConfig, limits, g_m_s2: float, autopilot=None,
                    autopilot_params: Mapping[str, str] | None = None) -> "GateLimits":
        """From ``safety``, the planner's `planner.config.LimitsConfig` (``limits``) and the
        autopilot's limits in force (``autopilot``: `planner.config.AutopilotLimitsConfig`, None:
        the planner's boxes only); the thrust bounds are ratios of m*g, so the vertical acceleration
        range needs only ``g_m_s2``. ``autopilot_params`` names the parameter an autopilot limit was
        read from (`companion.autopilot_limits.LimitInForce.param`), else it is its config key."""
        params = dict(autopilot_params or {})

        def ap(limit: str) -> str:
            return params.get(limit) or f"planner.autopilot.{limit}"

        v_xy = [(limits.v_xy_max_m_s, "planner.mpc.limits.v_xy_max_m_s")]
        a_xy = [(g_m_s2 * max(limits.tilt_max_rad, limits.tilt_cmd_max_rad),
                 "planner.mpc.limits.tilt_max_rad" if limits.tilt_max_rad >= limits.tilt_cmd_max_rad
                 else "planner.mpc.limits.tilt_cmd_max_rad")]
        if autopilot is not None:
            v_xy.append((autopilot.speed_max_m_s, ap("speed_max_m_s")))
            a_xy.append((autopilot.accel_max_m_s2, ap("accel_max_m_s2")))
            a_xy.append((g_m_s2 * math.tan(autopilot.tilt_max_rad), ap("tilt_max_rad")))
        v_xy_max, v_xy_src = min(v_xy, key=lambda c: c[0])  # a tie keeps the first: the planner's own box
        a_xy_max, a_xy_src = min(a_xy, key=lambda c: c[0])
        v_norm, v_norm_src, a_norm, a_norm_src = math.inf, "", math.inf, ""
        if autopilot is not None:  # the autopilot's limits are on the horizontal vector
            v_norm, v_norm_src = v_xy[1]
            a_norm, a_norm_src = min(a_xy[1:], key=lambda c: c[0])
        return cls(
            fence_radius_m=safety.fence_radius_m, alt_min_m=safety.alt_min_m, alt_max_m=safety.alt_max_m,
            v_xy_max_m_s=v_xy_max, v_z_max_m_s=limits.v_z_max_m_s, a_xy_max_m_s2=a_xy_max,
            a_z_min_m_s2=(limits.thrust_min_ratio - 1.0) * g_m_s2,
            a_z_max_m_s2=(limits.thrust_max_ratio - 1.0) * g_m_s2,
            tolerance=safety.limit_tolerance, step_margin_m=safety.step_margin_m,
            sources=(("v_xy_max_m_s", v_xy_src), ("v_z_max_m_s", "planner.mpc.limits.v_z_max_m_s"),
                     ("a_xy_max_m_s2", a_xy_src), ("a_z_min_m_s2", "planner.mpc.limits.thrust_min_ratio"),
                     ("a_z_max_m_s2", "planner.mpc.limits.thrust_max_ratio"),
                     ("v_xy_norm_max_m_s", v_norm_src), ("a_xy_norm_max_m_s2", a_norm_src)),
            v_xy_norm_max_m_s=v_norm, a_xy_norm_max_m_s2=a_norm,
        )

    @classmethod
    def from_planner(cls, safety: SafetyConfig, planner, resolved=None) -> "GateLimits":
        """The gate of the controller ``planner`` (`planner.config.PlannerConfig`) flies with: its
        boxes and its ``planner.autopilot``. ``resolved`` (`companion.autopilot_limits.AutopilotLimits`,
        read at connect) names the parameters; its ``limits`` must be ``planner.autopilot`` (one
        source of truth for the plans and the gate), else ValueError."""
        params: dict[str, str] = {}
        if resolved is not None:
            if resolved.limits != planner.autopilot:
                raise ValueError("setpoint gate: planner.autopilot is not the autopilot limits resolved at connect")
            params = {d.limit: d.param for d in resolved.detail if d.source == "autopilot" and d.param}
        return cls.from_config(safety, planner.mpc.limits, planner.model.g_m_s2, planner.autopilot, params)

    def status(self) -> dict:
        """``gate_limits`` for ``chase status`` / summary.json: field -> value (SI) and source."""
        src = dict(self.sources)
        return {f: {"value": round(float(getattr(self, f)), 4), "source": src.get(f, "")}
                for f in ("v_xy_max_m_s", "v_z_max_m_s", "a_xy_max_m_s2", "a_z_min_m_s2", "a_z_max_m_s2",
                          "v_xy_norm_max_m_s", "a_xy_norm_max_m_s2")}

    def describe(self) -> str:
        """One line: each velocity / acceleration limit and where it came from (the log at connect)."""
        return format_gate_limits(self.status())

    def top_speed_step_m(self, dt_s: float) -> np.ndarray:
        """Per-axis position step (m) at top speed (with the tolerance) over ``dt_s`` (s)."""
        k = (1.0 + self.tolerance) * max(dt_s, 0.0)
        return np.array([self.v_xy_max_m_s * k, self.v_xy_max_m_s * k, self.v_z_max_m_s * k])

    def max_step_m(self, dt_s: float, margin_m: float | None = None) -> np.ndarray:
        """Per-axis largest position step (m) over ``dt_s`` (s) since the previous setpoint, with
        ``margin_m`` (default the whole ``step_margin_m``) on top of top speed."""
        return self.top_speed_step_m(dt_s) + (self.step_margin_m if margin_m is None else margin_m)


@dataclass(frozen=True)
class Verdict:
    """What the gate decided: ``setpoint`` to send (clamped) or None with the ``reason``."""

    setpoint: SetpointEnu | None
    reason: str = ""
    clamped: tuple[str, ...] = ()

    @property
    def ok(self) -> bool:
        return self.setpoint is not None


def _clamp_box(x: list[float], lo: tuple[float, ...], hi: tuple[float, ...], tol: float) -> tuple[np.ndarray, bool, bool]:
    """(x clamped into [lo, hi], clamped?, beyond the tolerance band?), per component.

    Scalar arithmetic on three components (as ``np.clip`` computes them: ``min(max(x, lo), hi)``):
    numpy's per-call overhead made the gate a tenth of the in-process sim's time (issue 10).
    """
    y = []
    beyond = clamped = False
    for xi, lo_i, hi_i in zip(x, lo, hi):
        span = tol * max(abs(lo_i), abs(hi_i))
        if xi < lo_i - span or xi > hi_i + span:
            beyond = True
        yi = min(max(xi, lo_i), hi_i)
        clamped = clamped or yi != xi
        y.append(yi)
    return np.array(y), clamped, beyond


def _scale_xy(x: np.ndarray, norm_max: float) -> bool:
    """Scale ``x``'s horizontal part (in place) down to ``norm_max``; True when it was longer."""
    n = math.hypot(x[0], x[1])
    if n <= norm_max:
        return False
    k = norm_max / n
    x[0] *= k
    x[1] *= k
    return True


def _vector3(x) -> tuple[np.ndarray, list[float] | None]:
    """``x`` as a float array and, when it is a finite (3,) vector, its components (else None)."""
    a = np.asarray(x, dtype=float)
    if a.shape != (3,):
        return a, None
    c = a.tolist()
    return a, c if all(map(math.isfinite, c)) else None


_NAN3 = (math.nan, math.nan, math.nan)


def check_setpoint(sp: SetpointEnu, previous: SetpointEnu | None, limits: GateLimits, home_enu_m,
                   margin_m: float | None = None) -> Verdict:
    """The gate (module docstring): the setpoint to send, clamped, or a rejection with its reason.

    Parameters
    ----------
    sp : SetpointEnu
        The candidate.
    previous : SetpointEnu or None
        The last setpoint actually sent (None: no step check).
    limits : GateLimits
    home_enu_m : (3,) array
        Home in the local frame; non-finite components count as 0 (the local origin).
    margin_m : float, optional
        The step margin left in the bucket (default: all of ``limits.step_margin_m``).
    """
    p, pc = _vector3(sp.position_m if sp.position_m is not None else _NAN3)
    _, vc = _vector3(sp.velocity_m_s if sp.velocity_m_s is not None else _NAN3)
    ac = None
    if sp.accel_m_s2 is not None:
        _, ac = _vector3(sp.accel_m_s2)
    if (pc is None or vc is None or (sp.accel_m_s2 is not None and ac is None) or not math.isfinite(sp.t_s)
            or (sp.yaw_rad is not None and not math.isfinite(sp.yaw_rad))):
        return Verdict(None, "non_finite")
    home = [h if math.isfinite(h) else 0.0 for h in np.asarray(home_enu_m, dtype=float).tolist()]
    if math.hypot(pc[0] - home[0], pc[1] - home[1]) > limits.fence_radius_m:
        return Verdict(None, "fence")
    if not limits.alt_min_m <= pc[2] - home[2] <= limits.alt_max_m:
        return Verdict(None, "altitude")
    clamped = []
    v_hi = (limits.v_xy_max_m_s, limits.v_xy_max_m_s, limits.v_z_max_m_s)
    v, was, beyond = _clamp_box(vc, tuple(-h for h in v_hi), v_hi, limits.tolerance)
    if beyond:
        return Verdict(None, "velocity")
    was = _scale_xy(v, limits.v_xy_norm_max_m_s) or was
    if was:
        clamped.append("velocity")
    a = None
    if ac is not None:
        a_lo = (-limits.a_xy_max_m_s2, -limits.a_xy_max_m_s2, limits.a_z_min_m_s2)
        a_hi = (limits.a_xy_max_m_s2, limits.a_xy_max_m_s2, limits.a_z_max_m_s2)
        a, was, beyond = _clamp_box(ac, a_lo, a_hi, limits.tolerance)
        if beyond:
            return Verdict(None, "acceleration")
        was = _scale_xy(a, limits.a_xy_norm_max_m_s2) or was
        if was:
            clamped.append("acceleration")
    if previous is not None:
        step = limits.max_step_m(sp.t_s - previous.t_s, margin_m).tolist()
        prev = np.asarray(previous.position_m, dtype=float).tolist()
        if any(abs(x - q) > m for x, q, m in zip(pc, prev, step)):
            return Verdict(None, "step")
    return Verdict(SetpointEnu(sp.t_s, p.copy(), v, a, sp.yaw_rad), "", tuple(clamped))


_GATE_SHORT = {"v_xy_max_m_s": ("v_xy", "m/s"), "v_z_max_m_s": ("v_z", "m/s"), "a_xy_max_m_s2": ("a_xy", "m/s^2"),
               "v_xy_norm_max_m_s": ("|v_xy|", "m/s"), "a_xy_norm_max_m_s2": ("|a_xy|", "m/s^2")}


def format_gate_limits(d: Mapping) -> str:
    """`GateLimits.status` as one line for ``chase status``: ``v_xy 10 m/s (WPNAV_SPEED), ...``."""
    parts = []
    for key, (label, unit) in _GATE_SHORT.items():
        item = d.get(key)
        if isinstance(item, Mapping) and isinstance(item.get("value"), (int, float)) and math.isfinite(item["value"]):
            src = str(item.get("source") or "?").removeprefix("planner.")
            parts.append(f"{label} {float(item['value']):.3g} {unit} ({src})")
    return ", ".join(parts) if parts else "-"


def clamp_into_fence(p_m, limits: GateLimits, home_enu_m) -> np.ndarray:
    """``p_m`` moved (radially, then in altitude) onto the nearest point inside the fence."""
    home = np.where(np.isfinite(home_enu_m), home_enu_m, 0.0)
    p = np.array(p_m, dtype=float)
    d = p[:2] - home[:2]
    r = math.hypot(d[0], d[1])
    if r > limits.fence_radius_m:
        p[:2] = home[:2] + d * (limits.fence_radius_m / r)
    p[2] = min(max(p[2], home[2] + limits.alt_min_m), home[2] + limits.alt_max_m)
    return p


class SetpointGate:
    """`check_setpoint` with memory: the last setpoint sent, counters by reason, the current streak."""

    def __init__(self, limits: GateLimits) -> None:
        self.limits = limits
        self.last_sent: SetpointEnu | None = None
        self.rejected = {r: 0 for r in REASONS}
        self.clamped = {r: 0 for r in ("velocity", "acceleration")}
        self.last_reason = ""
        self.streak_start_s = math.nan  # first rejection of the current streak; NaN when none
        self.max_step_m = 0.0  # largest position step between two setpoints sent (m, any axis)
        self.margin_m = limits.step_margin_m  # the step margin left (module docstring: a bucket)
        self._logged: set[str] = set()

    def use_limits(self, limits: GateLimits) -> None:
        """Gate with ``limits`` from now on (the autopilot's, read at connect); counters and the
        previous setpoint are kept. Logged with each limit's source."""
        self.limits = limits
        self.margin_m = min(self.margin_m, limits.step_margin_m)
        _log.info("setpoint gate limits: %s", limits.describe())

    @property
    def rejections(self) -> int:
        return sum(self.rejected.values())

    def check(self, sp: SetpointEnu, home_enu_m) -> Verdict:
        """Gate ``sp`` against the last setpoint sent; count and log (once per reason) what failed."""
        verdict = check_setpoint(sp, self.last_sent, self.limits, home_enu_m, self.margin_m)
        if verdict.ok:
            for name in verdict.clamped:
                self.clamped[name] += 1
            return verdict
        self.rejected[verdict.reason] += 1
        self.last_reason = verdict.reason
        if math.isnan(self.streak_start_s):
            self.streak_start_s = sp.t_s
        if verdict.reason not in self._logged:
            self._logged.add(verdict.reason)
            _log.error("setpoint gate: rejected a setpoint (%s): p=%s v=%s; holding instead (logged once per reason)",
                       verdict.reason, np.array2string(np.asarray(sp.position_m, dtype=float), precision=2),
                       np.array2string(np.asarray(sp.velocity_m_s, dtype=float), precision=2))
        return verdict

    def sent(self, sp: SetpointEnu, accepted: bool = True) -> None:
        """Record ``sp`` as sent; ``accepted`` (a setpoint that passed, not a hold) ends a streak."""
        if sp.position_m is None:  # what is sent is a checked setpoint or a hold: both have a position
            raise ValueError("setpoint gate: a sent setpoint without a position")
        if self.last_sent is not None and self.last_sent.position_m is not None:  # always, by the check above
            step = [abs(x - q) for x, q in zip(np.asarray(sp.position_m, dtype=float).tolist(),
                                               np.asarray(self.last_sent.position_m, dtype=float).tolist())]
            self.max_step_m = max(self.max_step_m, max(step))
            dt = max(sp.t_s - self.last_sent.t_s, 0.0)
            excess = max(max(d - top, 0.0) for d, top in zip(step, self.limits.top_speed_step_m(dt).tolist()))
            full = self.limits.step_margin_m
            self.margin_m = min(full, max(0.0, self.margin_m - excess) + full * dt / MARGIN_REFILL_S)
        self.last_sent = sp
        if accepted:
            self.streak_start_s = math.nan

    def streak_s(self, now_s: float) -> float:
        """How long the current rejection streak has lasted (s); 0 when none."""
        return 0.0 if math.isnan(self.streak_start_s) else max(0.0, now_s - self.streak_start_s)

    def safe_hold(self, t_s: float, fallback_p_m, home_enu_m, yaw_rad: float | None) -> SetpointEnu | None:
        """The hold sent instead of a rejected setpoint: the last good position, clamped into the
        fence, zero velocity; ``fallback_p_m`` before any setpoint was sent. None if nothing finite."""
        p = self.last_sent.position_m if self.last_sent is not None else np.asarray(fallback_p_m, dtype=float)
        if p is None or not np.all(np.isfinite(p)):
            return None
        yaw = yaw_rad if yaw_rad is not None and math.isfinite(yaw_rad) else None
        return SetpointEnu(t_s, clamp_into_fence(p, self.limits, home_enu_m), np.zeros(3), None, yaw)

    def status(self) -> dict:
        """The counters for ``chase status`` (`companion.app.App.status`)."""
        return {
            "gate_rejections": self.rejections,
            "gate_rejected_by_reason": {k: v for k, v in self.rejected.items() if v},
            "gate_clamped": sum(self.clamped.values()),
            "gate_last_reason": self.last_reason or None,
            "gate_max_step_m": round(self.max_step_m, 4),
            "gate_limits": self.limits.status(),
        }
