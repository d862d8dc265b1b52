"""A stabilised 2-axis (pitch, yaw) gimbal behind the mock autopilot's gimbal manager (issue 12).

Gimbal Protocol v2 as both PX4 and ArduPilot run it: the autopilot is the gimbal manager, the
gimbal its device (here a non-MAVLink one, ``gimbal_device_id`` 1). What it takes:
GIMBAL_MANAGER_SET_PITCHYAW (pitch positive up from the horizon; yaw positive to the right,
earth frame, i.e. a NED heading, with GIMBAL_MANAGER_FLAGS_YAW_LOCK or _YAW_IN_EARTH_FRAME, else
relative to the vehicle's nose; NaN angles leave that axis alone). What it sends:
GIMBAL_DEVICE_ATTITUDE_STATUS at ``status_hz`` (``q`` with the yaw relative to the vehicle,
GIMBAL_DEVICE_FLAGS_YAW_IN_VEHICLE_FRAME, and ``delta_yaw`` the vehicle's heading, so that the
earth-frame yaw is ``delta_yaw + yaw(q)``) and GIMBAL_MANAGER_INFORMATION (its angle limits)
every ``information_period_s``.

Dynamics, as a real stabilised gimbal: each axis moves toward its target at most
``rate_max_rad_s`` with a first-order ``time_constant_s``; the pitch is held against the
horizon and, with an earth-frame yaw, the yaw against North (the vehicle's yaw turning under it
is compensated) until the yaw relative to the vehicle reaches its limit, where it stops.
``camera_axis_ned`` is the truth the metrics use. Pure sitl_mock: no planner, no estimation.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from sitl_mock.codec import Incoming, Outgoing

GIMBAL_MANAGER_FLAGS_YAW_LOCK = 16
GIMBAL_MANAGER_FLAGS_YAW_IN_EARTH_FRAME = 64
GIMBAL_DEVICE_FLAGS_YAW_LOCK = 16
GIMBAL_DEVICE_FLAGS_YAW_IN_VEHICLE_FRAME = 32
GIMBAL_MANAGER_CAP_FLAGS_HAS_PITCH_AXIS = 16
GIMBAL_MANAGER_CAP_FLAGS_HAS_PITCH_LOCK = 64
GIMBAL_MANAGER_CAP_FLAGS_HAS_YAW_AXIS = 128
GIMBAL_MANAGER_CAP_FLAGS_HAS_YAW_FOLLOW = 256
GIMBAL_MANAGER_CAP_FLAGS_HAS_YAW_LOCK = 512
GIMBAL_MANAGER_CAP_FLAGS_SUPPORTS_YAW_IN_EARTH_FRAME = 4096
CAP_FLAGS = (GIMBAL_MANAGER_CAP_FLAGS_HAS_PITCH_AXIS | GIMBAL_MANAGER_CAP_FLAGS_HAS_PITCH_LOCK
             | GIMBAL_MANAGER_CAP_FLAGS_HAS_YAW_AXIS | GIMBAL_MANAGER_CAP_FLAGS_HAS_YAW_FOLLOW
             | GIMBAL_MANAGER_CAP_FLAGS_HAS_YAW_LOCK | GIMBAL_MANAGER_CAP_FLAGS_SUPPORTS_YAW_IN_EARTH_FRAME)
DEVICE_ID = 1  # a non-MAVLink gimbal (1..6) of the autopilot's manager


def _wrap(a: float) -> float:
    return math.atan2(math.sin(a), math.cos(a))


@dataclass(frozen=True)
class GimbalLimits:
    """Angle and rate limits (a typical 3-axis camera gimbal's pitch/yaw)."""

    pitch_min_rad: float = math.radians(-90.0)
    pitch_max_rad: float = math.radians(30.0)
    yaw_min_rad: float = math.radians(-160.0)  # relative to the vehicle's nose
    yaw_max_rad: float = math.radians(160.0)
    rate_max_rad_s: float = math.radians(120.0)
    time_constant_s: float = 0.03
    status_hz: float = 20.0
    information_period_s: float = 5.0


class GimbalDevice:
    """The gimbal and the manager's messages about it (module docstring)."""

    def __init__(self, limits: GimbalLimits = GimbalLimits(), sysid: int = 1, compid: int = 1) -> None:
        self.limits = limits
        self.sysid, self.compid = sysid, compid
        self.pitch_rad = 0.0  # from the horizon, positive up
        self.yaw_rel_rad = 0.0  # relative to the vehicle's nose, positive right
        self._target_pitch = 0.0
        self._target_yaw = 0.0
        self._target_earth = False
        self._t = math.nan
        self._next_status = 0.0
        self._next_info = 0.0
        self.commands = 0

    @staticmethod
    def handles(name: str) -> bool:
        return name in ("GIMBAL_MANAGER_SET_PITCHYAW", "GIMBAL_MANAGER_SET_ATTITUDE")

    def handle(self, msg: Incoming, t_s: float) -> list[Outgoing]:
        """Take a GIMBAL_MANAGER_SET_PITCHYAW, or a GIMBAL_MANAGER_SET_ATTITUDE (what MAVSDK's
        ``set_angles`` streams: a quaternion, ZYX with roll ignored), for us (system 0/ours,
        component 0/ours, device 0/ours)."""
        f = msg.fields
        if f["target_system"] not in (0, self.sysid) or f["target_component"] not in (0, self.compid):
            return []
        if msg.name == "GIMBAL_MANAGER_SET_ATTITUDE":
            w, x, y, z = (float(c) for c in f["q"])
            pitch = math.asin(max(-1.0, min(1.0, 2.0 * (w * y - z * x))))
            yaw = math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
            return self.command(pitch, yaw, int(f["flags"]), int(f["gimbal_device_id"]))
        return self.command(float(f["pitch"]), float(f["yaw"]), int(f["flags"]), int(f["gimbal_device_id"]))

    def command(self, pitch: float, yaw: float, flags: int, gimbal_device_id: int) -> list[Outgoing]:
        """Aim at ``pitch``/``yaw`` (rad; NaN leaves an axis alone), from a message or from
        MAV_CMD_DO_GIMBAL_MANAGER_PITCHYAW (`sitl_mock.commands`); another device's is ignored."""
        if gimbal_device_id not in (0, DEVICE_ID, self.compid):
            return []
        if math.isfinite(pitch):
            self._target_pitch = min(max(pitch, self.limits.pitch_min_rad), self.limits.pitch_max_rad)
        if math.isfinite(yaw):
            self._target_yaw = _wrap(yaw)
            self._target_earth = bool(flags & (GIMBAL_MANAGER_FLAGS_YAW_LOCK | GIMBAL_MANAGER_FLAGS_YAW_IN_EARTH_FRAME))
        self.commands += 1
        return []

    def _move(self, current: float, target: float, dt: float) -> float:
        err = _wrap(target - current)
        lim = self.limits
        rate = err / lim.time_constant_s if lim.time_constant_s > 0.0 else err / max(dt, 1e-9)
        rate = min(max(rate, -lim.rate_max_rad_s), lim.rate_max_rad_s)
        step = rate * dt
        return current + (err if abs(step) > abs(err) else step)

    def update(self, t_s: float, vehicle_yaw_ned_rad: float, t_boot_s: float | None = None) -> list[Outgoing]:
        """Advance to ``t_s`` with the vehicle's heading under the gimbal; the messages now due."""
        dt = 0.0 if not math.isfinite(self._t) else max(t_s - self._t, 0.0)
        self._t = t_s
        lim = self.limits
        self.pitch_rad = min(max(self._move(self.pitch_rad, self._target_pitch, dt), lim.pitch_min_rad),
                             lim.pitch_max_rad)
        # Stabilised in the earth frame: move the earth-frame yaw, then see where that puts it on the vehicle.
        earth = vehicle_yaw_ned_rad + self.yaw_rel_rad
        target_earth = self._target_yaw if self._target_earth else vehicle_yaw_ned_rad + self._target_yaw
        earth = self._move(earth, target_earth, dt)
        self.yaw_rel_rad = min(max(_wrap(earth - vehicle_yaw_ned_rad), lim.yaw_min_rad), lim.yaw_max_rad)
        out: list[Outgoing] = []
        t_boot = t_s if t_boot_s is None else t_boot_s
        if t_s >= self._next_status - 1e-9:
            self._next_status = t_s + 1.0 / lim.status_hz
            out.append(self._status(t_boot, vehicle_yaw_ned_rad))
        if t_s >= self._next_info - 1e-9:
            self._next_info = t_s + lim.information_period_s
            out.append(self._information(t_boot))
        return out

    def camera_axis_ned(self, vehicle_yaw_ned_rad: float) -> tuple[float, float, float]:
        """The camera's optical axis (unit vector, NED) on a vehicle heading ``vehicle_yaw_ned_rad``."""
        yaw = vehicle_yaw_ned_rad + self.yaw_rel_rad
        c = math.cos(self.pitch_rad)
        return c * math.cos(yaw), c * math.sin(yaw), -math.sin(self.pitch_rad)

    def _status(self, t_boot_s: float, vehicle_yaw_ned_rad: float) -> Outgoing:
        # ZYX (yaw, pitch, roll = 0) quaternion, yaw relative to the vehicle.
        cy, sy = math.cos(self.yaw_rel_rad / 2), math.sin(self.yaw_rel_rad / 2)
        cp, sp = math.cos(self.pitch_rad / 2), math.sin(self.pitch_rad / 2)
        q = [cy * cp, -sy * sp, cy * sp, sy * cp]
        flags = GIMBAL_DEVICE_FLAGS_YAW_IN_VEHICLE_FRAME | (GIMBAL_DEVICE_FLAGS_YAW_LOCK if self._target_earth else 0)
        return Outgoing("GIMBAL_DEVICE_ATTITUDE_STATUS", {
            "target_system": 0, "target_component": 0, "time_boot_ms": int(t_boot_s * 1000.0) & 0xFFFFFFFF,
            "flags": flags, "q": q, "angular_velocity_x": math.nan, "angular_velocity_y": math.nan,
            "angular_velocity_z": math.nan, "failure_flags": 0, "delta_yaw": _wrap(vehicle_yaw_ned_rad),
            "delta_yaw_velocity": math.nan, "gimbal_device_id": DEVICE_ID,
        })

    def _information(self, t_boot_s: float) -> Outgoing:
        lim = self.limits
        return Outgoing("GIMBAL_MANAGER_INFORMATION", {
            "time_boot_ms": int(t_boot_s * 1000.0) & 0xFFFFFFFF, "cap_flags": CAP_FLAGS, "gimbal_device_id": DEVICE_ID,
            "roll_min": 0.0, "roll_max": 0.0, "pitch_min": lim.pitch_min_rad, "pitch_max": lim.pitch_max_rad,
            "yaw_min": lim.yaw_min_rad, "yaw_max": lim.yaw_max_rad,
        })
