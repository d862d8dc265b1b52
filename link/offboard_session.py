"""Being in control of the autopilot (part of `MavlinkAutopilot`): setpoints out, takeovers in.

The session streams SET_POSITION_TARGET_LOCAL_NED (ENU in, NED on the wire, through
`link.frames`), keeps a hold point alive while PX4's OFFBOARD switch waits for a setpoint
stream, and decides when the mode changed under us, and why.

Takeover cause (``Telemetry.takeover_cause``): a mode change under us is the autopilot's failsafe
when its HEARTBEAT says CRITICAL/EMERGENCY or a STATUSTEXT about a failsafe came within
FAILSAFE_TEXT_WINDOW_S of it; "offboard_loss" when that text names offboard (PX4 "offboard
signal lost"), or our last setpoint went out more than OFFBOARD_QUIET_S before it.
"""

from __future__ import annotations

import logging
import math
from typing import Any

import numpy as np

from link import codec as _codec
from link import messages as M
from link.frames import enu_to_ned, yaw_enu_to_ned
from link.telemetry_reducer import FAILSAFE_STATES

_log = logging.getLogger("link")

MAV_FRAME_LOCAL_NED = _codec.const("MAV_FRAME_LOCAL_NED")
FAILSAFE_TEXT_WINDOW_S = 2.0
OFFBOARD_QUIET_S = 0.5

# SET_POSITION_TARGET type_mask bits (POSITION_TARGET_TYPEMASK): a set bit means "ignore".
IGNORE_POSITION = 0b111
IGNORE_VELOCITY = 0b111 << 3
IGNORE_ACCEL = 0b111 << 6
IGNORE_YAW = 1 << 10
IGNORE_YAW_RATE = 1 << 11


def setpoint_type_mask(position: bool, velocity: bool, accel: bool, yaw: bool, yaw_rate: bool) -> int:
    """SET_POSITION_TARGET_LOCAL_NED.type_mask for the fields present (pos+vel -> 3520)."""
    mask = 0
    if not position:
        mask |= IGNORE_POSITION
    if not velocity:
        mask |= IGNORE_VELOCITY
    if not accel:
        mask |= IGNORE_ACCEL
    if not yaw:
        mask |= IGNORE_YAW
    if not yaw_rate:
        mask |= IGNORE_YAW_RATE
    return mask


class OffboardSession:
    """Whether we command the vehicle, what we last sent, and who took control from us."""

    def __init__(self, conn: Any, clock: Any, setpoint_rate_hz: float) -> None:
        self.conn = conn
        self.clock = clock
        self._period_s = 1.0 / setpoint_rate_hz
        self.in_control = False
        self.operator_took_over = False
        self.takeover_cause = ""  # "", operator, offboard_loss, autopilot_failsafe
        self.expected_mode: str | None = None  # a mode we asked for is not a takeover
        self.t_setpoint_s = -math.inf
        self._t_takeover_s = -math.inf
        self._failsafe_text: tuple[float, str] | None = None  # (arrival, lowercase text)
        self._keepalive: np.ndarray | None = None
        self._next_keepalive_s = -math.inf

    # ------------------------------------------------------------------ control
    def begin(self) -> None:
        """A new claim of control: forget the previous takeover."""
        self.operator_took_over = False
        self.takeover_cause = ""

    def end(self) -> None:
        """We no longer command (landing, hold, disarm, stop_offboard)."""
        self.in_control = False
        self._keepalive = None

    def keep_alive(self, hold_enu_m: np.ndarray | None) -> None:
        """Stream ``hold_enu_m`` at the setpoint rate from `poll` (None stops it)."""
        self._keepalive = None if hold_enu_m is None else np.array(hold_enu_m, dtype=float)

    def poll(self, target: tuple[int, int], now_s: float) -> None:
        if self._keepalive is not None and now_s >= self._next_keepalive_s:
            self._next_keepalive_s = now_s + self._period_s
            self.send(target, self._keepalive, None, None, None, None)

    def send(self, target: tuple[int, int], p, v, a, yaw, yaw_rate) -> None:
        """One SET_POSITION_TARGET_LOCAL_NED of checked ENU values (None: field ignored)."""
        mask = setpoint_type_mask(p is not None, v is not None, a is not None, yaw is not None, yaw_rate is not None)
        zero = np.zeros(3)
        p_ned = enu_to_ned(p) if p is not None else zero
        v_ned = enu_to_ned(v) if v is not None else zero
        a_ned = enu_to_ned(a) if a is not None else zero
        # yaw_ned = pi/2 - yaw_enu, so rates flip sign.
        yaw_ned = yaw_enu_to_ned(yaw) if yaw is not None else 0.0
        yaw_rate_ned = -yaw_rate if yaw_rate is not None else 0.0
        sysid, compid = target
        t_ms = int(self.clock.now() * 1000.0) & 0xFFFFFFFF
        self.conn.send("SET_POSITION_TARGET_LOCAL_NED", t_ms, sysid, compid, MAV_FRAME_LOCAL_NED, mask,
                       *map(float, p_ned), *map(float, v_ned), *map(float, a_ned), float(yaw_ned), float(yaw_rate_ned))

    # ------------------------------------------------------------------ takeovers
    def on_mode(self, hb: M.Heartbeat, mode: str, offboard_mode: str) -> None:
        """A heartbeat after the first: a mode that is neither ours nor asked for ends our control."""
        if not self.in_control or mode == offboard_mode or mode == self.expected_mode:
            return
        self.end()
        self.operator_took_over = True
        t = self.clock.now()
        self._t_takeover_s = t
        text = self._failsafe_text
        recent_text = text is not None and t - text[0] <= FAILSAFE_TEXT_WINDOW_S
        if hb.system_status in FAILSAFE_STATES or recent_text:
            self.takeover_cause = self._failsafe_cause(t, from_text=recent_text)
            _log.warning("autopilot failsafe (%s): mode %s while we were in control: stopping",
                         self.takeover_cause, mode)
        else:
            self.takeover_cause = "operator"
            _log.warning("mode changed to %s by the operator (RC/GCS) while we were in control: stopping", mode)

    def on_text(self, text: str, t_s: float) -> None:
        if "failsafe" not in text.lower():
            return
        self._failsafe_text = (t_s, text.lower())
        # The text may follow the mode change's heartbeat: correct the cause then.
        if self.takeover_cause == "operator" and t_s - self._t_takeover_s <= FAILSAFE_TEXT_WINDOW_S:
            self.takeover_cause = self._failsafe_cause(t_s, from_text=True)
            _log.warning("the takeover was the autopilot's failsafe (%s)", self.takeover_cause)

    def _failsafe_cause(self, now_s: float, from_text: bool) -> str:
        text = self._failsafe_text[1] if from_text and self._failsafe_text is not None else ""
        if "offboard" in text or now_s - self.t_setpoint_s > OFFBOARD_QUIET_S:
            return "offboard_loss"
        return "autopilot_failsafe"
