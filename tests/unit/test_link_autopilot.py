"""The pymavlink Autopilot adapter against a tiny scripted autopilot over an in-process pipe.

The peer is pymavlink-encoded bytes and a few rules, run as a SimClock ticker, so every wait in
the adapter advances simulated time deterministically (issue 4 acceptance: type_mask per field
set, ACK timeout and retry, mode maps both flavours, sysid filtering, NaN rejection).
"""

import math

import numpy as np

import pytest
from pymavlink.dialects.v20 import ardupilotmega as apm
from pymavlink.dialects.v20 import common

from companion.clock import SimClock
from link.config import DEFAULT_STREAM_RATES_HZ, LinkConfig
from link.connection import MavlinkConnection, pipe_pair
from link.mavlink_autopilot import MavlinkAutopilot, setpoint_type_mask
from link.ports import SetpointEnu
from link.modes import MODE_TABLES, px4_custom_mode
from link.ports import (
    Autopilot,
    CommandDenied,
    CommandFailed,
    CommandTimeout,
    CommandUnsupported,
    Flavour,
    InvalidSetpoint,
    LandedState,
    NotReady,
    OperatorTookOver,
)

PX4_MODES = {"AUTO.LOITER": px4_custom_mode(4, 3), "OFFBOARD": px4_custom_mode(6), "AUTO.LAND": px4_custom_mode(4, 6),
             "AUTO.TAKEOFF": px4_custom_mode(4, 2), "AUTO.RTL": px4_custom_mode(4, 5), "POSCTL": px4_custom_mode(3)}
APM_MODES = {"STABILIZE": 0, "GUIDED": 4, "LOITER": 5, "RTL": 6, "LAND": 9}


class ScriptedAutopilot:
    """A minimal autopilot: heartbeat at 1 Hz, streams only when asked, ACKs by a script."""

    def __init__(self, end, clock, flavour="px4", sysid=1, compid=1):
        module = common if flavour == "px4" else apm
        self.mav = module.MAVLink(None, srcSystem=sysid, srcComponent=compid)
        self.parser = module.MAVLink(None, srcSystem=sysid, srcComponent=compid)
        self.end, self.clock, self.flavour = end, clock, flavour
        self.autopilot = common.MAV_AUTOPILOT_PX4 if flavour == "px4" else common.MAV_AUTOPILOT_ARDUPILOTMEGA
        self.custom_mode = PX4_MODES["AUTO.LOITER"] if flavour == "px4" else APM_MODES["STABILIZE"]
        self.armed = False
        self.script = {}  # command id -> list of results (None = stay silent)
        self.commands = []  # (t, COMMAND_LONG)
        self.setpoints = []  # (t, SET_POSITION_TARGET_LOCAL_NED)
        self.intervals = {}  # msg id -> interval us
        self.position_ned = [1.0, 2.0, -0.1]
        self.nan_position = False
        self.next_hb = 0.0
        self.next_stream = {}
        self.landed_state = 1
        self.prearm_ok = True
        self.sys_status_from_s = 0.0  # no SYS_STATUS before (lost on the link)
        self.system_status = 4  # MAV_STATE_ACTIVE; 5 = CRITICAL (PX4 in failsafe)
        clock.add_ticker(self.tick)

    def send(self, msg):
        self.end.write(bytes(msg.pack(self.mav)))
        self.mav.seq = (self.mav.seq + 1) % 256

    def mode_name(self):
        table = PX4_MODES if self.flavour == "px4" else APM_MODES
        return next((k for k, v in table.items() if v == self.custom_mode), "?")

    def tick(self, t):
        while data := self.end.read():
            for m in self.parser.parse_buffer(data) or []:
                self.on_message(t, m)
        if t >= self.next_hb:
            self.next_hb = t + 1.0
            base = 1 | (128 if self.armed else 0)
            self.send(self.mav.heartbeat_encode(2, self.autopilot, base, self.custom_mode, self.system_status))
        for msg_id, interval_us in self.intervals.items():
            if interval_us <= 0 or t < self.next_stream.get(msg_id, 0.0):
                continue
            self.next_stream[msg_id] = t + interval_us * 1e-6
            if msg_id == common.MAVLINK_MSG_ID_LOCAL_POSITION_NED:
                x, y, z = (math.nan,) * 3 if self.nan_position else self.position_ned
                # the peer's clock runs 5 s ahead of ours (it booted earlier), as TIMESYNC says
                self.send(self.mav.local_position_ned_encode(int((t + 5.0) * 1000), x, y, z, 0.0, 0.0, 0.0))
            elif msg_id == common.MAVLINK_MSG_ID_ATTITUDE:
                self.send(self.mav.attitude_encode(int(t * 1000), 0.1, 0.0, 0.0, 0.0, 0.0, 0.0))
            elif msg_id == common.MAVLINK_MSG_ID_HOME_POSITION:
                self.send(self.mav.home_position_encode(473977420, 85455940, 488000, 0.0, 0.0, 0.0, [1, 0, 0, 0],
                                                        0.0, 0.0, 0.0))
            elif msg_id == common.MAVLINK_MSG_ID_SYS_STATUS and t >= self.sys_status_from_s:
                bit = common.MAV_SYS_STATUS_PREARM_CHECK
                self.send(self.mav.sys_status_encode(bit, bit, bit if self.prearm_ok else 0, 0, 16000, -1, 80,
                                                     0, 0, 0, 0, 0, 0))
            elif msg_id == common.MAVLINK_MSG_ID_EXTENDED_SYS_STATE:
                self.send(self.mav.extended_sys_state_encode(0, self.landed_state))

    def on_message(self, t, m):
        kind = m.get_type()
        if kind == "SET_POSITION_TARGET_LOCAL_NED":
            self.setpoints.append((t, m))
        elif kind == "TIMESYNC" and m.tc1 == 0:
            self.send(self.mav.timesync_encode(int(t * 1e9) + 5_000_000_000, m.ts1))
        elif kind == "COMMAND_LONG":
            self.commands.append((t, m))
            results = self.script.get(m.command)
            result = results.pop(0) if results else 0
            if result is None:
                return
            if result == 0:
                self.apply(m)
            self.send(self.mav.command_ack_encode(m.command, result, 0, 0, m.get_srcSystem(), m.get_srcComponent()))

    def apply(self, m):
        if m.command == common.MAV_CMD_SET_MESSAGE_INTERVAL:
            self.intervals[int(m.param1)] = m.param2
        elif m.command == common.MAV_CMD_COMPONENT_ARM_DISARM:
            self.armed = m.param1 == 1.0
        elif m.command == common.MAV_CMD_DO_SET_MODE:
            if self.flavour == "px4":
                self.custom_mode = px4_custom_mode(int(m.param2), int(m.param3))
            else:
                self.custom_mode = int(m.param2)
        elif m.command == common.MAV_CMD_NAV_TAKEOFF and self.flavour == "px4":
            self.custom_mode = PX4_MODES["AUTO.TAKEOFF"]

    def commands_of(self, command):
        return [m for _, m in self.commands if m.command == command]


def _setup(flavour="px4", **cfg):
    clock = SimClock(tick_s=0.001)
    ours, theirs = pipe_pair()
    config = LinkConfig(connect="pipe:unit", command_timeout_s=0.2, command_retries=2, offboard_prestream_s=0.3, **cfg)
    conn = MavlinkConnection(ours, clock, sysid=1, compid=191)
    peer = ScriptedAutopilot(theirs, clock, flavour)
    ap = MavlinkAutopilot(config, clock, connection=conn)
    return clock, peer, ap


def test_adapter_satisfies_the_autopilot_port():
    _, _, ap = _setup()
    assert isinstance(ap, Autopilot)


@pytest.mark.parametrize("flavour", ["px4", "ardupilot"])
def test_wait_ready_requests_streams_with_set_message_interval_and_learns_the_flavour(flavour):
    clock, peer, ap = _setup(flavour)
    ap.wait_ready(timeout_s=5.0)
    assert ap.flavour is Flavour(flavour)
    assert ap.conn.codec.flavour is Flavour(flavour)  # dialect chosen from HEARTBEAT.autopilot
    assert common.MAVLINK_MSG_ID_LOCAL_POSITION_NED in peer.intervals
    assert peer.intervals[common.MAVLINK_MSG_ID_ATTITUDE] == pytest.approx(1e6 / 50.0)
    t = ap.telemetry()
    assert np.allclose(t.position_enu_m, [2.0, 1.0, 0.1])  # NED (1, 2, -0.1) -> ENU
    assert t.connected and not t.armed
    assert ap.conn.codec.sysid == 1 and ap.conn.codec.compid == 191  # vehicle's sysid, onboard compid


def test_the_streams_the_companion_never_reads_are_stopped_once_and_not_asked_for_again():
    clock, peer, ap = _setup()
    ap.wait_ready(timeout_s=5.0)
    stopped = [name for name, hz in DEFAULT_STREAM_RATES_HZ if hz == 0]
    assert {"ATTITUDE_QUATERNION", "ODOMETRY", "GPS_RAW_INT", "VFR_HUD", "GLOBAL_POSITION_INT"} <= set(stopped)
    # what the telemetry reducer folds keeps streaming
    assert not {"LOCAL_POSITION_NED", "ATTITUDE", "EXTENDED_SYS_STATE", "SYS_STATUS", "HOME_POSITION"} & set(stopped)
    for name in stopped:
        assert peer.intervals[getattr(common, f"MAVLINK_MSG_ID_{name}")] == -1.0, name
    for _ in range(int(10.0 / 0.02)):  # 10 s of polling: quiet on purpose, never re-requested
        clock.sleep(0.02)  # the peer ticks on the clock
        ap.poll()
    asked = [int(m.param1) for m in peer.commands_of(common.MAV_CMD_SET_MESSAGE_INTERVAL)]
    assert asked.count(common.MAVLINK_MSG_ID_ODOMETRY) == 1


def test_wait_ready_times_out_with_not_ready_naming_what_is_missing():
    clock, peer, ap = _setup()
    peer.nan_position = True  # NaN positions are dropped: never "valid"
    with pytest.raises(NotReady, match="local position"):
        ap.wait_ready(timeout_s=2.0)
    assert ap.conn.decoder.dropped["LOCAL_POSITION_NED"] > 0
    assert math.isnan(ap.telemetry().position_enu_m[0])


def test_wait_ready_waits_for_the_pre_arm_check_the_autopilot_reports():
    clock, peer, ap = _setup()
    peer.prearm_ok = False
    with pytest.raises(NotReady, match="pre-arm"):
        ap.wait_ready(timeout_s=3.0)
    peer.prearm_ok = True
    ap.wait_ready(timeout_s=3.0)
    assert ap.telemetry().battery_remaining_pct == 80.0


def test_wait_ready_waits_for_a_sys_status_before_calling_a_disarmed_vehicle_ready():
    # Issue 12: on a lossy link the first SYS_STATUS (pre-arm check failing at boot) was lost, the
    # position arrived, the check passed and the arm was refused ("estimator not ready").
    from link.mavlink_autopilot import SYS_STATUS_WAIT_S

    clock, peer, ap = _setup()
    peer.sys_status_from_s = 1.5
    ap.wait_ready(timeout_s=5.0)
    assert clock.now() >= 1.5 and ap.telemetry().battery_remaining_pct == 80.0
    clock, peer, ap = _setup()
    peer.sys_status_from_s = math.inf  # an autopilot that never sends one: ready after the wait
    with pytest.raises(NotReady, match="SYS_STATUS"):
        ap.wait_ready(timeout_s=1.0)
    ap.wait_ready(timeout_s=5.0)
    assert SYS_STATUS_WAIT_S <= clock.now() < SYS_STATUS_WAIT_S + 0.5


def test_command_without_ack_is_retried_with_confirmation_incremented_then_times_out():
    clock, peer, ap = _setup()
    ap.wait_ready(5.0)
    arm = common.MAV_CMD_COMPONENT_ARM_DISARM
    peer.script[arm] = [None, None, None]
    t0 = clock.now()
    with pytest.raises(CommandTimeout):
        ap.arm()
    sent = peer.commands_of(arm)
    assert [m.confirmation for m in sent] == [0, 1, 2]
    assert clock.now() - t0 == pytest.approx(0.6, abs=0.02)  # 3 attempts x 0.2 s, simulated
    assert not ap.armed


def test_command_answered_on_a_retry_succeeds():
    clock, peer, ap = _setup()
    ap.wait_ready(5.0)
    peer.script[common.MAV_CMD_COMPONENT_ARM_DISARM] = [None, 0]
    ap.arm()
    assert ap.armed and [m.confirmation for m in peer.commands_of(common.MAV_CMD_COMPONENT_ARM_DISARM)] == [0, 1]


@pytest.mark.parametrize("result,error", [(1, CommandDenied), (2, CommandDenied), (3, CommandUnsupported),
                                          (4, CommandFailed)])
def test_ack_results_map_to_typed_errors(result, error):
    clock, peer, ap = _setup()
    ap.wait_ready(5.0)
    peer.script[common.MAV_CMD_COMPONENT_ARM_DISARM] = [result]
    with pytest.raises(error) as info:
        ap.arm()
    assert info.value.result == result and not ap.armed


def test_px4_mode_table_round_trips_every_mode():
    table = MODE_TABLES[Flavour.PX4]
    for name, custom in PX4_MODES.items():
        assert table.name(custom) == name
        _, main, sub = table.do_set_mode_params(name)
        assert px4_custom_mode(int(main), int(sub)) == custom


def test_ardupilot_mode_table_round_trips_every_mode():
    table = MODE_TABLES[Flavour.ARDUPILOT]
    for name, number in APM_MODES.items():
        assert table.name(number) == name
        assert table.do_set_mode_params(name)[1] == number
    assert table.offboard == "GUIDED" and table.hold == "LOITER"


@pytest.mark.parametrize("fields,mask", [
    (dict(position=True, velocity=True, accel=False, yaw=False, yaw_rate=False), 3520),
    (dict(position=True, velocity=False, accel=False, yaw=False, yaw_rate=False), 0b110111111000),
    (dict(position=False, velocity=True, accel=False, yaw=False, yaw_rate=False), 0b110111000111),
    (dict(position=True, velocity=True, accel=True, yaw=False, yaw_rate=False), 3072),
    (dict(position=True, velocity=True, accel=True, yaw=True, yaw_rate=False), 2048),
    (dict(position=True, velocity=True, accel=False, yaw=False, yaw_rate=True), 1472),
])
def test_type_mask_is_built_from_the_fields_present(fields, mask):
    assert setpoint_type_mask(**fields) == mask


def test_px4_offboard_prestreams_setpoints_then_switches_and_setpoints_arrive_in_ned():
    clock, peer, ap = _setup()
    ap.wait_ready(5.0)
    ap.arm()
    ap.start_offboard()
    first_mode_cmd = next(t for t, m in peer.commands if m.command == common.MAV_CMD_DO_SET_MODE)
    before = [t for t, _ in peer.setpoints if t < first_mode_cmd]
    assert len(before) >= 10 and before[-1] - before[0] >= 0.25  # >= 0.3 s of pre-stream at 50 Hz
    assert ap.mode == "OFFBOARD" and ap.telemetry().in_control
    ap.send_setpoint(SetpointEnu(0.0, position_m=[3.0, 4.0, 5.0], velocity_m_s=[1.0, 0.0, -0.5], yaw_rad=0.0))
    clock.sleep(0.002)
    sp = peer.setpoints[-1][1]
    assert sp.coordinate_frame == common.MAV_FRAME_LOCAL_NED and sp.type_mask == 2496
    assert (sp.x, sp.y, sp.z) == (4.0, 3.0, -5.0) and (sp.vx, sp.vy, sp.vz) == (0.0, 1.0, 0.5)
    assert sp.yaw == pytest.approx(math.pi / 2)  # facing East


def test_px4_prestream_holds_the_point_the_companion_gives_not_the_raw_position():
    clock, peer, ap = _setup()
    ap.wait_ready(5.0)
    ap.arm()
    ap.start_offboard(hold_position_enu_m=[1.0, 2.0, 3.0])  # the gated hold point (issue 8)
    first_mode_cmd = next(t for t, m in peer.commands if m.command == common.MAV_CMD_DO_SET_MODE)
    before = [sp for t, sp in peer.setpoints if t < first_mode_cmd]
    assert before and all((sp.x, sp.y, sp.z) == (2.0, 1.0, -3.0) for sp in before)
    with pytest.raises(InvalidSetpoint):
        ap.start_offboard(hold_position_enu_m=[math.nan, 0.0, 2.0])


def test_ardupilot_switches_to_guided_before_arming_and_takes_off_with_relative_altitude():
    clock, peer, ap = _setup("ardupilot")
    ap.wait_ready(5.0)
    ap.arm()
    kinds = [(m.command, m.param2) for _, m in peer.commands if m.command in (176, 400)]
    assert kinds[0] == (common.MAV_CMD_DO_SET_MODE, 4.0) and kinds[1][0] == common.MAV_CMD_COMPONENT_ARM_DISARM
    ap.takeoff(2.5)
    (takeoff,) = peer.commands_of(common.MAV_CMD_NAV_TAKEOFF)
    assert takeoff.param7 == pytest.approx(2.5)
    ap.start_offboard()
    ap.send_setpoint(SetpointEnu(0.0, position_m=[0.0, 0.0, 2.5], velocity_m_s=[0.0, 0.0, 0.0]))
    clock.sleep(0.002)
    assert peer.setpoints[-1][1].type_mask == 3520


def test_px4_takeoff_sends_amsl_altitude_from_home():
    clock, peer, ap = _setup()
    ap.wait_ready(5.0)
    ap.arm()
    ap.takeoff(3.0)
    (takeoff,) = peer.commands_of(common.MAV_CMD_NAV_TAKEOFF)
    assert takeoff.param7 == pytest.approx(488.0 + 3.0)
    assert ap.telemetry().origin_lat_deg == pytest.approx(47.397742)


def test_operator_mode_change_is_detected_and_setpoints_stop():
    clock, peer, ap = _setup()
    ap.wait_ready(5.0)
    ap.arm()
    ap.start_offboard()
    peer.custom_mode = PX4_MODES["POSCTL"]  # the pilot flips the switch
    peer.next_hb = 0.0
    clock.sleep(0.01)
    ap.poll()
    tel = ap.telemetry()
    assert tel.operator_took_over and not tel.in_control and tel.mode == "POSCTL"
    assert tel.takeover_cause == "operator"
    n = len(peer.setpoints)
    with pytest.raises(OperatorTookOver):
        ap.send_setpoint(SetpointEnu(0.0, position_m=[0.0, 0.0, 2.0]))
    clock.sleep(0.01)
    assert len(peer.setpoints) == n


def test_an_offboard_loss_failsafe_is_named_as_such_not_as_the_operator():
    # PX4 after COM_OF_LOSS_T without setpoints: AUTO.LOITER, HEARTBEAT system_status CRITICAL.
    clock, peer, ap = _setup()
    ap.wait_ready(5.0)
    ap.arm()
    ap.start_offboard()
    ap.send_setpoint(SetpointEnu(0.0, position_m=[0.0, 0.0, 2.0]))
    clock.sleep(1.5)  # our stream stopped (a stalled loop, a lost link one way)
    peer.custom_mode, peer.system_status, peer.next_hb = PX4_MODES["AUTO.LOITER"], 5, 0.0
    clock.sleep(0.01)
    ap.poll()
    tel = ap.telemetry()
    assert tel.operator_took_over and tel.takeover_cause == "offboard_loss"


def test_a_failsafe_statustext_after_the_mode_change_corrects_the_cause():
    clock, peer, ap = _setup()
    ap.wait_ready(5.0)
    ap.arm()
    ap.start_offboard()
    ap.send_setpoint(SetpointEnu(0.0, position_m=[0.0, 0.0, 2.0]))
    peer.custom_mode, peer.next_hb = PX4_MODES["AUTO.RTL"], 0.0  # heartbeat still says ACTIVE
    clock.sleep(0.01)
    ap.poll()
    assert ap.telemetry().takeover_cause == "operator"
    peer.send(peer.mav.statustext_encode(2, b"Failsafe activated: battery"))
    clock.sleep(0.01)
    ap.poll()
    assert ap.telemetry().takeover_cause == "autopilot_failsafe"
    ap.start_offboard()  # taking control again clears it
    assert ap.telemetry().takeover_cause == ""


def test_our_own_land_command_is_not_mistaken_for_a_takeover():
    clock, peer, ap = _setup()
    ap.wait_ready(5.0)
    ap.arm()
    ap.start_offboard()
    ap.land()
    assert ap.mode == "AUTO.LAND" and not ap.operator_took_over and not ap.in_control


def test_bad_setpoints_raise_and_send_nothing():
    clock, peer, ap = _setup()
    ap.wait_ready(5.0)
    n = len(peer.setpoints)
    for kwargs in ({}, {"position_m": [1.0, 2.0]}, {"velocity_m_s": [0.0, math.nan, 0.0]},
                   {"yaw_rad": math.inf}, {"position_m": [0, 0, 1], "yaw_rate_rad_s": "fast"}):
        with pytest.raises(InvalidSetpoint):
            ap.send_setpoint(SetpointEnu(0.0, **kwargs))
    clock.sleep(0.01)
    assert len(peer.setpoints) == n


def test_takeoff_checks_altitude_and_armed_state_before_sending():
    clock, peer, ap = _setup()
    ap.wait_ready(5.0)
    with pytest.raises(InvalidSetpoint):
        ap.takeoff(-1.0)
    with pytest.raises(NotReady, match="armed"):
        ap.takeoff(2.0)
    assert peer.commands_of(common.MAV_CMD_NAV_TAKEOFF) == []


def test_commands_before_any_heartbeat_are_not_ready():
    clock = SimClock()
    ours, _ = pipe_pair()
    ap = MavlinkAutopilot(LinkConfig(connect="pipe:x"), clock, connection=MavlinkConnection(ours, clock))
    with pytest.raises(NotReady, match="heartbeat"):
        ap.arm()
    with pytest.raises(NotReady, match="heartbeat"):
        ap.wait_ready(0.05)


def test_a_mavsdk_style_companion_sharing_the_vehicle_sysid_is_not_taken_for_the_autopilot():
    clock, peer, ap = _setup()
    other = common.MAVLink(None, srcSystem=1, srcComponent=190)
    ap.conn.transport._inbox.append(bytes(other.heartbeat_encode(18, 8, 0, 0, 4).pack(other)))
    other.seq += 1
    ap.wait_ready(5.0)
    assert ap.ap_id == (1, 1)
    ap.conn.transport._inbox.append(bytes(other.command_ack_encode(400, 0, 0, 0, 1, 191).pack(other)))
    peer.script[common.MAV_CMD_COMPONENT_ARM_DISARM] = [None, None, None]
    with pytest.raises(CommandTimeout):
        ap.arm()  # the stranger's ACK for 400 must not count
    assert ap.conn.ignored_sources[(1, 190)] >= 1


def test_timesync_and_landed_state_reach_the_telemetry():
    clock, peer, ap = _setup()
    ap.wait_ready(5.0)
    clock.sleep(2.5)
    ap.poll()
    tel = ap.telemetry()
    assert tel.landed_state is LandedState.ON_GROUND
    assert 0.0 <= tel.link_latency_s < 0.01
    assert ap.timesync.offset_s == pytest.approx(5.0, abs=0.01)
    # the autopilot's time_boot_ms mapped through TIMESYNC lands at (just before) the arrival time
    assert tel.t_position_sender_s == pytest.approx(tel.t_position_s, abs=0.003)
    assert clock.now() - tel.t_heartbeat_s <= 1.0 and not tel.autopilot_failsafe
    # nose North, roll right: thrust tilts East, the tilt that accelerates +x (DESIGN §2)
    assert tel.tilt[0] == pytest.approx(math.tan(0.1), rel=1e-6) and tel.tilt[2] == pytest.approx(0.0, abs=1e-12)


def _reboot(peer, t, silent_s):
    """The scripted autopilot reboots at ``t``: silent for ``silent_s``, then its clock starts again
    from 0 and it streams its defaults, the intervals it had been asked for forgotten."""
    peer.silent_until = t + silent_s
    peer.boot_s = t + silent_s
    peer.intervals = {common.MAVLINK_MSG_ID_ATTITUDE: 250_000.0, common.MAVLINK_MSG_ID_LOCAL_POSITION_NED: 250_000.0,
                      common.MAVLINK_MSG_ID_VFR_HUD: 250_000.0}
    peer.next_stream = {}


class RebootingAutopilot(ScriptedAutopilot):
    """ScriptedAutopilot whose time_boot_ms restarts at a reboot (`_reboot`), silent meanwhile."""

    def __init__(self, *a, **kw):
        super().__init__(*a, **kw)
        self.boot_s = -5.0  # booted 5 s before our clock's 0, as the LOCAL_POSITION_NED stamps say
        self.silent_until = -math.inf

    def tick(self, t):
        if t < self.silent_until:
            while self.end.read():
                pass  # it neither listens nor talks
            return
        super().tick(t)

    def send(self, msg):
        if hasattr(msg, "time_boot_ms"):
            msg.time_boot_ms = int((self.clock.now() - self.boot_s) * 1000)
        super().send(msg)


def _setup_rebooting():
    clock = SimClock(tick_s=0.001)
    ours, theirs = pipe_pair()
    config = LinkConfig(connect="pipe:unit", command_timeout_s=0.2, command_retries=2)
    conn = MavlinkConnection(ours, clock, sysid=1, compid=191)
    peer = RebootingAutopilot(theirs, clock, "ardupilot")
    return clock, peer, MavlinkAutopilot(config, clock, connection=conn)


def _poll_for(clock, ap, seconds):
    for _ in range(int(seconds / 0.02)):
        clock.sleep(0.02)
        ap.poll()


@pytest.mark.parametrize("silent_s", [0.5, 8.0])
def test_after_an_autopilot_reboot_the_stream_rates_are_applied_again(silent_s):
    # A reboot forgets every SET_MESSAGE_INTERVAL: the autopilot streams its defaults again (VFR_HUD,
    # which the companion had stopped; ATTITUDE at 4 Hz instead of 50). Seen by time_boot_ms going
    # back (a short reboot) or by the heartbeat's silence (a long one), the rates are sent again.
    clock, peer, ap = _setup_rebooting()
    ap.wait_ready(timeout_s=5.0)
    _poll_for(clock, ap, 3.0)
    vfr, att = common.MAVLINK_MSG_ID_VFR_HUD, common.MAVLINK_MSG_ID_ATTITUDE
    assert peer.intervals[vfr] == -1.0 and ap.autopilot_restarts == 0
    _reboot(peer, clock.now(), silent_s)
    _poll_for(clock, ap, silent_s + 3.0)
    assert ap.autopilot_restarts >= 1
    assert peer.intervals[vfr] == -1.0
    assert peer.intervals[att] == pytest.approx(1e6 / 50.0)
    asked = [int(m.param1) for m in peer.commands_of(common.MAV_CMD_SET_MESSAGE_INTERVAL)]
    assert asked.count(vfr) == 2
    _poll_for(clock, ap, 10.0)  # and only once per reboot
    assert [int(m.param1) for m in peer.commands_of(common.MAV_CMD_SET_MESSAGE_INTERVAL)].count(vfr) == 2


def test_a_late_or_reordered_stamp_is_not_taken_for_a_reboot():
    clock, peer, ap = _setup_rebooting()
    ap.wait_ready(timeout_s=5.0)
    _poll_for(clock, ap, 2.0)
    peer.boot_s += 0.2  # its stamps step back 0.2 s (a reordering, a stalled clock): no reboot
    _poll_for(clock, ap, 2.0)
    assert ap.autopilot_restarts == 0
