"""sitl_mock.autopilot against a stand-in vehicle: preconditions, ACK results, failsafes, params."""

from __future__ import annotations

import math
from dataclasses import dataclass
from types import MappingProxyType

import numpy as np
import pytest

from sitl_mock import codec
from sitl_mock.autopilot import Autopilot, AutopilotError
from sitl_mock.codec import Incoming
from sitl_mock.modes import ARDUPILOT, PX4
from sitl_mock.vehicle import GUIDED_STOP

ACCEPTED, TEMP_REJECTED, DENIED, UNSUPPORTED, FAILED = (
    codec.MAV_RESULT_ACCEPTED, codec.MAV_RESULT_TEMPORARILY_REJECTED, codec.MAV_RESULT_DENIED,
    codec.MAV_RESULT_UNSUPPORTED, codec.MAV_RESULT_FAILED)
IGNORE_ACC_YAWRATE = (codec.POSITION_TARGET_TYPEMASK_AX_IGNORE | codec.POSITION_TARGET_TYPEMASK_AY_IGNORE
                      | codec.POSITION_TARGET_TYPEMASK_AZ_IGNORE | codec.POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE)
VEL_ONLY = (IGNORE_ACC_YAWRATE | codec.POSITION_TARGET_TYPEMASK_X_IGNORE | codec.POSITION_TARGET_TYPEMASK_Y_IGNORE
            | codec.POSITION_TARGET_TYPEMASK_Z_IGNORE | codec.POSITION_TARGET_TYPEMASK_YAW_IGNORE)


@dataclass
class Truth:
    p_ned_m: np.ndarray
    v_ned_m_s: np.ndarray
    on_ground: bool
    thrust_ratio: float = 0.5


class StandInVehicle:
    """Records what the autopilot commands; the test moves it by hand."""

    def __init__(self) -> None:
        self.p = np.zeros(3)
        self.v = np.zeros(3)
        self.on_ground = True
        self.armed = False
        self.setpoints: list = []

    def arm(self) -> None:
        self.armed = True

    def disarm(self) -> None:
        self.armed = False

    def set_setpoint(self, sp) -> None:
        self.setpoints.append(sp)

    def truth(self) -> Truth:
        return Truth(self.p.copy(), self.v.copy(), self.on_ground)


class StandInStreams:
    def __init__(self) -> None:
        self.intervals: dict[int, float] = {}
        self.requested: list[int] = []

    def set_interval(self, msg_id: int, interval_us: float) -> bool:
        self.intervals[msg_id] = interval_us
        return msg_id != 9999

    def request(self, msg_id: int) -> bool:
        self.requested.append(msg_id)
        return msg_id in (148, 242)


def sp_tuple(pos, vel, acc, yaw, yaw_rate):
    return ("sp", np.asarray(pos), np.asarray(vel), np.asarray(acc), yaw, yaw_rate)


def make(flavour=PX4, **kw):
    vehicle, streams = StandInVehicle(), StandInStreams()
    ap = Autopilot(flavour, vehicle, sp_tuple, streams, lambda lat, lon, alt: np.array([lat, lon, -alt]),
                   home_alt_m=100.0, ready_after_s=1.0, **kw)
    return ap, vehicle, streams


def msg(name, sysid=255, compid=190, **fields) -> Incoming:
    return Incoming(name, codec.message_id(name), sysid, compid, MappingProxyType(fields))


def command(ap, t, cmd, *params, target=(1, 1), sysid=255, compid=190):
    p = list(params) + [0.0] * (7 - len(params))
    replies = ap.handle(msg("COMMAND_LONG", sysid, compid, target_system=target[0], target_component=target[1],
                            command=cmd, confirmation=0, **{f"param{i + 1}": p[i] for i in range(7)}), t)
    acks = [r for r in replies if r.name == "COMMAND_ACK"]
    return acks[0].fields if acks else None


def setpoint(ap, t, x=0.0, y=0.0, z=-2.0, vx=0.0, vy=0.0, vz=0.0, mask=IGNORE_ACC_YAWRATE, frame=1, yaw=0.0):
    ap.handle(msg("SET_POSITION_TARGET_LOCAL_NED", time_boot_ms=0, target_system=1, target_component=1,
                  coordinate_frame=frame, type_mask=mask, x=x, y=y, z=z, vx=vx, vy=vy, vz=vz,
                  afx=0.0, afy=0.0, afz=0.0, yaw=yaw, yaw_rate=0.0), t)


def airborne(ap, vehicle, t=2.0):
    """Arm and lift the stand-in off the ground by hand."""
    ap.update(t)
    assert command(ap, t, codec.MAV_CMD_COMPONENT_ARM_DISARM, 1)["result"] == ACCEPTED
    vehicle.on_ground = False
    vehicle.p = np.array([0.0, 0.0, -2.0])
    ap.update(t + 0.01)


def run(ap, t0, t1, dt=0.01):
    texts = []
    t = t0
    while t < t1 - 1e-9:
        t = round(t + dt, 6)
        texts += [o.fields["text"] for o in ap.update(t) if o.name == "STATUSTEXT"]
    return texts


def test_px4_refuses_arming_before_the_estimator_is_ready_then_accepts():
    ap, vehicle, _ = make()
    ack = command(ap, 0.5, codec.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    assert ack["result"] == TEMP_REJECTED and not vehicle.armed
    assert (ack["target_system"], ack["target_component"]) == (255, 190)
    assert any("Arming denied" in o.fields["text"] for o in ap.drain_events())
    assert command(ap, 1.5, codec.MAV_CMD_COMPONENT_ARM_DISARM, 1)["result"] == ACCEPTED
    assert vehicle.armed and ap.armed


def test_ardupilot_refuses_arming_without_gps_fix_with_failed():
    ap, vehicle, _ = make(ARDUPILOT)
    ap.handle(msg("PARAM_SET", target_system=1, target_component=1, param_id="SIM_GPS_DISABLE",
                  param_value=1.0, param_type=9), 2.0)
    assert command(ap, 2.0, codec.MAV_CMD_COMPONENT_ARM_DISARM, 1)["result"] == FAILED
    assert not vehicle.armed
    assert not ap.state().ready and not ap.state().gps_ok


def test_takeoff_while_disarmed_is_denied_on_px4_and_failed_on_ardupilot():
    ap, _, _ = make()
    assert command(ap, 2.0, codec.MAV_CMD_NAV_TAKEOFF, *[math.nan] * 7)["result"] == DENIED
    ap2, _, _ = make(ARDUPILOT)
    assert command(ap2, 2.0, codec.MAV_CMD_DO_SET_MODE, 1, 4)["result"] == ACCEPTED
    assert command(ap2, 2.0, codec.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 2.0)["result"] == FAILED


def test_px4_takeoff_with_nan_altitude_uses_mis_takeoff_alt_and_ends_in_loiter():
    ap, vehicle, _ = make()
    ap.update(2.0)
    command(ap, 2.0, codec.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    assert command(ap, 2.0, codec.MAV_CMD_NAV_TAKEOFF, *[math.nan] * 7)["result"] == ACCEPTED
    assert ap.mode.name == "AUTO.TAKEOFF"
    ap.update(2.5)
    target_z = vehicle.setpoints[-1][1][2]
    assert -2.5 <= target_z < 0.0  # a climbing ramp toward MIS_TAKEOFF_ALT = 2.5 m
    vehicle.on_ground = False
    vehicle.p = np.array([0.0, 0.0, -2.5])
    run(ap, 2.5, 5.0)
    assert ap.mode.name == "AUTO.LOITER"
    assert vehicle.setpoints[-1][1][2] == pytest.approx(-2.5)


def test_px4_takeoff_altitude_is_amsl_as_in_the_real_stack():
    ap, vehicle, _ = make()
    ap.update(2.0)
    command(ap, 2.0, codec.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    command(ap, 2.0, codec.MAV_CMD_NAV_TAKEOFF, *[math.nan] * 6, 104.0)  # home at 100 m AMSL
    vehicle.on_ground = False
    vehicle.p = np.array([0.0, 0.0, -4.0])
    run(ap, 2.0, 3.0)
    assert vehicle.setpoints[-1][1][2] == pytest.approx(-4.0)


def test_px4_offboard_needs_a_setpoint_in_the_last_half_second_and_one_is_enough():
    ap, _, _ = make()
    airborne(ap, _vehicle := ap.vehicle)
    assert command(ap, 2.1, codec.MAV_CMD_DO_SET_MODE, 129, 6, 0)["result"] == TEMP_REJECTED
    setpoint(ap, 2.2)
    assert command(ap, 2.75, codec.MAV_CMD_DO_SET_MODE, 129, 6, 0)["result"] == TEMP_REJECTED
    setpoint(ap, 2.8)
    assert command(ap, 2.8, codec.MAV_CMD_DO_SET_MODE, 129, 6, 0)["result"] == ACCEPTED
    assert ap.mode.name == "OFFBOARD"


def test_px4_offboard_setpoint_loss_holds_after_com_of_loss_t_and_lands_later():
    ap, vehicle, _ = make()
    airborne(ap, vehicle)
    ap.params["MOCK_HOLD_LAND_T"] = 5.0
    setpoint(ap, 3.0)
    command(ap, 3.0, codec.MAV_CMD_DO_SET_MODE, 129, 6, 0)
    run(ap, 3.0, 3.95)
    assert ap.mode.name == "OFFBOARD"
    texts = run(ap, 3.95, 4.05)
    assert ap.mode.name == "AUTO.LOITER" and ap.state().failsafe
    assert any("offboard" in s.lower() for s in texts)
    run(ap, 4.05, 8.9)
    assert ap.mode.name == "AUTO.LOITER"
    run(ap, 8.9, 9.2)
    assert ap.mode.name == "AUTO.LAND"


def test_px4_setpoints_streamed_at_2_hz_keep_offboard_alive():
    ap, vehicle, _ = make()
    airborne(ap, vehicle)
    setpoint(ap, 3.0)
    command(ap, 3.0, codec.MAV_CMD_DO_SET_MODE, 129, 6, 0)
    t = 3.0
    for _ in range(10):
        run(ap, t, t + 0.5)
        t += 0.5
        setpoint(ap, t, x=1.0)
    assert ap.mode.name == "OFFBOARD"
    assert vehicle.setpoints[-1][1][0] == 1.0


def test_ardupilot_guided_velocity_target_stops_after_guid_timeout_and_stays_guided():
    ap, vehicle, _ = make(ARDUPILOT)
    airborne(ap, vehicle)
    command(ap, 2.1, codec.MAV_CMD_DO_SET_MODE, 1, 4)
    setpoint(ap, 2.2, vx=1.0, mask=VEL_ONLY)
    run(ap, 2.2, 5.15)
    assert vehicle.setpoints[-1] is not None and vehicle.setpoints[-1][2][0] == 1.0
    texts = run(ap, 5.15, 5.25)
    # GUIDED_STOP: velocity and acceleration targets zeroed, the position target kept (ModeGuided).
    assert vehicle.setpoints[-1] is GUIDED_STOP
    assert ap.mode.name == "GUIDED" and any("timeout" in s.lower() for s in texts)


def test_ardupilot_guided_position_target_never_times_out():
    ap, vehicle, _ = make(ARDUPILOT)
    airborne(ap, vehicle)
    command(ap, 2.1, codec.MAV_CMD_DO_SET_MODE, 1, 4)
    setpoint(ap, 2.2, x=3.0, mask=IGNORE_ACC_YAWRATE | codec.POSITION_TARGET_TYPEMASK_VX_IGNORE
             | codec.POSITION_TARGET_TYPEMASK_VY_IGNORE | codec.POSITION_TARGET_TYPEMASK_VZ_IGNORE)
    run(ap, 2.2, 12.0, dt=0.05)
    assert vehicle.setpoints[-1][1][0] == 3.0 and ap.mode.name == "GUIDED"


def test_ardupilot_ignores_position_targets_outside_guided():
    ap, vehicle, _ = make(ARDUPILOT)
    airborne(ap, vehicle)
    n = len(vehicle.setpoints)
    setpoint(ap, 2.2, x=5.0)
    run(ap, 2.2, 2.5)
    assert all(sp is None or sp[1][0] != 5.0 for sp in vehicle.setpoints[n:])


def test_type_mask_bits_and_nan_fields_become_not_controlled():
    ap, vehicle, _ = make()
    airborne(ap, vehicle)
    mask = (codec.POSITION_TARGET_TYPEMASK_Z_IGNORE | codec.POSITION_TARGET_TYPEMASK_VX_IGNORE
            | codec.POSITION_TARGET_TYPEMASK_YAW_IGNORE)
    setpoint(ap, 3.0, x=1.0, y=math.nan, z=-9.0, vx=7.0, vy=0.5, mask=mask)
    command(ap, 3.0, codec.MAV_CMD_DO_SET_MODE, 129, 6, 0)
    run(ap, 3.0, 3.05)
    _, pos, vel, acc, yaw, yaw_rate = vehicle.setpoints[-1]
    assert pos[0] == 1.0 and math.isnan(pos[1]) and math.isnan(pos[2])
    assert math.isnan(vel[0]) and vel[1] == 0.5
    assert math.isnan(yaw) and yaw_rate == 0.0 and list(acc) == [0.0, 0.0, 0.0]


def test_local_offset_ned_setpoints_are_relative_to_the_current_position():
    ap, vehicle, _ = make()
    airborne(ap, vehicle)
    vehicle.p = np.array([1.0, 2.0, -3.0])
    setpoint(ap, 3.0, x=0.5, y=0.0, z=0.0, frame=codec.MAV_FRAME_LOCAL_OFFSET_NED)
    command(ap, 3.0, codec.MAV_CMD_DO_SET_MODE, 129, 6, 0)
    run(ap, 3.0, 3.05)
    assert list(vehicle.setpoints[-1][1]) == [1.5, 2.0, -3.0]


def test_commands_for_another_system_are_ignored_but_mavsdk_as_companion_1_195_is_answered():
    ap, _, _ = make()
    assert command(ap, 2.0, codec.MAV_CMD_COMPONENT_ARM_DISARM, 1, target=(7, 1)) is None
    assert command(ap, 2.0, codec.MAV_CMD_COMPONENT_ARM_DISARM, 1, target=(1, 42)) is None
    ack = command(ap, 2.0, codec.MAV_CMD_COMPONENT_ARM_DISARM, 1, sysid=1, compid=195)
    assert ack["result"] == ACCEPTED and (ack["target_system"], ack["target_component"]) == (1, 195)


def test_unknown_command_is_unsupported_and_nan_mode_is_denied_without_crashing():
    ap, _, _ = make()
    assert command(ap, 2.0, 31999)["result"] == UNSUPPORTED
    assert command(ap, 2.0, codec.MAV_CMD_DO_SET_MODE, math.nan, math.nan)["result"] == DENIED
    assert ap.mode.name == PX4.initial_mode


def test_disarm_in_the_air_is_refused_unless_forced():
    ap, vehicle, _ = make()
    airborne(ap, vehicle)
    assert command(ap, 3.0, codec.MAV_CMD_COMPONENT_ARM_DISARM, 0)["result"] == TEMP_REJECTED
    assert vehicle.armed
    assert command(ap, 3.0, codec.MAV_CMD_COMPONENT_ARM_DISARM, 0, 21196)["result"] == ACCEPTED
    assert not vehicle.armed


def test_px4_land_disarms_com_disarm_land_after_touchdown():
    ap, vehicle, _ = make()
    airborne(ap, vehicle)
    assert command(ap, 3.0, codec.MAV_CMD_NAV_LAND)["result"] == ACCEPTED
    run(ap, 3.0, 3.1)
    assert ap.state().landed_state == codec.MAV_LANDED_STATE_LANDING
    assert vehicle.setpoints[-1][2][2] == pytest.approx(ap.params["MPC_LAND_SPEED"])
    vehicle.on_ground, vehicle.p = True, np.zeros(3)
    run(ap, 3.1, 5.3)  # 0.3 s touchdown confirmation + 2 s COM_DISARM_LAND
    assert vehicle.armed
    run(ap, 5.3, 5.5)
    assert not vehicle.armed and ap.state().landed_state == codec.MAV_LANDED_STATE_ON_GROUND


def test_ardupilot_land_disarms_at_touchdown():
    ap, vehicle, _ = make(ARDUPILOT)
    airborne(ap, vehicle)
    command(ap, 3.0, codec.MAV_CMD_NAV_LAND)
    assert ap.mode.name == "LAND"
    vehicle.on_ground = True
    run(ap, 3.0, 3.4)
    assert not vehicle.armed


def test_set_mode_message_is_acked_like_the_real_stacks():
    ap, _, _ = make()
    replies = ap.handle(msg("SET_MODE", target_system=1, base_mode=1, custom_mode=PX4.spec("POSCTL").custom_mode), 2.0)
    assert replies[0].fields["command"] == codec.MAV_CMD_DO_SET_MODE and replies[0].fields["result"] == ACCEPTED
    ap2, _, _ = make(ARDUPILOT)
    replies = ap2.handle(msg("SET_MODE", target_system=1, base_mode=1, custom_mode=5), 2.0)
    assert replies[0].fields["command"] == 11 and ap2.mode.name == "LOITER"


def test_message_interval_and_request_message_reach_the_stream_scheduler():
    ap, _, streams = make()
    assert command(ap, 2.0, codec.MAV_CMD_SET_MESSAGE_INTERVAL, 30, 100000)["result"] == ACCEPTED
    assert streams.intervals[30] == 100000
    assert command(ap, 2.0, codec.MAV_CMD_SET_MESSAGE_INTERVAL, 9999, 1000)["result"] == UNSUPPORTED
    assert command(ap, 2.0, codec.MAV_CMD_REQUEST_MESSAGE, 148)["result"] == ACCEPTED
    assert command(ap, 2.0, codec.MAV_CMD_REQUEST_MESSAGE, 5)["result"] == UNSUPPORTED
    assert streams.requested == [148, 5]


def test_params_are_listed_read_and_set_and_unknown_names_change_nothing():
    ap, _, _ = make()
    listed = ap.handle(msg("PARAM_REQUEST_LIST", target_system=1, target_component=1), 0.0)
    assert len(listed) == len(ap.params) and listed[0].fields["param_count"] == len(ap.params)
    reply = ap.handle(msg("PARAM_SET", target_system=1, target_component=1, param_id="COM_OF_LOSS_T",
                          param_value=2.5, param_type=9), 0.0)
    assert reply[0].fields["param_value"] == 2.5 and ap.params["COM_OF_LOSS_T"] == 2.5
    before = dict(ap.params)
    assert ap.handle(msg("PARAM_SET", target_system=1, target_component=1, param_id="NOPE",
                         param_value=1.0, param_type=9), 0.0) == []
    ap.handle(msg("PARAM_SET", target_system=1, target_component=1, param_id="COM_OF_LOSS_T",
                  param_value=-1.0, param_type=9), 0.0)
    assert ap.params == before
    read = ap.handle(msg("PARAM_REQUEST_READ", target_system=1, target_component=1, param_id="",
                         param_index=0), 0.0)
    assert read[0].fields["param_id"] == sorted(ap.params)[0]


def test_timesync_requests_are_answered_with_simulated_nanoseconds():
    ap, _, _ = make()
    ap.update(3.0)
    reply = ap.handle(msg("TIMESYNC", tc1=0, ts1=12345), 3.0)
    assert reply[0].fields == {"tc1": 3_000_000_000, "ts1": 12345}
    assert ap.handle(msg("TIMESYNC", tc1=5, ts1=1), 3.0) == []


def test_bad_identity_or_ready_time_raise_autopilot_error():
    with pytest.raises(AutopilotError):
        make(sysid=0)
    with pytest.raises(AutopilotError):
        Autopilot(PX4, StandInVehicle(), sp_tuple, StandInStreams(), lambda *a: np.zeros(3), ready_after_s=-1.0)


def test_rtl_climbs_to_the_return_altitude_flies_home_and_lands():
    ap, vehicle, _ = make()
    airborne(ap, vehicle)
    ap.params["RTL_RETURN_ALT"] = 5.0
    vehicle.p = np.array([10.0, 0.0, -2.0])
    assert command(ap, 3.0, codec.MAV_CMD_NAV_RETURN_TO_LAUNCH)["result"] == ACCEPTED
    run(ap, 3.0, 3.1)
    assert list(vehicle.setpoints[-1][1]) == [10.0, 0.0, -5.0]
    vehicle.p = np.array([10.0, 0.0, -5.0])
    run(ap, 3.1, 3.3)
    assert list(vehicle.setpoints[-1][1]) == [0.0, 0.0, -5.0]
    vehicle.p = np.array([0.0, 0.0, -5.0])
    run(ap, 3.3, 3.5)
    assert ap.state().landed_state == codec.MAV_LANDED_STATE_LANDING
    assert vehicle.setpoints[-1][2][2] > 0.0  # descending
    vehicle.p, vehicle.on_ground = np.zeros(3), True
    run(ap, 3.5, 6.0)
    assert not vehicle.armed


def test_battery_drains_while_armed_and_is_reported_in_the_state():
    ap, vehicle, _ = make()
    airborne(ap, vehicle)
    before = ap.state().battery_remaining
    run(ap, 2.0, 62.0, dt=0.1)
    s = ap.state()
    # 0.4 A + 30 A * 0.5 thrust for a minute is ~257 mAh of 5000 mAh.
    assert s.battery_consumed_mah == pytest.approx(15.4 * 60.0 / 3.6, rel=0.02)
    assert before - s.battery_remaining == pytest.approx(s.battery_consumed_mah / 5000.0, rel=0.05)
    assert 14.0 < s.battery_voltage_v < 16.8


def test_global_int_setpoints_are_converted_to_local_ned_around_home():
    ap, vehicle, _ = make()
    airborne(ap, vehicle)
    mask = IGNORE_ACC_YAWRATE | codec.POSITION_TARGET_TYPEMASK_YAW_IGNORE
    fields = dict(time_boot_ms=0, target_system=1, target_component=1, type_mask=mask, lat_int=10_000_000,
                  lon_int=20_000_000, alt=5.0, vx=0.5, vy=0.0, vz=0.0, afx=0.0, afy=0.0, afz=0.0, yaw=0.0,
                  yaw_rate=0.0)
    ap.handle(msg("SET_POSITION_TARGET_GLOBAL_INT", coordinate_frame=codec.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
                  **fields), 3.0)
    command(ap, 3.0, codec.MAV_CMD_DO_SET_MODE, 129, 6, 0)
    run(ap, 3.0, 3.05)
    # The stand-in geodesy maps (lat, lon, alt AMSL) to (lat, lon, -alt); home is 100 m AMSL.
    assert list(vehicle.setpoints[-1][1]) == [1.0, 2.0, -105.0]
    assert vehicle.setpoints[-1][2][0] == 0.5
    n = len(vehicle.setpoints)
    ap.handle(msg("SET_POSITION_TARGET_GLOBAL_INT", coordinate_frame=codec.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT,
                  **fields), 3.1)
    run(ap, 3.05, 3.1)
    assert len(vehicle.setpoints) == n  # an unsupported frame changes nothing
