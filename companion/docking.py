"""Landing on the moving car (issue 12): the cone, the descent schedule, aborts and touchdown.

Pure: every function takes the time and the measured quantities; nothing here reads a clock,
talks MAVLink or commands anything. The loop (`companion.loop`) feeds `Descent.update` once per
planning step in mission state ``docking`` and lowers the planner's reference height above the
car (``Planner.height_above_car_m``) to ``roof_height_m + height_ref_m``; the chase itself (the
MPC, the setpoint gate) is the same as in ``chasing``.

- **Cone.** The quad may come down only while its horizontal error to the car (vehicle estimate
  minus car estimate, now) is inside a cone that narrows with the height above the roof:
  ``r(h) = cone_r0_m + cone_k * h``. Outside, the reference height is held (never lowered) and
  the quad keeps chasing at that height until the error is back inside.
- **Descent schedule.** ``descent_speed_m_s`` high up, ``final_speed_m_s`` within
  ``final_height_m`` of the roof (the contact speed), down to ``push_m`` below the roof: the
  reference ends inside the roof so the feet press on it until the autopilot's land detector
  has seen the touchdown (a reference at the roof would hover on it).
- **Abort** (back to ``chasing``: the planner's follow height again, so the MPC climbs back at
  its vertical limits): outside the cone for ``outside_abort_s`` in a row (``cone``), or the
  target older than ``target_age_abort_s`` (``target_age``: the car's position is a guess).
  The loop counts aborts by reason and tries again after ``retry_after_s`` of chasing, at most
  ``max_attempts`` times.
- **On the roof** (`on_roof`: the vehicle estimate within ``press_height_m`` of it and
  ``press_speed_m_s`` vertically, sitting, not still flying down onto it): the setpoint becomes
  `press_setpoint` (where the quad is, at the car's velocity, pressed down) until the disarm, so
  the autopilot's integrators do not wind up against the roof that carries the quad.
- **Touchdown** (`touched_down`): the autopilot says landed (EXTENDED_SYS_STATE
  ``MAV_LANDED_STATE_ON_GROUND``: PX4's land detector, ArduCopter's ``land_complete``), the
  height above the roof is ~0 and the vertical speed ~0. Then the loop disarms: PX4 accepts
  MAV_CMD_COMPONENT_ARM_DISARM once its land detector says landed (else "not landed"), and so
  does ArduCopter in GUIDED (a GCS disarm when ``land_complete``); neither needs a LAND mode
  first, and LAND would descend through the roof's plane looking for the ground.
"""

from __future__ import annotations

import math
from collections import Counter
from dataclasses import dataclass
from typing import ClassVar

# Why a descent ended without touchdown: its own rules (cone, target_age) and the mission's
# (target_lost: the ladder's coasting, safe_hold: the safety net).
ABORT_REASONS = ("cone", "target_age", "target_lost", "safe_hold")


@dataclass(frozen=True)
class DockingConfig:
    """Landing on the car (section ``docking``; docs/config.md). Heights above the car's roof."""

    roof_height_m: float = 1.5  # the roof's top above the ground the car drives on (home's)
    cone_r0_m: float = 0.08  # horizontal error allowed at the roof
    cone_k: float = 0.3  # ... plus this much per metre above it (m/m)
    descent_speed_m_s: float = 0.5  # reference descent rate above final_height_m
    final_speed_m_s: float = 0.3  # ... and below it: the contact speed
    final_height_m: float = 0.6
    push_m: float = 0.3  # the reference goes this far below the roof (presses the feet on it)
    outside_abort_s: float = 2.0  # outside the cone this long in a row: abort
    target_age_abort_s: float = 0.5  # no fresh car measurement for this long: abort
    touchdown_height_m: float = 0.1  # |height above the roof| within this ...
    touchdown_speed_m_s: float = 0.25  # ... and |vertical speed| within this, with the autopilot landed
    press_height_m: float = 0.04  # the press setpoint only this close to the roof ...
    press_speed_m_s: float = 0.1  # ... and this slow vertically (estimate): sitting on it, not flying down
    retry_after_s: float = 4.0  # after an abort, chase this long before trying again
    max_attempts: int = 3  # descents tried per request

    # One interval per number (the config loader checks them, naming the key); validate() the relation.
    RANGES: ClassVar[dict[str, str]] = {
        "roof_height_m": "(0, 10]", "cone_r0_m": "(0, 2]", "cone_k": "[0, 5]", "descent_speed_m_s": "(0, 3]",
        "final_speed_m_s": "(0, 3]", "final_height_m": "(0, 10]", "push_m": "(0, 2]", "outside_abort_s": "(0, 60]",
        "target_age_abort_s": "(0, 10]", "touchdown_height_m": "(0, 1]", "touchdown_speed_m_s": "(0, 2]",
        "press_height_m": "(0, 1]", "press_speed_m_s": "(0, 2]", "retry_after_s": "(0, 600]", "max_attempts": "[1, 20]",
    }

    def validate(self) -> None:
        if self.final_speed_m_s > self.descent_speed_m_s:
            raise ValueError(f"final_speed_m_s: must not exceed descent_speed_m_s ({self.descent_speed_m_s}), "
                             f"got {self.final_speed_m_s}")


def cone_radius_m(cfg: DockingConfig, height_m: float) -> float:
    """The horizontal error allowed at ``height_m`` above the roof: ``r0 + k * max(h, 0)`` (m)."""
    return cfg.cone_r0_m + cfg.cone_k * max(0.0, height_m)


def descent_rate_m_s(cfg: DockingConfig, height_m: float) -> float:
    """How fast the reference comes down at ``height_m`` above the roof (m/s, > 0)."""
    return cfg.final_speed_m_s if height_m <= cfg.final_height_m else cfg.descent_speed_m_s


def _near_roof(height_m: float, vz_m_s: float, height_tol_m: float, speed_tol_m_s: float) -> bool:
    return (math.isfinite(height_m) and math.isfinite(vz_m_s) and abs(height_m) <= height_tol_m
            and abs(vz_m_s) <= speed_tol_m_s)


def on_roof(cfg: DockingConfig, height_m: float, vz_m_s: float) -> bool:
    """The vehicle estimate says it sits on the roof (time for `press_setpoint`): within
    ``press_height_m`` of it and within ``press_speed_m_s`` vertically.

    Tighter than the touchdown check: a quad still flying ~0.1 m above the roof at 0.2 m/s (the
    estimate's lag at the final speed reads it slower than that) must not get the press, whose
    position is ``push_m`` inside the roof: the autopilot's vertical position loop dives at that
    0.4 m error (ArduPilot circle 2 m/s, rc-lab, seed 1: 0.22 -> 0.51 m/s down in the last 0.09 m;
    with the height alone, 0.04 m, the press still came 0.03 m up at 0.18 m/s: 0.35 m/s at contact).
    """
    return _near_roof(height_m, vz_m_s, cfg.press_height_m, cfg.press_speed_m_s)


def touched_down(cfg: DockingConfig, landed: bool, height_m: float, vz_m_s: float) -> bool:
    """On the roof: the autopilot reports landed, ~0 m above the roof and ~0 m/s vertically."""
    return bool(landed) and _near_roof(height_m, vz_m_s, cfg.touchdown_height_m, cfg.touchdown_speed_m_s)


def press_setpoint(cfg: DockingConfig, vehicle_p_m, car_v_m_s, lead_s: float) -> tuple[list[float], list[float]]:
    """The setpoint (ENU position, velocity) that holds a quad on the roof until the disarm.

    Horizontally where the quad is (``vehicle_p_m`` moved by the car's velocity over ``lead_s``)
    at the car's velocity: no position error for the autopilot's integrators to wind up while the
    roof carries the quad (a setpoint at the car's centre, a few cm away, grows a horizontal
    demand until its thrust lifts the quad off). Vertically ``push_m`` inside the roof,
    descending at ``final_speed_m_s``: the thrust stays below the weight.
    """
    vx, vy = float(car_v_m_s[0]), float(car_v_m_s[1])
    p = [float(vehicle_p_m[0]) + vx * lead_s, float(vehicle_p_m[1]) + vy * lead_s, cfg.roof_height_m - cfg.push_m]
    return p, [vx, vy, -cfg.final_speed_m_s]


@dataclass(frozen=True)
class DescentStep:
    """One planning step's decision: the reference height above the roof (m), inside the cone,
    the cone's radius there (m), and the abort reason (`ABORT_REASONS`) or None."""

    height_ref_m: float
    inside: bool
    cone_m: float
    abort: str | None = None


class Descent:
    """One descent: lowers the reference while inside the cone; says when to abort.

    Starts at ``height_m`` (the quad's height above the roof when docking begins), at ``t_s``.
    """

    def __init__(self, cfg: DockingConfig, t_s: float, height_m: float) -> None:
        self.cfg = cfg
        self.height_ref_m = float(height_m) if math.isfinite(height_m) else 0.0
        self._t_s = float(t_s)
        self._outside_since: float | None = None

    def update(self, t_s: float, height_m: float, error_m: float, target_age_s: float) -> DescentStep:
        """The decision at ``t_s`` for a quad ``height_m`` above the roof, ``error_m`` from the car
        horizontally, with a target ``target_age_s`` old (all finite, else treated as outside)."""
        cfg = self.cfg
        dt = max(0.0, t_s - self._t_s)
        self._t_s = t_s
        # The cone at the quad's height, not the reference's: the quad is where the error is measured.
        h = height_m if math.isfinite(height_m) else self.height_ref_m
        cone = cone_radius_m(cfg, h)
        inside = math.isfinite(error_m) and error_m <= cone
        if not (target_age_s <= cfg.target_age_abort_s):
            return DescentStep(self.height_ref_m, inside, cone, "target_age")
        if inside:
            self._outside_since = None
            rate = descent_rate_m_s(cfg, self.height_ref_m)
            self.height_ref_m = max(-cfg.push_m, self.height_ref_m - rate * dt)
            return DescentStep(self.height_ref_m, True, cone)
        if self._outside_since is None:
            self._outside_since = t_s
        if t_s - self._outside_since >= cfg.outside_abort_s - 1e-9:
            return DescentStep(self.height_ref_m, False, cone, "cone")
        # Hold: never lower the reference outside the cone, and bring it up to where the quad is
        # (no pending descent waiting to be flown once the error comes back).
        self.height_ref_m = max(self.height_ref_m, h)
        return DescentStep(self.height_ref_m, False, cone)


class DockingSession:
    """What one ``land-on-car`` request has done so far: attempts, aborts by reason, the descent.

    The loop asks `should_start` each cycle in ``chasing``; `start` begins a descent (an
    attempt), `step` runs it, `abort` ends it (counted, a retry after ``retry_after_s`` while
    attempts are left), `cancel` drops the request (the operator chose something else).
    """

    def __init__(self, cfg: DockingConfig) -> None:
        self.cfg = cfg
        self.wanted = False
        self.attempts = 0
        self.aborts: Counter[str] = Counter()
        self.abort_log: list[tuple[float, str]] = []  # (t_s, reason) of every abort
        self.descent: Descent | None = None
        self.last: DescentStep | None = None
        self.touchdown_s = math.nan
        self._next_try_s = math.inf

    def request(self, t_s: float) -> None:
        """Land on the car from ``t_s`` on (now, or later: ``mission.end_after_s`` with ``--auto``)."""
        self.wanted = True
        self.attempts = 0
        self._next_try_s = float(t_s)

    def cancel(self) -> None:
        self.wanted = False
        self.descent = None

    def should_start(self, t_s: float, chasing: bool) -> bool:
        return (self.wanted and chasing and self.descent is None and t_s >= self._next_try_s - 1e-9
                and self.attempts < self.cfg.max_attempts)

    def start(self, t_s: float, height_m: float) -> None:
        self.attempts += 1
        self.descent = Descent(self.cfg, t_s, height_m)
        self.last = None

    def step(self, t_s: float, height_m: float, error_m: float, target_age_s: float) -> DescentStep | None:
        if self.descent is None:
            return None
        self.last = self.descent.update(t_s, height_m, error_m, target_age_s)
        return self.last

    def abort(self, t_s: float, reason: str) -> None:
        self.aborts[reason] += 1
        self.abort_log.append((float(t_s), reason))
        self.descent = None
        self._next_try_s = t_s + self.cfg.retry_after_s
        if self.attempts >= self.cfg.max_attempts:
            self.wanted = False  # given up: the chase goes on at the follow height

    def landed(self, t_s: float) -> None:
        self.touchdown_s = float(t_s)
        self.descent = None
        self.wanted = False

    def status(self) -> dict:
        """For ``chase status``: requested, attempts, aborts by reason, the reference now."""
        last = self.last
        return {"requested": self.wanted, "attempts": self.attempts, "aborts": dict(self.aborts),
                "descending": self.descent is not None,
                "height_ref_m": round(last.height_ref_m, 3) if last is not None and self.descent is not None else None,
                "inside_cone": last.inside if last is not None and self.descent is not None else None,
                "touchdown_s": self.touchdown_s if math.isfinite(self.touchdown_s) else None}
