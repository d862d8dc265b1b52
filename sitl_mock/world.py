"""MockWorld: physics, autopilot, car and MAVLink endpoints, stepped in lock-step (DESIGN.md §6).

``step_to(t)`` advances everything to simulated time ``t`` in ticks of ``tick_s``: each tick
reads every datagram waiting on the endpoints (non-blocking), passes it through the uplink's
fault channel, handles what is due, runs the autopilot logic, integrates the vehicle, and
sends the telemetry and car messages due by the end of the tick through the downlink fault
channels. Nothing reads a clock, so the same seed gives the same bytes; the real-time runner
(``sitl_mock.realtime``) just calls ``step_to`` with wall time.
"""

from __future__ import annotations

import logging
import dataclasses
import math
from dataclasses import dataclass

import numpy as np

from sitl_mock import link_faults, modes, transport
from sitl_mock.autopilot import Autopilot
from sitl_mock.car_publisher import CarPublisher
from sitl_mock.codec import Codec, CodecError, Outgoing
from sitl_mock.docking import RoofContact, RoofPlatform
from sitl_mock.faults import LINK_KINDS, Fault, FaultError, FaultInjector, ShiftedCar
from sitl_mock.params import QUAD_PRESETS
from sitl_mock.setpoint_audit import AuditLimits, SetpointAudit
from sitl_mock.telemetry import Identity, LocalTangent, StreamScheduler, TelemetryBuilder
from sitl_mock.truth import TruthRecorder
from sitl_mock.vehicle import LocalSetpoint
from sitl_mock.worlds import DEFAULT_WORLD, WorldPresetError, make_vehicle, resolve

_log = logging.getLogger("sitl_mock")

DEFAULT_HOME = (47.397742, 8.545594, 488.0)  # PX4 SITL's default home (Zurich)


class WorldError(ValueError):
    """Bad world configuration or a step backwards in time."""


@dataclass(frozen=True)
class MockCounters:
    """What the world's links carried so far.

    Attributes
    ----------
    datagrams_in : datagrams read from the endpoints (before uplink faults).
    messages_in : well-formed messages handled or ignored.
    malformed : datagrams or frames that failed to parse (bad CRC, truncated, garbage).
    unknown : frames with a message id the dialect does not define.
    ignored : well-formed messages the mock has no handler for, or meant for another system.
    messages_out : messages sent (vehicle and car, before downlink faults).
    encode_errors : messages the mock failed to pack (a bug in the mock if ever non-zero).
    """

    datagrams_in: int
    messages_in: int
    malformed: int
    unknown: int
    ignored: int
    messages_out: int
    encode_errors: int


def _make_setpoint(pos, vel, acc, yaw, yaw_rate) -> LocalSetpoint:
    """Autopilot setpoint parts (NaN = not controlled) -> the vehicle's LocalSetpoint."""
    def vec(v):
        a = np.asarray(v, dtype=float)
        return a if any(math.isfinite(x) for x in a.reshape(-1).tolist()) else None  # floats: cheaper than numpy

    return LocalSetpoint(position_ned_m=vec(pos), velocity_ned_m_s=vec(vel), accel_ned_m_s2=vec(acc),
                         yaw_rad=None if not math.isfinite(yaw) else float(yaw),
                         yaw_rate_rad_s=None if not math.isfinite(yaw_rate) else float(yaw_rate))


class MockWorld:
    """A simulated PX4/ArduPilot copter and a car behind MAVLink endpoints, in simulated time.

    Parameters
    ----------
    autopilot : str
        ``"px4"`` or ``"ardupilot"``.
    scenario : Scenario
        From ``sitl_mock.scenarios.make_scenario``: the car's trajectory and measurement model.
    seed : int
        Seeds the vehicle's gusts, the car's noise and every fault channel.
    vehicle_endpoint : str
        ``udpout:HOST:PORT``, ``udpin:HOST:PORT`` or ``pipe:NAME`` (see ``sitl_mock.transport``).
    car_endpoint : str or None
        The car's endpoint; None publishes the car on the vehicle endpoint (a mavlink-router setup).
    faults : str
        Fault profile name (``sitl_mock.link_faults.PROFILES``), applied to each direction.
    quad : str
        Vehicle preset (``sitl_mock.params.QUAD_PRESETS``).
    home : (lat_deg, lon_deg, alt_m)
        Home, the origin of the local NED frame.
    car_sysid : int
        The car's MAVLink system id (the vehicle is 1).
    start_airborne : bool
        Start hovering armed (in the flavour's hold mode) instead of disarmed on the ground.
    heartbeat_hz : float
        Vehicle HEARTBEAT rate.
    car_only : bool
        No vehicle: only the car publishes (to pair with a real SITL).
    car_rate_hz : float or None
        Car publication rate (None: the scenario's measurement rate).
    ready_after_s : float
        Simulated time after which the vehicle is ready to arm.
    tick_s : float
        Autopilot/telemetry tick; physics integrates finer inside.
    world : str
        ``"stock"`` (default: upstream tuning, EKF-like estimate, link latency, outdoor wind) or
        ``"stiff"`` (stiff cascade, truth, ideal link, still air); ``sitl_mock.worlds``. The
        resolved setup is ``world.setup`` (``world.setup.describe()`` names it).
    tuning : str or None
        Override the world's position-controller tuning (``"stock"`` / ``"stiff"``,
        ``sitl_mock.params.TUNINGS``); None: the world's.
    audit : AuditLimits or None
        Audit every SET_POSITION_TARGET_LOCAL_NED as it arrives at the endpoint, before the
        uplink's faults (`sitl_mock.setpoint_audit`; ``world.audit``).
    record_truth : bool
        Keep the ground truth (``world.truth``); off for long soaks (memory).
    truth_period_s : float
        How often the truth is recorded (s; 0: every tick). The metrics need the setpoint rate,
        not the tick: the in-process sim records every 20 ms (`companion.sim_ports`), and so can
        the lock-step run (issue 10).
    platform : RoofPlatform or None
        A landing platform on the car's roof with its contact model (`sitl_mock.docking`;
        ``world.docking``, its events and crashes); None: the car has no roof to land on.

    Faults scheduled with `schedule` (`sitl_mock.faults`) apply on top of the ``faults`` profile.
    """

    def __init__(self, *, autopilot: str = "px4", scenario, seed: int = 0, vehicle_endpoint: str | None = None,
                 car_endpoint: str | None = None, faults: str = "clean", quad: str = "px4",
                 home: tuple[float, float, float] = DEFAULT_HOME, car_sysid: int = 2,
                 start_airborne: bool = False, heartbeat_hz: float = 1.0, car_only: bool = False,
                 car_rate_hz: float | None = None, ready_after_s: float = 1.0, tick_s: float = 0.005,
                 world: str = DEFAULT_WORLD, tuning: str | None = None, audit: AuditLimits | None = None,
                 record_truth: bool = True, platform: RoofPlatform | None = None,
                 truth_period_s: float = 0.0) -> None:
        try:
            self.flavour = modes.flavour(autopilot)
            fault = link_faults.profile(faults)
        except (modes.ModeError, link_faults.FaultProfileError) as exc:
            raise WorldError(str(exc)) from None
        try:
            self.setup = resolve(world, getattr(scenario, "environment", "indoor"), seed=int(seed))
        except WorldPresetError as exc:
            raise WorldError(str(exc)) from None
        if tuning is not None:
            self.setup = dataclasses.replace(self.setup, tuning=tuning)
        if quad not in QUAD_PRESETS:
            raise WorldError(f"unknown quad {quad!r}; known: {', '.join(QUAD_PRESETS)}")
        if not (1 <= int(car_sysid) <= 255) or int(car_sysid) == 1:
            raise WorldError(f"car_sysid must be in 2..255 (the vehicle is 1), got {car_sysid}")
        if not (0.0005 <= tick_s <= 0.05):
            raise WorldError(f"tick_s must be in [0.0005, 0.05] s, got {tick_s}")
        if car_only and car_endpoint is None:
            car_endpoint = vehicle_endpoint
        if car_only and car_endpoint is None:
            raise WorldError("car_only needs a car endpoint")
        if not car_only and vehicle_endpoint is None:
            raise WorldError("vehicle_endpoint is required")
        try:
            self.tangent = LocalTangent(*home)
        except (TypeError, ValueError) as exc:
            raise WorldError(f"bad home {home!r}: {exc}") from None
        # The car as the scheduled jumps move it: truth and messages both see the moved car.
        self.car_shift = ShiftedCar(scenario.car)
        scenario = dataclasses.replace(scenario, car=self.car_shift)
        self.scenario = scenario
        self.injector = FaultInjector()
        self.audit = SetpointAudit(audit) if audit is not None else None
        self._boot_s = 0.0
        self._silent_until = -math.inf
        self._heartbeat_hz = float(heartbeat_hz)
        self.seed = int(seed)
        self.tick_s = float(tick_s)
        if not (math.isfinite(truth_period_s) and truth_period_s >= 0.0):
            raise WorldError(f"truth_period_s must be finite and >= 0, got {truth_period_s}")
        self._truth_period_s = float(truth_period_s)
        self._next_truth_s = self._truth_period_s  # the first record is at 0 (below)
        self.car_only = bool(car_only)
        self._t = 0.0
        seeds = np.random.SeedSequence(self.seed).spawn(4)
        s_up, s_down, s_car, s_vehicle = (int(s.generate_state(1)[0]) for s in seeds)
        self._c = dict(datagrams_in=0, messages_in=0, malformed=0, unknown=0, ignored=0, messages_out=0,
                       encode_errors=0)
        self._endpoints: list = []
        self.vehicle_endpoint = None
        self.vehicle = None
        self.autopilot: Autopilot | None = None
        if not car_only:
            self.vehicle_endpoint = self._open(vehicle_endpoint)
            # The world's own link latency/jitter under any fault profile (the worse field wins).
            vlink = link_faults.worse(fault, self.setup.link)
            self._uplink = link_faults.FaultyChannel(vlink, s_up)
            self._downlink = link_faults.FaultyChannel(vlink, s_down)
            self._vcodec = Codec(1, 1, self.flavour.dialect)
            self._tap = Codec(1, 1, self.flavour.dialect)  # the audit's own parser (its own state)
            try:
                self.vehicle = make_vehicle(self.setup, QUAD_PRESETS[quad], seed=s_vehicle, flavour=self.flavour.name)
            except ValueError as exc:
                self.close()
                raise WorldError(str(exc)) from None
            # The quad starts at home, the local origin (the scenario's start is the car's).
            start = np.array([0.0, 0.0, -2.0 if start_airborne else 0.0])
            self.vehicle.reset(0.0, start, airborne=bool(start_airborne))
            self.builder = TelemetryBuilder(Identity(self.flavour, 1, 1), self.tangent)
            self.streams = StreamScheduler(heartbeat_hz, buildable=self.builder.names)
            self.autopilot = Autopilot(self.flavour, self.vehicle, _make_setpoint, self.streams,
                                       self.tangent.geodetic_to_ned, home_alt_m=self.tangent.alt_m,
                                       ready_after_s=ready_after_s, landed=not start_airborne)
            # The car's roof platform and the contact model (issue 12): world.docking, None without one.
            self.docking = None if platform is None else RoofContact(
                platform, scenario.car, QUAD_PRESETS[quad].mass_kg,
                on_crash=lambda e: self.autopilot.crash(f"{e.kind[6:]} {e.offset_m:.2f} m {e.vz_m_s:.1f} m/s"))
            self.vehicle.contact = self.docking
            # Ground truth for the metrics, one row per tick or per truth_period_s (sitl_mock.truth).
            self.truth: TruthRecorder | None = TruthRecorder(self.vehicle, scenario.car) if record_truth else None
            if self.truth is not None:
                self.truth.record(0.0)
        else:
            self.truth = None
            self.docking = None
        if car_endpoint is None or (not car_only and car_endpoint == vehicle_endpoint):
            self.car_endpoint = self.vehicle_endpoint
        else:
            self.car_endpoint = self._open(car_endpoint)
        self._carlink = link_faults.FaultyChannel(fault, s_car)
        self.car = CarPublisher(scenario, self.tangent, rate_hz=car_rate_hz, seed=s_car)
        self.car_sysid = int(car_sysid)
        self._ccodec = Codec(self.car_sysid, 1, "ardupilotmega")

    def _open(self, spec: str):
        try:
            ep = transport.open_endpoint(spec)
        except transport.TransportError as exc:
            self.close()
            raise WorldError(str(exc)) from None
        self._endpoints.append(ep)
        return ep

    # ------------------------------------------------------------------ public
    @property
    def t_s(self) -> float:
        return self._t

    @property
    def counters(self) -> MockCounters:
        return MockCounters(**self._c)

    def endpoints(self) -> list:
        """The open endpoints (for ``fileno()`` waits in the real-time runner)."""
        return list(self._endpoints)

    def close(self) -> None:
        for ep in self._endpoints:
            ep.close()
        self._endpoints = []

    def schedule(self, fault: Fault) -> None:
        """Add a fault to the schedule (`sitl_mock.faults`); it must not start in the past."""
        if not isinstance(fault, Fault):
            raise WorldError(f"schedule() takes a sitl_mock.faults.Fault, got {fault!r}")
        if fault.start_s < self._t - 1e-9:
            raise WorldError(f"fault {fault.describe()} starts before now ({self._t:.3f} s)")
        needs_vehicle = fault.kind not in ("target_silent", "target_jump") and not (
            fault.kind in LINK_KINDS and fault.direction == "car")
        if self.car_only and needs_vehicle:
            raise WorldError(f"fault {fault.kind} needs the vehicle (this world is car-only)")
        try:
            self.injector.add(fault)
        except FaultError as exc:
            raise WorldError(str(exc)) from None

    @property
    def silent(self) -> bool:
        """The autopilot is rebooting: it neither listens nor talks."""
        return self._t < self._silent_until

    def step_to(self, t_s: float) -> None:
        """Advance the whole world to simulated time ``t_s`` (see the module docstring)."""
        if not math.isfinite(t_s) or t_s < self._t - 1e-9:
            raise WorldError(f"step_to({t_s!r}): time must be finite and not before now ({self._t} s)")
        self._receive()
        while self._t < t_s - 1e-12:
            t_next = min(t_s, self._t + self.tick_s)
            self._tick(t_next)

    # ------------------------------------------------------------------ internals
    def _receive(self) -> None:
        if self.car_only:
            for ep in self._endpoints:
                self._c["datagrams_in"] += len(ep.receive())  # nobody to answer: drain and drop
            return
        for d in self.vehicle_endpoint.receive():
            self._c["datagrams_in"] += 1
            if self.audit is not None:
                self._audit(d)
            self._uplink.submit(self._t, d)
        if self.car_endpoint is not self.vehicle_endpoint and self.car_endpoint is not None:
            self._c["datagrams_in"] += len(self.car_endpoint.receive())

    def _audit(self, data: bytes) -> None:
        res = self._tap.decode(data)
        for msg in res.messages:
            if msg.name == "SET_POSITION_TARGET_LOCAL_NED" and (msg.src_sysid, msg.src_compid) != (1, 1):
                self.audit.observe(self._t, msg.fields, self.vehicle.truth().p_ned_m)

    def _apply_faults(self, t: float) -> None:
        started, ended = self.injector.advance(t)
        for f in started:
            self._start_fault(f, t)
        for f in ended:
            if f.kind == "reboot" and self.autopilot is not None:
                self._boot(t)
        extra = self.injector.link_profiles(t)
        if self.autopilot is not None:
            self._uplink.set_extra(extra["up"])
            self._downlink.set_extra(extra["down"])
        self._carlink.set_extra(extra["car"])

    def _start_fault(self, f: Fault, t: float) -> None:
        _log.info("fault: %s", f.describe())
        if f.kind == "target_jump":
            self.car_shift.add_jump(f.start_s, f.end_s if f.duration_s > 0.0 else math.inf, (f.value, 0.0))
        elif self.autopilot is None:
            return
        elif f.kind == "reboot":
            self.autopilot.reboot(t)
            self._silent_until = f.end_s
        elif f.kind == "mode_switch":
            self.autopilot.operator_mode(f.mode)
        elif f.kind == "battery":
            self.autopilot.set_battery(f.value)

    def _boot(self, t: float) -> None:
        """The autopilot is back from a reboot: time from zero, default streams, initial state."""
        self._boot_s = t
        self.streams = StreamScheduler(self._heartbeat_hz, buildable=self.builder.names, t0_s=t)
        self.autopilot.reboot(t, telemetry=self.streams)

    def _tick(self, t_next: float) -> None:
        t = self._t
        self._apply_faults(t)
        out: list[Outgoing] = []
        if self.autopilot is not None:
            silent = self.silent
            for d in self._uplink.deliver(t):
                if not silent:
                    out.extend(self._handle_datagram(d, t))
            if not silent:
                out.extend(self.autopilot.update(t))
            self.vehicle.advance(t_next)
        self._t = t_next
        if self.autopilot is not None:
            if self.truth is not None and t_next >= self._next_truth_s - 1e-9:
                self.truth.record(t_next)
                self._next_truth_s += self._truth_period_s
                if self._next_truth_s <= t_next:
                    self._next_truth_s = t_next + self._truth_period_s
            if not self.silent:
                due = self.streams.due(t_next)
                if due:  # the snapshot only when a message is due (not every tick; both are pure reads)
                    # Telemetry reports what the autopilot believes: its estimate (sitl_mock.estimate).
                    truth = self.vehicle.reported()
                    state = self.autopilot.state()
                    t_boot = t_next - self._boot_s  # what time_boot_ms counts
                    for name in due:
                        m = self.builder.build(name, t_boot, truth, state)
                        if m is not None:
                            out.append(m)
                out = self.injector.alter_telemetry(t_next, out)
            for g in self.injector.garbage(t_next):
                self._downlink.submit(t_next, g)
            self._send(out, self._vcodec, self._downlink, self.vehicle_endpoint, t_next)
        self._send(self.injector.filter_car(t_next, self.car.due(t_next)), self._ccodec, self._carlink,
                   self.car_endpoint, t_next)

    def _handle_datagram(self, data: bytes, t: float) -> list[Outgoing]:
        res = self._vcodec.decode(data)
        self._c["malformed"] += res.malformed
        self._c["unknown"] += res.unknown
        out: list[Outgoing] = []
        for msg in res.messages:
            self._c["messages_in"] += 1
            # Our own frames looped back, or the car's: not for the autopilot. Other senders
            # with sysid 1 (MAVSDK as a companion uses 1/195) are fine.
            if (msg.src_sysid, msg.src_compid) in ((1, 1), (self.car_sysid, 1)) or not self.autopilot.handles(msg.name):
                self._c["ignored"] += 1
                continue
            out.extend(self.autopilot.handle(msg, t))
        return out

    def _send(self, msgs: list[Outgoing], cdc: Codec, channel: link_faults.FaultyChannel, ep, t: float) -> None:
        if ep is None:
            return
        for m in msgs:
            try:
                data = cdc.encode(m.name, **m.fields)
            except CodecError as exc:
                self._c["encode_errors"] += 1
                _log.error("cannot pack %s: %s", m.name, exc)
                continue
            self._c["messages_out"] += 1
            channel.submit(t, data)
        for d in channel.deliver(t):
            ep.send(d)
