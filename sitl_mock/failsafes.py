"""The mock autopilot's failsafes and fault hooks (part of `sitl_mock.autopilot.Autopilot`): the
battery, offboard-setpoint loss, GUIDED's timeout and the battery failsafe; the hooks
`sitl_mock.faults` uses (a reboot, an operator's mode change, a crash, a battery level).
"""

from __future__ import annotations

import logging
import math
from typing import TYPE_CHECKING


from sitl_mock import codec
from sitl_mock.mode_logic import _STALE
from sitl_mock.modes import Behaviour

if TYPE_CHECKING:
    from sitl_mock.autopilot import TelemetryLike

from sitl_mock.commands import CommandsMixin

_log = logging.getLogger("sitl_mock")

BATTERY_CAPACITY_MAH = 5000.0


class FailsafesMixin(CommandsMixin):
    """Methods of `sitl_mock.autopilot.Autopilot` (module docstring); state lives on the autopilot."""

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
