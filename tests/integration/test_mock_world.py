"""MockWorld in lock-step: pipes and loopback UDP, determinism, telemetry, car, faults, geodesy.

The client side packs and parses with pymavlink's generated dialect directly (not through
sitl_mock.codec), so a mistake in the mock's codec wrapper shows up here.
"""

from __future__ import annotations

import itertools
import math
import socket

import numpy as np
import pymap3d
import pytest
from pymavlink.dialects.v20 import ardupilotmega as mav

from sitl_mock.scenarios import make_scenario
from sitl_mock.telemetry import LocalTangent
from sitl_mock.transport import close_pipe, open_pipe_peer
from sitl_mock.world import DEFAULT_HOME, MockWorld, WorldError

_names = (f"w{i}" for i in itertools.count())


class Client:
    """A pymavlink-packed client on the other end of a pipe (or any endpoint-like object)."""

    def __init__(self, end) -> None:
        self.end = end
        self.mav = mav.MAVLink(None, srcSystem=255, srcComponent=190)
        self.mav.robust_parsing = True
        self.msgs: list = []
        self.raw: list[bytes] = []

    def send(self, msg) -> None:
        self.end.send(bytes(msg.pack(self.mav)))
        self.mav.seq = (self.mav.seq + 1) % 256

    def command(self, cmd: int, *p: float) -> None:
        p = list(p) + [0.0] * (7 - len(p))
        self.send(mav.MAVLink_command_long_message(1, 1, cmd, 0, *p))

    def setpoint(self, x, y, z, vx=0.0, vy=0.0, vz=0.0) -> None:
        mask = (mav.POSITION_TARGET_TYPEMASK_AX_IGNORE | mav.POSITION_TARGET_TYPEMASK_AY_IGNORE
                | mav.POSITION_TARGET_TYPEMASK_AZ_IGNORE | mav.POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE)
        self.send(mav.MAVLink_set_position_target_local_ned_message(
            0, 1, 1, mav.MAV_FRAME_LOCAL_NED, mask, x, y, z, vx, vy, vz, 0, 0, 0, 0.0, 0.0))

    def pump(self) -> list:
        new = []
        for d in self.end.receive():
            self.raw.append(d)
            new += [m for m in (self.mav.parse_buffer(d) or []) if m.get_type() != "BAD_DATA"]
        self.msgs += new
        return new

    def of(self, name: str, sysid: int = 1) -> list:
        return [m for m in self.msgs if m.get_type() == name and m.get_srcSystem() == sysid]

    def acks(self, cmd: int) -> list[int]:
        return [m.result for m in self.of("COMMAND_ACK") if m.command == cmd]


@pytest.fixture
def world_factory():
    made = []

    def _make(**kw):
        name = next(_names)
        kw.setdefault("scenario", make_scenario("circle", seed=0))
        kw.setdefault("vehicle_endpoint", f"pipe:{name}")
        kw.setdefault("ready_after_s", 0.5)
        w = MockWorld(**kw)
        made.append((w, name))
        return w, Client(open_pipe_peer(name))

    yield _make
    for w, name in made:
        w.close()
        close_pipe(name)


def _script(world, client, t_end: float, steps: dict) -> None:
    """Step in 20 ms ticks, calling steps[k](client) at tick k."""
    k = 0
    while world.t_s < t_end - 1e-9:
        if k in steps:
            steps[k](client)
        world.step_to(round(world.t_s + 0.02, 6))
        client.pump()
        k += 1


def test_same_seed_gives_the_same_bytes_and_another_seed_does_not(world_factory):
    def run(seed):
        w, c = world_factory(seed=seed, faults="rc-lab", scenario=make_scenario("random", seed=1))
        _script(w, c, 3.0, {30: lambda c: c.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1)})
        return c.raw

    a, b, other = run(3), run(3), run(4)
    assert len(a) > 500 and a == b
    assert a != other


def test_lock_step_flight_takes_off_enters_offboard_and_reaches_a_setpoint(world_factory):
    w, c = world_factory()
    steps = {30: lambda c: c.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1),
             31: lambda c: c.command(mav.MAV_CMD_NAV_TAKEOFF, *[math.nan] * 6, DEFAULT_HOME[2] + 3.0)}
    _script(w, c, 6.0, steps)
    assert c.acks(mav.MAV_CMD_COMPONENT_ARM_DISARM) == [mav.MAV_RESULT_ACCEPTED]
    assert c.acks(mav.MAV_CMD_NAV_TAKEOFF) == [mav.MAV_RESULT_ACCEPTED]
    assert abs(c.of("LOCAL_POSITION_NED")[-1].z + 3.0) < 0.15
    for k in range(150):  # 3 s of a 50 Hz stream toward (3, 1, -3)
        c.setpoint(3.0, 1.0, -3.0)
        if k == 0:
            c.command(mav.MAV_CMD_DO_SET_MODE, 1, 6, 0)
        w.step_to(round(w.t_s + 0.02, 6))
        c.pump()
    for _ in range(100):
        c.setpoint(3.0, 1.0, -3.0)
        w.step_to(round(w.t_s + 0.02, 6))
        c.pump()
    assert c.acks(mav.MAV_CMD_DO_SET_MODE) == [mav.MAV_RESULT_ACCEPTED]
    assert c.of("HEARTBEAT")[-1].custom_mode == 6 << 16
    truth = w.truth.arrays()
    # ENU truth: x East = NED y, y North = NED x.
    assert np.allclose(truth.quad_p_enu_m[-1], [1.0, 3.0, 3.0], atol=0.1)
    assert truth.t_s[-1] == pytest.approx(w.t_s)


def test_udpin_endpoint_replies_to_the_last_sender_over_loopback(world_factory):
    probe = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    probe.bind(("127.0.0.1", 0))
    port = probe.getsockname()[1]
    probe.close()
    w, _ = world_factory(vehicle_endpoint=f"udpin:127.0.0.1:{port}")
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", 0))
    sock.settimeout(2.0)
    try:
        client = mav.MAVLink(None, srcSystem=255, srcComponent=190)
        sock.sendto(bytes(mav.MAVLink_command_long_message(1, 1, mav.MAV_CMD_REQUEST_MESSAGE, 0,
                                                           mav.MAVLINK_MSG_ID_AUTOPILOT_VERSION, 0, 0, 0, 0, 0,
                                                           0).pack(client)), ("127.0.0.1", port))
        got = []
        for _ in range(200):
            w.step_to(w.t_s + 0.01)
            sock.setblocking(False)
            try:
                while True:
                    got += client.parse_buffer(sock.recv(65535)) or []
            except BlockingIOError:
                pass
            if any(m.get_type() == "AUTOPILOT_VERSION" for m in got):
                break
        kinds = {m.get_type() for m in got}
        assert {"COMMAND_ACK", "AUTOPILOT_VERSION", "HEARTBEAT"} <= kinds
        version = next(m for m in got if m.get_type() == "AUTOPILOT_VERSION")
        assert version.capabilities & mav.MAV_PROTOCOL_CAPABILITY_MAVLINK2
        assert version.capabilities & mav.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
    finally:
        sock.close()


def test_local_tangent_agrees_with_pymap3d_to_a_millimetre_over_a_kilometre():
    home = (47.397742, 8.545594, 488.0)
    tangent = LocalTangent(*home)
    rng = np.random.default_rng(0)
    for ned in rng.uniform([-1000, -1000, -100], [1000, 1000, 0], size=(50, 3)):
        lat, lon, alt = tangent.ned_to_geodetic(ned)
        ref = pymap3d.ned2geodetic(*ned, *home)
        back = pymap3d.geodetic2ned(lat, lon, alt, *home)
        assert np.allclose(back, ned, atol=1e-3)
        assert abs(alt - ref[2]) < 1e-3
        assert np.allclose(tangent.geodetic_to_ned(*ref), ned, atol=1e-3)


def test_global_position_and_home_match_local_position_through_independent_geodesy(world_factory):
    w, c = world_factory(start_airborne=True)
    _script(w, c, 2.0, {})
    locals_ = c.of("LOCAL_POSITION_NED")
    glob = c.of("GLOBAL_POSITION_INT")[-1]
    local = min(locals_, key=lambda m: abs(m.time_boot_ms - glob.time_boot_ms))
    assert abs(local.time_boot_ms - glob.time_boot_ms) <= 17
    ned = pymap3d.geodetic2ned(glob.lat * 1e-7, glob.lon * 1e-7, glob.alt * 1e-3, *DEFAULT_HOME)
    assert math.dist(ned, (local.x, local.y, local.z)) < 0.05
    assert glob.relative_alt == pytest.approx(-local.z * 1000.0, abs=60)
    home = c.of("HOME_POSITION")[-1]
    assert (home.latitude, home.longitude, home.altitude) == (473977420, 85455940, 488000)


def test_car_publishes_follow_target_and_global_position_from_its_own_system_id(world_factory):
    w, c = world_factory(car_sysid=7, car_rate_hz=20.0)
    _script(w, c, 3.0, {})
    follow = c.of("FOLLOW_TARGET", sysid=7)
    gpi = c.of("GLOBAL_POSITION_INT", sysid=7)
    assert 55 <= len(follow) <= 61 and len(gpi) == len(follow)
    assert c.of("HEARTBEAT", sysid=7)[0].type == mav.MAV_TYPE_GROUND_ROVER
    scenario = w.scenario
    for m in follow[-10:]:
        e, n, _ = pymap3d.geodetic2enu(m.lat * 1e-7, m.lon * 1e-7, m.alt, *DEFAULT_HOME)
        truth = scenario.car.state(m.timestamp / 1000.0)
        assert math.hypot(e - truth.p_enu_m[0], n - truth.p_enu_m[1]) < 5 * scenario.measurement.pos_noise_m + 0.03
        # FOLLOW_TARGET velocity is NED.
        assert m.vel[0] == pytest.approx(truth.v_enu_m_s[1], abs=5 * scenario.measurement.vel_noise_m_s + 0.01)


def test_separate_car_endpoint_keeps_car_messages_off_the_vehicle_link(world_factory):
    car_name = next(_names)
    w, c = world_factory(car_endpoint=f"pipe:{car_name}")
    car = Client(open_pipe_peer(car_name))
    _script(w, c, 1.0, {})
    car.pump()
    assert not any(m.get_srcSystem() == 2 for m in c.msgs)
    assert car.of("FOLLOW_TARGET", sysid=2) and not car.of("HEARTBEAT", sysid=1)
    close_pipe(car_name)


def test_set_message_interval_changes_disables_and_restores_a_stream(world_factory):
    w, c = world_factory()

    def rate(t0, t1):
        return sum(1 for m in c.of("ATTITUDE") if t0 < m.time_boot_ms / 1000.0 <= t1)

    _script(w, c, 1.0, {0: lambda c: c.command(mav.MAV_CMD_SET_MESSAGE_INTERVAL, mav.MAVLINK_MSG_ID_ATTITUDE, 100000)})
    assert 9 <= rate(0.0, 1.0) <= 11
    _script(w, c, 2.0, {0: lambda c: c.command(mav.MAV_CMD_SET_MESSAGE_INTERVAL, mav.MAVLINK_MSG_ID_ATTITUDE, -1)})
    assert rate(1.1, 2.0) == 0
    _script(w, c, 3.0, {0: lambda c: c.command(mav.MAV_CMD_SET_MESSAGE_INTERVAL, mav.MAVLINK_MSG_ID_ATTITUDE, 0)})
    assert 46 <= rate(2.05, 3.0) <= 49  # 50 Hz over 0.95 s
    assert c.acks(mav.MAV_CMD_SET_MESSAGE_INTERVAL) == [mav.MAV_RESULT_ACCEPTED] * 3


def test_malformed_and_unknown_frames_are_counted_and_the_world_keeps_answering(world_factory):
    w, c = world_factory()
    c.end.send(b"\x00\x01\x02 not mavlink")
    good = bytes(mav.MAVLink_command_long_message(1, 1, 520, 0, 1, 0, 0, 0, 0, 0, 0).pack(c.mav))
    bad_crc = bytearray(good)
    bad_crc[-1] ^= 0xFF
    c.end.send(bytes(bad_crc))
    c.end.send(bytes([0xFD, 1, 0, 0, 9, 255, 190]) + (61000).to_bytes(3, "little") + b"\x01\x00\x00")
    c.end.send(good[:7])  # truncated
    c.end.send(good)
    _script(w, c, 0.5, {})
    counters = w.counters
    assert counters.malformed >= 3 and counters.unknown == 1
    assert c.acks(520) == [mav.MAV_RESULT_ACCEPTED]
    assert c.of("AUTOPILOT_VERSION")


def test_rc_lab_faults_drop_about_five_percent_of_the_downlink(world_factory):
    w, c = world_factory(faults="rc-lab", seed=11)
    _script(w, c, 20.0, {})
    n = len(c.of("ATTITUDE"))
    assert 900 < n < 980  # 1000 sent at 50 Hz, 5 % lost (sd ~7)


def test_ardupilot_world_announces_ardupilot_and_starts_in_stabilize(world_factory):
    w, c = world_factory(autopilot="ardupilot", heartbeat_hz=4.0)
    _script(w, c, 1.0, {})
    hbs = c.of("HEARTBEAT")
    assert 4 <= len(hbs) <= 5
    assert hbs[-1].autopilot == mav.MAV_AUTOPILOT_ARDUPILOTMEGA and hbs[-1].custom_mode == 0
    assert hbs[-1].type == mav.MAV_TYPE_QUADROTOR


def test_bad_configuration_and_time_going_backwards_raise_world_error(world_factory):
    sc = make_scenario("circle")
    with pytest.raises(WorldError, match="ardupilot"):
        MockWorld(autopilot="betaflight", scenario=sc, vehicle_endpoint="pipe:x")
    with pytest.raises(WorldError, match="fault"):
        MockWorld(scenario=sc, vehicle_endpoint="pipe:x", faults="awful")
    with pytest.raises(WorldError, match="scheme"):
        MockWorld(scenario=sc, vehicle_endpoint="tcp:127.0.0.1:5760")
    with pytest.raises(WorldError, match="car_sysid"):
        MockWorld(scenario=sc, vehicle_endpoint="pipe:x", car_sysid=1)
    w, _ = world_factory()
    w.step_to(1.0)
    with pytest.raises(WorldError):
        w.step_to(0.5)
    assert w.t_s == 1.0


def test_the_default_world_is_stock_and_local_position_reports_the_estimate_not_the_truth(world_factory):
    w, c = world_factory(start_airborne=True, seed=5)
    assert w.setup.world == "stock" and w.setup.estimate == "mocap" and w.setup.tuning == "stock"
    _script(w, c, 2.0, {})
    lp = c.of("LOCAL_POSITION_NED")[-1]
    truth = w.vehicle.truth()
    est = w.vehicle.reported()
    reported = np.array([lp.x, lp.y, lp.z])
    # What went out is the estimate of its time (float32), not the truth; mocap: millimetres apart.
    off = float(np.linalg.norm(reported - truth.p_ned_m))
    assert 1e-4 < off < 0.05
    assert np.allclose(reported, est.p_ned_m, atol=0.01)


def test_the_stiff_world_reports_the_truth_over_an_ideal_link(world_factory):
    w, c = world_factory(start_airborne=True, world="stiff")
    assert w.setup.describe() == "world stiff: stiff tuning, truth estimate, ideal link, still air"
    _script(w, c, 1.0, {})
    lp = c.of("LOCAL_POSITION_NED")[-1]
    assert np.allclose([lp.x, lp.y, lp.z], w.vehicle.truth().p_ned_m, atol=1e-5)


def test_an_unknown_world_is_a_world_error(world_factory):
    with pytest.raises(WorldError, match="unknown world"):
        world_factory(world="realistic")


def test_truth_is_recorded_every_tick_or_every_truth_period_with_the_same_samples(world_factory):
    every, _ = world_factory()
    coarse, _ = world_factory(truth_period_s=0.02)
    for w in (every, coarse):
        w.step_to(1.0)
    a, b = every.truth.arrays(), coarse.truth.arrays()
    assert len(a.t_s) == 201 and len(b.t_s) == 51  # 5 ms ticks; 0, 0.02, ..., 1.0
    assert np.allclose(np.diff(b.t_s), 0.02)
    at = np.searchsorted(a.t_s, b.t_s - 1e-9)
    assert np.array_equal(a.quad_p_enu_m[at], b.quad_p_enu_m) and np.array_equal(a.car_p_enu_m[at], b.car_p_enu_m)
    with pytest.raises(WorldError, match="truth_period_s"):
        MockWorld(scenario=make_scenario("circle"), vehicle_endpoint="pipe:x", truth_period_s=-1.0)
