"""Scheduled faults for the lock-step world (issue 8, "Faults and fuzzing"): when, what, where.

A :class:`Fault` is one event of the fault matrix: a kind, a start time and a duration in
simulated seconds, and the kind's parameters. :class:`FaultInjector` applies a world's
schedule every tick (``MockWorld.schedule`` adds to it):

- **link** kinds (``link_loss``, ``loss``, ``latency``, ``reorder``, ``duplicate``, ``corrupt``)
  put a `link_faults.FaultProfile` on a direction for the fault's window: ``up`` (companion to
  autopilot), ``down`` (the vehicle's telemetry), ``car`` (the car's messages) or ``both``
  (``up`` and ``down``);
- ``garbage`` sends extra datagrams from the autopilot's own address (a lone ``0xFD``, then a
  truncated MAVLink 2 frame, alternately) at ``value`` Hz: a stream that must be parsed per
  datagram for the autopilot's real frames to survive;
- **car** kinds: ``target_silent`` (the car's sensor messages stop; its heartbeat goes on) and
  ``target_jump`` (the car is ``value`` metres further East from ``start_s`` on, back after the
  window when ``duration_s > 0``): truth and messages agree, as after a relocalised GPS;
- **telemetry** kinds: ``telemetry_nan`` (position, velocity and attitude fields NaN and inf
  in turn) and ``telemetry_time_jump`` (``time_boot_ms``/``time_usec`` ``value`` seconds ahead);
- **autopilot** kinds: ``reboot`` (silent for the window, then back from boot: disarmed, the
  flavour's initial mode, ``time_boot_ms`` from zero, default stream rates), ``mode_switch``
  (the operator's RC switch to ``mode``), ``battery`` (the remaining charge drops to ``value``);
- **host** kinds (``planner_fail``, ``planner_late``, ``disk_full``, ``second_instance``) belong to
  the program flying against the world (the companion's harness, `companion.soak`): the
  world keeps them in its schedule but does nothing with them.

Nothing here reads a clock or draws a random number: the schedule is data, and the faulty
channels draw from their own seeded generators.
"""

from __future__ import annotations

import heapq
import math
from dataclasses import dataclass, replace
from typing import Iterable

import numpy as np

from sitl_mock.car import CarTruth
from sitl_mock.codec import Outgoing
from sitl_mock.link_faults import FaultProfile, worse

LINK_KINDS = ("link_loss", "loss", "latency", "reorder", "duplicate", "corrupt")
WORLD_KINDS = LINK_KINDS + ("garbage", "target_silent", "target_jump", "telemetry_nan", "telemetry_time_jump",
                            "reboot", "mode_switch", "battery")
HOST_KINDS = ("planner_fail", "planner_late", "disk_full", "second_instance")
KINDS = WORLD_KINDS + HOST_KINDS
DIRECTIONS = ("up", "down", "car", "both")
REORDER_DELAY_S = 0.05  # a reordered datagram arrives this much later (> 2 setpoint periods at 50 Hz)
# Messages whose position/attitude/time fields the telemetry faults touch.
_POSE_MESSAGES = ("LOCAL_POSITION_NED", "ATTITUDE", "ATTITUDE_QUATERNION", "ODOMETRY")
_TIME_FIELDS = {"time_boot_ms": 1e3, "time_usec": 1e6}
_NAN_FIELDS = ("x", "y", "z", "vx", "vy", "vz", "roll", "pitch", "yaw", "rollspeed", "pitchspeed", "yawspeed")
# A lone magic byte, then a MAVLink 2 header promising 33 bytes of payload that never come.
GARBAGE_DATAGRAMS = (b"\xfd", bytes([0xFD, 0x21, 0, 0, 7, 1, 1, 0x20, 0, 0, 1, 2, 3]))


class FaultError(ValueError):
    """A fault that cannot be scheduled (unknown kind or direction, bad time or value)."""


@dataclass(frozen=True)
class Fault:
    """One scheduled fault.

    Attributes
    ----------
    kind : one of `KINDS` (module docstring).
    start_s : simulated time it starts [s].
    duration_s : how long it lasts [s] (0 for the one-shot kinds: mode_switch, battery).
    direction : link kinds only: ``up``, ``down``, ``car`` or ``both``.
    value : the kind's magnitude: loss/reorder/duplicate/corrupt probability, latency [s],
        garbage rate [Hz], jump [m], time jump [s], battery remaining [0, 1].
    mode : mode_switch only: the flavour's mode name the operator selects.
    """

    kind: str
    start_s: float
    duration_s: float = 0.0
    direction: str = "both"
    value: float = 0.0
    mode: str = ""

    def __post_init__(self) -> None:
        if self.kind not in KINDS:
            raise FaultError(f"unknown fault kind {self.kind!r}; known: {', '.join(KINDS)}")
        if self.direction not in DIRECTIONS:
            raise FaultError(f"fault direction must be one of {', '.join(DIRECTIONS)}, got {self.direction!r}")
        for name in ("start_s", "duration_s", "value"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v)):
                raise FaultError(f"{self.kind}: {name} must be finite, got {v!r}")
        if self.start_s < 0.0 or self.duration_s < 0.0:
            raise FaultError(f"{self.kind}: start_s and duration_s must be >= 0")
        if self.kind in ("loss", "reorder", "duplicate", "corrupt", "battery") and not 0.0 <= self.value <= 1.0:
            raise FaultError(f"{self.kind}: value is a fraction in [0, 1], got {self.value}")
        if self.kind in ("latency", "garbage") and self.value <= 0.0:
            raise FaultError(f"{self.kind}: value must be positive, got {self.value}")
        if self.kind == "mode_switch" and not self.mode:
            raise FaultError("mode_switch needs the mode the operator selects")

    @property
    def end_s(self) -> float:
        return self.start_s + self.duration_s

    def active(self, t_s: float) -> bool:
        """Within the window [start, end) (a one-shot kind is never 'active', only due)."""
        return self.start_s <= t_s < self.end_s

    def shifted(self, dt_s: float) -> "Fault":
        """The same fault ``dt_s`` later (schedules written relative to a chase start)."""
        return replace(self, start_s=self.start_s + dt_s)

    def describe(self) -> str:
        where = f" {self.direction}" if self.kind in LINK_KINDS else ""
        what = f" {self.mode}" if self.kind == "mode_switch" else (f" {self.value:g}" if self.value else "")
        return f"{self.kind}{where}{what} at {self.start_s:.2f} s for {self.duration_s:g} s"


def link_profile(fault: Fault) -> FaultProfile:
    """The `FaultProfile` a link kind puts on its direction."""
    v = fault.value
    if fault.kind == "link_loss":
        return FaultProfile(loss=1.0)
    if fault.kind == "loss":
        return FaultProfile(loss=v)
    if fault.kind == "latency":
        return FaultProfile(latency_s=v)
    if fault.kind == "reorder":
        return FaultProfile(reorder=v, reorder_delay_s=REORDER_DELAY_S)
    if fault.kind == "duplicate":
        return FaultProfile(duplicate=v)
    if fault.kind == "corrupt":
        return FaultProfile(corrupt=v)
    raise FaultError(f"{fault.kind} is not a link fault")


class ShiftedCar:
    """A car trajectory moved by the scheduled jumps: ``state(t)`` is the car's plus the offsets at ``t``.

    A pure function of ``t`` (the car's sensor asks for past times too): each jump is a window
    ``[on, off)`` and an ENU offset. Everything else is the wrapped car's.
    """

    def __init__(self, car) -> None:
        self._car = car
        self._jumps: list[tuple[float, float, np.ndarray]] = []

    def __getattr__(self, name):  # release(), step_s, ... of the wrapped car
        return getattr(self._car, name)

    def add_jump(self, on_s: float, off_s: float, offset_enu_m) -> None:
        """Offset the car by ``offset_enu_m`` (2,) over ``[on_s, off_s)``; windows long over are dropped."""
        self._jumps = [j for j in self._jumps if j[1] > on_s - 60.0]
        self._jumps.append((float(on_s), float(off_s), np.asarray(offset_enu_m, dtype=float).reshape(2)))

    def offset(self, t_s: float) -> np.ndarray:
        off = np.zeros(2)
        for on, end, d in self._jumps:
            if on <= t_s < end:
                off = off + d
        return off

    def state(self, t_s: float) -> CarTruth:
        s = self._car.state(t_s)
        if not self._jumps:
            return s
        off = self.offset(t_s)
        return CarTruth(s.t_s, s.p_enu_m + off, s.v_enu_m_s, s.a_enu_m_s2, s.heading_rad, s.yaw_rate_rad_s)

    def sample(self, t_s) -> dict:
        ts = np.asarray(t_s, dtype=float).reshape(-1)
        out = self._car.sample(ts)
        out["p_enu_m"] = out["p_enu_m"] + np.array([self.offset(float(t)) for t in ts]).reshape(-1, 2)
        return out


class LapCar:
    """A closed car path driven over and over: ``state(t)`` is the car's at ``t mod lap_s``.

    A soak of hours otherwise integrates (and keeps) the car's whole path; on a closed path
    (the circle) the lap car is the same car with flat memory.
    """

    def __init__(self, car, lap_s: float) -> None:
        if not (math.isfinite(lap_s) and lap_s > 0.0):
            raise FaultError(f"lap_s must be positive, got {lap_s}")
        self._car = car
        self.lap_s = float(lap_s)

    def __getattr__(self, name):
        return getattr(self._car, name)

    def state(self, t_s: float) -> CarTruth:
        s = self._car.state(math.fmod(t_s, self.lap_s))
        return CarTruth(float(t_s), s.p_enu_m, s.v_enu_m_s, s.a_enu_m_s2, s.heading_rad, s.yaw_rate_rad_s)

    def sample(self, t_s) -> dict:
        ts = np.asarray(t_s, dtype=float).reshape(-1)
        out = self._car.sample(np.fmod(ts, self.lap_s))
        out["t_s"] = ts
        return out


@dataclass(frozen=True)
class InjectorCounters:
    """What the injector did: faults started by kind, garbage datagrams sent, telemetry messages altered."""

    started: dict
    garbage_datagrams: int
    telemetry_altered: int
    car_messages_dropped: int


class FaultInjector:
    """Applies a world's fault schedule tick by tick (`MockWorld` owns one; module docstring).

    Only pending and active faults are kept (a soak schedules hundreds over an hour): a fault
    whose window is over is dropped after its end was reported, and counted by kind.
    """

    def __init__(self) -> None:
        self._pending: list[tuple[float, int, Fault]] = []  # heap by start time
        self._active: list[tuple[int, Fault]] = []
        self._seq = 0
        self._garbage_next: dict[int, float] = {}
        self._garbage_k = 0
        self._c = dict(garbage_datagrams=0, telemetry_altered=0, car_messages_dropped=0)
        self._by_kind: dict[str, int] = {}

    def add(self, fault: Fault) -> None:
        if not isinstance(fault, Fault):
            raise FaultError(f"expected a Fault, got {fault!r}")
        heapq.heappush(self._pending, (fault.start_s, self._seq, fault))
        self._seq += 1

    def counters(self) -> InjectorCounters:
        return InjectorCounters(dict(self._by_kind), **self._c)

    @property
    def pending(self) -> int:
        return len(self._pending)

    def advance(self, t_s: float) -> tuple[list[Fault], list[Fault]]:
        """(faults started, faults ended) by ``t_s``, each reported once, in time order.

        A fault that starts and ends within the same call (zero duration) is reported in both.
        """
        started, ended = [], []
        while self._pending and t_s + 1e-9 >= self._pending[0][0]:
            _, i, f = heapq.heappop(self._pending)
            self._by_kind[f.kind] = self._by_kind.get(f.kind, 0) + 1
            self._active.append((i, f))
            started.append(f)
        still = []
        for i, f in self._active:
            if t_s + 1e-9 >= f.end_s:
                ended.append(f)
                self._garbage_next.pop(i, None)
            else:
                still.append((i, f))
        self._active = still
        return started, ended

    def active(self, t_s: float, kinds: Iterable[str]) -> list[Fault]:
        return [f for _, f in self._active if f.kind in kinds and f.active(t_s)]

    def link_profiles(self, t_s: float) -> dict[str, FaultProfile | None]:
        """The extra profile of each channel (``up``, ``down``, ``car``) at ``t_s`` (None: none)."""
        out: dict[str, FaultProfile | None] = {"up": None, "down": None, "car": None}
        for f in self.active(t_s, LINK_KINDS):
            for d in (("up", "down") if f.direction == "both" else (f.direction,)):
                out[d] = link_profile(f) if out[d] is None else worse(out[d], link_profile(f))
        return out

    def filter_car(self, t_s: float, msgs: list[Outgoing]) -> list[Outgoing]:
        """The car's messages at ``t_s`` minus its sensor's while it is silent (the heartbeat stays)."""
        if not msgs or not self.active(t_s, ("target_silent",)):
            return msgs
        kept = [m for m in msgs if m.name == "HEARTBEAT"]
        self._c["car_messages_dropped"] += len(msgs) - len(kept)
        return kept

    def alter_telemetry(self, t_s: float, msgs: list[Outgoing]) -> list[Outgoing]:
        """The vehicle's messages with the active telemetry faults applied."""
        nan = self.active(t_s, ("telemetry_nan",))
        jumps = self.active(t_s, ("telemetry_time_jump",))
        if not nan and not jumps:
            return msgs
        ahead_s = sum(f.value for f in jumps)
        out = []
        for m in msgs:
            if m.name not in _POSE_MESSAGES:
                out.append(m)
                continue
            fields = dict(m.fields)
            if nan:
                bad = math.nan if self._c["telemetry_altered"] % 2 == 0 else math.inf
                for k in _NAN_FIELDS:
                    if k in fields:
                        fields[k] = bad
                if "q" in fields:
                    fields["q"] = [bad] * 4
            if ahead_s:
                for k, scale in _TIME_FIELDS.items():
                    if k in fields:
                        fields[k] = max(0, int(fields[k] + ahead_s * scale))
            self._c["telemetry_altered"] += 1
            out.append(Outgoing(m.name, fields))
        return out

    def garbage(self, t_s: float) -> list[bytes]:
        """Garbage datagrams due by ``t_s`` from the active ``garbage`` faults (at their rate)."""
        out = []
        for i, f in self._active:
            if f.kind != "garbage" or not f.active(t_s):
                continue
            nxt = self._garbage_next.setdefault(i, f.start_s)
            while nxt <= t_s + 1e-9:
                out.append(GARBAGE_DATAGRAMS[self._garbage_k % len(GARBAGE_DATAGRAMS)])
                self._garbage_k += 1
                nxt += 1.0 / f.value
            self._garbage_next[i] = nxt
        self._c["garbage_datagrams"] += len(out)
        return out
