"""The mock autopilot's state, declared once for its parts (`sitl_mock.autopilot` sets it up;
`sitl_mock.arming`, `.commands`, `.mode_logic` and `.failsafes` read and change it)."""

from __future__ import annotations

import logging
from typing import TYPE_CHECKING, Any

import numpy as np

from sitl_mock import codec
from sitl_mock.codec import Outgoing
from sitl_mock.modes import Flavour, ModeSpec

if TYPE_CHECKING:
    from sitl_mock.autopilot import VehicleLike
    from sitl_mock.gimbal import GimbalDevice
    from sitl_mock.param_server import ParamServer


_log = logging.getLogger("sitl_mock")


class AutopilotParts:
    """What every part of the autopilot may use: its state (annotations; set up by
    `sitl_mock.autopilot.Autopilot`) and the few helpers all parts call."""

    flavour: Flavour
    vehicle: VehicleLike
    _make_sp: Any
    _telemetry: Any
    _geodetic_to_ned: Any
    home_alt_m: float
    sysid: int
    compid: int
    ready_after_s: float
    _is_px4: bool
    param_server: ParamServer
    params: dict[str, float]
    mode: ModeSpec
    armed: bool
    landed: bool
    failsafe: bool
    _t: float
    boot_s: float
    _ground_since: float | None
    _landed_since: float | None
    _sp: Any
    _sp_t: float
    _sp_has_vel_or_acc: bool
    _guided_stopped: bool
    _takeoff_target_z: float | None
    _takeoff_start: tuple[float, np.ndarray] | None
    _hold_xy: np.ndarray | None
    _rtl_phase: Any
    _failsafe_hold_t: float | None
    _events: list[Outgoing]
    battery_remaining: float
    battery_consumed_mah: float
    _battery_t: float
    _battery_current_a: float
    _applied: Any
    _hold_sp: Any
    _descent_xy: np.ndarray | None
    _home_xy: Any
    _rtl_z: Any
    gimbal: GimbalDevice

    @property
    def gps_ok(self) -> bool:
        return self.params.get("SIM_GPS_DISABLE", 0.0) < 0.5

    def ready(self, t_s: float | None = None) -> bool:
        """Estimator and GPS good enough to arm and fly position modes."""
        t = self._t if t_s is None else t_s
        return self.gps_ok and t - self.boot_s >= self.ready_after_s

    def _for_me(self, target_system: int, target_component: int | None = None) -> bool:
        if target_system not in (0, self.sysid):
            return False
        return target_component is None or target_component in (0, self.compid)

    def _statustext(self, severity: int, text: str) -> None:
        _log.info("autopilot: %s", text)
        self._events.append(Outgoing("STATUSTEXT", {"severity": severity, "text": text[:50]}))

    def _refused(self) -> int:
        """A request that may succeed later (arm, mode switch, takeoff while not ready)."""
        return codec.MAV_RESULT_TEMPORARILY_REJECTED if self._is_px4 else codec.MAV_RESULT_FAILED

    def _denied(self) -> int:
        """A request that cannot succeed as sent (unknown mode, takeoff while disarmed)."""
        return codec.MAV_RESULT_DENIED if self._is_px4 else codec.MAV_RESULT_FAILED
