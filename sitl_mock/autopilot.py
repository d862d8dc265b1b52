"""The mock's autopilot: arming checks, commands with COMMAND_ACK, modes, failsafes, params.

One class, its jobs in their own modules (issue 10): `sitl_mock.arming`, `sitl_mock.commands`,
`sitl_mock.mode_logic` and `sitl_mock.failsafes` hold its methods (mixins; the state is the
autopilot's, set up here). This module keeps the state, the message dispatch, setpoints, params
and TIMESYNC, and the tick (``update``).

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
from sitl_mock.modes import Behaviour, Flavour, ModeSpec
from sitl_mock.param_server import ParamServer, controller_limits
from sitl_mock.params import ARDUCOPTER_GUIDED
from sitl_mock.failsafes import FailsafesMixin
from sitl_mock.mode_logic import _STALE

_log = logging.getLogger("sitl_mock")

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


class Autopilot(FailsafesMixin):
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

    # ------------------------------------------------------------------ mode logic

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
