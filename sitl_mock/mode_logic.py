"""The mock autopilot's modes (part of `sitl_mock.autopilot.Autopilot`): entering a mode, the
take-off, the land detector, and what each mode's behaviour commands the vehicle every tick
(offboard/GUIDED setpoints, hold, land, return) from what the autopilot believes (its estimate).
"""

from __future__ import annotations

import logging
import math
from typing import Any

import numpy as np

from sitl_mock import codec
from sitl_mock.modes import Behaviour, ModeSpec
from sitl_mock.vehicle import GUIDED_STOP


from sitl_mock.autopilot_parts import AutopilotParts

_log = logging.getLogger("sitl_mock")

# Marks "the vehicle's setpoint must be re-sent" (None is a real setpoint: hold/brake).
_STALE = object()
# Ground contact must last this long before the vehicle counts as landed (land detector).
TOUCHDOWN_CONFIRM_S = 0.3
TAKEOFF_DONE_TOLERANCE_M = 0.15


class ModeLogicMixin(AutopilotParts):
    """Methods of `sitl_mock.autopilot.Autopilot` (module docstring); state lives on the autopilot."""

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

    def _update_landed(self, truth) -> None:
        if bool(truth.on_ground):
            if self._ground_since is None:
                self._ground_since = self._t
            start = self._takeoff_start  # set with _takeoff_target_z (_start_takeoff)
            climbing = self._takeoff_target_z is not None and start is not None and self._t - start[0] < 2.0
            if not self.landed and not climbing and self._t - self._ground_since >= TOUCHDOWN_CONFIRM_S:
                self.landed = True
                self._landed_since = self._t
                self._statustext(codec.MAV_SEVERITY_INFO, "Landing detected")
        else:
            self._ground_since = None
            if self.landed:
                self.landed = False
                self._landed_since = None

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
        if (self._takeoff_target_z is not None and self._takeoff_start is not None
                and b in (Behaviour.TAKEOFF, Behaviour.OFFBOARD)):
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
