"""The `Autopilot` port over pymavlink (PX4 and ArduPilot; DESIGN.md §5, issue 4).

Identity: the autopilot is the first (sysid, compid) whose HEARTBEAT names a real autopilot
(not a GCS, not an onboard computer, not the configured car); from then on only that pair is
listened to, because MAVSDK-style companions share the vehicle's sysid (compid tells them
apart). We take the vehicle's sysid unless configured, with compid 191.

Waiting: every wait polls the connection and calls ``clock.sleep(POLL_S)``; with a
`companion.clock.SimClock` that steps the simulated world, so lock-step runs use this code.

Flavours: PX4 takes off in AUTO.TAKEOFF (NAV_TAKEOFF param7 is AMSL) and needs setpoints
streaming before OFFBOARD; ArduCopter must be in GUIDED before arming, takes off with
NAV_TAKEOFF (param7 relative to home) within ~10 s of arming, and takes position+velocity
setpoints (type_mask 3520) in MAV_FRAME_LOCAL_NED relative to the EKF origin.
"""

from __future__ import annotations

import logging
import math
from collections import deque

import numpy as np

from link import codec as _codec
from link import messages as M
from link.config import LinkConfig
from link.connection import MavlinkConnection
from link.frames import enu_to_ned, paper_tilt_from_attitude, yaw_enu_to_ned
from link.gimbal import PitchYaw, send_pitchyaw
from link.geodetic import GeodeticOrigin, GeodeticError, origin_from_home
from link.modes import MODE_TABLES, ModeTable
from link.ports import (
    Clock,
    CommandDenied,
    CommandFailed,
    CommandTimeout,
    CommandUnsupported,
    Flavour,
    POLL_S,
    InvalidSetpoint,
    LandedState,
    ModeChangeFailed,
    NotReady,
    OperatorTookOver,
    Telemetry,
    check_scalar,
    check_takeoff_alt_m,
    check_vector3,
)
from link.signing import load_signing_key
from link.timesync import TimeSync

_log = logging.getLogger("link")

POSITION_FRESH_S = 1.0  # a local position older than this is not "valid"
TIMESYNC_PERIOD_S = 1.0
STREAM_RECHECK_S = 3.0
# Confirmations (armed flag, new mode) come with the next HEARTBEAT, sent at only 1 Hz.
STATE_TIMEOUT_MIN_S = 2.5

C = _codec.const
MAV_CMD_COMPONENT_ARM_DISARM = C("MAV_CMD_COMPONENT_ARM_DISARM")
MAV_CMD_NAV_TAKEOFF = C("MAV_CMD_NAV_TAKEOFF")
MAV_CMD_DO_SET_MODE = C("MAV_CMD_DO_SET_MODE")
MAV_CMD_SET_MESSAGE_INTERVAL = C("MAV_CMD_SET_MESSAGE_INTERVAL")
MAV_CMD_REQUEST_MESSAGE = C("MAV_CMD_REQUEST_MESSAGE")
MAV_FRAME_LOCAL_NED = C("MAV_FRAME_LOCAL_NED")
MAV_RESULT_ACCEPTED = C("MAV_RESULT_ACCEPTED")
MAV_RESULT_IN_PROGRESS = C("MAV_RESULT_IN_PROGRESS")
MAV_RESULT_UNSUPPORTED = C("MAV_RESULT_UNSUPPORTED")
MAV_RESULT_FAILED = C("MAV_RESULT_FAILED")
_FAILSAFE_STATES = frozenset((C("MAV_STATE_CRITICAL"), C("MAV_STATE_EMERGENCY")))
FORCE_DISARM_MAGIC = 21196.0
# Takeover cause (Telemetry.takeover_cause): a mode change under us is the autopilot's failsafe
# when its HEARTBEAT says CRITICAL/EMERGENCY or a STATUSTEXT about a failsafe came within
# FAILSAFE_TEXT_WINDOW_S of it; "offboard_loss" when that text names offboard (PX4 "offboard
# signal lost"), or our last setpoint went out more than OFFBOARD_QUIET_S before it.
FAILSAFE_TEXT_WINDOW_S = 2.0
OFFBOARD_QUIET_S = 0.5
# Heartbeats of these types are never the autopilot.
_NOT_AUTOPILOT_TYPES = frozenset(
    C(n) for n in ("MAV_TYPE_GCS", "MAV_TYPE_ONBOARD_CONTROLLER", "MAV_TYPE_GIMBAL", "MAV_TYPE_ADSB", "MAV_TYPE_CAMERA")
)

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


class MavlinkAutopilot:
    """`link.ports.Autopilot` over a `MavlinkConnection`.

    Parameters
    ----------
    config : LinkConfig
    clock : Clock
        All waiting goes through it.
    connection : MavlinkConnection, optional
        An open connection (shared with the MAVLink car source when the car is on the same
        link); opened from ``config.connect`` when omitted.
    unix_time_s : float
        Wall-clock time for signing and .tlog stamps when the connection is opened here.
    """

    def __init__(self, config: LinkConfig, clock: Clock, connection: MavlinkConnection | None = None,
                 unix_time_s: float = 0.0) -> None:
        self.config = config
        self.clock = clock
        if connection is None:
            key = load_signing_key(config.signing_key_file) if config.signing_key_file else None
            connection = MavlinkConnection(
                config.connect, clock, sysid=config.own_sysid or 1, compid=config.own_compid,
                signing_key=key, tlog_path=config.tlog_path or None,
                heartbeat_rate_hz=config.heartbeat_rate_hz, unix_time_s=unix_time_s,
            )
        self.conn = connection
        self.conn.add_handler(self)
        self.timesync = TimeSync()
        self.ap_id: tuple[int, int] | None = None
        self.flavour: Flavour | None = None if config.autopilot == "auto" else Flavour(config.autopilot)
        self._modes: ModeTable | None = MODE_TABLES.get(self.flavour) if self.flavour else None
        self._hb: M.Heartbeat | None = None
        self._pos: M.LocalPosition | None = None
        self._att: M.Attitude | None = None
        self._landed = LandedState.UNDEFINED
        self._battery = (math.nan, math.nan)
        self._prearm_ok: bool | None = None
        self._home: M.HomePosition | None = None
        self._origin: GeodeticOrigin | None = None
        self._origin_from_ekf = False
        self._acks: list[M.CommandAck] = []
        self._last_seen: dict[str, float] = {}
        self._stream_requested_at: dict[str, float] = {}
        self._next_timesync_s = -math.inf
        self.in_control = False
        self.operator_took_over = False
        self.takeover_cause = ""  # "", operator, offboard_loss, autopilot_failsafe
        self._t_takeover_s = -math.inf
        self._t_setpoint_s = -math.inf
        self._failsafe_text: tuple[float, str] | None = None  # (arrival, lowercase text)
        self._expected_mode: str | None = None
        self._keepalive: np.ndarray | None = None
        self._next_keepalive_s = -math.inf
        self.status_texts: deque[M.StatusText] = deque(maxlen=50)

    # ------------------------------------------------------------------ handler side
    def wants(self, sysid: int, compid: int, msg_type: str) -> bool:
        if self.ap_id is not None:
            return (sysid, compid) == self.ap_id
        return msg_type == "HEARTBEAT" and (sysid, compid) != (self.config.target_sysid, self.config.target_compid)

    def handle(self, d, msg_type: str, sysid: int, compid: int) -> None:
        t = self.clock.now()
        self._last_seen[msg_type] = t
        if isinstance(d, M.Heartbeat):
            self._on_heartbeat(d)
        elif isinstance(d, M.LocalPosition):
            self._pos = d
        elif isinstance(d, M.Attitude):
            self._att = d
        elif isinstance(d, M.ExtendedSysState):
            self._landed = LandedState(d.landed_state)
        elif isinstance(d, M.SysStatus):
            self._battery = (d.battery_voltage_v, d.battery_remaining_pct)
            self._prearm_ok = d.prearm_ok
        elif isinstance(d, M.CommandAck):
            if d.target_system in (0, self.conn.codec.sysid):
                # ACKs of fire-and-forget requests nobody waits for must not pile up.
                self._acks = self._acks[-31:] + [d]
        elif isinstance(d, M.HomePosition):
            self._home = d
            if not self._origin_from_ekf:
                try:
                    self._origin = origin_from_home(GeodeticOrigin(d.lat_deg, d.lon_deg, d.alt_msl_m), d.position_enu_m)
                except GeodeticError as exc:
                    _log.warning("HOME_POSITION unusable as origin: %s", exc)
        elif isinstance(d, M.GpsGlobalOrigin):
            self._origin = GeodeticOrigin(d.lat_deg, d.lon_deg, d.alt_msl_m)
            self._origin_from_ekf = True
        elif isinstance(d, M.Timesync):
            reply = self.timesync.handle(d.tc1_ns, d.ts1_ns, t)
            if reply is not None:
                self.conn.send("TIMESYNC", *reply)
        elif isinstance(d, M.StatusText):
            self.status_texts.append(d)
            _log.info("autopilot: %s", d.text)
            if "failsafe" in d.text.lower():
                self._failsafe_text = (t, d.text.lower())
                # The text may follow the mode change's heartbeat: correct the cause then.
                if self.takeover_cause == "operator" and t - self._t_takeover_s <= FAILSAFE_TEXT_WINDOW_S:
                    self.takeover_cause = self._failsafe_cause(t, from_text=True)
                    _log.warning("the takeover was the autopilot's failsafe (%s)", self.takeover_cause)

    def _on_heartbeat(self, hb: M.Heartbeat) -> None:
        if self.ap_id is None:
            if hb.mav_type in _NOT_AUTOPILOT_TYPES or hb.autopilot == _codec.MAV_AUTOPILOT_INVALID:
                return
            flavour = _codec.flavour_from_autopilot(hb.autopilot)
            if self.flavour is not None and flavour is not None and flavour is not self.flavour:
                _log.warning("configured autopilot %s but HEARTBEAT says %s: using the configured one",
                             self.flavour.value, flavour.value)
            if self.flavour is None:
                if flavour is None:
                    _log.warning("autopilot %d/%d is neither PX4 nor ArduPilot (MAV_AUTOPILOT %d); assuming PX4",
                                 hb.sysid, hb.compid, hb.autopilot)
                    flavour = Flavour.PX4
                self.flavour = flavour
            self._modes = MODE_TABLES[self.flavour]
            self.ap_id = (hb.sysid, hb.compid)
            self.conn.lock_peer(hb.sysid, hb.compid)  # reply only to its address (issue 8)
            self.conn.set_flavour(self.flavour)
            if self.config.own_sysid == 0:
                self.conn.set_sysid(hb.sysid)
            _log.info("autopilot %d/%d (%s); we are %d/%d", hb.sysid, hb.compid, self.flavour.value,
                      self.conn.codec.sysid, self.conn.codec.compid)
            self._request_streams(all_of_them=True)
        previous = self._hb
        self._hb = hb
        mode = self._modes.name(hb.custom_mode)
        if previous is not None and self.in_control and mode != self._modes.offboard and mode != self._expected_mode:
            self.in_control = False
            self.operator_took_over = True
            self._keepalive = None
            t = self.clock.now()
            self._t_takeover_s = t
            text = self._failsafe_text
            recent_text = text is not None and t - text[0] <= FAILSAFE_TEXT_WINDOW_S
            if hb.system_status in _FAILSAFE_STATES or recent_text:
                self.takeover_cause = self._failsafe_cause(t, from_text=recent_text)
                _log.warning("autopilot failsafe (%s): mode %s while we were in control: stopping",
                             self.takeover_cause, mode)
            else:
                self.takeover_cause = "operator"
                _log.warning("mode changed to %s by the operator (RC/GCS) while we were in control: stopping", mode)

    def _failsafe_cause(self, now_s: float, from_text: bool) -> str:
        text = self._failsafe_text[1] if from_text and self._failsafe_text is not None else ""
        if "offboard" in text or now_s - self._t_setpoint_s > OFFBOARD_QUIET_S:
            return "offboard_loss"
        return "autopilot_failsafe"

    # ------------------------------------------------------------------ periodic traffic
    def poll(self) -> None:
        """Read and dispatch everything available; send heartbeat/TIMESYNC/stream requests."""
        self.conn.poll()
        if self.ap_id is None:
            return
        now = self.clock.now()
        if now >= self._next_timesync_s:
            self._next_timesync_s = now + TIMESYNC_PERIOD_S
            self.conn.send("TIMESYNC", *self.timesync.make_request(now))
        self._request_streams(all_of_them=False)
        if self._keepalive is not None and now >= self._next_keepalive_s:
            self._next_keepalive_s = now + 1.0 / self.config.setpoint_rate_hz
            self._send_setpoint_raw(self._keepalive, None, None, None, None)

    def _request_streams(self, all_of_them: bool) -> None:
        """SET_MESSAGE_INTERVAL for every configured stream (again for any that went quiet)."""
        now = self.clock.now()
        for name, rate_hz in self.config.stream_rates_hz:
            if not all_of_them:
                quiet_for = now - self._last_seen.get(name, -math.inf)
                asked_ago = now - self._stream_requested_at.get(name, -math.inf)
                period = 1.0 / rate_hz if rate_hz > 0 else math.inf
                if rate_hz <= 0 or quiet_for < max(STREAM_RECHECK_S, 3 * period) or asked_ago < STREAM_RECHECK_S:
                    continue
            interval_us = 1e6 / rate_hz if rate_hz > 0 else -1.0
            self._send_command(MAV_CMD_SET_MESSAGE_INTERVAL, _codec.message_id(name), interval_us)
            self._stream_requested_at[name] = now
        if all_of_them:
            self._send_command(MAV_CMD_REQUEST_MESSAGE, _codec.message_id("GPS_GLOBAL_ORIGIN"))
            self._send_command(MAV_CMD_REQUEST_MESSAGE, _codec.message_id("HOME_POSITION"))

    # ------------------------------------------------------------------ commands
    def _send_command(self, command: int, *params: float, confirmation: int = 0) -> None:
        p = list(params) + [0.0] * (7 - len(params))
        sysid, compid = self.ap_id
        self.conn.send("COMMAND_LONG", sysid, compid, command, confirmation, *p)

    def command(self, command: int, *params: float) -> M.CommandAck:
        """COMMAND_LONG and wait for its ACK; retry with confirmation+1 on timeout.

        Raises CommandTimeout, CommandDenied (TEMPORARILY_REJECTED/DENIED/CANCELLED),
        CommandUnsupported, CommandFailed.
        """
        self._require_autopilot()
        attempts = self.config.command_retries + 1
        timeout = self.config.command_timeout_s
        for attempt in range(attempts):
            self._acks = [a for a in self._acks if a.command != command]
            self._send_command(command, *params, confirmation=attempt)
            deadline = self.clock.now() + timeout
            while self.clock.now() < deadline:
                self._sleep_poll()
                for ack in self._acks:
                    if ack.command != command:
                        continue
                    self._acks.remove(ack)
                    if ack.result == MAV_RESULT_IN_PROGRESS:
                        deadline = self.clock.now() + timeout
                        break
                    return self._check_ack(ack)
            _log.info("command %d: no ACK within %.2f s (attempt %d/%d)", command, timeout, attempt + 1, attempts)
        raise CommandTimeout(command, attempts, timeout)

    @staticmethod
    def _check_ack(ack: M.CommandAck) -> M.CommandAck:
        if ack.result == MAV_RESULT_ACCEPTED:
            return ack
        if ack.result == MAV_RESULT_UNSUPPORTED:
            raise CommandUnsupported(ack.command, ack.result)
        if ack.result == MAV_RESULT_FAILED:
            raise CommandFailed(ack.command, ack.result)
        raise CommandDenied(ack.command, ack.result)

    def _sleep_poll(self) -> None:
        self.clock.sleep(POLL_S)
        self.poll()

    def _wait_for(self, predicate, timeout_s: float, what: str, error=NotReady) -> None:
        deadline = self.clock.now() + timeout_s
        while not predicate():
            if self.clock.now() >= deadline:
                raise error(f"timed out after {timeout_s:g} s waiting for {what}")
            self._sleep_poll()

    def _require_autopilot(self) -> None:
        if self.ap_id is None:
            raise NotReady("no autopilot heartbeat yet (call wait_ready first)")

    def set_mode(self, name: str) -> None:
        """DO_SET_MODE and wait until the HEARTBEAT reports the mode (ModeChangeFailed after)."""
        self._require_autopilot()
        params = self._modes.do_set_mode_params(name)
        target = name.upper()
        self._expected_mode = target
        try:
            self.command(MAV_CMD_DO_SET_MODE, *params)
            self._wait_for(lambda: self.mode == target, self._state_timeout_s, f"mode {target}", ModeChangeFailed)
        finally:
            self._expected_mode = None

    @property
    def _state_timeout_s(self) -> float:
        return max(STATE_TIMEOUT_MIN_S, self.config.command_timeout_s * (self.config.command_retries + 1))

    # ------------------------------------------------------------------ the port
    def wait_ready(self, timeout_s: float) -> None:
        """Until the autopilot is heard, LOCAL_POSITION_NED is fresh and, when disarmed and the
        autopilot reports it in SYS_STATUS, its pre-arm check passes. NotReady names what is missing."""
        deadline = self.clock.now() + timeout_s
        self.poll()
        while (missing := self._missing()) is not None:
            if self.clock.now() >= deadline:
                raise NotReady(f"not ready after {timeout_s:g} s: no {missing}")
            self._sleep_poll()

    def _missing(self) -> str | None:
        if self.ap_id is None:
            return "autopilot heartbeat"
        if not self._position_fresh():
            return "valid local position (LOCAL_POSITION_NED)"
        if not self.armed and self._prearm_ok is False:
            return "pre-arm check pass (SYS_STATUS)"
        return None

    def _position_fresh(self) -> bool:
        return self._pos is not None and self.clock.now() - self._pos.t_arrival_s <= POSITION_FRESH_S

    @property
    def mode(self) -> str:
        return self._modes.name(self._hb.custom_mode) if self._hb is not None else ""

    @property
    def armed(self) -> bool:
        return self._hb is not None and self._hb.armed

    @property
    def origin(self) -> GeodeticOrigin | None:
        """The local frame's geodetic origin (GPS_GLOBAL_ORIGIN, else derived from HOME_POSITION)."""
        return self._origin

    def arm(self) -> None:
        """Arm. ArduPilot: switch to GUIDED first (it must be in GUIDED before arming)."""
        self._require_autopilot()
        if self.flavour is Flavour.ARDUPILOT and self.mode != self._modes.offboard:
            self.set_mode(self._modes.offboard)
        self.command(MAV_CMD_COMPONENT_ARM_DISARM, 1.0)
        self._wait_for(lambda: self.armed, self._state_timeout_s, "the armed flag")

    def disarm(self, force: bool = False) -> None:
        self._require_autopilot()
        self.in_control = False
        self._keepalive = None
        self.command(MAV_CMD_COMPONENT_ARM_DISARM, 0.0, FORCE_DISARM_MAGIC if force else 0.0)
        self._wait_for(lambda: not self.armed, self._state_timeout_s, "disarm")

    def takeoff(self, alt_m: float) -> None:
        """Take off to ``alt_m`` above home; returns once the command is accepted.

        PX4: NAV_TAKEOFF with param7 AMSL (home + alt). ArduPilot: in GUIDED, param7 relative.
        """
        alt_m = check_takeoff_alt_m(alt_m)
        self._require_autopilot()
        if not self.armed:
            raise NotReady("takeoff needs an armed vehicle")
        nan = math.nan
        if self.flavour is Flavour.PX4:
            if self._home is None:
                self._wait_for(lambda: self._home is not None, self._state_timeout_s, "HOME_POSITION")
            self.command(MAV_CMD_NAV_TAKEOFF, -1.0, 0.0, 0.0, nan, nan, nan, self._home.alt_msl_m + alt_m)
        else:
            if self.mode != self._modes.offboard:
                self.set_mode(self._modes.offboard)
            self.command(MAV_CMD_NAV_TAKEOFF, 0.0, 0.0, 0.0, nan, 0.0, 0.0, alt_m)

    def _leave_control(self, mode_role: str) -> None:
        self._require_autopilot()
        self.in_control = False
        self._keepalive = None
        self.set_mode(getattr(self._modes, mode_role))

    def land(self) -> None:
        self._leave_control("land")

    def hold(self) -> None:
        self._leave_control("hold")

    def return_to_launch(self) -> None:
        self._leave_control("rtl")

    def start_offboard(self, hold_position_enu_m=None) -> None:
        """Take control: PX4 pre-streams setpoints (``hold_position_enu_m``, the companion's gated
        hold point, else the last reported position), then OFFBOARD; ArduPilot GUIDED."""
        self._require_autopilot()
        if not self._position_fresh():
            raise NotReady("offboard needs a valid local position")
        hold = check_vector3("hold_position_enu_m", hold_position_enu_m)
        self.operator_took_over = False
        self.takeover_cause = ""
        if self.flavour is Flavour.PX4:
            self._keepalive = hold.copy() if hold is not None else self._pos.position_enu_m.copy()
            end = self.clock.now() + self.config.offboard_prestream_s
            while self.clock.now() < end:
                self._sleep_poll()
        self._expected_mode = self._modes.offboard
        try:
            self.set_mode(self._modes.offboard)
        finally:
            self._keepalive = None
        self.in_control = True

    def stop_offboard(self) -> None:
        self.in_control = False
        self._keepalive = None

    def send_setpoint(self, position_enu_m=None, velocity_enu_m_s=None, accel_enu_m_s2=None,
                      yaw_rad: float | None = None, yaw_rate_rad_s: float | None = None) -> None:
        """SET_POSITION_TARGET_LOCAL_NED (MAV_FRAME_LOCAL_NED) with the fields given (ENU in).

        Raises InvalidSetpoint (nothing sent) for no field / bad shape / non-finite values,
        OperatorTookOver once the mode was changed under us (until start_offboard again).
        """
        p = check_vector3("position_enu_m", position_enu_m)
        v = check_vector3("velocity_enu_m_s", velocity_enu_m_s)
        a = check_vector3("accel_enu_m_s2", accel_enu_m_s2)
        yaw = check_scalar("yaw_rad", yaw_rad)
        yaw_rate = check_scalar("yaw_rate_rad_s", yaw_rate_rad_s)
        if p is None and v is None and a is None and yaw is None and yaw_rate is None:
            raise InvalidSetpoint("a setpoint needs at least one field")
        if self.operator_took_over:
            raise OperatorTookOver(f"mode is {self.mode}: the operator took over, not sending setpoints")
        self._require_autopilot()
        self._send_setpoint_raw(p, v, a, yaw, yaw_rate)
        self._t_setpoint_s = self.clock.now()

    def _send_setpoint_raw(self, p, v, a, yaw, yaw_rate) -> None:
        mask = setpoint_type_mask(p is not None, v is not None, a is not None, yaw is not None, yaw_rate is not None)
        zero = np.zeros(3)
        p_ned = enu_to_ned(p) if p is not None else zero
        v_ned = enu_to_ned(v) if v is not None else zero
        a_ned = enu_to_ned(a) if a is not None else zero
        # yaw_ned = pi/2 - yaw_enu, so rates flip sign.
        yaw_ned = yaw_enu_to_ned(yaw) if yaw is not None else 0.0
        yaw_rate_ned = -yaw_rate if yaw_rate is not None else 0.0
        sysid, compid = self.ap_id
        t_ms = int(self.clock.now() * 1000.0) & 0xFFFFFFFF
        self.conn.send("SET_POSITION_TARGET_LOCAL_NED", t_ms, sysid, compid, MAV_FRAME_LOCAL_NED, mask,
                       *map(float, p_ned), *map(float, v_ned), *map(float, a_ned), float(yaw_ned), float(yaw_rate_ned))

    def send_gimbal_pitchyaw(self, pitch_rad: float, yaw_enu_rad: float, gimbal_device_id: int = 0) -> None:
        """Point the gimbal (Gimbal Protocol v2, `link.gimbal`): pitch from the horizon (positive
        up), yaw as an earth-frame ENU angle; InvalidGimbalCommand (nothing sent) when not finite."""
        self._require_autopilot()
        cmd = PitchYaw(float(pitch_rad), yaw_enu_to_ned(float(yaw_enu_rad)) if math.isfinite(yaw_enu_rad) else math.nan,
                       gimbal_device_id)
        send_pitchyaw(self.conn, self.ap_id, cmd)

    def telemetry(self) -> Telemetry:
        now = self.clock.now()
        kw = {}
        if self._pos is not None:
            kw.update(t_position_s=self._pos.t_arrival_s, position_enu_m=self._pos.position_enu_m.copy(),
                      velocity_enu_m_s=self._pos.velocity_enu_m_s.copy(),
                      t_position_sender_s=self.timesync.to_local_s(self._pos.t_sender_s))
        if self._hb is not None:
            kw.update(t_heartbeat_s=self._hb.t_arrival_s, autopilot_failsafe=self._hb.system_status in _FAILSAFE_STATES)
        if self._att is not None:
            a = self._att
            kw.update(t_attitude_s=a.t_arrival_s, roll_rad=a.roll_rad, pitch_rad=a.pitch_rad, yaw_enu_rad=a.yaw_enu_rad,
                      tilt=paper_tilt_from_attitude(a.roll_rad, a.pitch_rad, a.yaw_ned_rad,
                                                    a.rollspeed_rad_s, a.pitchspeed_rad_s, a.yawspeed_rad_s))
        if self._home is not None:
            kw["home_enu_m"] = self._home.position_enu_m.copy()
        if self._origin is not None:
            kw.update(origin_lat_deg=self._origin.lat_deg, origin_lon_deg=self._origin.lon_deg, origin_alt_m=self._origin.alt_m)
        return Telemetry(
            t_s=now, connected=self.ap_id is not None, flavour=self.flavour, armed=self.armed, mode=self.mode,
            landed_state=self._landed, in_control=self.in_control, operator_took_over=self.operator_took_over,
            takeover_cause=self.takeover_cause, battery_voltage_v=self._battery[0], battery_remaining_pct=self._battery[1],
            link_latency_s=self.timesync.latency_s, **kw,
        )

    def close(self) -> None:
        self.conn.remove_handler(self)
        self.conn.close()
