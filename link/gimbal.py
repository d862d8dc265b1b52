"""MAVLink Gimbal Protocol v2, the companion's side: point the camera (issue 12, "Camera pointing").

The companion is a gimbal manager *client*: it sends GIMBAL_MANAGER_SET_PITCHYAW (message 287,
"high rate", no ACK) to the autopilot, which is the gimbal manager on both PX4 and ArduPilot
and forwards to its gimbal device. Fields (MAVLink common.xml): ``target_system``,
``target_component``, ``flags`` (GIMBAL_MANAGER_FLAGS), ``gimbal_device_id`` (0: all),
``pitch`` (rad, positive up, relative to the horizon), ``yaw`` (rad, positive to the right:
with GIMBAL_MANAGER_FLAGS_YAW_LOCK relative to North, i.e. a NED heading, else to the vehicle's
nose), ``pitch_rate`` / ``yaw_rate`` (rad/s, NaN: not controlled).

We always send an earth-frame yaw (YAW_LOCK, and the newer YAW_IN_EARTH_FRAME bit with it):
the aim then does not depend on how well the vehicle's own yaw follows. Rates are NaN (angle
control). Angles are checked here (finite) so nothing malformed reaches the link.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from link.codec import const
from link.ports import LinkError

GIMBAL_MANAGER_FLAGS_YAW_LOCK = const("GIMBAL_MANAGER_FLAGS_YAW_LOCK")  # 16
GIMBAL_MANAGER_FLAGS_YAW_IN_EARTH_FRAME = const("GIMBAL_MANAGER_FLAGS_YAW_IN_EARTH_FRAME")  # 64
EARTH_FRAME_FLAGS = GIMBAL_MANAGER_FLAGS_YAW_LOCK | GIMBAL_MANAGER_FLAGS_YAW_IN_EARTH_FRAME


class InvalidGimbalCommand(LinkError):
    """A gimbal command with a non-finite angle or an out-of-range device id: nothing sent."""


@dataclass(frozen=True)
class PitchYaw:
    """One GIMBAL_MANAGER_SET_PITCHYAW in MAVLink's own terms.

    ``pitch_rad`` positive up from the horizon; ``yaw_ned_rad`` the camera's heading clockwise
    from North (earth frame).
    """

    pitch_rad: float
    yaw_ned_rad: float
    gimbal_device_id: int = 0


def pitchyaw_args(target_system: int, target_component: int, cmd: PitchYaw) -> tuple:
    """The message's positional fields in pymavlink's order, validated."""
    if not (math.isfinite(cmd.pitch_rad) and math.isfinite(cmd.yaw_ned_rad)):
        raise InvalidGimbalCommand(f"gimbal pitch/yaw must be finite, got {cmd.pitch_rad!r}, {cmd.yaw_ned_rad!r}")
    if not -math.pi / 2 - 1e-9 <= cmd.pitch_rad <= math.pi / 2 + 1e-9:
        raise InvalidGimbalCommand(f"gimbal pitch must be within +-90 deg, got {math.degrees(cmd.pitch_rad):.1f} deg")
    if not 0 <= int(cmd.gimbal_device_id) <= 255:
        raise InvalidGimbalCommand(f"gimbal_device_id must be 0..255, got {cmd.gimbal_device_id}")
    yaw = math.atan2(math.sin(cmd.yaw_ned_rad), math.cos(cmd.yaw_ned_rad))
    return (int(target_system), int(target_component), EARTH_FRAME_FLAGS, int(cmd.gimbal_device_id),
            float(cmd.pitch_rad), float(yaw), math.nan, math.nan)


def send_pitchyaw(conn, target: tuple[int, int], cmd: PitchYaw) -> None:
    """Send one GIMBAL_MANAGER_SET_PITCHYAW on ``conn`` (a `link.connection.MavlinkConnection`)."""
    conn.send("GIMBAL_MANAGER_SET_PITCHYAW", *pitchyaw_args(target[0], target[1], cmd))
