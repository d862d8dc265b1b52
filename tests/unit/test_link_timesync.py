"""`link.timesync.TimeSync` keeps its estimates between samples and refreshes them on each one."""

import math

import numpy as np

from link.timesync import NS_PER_S, TimeSync


def _answer(ts: TimeSync, t0: float, rtt: float, peer_offset_s: float) -> None:
    _, ts1 = ts.make_request(t0)
    tc1 = int(round((t0 + 0.5 * rtt + peer_offset_s) * NS_PER_S))
    assert ts.handle(tc1, ts1, t0 + rtt) is None


def test_the_estimates_follow_every_new_sample_and_a_clock_jump():
    ts = TimeSync(window=4)
    assert math.isnan(ts.rtt_s) and math.isnan(ts.offset_s)
    rtts = [0.010, 0.030, 0.004, 0.050, 0.020, 0.008]
    for k, rtt in enumerate(rtts):
        _answer(ts, 1.0 + k, rtt, 5.0)
        window = rtts[max(0, k - 3):k + 1]
        assert abs(ts.rtt_s - float(np.median(window))) < 1e-12 and ts.read_latency_s == 0.5 * ts.rtt_s  # read twice: the same
        # The one-way estimate leaves the read wait out (refgap): never above half the median round trip.
        assert 0.0 <= ts.latency_s <= ts.read_latency_s + 1e-12
        assert abs(ts.offset_s - 5.0) < 1e-6
    _answer(ts, 10.0, 0.040, 105.0)  # the peer rebooted: its clock jumped 100 s
    assert ts.resets == 1 and ts.n_samples == 1
    assert abs(ts.rtt_s - 0.040) < 1e-12 and abs(ts.offset_s - 105.0) < 1e-6
