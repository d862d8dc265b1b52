"""The car's stamps with a known link delay (`estimation.car_latency_s`, `CarClockMapper`, issue 11)."""

import math

import numpy as np
import pytest

from companion.car_track import CarTrack
from companion.estimates import CarClockMapper, feed_cars
from estimation.config import CarFilterConfig
from link.ports import TargetObservation

OFFSET_S = 1234.5  # our clock minus the car's


def _obs(sender_s: float, arrival_s: float, x_m: float = 0.0) -> TargetObservation:
    return TargetObservation(t_s=arrival_s, t_arrival_s=arrival_s, t_sender_s=sender_s,
                             position_enu_m=np.array([x_m, 0.0, 0.0]), velocity_enu_m_s=np.full(3, math.nan),
                             heading_rad=math.nan, source="x")


def _jittered_link(latency_s=0.05, jitter_s=0.01, n=200, seed=3):
    rng = np.random.default_rng(seed)
    senders = 10.0 + 0.1 * np.arange(n)
    delays = np.maximum(latency_s + jitter_s * rng.standard_normal(n), 0.0)
    return senders, senders + OFFSET_S + delays


def test_without_a_known_delay_the_smallest_delay_stays_in_every_stamp_as_a_lag():
    senders, arrivals = _jittered_link()
    mapper = CarClockMapper()
    stamps = [mapper.stamp(_obs(s, a)) for s, a in zip(senders, arrivals)]
    lag = np.array(stamps[100:]) - (senders[100:] + OFFSET_S)
    assert 0.015 < float(np.median(lag)) < 0.04  # ~ 50 ms - 2.5 x 10 ms


def test_with_the_mean_delay_known_the_stamps_are_the_sample_times_and_never_after_arrival():
    senders, arrivals = _jittered_link()
    mapper = CarClockMapper(latency_s=0.05)
    stamps = np.array([mapper.stamp(_obs(s, a)) for s, a in zip(senders, arrivals)])
    lag = stamps[100:] - (senders[100:] + OFFSET_S)
    assert abs(float(np.median(lag))) < 0.003
    assert np.all(stamps <= arrivals + 1e-9)


def test_a_known_delay_never_puts_the_offset_above_the_smallest_arrival_minus_sender():
    # Every sample late by a backlog (one arrival for 50 of them): the median says seconds, the
    # clip keeps the offset at the smallest arrival - sender (what the mapper does without a delay).
    mapper = CarClockMapper(latency_s=0.05)
    senders = 40.0 + 0.1 * np.arange(50)
    stamps = mapper.stamp_all([_obs(s, 45.0 + OFFSET_S) for s in senders])
    smallest = 45.0 + OFFSET_S - senders[-1]
    assert stamps[-1] == pytest.approx(senders[-1] + smallest, abs=1e-6)
    assert stamps == CarClockMapper().stamp_all([_obs(s, 45.0 + OFFSET_S) for s in senders])


@pytest.mark.parametrize("latency_s", [0.0, 0.05])
def test_a_backlog_read_at_connect_restarts_no_track_with_or_without_a_known_delay(latency_s):
    """Issue 9's backlog (10 s of a 3 m/s car read in one drain), then the live stream."""
    track, mapper = CarTrack(CarFilterConfig()), CarClockMapper(latency_s=latency_s)
    rate, now = 20.0, 50.0
    senders = [now - 10.0 + k / rate for k in range(int(10.0 * rate))]
    feed_cars(track, mapper, [_obs(s, now + 0.005, 3.0 * s) for s in senders])
    for k in range(1, 60):
        s = now + k / rate
        feed_cars(track, mapper, [_obs(s, s + 0.005, 3.0 * s)])
    assert track.filter.counters.reinitialised == 0
