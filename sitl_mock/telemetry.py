"""Telemetry: stream scheduling (SET_MESSAGE_INTERVAL), message builders and geodesy.

Default rates are PX4-like for an onboard link; every stream can be changed, disabled (-1) or
reset (0) with MAV_CMD_SET_MESSAGE_INTERVAL, and any message the mock can build is sent once on
MAV_CMD_REQUEST_MESSAGE. All timestamps come from simulated time: ``time_boot_ms`` and
``time_usec`` count from the mock's boot, SYSTEM_TIME's Unix time is a fixed epoch plus the
simulated time, so a seed gives the same bytes every run.

Geodesy is deliberately independent of ``link``'s (a mistake on one side is caught by the
other): :class:`LocalTangent` is the exact WGS-84 East-North-Up tangent plane at home,
through ECEF, no flat-earth approximation.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from types import MappingProxyType
from typing import Any, Callable, Mapping

import numpy as np

from link.frames import rotation_ned_from_body
from sitl_mock import codec
from sitl_mock.autopilot import AutopilotState
from sitl_mock.codec import Outgoing
from sitl_mock.modes import Behaviour, Flavour

WGS84_A_M = 6378137.0
WGS84_F = 1.0 / 298.257223563
WGS84_E2 = WGS84_F * (2.0 - WGS84_F)
# SYSTEM_TIME.time_unix_usec at boot: 2026-01-01T00:00:00Z, fixed so runs are reproducible.
UNIX_EPOCH_AT_BOOT_US = 1_767_225_600_000_000


class TelemetryError(ValueError):
    """Bad home position or stream configuration."""


class LocalTangent:
    """WGS-84 local tangent plane at a home point; local NED (the vehicle's) <-> geodetic.

    Parameters
    ----------
    lat_deg, lon_deg : float
        Home latitude and longitude, degrees.
    alt_m : float
        Home altitude, metres (treated as height above the ellipsoid and reported as AMSL: the
        mock has no geoid, so the two are equal).
    """

    def __init__(self, lat_deg: float, lon_deg: float, alt_m: float) -> None:
        if not (math.isfinite(lat_deg) and math.isfinite(lon_deg) and math.isfinite(alt_m)):
            raise TelemetryError(f"home must be finite, got {lat_deg}, {lon_deg}, {alt_m}")
        if not (-89.0 <= lat_deg <= 89.0 and -180.0 <= lon_deg <= 180.0):
            raise TelemetryError(f"home latitude/longitude out of range: {lat_deg}, {lon_deg}")
        self.lat_deg, self.lon_deg, self.alt_m = float(lat_deg), float(lon_deg), float(alt_m)
        phi, lam = math.radians(lat_deg), math.radians(lon_deg)
        self._origin = _geodetic_to_ecef(phi, lam, alt_m)
        sp, cp, sl, cl = math.sin(phi), math.cos(phi), math.sin(lam), math.cos(lam)
        # Rows: East, North, Up unit vectors in ECEF.
        self._r_enu_ecef = np.array([[-sl, cl, 0.0], [-sp * cl, -sp * sl, cp], [cp * cl, cp * sl, sp]])

    def ned_to_geodetic(self, p_ned_m) -> tuple[float, float, float]:
        """Local NED position (m) -> (lat_deg, lon_deg, alt_m)."""
        n, e, d = (float(x) for x in p_ned_m)
        ecef = self._origin + self._r_enu_ecef.T @ np.array([e, n, -d])
        phi, lam, h = _ecef_to_geodetic(ecef)
        return math.degrees(phi), math.degrees(lam), h

    def geodetic_to_ned(self, lat_deg: float, lon_deg: float, alt_m: float) -> np.ndarray:
        """(lat_deg, lon_deg, alt_m) -> local NED position (m), shape (3,)."""
        ecef = _geodetic_to_ecef(math.radians(lat_deg), math.radians(lon_deg), alt_m)
        e, n, u = self._r_enu_ecef @ (ecef - self._origin)
        return np.array([n, e, -u])


def _geodetic_to_ecef(phi: float, lam: float, h: float) -> np.ndarray:
    s = math.sin(phi)
    n = WGS84_A_M / math.sqrt(1.0 - WGS84_E2 * s * s)
    return np.array([(n + h) * math.cos(phi) * math.cos(lam), (n + h) * math.cos(phi) * math.sin(lam),
                     (n * (1.0 - WGS84_E2) + h) * s])


def _ecef_to_geodetic(xyz: np.ndarray) -> tuple[float, float, float]:
    x, y, z = (float(v) for v in xyz)
    p = math.hypot(x, y)
    lam = math.atan2(y, x)
    phi = math.atan2(z, p * (1.0 - WGS84_E2))
    h = 0.0
    for _ in range(6):  # converges to < 1e-9 m near the surface in 3-4 iterations
        s = math.sin(phi)
        n = WGS84_A_M / math.sqrt(1.0 - WGS84_E2 * s * s)
        h = p / math.cos(phi) - n
        phi = math.atan2(z, p * (1.0 - WGS84_E2 * n / (n + h)))
    return phi, lam, h


# Default stream rates in Hz (PX4's onboard-link profile, trimmed to what a companion uses).
DEFAULT_RATES_HZ: Mapping[str, float] = MappingProxyType({
    "SYS_STATUS": 2.0,
    "EXTENDED_SYS_STATE": 5.0,
    "ATTITUDE": 50.0,
    "ATTITUDE_QUATERNION": 50.0,
    "LOCAL_POSITION_NED": 30.0,
    "GLOBAL_POSITION_INT": 10.0,
    "ODOMETRY": 30.0,
    "GPS_RAW_INT": 5.0,
    "HOME_POSITION": 0.5,
    "BATTERY_STATUS": 1.0,
    "SYSTEM_TIME": 1.0,
    "VFR_HUD": 4.0,
})


class StreamScheduler:
    """Which telemetry messages are due at a simulated time; SET_MESSAGE_INTERVAL lands here.

    Parameters
    ----------
    heartbeat_hz : float
        HEARTBEAT rate (MAVSDK updates armed/mode/health only on a heartbeat: faster is quicker).
    buildable : iterable of str
        Message names a builder can produce (requests for others are refused).
    """

    def __init__(self, heartbeat_hz: float = 1.0, buildable=(), t0_s: float = 0.0) -> None:
        if not (math.isfinite(heartbeat_hz) and 0.2 <= heartbeat_hz <= 50.0):
            raise TelemetryError(f"heartbeat_hz must be in [0.2, 50], got {heartbeat_hz}")
        self._defaults = {"HEARTBEAT": heartbeat_hz, **DEFAULT_RATES_HZ}
        self._buildable = set(buildable) | set(self._defaults)
        self._interval: dict[str, float] = {n: 1.0 / r for n, r in self._defaults.items()}
        # Deterministic phase offsets so streams do not all fire in the same tick.
        self._next: dict[str, float] = {n: t0_s + (i % 7) * 0.0013 for i, n in enumerate(self._interval)}
        self._requested: list[str] = []
        self._earliest = math.inf  # the soonest next time of any stream (s)
        self._update_earliest()

    def interval_s(self, name: str) -> float | None:
        """Current interval of a stream in seconds, or None when disabled/not streamed."""
        return self._interval.get(name)

    def set_interval(self, msg_id: int, interval_us: float) -> bool:
        """MAV_CMD_SET_MESSAGE_INTERVAL: -1 disables, 0 restores the default, >0 sets (us)."""
        name = codec.message_name(msg_id)
        if name is None or name not in self._buildable or not math.isfinite(interval_us):
            return False
        if interval_us < -0.5:
            self._interval.pop(name, None)
            self._next.pop(name, None)
        elif interval_us < 0.5 and name not in self._defaults:
            self._interval.pop(name, None)
        else:
            # 0 restores the default; faster than 500 Hz is clamped
            interval = 1.0 / self._defaults[name] if interval_us < 0.5 else max(float(interval_us) * 1e-6, 0.002)
            self._interval[name] = interval
            self._next.setdefault(name, -math.inf)
        self._update_earliest()
        return True

    def request(self, msg_id: int) -> bool:
        """MAV_CMD_REQUEST_MESSAGE: queue one message; False when the mock cannot build it."""
        name = codec.message_name(msg_id)
        if name is None or name not in self._buildable:
            return False
        self._requested.append(name)
        return True

    def due(self, t_s: float) -> list[str]:
        """Names due at ``t_s`` (requested ones first), each at most once per call."""
        if not self._requested and t_s + 1e-9 < self._earliest:
            return []  # most ticks: nothing due (the same answer as the loop below, without it)
        out, self._requested = list(dict.fromkeys(self._requested)), []
        earliest = math.inf
        for name, interval in self._interval.items():
            nxt = self._next.get(name, -math.inf)
            if t_s + 1e-9 >= nxt:
                out.append(name)
                # Catch up without bursts after a long step: skip missed periods.
                nxt = nxt + interval if t_s - nxt < interval else t_s + interval
                self._next[name] = nxt
            if nxt < earliest:  # noqa: PLR1730 - not min(): a call per stream and tick
                earliest = nxt
        self._earliest = earliest
        return out

    def _update_earliest(self) -> None:
        """The soonest time a stream is due (a stream without a next time is due at once)."""
        self._earliest = min((self._next.get(n, -math.inf) for n in self._interval), default=math.inf)


@dataclass(frozen=True)
class Identity:
    """What HEARTBEAT and AUTOPILOT_VERSION say about the vehicle."""

    flavour: Flavour
    sysid: int = 1
    compid: int = 1


def _floats(vector) -> list[float]:
    """A vector (array or sequence) as a list of Python floats."""
    return np.asarray(vector, dtype=float).tolist()


def _heading_cdeg(yaw_rad: float) -> int:
    return int(round(math.degrees(yaw_rad) % 360.0 * 100.0)) % 36000


def _clamp_i(x: float, lo: int, hi: int) -> int:
    return int(min(max(round(x), lo), hi))


class TelemetryBuilder:
    """Builds the vehicle's telemetry messages from truth and autopilot state.

    ``build(name, t_s, truth, ap)`` returns an :class:`Outgoing` (or None for a name it does not
    know); ``truth`` is a ``sitl_mock.vehicle.VehicleTruth``, ``ap`` an :class:`AutopilotState`.
    """

    def __init__(self, identity: Identity, tangent: LocalTangent) -> None:
        self.identity = identity
        self.tangent = tangent
        self._builders: dict[str, Callable[[float, Any, AutopilotState], dict]] = {
            "HEARTBEAT": self._heartbeat,
            "SYS_STATUS": self._sys_status,
            "EXTENDED_SYS_STATE": self._extended_sys_state,
            "ATTITUDE": self._attitude,
            "ATTITUDE_QUATERNION": self._attitude_quaternion,
            "LOCAL_POSITION_NED": self._local_position,
            "GLOBAL_POSITION_INT": self._global_position,
            "ODOMETRY": self._odometry,
            "GPS_RAW_INT": self._gps_raw,
            "HOME_POSITION": self._home_position,
            "GPS_GLOBAL_ORIGIN": self._gps_global_origin,  # on request only, as PX4 answers MAVSDK
            "BATTERY_STATUS": self._battery_status,
            "SYSTEM_TIME": self._system_time,
            "VFR_HUD": self._vfr_hud,
            "AUTOPILOT_VERSION": self._autopilot_version,
        }

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(self._builders)

    def build(self, name: str, t_s: float, truth: Any, ap: AutopilotState) -> Outgoing | None:
        fn = self._builders.get(name)
        return None if fn is None else Outgoing(name, fn(t_s, truth, ap))

    # -- builders ---------------------------------------------------------------------------
    def _heartbeat(self, t_s, truth, ap):
        base = codec.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
        if ap.armed:
            base |= codec.MAV_MODE_FLAG_SAFETY_ARMED
        if ap.mode.behaviour is not Behaviour.MANUAL:
            base |= codec.MAV_MODE_FLAG_STABILIZE_ENABLED | codec.MAV_MODE_FLAG_GUIDED_ENABLED
        status = codec.MAV_STATE_CRITICAL if ap.failsafe else (
            codec.MAV_STATE_ACTIVE if ap.armed else codec.MAV_STATE_STANDBY)
        return {"type": codec.MAV_TYPE_QUADROTOR, "autopilot": self.identity.flavour.mav_autopilot,
                "base_mode": base, "custom_mode": ap.mode.custom_mode, "system_status": status,
                "mavlink_version": 3}

    def _sys_status(self, t_s, truth, ap):
        sensors = (codec.MAV_SYS_STATUS_SENSOR_3D_GYRO | codec.MAV_SYS_STATUS_SENSOR_3D_ACCEL
                   | codec.MAV_SYS_STATUS_SENSOR_3D_MAG | codec.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
                   | codec.MAV_SYS_STATUS_SENSOR_GPS | codec.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS
                   | codec.MAV_SYS_STATUS_SENSOR_BATTERY | codec.MAV_SYS_STATUS_AHRS
                   | codec.MAV_SYS_STATUS_PREARM_CHECK)
        health = sensors
        if not ap.gps_ok:
            health &= ~codec.MAV_SYS_STATUS_SENSOR_GPS
        if not ap.ready:
            health &= ~(codec.MAV_SYS_STATUS_PREARM_CHECK | codec.MAV_SYS_STATUS_AHRS)
        return {"onboard_control_sensors_present": sensors, "onboard_control_sensors_enabled": sensors,
                "onboard_control_sensors_health": health, "load": 250,
                "voltage_battery": _clamp_i(ap.battery_voltage_v * 1000.0, 0, 65535),
                "current_battery": _clamp_i(ap.battery_current_a * 100.0, -1, 32767),
                "battery_remaining": _clamp_i(ap.battery_remaining * 100.0, 0, 100),
                "drop_rate_comm": 0, "errors_comm": 0, "errors_count1": 0, "errors_count2": 0,
                "errors_count3": 0, "errors_count4": 0}

    def _extended_sys_state(self, t_s, truth, ap):
        return {"vtol_state": codec.MAV_VTOL_STATE_UNDEFINED, "landed_state": ap.landed_state}

    # The vectors as lists of floats (`_floats`): the same values as indexing the arrays, a
    # conversion per message instead of one per element (these run ~200 times a simulated second).
    def _attitude(self, t_s, truth, ap):
        w = _floats(truth.rates_body_rad_s)
        return {"time_boot_ms": int(t_s * 1000.0), "roll": float(truth.roll_rad), "pitch": float(truth.pitch_rad),
                "yaw": float(truth.yaw_rad), "rollspeed": w[0], "pitchspeed": w[1], "yawspeed": w[2]}

    def _attitude_quaternion(self, t_s, truth, ap):
        q = _floats(truth.q_wxyz)
        w = _floats(truth.rates_body_rad_s)
        return {"time_boot_ms": int(t_s * 1000.0), "q1": q[0], "q2": q[1], "q3": q[2],
                "q4": q[3], "rollspeed": w[0], "pitchspeed": w[1], "yawspeed": w[2],
                "repr_offset_q": [0.0, 0.0, 0.0, 0.0]}

    def _local_position(self, t_s, truth, ap):
        p = _floats(truth.p_ned_m)
        v = _floats(truth.v_ned_m_s)
        return {"time_boot_ms": int(t_s * 1000.0), "x": p[0], "y": p[1], "z": p[2],
                "vx": v[0], "vy": v[1], "vz": v[2]}

    def _global_position(self, t_s, truth, ap):
        p = _floats(truth.p_ned_m)
        v = _floats(truth.v_ned_m_s)
        lat, lon, alt = self.tangent.ned_to_geodetic(p)
        return {"time_boot_ms": int(t_s * 1000.0), "lat": int(round(lat * 1e7)), "lon": int(round(lon * 1e7)),
                "alt": int(round(alt * 1000.0)), "relative_alt": int(round(-p[2] * 1000.0)),
                "vx": _clamp_i(v[0] * 100.0, -32768, 32767), "vy": _clamp_i(v[1] * 100.0, -32768, 32767),
                "vz": _clamp_i(v[2] * 100.0, -32768, 32767), "hdg": _heading_cdeg(float(truth.yaw_rad))}

    def _odometry(self, t_s, truth, ap):
        # Velocity in the child frame (body FRD), as the message definition says.
        p = np.asarray(truth.p_ned_m, dtype=float)
        v_body = rotation_ned_from_body(truth.roll_rad, truth.pitch_rad, truth.yaw_rad).T @ np.asarray(
            truth.v_ned_m_s, dtype=float)
        w = np.asarray(truth.rates_body_rad_s, dtype=float)
        q = np.asarray(truth.q_wxyz, dtype=float)
        nan21 = [math.nan] * 21
        return {"time_usec": int(t_s * 1e6), "frame_id": codec.MAV_FRAME_LOCAL_NED, "child_frame_id": 12,
                "x": float(p[0]), "y": float(p[1]), "z": float(p[2]), "q": [float(x) for x in q],
                "vx": float(v_body[0]), "vy": float(v_body[1]), "vz": float(v_body[2]),
                "rollspeed": float(w[0]), "pitchspeed": float(w[1]), "yawspeed": float(w[2]),
                "pose_covariance": nan21, "velocity_covariance": nan21, "reset_counter": 0,
                "estimator_type": codec.MAV_ESTIMATOR_TYPE_GPS, "quality": 100}

    def _gps_raw(self, t_s, truth, ap):
        p = np.asarray(truth.p_ned_m, dtype=float)
        v = np.asarray(truth.v_ned_m_s, dtype=float)
        lat, lon, alt = self.tangent.ned_to_geodetic(p)
        fix = codec.GPS_FIX_TYPE_3D_FIX if ap.gps_ok else 0
        cog = _heading_cdeg(math.atan2(v[1], v[0])) if math.hypot(v[0], v[1]) > 0.05 else 65535
        return {"time_usec": int(t_s * 1e6), "fix_type": fix, "lat": int(round(lat * 1e7)),
                "lon": int(round(lon * 1e7)), "alt": int(round(alt * 1000.0)), "eph": 80, "epv": 120,
                "vel": _clamp_i(math.hypot(v[0], v[1]) * 100.0, 0, 65534), "cog": cog,
                "satellites_visible": 14 if ap.gps_ok else 0, "alt_ellipsoid": int(round(alt * 1000.0)),
                "h_acc": 500, "v_acc": 800, "vel_acc": 200, "hdg_acc": 0, "yaw": 0}

    def _home_position(self, t_s, truth, ap):
        t = self.tangent
        return {"latitude": int(round(t.lat_deg * 1e7)), "longitude": int(round(t.lon_deg * 1e7)),
                "altitude": int(round(t.alt_m * 1000.0)), "x": 0.0, "y": 0.0, "z": 0.0,
                "q": [1.0, 0.0, 0.0, 0.0], "approach_x": 0.0, "approach_y": 0.0, "approach_z": 0.0,
                "time_usec": int(t_s * 1e6)}

    def _gps_global_origin(self, t_s, truth, ap):
        t = self.tangent  # the local frame's origin (home is at its (0, 0, 0))
        return {"latitude": int(round(t.lat_deg * 1e7)), "longitude": int(round(t.lon_deg * 1e7)),
                "altitude": int(round(t.alt_m * 1000.0)), "time_usec": int(t_s * 1e6)}

    def _battery_status(self, t_s, truth, ap):
        cell_mv = _clamp_i(ap.battery_voltage_v / 4.0 * 1000.0, 0, 65534)
        return {"id": 0, "battery_function": codec.MAV_BATTERY_FUNCTION_ALL, "type": codec.MAV_BATTERY_TYPE_LIPO,
                "temperature": 2500, "voltages": [cell_mv] * 4 + [65535] * 6,
                "current_battery": _clamp_i(ap.battery_current_a * 100.0, -1, 32767),
                "current_consumed": _clamp_i(ap.battery_consumed_mah, 0, 2**31 - 1), "energy_consumed": -1,
                "battery_remaining": _clamp_i(ap.battery_remaining * 100.0, 0, 100), "time_remaining": 0,
                "charge_state": 1}

    def _system_time(self, t_s, truth, ap):
        return {"time_unix_usec": UNIX_EPOCH_AT_BOOT_US + int(t_s * 1e6), "time_boot_ms": int(t_s * 1000.0)}

    def _vfr_hud(self, t_s, truth, ap):
        p = np.asarray(truth.p_ned_m, dtype=float)
        v = np.asarray(truth.v_ned_m_s, dtype=float)
        gs = math.hypot(v[0], v[1])
        return {"airspeed": gs, "groundspeed": gs, "heading": _heading_cdeg(float(truth.yaw_rad)) // 100,
                "throttle": _clamp_i(float(truth.thrust_ratio) * 100.0, 0, 100),
                "alt": self.tangent.alt_m - float(p[2]), "climb": -float(v[2])}

    def _autopilot_version(self, t_s, truth, ap):
        caps = (codec.MAV_PROTOCOL_CAPABILITY_MAVLINK2 | codec.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
                | codec.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_GLOBAL_INT
                | codec.MAV_PROTOCOL_CAPABILITY_COMMAND_INT | codec.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT)
        # Version words: major << 24 | minor << 16 | patch << 8 | type (255 = official release).
        sw = (1 << 24 | 14 << 16 | 0 << 8 | 255) if self.identity.flavour.name == "px4" else (4 << 24 | 5 << 16 | 7 << 8 | 255)
        return {"capabilities": caps, "flight_sw_version": sw, "middleware_sw_version": sw, "os_sw_version": 0,
                "board_version": 0, "flight_custom_version": [0] * 8, "middleware_custom_version": [0] * 8,
                "os_custom_version": [0] * 8, "vendor_id": 0, "product_id": 0,
                "uid": 0x4D4F434B00000000 + self.identity.sysid, "uid2": [0] * 18}
