"""The mock autopilot's command protocol (part of `sitl_mock.autopilot.Autopilot`): COMMAND_LONG /
COMMAND_INT answered with COMMAND_ACK, SET_MODE, and what each command does.

Results follow the real stacks where known: PX4 answers a refused arm or mode switch with
TEMPORARILY_REJECTED and a disarmed takeoff with DENIED; ArduPilot answers refusals with FAILED.
Unknown commands get UNSUPPORTED.
"""

from __future__ import annotations

import logging
import math


from sitl_mock import codec
from sitl_mock.codec import Incoming, Outgoing
from sitl_mock.modes import Behaviour, ModeError, ModeSpec


from sitl_mock.arming import ArmingMixin

_log = logging.getLogger("sitl_mock")

# MAV_CMD_COMPONENT_ARM_DISARM param2 magic that skips the checks (PX4 and ArduPilot).
FORCE_ARM_MAGIC = 21196.0
MAV_CMD_DO_GIMBAL_MANAGER_PITCHYAW = 1000  # Gimbal Protocol v2's commands (MAVLink common.xml)
MAV_CMD_DO_GIMBAL_MANAGER_CONFIGURE = 1001
# PX4 refuses offboard unless a setpoint arrived this recently (issue 3).
OFFBOARD_ENTRY_WINDOW_S = 0.5


class CommandsMixin(ArmingMixin):
    """Methods of `sitl_mock.autopilot.Autopilot` (module docstring); state lives on the autopilot."""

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
        if cmd == MAV_CMD_DO_GIMBAL_MANAGER_PITCHYAW:  # pitch, yaw (deg), rates, flags, -, device id
            self.gimbal.command(math.radians(p[0]), math.radians(p[1]), int(p[4]) if math.isfinite(p[4]) else 0,
                                int(p[6]) if math.isfinite(p[6]) else 0)
            return codec.MAV_RESULT_ACCEPTED
        if cmd == MAV_CMD_DO_GIMBAL_MANAGER_CONFIGURE:  # who is in control: any client may take it
            return codec.MAV_RESULT_ACCEPTED
        if cmd == codec.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES:
            self._telemetry.request(codec.message_id("AUTOPILOT_VERSION"))
            return codec.MAV_RESULT_ACCEPTED
        return codec.MAV_RESULT_UNSUPPORTED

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


def _ack(msg: Incoming, command: int, result: int) -> Outgoing:
    """COMMAND_ACK of ``command`` with ``result``, addressed to the sender of ``msg``."""
    return Outgoing("COMMAND_ACK", {"command": command, "result": result, "progress": 0, "result_param2": 0,
                                    "target_system": msg.src_sysid, "target_component": msg.src_compid})
