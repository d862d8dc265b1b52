"""sitl_mock.link_faults: seeded latency, jitter, loss, outages, reordering, duplication, corruption."""

import numpy as np
import pytest

from sitl_mock.codec import Codec
from sitl_mock.link_faults import PROFILES, FaultProfile, FaultProfileError, FaultyChannel, profile, stream_key


def _send_stream(ch: FaultyChannel, n: int, period_s: float = 0.01) -> list[tuple[float, bytes]]:
    """Submit n numbered datagrams and collect (arrival time, data), stepping 1 ms."""
    out = []
    t = 0.0
    for k in range(n):
        ch.submit(k * period_s, k.to_bytes(4, "little"))
    while ch.pending():
        for d in ch.deliver(t):
            out.append((t, d))
        t += 0.001
    return out


def test_clean_channel_delivers_everything_at_once_in_order():
    ch = FaultyChannel(PROFILES["clean"], seed=1)
    ch.submit(0.5, b"a")
    ch.submit(0.5, b"b")
    assert ch.deliver(0.5) == [b"a", b"b"]
    assert ch.counters().delivered == 2


def test_rc_lab_profile_has_50_ms_latency_10_ms_jitter_and_5_percent_loss():
    p = profile("rc-lab")
    assert (p.latency_s, p.jitter_s, p.loss) == (0.05, 0.01, 0.05)
    ch = FaultyChannel(p, seed=3)
    got = _send_stream(ch, 4000)
    lost = 4000 - len(got)
    # Binomial(4000, 0.05): mean 200, sd 13.8; 5 sd either side.
    assert 130 < lost < 270
    delays = np.array([t - int.from_bytes(d, "little") * 0.01 for t, d in got])
    assert 0.048 < delays.mean() < 0.052
    assert 0.008 < delays.std() < 0.012


def test_same_seed_gives_the_same_deliveries_and_another_seed_does_not():
    a = _send_stream(FaultyChannel(PROFILES["lossy"], seed=7), 500)
    b = _send_stream(FaultyChannel(PROFILES["lossy"], seed=7), 500)
    c = _send_stream(FaultyChannel(PROFILES["lossy"], seed=8), 500)
    assert a == b
    assert a != c


def test_reordering_holds_some_datagrams_back_behind_later_ones():
    ch = FaultyChannel(FaultProfile(reorder=0.2, reorder_delay_s=0.05), seed=2)
    got = [int.from_bytes(d, "little") for _, d in _send_stream(ch, 300)]
    assert sorted(got) == list(range(300))
    assert got != sorted(got)
    assert ch.counters().reordered > 30


def test_duplication_delivers_some_datagrams_twice():
    ch = FaultyChannel(FaultProfile(duplicate=0.1), seed=4)
    got = [d for _, d in _send_stream(ch, 1000)]
    assert len(got) == 1000 + ch.counters().duplicated
    assert 50 < ch.counters().duplicated < 150


def test_corrupted_frames_fail_the_mavlink_crc_and_are_counted_as_malformed():
    tx, rx = Codec(1, 1, "common"), Codec(255, 190, "common")
    ch = FaultyChannel(FaultProfile(corrupt=1.0), seed=5)
    for k in range(50):
        ch.submit(0.0, tx.encode("ATTITUDE", time_boot_ms=k, roll=0.1, pitch=0.2, yaw=0.3,
                                 rollspeed=0.0, pitchspeed=0.0, yawspeed=0.0))
    results = [rx.decode(d) for d in ch.deliver(0.0)]
    assert len(results) == 50
    assert all(r.messages == () for r in results)
    assert sum(r.malformed for r in results) == 50


def test_outage_drops_everything_for_its_duration():
    p = FaultProfile(outage_rate_hz=0.5, outage_duration_s=1.0)
    ch = FaultyChannel(p, seed=6)
    arrived = {int.from_bytes(d, "little") for _, d in _send_stream(ch, 2000)}
    missing = sorted(set(range(2000)) - arrived)
    assert ch.counters().outage_lost == len(missing) > 0
    # Missing datagrams come in runs of about 1 s (100 datagrams at 10 ms), not scattered.
    runs = np.split(np.array(missing), np.where(np.diff(missing) > 1)[0] + 1)
    assert all(90 <= len(r) <= 101 for r in runs[:-1])


def test_bad_profiles_and_unknown_names_raise_naming_the_problem():
    with pytest.raises(FaultProfileError, match="loss"):
        FaultProfile(loss=1.5)
    with pytest.raises(FaultProfileError, match="latency_s"):
        FaultProfile(latency_s=-0.1)
    with pytest.raises(FaultProfileError, match="rc-lab"):
        profile("noisy")


def _arrivals(ch: FaultyChannel, sent: list[tuple[float, bytes]]) -> list[tuple[float, bytes]]:
    for t, d in sent:
        ch.submit(t, d)
    out, t = [], 0.0
    while ch.pending():
        out.extend((round(t, 6), d) for d in ch.deliver(t))
        t += 0.001
    return out


def test_each_message_stream_draws_its_own_faults_so_stopping_one_leaves_the_others_alone():
    codec = Codec(1, 1, "common")
    att = [(k * 0.02, codec.encode("ATTITUDE", time_boot_ms=k, roll=0.0, pitch=0.0, yaw=0.0, rollspeed=0.0,
                                   pitchspeed=0.0, yawspeed=0.0)) for k in range(300)]
    quat = [(k * 0.02 + 0.001, codec.encode("ATTITUDE_QUATERNION", time_boot_ms=k, q1=1.0, q2=0.0, q3=0.0, q4=0.0,
                                            rollspeed=0.0, pitchspeed=0.0, yawspeed=0.0)) for k in range(300)]
    fault = FaultProfile(latency_s=0.01, jitter_s=0.005, loss=0.1, reorder=0.05, duplicate=0.05, corrupt=0.05)
    alone = _arrivals(FaultyChannel(fault, seed=4), att)
    both = _arrivals(FaultyChannel(fault, seed=4), sorted(att + quat, key=lambda x: x[0]))
    att_bytes = {d for _, d in att}
    assert len(alone) > 200 and [x for x in both if x[1] in att_bytes] == [x for x in alone if x[1] in att_bytes]
    assert len({t for t, _ in alone}) > 100  # jitter did vary per datagram
    assert stream_key(att[0][1]) == 30 and stream_key(b"\x00junk") == -1
