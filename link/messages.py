"""Decoded MAVLink messages: frozen dataclasses, SI units in names, local ENU (DESIGN.md §2).

`Decoder.decode(msg, t_arrival_s)` turns a parsed message into one of the dataclasses below,
timestamped on arrival from the injected clock and with the sender's own time where the
message has one (``t_sender_s``, seconds on the sender's clock). Validation is strict: a
NaN, an infinity or an out-of-range field drops the whole message and counts it in
``Decoder.dropped`` (by message type); it never reaches the estimators.

This module reads message attributes only; it never imports pymavlink (`link.codec` does).
"""

from __future__ import annotations

import logging
import math
from collections import Counter
from dataclasses import dataclass

import numpy as np

from link.frames import ned_to_enu, rotation_ned_from_body, wrap_angle, yaw_ned_to_enu
from link.params import param_value_from_message

_log = logging.getLogger("link")

MAV_MODE_FLAG_SAFETY_ARMED = 128
UINT16_MAX = 65535

# Plausibility limits: anything beyond is a corrupt or uninitialised field.
MAX_LOCAL_M = 1.0e6
MAX_SPEED_M_S = 300.0
MAX_ACCEL_M_S2 = 200.0
MAX_RATE_RAD_S = 100.0
MIN_ALT_M, MAX_ALT_M = -1000.0, 100_000.0


class InvalidMessage(ValueError):
    """Raised inside the decoder for a field that fails validation (never leaves `Decoder`).

    ``reason``: ``non_finite``, ``out_of_range``, ``unsupported_frame`` or ``missing_field``
    (`Decoder.rejected` counts by message type and reason; ``bad_field`` for the rest).
    """

    def __init__(self, message: str, reason: str = "out_of_range") -> None:
        super().__init__(message)
        self.reason = reason


@dataclass(frozen=True)
class Heartbeat:
    t_arrival_s: float
    sysid: int
    compid: int
    mav_type: int
    autopilot: int
    base_mode: int
    custom_mode: int
    system_status: int

    @property
    def armed(self) -> bool:
        return bool(self.base_mode & MAV_MODE_FLAG_SAFETY_ARMED)


@dataclass(frozen=True)
class LocalPosition:
    """LOCAL_POSITION_NED, converted to ENU around the EKF origin."""

    t_arrival_s: float
    t_sender_s: float
    position_enu_m: np.ndarray
    velocity_enu_m_s: np.ndarray


@dataclass(frozen=True)
class Attitude:
    """ATTITUDE: NED Euler angles (as sent) and body rates; ``yaw_enu_rad`` for the planner."""

    t_arrival_s: float
    t_sender_s: float
    roll_rad: float
    pitch_rad: float
    yaw_ned_rad: float
    rollspeed_rad_s: float
    pitchspeed_rad_s: float
    yawspeed_rad_s: float

    @property
    def yaw_enu_rad(self) -> float:
        return yaw_ned_to_enu(self.yaw_ned_rad)


@dataclass(frozen=True)
class GlobalPosition:
    """GLOBAL_POSITION_INT: WGS-84 position, ENU velocity, heading ENU (NaN when unknown)."""

    t_arrival_s: float
    t_sender_s: float
    lat_deg: float
    lon_deg: float
    alt_msl_m: float
    relative_alt_m: float
    velocity_enu_m_s: np.ndarray
    heading_enu_rad: float


@dataclass(frozen=True)
class FollowTarget:
    """FOLLOW_TARGET: fields the sender did not estimate (est_capabilities) are NaN."""

    t_arrival_s: float
    t_sender_s: float
    lat_deg: float
    lon_deg: float
    alt_msl_m: float
    velocity_enu_m_s: np.ndarray
    accel_enu_m_s2: np.ndarray
    heading_enu_rad: float


@dataclass(frozen=True)
class Odometry:
    """ODOMETRY in the sender's local frame, converted to ENU (velocity in the local frame)."""

    t_arrival_s: float
    t_sender_s: float
    position_enu_m: np.ndarray
    velocity_enu_m_s: np.ndarray
    heading_enu_rad: float


@dataclass(frozen=True)
class ExtendedSysState:
    t_arrival_s: float
    landed_state: int


MAV_SYS_STATUS_PREARM_CHECK = 0x10000000


@dataclass(frozen=True)
class SysStatus:
    """SYS_STATUS: battery (NaN where the sender reports "unknown") and sensor health bits."""

    t_arrival_s: float
    battery_voltage_v: float
    battery_remaining_pct: float
    sensors_present: int = 0
    sensors_health: int = 0

    @property
    def prearm_ok(self) -> bool | None:
        """The autopilot's pre-arm verdict (PX4 and ArduPilot report it); None if not reported."""
        if not self.sensors_present & MAV_SYS_STATUS_PREARM_CHECK:
            return None
        return bool(self.sensors_health & MAV_SYS_STATUS_PREARM_CHECK)


@dataclass(frozen=True)
class CommandAck:
    t_arrival_s: float
    command: int
    result: int
    progress: int
    target_system: int
    target_component: int


@dataclass(frozen=True)
class HomePosition:
    """HOME_POSITION: geodetic home and its place in the local frame (ENU)."""

    t_arrival_s: float
    lat_deg: float
    lon_deg: float
    alt_msl_m: float
    position_enu_m: np.ndarray


@dataclass(frozen=True)
class GpsGlobalOrigin:
    """GPS_GLOBAL_ORIGIN: the EKF origin the local frame is anchored to."""

    t_arrival_s: float
    lat_deg: float
    lon_deg: float
    alt_msl_m: float


@dataclass(frozen=True)
class Timesync:
    t_arrival_s: float
    tc1_ns: int
    ts1_ns: int


@dataclass(frozen=True)
class StatusText:
    t_arrival_s: float
    severity: int
    text: str


# ------------------------------------------------------------------------ field checks
def _finite(name: str, *values: float) -> None:
    for v in values:
        if not math.isfinite(v):
            raise InvalidMessage(f"{name} is not finite", "non_finite")


def _bounded(name: str, limit: float, *values: float) -> None:
    _finite(name, *values)
    for v in values:
        if abs(v) > limit:
            raise InvalidMessage(f"{name} {v} beyond {limit}")


def _latlon_e7(lat_e7: int, lon_e7: int) -> tuple[float, float]:
    lat, lon = lat_e7 * 1e-7, lon_e7 * 1e-7
    if not (-90.0 <= lat <= 90.0 and -180.0 <= lon <= 180.0):
        raise InvalidMessage(f"lat/lon {lat}, {lon} out of range")
    return lat, lon


def _alt(name: str, alt_m: float) -> float:
    _finite(name, alt_m)
    if not MIN_ALT_M <= alt_m <= MAX_ALT_M:
        raise InvalidMessage(f"{name} {alt_m} m out of range")
    return alt_m


def _vec_enu(name: str, limit: float, north: float, east: float, down: float) -> np.ndarray:
    _bounded(name, limit, north, east, down)
    return ned_to_enu(np.array([north, east, down], dtype=float))


def _yaw_enu_from_quaternion(q) -> float:
    """Heading (ENU, from +x CCW) of a NED-frame attitude quaternion [w, x, y, z]."""
    w, x, y, z = (float(v) for v in q)
    _finite("attitude quaternion", w, x, y, z)
    norm = math.sqrt(w * w + x * x + y * y + z * z)
    if not 0.5 < norm < 1.5:
        raise InvalidMessage(f"attitude quaternion norm {norm}")
    yaw_ned = math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
    return yaw_ned_to_enu(yaw_ned)


def _rotation_from_quaternion(q) -> np.ndarray:
    w, x, y, z = (float(v) for v in q)
    roll = math.atan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y))
    pitch = math.asin(max(-1.0, min(1.0, 2.0 * (w * y - z * x))))
    yaw = math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
    return rotation_ned_from_body(roll, pitch, yaw)


# ODOMETRY frames we understand (MAV_FRAME values).
_FRAME_LOCAL_NED = 1
_FRAME_BODY_FRD = 12
_FRAME_LOCAL_FRD = 20


# ------------------------------------------------------------------------ decoders
def _heartbeat(m, t: float) -> Heartbeat:
    return Heartbeat(t, m.get_srcSystem(), m.get_srcComponent(), m.type, m.autopilot, m.base_mode, m.custom_mode, m.system_status)


def _local_position(m, t: float) -> LocalPosition:
    p = _vec_enu("position", MAX_LOCAL_M, m.x, m.y, m.z)
    v = _vec_enu("velocity", MAX_SPEED_M_S, m.vx, m.vy, m.vz)
    return LocalPosition(t, m.time_boot_ms * 1e-3, p, v)


def _attitude(m, t: float) -> Attitude:
    _finite("attitude", m.roll, m.pitch, m.yaw)
    if abs(m.roll) > math.pi + 1e-3 or abs(m.pitch) > math.pi / 2 + 1e-3 or abs(m.yaw) > 2 * math.pi + 1e-3:
        raise InvalidMessage("attitude angle out of range")
    _bounded("body rate", MAX_RATE_RAD_S, m.rollspeed, m.pitchspeed, m.yawspeed)
    return Attitude(t, m.time_boot_ms * 1e-3, m.roll, m.pitch, wrap_angle(m.yaw), m.rollspeed, m.pitchspeed, m.yawspeed)


def _global_position(m, t: float) -> GlobalPosition:
    lat, lon = _latlon_e7(m.lat, m.lon)
    v = _vec_enu("velocity", MAX_SPEED_M_S, m.vx * 0.01, m.vy * 0.01, m.vz * 0.01)
    heading = math.nan if m.hdg == UINT16_MAX else yaw_ned_to_enu(math.radians(m.hdg * 0.01))
    if m.hdg != UINT16_MAX and m.hdg > 36000:
        raise InvalidMessage(f"hdg {m.hdg} out of range")
    return GlobalPosition(t, m.time_boot_ms * 1e-3, lat, lon, _alt("alt", m.alt * 1e-3),
                          _alt("relative_alt", m.relative_alt * 1e-3), v, heading)


def _follow_target(m, t: float) -> FollowTarget:
    caps = int(m.est_capabilities)
    if not caps & 0x01:
        raise InvalidMessage("FOLLOW_TARGET without position", "missing_field")
    lat, lon = _latlon_e7(m.lat, m.lon)
    nan3 = np.full(3, math.nan)
    v = _vec_enu("velocity", MAX_SPEED_M_S, *m.vel) if caps & 0x02 else nan3
    a = _vec_enu("acceleration", MAX_ACCEL_M_S2, *m.acc) if caps & 0x04 else nan3
    heading = _yaw_enu_from_quaternion(m.attitude_q) if caps & 0x08 else math.nan
    return FollowTarget(t, m.timestamp * 1e-3, lat, lon, _alt("alt", float(m.alt)), v, a, heading)


def _odometry(m, t: float) -> Odometry:
    if m.frame_id not in (_FRAME_LOCAL_NED, _FRAME_LOCAL_FRD):
        raise InvalidMessage(f"ODOMETRY frame_id {m.frame_id} not a local NED/FRD frame", "unsupported_frame")
    p = _vec_enu("position", MAX_LOCAL_M, m.x, m.y, m.z)
    heading = _yaw_enu_from_quaternion(m.q)
    v_ned = np.array([m.vx, m.vy, m.vz], dtype=float)
    _bounded("velocity", MAX_SPEED_M_S, *v_ned)
    if m.child_frame_id == _FRAME_BODY_FRD:
        v_ned = _rotation_from_quaternion(m.q) @ v_ned
    elif m.child_frame_id not in (_FRAME_LOCAL_NED, _FRAME_LOCAL_FRD):
        raise InvalidMessage(f"ODOMETRY child_frame_id {m.child_frame_id} not understood", "unsupported_frame")
    return Odometry(t, m.time_usec * 1e-6, p, ned_to_enu(v_ned), heading)


def _extended_sys_state(m, t: float) -> ExtendedSysState:
    if not 0 <= m.landed_state <= 4:
        raise InvalidMessage(f"landed_state {m.landed_state}")
    return ExtendedSysState(t, m.landed_state)


def _sys_status(m, t: float) -> SysStatus:
    voltage = math.nan if m.voltage_battery == UINT16_MAX else m.voltage_battery * 1e-3
    remaining = math.nan if m.battery_remaining < 0 else float(m.battery_remaining)
    if remaining > 100.0:
        raise InvalidMessage(f"battery_remaining {remaining}")
    return SysStatus(t, voltage, remaining, int(m.onboard_control_sensors_present), int(m.onboard_control_sensors_health))


def _command_ack(m, t: float) -> CommandAck:
    return CommandAck(t, m.command, m.result, getattr(m, "progress", 0),
                      getattr(m, "target_system", 0), getattr(m, "target_component", 0))


def _home_position(m, t: float) -> HomePosition:
    lat, lon = _latlon_e7(m.latitude, m.longitude)
    p = _vec_enu("home local position", MAX_LOCAL_M, m.x, m.y, m.z)
    return HomePosition(t, lat, lon, _alt("altitude", m.altitude * 1e-3), p)


def _gps_global_origin(m, t: float) -> GpsGlobalOrigin:
    lat, lon = _latlon_e7(m.latitude, m.longitude)
    return GpsGlobalOrigin(t, lat, lon, _alt("altitude", m.altitude * 1e-3))


def _timesync(m, t: float) -> Timesync:
    return Timesync(t, int(m.tc1), int(m.ts1))


def _statustext(m, t: float) -> StatusText:
    text = m.text if isinstance(m.text, str) else bytes(m.text).decode("utf-8", "replace")
    return StatusText(t, m.severity, text.rstrip("\x00"))


_DECODERS = {
    "HEARTBEAT": _heartbeat,
    "LOCAL_POSITION_NED": _local_position,
    "ATTITUDE": _attitude,
    "GLOBAL_POSITION_INT": _global_position,
    "FOLLOW_TARGET": _follow_target,
    "ODOMETRY": _odometry,
    "EXTENDED_SYS_STATE": _extended_sys_state,
    "SYS_STATUS": _sys_status,
    "COMMAND_ACK": _command_ack,
    "HOME_POSITION": _home_position,
    "GPS_GLOBAL_ORIGIN": _gps_global_origin,
    "TIMESYNC": _timesync,
    "STATUSTEXT": _statustext,
    "PARAM_VALUE": param_value_from_message,  # link.params (issue 9)
}

# The message types the companion reads (and validates), by MAVLink name.
DECODED_TYPES = tuple(_DECODERS)


class Decoder:
    """Parsed message -> validated dataclass, counting what it drops.

    ``dropped[type]`` counts messages refused by validation, ``rejected[(type, reason)]`` the
    same by reason (`InvalidMessage.reason`); ``ignored[type]`` those of a type we do not decode.
    """

    def __init__(self) -> None:
        self.dropped: Counter = Counter()
        self.rejected: Counter = Counter()
        self.ignored: Counter = Counter()
        self._warned: set[str] = set()

    @property
    def rejected_by_reason(self) -> Counter:
        """Validation rejections by reason, over all message types."""
        out: Counter = Counter()
        for (_kind, reason), n in self.rejected.items():
            out[reason] += n
        return out

    def decode(self, msg, t_arrival_s: float):
        """The dataclass for ``msg`` or None (ignored type, or dropped as invalid)."""
        kind = msg.get_type()
        fn = _DECODERS.get(kind)
        if fn is None:
            self.ignored[kind] += 1
            return None
        try:
            return fn(msg, float(t_arrival_s))
        except (InvalidMessage, TypeError, ValueError, OverflowError, IndexError, AttributeError) as exc:
            self.dropped[kind] += 1
            self.rejected[(kind, getattr(exc, "reason", "bad_field"))] += 1
            if kind not in self._warned:
                self._warned.add(kind)
                _log.warning("dropping invalid %s from %d/%d: %s (further drops counted, not logged)",
                             kind, msg.get_srcSystem(), msg.get_srcComponent(), exc)
            return None
