"""Decoding and validation of MAVLink messages, and the TIMESYNC estimator (issue 4)."""

import math

import numpy as np
import pytest
from pymavlink.dialects.v20 import common

from link import messages as M
from link.codec import Codec
from link.timesync import TimeSync

NAN = float("nan")


def _roundtrip(factory_name, *args):
    """Encode with pymavlink as a peer would, parse with our codec: what the decoder really sees."""
    mav = common.MAVLink(None, srcSystem=1, srcComponent=1)
    packet = bytes(getattr(mav, factory_name)(*args).pack(mav))
    (msg,) = Codec(1, 191).parse(packet)
    return msg


def test_local_position_is_converted_to_enu_with_sender_and_arrival_times():
    msg = _roundtrip("local_position_ned_encode", 12_345, 1.0, 2.0, -3.0, 0.5, -0.25, 0.1)
    d = M.Decoder().decode(msg, 7.5)
    assert isinstance(d, M.LocalPosition)
    assert np.allclose(d.position_enu_m, [2.0, 1.0, 3.0]) and np.allclose(d.velocity_enu_m_s, [-0.25, 0.5, -0.1])
    assert (d.t_arrival_s, d.t_sender_s) == (7.5, pytest.approx(12.345))


@pytest.mark.parametrize("factory,args", [
    ("local_position_ned_encode", (1, NAN, 0.0, 0.0, 0.0, 0.0, 0.0)),
    ("local_position_ned_encode", (1, 0.0, 0.0, 0.0, float("inf"), 0.0, 0.0)),
    ("local_position_ned_encode", (1, 2e6, 0.0, 0.0, 0.0, 0.0, 0.0)),
    ("attitude_encode", (1, NAN, 0.0, 0.0, 0.0, 0.0, 0.0)),
    ("attitude_encode", (1, 0.0, 2.0, 0.0, 0.0, 0.0, 0.0)),
    ("attitude_encode", (1, 0.0, 0.0, 0.0, 0.0, 1e4, 0.0)),
    ("global_position_int_encode", (1, 95 * 10**7, 0, 0, 0, 0, 0, 0, 65535)),
    ("global_position_int_encode", (1, 0, 0, 0, 0, 0, 0, 0, 40000)),
    ("extended_sys_state_encode", (0, 9)),
])
def test_non_finite_or_out_of_range_messages_are_dropped_and_counted(factory, args):
    msg = _roundtrip(factory, *args)
    decoder = M.Decoder()
    assert decoder.decode(msg, 1.0) is None
    assert decoder.dropped[msg.get_type()] == 1


def test_global_position_heading_and_unknown_heading():
    d = M.Decoder().decode(_roundtrip("global_position_int_encode", 5, 473977420, 85455940, 488000, 10000,
                                      100, 0, 0, 9000), 1.0)
    assert d.lat_deg == pytest.approx(47.397742) and d.alt_msl_m == pytest.approx(488.0)
    assert d.heading_enu_rad == pytest.approx(0.0, abs=1e-9)  # 90 deg from North = East = +x
    assert np.allclose(d.velocity_enu_m_s, [0.0, 1.0, 0.0])
    d2 = M.Decoder().decode(_roundtrip("global_position_int_encode", 5, 0, 0, 0, 0, 0, 0, 0, 65535), 1.0)
    assert math.isnan(d2.heading_enu_rad)


def test_follow_target_fields_the_sender_did_not_estimate_are_nan():
    q_east = [math.cos(math.pi / 4), 0.0, 0.0, math.sin(math.pi / 4)]  # yaw NED = 90 deg
    msg = _roundtrip("follow_target_encode", 1500, 0b1011, 473977420, 85455940, 490.0, [1.0, 2.0, 0.0],
                     [0.0, 0.0, 0.0], q_east, [0.0] * 3, [0.0] * 3, 0)
    d = M.Decoder().decode(msg, 2.0)
    assert np.allclose(d.velocity_enu_m_s, [2.0, 1.0, 0.0]) and np.all(np.isnan(d.accel_enu_m_s2))
    assert d.heading_enu_rad == pytest.approx(0.0, abs=1e-6) and d.t_sender_s == pytest.approx(1.5)
    no_pos = _roundtrip("follow_target_encode", 1500, 0b0010, 0, 0, 0.0, [0.0] * 3, [0.0] * 3, [1, 0, 0, 0],
                        [0.0] * 3, [0.0] * 3, 0)
    assert M.Decoder().decode(no_pos, 2.0) is None


def test_odometry_body_velocity_is_rotated_into_the_local_frame():
    q_east = [math.cos(math.pi / 4), 0.0, 0.0, math.sin(math.pi / 4)]  # facing East
    msg = _roundtrip("odometry_encode", 2_000_000, 1, 12, 1.0, 2.0, 0.0, q_east, 3.0, 0.0, 0.0, 0, 0, 0,
                     [NAN] * 21, [NAN] * 21)
    d = M.Decoder().decode(msg, 3.0)
    assert np.allclose(d.position_enu_m, [2.0, 1.0, 0.0])
    assert np.allclose(d.velocity_enu_m_s, [3.0, 0.0, 0.0], atol=1e-6)  # forward = East = +x
    assert d.t_sender_s == pytest.approx(2.0)
    bad_frame = _roundtrip("odometry_encode", 0, 8, 12, 0.0, 0.0, 0.0, q_east, 0.0, 0.0, 0.0, 0, 0, 0,
                           [NAN] * 21, [NAN] * 21)
    assert M.Decoder().decode(bad_frame, 3.0) is None


def test_sys_status_unknown_battery_fields_become_nan():
    d = M.Decoder().decode(_roundtrip("sys_status_encode", 0, 0, 0, 0, 65535, -1, -1, 0, 0, 0, 0, 0, 0), 1.0)
    assert math.isnan(d.battery_voltage_v) and math.isnan(d.battery_remaining_pct)


def test_types_we_do_not_decode_are_ignored_not_dropped():
    decoder = M.Decoder()
    assert decoder.decode(_roundtrip("system_time_encode", 0, 0), 1.0) is None
    assert decoder.ignored["SYSTEM_TIME"] == 1 and not decoder.dropped


def test_timesync_estimates_offset_and_latency_from_symmetric_round_trips():
    rng = np.random.default_rng(4)
    ts = TimeSync()
    true_offset, one_way = 1234.5, 0.02
    for i in range(30):
        t0 = i * 1.0
        tc1, ts1 = ts.make_request(t0)
        assert tc1 == 0
        jitter = rng.uniform(0.0, 0.01)
        peer_time_ns = int((t0 + one_way + true_offset) * 1e9)
        assert ts.handle(peer_time_ns, ts1, t0 + 2 * one_way + jitter) is None
    assert ts.offset_s == pytest.approx(true_offset, abs=0.006)
    assert ts.latency_s == pytest.approx(one_way + 0.0025, abs=0.004)
    assert ts.to_local_s(true_offset + 10.0) == pytest.approx(10.0, abs=0.006)


def test_timesync_answers_peer_requests_and_ignores_foreign_answers():
    ts = TimeSync()
    assert ts.handle(0, 777, 2.0) == (2_000_000_001, 777)
    assert ts.handle(5_000, 999, 2.0) is None and ts.rejected == 1 and math.isnan(ts.offset_s)


def test_timesync_starts_over_when_the_peers_clock_jumps_as_at_a_reboot():
    ts = TimeSync()

    def exchange(t0, peer_clock_s, rtt=0.02):
        _, ts1 = ts.make_request(t0)
        ts.handle(int((peer_clock_s + 0.5 * rtt) * 1e9), ts1, t0 + rtt)

    for i in range(5):  # the autopilot booted 100 s before our clock's zero; fast answers
        exchange(10.0 + i, 110.0 + i, rtt=0.005)
    assert ts.offset_s == pytest.approx(100.0, abs=0.003)
    # It reboots at our t = 20 s: its clock restarts at 0. Slower answers than the old ones.
    for i in range(3):
        exchange(21.0 + i, 1.0 + i, rtt=0.02)
    assert ts.resets == 1
    assert ts.offset_s == pytest.approx(-20.0, abs=0.011)  # the new clock, not the old window's best sample
    # Ordinary jitter never resets it.
    exchange(25.0, 5.0 + 0.004, rtt=0.03)
    assert ts.resets == 1
