"""The `Autopilot` port over pymavlink (PX4 and ArduPilot; DESIGN.md §5, issue 4).

Identity: the autopilot is the first (sysid, compid) whose HEARTBEAT names a real autopilot
(not a GCS, not an onboard computer, not the configured car); from then on only that pair is
listened to, because MAVSDK-style companions share the vehicle's sysid (compid tells them
apart). We take the vehicle's sysid unless configured, with compid 191.

Parts (issue 10): `link.telemetry_reducer` folds what the autopilot sends, `link.command_protocol`
sends commands and waits for their ACKs (every wait goes through the clock, so a
`companion.clock.SimClock` stepping the simulated world runs this code in lock-step),
`link.offboard_session` streams setpoints and tells a takeover from our own mode changes. This
module ties them to one autopilot: whom we listen to, and the `Autopilot` port's commands.

Flavours: PX4 takes off in AUTO.TAKEOFF (NAV_TAKEOFF param7 is AMSL) and needs setpoints
streaming before OFFBOARD; ArduCopter must be in GUIDED before arming, takes off with
NAV_TAKEOFF (param7 relative to home) within ~10 s of arming, and takes position+velocity
setpoints (type_mask 3520) in MAV_FRAME_LOCAL_NED relative to the EKF origin.
"""

from __future__ import annotations

import logging
import math


from link import codec as _codec
from link import messages as M
from link.command_protocol import CommandProtocol, check_ack
from link.config import LinkConfig
from link.connection import MavlinkConnection
from link.frames import yaw_enu_to_ned
from link.geodetic import GeodeticOrigin
from link.gimbal import PitchYaw, send_pitchyaw
from link.modes import MODE_TABLES, ModeTable
from link.offboard_session import OffboardSession, setpoint_type_mask
from link.params import ParamReader, ParamReadResult, ParamValue
from link.ports import (
    Clock,
    Flavour,
    ModeChangeFailed,
    NotReady,
    OperatorTookOver,
    Telemetry,
    SetpointEnu,
    check_takeoff_alt_m,
    check_vector3,
)
from link.signing import load_signing_key
from link.telemetry_reducer import POSITION_FRESH_S, TelemetryReducer
from link.timesync import TimeSync

_log = logging.getLogger("link")

__all__ = ["MavlinkAutopilot", "POSITION_FRESH_S", "check_ack", "setpoint_type_mask"]

TIMESYNC_PERIOD_S = 1.0
STREAM_RECHECK_S = 3.0
SYS_STATUS_WAIT_S = 3.0  # disarmed, how long the ready check waits for a SYS_STATUS (1 Hz asked: 3 periods)
# An autopilot reboot forgets every SET_MESSAGE_INTERVAL: seen as its time_boot_ms going back by
# more than this (per stamped stream: far beyond any reordering on the link) or as a heartbeat
# after this long a silence (ArduPilot's FS_GCS_TIMEOUT default), the stream rates are applied again.
REBOOT_BACKSTEP_S = 1.0
HEARTBEAT_GAP_S = 5.0

C = _codec.const
MAV_CMD_COMPONENT_ARM_DISARM = C("MAV_CMD_COMPONENT_ARM_DISARM")
MAV_CMD_NAV_TAKEOFF = C("MAV_CMD_NAV_TAKEOFF")
MAV_CMD_DO_SET_MODE = C("MAV_CMD_DO_SET_MODE")
MAV_CMD_SET_MESSAGE_INTERVAL = C("MAV_CMD_SET_MESSAGE_INTERVAL")
MAV_CMD_REQUEST_MESSAGE = C("MAV_CMD_REQUEST_MESSAGE")
FORCE_DISARM_MAGIC = 21196.0
# Heartbeats of these types are never the autopilot.
_NOT_AUTOPILOT_TYPES = frozenset(
    C(n) for n in ("MAV_TYPE_GCS", "MAV_TYPE_ONBOARD_CONTROLLER", "MAV_TYPE_GIMBAL", "MAV_TYPE_ADSB", "MAV_TYPE_CAMERA")
)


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
        self._locked_at_s = math.nan  # when the autopilot was first heard
        self.flavour: Flavour | None = None if config.autopilot == "auto" else Flavour(config.autopilot)
        self._modes: ModeTable | None = MODE_TABLES.get(self.flavour) if self.flavour else None
        self.state = TelemetryReducer(own_sysid=lambda: self.conn.codec.sysid)
        self.commands = CommandProtocol(config, clock, self.conn, self.state, target=lambda: self.ap_id,
                                        poll=self.poll)
        self.session = OffboardSession(self.conn, clock, config.setpoint_rate_hz)
        self._stream_requested_at: dict[str, float] = {}
        self._boot_stamp_s: dict[str, float] = {}  # latest time_boot of each stamped stream (reboot check)
        self.autopilot_restarts = 0  # reboots (or silences) after which the stream rates were re-applied
        self._restarted_at_s = -math.inf
        self._next_timesync_s = -math.inf
        self._param_reader: ParamReader | None = None

    # The session's flags, read by the companion and the tests as the adapter's own.
    @property
    def in_control(self) -> bool:
        return self.session.in_control

    @property
    def operator_took_over(self) -> bool:
        return self.session.operator_took_over

    @property
    def takeover_cause(self) -> str:
        return self.session.takeover_cause

    @property
    def status_texts(self):
        return self.state.status_texts

    @property
    def _pos(self) -> M.LocalPosition | None:
        return self.state.pos

    # ------------------------------------------------------------------ handler side
    def wants(self, sysid: int, compid: int, msg_type: str) -> bool:
        if self.ap_id is not None:
            return (sysid, compid) == self.ap_id
        return msg_type == "HEARTBEAT" and (sysid, compid) != (self.config.target_sysid, self.config.target_compid)

    def handle(self, d, msg_type: str, sysid: int, compid: int) -> None:
        t = self.clock.now()
        if isinstance(d, M.Heartbeat):
            self._on_heartbeat(d, msg_type, t)
            return
        self.state.handle(d, msg_type, t)
        if isinstance(d, (M.LocalPosition, M.Attitude)):
            self._check_boot_stamp(msg_type, d.t_sender_s)
        if isinstance(d, M.LocalPosition):
            # The downlink leg without the read wait (link.timesync); the tlog replay feeds the same.
            self.timesync.note_stamp(d.t_sender_s, t)
        if isinstance(d, M.Timesync):
            reply = self.timesync.handle(d.tc1_ns, d.ts1_ns, t)
            if reply is not None:
                self.conn.send("TIMESYNC", *reply)
        elif isinstance(d, ParamValue):
            if self._param_reader is not None:
                self._param_reader.handle(d)
        elif isinstance(d, M.StatusText):
            self.session.on_text(d.text, t)

    def _on_heartbeat(self, hb: M.Heartbeat, msg_type: str, t: float) -> None:
        if self.ap_id is None and not self._lock_autopilot(hb):
            return
        first = self.state.hb is None
        gap = math.inf if first else t - self.state.hb.t_arrival_s
        self.state.handle(hb, msg_type, t)
        # (unless its stamps already said so since the last heartbeat)
        if not first and gap > HEARTBEAT_GAP_S and self._restarted_at_s < t - gap:
            self._autopilot_restarted(f"no HEARTBEAT for {gap:.1f} s")
        if not first:
            self.session.on_mode(hb, self._modes.name(hb.custom_mode), self._modes.offboard)

    def _lock_autopilot(self, hb: M.Heartbeat) -> bool:
        """The first real autopilot heard becomes the one we listen to (False: not one)."""
        if hb.mav_type in _NOT_AUTOPILOT_TYPES or hb.autopilot == _codec.MAV_AUTOPILOT_INVALID:
            return False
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
        self._locked_at_s = self.clock.now()
        self.conn.lock_peer(hb.sysid, hb.compid)  # reply only to its address (issue 8)
        self.conn.set_flavour(self.flavour)
        if self.config.own_sysid == 0:
            self.conn.set_sysid(hb.sysid)
        _log.info("autopilot %d/%d (%s); we are %d/%d", hb.sysid, hb.compid, self.flavour.value,
                  self.conn.codec.sysid, self.conn.codec.compid)
        self._request_streams(all_of_them=True)
        return True

    def _check_boot_stamp(self, msg_type: str, t_sender_s: float) -> None:
        """A stamp far behind the stream's latest: the autopilot's time_boot restarted (a reboot)."""
        last = self._boot_stamp_s.get(msg_type)
        if last is not None and t_sender_s < last - REBOOT_BACKSTEP_S:
            self._autopilot_restarted(f"its {msg_type} time_boot_ms went back {last - t_sender_s:.1f} s")
            self._boot_stamp_s[msg_type] = t_sender_s
        elif last is None or t_sender_s > last:
            self._boot_stamp_s[msg_type] = t_sender_s

    def _autopilot_restarted(self, why: str) -> None:
        """A rebooted autopilot streams its defaults again (those we stopped included) and may have a
        new origin: every configured stream rate is sent again, and the origin and home asked for."""
        self.autopilot_restarts += 1
        self._restarted_at_s = self.clock.now()
        self._boot_stamp_s.clear()  # its clock starts again: the next stamps are the new reference
        _log.warning("autopilot %d/%d restarted? (%s): stream rates applied again", *self.ap_id, why)
        self._request_streams(all_of_them=True)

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
        self.session.poll(self.ap_id, now)

    def _request_streams(self, all_of_them: bool) -> None:
        """SET_MESSAGE_INTERVAL for every configured stream (again for any that went quiet)."""
        now = self.clock.now()
        for name, rate_hz in self.config.stream_rates_hz:
            if not all_of_them:
                if rate_hz <= 0:  # stopped once at the lock, never re-requested (most of the list: first)
                    continue
                quiet_for = now - self.state.last_seen.get(name, -math.inf)
                asked_ago = now - self._stream_requested_at.get(name, -math.inf)
                if quiet_for < max(STREAM_RECHECK_S, 3.0 / rate_hz) or asked_ago < STREAM_RECHECK_S:
                    continue
            interval_us = 1e6 / rate_hz if rate_hz > 0 else -1.0
            self.commands.send(MAV_CMD_SET_MESSAGE_INTERVAL, _codec.message_id(name), interval_us)
            self._stream_requested_at[name] = now
        if all_of_them:
            self.commands.send(MAV_CMD_REQUEST_MESSAGE, _codec.message_id("GPS_GLOBAL_ORIGIN"))
            self.commands.send(MAV_CMD_REQUEST_MESSAGE, _codec.message_id("HOME_POSITION"))

    # ------------------------------------------------------------------ commands
    def command(self, command: int, *params: float) -> M.CommandAck:
        """COMMAND_LONG and wait for its ACK (`CommandProtocol.command`)."""
        return self.commands.command(command, *params)

    def set_mode(self, name: str) -> None:
        """DO_SET_MODE and wait until the HEARTBEAT reports the mode (ModeChangeFailed after)."""
        self.commands.require_autopilot()
        params = self._modes.do_set_mode_params(name)
        target = name.upper()
        self.session.expected_mode = target
        try:
            self.command(MAV_CMD_DO_SET_MODE, *params)
            self.commands.wait_for(lambda: self.mode == target, self.commands.state_timeout_s, f"mode {target}",
                                   ModeChangeFailed)
        finally:
            self.session.expected_mode = None

    # ------------------------------------------------------------------ the port
    def wait_ready(self, timeout_s: float) -> None:
        """Until the autopilot is heard, LOCAL_POSITION_NED is fresh and, when disarmed and the
        autopilot reports it in SYS_STATUS, its pre-arm check passes. NotReady names what is missing.

        Disarmed, a SYS_STATUS is waited for (`SYS_STATUS_WAIT_S` after the autopilot is first heard):
        without it the pre-arm verdict is unknown, and on a lossy link the first ones (not ready yet,
        at boot) may be lost while LOCAL_POSITION_NED already arrives (issue 12: "Arming denied:
        estimator not ready" after the ready check passed). An autopilot that never sends one is
        taken as ready after the wait."""
        deadline = self.clock.now() + timeout_s
        self.poll()
        while (missing := self._missing()) is not None:
            if self.clock.now() >= deadline:
                raise NotReady(f"not ready after {timeout_s:g} s: no {missing}")
            self.commands.sleep_poll()

    def _missing(self) -> str | None:
        if self.ap_id is None:
            return "autopilot heartbeat"
        if not self.state.position_fresh(self.clock.now()):
            return "valid local position (LOCAL_POSITION_NED)"
        if not self.armed and self.state.prearm_ok is False:
            return "pre-arm check pass (SYS_STATUS)"
        if (not self.armed and "SYS_STATUS" not in self.state.last_seen
                and self.clock.now() - self._locked_at_s < SYS_STATUS_WAIT_S):
            return "pre-arm check report (SYS_STATUS)"
        return None

    @property
    def mode(self) -> str:
        return self._modes.name(self.state.hb.custom_mode) if self.state.hb is not None else ""

    @property
    def armed(self) -> bool:
        return self.state.armed

    @property
    def origin(self) -> GeodeticOrigin | None:
        """The local frame's geodetic origin (GPS_GLOBAL_ORIGIN, else derived from HOME_POSITION)."""
        return self.state.origin

    def arm(self) -> None:
        """Arm. ArduPilot: switch to GUIDED first (it must be in GUIDED before arming)."""
        self.commands.require_autopilot()
        if self.flavour is Flavour.ARDUPILOT and self.mode != self._modes.offboard:
            self.set_mode(self._modes.offboard)
        self.command(MAV_CMD_COMPONENT_ARM_DISARM, 1.0)
        self.commands.wait_for(lambda: self.armed, self.commands.state_timeout_s, "the armed flag")

    def disarm(self, force: bool = False) -> None:
        self.commands.require_autopilot()
        self.session.end()
        self.command(MAV_CMD_COMPONENT_ARM_DISARM, 0.0, FORCE_DISARM_MAGIC if force else 0.0)
        self.commands.wait_for(lambda: not self.armed, self.commands.state_timeout_s, "disarm")

    def takeoff(self, alt_m: float) -> None:
        """Take off to ``alt_m`` above home; returns once the command is accepted.

        PX4: NAV_TAKEOFF with param7 AMSL (home + alt). ArduPilot: in GUIDED, param7 relative.
        """
        alt_m = check_takeoff_alt_m(alt_m)
        self.commands.require_autopilot()
        if not self.armed:
            raise NotReady("takeoff needs an armed vehicle")
        nan = math.nan
        if self.flavour is Flavour.PX4:
            if self.state.home is None:
                self.commands.wait_for(lambda: self.state.home is not None, self.commands.state_timeout_s,
                                       "HOME_POSITION")
            self.command(MAV_CMD_NAV_TAKEOFF, -1.0, 0.0, 0.0, nan, nan, nan, self.state.home.alt_msl_m + alt_m)
        else:
            if self.mode != self._modes.offboard:
                self.set_mode(self._modes.offboard)
            self.command(MAV_CMD_NAV_TAKEOFF, 0.0, 0.0, 0.0, nan, 0.0, 0.0, alt_m)

    def _leave_control(self, mode_role: str) -> None:
        self.commands.require_autopilot()
        self.session.end()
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
        self.commands.require_autopilot()
        if not self.state.position_fresh(self.clock.now()):
            raise NotReady("offboard needs a valid local position")
        hold = check_vector3("hold_position_enu_m", hold_position_enu_m)
        self.session.begin()
        if self.flavour is Flavour.PX4:
            self.session.keep_alive(hold if hold is not None else self.state.pos.position_enu_m)
            end = self.clock.now() + self.config.offboard_prestream_s
            while self.clock.now() < end:
                self.commands.sleep_poll()
        self.session.expected_mode = self._modes.offboard
        try:
            self.set_mode(self._modes.offboard)
        finally:
            self.session.keep_alive(None)
        self.session.in_control = True

    def stop_offboard(self) -> None:
        self.session.end()

    def send_setpoint(self, setpoint: SetpointEnu) -> None:
        """SET_POSITION_TARGET_LOCAL_NED (MAV_FRAME_LOCAL_NED) with the fields given (ENU in).

        Raises InvalidSetpoint (nothing sent) for no field / bad shape / non-finite values,
        OperatorTookOver once the mode was changed under us (until start_offboard again).
        """
        sp = setpoint.checked()
        if self.session.operator_took_over:
            raise OperatorTookOver(f"mode is {self.mode}: the operator took over, not sending setpoints")
        target = self.commands.require_autopilot()
        self.session.send(target, sp.position_m, sp.velocity_m_s, sp.accel_m_s2, sp.yaw_rad, sp.yaw_rate_rad_s)
        self.session.t_setpoint_s = self.clock.now()

    def read_params(self, names, timeout_s: float = 3.0) -> ParamReadResult:
        """Read parameters by name (PARAM_REQUEST_READ, re-sent every 0.5 s, at most
        ``timeout_s``); `link.params`. PX4 packs integers bytewise, ArduPilot C-casts them."""
        sysid, compid = self.commands.require_autopilot()
        reader = ParamReader(names, bytewise=self.flavour is Flavour.PX4, timeout_s=timeout_s)
        self._param_reader = reader
        try:
            reader.start(self.clock.now())
            while not reader.finished(self.clock.now()):
                for name in reader.due(self.clock.now()):
                    self.conn.send("PARAM_REQUEST_READ", sysid, compid, name.encode("ascii"), -1)
                self.commands.sleep_poll()
        finally:
            self._param_reader = None
        return reader.finish()

    def send_gimbal_pitchyaw(self, pitch_rad: float, yaw_enu_rad: float, gimbal_device_id: int = 0) -> None:
        """Point the gimbal (Gimbal Protocol v2, `link.gimbal`): pitch from the horizon (positive
        up), yaw as an earth-frame ENU angle; InvalidGimbalCommand (nothing sent) when not finite."""
        if self.ap_id is None:
            raise NotReady("gimbal: no autopilot heartbeat yet")
        cmd = PitchYaw(float(pitch_rad), yaw_enu_to_ned(float(yaw_enu_rad)) if math.isfinite(yaw_enu_rad) else math.nan,
                       gimbal_device_id)
        send_pitchyaw(self.conn, self.ap_id, cmd)

    def telemetry(self) -> Telemetry:
        return Telemetry(
            t_s=self.clock.now(), connected=self.ap_id is not None, flavour=self.flavour, mode=self.mode,
            in_control=self.session.in_control, operator_took_over=self.session.operator_took_over,
            takeover_cause=self.session.takeover_cause, link_latency_s=self.timesync.read_latency_s,
            **self.state.fields(self.timesync.to_local_s),
        )

    def close(self) -> None:
        self.conn.remove_handler(self)
        self.conn.close()
