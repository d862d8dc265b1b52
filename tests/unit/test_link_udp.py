"""The UDP link against strangers on real loopback sockets (issue 8, blocker 2 and "second instance").

No sleeps: loopback delivery is waited for with select() on the receiving socket, and the
companion's clock is simulated.
"""

import math
import select
import socket

import pytest
from pymavlink.dialects.v20 import common

from companion.clock import SimClock
from link.config import LinkConfig
from link.connection import MavlinkConnection, PortInUse, open_transport
from link.mavlink_autopilot import MavlinkAutopilot
from link.peers import MAX_PEERS, RELOCK_AFTER_S

from support import free_udp_port


class Peer:
    """A UDP socket speaking MAVLink as ``sysid/compid``."""

    def __init__(self, port, sysid=1, compid=1):
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.setblocking(False)
        self.dest = ("127.0.0.1", port)
        self.mav = common.MAVLink(None, srcSystem=sysid, srcComponent=compid)

    def send(self, msg_or_bytes):
        data = msg_or_bytes if isinstance(msg_or_bytes, bytes) else bytes(msg_or_bytes.pack(self.mav))
        self.mav.seq = (self.mav.seq + 1) % 256
        self.sock.sendto(data, self.dest)

    def heartbeat(self, mav_type=2, autopilot=common.MAV_AUTOPILOT_PX4):
        self.send(self.mav.heartbeat_encode(mav_type, autopilot, 0, 0, 4))

    def received(self, wait_s=0.0):
        if wait_s:
            select.select([self.sock], [], [], wait_s)
        out = []
        while True:
            try:
                out.append(self.sock.recv(65535))
            except BlockingIOError:
                return out

    def close(self):
        self.sock.close()


def _drain(conn, expect_datagrams, tries=200):
    """Poll until the connection has read ``expect_datagrams`` in total (loopback is near-instant)."""
    sock = conn.transport
    for _ in range(tries):
        conn.poll()
        st = conn.stats
        if st.datagrams_in + st.strangers_dropped >= expect_datagrams:
            return
        select.select([sock], [], [], 0.01)
    raise AssertionError(f"only {conn.stats.datagrams_in} of {expect_datagrams} datagrams arrived")


@pytest.fixture
def link():
    port = free_udp_port()
    clock = SimClock()
    conn = MavlinkConnection(f"udpin:127.0.0.1:{port}", clock, sysid=1, compid=191, heartbeat_rate_hz=0)
    ap = MavlinkAutopilot(LinkConfig(connect=f"udpin:127.0.0.1:{port}"), clock, connection=conn)
    peers = []

    def peer(sysid=1, compid=1):
        p = Peer(port, sysid, compid)
        peers.append(p)
        return p

    yield clock, conn, ap, peer
    conn.close()
    for p in peers:
        p.close()


def test_a_second_listener_on_the_same_udpin_port_fails_with_port_in_use_naming_the_port():
    port = free_udp_port()
    first = open_transport(f"udpin:127.0.0.1:{port}")
    try:
        with pytest.raises(PortInUse, match=f"127.0.0.1:{port}") as err:
            open_transport(f"udpin:127.0.0.1:{port}")
        assert err.value.exit_code == 2 and "\n" not in str(err.value)
    finally:
        first.close()


def test_udpin_fails_even_when_the_first_listener_set_so_reuseaddr():
    # mavutil (and chase before issue 8) bind udpin with SO_REUSEADDR: we must still refuse to share.
    port = free_udp_port()
    other = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    other.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    other.bind(("0.0.0.0", port))
    try:
        with pytest.raises(PortInUse):
            open_transport(f"udpin:0.0.0.0:{port}")
    finally:
        other.close()


def test_udpin_locks_onto_the_autopilot_and_answers_nobody_else(link):
    clock, conn, ap, peer = link
    autopilot = peer()
    autopilot.heartbeat()
    strangers = [peer(sysid=50 + i) for i in range(20)]
    for s in strangers:
        s.heartbeat()
        s.send(b"\xfd")
    _drain(conn, 1 + 2 * len(strangers))
    assert ap.ap_id == (1, 1)
    assert conn.stats.locked_peer == "127.0.0.1:%d" % autopilot.sock.getsockname()[1]
    conn.send_heartbeat()
    got = autopilot.received(wait_s=1.0)
    assert got and all(not s.received() for s in strangers)
    # the stream requests sent on the lock went to the autopilot too
    assert any(d[7] == common.MAVLINK_MSG_ID_COMMAND_LONG for d in got)


def test_frames_claiming_the_locked_autopilot_from_another_address_are_dropped_and_counted(link):
    clock, conn, ap, peer = link
    autopilot, spoofer = peer(), peer(sysid=1, compid=1)
    autopilot.heartbeat()
    _drain(conn, 1)
    spoofer.send(spoofer.mav.local_position_ned_encode(1000, 500.0, 500.0, -50.0, 0.0, 0.0, 0.0))
    spoofer.heartbeat()
    _drain(conn, 3)
    assert math.isnan(ap.telemetry().t_position_s)  # the spoofed position never reached the adapter
    assert conn.stats.foreign_source[(1, 1)] == 2 and conn.stats.relocks == 0


def test_the_autopilot_moving_to_a_new_address_after_silence_relocks_the_link(link):
    clock, conn, ap, peer = link
    old = peer()
    old.heartbeat()
    _drain(conn, 1)
    clock.sleep(RELOCK_AFTER_S / 2)
    rebooted = peer()  # same system, new source port (a reboot)
    rebooted.heartbeat()
    _drain(conn, 2)
    assert conn.stats.foreign_source[(1, 1)] == 1  # too early: still the old address
    clock.sleep(RELOCK_AFTER_S)
    rebooted.heartbeat()
    _drain(conn, 3)
    assert conn.stats.relocks == 1
    old.received()
    conn.send_heartbeat()
    assert rebooted.received(wait_s=1.0) and not old.received()


def test_the_sender_table_is_bounded_and_a_port_flood_is_only_counted(link):
    from link.connection import STRANGER_BUDGET

    clock, conn, ap, peer = link
    autopilot = peer()
    autopilot.heartbeat()
    _drain(conn, 1)
    n = 200
    for i in range(n):
        s = Peer(conn.transport.local_address[1], sysid=100, compid=i)
        s.heartbeat()
        s.close()
    autopilot.heartbeat()  # behind the whole flood in the socket queue
    _drain(conn, 2 + n)
    st = conn.stats
    # once locked, unknown senders get STRANGER_BUDGET parses per poll; the rest are dropped unread
    assert st.strangers_dropped == n - STRANGER_BUDGET and st.peers_seen == 1 + STRANGER_BUDGET
    assert len(conn.peers) == MAX_PEERS and st.peers_evicted == 1 + STRANGER_BUDGET - MAX_PEERS
    assert conn.peers.get(autopilot.sock.getsockname()).datagrams == 2  # locked: never evicted, never budgeted
    conn.send_heartbeat()
    assert len(autopilot.received(wait_s=1.0)) >= 1


def test_another_heartbeat_with_our_identity_is_warned_about_once_and_counted(link, caplog):
    clock, conn, ap, peer = link
    peer().heartbeat()
    twin = peer(sysid=1, compid=191)
    for _ in range(3):
        twin.heartbeat(mav_type=common.MAV_TYPE_ONBOARD_CONTROLLER, autopilot=common.MAV_AUTOPILOT_INVALID)
    with caplog.at_level("WARNING", logger="link"):
        _drain(conn, 4)
    assert conn.stats.identity_clashes == 3
    assert sum("our own identity" in r.getMessage() for r in caplog.records) == 1


def test_chase_run_on_a_port_another_process_holds_exits_2_before_sending_anything(tmp_path, capsys):
    from companion.cli import main

    port = free_udp_port()
    holder = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    holder.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    holder.bind(("127.0.0.1", port))
    holder.setblocking(False)
    try:
        code = main(["run", "--connect", f"udpin:127.0.0.1:{port}", "--timeout", "1",
                     "--set", f"log.runs_dir={tmp_path}"])
        err = capsys.readouterr().err.strip()
        assert code == 2 and f"127.0.0.1:{port}" in err and "in use" in err and len(err.splitlines()) == 1
        with pytest.raises(BlockingIOError):
            holder.recv(65535)  # and nothing reached whoever holds the port
    finally:
        holder.close()


@pytest.mark.parametrize("signed", [False, True])
def test_interleaved_stray_bytes_truncations_and_forgeries_lose_none_of_the_autopilots_frames(signed):
    from link.signing import key_from_passphrase, signing_timestamp

    port = free_udp_port()
    clock = SimClock()
    key = key_from_passphrase("chase") if signed else None
    conn = MavlinkConnection(f"udpin:127.0.0.1:{port}", clock, heartbeat_rate_hz=0, signing_key=key,
                             unix_time_s=1.8e9)
    got = []

    class Taker:
        def wants(self, sysid, compid, msg_type):
            return (sysid, compid) == (1, 1)

        def handle(self, d, msg_type, sysid, compid):
            if msg_type == "HEARTBEAT":
                conn.lock_peer(sysid, compid)
            else:
                got.append(d.t_sender_s)

    conn.add_handler(Taker())
    autopilot, stranger = Peer(port), Peer(port)
    forger = Peer(port)
    for p, k in ((autopilot, key), (forger, key_from_passphrase("wrong") if signed else None)):
        if k is not None:
            p.mav.signing.secret_key, p.mav.signing.sign_outgoing = k, True
            p.mav.signing.timestamp = signing_timestamp(1.8e9) + (2**40 if p is forger else 100)
    try:
        autopilot.heartbeat()
        n = 300
        for i in range(n):
            frame = bytes(autopilot.mav.local_position_ned_encode(i, 1.0, 2.0, -3.0, 0.0, 0.0, 0.0).pack(autopilot.mav))
            autopilot.mav.seq = (autopilot.mav.seq + 1) % 256
            stranger.send(b"\xfd")
            stranger.send(frame[: 1 + i % (len(frame) - 1)])
            forger.send(forger.mav.local_position_ned_encode(i, 99.0, 99.0, 0.0, 0.0, 0.0, 0.0))
            autopilot.send(frame)
            if i % 10 == 9:  # 30 strangers' datagrams per poll: all within STRANGER_BUDGET, all parsed
                _drain(conn, 1 + 4 * (i + 1))
        _drain(conn, 1 + 4 * n)
        assert got == [i * 1e-3 for i in range(n)]  # all of them, in order
        rejected = conn.codec.stats.rejected
        assert rejected["truncated"] == 2 * n
        assert (rejected["bad_signature"] if signed else conn.stats.foreign_source[(1, 1)]) == n
    finally:
        conn.close()
        for p in (autopilot, stranger, forger):
            p.close()


def test_udpout_sends_to_its_peer_and_parses_the_replies():
    server = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    server.bind(("127.0.0.1", 0))
    port = server.getsockname()[1]
    conn = MavlinkConnection(f"udpout:127.0.0.1:{port}", SimClock(), heartbeat_rate_hz=0)
    try:
        got = []
        conn.add_handler(type("T", (), {"wants": lambda self, *a: True,
                                        "handle": lambda self, d, k, s, c: got.append(k)})())
        conn.send_heartbeat()
        select.select([server], [], [], 1.0)
        data, addr = server.recvfrom(65535)
        assert data[0] == 0xFD
        mav = common.MAVLink(None, srcSystem=1, srcComponent=1)
        server.sendto(b"\xfd", addr)
        server.sendto(bytes(mav.heartbeat_encode(2, 12, 0, 0, 3).pack(mav)), addr)
        _drain(conn, 2)
        assert got == ["HEARTBEAT"] and conn.codec.stats.rejected["truncated"] == 1
    finally:
        conn.close()
        server.close()


def test_tcp_link_resynchronises_after_stray_bytes_in_the_stream():
    listener = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    listener.bind(("127.0.0.1", 0))
    listener.listen(1)
    port = listener.getsockname()[1]
    conn = MavlinkConnection(f"tcp:127.0.0.1:{port}", SimClock(), heartbeat_rate_hz=0)
    peer, _ = listener.accept()
    try:
        got = []
        conn.add_handler(type("T", (), {"wants": lambda self, *a: True,
                                        "handle": lambda self, d, k, s, c: got.append(d.t_sender_s)})())
        mav = common.MAVLink(None, srcSystem=1, srcComponent=1)
        stream = b""
        for i in range(20):
            stream += b"\xfd" * (i % 3) + bytes(mav.local_position_ned_encode(i, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0).pack(mav))
        peer.sendall(stream)
        for _ in range(100):
            conn.poll()
            if len(got) == 20:
                break
            select.select([conn.transport], [], [], 0.05)
        assert got == [i * 1e-3 for i in range(20)]
    finally:
        conn.close()
        peer.close()
        listener.close()


def test_the_cars_own_udpin_port_locks_onto_the_car_and_drops_a_spoofed_car():
    from link.target_sources import MavlinkCarSource

    port = free_udp_port()
    clock = SimClock()
    conn = MavlinkConnection(f"udpin:127.0.0.1:{port}", clock, heartbeat_rate_hz=0)
    car = MavlinkCarSource(conn, 2, 1, origin_fn=lambda: None, owns_connection=True)
    real, spoof = Peer(port, 2, 1), Peer(port, 2, 1)
    nan21 = [math.nan] * 21
    try:
        for p, x in ((real, 1.0), (spoof, 50.0), (real, 2.0)):
            p.send(p.mav.odometry_encode(1_000_000, 1, 1, x, 0.0, 0.0, [1, 0, 0, 0], 0.0, 0.0, 0.0,
                                         0, 0, 0, nan21, nan21))
        _drain(conn, 3)
        assert [o.position_enu_m[1] for o in car.drain()] == [1.0, 2.0]  # NED x -> ENU y; never 50
        assert conn.stats.foreign_source[(2, 1)] == 1
        conn.send_heartbeat()
        assert real.received(wait_s=1.0) and not spoof.received()
    finally:
        car.close()
        real.close()
        spoof.close()


def test_the_tlog_records_the_vehicles_whole_link_but_not_strangers(tmp_path):
    from link.codec import iter_tlog

    port = free_udp_port()
    clock = SimClock()
    path = tmp_path / "flight.tlog"
    conn = MavlinkConnection(f"udpin:127.0.0.1:{port}", clock, heartbeat_rate_hz=0, tlog_path=path)
    MavlinkAutopilot(LinkConfig(connect=f"udpin:127.0.0.1:{port}"), clock, connection=conn)
    router, stranger = Peer(port), Peer(port, sysid=66)
    gimbal = common.MAVLink(None, srcSystem=1, srcComponent=154)  # behind the same router address
    try:
        router.heartbeat()
        _drain(conn, 1)
        router.send(bytes(gimbal.heartbeat_encode(26, 8, 0, 0, 4).pack(gimbal)))
        stranger.heartbeat()
        _drain(conn, 3)
    finally:
        conn.close()
        router.close()
        stranger.close()
    sources = [(m.get_srcSystem(), m.get_srcComponent()) for _, m in iter_tlog(path.read_bytes())
               if m.get_type() == "HEARTBEAT"]
    assert (1, 1) in sources and (1, 154) in sources and (66, 1) not in sources
    assert conn.ignored_sources[(1, 154)] == 1 and conn.ignored_sources[(66, 1)] == 1
