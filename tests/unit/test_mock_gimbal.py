"""sitl_mock/gimbal.py: the mock's gimbal device, alone and behind the mock autopilot, over MAVLink bytes."""

from __future__ import annotations

import math

import pytest

from link.codec import Codec
from link.gimbal import PitchYaw, pitchyaw_args
from sitl_mock.codec import Codec as MockCodec
from sitl_mock.codec import Incoming
from sitl_mock.gimbal import GimbalDevice, GimbalLimits


def _cmd(pitch, yaw, flags=16, device=0, target=(1, 1)):
    return Incoming("GIMBAL_MANAGER_SET_PITCHYAW", 287, 1, 191, {
        "target_system": target[0], "target_component": target[1], "flags": flags, "gimbal_device_id": device,
        "pitch": pitch, "yaw": yaw, "pitch_rate": math.nan, "yaw_rate": math.nan})


def _run(g, t0, t1, yaw_ned=0.0, dt=0.005):
    out = []
    t = t0
    while t < t1 - 1e-12:
        t += dt
        out += g.update(t, yaw_ned)
    return out


def test_the_gimbal_moves_no_faster_than_its_rate_limit_and_settles_on_target():
    g = GimbalDevice(GimbalLimits(rate_max_rad_s=math.radians(90.0)))
    g.update(0.0, 0.0)
    g.handle(_cmd(math.radians(-60.0), 0.0), 0.0)
    _run(g, 0.0, 0.5)
    assert math.degrees(g.pitch_rad) == pytest.approx(-45.0, abs=0.5)  # 90 deg/s for 0.5 s
    _run(g, 0.5, 2.0)
    assert math.degrees(g.pitch_rad) == pytest.approx(-60.0, abs=1e-6)


def test_an_earth_frame_yaw_is_held_while_the_vehicle_turns_under_it():
    g = GimbalDevice()
    g.update(0.0, 0.0)
    g.handle(_cmd(0.0, math.radians(30.0), flags=16), 0.0)
    _run(g, 0.0, 2.0, yaw_ned=0.0)
    _run(g, 2.0, 4.0, yaw_ned=math.radians(20.0))
    n, e, _ = g.camera_axis_ned(math.radians(20.0))
    assert math.degrees(math.atan2(e, n)) == pytest.approx(30.0, abs=1e-3)
    assert math.degrees(g.yaw_rel_rad) == pytest.approx(10.0, abs=1e-3)


def test_a_vehicle_frame_yaw_follows_the_nose_and_the_yaw_stops_at_its_limit():
    g = GimbalDevice()
    g.update(0.0, 0.0)
    g.handle(_cmd(0.0, math.radians(10.0), flags=0), 0.0)
    _run(g, 0.0, 2.0, yaw_ned=math.radians(50.0))
    assert math.degrees(g.yaw_rel_rad) == pytest.approx(10.0, abs=1e-3)
    g.handle(_cmd(0.0, math.radians(179.0), flags=0), 2.0)
    _run(g, 2.0, 6.0, yaw_ned=math.radians(50.0))
    assert math.degrees(g.yaw_rel_rad) == pytest.approx(160.0, abs=1e-3)


def test_pitch_beyond_the_range_is_clamped_and_nan_leaves_an_axis_alone():
    g = GimbalDevice()
    g.update(0.0, 0.0)
    g.handle(_cmd(math.radians(80.0), math.nan), 0.0)
    _run(g, 0.0, 3.0)
    assert math.degrees(g.pitch_rad) == pytest.approx(30.0, abs=1e-6)
    assert g.yaw_rel_rad == 0.0


def test_commands_for_someone_else_are_ignored():
    g = GimbalDevice()
    g.update(0.0, 0.0)
    for msg in (_cmd(-1.0, 0.0, target=(2, 1)), _cmd(-1.0, 0.0, target=(1, 50)), _cmd(-1.0, 0.0, device=99)):
        g.handle(msg, 0.0)
    _run(g, 0.0, 1.0)
    assert g.pitch_rad == 0.0 and g.commands == 0


def test_status_at_its_rate_and_information_with_the_limits():
    g = GimbalDevice()
    out = _run(g, 0.0, 1.0)
    status = [m for m in out if m.name == "GIMBAL_DEVICE_ATTITUDE_STATUS"]
    info = [m for m in out if m.name == "GIMBAL_MANAGER_INFORMATION"]
    assert 19 <= len(status) <= 21 and len(info) == 1
    assert info[0].fields["pitch_min"] == pytest.approx(math.radians(-90.0))


@pytest.mark.parametrize("dialect", ["common", "ardupilotmega"])
def test_over_mavlink_bytes_the_commanded_attitude_comes_back_in_the_status(dialect):
    """Companion codec -> mock codec -> device -> mock codec -> companion codec (both flavours' dialects)."""
    from test_mock_autopilot import StandInStreams, StandInVehicle, sp_tuple

    from sitl_mock.autopilot import Autopilot
    from sitl_mock.modes import ARDUPILOT, PX4

    ap = Autopilot(PX4 if dialect == "common" else ARDUPILOT, StandInVehicle(), sp_tuple, StandInStreams(),
                   lambda lat, lon, alt: None)
    companion, mock = Codec(1, 191), MockCodec(1, 1, dialect)
    data = companion.encode("GIMBAL_MANAGER_SET_PITCHYAW", *pitchyaw_args(1, 1, PitchYaw(-0.4, 0.8)))
    (msg,) = mock.decode(data).messages
    assert ap.handles(msg.name)
    ap.handle(msg, 0.0)
    out = []
    for i in range(1, 401):
        out += ap.update(i * 0.005)
    status = [m for m in out if m.name == "GIMBAL_DEVICE_ATTITUDE_STATUS"][-1]
    (back,) = companion.parse(mock.encode(status.name, **dict(status.fields)))
    w, x, y, z = back.q
    pitch = math.asin(2 * (w * y - z * x))
    yaw_rel = math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    assert pitch == pytest.approx(-0.4, abs=1e-5)
    assert back.delta_yaw + yaw_rel == pytest.approx(0.8, abs=1e-5)  # earth-frame yaw = delta_yaw + yaw(q)


def test_a_set_attitude_quaternion_and_the_pitchyaw_command_aim_the_gimbal_as_set_pitchyaw_does():
    # MAVSDK's set_angles streams GIMBAL_MANAGER_SET_ATTITUDE (ZYX quaternion, YAW_LOCK: earth
    # frame); MAV_CMD_DO_GIMBAL_MANAGER_PITCHYAW is the acknowledged form (degrees).
    import math

    from sitl_mock.codec import Incoming
    from sitl_mock.gimbal import GimbalDevice

    pitch, yaw = math.radians(-20.0), math.radians(60.0)
    cy, sy, cp, sp = math.cos(yaw / 2), math.sin(yaw / 2), math.cos(pitch / 2), math.sin(pitch / 2)
    q = [cy * cp, -sy * sp, cy * sp, sy * cp]
    g = GimbalDevice()
    assert g.handles("GIMBAL_MANAGER_SET_ATTITUDE")
    g.handle(Incoming("GIMBAL_MANAGER_SET_ATTITUDE", 282, 1, 191, {"target_system": 1, "target_component": 1,
                                                                    "flags": 16, "gimbal_device_id": 0, "q": q}), 0.0)
    for k in range(100):
        g.update(0.01 * k, 0.0)
    assert math.isclose(g.pitch_rad, pitch, abs_tol=1e-6) and math.isclose(g.yaw_rel_rad, yaw, abs_tol=1e-6)
    g.command(math.radians(10.0), math.radians(-45.0), 16, 0)
    for k in range(100, 300):
        g.update(0.01 * k, math.radians(10.0))  # earth-frame yaw held while the vehicle turns
    assert math.isclose(g.pitch_rad, math.radians(10.0), abs_tol=1e-6)
    assert math.isclose(g.yaw_rel_rad, math.radians(-55.0), abs_tol=1e-6)
    g.command(0.0, 0.0, 16, 5)  # another device's: ignored
    g.update(3.1, math.radians(10.0))
    assert math.isclose(g.pitch_rad, math.radians(10.0), abs_tol=1e-6)
