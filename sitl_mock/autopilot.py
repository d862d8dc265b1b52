"""The mock's autopilot: arming checks, commands with COMMAND_ACK, modes, failsafes, params.

It sits between decoded MAVLink messages and the vehicle simulation (DESIGN.md §6, issue 3):
``handle(msg, t)`` answers one message, ``update(t)`` runs the mode logic and returns what to
send (STATUSTEXT on events). It never packs bytes and never reads a clock. Collaborators are
passed in: the vehicle (``arm/disarm/set_setpoint/truth``), the telemetry scheduler
(``set_interval/request``) and the local tangent plane for global setpoints.

Results of refused commands follow the real stacks where known: PX4 answers a refused arm or
mode switch with TEMPORARILY_REJECTED and a disarmed takeoff with DENIED; ArduPilot answers
refusals with FAILED. Unknown commands get UNSUPPORTED.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass
from typing import Any, Callable, Protocol

import numpy as np

from sitl_mock import codec
from sitl_mock.codec import Incoming, Outgoing
from sitl_mock.gimbal import GimbalDevice
from sitl_mock.modes import Behaviour, Flavour, ModeError, ModeSpec
from sitl_mock.param_server import ParamServer, controller_limits
from sitl_mock.params import ARDUCOPTER_GUIDED
from sitl_mock.vehicle import GUIDED_STOP

_log = logging.getLogger("sitl_mock")

# MAV_CMD_COMPONENT_ARM_DISARM param2 magic that skips the checks (PX4 and ArduPilot).
FORCE_ARM_MAGIC = 21196.0
# PX4 refuses offboard unless a setpoint arrived this recently (issue 3).
OFFBOARD_ENTRY_WINDOW_S = 0.5
# Ground contact must last this long before the vehicle counts as landed (land detector).
TOUCHDOWN_CONFIRM_S = 0.3
TAKEOFF_DONE_TOLERANCE_M = 0.15
BATTERY_CAPACITY_MAH = 5000.0
# Marks "the vehicle's setpoint must be re-sent" (None is a real setpoint: hold/brake).
_STALE = object()

PX4_PARAMS = {
    "COM_OF_LOSS_T": 1.0,  # s, offboard setpoint loss before failsafe
    "COM_DISARM_LAND": 2.0,  # s, auto-disarm after landing
    "COM_DISARM_PRFLT": 10.0,  # s, auto-disarm when armed on the ground without taking off
    "MIS_TAKEOFF_ALT": 2.5,  # m, takeoff altitude when NAV_TAKEOFF gives none
    "MPC_TKO_SPEED": 1.5,  # m/s
    "MPC_LAND_SPEED": 0.7,  # m/s
    "MPC_XY_VEL_MAX": 12.0,  # m/s
    "MPC_ACC_HOR": 3.0,  # m/s^2 (stock; shapes Auto/Manual, not offboard)
    "MPC_JERK_MAX": 8.0,  # m/s^3
    "MPC_JERK_AUTO": 4.0,  # m/s^3 (Auto modes' trajectory generator)
    "MPC_TILTMAX_AIR": 45.0,  # deg
    "MPC_Z_VEL_MAX_UP": 3.0,  # m/s
    "MPC_Z_VEL_MAX_DN": 1.5,  # m/s
    "RTL_RETURN_ALT": 30.0,  # m above home
    "MOCK_HOLD_LAND_T": 30.0,  # s in failsafe hold before landing (the mock's "then land")
    "SIM_GPS_DISABLE": 0.0,  # 1: no GPS fix, not ready to arm (like the SITL parameter)
    "SIM_BAT_DRAIN": 1.0,  # battery drain multiplier
}
ARDUPILOT_PARAMS = {
    "GUID_TIMEOUT": 3.0,  # s, GUIDED velocity/accel target timeout
    "DISARM_DELAY": 10.0,  # s, auto-disarm when landed and idle
    "PILOT_TKOFF_ALT": 0.0,  # cm (unused by GUIDED takeoff, listed for GCS)
    # GUIDED's limits as the stock-tuned controller flies them (sitl_mock.params.GuidedParams).
    "WPNAV_SPEED": 100.0 * ARDUCOPTER_GUIDED.wpnav_speed_m_s,  # cm/s
    "WPNAV_ACCEL": 100.0 * ARDUCOPTER_GUIDED.wpnav_accel_m_s2,  # cm/s^2
    "PSC_JERK_XY": ARDUCOPTER_GUIDED.jerk_xy_m_s3,  # m/s^3
    "ANGLE_MAX": round(100.0 * math.degrees(ARDUCOPTER_GUIDED.angle_max_rad), 3),  # cdeg
    "WPNAV_SPEED_UP": 250.0,  # cm/s
    "WPNAV_SPEED_DN": 150.0,  # cm/s
    "LAND_SPEED": 50.0,  # cm/s
    "RTL_ALT": 1500.0,  # cm above home
    "SIM_GPS_DISABLE": 0.0,
    "SIM_BAT_DRAIN": 1.0,
}


class AutopilotError(ValueError):
    """Bad construction arguments for the autopilot (never raised for bad messages)."""


class VehicleLike(Protocol):
    """What the autopilot needs from the simulation (``sitl_mock.vehicle.VehicleSim``)."""

    def arm(self) -> None: ...
    def disarm(self) -> None: ...
    def set_setpoint(self, sp: Any) -> None: ...
    def truth(self) -> Any: ...


class TelemetryLike(Protocol):
    def set_interval(self, msg_id: int, interval_us: float) -> bool: ...
    def request(self, msg_id: int) -> bool: ...


@dataclass(frozen=True)
class AutopilotState:
    """Snapshot the telemetry builders read (HEARTBEAT, SYS_STATUS, EXTENDED_SYS_STATE)."""

    t_s: float
    armed: bool
    mode: ModeSpec
    landed_state: int
    ready: bool
    gps_ok: bool
    battery_remaining: float
    battery_voltage_v: float
    battery_current_a: float
    battery_consumed_mah: float
    failsafe: bool


class Autopilot:
    """A PX4 or ArduPilot copter's command, mode and failsafe logic.

    Parameters
    ----------
    flavour : Flavour
        ``modes.PX4`` or ``modes.ARDUPILOT``.
    vehicle : VehicleLike
        The simulated vehicle (commanded through ``set_setpoint``).
    make_setpoint : callable
        ``make_setpoint(position_ned_m, velocity_ned_m_s, accel_ned_m_s2, yaw_rad, yaw_rate_rad_s)``
        building the vehicle's setpoint type (``sitl_mock.vehicle.LocalSetpoint``).
    telemetry : TelemetryLike
        Stream scheduler for SET_MESSAGE_INTERVAL and REQUEST_MESSAGE.
    geodetic_to_ned : callable
        ``(lat_deg, lon_deg, alt_m) -> (3,) NED position`` around home, for global setpoints.
    home_alt_m : float
        Home altitude AMSL (PX4 takeoff altitude is AMSL).
    sysid, compid : int
        The autopilot's own identity (commands for other targets are ignored).
    ready_after_s : float
        Simulated time after boot at which the estimator/GPS become ready to arm.
    landed : bool
        Start on the ground (True) or airborne.
    """

    def __init__(
        self,
        flavour: Flavour,
        vehicle: VehicleLike,
        make_setpoint: Callable[..., Any],
        telemetry: TelemetryLike,
        geodetic_to_ned: Callable[[float, float, float], np.ndarray],
        *,
        home_alt_m: float = 0.0,
        sysid: int = 1,
        compid: int = 1,
        ready_after_s: float = 1.0,
        landed: bool = True,
        t0_s: float = 0.0,
    ) -> None:
        if not (1 <= sysid <= 255 and 0 <= compid <= 255):
            raise AutopilotError(f"bad MAVLink identity {sysid}/{compid}")
        if ready_after_s < 0.0 or not math.isfinite(ready_after_s):
            raise AutopilotError(f"ready_after_s must be >= 0, got {ready_after_s}")
        self.flavour = flavour
        self.vehicle = vehicle
        self._make_sp = make_setpoint
        self._telemetry = telemetry
        self._geodetic_to_ned = geodetic_to_ned
        self.home_alt_m = float(home_alt_m)
        self.sysid = int(sysid)
        self.compid = int(compid)
        self.ready_after_s = float(ready_after_s)
        self._is_px4 = flavour.name == "px4"
        # Served over MAVLink (sitl_mock.param_server); the controller flies the limits among them.
        self.param_server = ParamServer.stock(flavour.name, PX4_PARAMS if self._is_px4 else ARDUPILOT_PARAMS,
                                              getattr(vehicle, "params", None), on_change=self._param_changed,
                                              tuning=getattr(vehicle, "tuning", "stock"))
        self.params: dict[str, float] = self.param_server.values
        if getattr(vehicle, "set_limits", None) is not None:
            vehicle.set_limits(**controller_limits(flavour.name, self.params))
        self.mode: ModeSpec = flavour.spec(flavour.hold_mode if not landed else flavour.initial_mode)
        self.armed = False
        self.landed = bool(landed)
        self.failsafe = False
        self._t = float(t0_s)
        self.boot_s = float(t0_s)  # when it (re)booted: readiness and TIMESYNC count from here
        self._ground_since: float | None = float(t0_s) if landed else None
        self._landed_since: float | None = float(t0_s) if landed else None
        self._sp: Any = None  # last external setpoint (vehicle type)
        self._sp_t: float = -math.inf
        self._sp_has_vel_or_acc = False
        self._guided_stopped = False
        self._takeoff_target_z: float | None = None
        self._takeoff_start: tuple[float, np.ndarray] | None = None
        self._hold_xy: np.ndarray | None = None
        self._rtl_phase = "climb"
        self._failsafe_hold_t: float | None = None
        self._events: list[Outgoing] = []
        self.battery_remaining = 1.0
        self.battery_consumed_mah = 0.0
        self._battery_t = float(t0_s)
        self._battery_current_a = 0.0
        self._applied: Any = _STALE
        self._hold_sp: Any = None
        self._descent_xy: np.ndarray | None = None
        self._home_xy = np.zeros(2)
        self._rtl_z = 0.0
        self.gimbal = GimbalDevice(sysid=self.sysid, compid=self.compid)  # the gimbal manager's device (issue 12)
        if not landed:
            self.armed = True
            vehicle.arm()

    # ------------------------------------------------------------------ state for telemetry
    @property
    def gps_ok(self) -> bool:
        return self.params.get("SIM_GPS_DISABLE", 0.0) < 0.5

    def ready(self, t_s: float | None = None) -> bool:
        """Estimator and GPS good enough to arm and fly position modes."""
        t = self._t if t_s is None else t_s
        return self.gps_ok and t - self.boot_s >= self.ready_after_s

    def landed_state(self) -> int:
        if self.landed:
            return codec.MAV_LANDED_STATE_ON_GROUND
        if self.mode.behaviour is Behaviour.TAKEOFF or self._takeoff_target_z is not None:
            return codec.MAV_LANDED_STATE_TAKEOFF
        if self.mode.behaviour is Behaviour.LAND or (self.mode.behaviour is Behaviour.RTL and self._rtl_phase == "land"):
            return codec.MAV_LANDED_STATE_LANDING
        return codec.MAV_LANDED_STATE_IN_AIR

    def state(self) -> AutopilotState:
        v_full, v_empty = 16.8, 14.0
        voltage = v_empty + (v_full - v_empty) * self.battery_remaining - 0.01 * self._battery_current_a
        return AutopilotState(
            t_s=self._t, armed=self.armed, mode=self.mode, landed_state=self.landed_state(),
            ready=self.ready(), gps_ok=self.gps_ok, battery_remaining=self.battery_remaining,
            battery_voltage_v=voltage, battery_current_a=self._battery_current_a,
            battery_consumed_mah=self.battery_consumed_mah, failsafe=self.failsafe,
        )

    def drain_events(self) -> list[Outgoing]:
        out, self._events = self._events, []
        return out

    # ------------------------------------------------------------------ incoming messages
    def handle(self, msg: Incoming, t_s: float) -> list[Outgoing]:
        """Answer one decoded message; returns the replies. Never raises for bad content."""
        self._t = max(self._t, float(t_s))
        gimbal = self.gimbal.handles(msg.name)  # Gimbal Protocol v2 (sitl_mock.gimbal)
        handler = _HANDLERS.get(msg.name)
        if handler is None and not gimbal:
            return []
        try:
            return self.gimbal.handle(msg, self._t) if gimbal else handler(self, msg)
        except (KeyError, TypeError, ValueError, OverflowError) as exc:
            # A message with absurd field values is dropped, like a real stack's range checks.
            _log.debug("dropped %s with bad content: %s", msg.name, exc)
            return []

    def handles(self, name: str) -> bool:
        return name in _HANDLERS or self.gimbal.handles(name)

    def _for_me(self, target_system: int, target_component: int | None = None) -> bool:
        if target_system not in (0, self.sysid):
            return False
        return target_component is None or target_component in (0, self.compid)

    def _on_command(self, msg: Incoming, is_int: bool) -> list[Outgoing]:
        f = msg.fields
        if not self._for_me(f["target_system"], f["target_component"]):
            return []
        cmd = int(f["command"])
        params = [float(f[f"param{i}"]) for i in range(1, 5)]
        if is_int:
            params += [float(f["x"]), float(f["y"]), float(f["z"])]
        else:
            params += [float(f["param5"]), float(f["param6"]), float(f["param7"])]
        return [_ack(msg, cmd, self._command(cmd, params))]

    def _command(self, cmd: int, p: list[float]) -> int:
        if cmd == codec.MAV_CMD_COMPONENT_ARM_DISARM:
            return self._cmd_arm(p[0] > 0.5, abs(p[1] - FORCE_ARM_MAGIC) < 0.5)
        if cmd == codec.MAV_CMD_NAV_TAKEOFF:
            return self._cmd_takeoff(p[6])
        if cmd == codec.MAV_CMD_NAV_LAND:
            return self._set_mode(self.flavour.spec(self.flavour.land_mode))
        if cmd == codec.MAV_CMD_NAV_RETURN_TO_LAUNCH:
            return self._set_mode(self.flavour.spec(self.flavour.rtl_mode))
        if cmd == codec.MAV_CMD_DO_SET_MODE:
            try:
                spec = self.flavour.from_do_set_mode(p[0], p[1], p[2])
            except ModeError as exc:
                self._statustext(codec.MAV_SEVERITY_WARNING, f"mode change denied: {exc}"[:50])
                return self._denied()
            return self._set_mode(spec)
        if cmd == codec.MAV_CMD_SET_MESSAGE_INTERVAL:
            if not (math.isfinite(p[0]) and math.isfinite(p[1])):
                return codec.MAV_RESULT_DENIED
            ok = self._telemetry.set_interval(int(p[0]), p[1])
            return codec.MAV_RESULT_ACCEPTED if ok else codec.MAV_RESULT_UNSUPPORTED
        if cmd == codec.MAV_CMD_REQUEST_MESSAGE:
            if not math.isfinite(p[0]):
                return codec.MAV_RESULT_DENIED
            ok = self._telemetry.request(int(p[0]))
            return codec.MAV_RESULT_ACCEPTED if ok else codec.MAV_RESULT_UNSUPPORTED
        if cmd == codec.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES:
            self._telemetry.request(codec.message_id("AUTOPILOT_VERSION"))
            return codec.MAV_RESULT_ACCEPTED
        return codec.MAV_RESULT_UNSUPPORTED

    def _refused(self) -> int:
        """A request that may succeed later (arm, mode switch, takeoff while not ready)."""
        return codec.MAV_RESULT_TEMPORARILY_REJECTED if self._is_px4 else codec.MAV_RESULT_FAILED

    def _denied(self) -> int:
        """A request that cannot succeed as sent (unknown mode, takeoff while disarmed)."""
        return codec.MAV_RESULT_DENIED if self._is_px4 else codec.MAV_RESULT_FAILED

    def _cmd_arm(self, arm: bool, force: bool) -> int:
        if arm:
            if self.armed:
                return codec.MAV_RESULT_ACCEPTED
            if not force:
                reason = None
                if not self.gps_ok:
                    reason = "no GPS fix"
                elif not self.ready():
                    reason = "estimator not ready"
                elif not self.mode.armable:
                    reason = f"mode {self.mode.name} not armable"
                elif self.battery_remaining < 0.15:
                    reason = "battery low"
                elif not self.landed:
                    reason = "not landed"
                if reason is not None:
                    self._statustext(codec.MAV_SEVERITY_CRITICAL, f"Arming denied: {reason}")
                    return self._refused()
            self._do_arm()
            return codec.MAV_RESULT_ACCEPTED
        if not self.armed:
            return codec.MAV_RESULT_ACCEPTED
        if not self.landed and not force:
            self._statustext(codec.MAV_SEVERITY_CRITICAL, "Disarming denied: not landed")
            return self._refused()
        self._do_disarm("commanded")
        return codec.MAV_RESULT_ACCEPTED

    def _cmd_takeoff(self, param7: float) -> int:
        if not self.armed:
            self._statustext(codec.MAV_SEVERITY_CRITICAL, "Takeoff denied: disarmed")
            return self._denied()
        if not self.ready():
            return self._refused()
        if self._is_px4:
            # param7 is AMSL; NaN or below the minimum means "use MIS_TAKEOFF_ALT" (PX4 does this).
            rel = param7 - self.home_alt_m if math.isfinite(param7) else math.nan
            alt = rel if math.isfinite(rel) and rel >= 1.0 else self.params["MIS_TAKEOFF_ALT"]
            self._start_takeoff(alt)
            self._enter_mode(self.flavour.spec(self.flavour.takeoff_mode))
            return codec.MAV_RESULT_ACCEPTED
        # ArduCopter: only in GUIDED, on the ground, param7 = altitude above home in metres.
        if self.mode.name != "GUIDED" or not self.landed:
            return codec.MAV_RESULT_FAILED
        if not math.isfinite(param7) or param7 <= 0.0:
            return codec.MAV_RESULT_FAILED
        self._start_takeoff(param7)
        return codec.MAV_RESULT_ACCEPTED

    def _set_mode(self, spec: ModeSpec) -> int:
        if spec.name == self.mode.name:
            return codec.MAV_RESULT_ACCEPTED
        b = spec.behaviour
        if b is Behaviour.OFFBOARD and self._is_px4:
            if self._t - self._sp_t > OFFBOARD_ENTRY_WINDOW_S:
                self._statustext(codec.MAV_SEVERITY_WARNING, "Offboard denied: no setpoints")
                return codec.MAV_RESULT_TEMPORARILY_REJECTED
        if b in (Behaviour.OFFBOARD, Behaviour.HOLD, Behaviour.RTL, Behaviour.TAKEOFF, Behaviour.BRAKE) and not self.ready():
            if not (b is Behaviour.HOLD and self.landed):
                return self._refused()
        if b is Behaviour.TAKEOFF:
            if not self.armed:
                return codec.MAV_RESULT_DENIED
            self._start_takeoff(self.params["MIS_TAKEOFF_ALT"])
        self._enter_mode(spec)
        return codec.MAV_RESULT_ACCEPTED

    def _on_set_mode(self, msg: Incoming) -> list[Outgoing]:
        f = msg.fields
        if not self._for_me(f["target_system"]):
            return []
        if not (int(f["base_mode"]) & codec.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED):
            result = codec.MAV_RESULT_DENIED
        else:
            try:
                result = self._set_mode(self.flavour.from_custom_mode(int(f["custom_mode"])))
            except ModeError:
                result = self._denied()
        # PX4 turns SET_MODE into DO_SET_MODE and acks that; ArduPilot acks the message id (11).
        acked = codec.MAV_CMD_DO_SET_MODE if self._is_px4 else msg.msg_id
        return [_ack(msg, acked, result)]

    # ------------------------------------------------------------------ setpoints
    def _on_local_setpoint(self, msg: Incoming) -> list[Outgoing]:
        f = msg.fields
        if not self._for_me(f["target_system"], f["target_component"]):
            return []
        frame = int(f["coordinate_frame"])
        if frame not in (codec.MAV_FRAME_LOCAL_NED, codec.MAV_FRAME_LOCAL_OFFSET_NED):
            self._statustext(codec.MAV_SEVERITY_WARNING, f"setpoint frame {frame} unsupported")
            return []
        pos, vel, acc, yaw, yaw_rate = _masked_fields(f, int(f["type_mask"]))
        if frame == codec.MAV_FRAME_LOCAL_OFFSET_NED:
            pos = pos + np.asarray(self._believed().p_ned_m, dtype=float)
        self._accept_setpoint(pos, vel, acc, yaw, yaw_rate)
        return []

    def _on_global_setpoint(self, msg: Incoming) -> list[Outgoing]:
        f = msg.fields
        if not self._for_me(f["target_system"], f["target_component"]):
            return []
        frame = int(f["coordinate_frame"])
        mask = int(f["type_mask"])
        pos, vel, acc, yaw, yaw_rate = _masked_fields(
            {**f, "x": math.nan, "y": math.nan, "z": math.nan}, mask)
        pos_ignored = mask & (codec.POSITION_TARGET_TYPEMASK_X_IGNORE | codec.POSITION_TARGET_TYPEMASK_Y_IGNORE
                              | codec.POSITION_TARGET_TYPEMASK_Z_IGNORE)
        if not pos_ignored:
            alt = float(f["alt"])
            if frame == codec.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT:
                alt += self.home_alt_m
            elif frame != codec.MAV_FRAME_GLOBAL_INT:
                self._statustext(codec.MAV_SEVERITY_WARNING, f"setpoint frame {frame} unsupported")
                return []
            pos = np.asarray(self._geodetic_to_ned(f["lat_int"] * 1e-7, f["lon_int"] * 1e-7, alt), dtype=float)
        self._accept_setpoint(pos, vel, acc, yaw, yaw_rate)
        return []

    def _accept_setpoint(self, pos, vel, acc, yaw, yaw_rate) -> None:
        if not self._is_px4 and self.mode.behaviour is not Behaviour.OFFBOARD:
            return  # ArduCopter ignores position targets outside GUIDED
        if not self._is_px4 and self._takeoff_target_z is not None:
            return  # ...and while its GUIDED takeoff is still climbing
        self._sp = self._make_sp(pos, vel, acc, yaw, yaw_rate)
        self._sp_t = self._t
        self._sp_has_vel_or_acc = bool(np.isfinite(vel).any() or np.isfinite(acc).any())
        self._guided_stopped = False

    # ------------------------------------------------------------------ params (sitl_mock.param_server), timesync
    def _on_param(self, msg: Incoming) -> list[Outgoing]:
        if not self._for_me(msg["target_system"]):
            return []
        return self.param_server.on_message(msg)

    def _param_changed(self, name: str, value: float) -> None:
        """A limit parameter changed: the vehicle's controller flies with it from now on."""
        limits = controller_limits(self.flavour.name, {name: value})
        set_limits = getattr(self.vehicle, "set_limits", None)
        if limits and set_limits is not None:
            set_limits(**limits)

    def _on_timesync(self, msg: Incoming) -> list[Outgoing]:
        if int(msg["tc1"]) != 0:
            return []  # an answer to someone else's request
        return [Outgoing("TIMESYNC", {"tc1": int((self._t - self.boot_s) * 1e9), "ts1": int(msg["ts1"])})]

    # ------------------------------------------------------------------ fault hooks (sitl_mock.faults)
    def reboot(self, t_s: float, telemetry: TelemetryLike | None = None) -> None:
        """Power-cycle at ``t_s``: disarmed (a vehicle in the air falls), the initial mode, no
        setpoint, readiness and TIMESYNC counted from ``t_s``; parameters persist (flash).
        ``telemetry`` replaces the stream scheduler (a rebooted autopilot forgets the intervals)."""
        self._t = max(self._t, float(t_s))
        if self.armed:
            self._do_disarm("reboot")
        self.boot_s = self._t
        self._battery_t = self._t
        if telemetry is not None:
            self._telemetry = telemetry
        self.mode = self.flavour.spec(self.flavour.initial_mode)
        self.failsafe = False
        self._failsafe_hold_t = None
        self._sp, self._sp_t = None, -math.inf
        self._takeoff_target_z = None
        self._applied = _STALE
        self._hold_sp = None
        self._hold_xy = None
        self._events = []

    def operator_mode(self, name: str) -> None:
        """The operator's RC mode switch: always wins, no pre-checks (a ``ModeError`` for an unknown name)."""
        spec = self.flavour.spec(name)
        self._statustext(codec.MAV_SEVERITY_INFO, f"RC mode switch: {spec.name}")
        self._enter_mode(spec)

    def crash(self, text: str) -> None:
        """The vehicle hit something (`sitl_mock.docking`): say so, and the motors stop."""
        self._statustext(codec.MAV_SEVERITY_CRITICAL, f"Crash: {text}")
        if self.armed:
            self._do_disarm("crash")

    def set_battery(self, remaining: float) -> None:
        """The battery suddenly at ``remaining`` (0..1) of its charge (a failing cell, a cold pack)."""
        remaining = min(max(float(remaining), 0.0), 1.0)
        self.battery_consumed_mah = (1.0 - remaining) * BATTERY_CAPACITY_MAH
        self.battery_remaining = remaining

    # ------------------------------------------------------------------ mode logic
    def _statustext(self, severity: int, text: str) -> None:
        _log.info("autopilot: %s", text)
        self._events.append(Outgoing("STATUSTEXT", {"severity": severity, "text": text[:50]}))

    def _enter_mode(self, spec: ModeSpec) -> None:
        if spec.name != self.mode.name:
            self._statustext(codec.MAV_SEVERITY_INFO, f"mode {spec.name}")
        self.mode = spec
        self._applied = _STALE
        self._hold_sp = None
        self._hold_xy = None
        self._rtl_phase = "climb"
        self._guided_stopped = False
        # Any mode change ends a failsafe; the failsafe path sets it again after switching.
        self._failsafe_hold_t = None
        self.failsafe = False
        if spec.behaviour is not Behaviour.TAKEOFF and (self._is_px4 or spec.behaviour is not Behaviour.OFFBOARD):
            self._takeoff_target_z = None
        if not self._is_px4 and spec.behaviour is Behaviour.OFFBOARD:
            self._sp = None  # a fresh GUIDED entry holds until a target arrives

    def _do_arm(self) -> None:
        self.armed = True
        self.vehicle.arm()
        self._landed_since = self._t
        self._statustext(codec.MAV_SEVERITY_INFO, "Armed")

    def _do_disarm(self, why: str) -> None:
        self.armed = False
        self.vehicle.disarm()
        self.vehicle.set_setpoint(None)
        self._applied = None
        self._takeoff_target_z = None
        self._statustext(codec.MAV_SEVERITY_INFO, f"Disarmed ({why})")
        if self._is_px4 and self.mode.behaviour in (Behaviour.LAND, Behaviour.RTL, Behaviour.TAKEOFF):
            self._enter_mode(self.flavour.spec(self.flavour.hold_mode))

    def _believed(self) -> Any:
        """The vehicle's state as the autopilot knows it: its estimate (``reported``) if the
        vehicle has one, else the truth (sitl_mock.estimate)."""
        reported = getattr(self.vehicle, "reported", None)
        return reported() if reported is not None else self.vehicle.truth()

    def _start_takeoff(self, alt_m: float) -> None:
        truth = self._believed()
        self._takeoff_target_z = -float(alt_m)
        self._takeoff_start = (self._t, np.asarray(truth.p_ned_m, dtype=float).copy())
        self._statustext(codec.MAV_SEVERITY_INFO, f"Takeoff to {alt_m:.1f} m")

    def update(self, t_s: float) -> list[Outgoing]:
        """Advance the mode logic to ``t_s``: failsafes, takeoff/land/RTL, landed detection."""
        # The battery keeps its own time: handle() also moves self._t forward.
        dt = max(0.0, float(t_s) - self._battery_t)
        self._battery_t = max(self._battery_t, float(t_s))
        self._t = max(self._t, float(t_s))
        truth = self._believed()
        self._update_landed(truth)
        self._update_battery(truth, dt)
        if self.armed:
            self._update_failsafes()
            self._command_vehicle(truth)
        elif self._applied is not None:
            self.vehicle.set_setpoint(None)
            self._applied = None
        self._events.extend(self.gimbal.update(self._t, float(getattr(truth, "yaw_rad", 0.0)), self._t - self.boot_s))
        return self.drain_events()

    def _update_landed(self, truth) -> None:
        if bool(truth.on_ground):
            if self._ground_since is None:
                self._ground_since = self._t
            climbing = self._takeoff_target_z is not None and self._t - self._takeoff_start[0] < 2.0
            if not self.landed and not climbing and self._t - self._ground_since >= TOUCHDOWN_CONFIRM_S:
                self.landed = True
                self._landed_since = self._t
                self._statustext(codec.MAV_SEVERITY_INFO, "Landing detected")
        else:
            self._ground_since = None
            if self.landed:
                self.landed = False
                self._landed_since = None

    def _update_battery(self, truth, dt: float) -> None:
        thrust = float(getattr(truth, "thrust_ratio", 0.0) or 0.0)
        self._battery_current_a = 0.4 + (30.0 * thrust if self.armed else 0.0)
        drain = self.params.get("SIM_BAT_DRAIN", 1.0)
        used_mah = self._battery_current_a * dt / 3.6 * drain
        self.battery_consumed_mah += used_mah
        self.battery_remaining = max(0.0, 1.0 - self.battery_consumed_mah / BATTERY_CAPACITY_MAH)

    def _update_failsafes(self) -> None:
        b = self.mode.behaviour
        gap = self._t - self._sp_t
        if self._is_px4:
            if b is Behaviour.OFFBOARD and gap > self.params["COM_OF_LOSS_T"]:
                self._statustext(codec.MAV_SEVERITY_CRITICAL, "Failsafe: offboard signal lost, hold")
                self._enter_mode(self.flavour.spec(self.flavour.hold_mode))
                self.failsafe = True
                self._failsafe_hold_t = self._t
            elif (b is Behaviour.HOLD and self._failsafe_hold_t is not None and not self.landed
                  and self._t - self._failsafe_hold_t > self.params["MOCK_HOLD_LAND_T"]):
                self._statustext(codec.MAV_SEVERITY_CRITICAL, "Failsafe: hold timeout, landing")
                self._failsafe_hold_t = None
                self._enter_mode(self.flavour.spec(self.flavour.land_mode))
        elif (b is Behaviour.OFFBOARD and self._sp is not None and self._sp_has_vel_or_acc
              and not self._guided_stopped and gap > self.params["GUID_TIMEOUT"]):
            # ArduCopter stops (velocity and acceleration to zero) but stays in GUIDED.
            self._statustext(codec.MAV_SEVERITY_WARNING, "GUIDED target timeout: stopping")
            self._guided_stopped = True
        if self.landed and self.armed and self._takeoff_target_z is None and self._landed_since is not None:
            self._auto_disarm(self._t - self._landed_since)

    def _auto_disarm(self, landed_for_s: float) -> None:
        landing = self.mode.behaviour in (Behaviour.LAND, Behaviour.RTL)
        if self._is_px4:
            limit = self.params["COM_DISARM_LAND"] if landing else self.params["COM_DISARM_PRFLT"]
        else:
            # ArduCopter disarms at touchdown in LAND/RTL, otherwise after DISARM_DELAY.
            limit = 0.0 if landing else self.params["DISARM_DELAY"]
        if landed_for_s >= limit:
            self._do_disarm("landed" if landing else "landed, idle")

    def _apply(self, sp: Any) -> None:
        if sp is not self._applied:
            self.vehicle.set_setpoint(sp)
            self._applied = sp

    def _hold_point(self, truth) -> np.ndarray:
        if self._hold_xy is None:
            self._hold_xy = np.asarray(truth.p_ned_m, dtype=float)[:2].copy()
        return self._hold_xy

    def _command_vehicle(self, truth) -> None:
        b = self.mode.behaviour
        nan3 = np.full(3, math.nan)
        if self._takeoff_target_z is not None and b in (Behaviour.TAKEOFF, Behaviour.OFFBOARD):
            t0, p0 = self._takeoff_start
            speed = self.params["MPC_TKO_SPEED"] if self._is_px4 else self.params["WPNAV_SPEED_UP"] / 100.0
            z_sp = max(self._takeoff_target_z, p0[2] - speed * (self._t - t0))
            vz = -speed if z_sp > self._takeoff_target_z else 0.0
            self._applied = _STALE  # the ramp changes every tick
            self._apply(self._make_sp(np.array([p0[0], p0[1], z_sp]), np.array([0.0, 0.0, vz]), nan3,
                                      math.nan, math.nan))
            self._applied = _STALE
            if (abs(float(truth.p_ned_m[2]) - self._takeoff_target_z) < TAKEOFF_DONE_TOLERANCE_M
                    and abs(float(truth.v_ned_m_s[2])) < 0.3):
                target = np.array([p0[0], p0[1], self._takeoff_target_z])
                self._takeoff_target_z = None
                self._statustext(codec.MAV_SEVERITY_INFO, "Takeoff complete")
                if self._is_px4:
                    self._enter_mode(self.flavour.spec(self.flavour.hold_mode))
                    # AUTO.LOITER after takeoff holds the takeoff point, not where braking ends.
                    self._hold_sp = self._make_sp(target, nan3, nan3, math.nan, math.nan)
                    self._apply(self._hold_sp)
                else:
                    self._sp = self._make_sp(np.array([p0[0], p0[1], z_sp]), nan3, nan3, math.nan, math.nan)
                    self._sp_has_vel_or_acc = False
            return
        if b is Behaviour.OFFBOARD:
            if self._sp is None:
                self._apply(None)
            elif self._guided_stopped:
                self._apply(GUIDED_STOP)
            else:
                self._apply(self._sp)
        elif b is Behaviour.LAND:
            self._apply_descent(truth, self._hold_point(truth))
        elif b is Behaviour.RTL:
            self._command_rtl(truth)
        else:
            # HOLD, BRAKE, MANUAL: None brakes to a stop and holds there (no RC in the mock).
            self._apply(self._hold_sp)

    def _apply_descent(self, truth, xy: np.ndarray) -> None:
        speed = self.params["MPC_LAND_SPEED"] if self._is_px4 else self.params["LAND_SPEED"] / 100.0
        sp = self._make_sp(np.array([xy[0], xy[1], math.nan]), np.array([math.nan, math.nan, speed]),
                           np.full(3, math.nan), math.nan, math.nan)
        if self._applied is _STALE or self._descent_xy is not xy:
            self._descent_xy = xy
            self.vehicle.set_setpoint(sp)
            self._applied = sp

    def _command_rtl(self, truth) -> None:
        p = np.asarray(truth.p_ned_m, dtype=float)
        rtl_alt = self.params["RTL_RETURN_ALT"] if self._is_px4 else self.params["RTL_ALT"] / 100.0
        nan3 = np.full(3, math.nan)
        if self._rtl_phase == "climb":
            z_sp = min(p[2], -rtl_alt) if self._hold_xy is None else self._rtl_z
            if self._hold_xy is None:
                self._rtl_z = z_sp
            xy = self._hold_point(truth)
            self._apply(self._make_sp(np.array([xy[0], xy[1], z_sp]), nan3, nan3, math.nan, math.nan))
            if abs(p[2] - z_sp) < 0.3:
                self._rtl_phase = "return"
                self._applied = _STALE
        elif self._rtl_phase == "return":
            self._apply(self._make_sp(np.array([0.0, 0.0, self._rtl_z]), nan3, nan3, math.nan, math.nan))
            if math.hypot(p[0], p[1]) < 0.3:
                self._rtl_phase = "land"
                self._applied = _STALE
        else:
            self._apply_descent(truth, self._home_xy)


def _ack(msg: Incoming, command: int, result: int) -> Outgoing:
    """COMMAND_ACK of ``command`` with ``result``, addressed to the sender of ``msg``."""
    return Outgoing("COMMAND_ACK", {"command": command, "result": result, "progress": 0, "result_param2": 0,
                                    "target_system": msg.src_sysid, "target_component": msg.src_compid})


def _masked_fields(f, mask: int):
    """Position/velocity/acceleration/yaw from a SET_POSITION_TARGET_* message honouring type_mask.

    A set bit means "ignore"; a NaN value means the same (PX4). Ignored entries become NaN,
    which the vehicle's setpoint type reads as "not controlled". With FORCE_SET the
    acceleration fields are forces, which the mock does not support: they are ignored.
    """
    def pick(bits, names):
        return np.array([math.nan if mask & b else float(f[n]) for b, n in zip(bits, names)], dtype=float)

    pos = pick((codec.POSITION_TARGET_TYPEMASK_X_IGNORE, codec.POSITION_TARGET_TYPEMASK_Y_IGNORE,
                codec.POSITION_TARGET_TYPEMASK_Z_IGNORE), ("x", "y", "z"))
    vel = pick((codec.POSITION_TARGET_TYPEMASK_VX_IGNORE, codec.POSITION_TARGET_TYPEMASK_VY_IGNORE,
                codec.POSITION_TARGET_TYPEMASK_VZ_IGNORE), ("vx", "vy", "vz"))
    acc = pick((codec.POSITION_TARGET_TYPEMASK_AX_IGNORE, codec.POSITION_TARGET_TYPEMASK_AY_IGNORE,
                codec.POSITION_TARGET_TYPEMASK_AZ_IGNORE), ("afx", "afy", "afz"))
    if mask & codec.POSITION_TARGET_TYPEMASK_FORCE_SET:
        acc[:] = math.nan
    yaw = math.nan if mask & codec.POSITION_TARGET_TYPEMASK_YAW_IGNORE else float(f["yaw"])
    yaw_rate = math.nan if mask & codec.POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE else float(f["yaw_rate"])
    for arr in (pos, vel, acc):
        arr[~np.isfinite(arr)] = math.nan
    if abs(yaw) > 100.0:
        yaw = math.nan
    return pos, vel, acc, yaw, yaw_rate


_HANDLERS: dict[str, Callable[[Autopilot, Incoming], list[Outgoing]]] = {
    "COMMAND_LONG": lambda ap, m: ap._on_command(m, is_int=False),
    "COMMAND_INT": lambda ap, m: ap._on_command(m, is_int=True),
    "SET_MODE": Autopilot._on_set_mode,
    "SET_POSITION_TARGET_LOCAL_NED": Autopilot._on_local_setpoint,
    "SET_POSITION_TARGET_GLOBAL_INT": Autopilot._on_global_setpoint,
    "PARAM_REQUEST_LIST": Autopilot._on_param,
    "PARAM_REQUEST_READ": Autopilot._on_param,
    "PARAM_SET": Autopilot._on_param,
    "TIMESYNC": Autopilot._on_timesync,
}
