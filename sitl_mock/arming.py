"""The mock autopilot's arming (part of `sitl_mock.autopilot.Autopilot`): the arm command and its
checks, arming and disarming the vehicle, and the stacks' auto-disarm on the ground.

PX4 answers a refused arm with TEMPORARILY_REJECTED, ArduPilot with FAILED; ArduPilot arms only in
a mode that allows it (GUIDED for a companion); PX4 disarms COM_DISARM_LAND after landing and
COM_DISARM_PRFLT after arming without a take-off, ArduPilot DISARM_DELAY after landing.
"""

from __future__ import annotations

import logging


from sitl_mock import codec
from sitl_mock.modes import Behaviour


from sitl_mock.mode_logic import ModeLogicMixin

_log = logging.getLogger("sitl_mock")


class ArmingMixin(ModeLogicMixin):
    """Methods of `sitl_mock.autopilot.Autopilot` (module docstring); state lives on the autopilot."""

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

    def _auto_disarm(self, landed_for_s: float) -> None:
        landing = self.mode.behaviour in (Behaviour.LAND, Behaviour.RTL)
        if self._is_px4:
            limit = self.params["COM_DISARM_LAND"] if landing else self.params["COM_DISARM_PRFLT"]
        else:
            # ArduCopter disarms at touchdown in LAND/RTL, otherwise after DISARM_DELAY.
            limit = 0.0 if landing else self.params["DISARM_DELAY"]
        if landed_for_s >= limit:
            self._do_disarm("landed" if landing else "landed, idle")
