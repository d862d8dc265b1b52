"""The ports of `chase sim --transport inproc`: sitl_mock behind `Autopilot` and `TargetSource`, no MAVLink.

`SimAutopilot` is the in-process adapter of `link.ports.Autopilot` (beside the pymavlink, MAVSDK
and fake ones) over the world's own autopilot (`sitl_mock.autopilot.Autopilot`, issue 10: one
autopilot for both transports): its arming checks, command results, modes, take-off, land and
return, offboard/GUIDED rules, failsafes and parameters are the MAVLink mock's. The adapter hands
it the messages the pymavlink adapter sends (`sitl_mock.codec.Incoming`, decoded, no bytes: the
same COMMAND_LONGs, SET_POSITION_TARGET_LOCAL_NED with float32 fields, PARAM_REQUEST_READs),
raises the pymavlink adapter's errors on their COMMAND_ACKs, and reads the autopilot's state and
the vehicle's estimate for `telemetry` (no link latency, no stream rates). Time is the world's:
the adapter is the clock's ticker (``clock.add_ticker(autopilot.step_to)``) and steps the world's
autopilot and vehicle in the order `sitl_mock.world.MockWorld` does (mode logic at the start of a
tick, then physics), so each sleep of the loop advances the vehicle.

`SensorTargetSource` is the scripted car: the world's own car sensor (noise, latency, jitter and
loss of the scenario, the same seeded draws the MAVLink car publishes) delivered on the run's clock.

Used only by the simulator entry points (`companion.sim`, `companion.bench`): the flight service
never imports this module (tests/unit/test_architecture.py).
"""

from __future__ import annotations

import math

import numpy as np

from link.frames import enu_to_ned, ned_to_enu, paper_tilt_from_attitude, yaw_enu_to_ned, yaw_ned_to_enu
from link.gimbal import PitchYaw, pitchyaw_args
from link.modes import MODE_TABLES
from link.params import ParamReader, ParamReadResult, ParamValue
from link.ports import (
    Clock,
    CommandDenied,
    CommandFailed,
    CommandUnsupported,
    Flavour,
    LandedState,
    ModeChangeFailed,
    NotReady,
    OperatorTookOver,
    SetpointEnu,
    Telemetry,
    TargetObservation,
    check_takeoff_alt_m,
    check_vector3,
)
from sitl_mock import codec
from sitl_mock.car_sensor import CarSensor
from sitl_mock.codec import Incoming, Outgoing
from sitl_mock.world import MockWorld

OWN_ID = (1, 191)  # the companion's (sysid, compid), as the pymavlink adapter's
FORCE_DISARM_MAGIC = 21196.0
READY_POLL_S = 0.01  # how often wait_ready looks (simulated s)
KEEPALIVE_PERIOD_S = 0.02  # PX4's pre-stream rate (the link's default 50 Hz)
FAILSAFE_TEXT_WINDOW_S = 2.0  # as link.offboard_session: a failsafe text this recent explains a mode change
OFFBOARD_QUIET_S = 0.5

# SET_POSITION_TARGET type_mask bits (a set bit: ignored), as link.offboard_session sends them.
_IGNORE = {"position": 0b111, "velocity": 0b111 << 3, "accel": 0b111 << 6, "yaw": 1 << 10, "yaw_rate": 1 << 11}


def _f32(x: float) -> float:
    """A value as MAVLink's float32 field carries it."""
    return float(np.float32(x))


class SimAutopilot:
    """`link.ports.Autopilot` over ``world.autopilot`` and ``world.vehicle`` (module docstring). Times from ``clock`` only.

    Parameters
    ----------
    clock : Clock
        The run's `SimClock`; register `step_to` as its ticker.
    world : MockWorld
        Built by sitl_mock's own API (vehicle preset, tuning, seed); its autopilot, vehicle, car
        and truth recorder are used, its MAVLink side never runs.
    flavour : Flavour
        Mode names and the command conventions (the world's autopilot must be the same flavour).
    truth_period_s : float
        How often the world's truth recorder samples (s; 0: every tick). The metrics need the
        setpoint rate, not the 5 ms tick: recording every tick was a sixth of the run's time.
    prestream_s : float
        PX4: how long `start_offboard` streams the hold point before OFFBOARD (s; the link's
        ``offboard_prestream_s``). The autopilot needs one setpoint within 0.5 s either way.
    """

    def __init__(self, clock: Clock, world: MockWorld, flavour: Flavour = Flavour.PX4,
                 truth_period_s: float = 0.02, prestream_s: float = 0.0) -> None:
        if world.vehicle is None or world.autopilot is None:  # both or neither: MockWorld makes them together
            raise NotReady("the simulated world has no vehicle (car-only)")
        if world.flavour.name != Flavour(flavour).value:
            raise NotReady(f"the simulated autopilot is {world.flavour.name}, not {Flavour(flavour).value}")
        self.clock = clock
        self.world = world
        self.vehicle = world.vehicle
        self.ap = world.autopilot  # the world's mode logic, arming, failsafes, params and gimbal manager
        self.flavour = Flavour(flavour)
        self._modes = MODE_TABLES[self.flavour]  # the mode names, one table (link.modes)
        self.prestream_s = float(prestream_s)
        self.in_control = False
        self.operator_took_over = False
        self.takeover_cause = ""  # "", operator, offboard_loss, autopilot_failsafe (link.offboard_session)
        self.status_texts: list[str] = []
        self.setpoints = 0
        self._expected_mode: str | None = None
        self._failsafe_text: tuple[float, str] | None = None
        self._t_setpoint_s = -math.inf
        self._t = clock.now()
        self._truth_period_s = float(truth_period_s)
        self._next_truth_s = self._t

    # ------------------------------------------------------------------ simulated time
    def step_to(self, t_s: float) -> None:
        """The clock's ticker: the autopilot's mode logic at the start of the tick, then physics to ``t_s``."""
        self._events(self.ap.update(self._t))
        self.vehicle.advance(t_s)
        self._t = t_s
        if self.world.truth is not None and t_s >= self._next_truth_s - 1e-9:
            self.world.truth.record(t_s)
            self._next_truth_s += self._truth_period_s
            if self._next_truth_s <= t_s:
                self._next_truth_s = t_s + self._truth_period_s
        self._check_takeover(t_s)

    def _events(self, out: list[Outgoing]) -> None:
        for m in out:
            if m.name == "STATUSTEXT":
                text = str(m.fields["text"])
                self.status_texts.append(text)
                if "failsafe" in text.lower():
                    self._failsafe_text = (self._t, text.lower())

    def _check_takeover(self, now: float) -> None:
        """A mode neither ours nor asked for ends our control (`link.offboard_session.OffboardSession.on_mode`)."""
        mode = self.ap.mode.name
        if not self.in_control or mode == self._modes.offboard or mode == self._expected_mode:
            return
        self.in_control = False
        self.operator_took_over = True
        text = self._failsafe_text
        recent = text is not None and now - text[0] <= FAILSAFE_TEXT_WINDOW_S
        if self.ap.failsafe or recent:
            said = text[1] if recent and text is not None else ""
            quiet = now - self._t_setpoint_s > OFFBOARD_QUIET_S
            self.takeover_cause = "offboard_loss" if "offboard" in said or quiet else "autopilot_failsafe"
        else:
            self.takeover_cause = "operator"

    # ------------------------------------------------------------------ messages to the autopilot
    def _handle(self, name: str, fields: dict) -> list[Outgoing]:
        msg = Incoming(name, codec.message_id(name), OWN_ID[0], OWN_ID[1], fields)
        out = self.ap.handle(msg, self.clock.now())
        self._events(self.ap.drain_events())
        return out

    def _target(self) -> dict:
        return {"target_system": self.ap.sysid, "target_component": self.ap.compid}

    def command(self, command: int, *params: float) -> None:
        """COMMAND_LONG; its COMMAND_ACK's refusal raised as the pymavlink adapter raises it."""
        p = [float(x) for x in params] + [0.0] * (7 - len(params))
        fields = {**self._target(), "command": command, "confirmation": 0, **{f"param{i + 1}": _f32(p[i]) for i in range(7)}}
        acks = [m for m in self._handle("COMMAND_LONG", fields) if m.name == "COMMAND_ACK"]
        result = acks[0].fields["result"] if acks else codec.MAV_RESULT_UNSUPPORTED
        if result == codec.MAV_RESULT_ACCEPTED:
            return
        if result == codec.MAV_RESULT_UNSUPPORTED:
            raise CommandUnsupported(command, result)
        if result == codec.MAV_RESULT_FAILED:
            raise CommandFailed(command, result)
        raise CommandDenied(command, result)

    def set_mode(self, name: str) -> None:
        """DO_SET_MODE (`link.modes` parameters); ModeChangeFailed unless the autopilot is then in it."""
        target = name.upper()
        self._expected_mode = target
        try:
            self.command(codec.MAV_CMD_DO_SET_MODE, *self._modes.do_set_mode_params(target))
            if self.ap.mode.name != target:
                raise ModeChangeFailed(f"mode {target} not entered (in {self.ap.mode.name})")
        finally:
            self._expected_mode = None

    def _send_target(self, p, v, a, yaw, yaw_rate) -> None:
        """One SET_POSITION_TARGET_LOCAL_NED of checked ENU values (None: ignored), as `link.offboard_session` sends it."""
        mask = 0
        for key, value in (("position", p), ("velocity", v), ("accel", a), ("yaw", yaw), ("yaw_rate", yaw_rate)):
            if value is None:
                mask |= _IGNORE[key]
        zero = np.zeros(3)
        pn, vn, an = (enu_to_ned(x) if x is not None else zero for x in (p, v, a))
        fields = {**self._target(), "time_boot_ms": int(self.clock.now() * 1000.0) & 0xFFFFFFFF,
                  "coordinate_frame": codec.MAV_FRAME_LOCAL_NED, "type_mask": mask,
                  "x": _f32(pn[0]), "y": _f32(pn[1]), "z": _f32(pn[2]), "vx": _f32(vn[0]), "vy": _f32(vn[1]),
                  "vz": _f32(vn[2]), "afx": _f32(an[0]), "afy": _f32(an[1]), "afz": _f32(an[2]),
                  "yaw": _f32(yaw_enu_to_ned(yaw) if yaw is not None else 0.0),
                  "yaw_rate": _f32(-yaw_rate if yaw_rate is not None else 0.0)}  # yaw_ned = pi/2 - yaw_enu
        self._handle("SET_POSITION_TARGET_LOCAL_NED", fields)

    # ------------------------------------------------------------------ the port
    def wait_ready(self, timeout_s: float) -> None:
        """Until the autopilot's estimator and GPS are ready to arm (`sitl_mock.autopilot_parts.ready`)."""
        deadline = self.clock.now() + timeout_s
        while not self.ap.ready(self.clock.now()):
            if self.clock.now() >= deadline:
                raise NotReady(f"not ready after {timeout_s:g} s: no pre-arm check pass")
            self.clock.sleep(READY_POLL_S)

    def poll(self) -> None:
        """Nothing to read: the clock's ticker keeps the vehicle current."""

    @property
    def takeover_s(self) -> float:
        """How long `start_offboard` takes (simulated s): PX4's pre-stream; ArduPilot's GUIDED at once."""
        return self.prestream_s if self.flavour is Flavour.PX4 else 0.0

    @property
    def armed(self) -> bool:
        return self.ap.armed

    @property
    def mode(self) -> str:
        return self.ap.mode.name

    def arm(self) -> None:
        """Arm. ArduPilot: switch to GUIDED first (it must be in GUIDED before arming)."""
        if self.flavour is Flavour.ARDUPILOT and self.mode != self._modes.offboard:
            self.set_mode(self._modes.offboard)
        self.command(codec.MAV_CMD_COMPONENT_ARM_DISARM, 1.0)

    def disarm(self, force: bool = False) -> None:
        self.in_control = False
        self.command(codec.MAV_CMD_COMPONENT_ARM_DISARM, 0.0, FORCE_DISARM_MAGIC if force else 0.0)

    def takeoff(self, alt_m: float) -> None:
        """Take off to ``alt_m`` above home. PX4: NAV_TAKEOFF with param7 AMSL; ArduPilot: in GUIDED, relative."""
        alt_m = check_takeoff_alt_m(alt_m)
        if not self.armed:
            raise NotReady("takeoff needs an armed vehicle")
        nan = math.nan
        if self.flavour is Flavour.PX4:
            self.command(codec.MAV_CMD_NAV_TAKEOFF, -1.0, 0.0, 0.0, nan, nan, nan, self.ap.home_alt_m + alt_m)
        else:
            if self.mode != self._modes.offboard:
                self.set_mode(self._modes.offboard)
            self.command(codec.MAV_CMD_NAV_TAKEOFF, 0.0, 0.0, 0.0, nan, 0.0, 0.0, alt_m)

    def _leave_control(self, role: str) -> None:
        self.in_control = False
        self.set_mode(getattr(self._modes, role))

    def land(self) -> None:
        self._leave_control("land")

    def hold(self) -> None:
        self._leave_control("hold")

    def return_to_launch(self) -> None:
        self._leave_control("rtl")

    def start_offboard(self, hold_position_enu_m=None) -> None:
        """Take control: PX4 streams the hold point (``prestream_s``), then OFFBOARD; ArduPilot GUIDED."""
        hold = check_vector3("hold_position_enu_m", hold_position_enu_m)
        self.operator_took_over, self.takeover_cause = False, ""
        if self.flavour is Flavour.PX4:
            p = hold if hold is not None else ned_to_enu(self.vehicle.reported().p_ned_m)
            end = self.clock.now() + self.prestream_s
            self._send_target(p, None, None, None, None)
            while self.clock.now() < end - 1e-9:
                self.clock.sleep(min(KEEPALIVE_PERIOD_S, end - self.clock.now()))
                self._send_target(p, None, None, None, None)
        self.set_mode(self._modes.offboard)
        self.in_control = True

    def stop_offboard(self) -> None:
        self.in_control = False

    def send_gimbal_pitchyaw(self, pitch_rad: float, yaw_enu_rad: float, gimbal_device_id: int = 0) -> None:
        """The gimbal command the pymavlink adapter sends (`link.gimbal`), to the world's gimbal manager (issue 12)."""
        yaw = yaw_enu_to_ned(float(yaw_enu_rad)) if math.isfinite(yaw_enu_rad) else math.nan
        args = pitchyaw_args(self.ap.sysid, self.ap.compid, PitchYaw(float(pitch_rad), yaw, gimbal_device_id))
        names = ("target_system", "target_component", "flags", "gimbal_device_id", "pitch", "yaw", "pitch_rate",
                 "yaw_rate")
        self._handle("GIMBAL_MANAGER_SET_PITCHYAW", dict(zip(names, args)))

    def send_setpoint(self, setpoint: SetpointEnu) -> None:
        """SET_POSITION_TARGET_LOCAL_NED to the autopilot (which ignores it outside offboard/GUIDED, as
        PX4 and ArduPilot do); OperatorTookOver once the mode was changed under us."""
        sp = setpoint.checked()
        if self.operator_took_over:
            raise OperatorTookOver(f"mode is {self.mode}: the operator took over, not sending setpoints")
        self.setpoints += 1
        self._send_target(sp.position_m, sp.velocity_m_s, sp.accel_m_s2, sp.yaw_rad, sp.yaw_rate_rad_s)
        self._t_setpoint_s = self.clock.now()

    def read_params(self, names, timeout_s: float = 3.0) -> ParamReadResult:
        """PARAM_REQUEST_READ by name to the autopilot's parameter server (`link.params` decodes the
        float32 answers: PX4 packs integers bytewise, ArduPilot C-casts them)."""
        reader = ParamReader(names, bytewise=self.flavour is Flavour.PX4, timeout_s=max(float(timeout_s), 1e-3))
        now = self.clock.now()
        for name in reader.due(now):
            fields = {**self._target(), "param_id": name, "param_index": -1}
            for m in self._handle("PARAM_REQUEST_READ", fields):
                if m.name == "PARAM_VALUE":
                    f = m.fields
                    reader.handle(ParamValue(now, str(f["param_id"]), _f32(f["param_value"]), int(f["param_type"]),
                                             int(f["param_index"]), int(f["param_count"])))
        return reader.finish()

    def telemetry(self) -> Telemetry:
        now = self.clock.now()
        st = self.ap.state()
        tr = self.vehicle.reported()  # what the autopilot reports: its estimate (the world's, sitl_mock.worlds)
        rates = tr.rates_body_rad_s
        return Telemetry(
            t_s=now, connected=True, flavour=self.flavour, armed=st.armed, mode=st.mode.name,
            landed_state=LandedState(st.landed_state), in_control=self.in_control,
            operator_took_over=self.operator_took_over, takeover_cause=self.takeover_cause, t_position_s=now,
            position_enu_m=ned_to_enu(tr.p_ned_m), velocity_enu_m_s=ned_to_enu(tr.v_ned_m_s), t_attitude_s=now,
            roll_rad=tr.roll_rad, pitch_rad=tr.pitch_rad, yaw_enu_rad=yaw_ned_to_enu(tr.yaw_rad),
            tilt=paper_tilt_from_attitude(tr.roll_rad, tr.pitch_rad, tr.yaw_rad, rates[0], rates[1], rates[2]),
            battery_voltage_v=st.battery_voltage_v, battery_remaining_pct=float(round(100.0 * st.battery_remaining)),
            home_enu_m=np.zeros(3),  # HOME_POSITION: the local frame's origin (sitl_mock.telemetry)
            link_latency_s=0.0, t_heartbeat_s=now, t_position_sender_s=now, autopilot_failsafe=st.failsafe,
        )

    def close(self) -> None:
        return None


class SensorTargetSource:
    """`link.ports.TargetSource` over a sitl_mock `CarSensor`: each sample when it arrives on ``clock``.

    ``t_sender_s`` is the sample's own stamp (the car's clock is the simulation's), ``t_s`` and
    ``t_arrival_s`` the arrival, as a MAVLink car source reports them before clock mapping.
    """

    def __init__(self, sensor: CarSensor, clock: Clock, name: str = "sim") -> None:
        self.sensor = sensor
        self.clock = clock
        self.name = name
        self._latest: TargetObservation | None = None

    def drain(self) -> list[TargetObservation]:
        now = self.clock.now()
        out = []
        for s in self.sensor.poll(now):
            p = np.asarray(s.p_enu_m, dtype=float)
            v = np.asarray(s.v_enu_m_s, dtype=float)
            out.append(TargetObservation(t_s=now, t_arrival_s=now, t_sender_s=float(s.t_stamp_s),
                                         position_enu_m=np.array([p[0], p[1], 0.0]),
                                         velocity_enu_m_s=np.array([v[0], v[1], 0.0]),
                                         heading_rad=float(s.heading_rad), source=self.name))
        if out:
            self._latest = out[-1]
        return out

    def latest(self) -> TargetObservation | None:
        return self._latest

    def close(self) -> None:
        return None
