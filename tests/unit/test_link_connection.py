"""Connection strings, LinkConfig, codec, signing, .tlog and source filtering (issue 4)."""


import pytest
from pymavlink.dialects.v20 import ardupilotmega as apm
from pymavlink.dialects.v20 import common

from companion.clock import SimClock
from link.codec import Codec, iter_tlog
from link.config import LinkConfig
from link.connection import MavlinkConnection, open_transport, parse_connection_string, pipe_pair, register_pipe, unregister_pipe
from link.ports import ConnectionStringError, Flavour, LinkConfigError, LinkError
from link.signing import key_from_passphrase, load_signing_key, signing_timestamp
from companion.config import ConfigKeyError, check, from_dict


@pytest.mark.parametrize("text,kind,address", [
    ("udpin:0.0.0.0:14540", "udpin", "0.0.0.0:14540"),
    ("udp://:14540", "udpin", "0.0.0.0:14540"),
    ("udpin://0.0.0.0:14550", "udpin", "0.0.0.0:14550"),
    ("udp:127.0.0.1:14550", "udpin", "127.0.0.1:14550"),
    ("udpout:192.168.1.10:14555", "udpout", "192.168.1.10:14555"),
    ("udpout://localhost:14555", "udpout", "localhost:14555"),
    ("tcp:127.0.0.1:5760", "tcp", "127.0.0.1:5760"),
    ("tcp://sitl.local:5760", "tcp", "sitl.local:5760"),
    ("/dev/ttyAMA0:921600", "serial", "/dev/ttyAMA0"),
    ("/dev/ttyUSB0,57600", "serial", "/dev/ttyUSB0"),
    ("serial:///dev/ttyACM0:115200", "serial", "/dev/ttyACM0"),
    ("pipe:vehicle-1", "pipe", "vehicle-1"),
])
def test_connection_strings_parse_as_mavproxy_and_mavsdk_users_type_them(text, kind, address):
    spec = parse_connection_string(text)
    assert (spec.kind, spec.address) == (kind, address)


def test_serial_connection_string_keeps_the_baud_rate():
    assert parse_connection_string("/dev/ttyAMA0:921600").baud == 921600
    assert parse_connection_string("/dev/ttyS1").baud == 57600


@pytest.mark.parametrize("text", ["", "udpin:14540", "udpin:0.0.0.0:99999", "udpout::14550", "tcp:host:port",
                                  "http://x:80", "ttyAMA0:921600", "/dev/ttyAMA0:fast", "pipe:", "udpin:0.0.0.0:-1",
                                  "tcp:bad host:5760"])
def test_bad_connection_strings_raise_a_link_config_error_naming_the_string(text):
    with pytest.raises(ConnectionStringError) as err:
        parse_connection_string(text)
    assert isinstance(err.value, LinkError) and err.value.exit_code == 2
    if text:
        assert repr(text) in str(err.value)


def test_opening_an_unregistered_pipe_is_a_link_error():
    with pytest.raises(LinkError, match="no pipe named"):
        open_transport("pipe:nobody-here")


@pytest.mark.parametrize("text", ["/dev/does-not-exist-tty:57600", "tcp:127.0.0.1:1"])
def test_opening_an_unreachable_port_is_a_link_error(text):
    with pytest.raises(LinkError, match="cannot open"):
        open_transport(text)


def test_link_config_defaults_follow_the_issue():
    c = LinkConfig()
    assert (c.own_compid, c.target_sysid, c.target_compid) == (191, 2, 1)
    assert c.setpoint_rate_hz >= 20.0 and c.car_on_autopilot_link and c.target_connect == c.connect


@pytest.mark.parametrize("kwargs,key", [
    ({"setpoint_rate_hz": 10.0}, "setpoint_rate_hz"),
    ({"autopilot": "inav"}, "autopilot"),
    ({"own_compid": 0}, "own_compid"),
    ({"command_timeout_s": 0.0}, "command_timeout_s"),
    ({"command_retries": "3"}, "command_retries"),
    ({"stream_rates_hz": (("ATTITUDE", -1.0),)}, "stream_rates_hz"),
    ({"target_sysid": 300}, "target_sysid"),
])
def test_bad_link_config_names_the_key(kwargs, key):
    with pytest.raises(ConfigKeyError, match=f"^link.{key}"):
        check(LinkConfig(**kwargs), "link")


def test_link_config_from_dict_rejects_unknown_keys_with_their_path():
    with pytest.raises(ConfigKeyError, match="link.conect: unknown key"):
        from_dict(LinkConfig, {"conect": "udpin:0.0.0.0:14540"}, "link")
    c = from_dict(LinkConfig, {"stream_rates_hz": {"ATTITUDE": 100.0}, "target": "udpin:0.0.0.0:14560"}, "link")
    assert c.stream_rates_hz == (("ATTITUDE", 100.0),) and not c.car_on_autopilot_link


def _peer(sysid=1, compid=1, module=common):
    mav = module.MAVLink(None, srcSystem=sysid, srcComponent=compid)
    return mav


def _pack(mav, msg):
    buf = msg.pack(mav)
    mav.seq = (mav.seq + 1) % 256
    return bytes(buf)


def test_codec_round_trips_mavlink2_and_switches_dialect_for_ardupilot():
    c = Codec(1, 191)
    packet = c.encode("HEARTBEAT", 18, 8, 0, 0, 4)
    assert packet[0] == 0xFD  # MAVLink 2
    msgs = Codec(2, 1).parse(packet)
    assert [m.get_type() for m in msgs] == ["HEARTBEAT"] and msgs[0].get_srcComponent() == 191
    c.set_flavour(Flavour.ARDUPILOT)
    # an ardupilotmega-only message now parses instead of being counted as unknown
    peer = _peer(module=apm)
    c.parse(_pack(peer, peer.ahrs2_encode(0, 0, 0, 0, 0, 0)))
    assert c.stats.unknown_messages == 0 and c.stats.packets_in == 1
    plain = Codec(1, 191)
    plain.parse(_pack(peer, peer.ahrs2_encode(0, 0, 0, 0, 0, 0)))
    assert plain.stats.unknown_messages == 1


def test_corrupted_packets_are_counted_and_dropped():
    peer = _peer()
    good = _pack(peer, peer.heartbeat_encode(2, 12, 0, 0, 3))
    bad = bytearray(good)
    bad[-1] ^= 0xFF
    c = Codec(1, 191)
    assert c.parse(bytes(bad)) == [] and c.stats.bad_data == 1
    assert len(c.parse(good)) == 1


def test_signing_accepts_signed_packets_and_rejects_and_counts_unsigned_ones():
    key = key_from_passphrase("chase")
    ts = signing_timestamp(1.8e9)
    ours = Codec(1, 191)
    ours.enable_signing(key, 0, ts)
    signed_peer = _peer()
    signed_peer.signing.secret_key, signed_peer.signing.sign_outgoing, signed_peer.signing.timestamp = key, True, ts + 10
    good = _pack(signed_peer, signed_peer.heartbeat_encode(2, 12, 0, 0, 3))
    assert [m.get_type() for m in ours.parse(good)] == ["HEARTBEAT"]
    unsigned = _pack(_peer(), _peer().heartbeat_encode(2, 12, 0, 0, 3))
    assert ours.parse(unsigned) == [] and ours.stats.signature_rejected == 1
    wrong_peer = _peer(sysid=3)
    wrong_peer.signing.secret_key, wrong_peer.signing.sign_outgoing = key_from_passphrase("other"), True
    wrong_peer.signing.timestamp = ts + 20
    assert ours.parse(_pack(wrong_peer, wrong_peer.heartbeat_encode(2, 12, 0, 0, 3))) == []
    assert ours.stats.signature_rejected == 2
    # and what we send is signed (incompat flag bit 0)
    assert ours.encode("HEARTBEAT", 18, 8, 0, 0, 4)[2] & 0x01


def test_signing_key_files_accept_raw_hex_and_passphrase_forms(tmp_path):
    raw = bytes(range(200, 232))
    (tmp_path / "raw.key").write_bytes(raw)
    (tmp_path / "hex.key").write_text(raw.hex() + "\n")
    (tmp_path / "pass.key").write_text("correct horse\n")
    assert load_signing_key(tmp_path / "raw.key") == raw
    assert load_signing_key(tmp_path / "hex.key") == raw
    assert load_signing_key(tmp_path / "pass.key") == key_from_passphrase("correct horse")
    (tmp_path / "empty.key").write_text("")
    with pytest.raises(LinkConfigError, match="empty"):
        load_signing_key(tmp_path / "empty.key")
    with pytest.raises(LinkConfigError, match="cannot read"):
        load_signing_key(tmp_path / "missing.key")


class _Collector:
    def __init__(self, ids):
        self.ids, self.got = ids, []

    def wants(self, sysid, compid, msg_type):
        return (sysid, compid) in self.ids

    def handle(self, decoded, msg_type, sysid, compid):
        self.got.append((msg_type, sysid, compid))


def test_packets_from_unconfigured_systems_are_ignored_and_counted_by_sysid_and_compid():
    clock = SimClock()
    ours, theirs = pipe_pair()
    conn = MavlinkConnection(ours, clock, sysid=1, compid=191, heartbeat_rate_hz=0)
    collector = _Collector({(1, 1)})
    conn.add_handler(collector)
    autopilot, mavsdk_companion, stranger = _peer(1, 1), _peer(1, 190), _peer(7, 1)
    for mav in (autopilot, mavsdk_companion, stranger, mavsdk_companion):
        theirs.write(_pack(mav, mav.heartbeat_encode(2, 12, 0, 0, 3)))
    conn.poll()
    assert collector.got == [("HEARTBEAT", 1, 1)]
    assert conn.ignored_sources == {(1, 190): 2, (7, 1): 1} and conn.ignored_count == 3


def test_connection_sends_our_heartbeat_once_per_period_and_records_a_tlog(tmp_path):
    clock = SimClock(tick_s=0.01)
    ours, theirs = pipe_pair()
    path = tmp_path / "run.tlog"
    conn = MavlinkConnection(ours, clock, sysid=1, compid=191, tlog_path=path, unix_time_s=1.7e9)
    conn.add_handler(_Collector({(1, 1)}))
    ap = _peer()
    for _ in range(250):  # 2.5 s
        theirs.write(_pack(ap, ap.heartbeat_encode(2, 12, 0, 0, 3))) if clock.now() % 1.0 < 0.005 else None
        conn.poll()
        clock.sleep(0.01)
    conn.close()
    sent = Codec(9, 9).parse(b"".join(iter(theirs.read, b"")))
    assert [m.get_type() for m in sent] == ["HEARTBEAT"] * 3
    assert (sent[0].type, sent[0].get_srcComponent()) == (18, 191)  # MAV_TYPE_ONBOARD_CONTROLLER
    records = list(iter_tlog(path.read_bytes()))
    assert len(records) == 6  # 3 sent + 3 received
    assert records[0][0] == pytest.approx(1.7e9 * 1e6, abs=1e4)
    assert all(b[0] >= a[0] for a, b in zip(records, records[1:]))


def test_registered_pipes_open_by_name():
    a, b = pipe_pair()
    register_pipe("unit-test-pipe", a)
    try:
        assert open_transport("pipe:unit-test-pipe") is a
    finally:
        unregister_pipe("unit-test-pipe")
