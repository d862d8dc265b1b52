"""What the autopilot last said, folded from its decoded messages (part of `MavlinkAutopilot`).

Pure bookkeeping: no sending, no waiting. `link.mavlink_autopilot` routes every decoded message
of the locked autopilot here (`TelemetryReducer.handle`) and builds `Telemetry` from it
(`TelemetryReducer.fields`); the heartbeat's identity and the takeover rule live with the
adapter and the offboard session.
"""

from __future__ import annotations

import logging
import math
from collections import deque
from typing import Any

from link import codec as _codec
from link import messages as M
from link.frames import paper_tilt_from_attitude
from link.geodetic import GeodeticError, GeodeticOrigin, origin_from_home
from link.ports import LandedState

_log = logging.getLogger("link")

POSITION_FRESH_S = 1.0  # a local position older than this is not "valid"
ACKS_KEPT = 32  # ACKs of fire-and-forget requests nobody waits for must not pile up
FAILSAFE_STATES = frozenset((_codec.const("MAV_STATE_CRITICAL"), _codec.const("MAV_STATE_EMERGENCY")))


class TelemetryReducer:
    """The latest of each message the autopilot sends, and what follows from them."""

    def __init__(self, own_sysid: Any) -> None:
        self._own_sysid = own_sysid  # () -> our current sysid (ACKs addressed to us)
        self.hb: M.Heartbeat | None = None
        self.pos: M.LocalPosition | None = None
        self.att: M.Attitude | None = None
        self.landed = LandedState.UNDEFINED
        self.battery = (math.nan, math.nan)
        self.prearm_ok: bool | None = None
        self.home: M.HomePosition | None = None
        self.origin: GeodeticOrigin | None = None
        self._origin_from_ekf = False
        self.acks: list[M.CommandAck] = []
        self.last_seen: dict[str, float] = {}
        self.status_texts: deque[M.StatusText] = deque(maxlen=50)

    def handle(self, d: Any, msg_type: str, t_s: float) -> None:
        """Fold one decoded message (HEARTBEAT, TIMESYNC and STATUSTEXT side effects are the caller's)."""
        self.last_seen[msg_type] = t_s
        if isinstance(d, M.Heartbeat):
            self.hb = d
        elif isinstance(d, M.LocalPosition):
            self.pos = d
        elif isinstance(d, M.Attitude):
            self.att = d
        elif isinstance(d, M.ExtendedSysState):
            self.landed = LandedState(d.landed_state)
        elif isinstance(d, M.SysStatus):
            self.battery = (d.battery_voltage_v, d.battery_remaining_pct)
            self.prearm_ok = d.prearm_ok
        elif isinstance(d, M.CommandAck):
            if d.target_system in (0, self._own_sysid()):
                self.acks = self.acks[-(ACKS_KEPT - 1):] + [d]
        elif isinstance(d, M.HomePosition):
            self.home = d
            if not self._origin_from_ekf:
                try:
                    self.origin = origin_from_home(GeodeticOrigin(d.lat_deg, d.lon_deg, d.alt_msl_m), d.position_enu_m)
                except GeodeticError as exc:
                    _log.warning("HOME_POSITION unusable as origin: %s", exc)
        elif isinstance(d, M.GpsGlobalOrigin):
            self.origin = GeodeticOrigin(d.lat_deg, d.lon_deg, d.alt_msl_m)
            self._origin_from_ekf = True
        elif isinstance(d, M.StatusText):
            self.status_texts.append(d)
            _log.info("autopilot: %s", d.text)

    @property
    def armed(self) -> bool:
        return self.hb is not None and self.hb.armed

    def position_fresh(self, now_s: float) -> bool:
        return self.pos is not None and now_s - self.pos.t_arrival_s <= POSITION_FRESH_S

    def take_ack(self, command: int) -> M.CommandAck | None:
        """The oldest ACK of ``command`` not yet taken (removed), else None."""
        for ack in self.acks:
            if ack.command == command:
                self.acks.remove(ack)
                return ack
        return None

    def forget_acks(self, command: int) -> None:
        self.acks = [a for a in self.acks if a.command != command]

    def fields(self, to_local_s: Any) -> dict[str, Any]:
        """`Telemetry` keyword arguments from what was heard (``to_local_s``: sender time -> ours)."""
        kw: dict[str, Any] = {"landed_state": self.landed, "battery_voltage_v": self.battery[0],
                              "battery_remaining_pct": self.battery[1], "armed": self.armed}
        if self.pos is not None:
            kw.update(t_position_s=self.pos.t_arrival_s, position_enu_m=self.pos.position_enu_m.copy(),
                      velocity_enu_m_s=self.pos.velocity_enu_m_s.copy(),
                      t_position_sender_s=to_local_s(self.pos.t_sender_s))
        if self.hb is not None:
            kw.update(t_heartbeat_s=self.hb.t_arrival_s, autopilot_failsafe=self.hb.system_status in FAILSAFE_STATES)
        if self.att is not None:
            a = self.att
            kw.update(t_attitude_s=a.t_arrival_s, roll_rad=a.roll_rad, pitch_rad=a.pitch_rad, yaw_enu_rad=a.yaw_enu_rad,
                      tilt=paper_tilt_from_attitude(a.roll_rad, a.pitch_rad, a.yaw_ned_rad,
                                                    a.rollspeed_rad_s, a.pitchspeed_rad_s, a.yawspeed_rad_s))
        if self.home is not None:
            kw["home_enu_m"] = self.home.position_enu_m.copy()
        if self.origin is not None:
            kw.update(origin_lat_deg=self.origin.lat_deg, origin_lon_deg=self.origin.lon_deg,
                      origin_alt_m=self.origin.alt_m)
        return kw
