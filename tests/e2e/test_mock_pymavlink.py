"""Acceptance: a plain pymavlink script flies `chase mock` (both flavours), refusals, failsafes.

Each test starts `chase mock` as a process and talks MAVLink 2 over loopback UDP, with bounded
waits (issue 3, "Acceptance").
"""

from __future__ import annotations

import math
import os
import re
import subprocess
import sys
import time

import pytest

os.environ.setdefault("MAVLINK20", "1")

from pymavlink import mavutil  # noqa: E402

mavlink = None


class MavClient:
    """Listens on a free loopback UDP port; tracks the vehicle's latest state."""

    def __init__(self) -> None:
        os.environ["MAVLINK20"] = "1"
        self.m = mavutil.mavlink_connection("udpin:127.0.0.1:0", source_system=255, source_component=190,
                                            dialect="ardupilotmega")
        global mavlink
        mavlink = mavutil.mavlink
        self.port = self.m.port.getsockname()[1]
        self.hb = None
        self.hb_boot_s = None  # the mock's own clock (time_boot_ms) when the latest HEARTBEAT came
        self.boot_s = None  # the mock's clock, from the latest LOCAL_POSITION_NED
        self.pos = None
        self.sys_status = None
        self.acks: list = []
        self.texts: list[tuple[float, str]] = []
        self.seen: dict[tuple[int, str], int] = {}
        self.car_msgs = 0

    # -- receiving ---------------------------------------------------------------------------
    def pump(self, duration_s: float = 0.0) -> None:
        end = time.monotonic() + duration_s
        while True:
            msg = self.m.recv_match(blocking=duration_s > 0, timeout=max(0.0, min(0.02, end - time.monotonic())))
            if msg is None:
                if time.monotonic() >= end:
                    return
                continue
            kind = msg.get_type()
            src = msg.get_srcSystem()
            self.seen[(src, kind)] = self.seen.get((src, kind), 0) + 1
            if src == 2:
                self.car_msgs += 1
                continue
            if src != 1:
                continue
            if kind == "HEARTBEAT":
                self.hb, self.hb_boot_s = msg, self.boot_s
            elif kind == "LOCAL_POSITION_NED":
                self.pos = msg
                self.boot_s = msg.time_boot_ms / 1000.0
            elif kind == "SYS_STATUS":
                self.sys_status = msg
            elif kind == "COMMAND_ACK":
                self.acks.append(msg)
            elif kind == "STATUSTEXT":
                self.texts.append((self.boot_s, msg.text))

    def wait(self, cond, timeout_s: float, what: str):
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            self.pump(0.02)
            value = cond()
            if value:
                return value
        raise AssertionError(f"timed out after {timeout_s} s waiting for {what}")

    # -- state ------------------------------------------------------------------------------
    @property
    def armed(self) -> bool:
        return bool(self.hb and self.hb.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)

    @property
    def custom_mode(self) -> int | None:
        return None if self.hb is None else self.hb.custom_mode

    def ready(self) -> bool:
        s = self.sys_status
        return bool(s and s.onboard_control_sensors_health & mavlink.MAV_SYS_STATUS_PREARM_CHECK)

    # -- sending ----------------------------------------------------------------------------
    def command(self, command: int, *params: float, timeout_s: float = 3.0) -> int:
        p = list(params) + [0.0] * (7 - len(params))
        self.acks = [a for a in self.acks if a.command != command]
        self.m.mav.command_long_send(1, 1, command, 0, *p)
        ack = self.wait(lambda: next((a for a in self.acks if a.command == command), None), timeout_s,
                        f"COMMAND_ACK for {command}")
        self.acks.remove(ack)
        return ack.result

    def setpoint(self, x: float, y: float, z: float, vx: float = 0.0, vy: float = 0.0, vz: float = 0.0) -> None:
        mask = (mavlink.POSITION_TARGET_TYPEMASK_AX_IGNORE | mavlink.POSITION_TARGET_TYPEMASK_AY_IGNORE
                | mavlink.POSITION_TARGET_TYPEMASK_AZ_IGNORE | mavlink.POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE)
        self.m.mav.set_position_target_local_ned_send(0, 1, 1, mavlink.MAV_FRAME_LOCAL_NED, mask,
                                                      x, y, z, vx, vy, vz, 0.0, 0.0, 0.0, 0.0, 0.0)

    def velocity_setpoint(self, vx: float, vy: float, vz: float) -> None:
        mask = (mavlink.POSITION_TARGET_TYPEMASK_X_IGNORE | mavlink.POSITION_TARGET_TYPEMASK_Y_IGNORE
                | mavlink.POSITION_TARGET_TYPEMASK_Z_IGNORE | mavlink.POSITION_TARGET_TYPEMASK_AX_IGNORE
                | mavlink.POSITION_TARGET_TYPEMASK_AY_IGNORE | mavlink.POSITION_TARGET_TYPEMASK_AZ_IGNORE
                | mavlink.POSITION_TARGET_TYPEMASK_YAW_IGNORE | mavlink.POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE)
        self.m.mav.set_position_target_local_ned_send(0, 1, 1, mavlink.MAV_FRAME_LOCAL_NED, mask,
                                                      0.0, 0.0, 0.0, vx, vy, vz, 0.0, 0.0, 0.0, 0.0, 0.0)

    def fly_line(self, start, end, z: float, speed_m_s: float = 1.0, rate_hz: float = 20.0,
                 speedup: float = 1.0) -> None:
        """Stream position+velocity setpoints moving from start to end at speed (simulated m/s)."""
        dx, dy = end[0] - start[0], end[1] - start[1]
        dist = math.hypot(dx, dy)
        duration = dist / speed_m_s
        ux, uy = (dx / dist, dy / dist) if dist > 0 else (0.0, 0.0)
        t0 = time.monotonic()
        while True:
            s = min((time.monotonic() - t0) * speedup, duration)
            moving = s < duration
            v = speed_m_s if moving else 0.0
            self.setpoint(start[0] + ux * s * speed_m_s, start[1] + uy * s * speed_m_s, z, ux * v, uy * v, 0.0)
            self.pump(1.0 / rate_hz)
            if not moving:
                return

    def hold_until_near(self, x: float, y: float, z: float, tol_m: float, timeout_s: float) -> float:
        """Stream a fixed setpoint until the vehicle is within tol; returns the distance reached."""
        end = time.monotonic() + timeout_s
        best = math.inf
        while time.monotonic() < end:
            self.setpoint(x, y, z)
            self.pump(0.05)
            if self.pos is not None:
                d = math.dist((self.pos.x, self.pos.y, self.pos.z), (x, y, z))
                best = min(best, d)
                if d < tol_m and math.hypot(self.pos.vx, self.pos.vy) < 0.2:
                    return d
        return best

    def close(self) -> None:
        self.m.close()


pytestmark = pytest.mark.e2e

PX4_OFFBOARD = 6 << 16
PX4_LOITER = (4 << 16) | (3 << 24)
PX4_LAND = (4 << 16) | (6 << 24)
AP_GUIDED = 4
HOME_ALT_M = 488.0
ALT_M = 2.0
SPEEDUP = 3.0  # simulated seconds per wall second for the long flights


@pytest.fixture
def client():
    c = MavClient()
    yield c
    c.close()


def _connect(client, start_mock, autopilot, *extra):
    start_mock(client.port, *extra, autopilot=autopilot)
    client.wait(lambda: client.hb is not None, 10.0, "vehicle HEARTBEAT")
    client.wait(client.ready, 10.0, "SYS_STATUS prearm check healthy")


@pytest.mark.parametrize("autopilot", ["px4", "ardupilot"])
def test_pymavlink_script_arms_takes_off_flies_a_square_in_offboard_and_lands(client, start_mock, autopilot):
    # Faster than real time keeps the suite short; the 20 Hz stream is still ~7 Hz simulated.
    _connect(client, start_mock, autopilot, "--speedup", str(SPEEDUP))
    hb = client.hb
    assert hb.type == mavlink.MAV_TYPE_QUADROTOR
    assert hb.autopilot == (mavlink.MAV_AUTOPILOT_PX4 if autopilot == "px4" else mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA)
    if autopilot == "ardupilot":
        assert client.command(mavlink.MAV_CMD_DO_SET_MODE, 1, AP_GUIDED) == mavlink.MAV_RESULT_ACCEPTED
    assert client.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1) == mavlink.MAV_RESULT_ACCEPTED
    client.wait(lambda: client.armed, 3.0, "armed in HEARTBEAT")
    takeoff_alt = HOME_ALT_M + ALT_M if autopilot == "px4" else ALT_M  # PX4: AMSL, ArduPilot: relative
    assert client.command(mavlink.MAV_CMD_NAV_TAKEOFF, *([math.nan] * 6 if autopilot == "px4" else [0] * 6),
                          takeoff_alt) == mavlink.MAV_RESULT_ACCEPTED
    client.wait(lambda: client.pos is not None and abs(client.pos.z + ALT_M) < 0.2 and abs(client.pos.vz) < 0.2,
                15.0, "takeoff to 2 m")
    # Pre-stream setpoints at the current position, then switch (offboard needs them).
    here = (client.pos.x, client.pos.y)
    t_end = time.monotonic() + 0.6
    while time.monotonic() < t_end:
        client.setpoint(here[0], here[1], -ALT_M)
        client.pump(0.05)
    if autopilot == "px4":
        client.setpoint(here[0], here[1], -ALT_M)
        assert client.command(mavlink.MAV_CMD_DO_SET_MODE, 129, 6, 0) == mavlink.MAV_RESULT_ACCEPTED
        client.wait(lambda: client.custom_mode == PX4_OFFBOARD, 2.0, "OFFBOARD in HEARTBEAT")
    else:
        assert client.custom_mode == AP_GUIDED
    corners = [(here[0] + 2.0, here[1]), (here[0] + 2.0, here[1] + 2.0), (here[0], here[1] + 2.0), here]
    prev = here
    errors = []
    for corner in corners:
        client.fly_line(prev, corner, -ALT_M, speed_m_s=1.0, speedup=SPEEDUP)
        errors.append(client.hold_until_near(corner[0], corner[1], -ALT_M, 0.2, 6.0))
        prev = corner
    assert max(errors) < 0.2, errors
    assert client.command(mavlink.MAV_CMD_NAV_LAND) == mavlink.MAV_RESULT_ACCEPTED
    client.wait(lambda: not client.armed, 20.0, "auto-disarm after landing")
    assert client.pos.z > -0.1
    assert client.car_msgs > 0  # the car shares the endpoint


def test_px4_refuses_arming_before_ready_takeoff_while_disarmed_and_offboard_without_setpoints(client, start_mock):
    start_mock(client.port, "--ready-after", "60", autopilot="px4")
    client.wait(lambda: client.hb is not None and client.sys_status is not None, 10.0, "HEARTBEAT and SYS_STATUS")
    assert not client.ready()
    assert client.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1) == mavlink.MAV_RESULT_TEMPORARILY_REJECTED
    assert client.command(mavlink.MAV_CMD_NAV_TAKEOFF, *[math.nan] * 7) == mavlink.MAV_RESULT_DENIED
    assert client.command(mavlink.MAV_CMD_DO_SET_MODE, 1, 6, 0) == mavlink.MAV_RESULT_TEMPORARILY_REJECTED
    assert client.command(31999) == mavlink.MAV_RESULT_UNSUPPORTED
    client.pump(0.5)
    assert not client.armed and client.custom_mode != PX4_OFFBOARD


def test_ardupilot_refuses_takeoff_while_disarmed_and_arming_without_gps_fix(client, start_mock):
    _connect(client, start_mock, "ardupilot")
    assert client.command(mavlink.MAV_CMD_DO_SET_MODE, 1, AP_GUIDED) == mavlink.MAV_RESULT_ACCEPTED
    assert client.command(mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 2.0) == mavlink.MAV_RESULT_FAILED
    client.m.mav.param_set_send(1, 1, b"SIM_GPS_DISABLE", 1.0, mavlink.MAV_PARAM_TYPE_REAL32)
    client.wait(lambda: not client.ready(), 3.0, "prearm check unhealthy without GPS")
    assert client.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1) == mavlink.MAV_RESULT_FAILED


def test_px4_offboard_setpoint_loss_falls_back_to_hold_after_com_of_loss_t(client, start_mock):
    _connect(client, start_mock, "px4", "--start-airborne")
    client.setpoint(0.0, 0.0, -2.0)  # one setpoint is enough to enter, as MAVSDK does
    assert client.command(mavlink.MAV_CMD_DO_SET_MODE, 129, 6, 0) == mavlink.MAV_RESULT_ACCEPTED
    client.setpoint(0.0, 0.0, -2.0)
    client.pump(0.0)
    t_stop = client.boot_s  # on the mock's own clock: a loaded machine slows both ends alike
    client.wait(lambda: client.custom_mode == PX4_OFFBOARD, 2.0, "OFFBOARD")
    client.wait(lambda: client.custom_mode == PX4_LOITER, 4.0, "failsafe to AUTO.LOITER")
    loss_to_hold_s = client.hb_boot_s - t_stop
    # COM_OF_LOSS_T = 1 s, seen through a 5 Hz heartbeat (0.2 s) and the telemetry period.
    assert 0.9 <= loss_to_hold_s <= 1.6, loss_to_hold_s
    assert any("offboard" in text.lower() for _, text in client.texts)
    assert client.armed


def test_ardupilot_guided_velocity_target_timeout_stops_the_vehicle_after_guid_timeout(client, start_mock):
    _connect(client, start_mock, "ardupilot", "--start-airborne")
    assert client.command(mavlink.MAV_CMD_DO_SET_MODE, 1, AP_GUIDED) == mavlink.MAV_RESULT_ACCEPTED
    client.wait(lambda: client.custom_mode == AP_GUIDED, 2.0, "GUIDED")
    t_last = time.monotonic()
    while time.monotonic() - t_last < 1.0:
        client.velocity_setpoint(1.0, 0.0, 0.0)
        client.pump(0.05)
    t_last = client.boot_s  # on the mock's own clock, as the STATUSTEXT times below
    client.pump(2.0)
    assert client.pos.vx > 0.5  # still flying the last target inside GUID_TIMEOUT (3 s)
    t_text = client.wait(lambda: next((t for t, s in client.texts if "timeout" in s.lower()), None), 3.0,
                         "GUIDED timeout STATUSTEXT")
    assert 2.8 <= t_text - t_last <= 3.6, t_text - t_last
    client.pump(2.5)
    assert math.hypot(client.pos.vx, client.pos.vy) < 0.2
    assert client.custom_mode == AP_GUIDED  # ArduCopter stays in GUIDED and just stops


def test_mock_counts_garbage_and_unknown_frames_and_keeps_answering(client, start_mock):
    _connect(client, start_mock, "px4")
    mock = start_mock.processes[-1]
    addr = next(iter(client.m.clients))
    client.m.port.sendto(b"\xfd\x09garbage-bytes-that-are-not-mavlink", addr)
    client.m.port.sendto(b"\x00" * 40, addr)
    # A well-formed MAVLink 2 frame with a message id no dialect defines (60000).
    client.m.port.sendto(bytes([0xFD, 1, 0, 0, 7, 255, 190]) + (60000).to_bytes(3, "little") + b"\x2a\x00\x00", addr)
    assert client.command(mavlink.MAV_CMD_REQUEST_MESSAGE, mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION) == \
        mavlink.MAV_RESULT_ACCEPTED
    client.wait(lambda: client.seen.get((1, "AUTOPILOT_VERSION")), 2.0, "AUTOPILOT_VERSION")
    assert mock.stop() == 0
    summary = mock.stderr_text()
    malformed = int(re.search(r"\((\d+) malformed", summary).group(1))
    unknown = int(re.search(r"(\d+) unknown\)", summary).group(1))
    assert malformed >= 2 and unknown == 1, summary


def test_car_only_mock_publishes_the_car_and_no_vehicle_and_exits_cleanly_on_sigterm(client, start_mock):
    mock = start_mock(0, "--car-only", "--car", f"udpout:127.0.0.1:{client.port}")
    client.wait(lambda: client.seen.get((2, "FOLLOW_TARGET"), 0) >= 5, 5.0, "car FOLLOW_TARGET")
    assert client.seen.get((2, "GLOBAL_POSITION_INT"), 0) >= 4
    assert not any(src == 1 for src, _ in client.seen)
    assert "car" in mock.up_line
    assert mock.stop() == 0


@pytest.mark.cpu_only  # a process start and its exit code: no vehicle
@pytest.mark.parametrize("args, word", [
    (["--faults", "awful"], "awful"),
    (["--autopilot", "inav"], "inav"),
    (["--home", "47.1,8.5"], "--home"),
    (["--vehicle", "serial:/dev/null"], "scheme"),
    (["--speedup", "0"], "--speedup"),
])
def test_bad_mock_options_exit_2_with_one_line(args, word):
    proc = subprocess.run([sys.executable, "-m", "companion.cli", "mock", *args], capture_output=True, text=True,
                          timeout=20)
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and word in lines[0], proc.stderr
    assert proc.stdout == ""
