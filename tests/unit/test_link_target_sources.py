"""TargetSource adapters: MAVLink car (sysid/compid filter, geodetic -> local), scripted, tlog replay."""

import math

import numpy as np
import pytest
from pymavlink.dialects.v20 import common

from companion.clock import SimClock
from link.codec import tlog_record
from link.connection import MavlinkConnection, pipe_pair
from link.geodetic import GeodeticOrigin, enu_to_geodetic
from link.ports import LinkConfigError, LinkError, TargetSource
from link.target_sources import MavlinkCarSource, ScriptedTargetSource, TlogTargetSource

ORIGIN = GeodeticOrigin(47.397742, 8.545594, 488.0)


def _packet(mav, msg):
    buf = bytes(msg.pack(mav))
    mav.seq = (mav.seq + 1) % 256
    return buf


def _global_position(mav, p_enu, t_ms=100):
    lat, lon, alt = enu_to_geodetic(p_enu, ORIGIN)
    return mav.global_position_int_encode(t_ms, round(lat * 1e7), round(lon * 1e7), round(alt * 1000), 0,
                                          100, -50, 0, 4500)


def test_mavlink_car_takes_only_the_configured_system_and_converts_to_local_enu():
    clock = SimClock()
    ours, theirs = pipe_pair()
    conn = MavlinkConnection(ours, clock, heartbeat_rate_hz=0)
    origin = {"value": None}
    car = MavlinkCarSource(conn, 2, 1, origin_fn=lambda: origin["value"], owns_connection=True)
    assert isinstance(car, TargetSource)
    car_mav, other = common.MAVLink(None, 2, 1), common.MAVLink(None, 3, 1)
    theirs.write(_packet(car_mav, _global_position(car_mav, [10.0, 20.0, 0.5])))
    assert car.drain() == [] and car.dropped_no_origin == 1  # no origin yet: dropped, counted
    origin["value"] = ORIGIN
    theirs.write(_packet(car_mav, _global_position(car_mav, [10.0, 20.0, 0.5], t_ms=200)))
    theirs.write(_packet(other, _global_position(other, [99.0, 99.0, 0.0])))
    (obs,) = car.drain()
    assert np.allclose(obs.position_enu_m, [10.0, 20.0, 0.5], atol=0.02)  # 1e-7 deg quantisation
    assert np.allclose(obs.velocity_enu_m_s, [-0.5, 1.0, 0.0])
    assert obs.heading_rad == pytest.approx(math.pi / 4) and obs.t_sender_s == pytest.approx(0.2)
    assert conn.ignored_sources[(3, 1)] == 1 and car.latest() is obs and car.drain() == []


def test_mavlink_car_odometry_needs_no_origin():
    clock = SimClock()
    ours, theirs = pipe_pair()
    conn = MavlinkConnection(ours, clock, heartbeat_rate_hz=0)
    car = MavlinkCarSource(conn, 2, 1, origin_fn=lambda: None, owns_connection=True)
    mav = common.MAVLink(None, 2, 1)
    nan21 = [math.nan] * 21
    theirs.write(_packet(mav, mav.odometry_encode(1_000_000, 1, 1, 4.0, 3.0, 0.0, [1, 0, 0, 0], 1.0, 0.0, 0.0,
                                                  0, 0, 0, nan21, nan21)))
    (obs,) = car.drain()
    assert np.allclose(obs.position_enu_m, [3.0, 4.0, 0.0]) and np.allclose(obs.velocity_enu_m_s, [0.0, 1.0, 0.0])
    assert obs.heading_rad == pytest.approx(math.pi / 2)


def test_scripted_source_samples_a_function_at_its_rate_on_the_clock():
    clock = SimClock(tick_s=0.01)
    src = ScriptedTargetSource(lambda t: ([math.cos(t), math.sin(t), 0.0], [-math.sin(t), math.cos(t), 0.0]),
                               clock, rate_hz=10.0)
    clock.sleep(1.0)
    obs = src.drain()
    assert len(obs) == 11  # t = 0.0, 0.1, ..., 1.0
    assert obs[-1].t_s == pytest.approx(1.0)
    assert np.allclose(obs[-1].position_enu_m, [math.cos(1.0), math.sin(1.0), 0.0])
    assert obs[0].heading_rad == pytest.approx(math.pi / 2)


def test_scripted_source_reads_a_csv_path_and_rejects_bad_ones(tmp_path):
    path = tmp_path / "car.csv"
    path.write_text("t_s,x_m,y_m\n0,0,0\n1,2,0\n2,2,2\n")
    clock = SimClock(tick_s=0.05)
    src = ScriptedTargetSource(path, clock, rate_hz=2.0)
    clock.sleep(0.5)
    obs = src.drain()
    assert np.allclose(obs[-1].position_enu_m, [1.0, 0.0, 0.0]) and obs[-1].velocity_enu_m_s[0] == pytest.approx(2.0)
    bad = tmp_path / "bad.csv"
    bad.write_text("t_s,x_m,y_m\n0,0,0\n0,1,1\n")
    with pytest.raises(LinkConfigError, match="increase"):
        ScriptedTargetSource(bad, clock)
    with pytest.raises(LinkConfigError, match="rate"):
        ScriptedTargetSource(path, clock, rate_hz=0.0)


def test_tlog_replay_plays_the_car_back_in_clock_time_with_the_logged_origin(tmp_path):
    vehicle, car = common.MAVLink(None, 1, 1), common.MAVLink(None, 2, 1)
    lat, lon, alt = ORIGIN.lat_deg, ORIGIN.lon_deg, ORIGIN.alt_m
    records = [tlog_record(5_000_000, _packet(vehicle, vehicle.gps_global_origin_encode(round(lat * 1e7),
                                                                                          round(lon * 1e7), round(alt * 1000))))]
    for k in range(5):
        records.append(tlog_record(5_000_000 + k * 100_000, _packet(car, _global_position(car, [k * 1.0, 0.0, 0.0], k * 100))))
    path = tmp_path / "flight.tlog"
    path.write_bytes(b"".join(records) + b"\x00\x01")  # a truncated trailing record is ignored
    clock = SimClock(tick_s=0.01)
    src = TlogTargetSource(path, clock, sysid=2, compid=1)
    assert src.origin is not None and src.origin.lat_deg == pytest.approx(lat)
    clock.sleep(0.25)
    obs = src.drain()
    assert len(obs) == 3 and np.allclose(obs[-1].position_enu_m, [2.0, 0.0, 0.0], atol=0.02)
    clock.sleep(1.0)
    assert len(src.drain()) == 2 and src.finished
    with pytest.raises(LinkError, match="no car messages"):
        TlogTargetSource(path, clock, sysid=9, compid=1)


def test_open_mavlink_car_shares_the_autopilot_link_or_opens_its_own():
    from link.config import LinkConfig
    from link.connection import register_pipe, unregister_pipe
    from link.target_sources import open_mavlink_car

    clock = SimClock()
    shared, _ = pipe_pair()
    ap_conn = MavlinkConnection(shared, clock, heartbeat_rate_hz=0)
    same = open_mavlink_car(LinkConfig(connect="pipe:ap"), clock, lambda: ORIGIN, autopilot_connection=ap_conn)
    assert same.conn is ap_conn
    car_end, peer = pipe_pair()
    register_pipe("car-link", car_end)
    try:
        own = open_mavlink_car(LinkConfig(connect="pipe:ap", target="pipe:car-link", target_sysid=5), clock,
                               lambda: ORIGIN, autopilot_connection=ap_conn)
        assert own.conn is not ap_conn and own.sysid == 5
        mav = common.MAVLink(None, 5, 1)
        peer.write(_packet(mav, _global_position(mav, [1.0, 2.0, 0.0])))
        (obs,) = own.drain()  # its own connection is polled by the source
        assert np.allclose(obs.position_enu_m[:2], [1.0, 2.0], atol=0.02)
        assert peer.read()[0] == 0xFD  # our heartbeat went out on the car link
        own.close()
    finally:
        unregister_pipe("car-link")


def _signed(mav, key, ts):
    mav.signing.secret_key, mav.signing.sign_outgoing, mav.signing.timestamp = key, True, ts
    return mav


def test_the_cars_own_link_is_signed_with_its_key_and_drops_unsigned_car_frames(tmp_path):
    from link.config import LinkConfig
    from link.connection import register_pipe, unregister_pipe
    from link.signing import key_from_passphrase, signing_timestamp
    from link.target_sources import open_mavlink_car

    (tmp_path / "ap.key").write_text("autopilot key\n")
    (tmp_path / "car.key").write_text("car key\n")
    car_end, peer = pipe_pair()
    register_pipe("signed-car", car_end)
    try:
        cfg = LinkConfig(connect="pipe:ap", target="pipe:signed-car", signing_key_file=str(tmp_path / "ap.key"),
                         target_signing_key_file=str(tmp_path / "car.key"))
        car = open_mavlink_car(cfg, SimClock(), lambda: ORIGIN, unix_time_s=1.8e9)
        ts = signing_timestamp(1.8e9) + 100
        unsigned = common.MAVLink(None, 2, 1)
        with_ap_key = _signed(common.MAVLink(None, 2, 1), key_from_passphrase("autopilot key"), ts)
        with_car_key = _signed(common.MAVLink(None, 2, 1), key_from_passphrase("car key"), ts)
        for mav, east in ((unsigned, 1.0), (with_ap_key, 2.0), (with_car_key, 3.0)):
            peer.write(_packet(mav, _global_position(mav, [east, 0.0, 0.0])))
        (obs,) = car.drain()  # only the frame signed with the car's key
        assert obs.position_enu_m[0] == pytest.approx(3.0, abs=0.02)
        rejected = car.conn.codec.stats.rejected
        assert rejected["unsigned"] == 1 and rejected["bad_signature"] == 1
        assert peer.read()[2] & 0x01  # and what we send on the car link is signed
        car.close()
    finally:
        unregister_pipe("signed-car")


def test_a_car_key_without_a_car_link_is_a_config_error_naming_the_key():
    from link.config import LinkConfig

    from companion.config import ConfigKeyError, check

    with pytest.raises(ConfigKeyError, match="link.target_signing_key_file"):
        check(LinkConfig(target_signing_key_file="/etc/chase/car.key"), "link")
    assert LinkConfig(target="udpin:0.0.0.0:14541", signing_key_file="/k").target_key_file == "/k"
