"""The pymavlink adapter through UDP loopback against sitl_mock's MockWorld, in lock-step.

The SimClock's ticker is ``world.step_to``: every wait in the adapter advances simulated time
and steps the mock, so a whole flight (ready, arm, takeoff, offboard, setpoints, land) runs
deterministically in a few seconds of CPU, both autopilot flavours, and the MAVLink car source
receives the mock's car on the same link.
"""

import math

import numpy as np
import pytest

from companion.clock import SimClock
from link.config import LinkConfig
from link.connection import MavlinkConnection
from link.mavlink_autopilot import MavlinkAutopilot
from link.ports import Flavour, LandedState, SetpointEnu
from link.target_sources import MavlinkCarSource, TlogTargetSource
from sitl_mock.scenarios import make_scenario
from sitl_mock.world import MockWorld

from support import free_udp_port


@pytest.fixture(params=["px4", "ardupilot"])
def rig(request, tmp_path):
    port = free_udp_port()
    clock = SimClock(tick_s=0.005)
    config = LinkConfig(connect=f"udpin:127.0.0.1:{port}", command_timeout_s=0.5, command_retries=2)
    conn = MavlinkConnection(config.connect, clock, sysid=1, compid=config.own_compid,
                             tlog_path=tmp_path / "flight.tlog", unix_time_s=1.7e9)
    # The link tests count frames sent against frames received at a given instant: the stiff
    # world's ideal link (with the stock world's 3 ms latency a few frames are still in flight).
    world = MockWorld(autopilot=request.param, scenario=make_scenario("circle", seed=3), seed=3,
                      vehicle_endpoint=f"udpout:127.0.0.1:{port}", world="stiff")
    clock.add_ticker(world.step_to)
    ap = MavlinkAutopilot(config, clock, connection=conn)
    car = MavlinkCarSource(conn, config.target_sysid, config.target_compid, origin_fn=lambda: ap.origin)
    yield request.param, clock, world, ap, car
    ap.close()
    world.close()


def _run(clock, ap, duration_s, step=None, dt=0.02):
    end = clock.now() + duration_s
    while clock.now() < end:
        if step is not None:
            step()
        clock.sleep(dt)
        ap.poll()


def _until(clock, ap, predicate, timeout_s):
    end = clock.now() + timeout_s
    while not predicate():
        assert clock.now() < end, "condition not reached in simulated time"
        clock.sleep(0.02)
        ap.poll()


def test_full_flight_against_the_mock_in_lock_step(rig):
    flavour, clock, world, ap, car = rig
    ap.wait_ready(timeout_s=15.0)
    assert ap.flavour is Flavour(flavour)
    ap.arm()
    assert ap.armed
    ap.takeoff(2.0)
    _until(clock, ap, lambda: ap.telemetry().position_enu_m[2] > 1.8, 15.0)
    ap.start_offboard()
    assert ap.telemetry().in_control
    target = np.array([1.5, -1.0, 2.5])
    _run(clock, ap, 6.0, step=lambda: ap.send_setpoint(SetpointEnu(0.0, position_m=target, velocity_m_s=np.zeros(3))))
    tel = ap.telemetry()
    assert np.linalg.norm(tel.position_enu_m - target) < 0.3  # the mock flew where we told it, in ENU
    assert tel.landed_state is LandedState.IN_AIR and not tel.operator_took_over
    assert abs(tel.tilt[0]) < 0.2 and abs(tel.tilt[2]) < 0.2
    assert math.isfinite(tel.link_latency_s) and tel.link_latency_s < 0.05
    ap.land()
    _until(clock, ap, lambda: not ap.armed, 30.0)
    assert ap.telemetry().position_enu_m[2] < 0.2
    assert ap.conn.decoder.dropped.total() == 0 and ap.conn.codec.stats.bad_data == 0


def test_mavlink_car_source_receives_the_mock_car_in_the_vehicle_frame(rig):
    flavour, clock, world, ap, car = rig
    ap.wait_ready(timeout_s=15.0)
    _run(clock, ap, 3.0)
    obs = car.drain()
    assert len(obs) > 10
    last = obs[-1]
    truth = world.scenario.car.state(last.t_sender_s if math.isfinite(last.t_sender_s) else last.t_s)
    # position agrees with the mock's truth at the sender's timestamp to noise level
    assert np.linalg.norm(last.position_enu_m[:2] - np.asarray(truth.p_enu_m)[:2]) < 0.1
    assert all(b.t_arrival_s >= a.t_arrival_s for a, b in zip(obs, obs[1:]))
    assert car.latest() is last


def test_the_recorded_tlog_replays_the_car_where_the_live_source_saw_it(rig, tmp_path):
    flavour, clock, world, ap, car = rig
    ap.wait_ready(timeout_s=15.0)
    _run(clock, ap, 2.0)
    live = car.drain()
    ap.conn.close()
    replay = TlogTargetSource(tmp_path / "flight.tlog", SimClock(tick_s=0.01), sysid=2, compid=1)
    assert replay.origin is not None  # from the vehicle's HOME_POSITION / GPS_GLOBAL_ORIGIN in the log
    replay.clock.sleep(5.0)
    replayed = replay.drain()
    assert len(replayed) == len(live)
    assert max(np.linalg.norm(a.position_enu_m - b.position_enu_m) for a, b in zip(live, replayed)) < 1e-3


# --------------------------------------------------------------------------- hostile senders (issue 8)
class _Attacker:
    """Strangers on loopback: 0xFD-only and truncated MAVLink 2 datagrams, and a port flood."""

    def __init__(self, port):
        import socket

        from pymavlink.dialects.v20 import common

        self._socket = socket
        self.dest = ("127.0.0.1", port)
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        spoof = common.MAVLink(None, srcSystem=1, srcComponent=1)  # claims to be the autopilot
        self.frame = bytes(spoof.local_position_ned_encode(0, 50.0, 50.0, -10.0, 0.0, 0.0, 0.0).pack(spoof))
        flood = common.MAVLink(None, srcSystem=77, srcComponent=1)
        self.heartbeat = bytes(flood.heartbeat_encode(6, 8, 0, 0, 4).pack(flood))
        self.sent = 0
        self.flood_ports = 0

    def garbage(self, k):
        """0xFD alone, then every truncation length of a valid frame, in turn."""
        for _ in range(k):
            n = self.sent % len(self.frame)
            self.sock.sendto(b"\xfd" if n == 0 else self.frame[:n], self.dest)
            self.sent += 1

    def flood(self, k):
        """k HEARTBEATs, each from a new source port."""
        for _ in range(k):
            s = self._socket.socket(self._socket.AF_INET, self._socket.SOCK_DGRAM)
            s.bind(("127.0.0.1", 0))
            s.sendto(self.heartbeat, self.dest)
            s.close()
            self.flood_ports += 1

    def close(self):
        self.sock.close()


def _px4_rig(port):
    clock = SimClock(tick_s=0.005)
    config = LinkConfig(connect=f"udpin:127.0.0.1:{port}", command_timeout_s=0.5, command_retries=2)
    conn = MavlinkConnection(config.connect, clock, sysid=1, compid=config.own_compid, unix_time_s=1.7e9)
    world = MockWorld(autopilot="px4", scenario=make_scenario("circle", seed=3), seed=3,
                      vehicle_endpoint=f"udpout:127.0.0.1:{port}", start_airborne=True,
                      world="stiff")  # counts every frame: the ideal link (see the rig fixture)
    setpoints = []
    handle = world.autopilot.handle

    def counting(msg, t):  # what the mock's autopilot receives, counted at the autopilot
        if msg.name == "SET_POSITION_TARGET_LOCAL_NED":
            setpoints.append(t)
        return handle(msg, t)

    world.autopilot.handle = counting
    return clock, conn, world, MavlinkAutopilot(config, clock, connection=conn), setpoints


def _fly_offboard(clock, ap, seconds):
    ap.wait_ready(timeout_s=15.0)  # the mock starts hovering, armed, in its hold mode
    ap.start_offboard()
    target = np.array([1.0, 1.0, 2.5])
    _run(clock, ap, seconds, step=lambda: ap.send_setpoint(SetpointEnu(0.0, position_m=target, velocity_m_s=np.zeros(3))))
def test_stray_markers_and_truncated_frames_at_a_high_rate_lose_no_autopilot_frame():
    port = free_udp_port()
    clock, conn, world, ap, _ = _px4_rig(port)
    attacker = _Attacker(port)
    clock.add_ticker(lambda t: (attacker.garbage(2), world.step_to(t)))  # 2 per 5 ms tick: 400 Hz
    try:
        _fly_offboard(clock, ap, 2.0)
        for _ in range(5):
            ap.poll()
        tel = ap.telemetry()
        assert tel.in_control and not tel.operator_took_over and clock.now() - tel.t_heartbeat_s < 1.5
        # every frame the mock sent arrived and parsed: none eaten by the strangers' bytes
        # (the car's frames, which nobody here listens to, are counted as ignored from the header)
        assert conn.codec.stats.packets_in + conn.ignored_count == world.counters.messages_out
        assert conn.stats.strangers_dropped == 0
        assert attacker.sent > 800 and conn.codec.stats.rejected["truncated"] == attacker.sent
        assert world.counters.malformed == 0 and conn.stats.foreign_source.total() == 0
    finally:
        attacker.close()
        ap.close()
        world.close()


def test_a_ten_thousand_port_flood_changes_neither_the_setpoints_nor_whom_we_send_to():
    port = free_udp_port()
    clock, conn, world, ap, setpoints = _px4_rig(port)
    attacker = _Attacker(port)
    clock.add_ticker(world.step_to)
    sent = []
    try:
        ap.wait_ready(timeout_s=15.0)
        ap.start_offboard()
        n0 = len(setpoints)
        target = np.array([1.0, 1.0, 2.5])

        def step():  # 10 000 sender ports over 2 s of offboard flight: 100 per 20 ms setpoint period
            attacker.flood(100)
            ap.send_setpoint(SetpointEnu(0.0, position_m=target, velocity_m_s=np.zeros(3)))
            sent.append(clock.now())

        _run(clock, ap, 2.0, step=step)
        for _ in range(3):
            ap.poll()
        assert attacker.flood_ports == 10_000
        assert len(setpoints) - n0 == len(sent) == 100  # every setpoint reached the autopilot
        # each packet we sent went to exactly one address, the autopilot's: none to the 10 000
        # (the first heartbeat went before anyone had spoken: nowhere)
        assert conn.transport.datagrams_out + conn.transport.dropped_no_peer == conn.codec.stats.packets_out
        assert conn.transport.dropped_no_peer == 1
        assert conn.stats.locked_peer == f"127.0.0.1:{world.vehicle_endpoint.local_address[1]}"
        st = conn.stats  # bounded table; every flood datagram parsed within the budget or dropped unread
        assert len(conn.peers) <= 8 and st.peers_seen + st.strangers_dropped >= 9_900
        assert ap.telemetry().in_control
    finally:
        attacker.close()
        ap.close()
        world.close()


def test_after_the_mock_autopilot_reboots_the_streams_it_stopped_stay_stopped(rig):
    # The mock's reboot fault: silent for 2 s, then time_boot from zero and its default streams
    # (ATTITUDE_QUATERNION at 50 Hz, LOCAL_POSITION_NED at 30 Hz, ...): the companion sees the
    # restart and applies link.stream_rates_hz again (issue 9).
    from sitl_mock.faults import Fault

    _, clock, world, ap, _ = rig
    ap.wait_ready(timeout_s=15.0)
    _run(clock, ap, 3.0)
    wanted = dict(ap.config.stream_rates_hz)

    def rates():
        return {name: world.streams.interval_s(name) for name in wanted}

    def datagrams_per_s():
        n0 = ap.conn.stats.datagrams_in
        _run(clock, ap, 2.0)
        return (ap.conn.stats.datagrams_in - n0) / 2.0

    assert rates()["ATTITUDE_QUATERNION"] is None and rates()["LOCAL_POSITION_NED"] == pytest.approx(0.02)
    steady = datagrams_per_s()
    world.schedule(Fault("reboot", clock.now() + 0.5, 2.0))
    _run(clock, ap, 3.6)
    assert ap.autopilot_restarts == 1
    for name, hz in wanted.items():
        got = rates()[name]
        assert (got is None) if hz <= 0 else got == pytest.approx(1.0 / hz), name
    assert datagrams_per_s() == pytest.approx(steady, rel=0.05)
    assert ap.autopilot_restarts == 1
