"""The car's roof platform and the quad's contact with it (issue 12, "Land on the moving car").

A rectangle ``length_m`` x ``width_m`` at ``height_m`` above the ground, centred on the car and
turning with its heading. What happens when the quad meets it is decided at the moment its
contact point (the body's origin: the mock's quad has no legs) comes down through the roof's
plane, from above, over the car (`classify_contact`, pure):

- inside the **footprint** (the roof shrunk by the quad's half-span ``quad_half_span_m``: every
  foot on the roof), slower than ``crash_vz_m_s`` downwards and ``crash_vxy_m_s`` horizontally
  relative to the car: **attached**. From then on the quad moves with the car (position = car +
  the contact point in the car's frame, velocity = the car's, level, heading turning with the
  car) while its thrust does not lift its weight (`LIFT_OFF_M_S`); it is "on the ground" for the
  autopilot's land detector and its controller (which idles the motors there, as PX4's does once
  landed), so EXTENDED_SYS_STATE says ON_GROUND as it would on a real roof.
- over the roof but not inside the footprint (a foot over the edge, or the body beside the roof
  but over the car): **edge** crash;
- inside the footprint, too fast: **hard** crash (vertical or horizontal, named);
- touching the **ground** harder than the same thresholds (a fall off the car, a dive): crash.
  A touchdown gentler than that (the autopilot's own LAND at 0.5-0.7 m/s) is a landing.

`RoofContact` applies the verdicts to the quadrotor body after every physics step
(``VehicleSim.contact``) and keeps the events for the world's summary; a crash stops the motors
(the world reports it as a STATUSTEXT). Crossing the roof's plane upwards (taking off from
under a parked car at home) is not a contact.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Protocol

from sitl_mock.car import CarTruth
from sitl_mock.params import GRAVITY_M_S2

CONTACT_KINDS = ("attach", "detach", "crash_edge", "crash_vertical", "crash_horizontal", "crash_ground")
LIFT_OFF_M_S = 0.05  # the thrust's excess over the weight, integrated, that lifts an attached quad off


class PlatformError(ValueError):
    """A roof platform that cannot exist (non-positive size, footprint larger than the roof)."""


@dataclass(frozen=True)
class RoofPlatform:
    """The landing platform on the car's roof.

    Attributes
    ----------
    height_m : roof top above the ground [m] (a car's roof: ~1.5 m).
    length_m, width_m : along and across the car's heading [m].
    quad_half_span_m : half the quad's foot span [m]; the footprint is the roof shrunk by it.
    crash_vz_m_s : descending faster than this at contact is a crash [m/s].
    crash_vxy_m_s : horizontal speed relative to the car above this at contact is a crash [m/s].
    """

    height_m: float = 1.5
    length_m: float = 1.2
    width_m: float = 1.0
    quad_half_span_m: float = 0.2
    crash_vz_m_s: float = 1.0
    crash_vxy_m_s: float = 0.8

    def __post_init__(self) -> None:
        for name in ("height_m", "length_m", "width_m", "quad_half_span_m", "crash_vz_m_s", "crash_vxy_m_s"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0.0):
                raise PlatformError(f"RoofPlatform.{name} must be a finite number > 0, got {value!r}")
        if 2.0 * self.quad_half_span_m >= min(self.length_m, self.width_m):
            raise PlatformError(f"RoofPlatform: the quad's span {2 * self.quad_half_span_m:g} m does not fit on a "
                                f"{self.length_m:g} x {self.width_m:g} m roof")


@dataclass(frozen=True)
class ContactEvent:
    """One contact: ``kind`` (`CONTACT_KINDS`) at ``t_s``; where, relative to the roof centre in the
    car's frame (``along_m`` forward, ``across_m`` left), and how fast (``vz_m_s`` descending,
    ``vxy_rel_m_s`` horizontal relative to the car)."""

    t_s: float
    kind: str
    along_m: float = math.nan
    across_m: float = math.nan
    vz_m_s: float = math.nan
    vxy_rel_m_s: float = math.nan

    @property
    def crash(self) -> bool:
        return self.kind.startswith("crash")

    @property
    def offset_m(self) -> float:
        """Horizontal distance from the roof centre [m]."""
        return math.hypot(self.along_m, self.across_m)

    def describe(self) -> str:
        return (f"{self.kind} at t={self.t_s:.2f} s, {self.offset_m:.3f} m from the roof centre, "
                f"v_down {self.vz_m_s:.2f} m/s, v_rel {self.vxy_rel_m_s:.2f} m/s")


def car_frame(dx_m: float, dy_m: float, heading_rad: float) -> tuple[float, float]:
    """An ENU offset from the car's centre in the car's frame: (along its heading, to its left)."""
    c, s = math.cos(heading_rad), math.sin(heading_rad)
    return c * dx_m + s * dy_m, -s * dx_m + c * dy_m


def over_car(platform: RoofPlatform, along_m: float, across_m: float) -> bool:
    """Some foot of a quad centred at (along, across) is over the roof (the roof grown by the span)."""
    h = platform.quad_half_span_m
    return abs(along_m) <= 0.5 * platform.length_m + h and abs(across_m) <= 0.5 * platform.width_m + h


def classify_contact(platform: RoofPlatform, t_s: float, along_m: float, across_m: float, vz_down_m_s: float,
                     vxy_rel_m_s: float) -> ContactEvent | None:
    """What a quad coming down through the roof's plane at (along, across) does (module docstring).

    None when it is not over the car (it passes beside it, towards the ground).
    """
    if not over_car(platform, along_m, across_m):
        return None
    h = platform.quad_half_span_m
    inside = abs(along_m) <= 0.5 * platform.length_m - h and abs(across_m) <= 0.5 * platform.width_m - h
    if not inside:
        kind = "crash_edge"
    elif vz_down_m_s > platform.crash_vz_m_s:
        kind = "crash_vertical"
    elif vxy_rel_m_s > platform.crash_vxy_m_s:
        kind = "crash_horizontal"
    else:
        kind = "attach"
    return ContactEvent(t_s, kind, along_m, across_m, vz_down_m_s, vxy_rel_m_s)


def ground_crash(platform: RoofPlatform, t_s: float, vz_down_m_s: float, vxy_m_s: float) -> ContactEvent | None:
    """A ground touchdown harder than the platform's crash thresholds, else None (a landing)."""
    if vz_down_m_s > platform.crash_vz_m_s or vxy_m_s > platform.crash_vxy_m_s:
        return ContactEvent(t_s, "crash_ground", math.nan, math.nan, vz_down_m_s, vxy_m_s)
    return None


class CarTruthSource(Protocol):
    """Where the car is: ``state(t_s)`` in ENU (`sitl_mock.car.CarTrajectory`, a scripted path, a fault wrapper)."""

    def state(self, t_s: float) -> CarTruth: ...


@dataclass
class RoofContact:
    """The contact model in the physics loop: ``step(t_s, body)`` after every physics step.

    ``car`` has ``state(t_s)`` (`sitl_mock.car.CarTruth`, ENU); the body is the quadrotor
    (`sitl_mock.quadrotor.QuadrotorBody`, NED). ``on_crash(event)`` is the world's report hook.
    """

    platform: RoofPlatform
    car: CarTruthSource
    mass_kg: float
    on_crash: Callable[[ContactEvent], None] | None = None
    attached: bool = False
    crashed: bool = False
    events: list[ContactEvent] = field(default_factory=list)
    _prev_height_m: float = 0.0  # the contact point's height at the previous physics step
    _t_prev_s: float = 0.0
    _lift_m_s: float = 0.0  # upward speed the thrust beyond the weight has built since it exceeded it
    _v_prev: tuple[float, float, float] = (0.0, 0.0, 0.0)
    _attach_xy: tuple[float, float] = (0.0, 0.0)  # the contact point in the car's frame
    _attach_yaw: float = 0.0  # the quad's yaw plus the car's heading (NED yaw turns against ENU heading)

    @property
    def touchdown(self) -> ContactEvent | None:
        """The first attach or crash, the one the landing is judged by."""
        return next((e for e in self.events if e.kind != "detach"), None)

    def step(self, t_s: float, body) -> None:
        roof = self.platform.height_m
        dt = max(0.0, t_s - self._t_prev_s)
        self._t_prev_s = t_s
        if self.attached:
            # Lifts off once the thrust beyond the weight would have given it LIFT_OFF_M_S upwards
            # (a go-around after an abort, a take-off from the roof); not on a thrust that only
            # touches the weight for a few ms while the motors spin down at touchdown.
            excess = body.thrust_n() / self.mass_kg - GRAVITY_M_S2
            self._lift_m_s = self._lift_m_s + excess * dt if excess > 0.0 else 0.0
            if self._lift_m_s <= LIFT_OFF_M_S:
                self._hold(t_s, body)
                return
            self.attached = False
            body.on_ground = False
            self.events.append(ContactEvent(t_s, "detach"))
            self._prev_height_m = roof + 1e-9
        if body.on_ground:
            if self._prev_height_m > 0.0:  # it just touched down
                vn, ve, vd = self._v_prev
                event = ground_crash(self.platform, t_s, vd, math.hypot(vn, ve))
                if event is not None:
                    self._crash(event)
            self._prev_height_m = 0.0
            return
        height = -body.pz
        if self._prev_height_m > roof >= height and not self.crashed:
            self._cross(t_s, body)
        self._prev_height_m = -body.pz
        self._v_prev = (body.vx, body.vy, body.vz)

    def _cross(self, t_s: float, body) -> None:
        car = self.car.state(t_s)
        dx, dy = body.py - float(car.p_enu_m[0]), body.px - float(car.p_enu_m[1])  # NED -> ENU
        along, across = car_frame(dx, dy, float(car.heading_rad))
        vx, vy = body.vy - float(car.v_enu_m_s[0]), body.vx - float(car.v_enu_m_s[1])
        event = classify_contact(self.platform, t_s, along, across, body.vz, math.hypot(vx, vy))
        if event is None:
            return
        if event.crash:
            self._crash(event)
            return
        self.events.append(event)
        self.attached = True
        self._lift_m_s = 0.0
        self._attach_xy = (along, across)
        self._attach_yaw = body.yaw_rad() + float(car.heading_rad)
        self._hold(t_s, body)

    def _hold(self, t_s: float, body) -> None:
        # Moves with the car: resting on the roof, level, its heading turning with the car's.
        car = self.car.state(t_s)
        psi = float(car.heading_rad)
        c, s = math.cos(psi), math.sin(psi)
        a, b = self._attach_xy
        east = float(car.p_enu_m[0]) + c * a - s * b
        north = float(car.p_enu_m[1]) + s * a + c * b
        rate = float(car.yaw_rate_rad_s)
        ve = float(car.v_enu_m_s[0]) - rate * (s * a + c * b)
        vn = float(car.v_enu_m_s[1]) + rate * (c * a - s * b)
        yaw = self._attach_yaw - psi
        body.px, body.py, body.pz = north, east, -self.platform.height_m
        body.vx, body.vy, body.vz = vn, ve, 0.0
        body.ax = body.ay = body.az = 0.0
        body.qw, body.qx, body.qy, body.qz = math.cos(0.5 * yaw), 0.0, 0.0, math.sin(0.5 * yaw)
        body.wx = body.wy = 0.0
        body.wz = -rate
        # Resting on a surface, as on the ground: the controller's land logic idles the motors
        # (PX4: landed -> idle thrust unless asked to climb); quadrotor.step then rests it on the
        # ground plane, and the next step() puts it back on the roof.
        body.on_ground = True

    def _crash(self, event: ContactEvent) -> None:
        self.events.append(event)
        self.attached = False
        if not self.crashed:
            self.crashed = True
            if self.on_crash is not None:
                self.on_crash(event)
