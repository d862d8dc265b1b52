"""Seeded link faults for one direction of a MAVLink link, in simulated time.

A :class:`FaultyChannel` takes datagrams with the time they were sent and hands them out when
they are due: after a latency plus jitter, unless lost (independently or in a burst outage);
some are held back extra (reordering), sent twice (duplication) or have a byte flipped so the
MAVLink CRC fails (corruption). One channel per direction, each with its own seed, so the
uplink's faults do not depend on how much telemetry was sent; within a channel each message
stream (the message id of the datagram's first frame) draws its faults from its own generator,
so a stream switched off or on (SET_MESSAGE_INTERVAL) does not move the other streams' jitter
and losses (issue 10). Burst outages are the channel's: they hit every stream alike.
"""

from __future__ import annotations

import heapq
import math
from dataclasses import dataclass
from types import MappingProxyType
from typing import Mapping

import numpy as np


class FaultProfileError(ValueError):
    """An unknown profile name or a parameter out of range."""


@dataclass(frozen=True)
class FaultProfile:
    """Fault parameters of one link direction.

    Attributes
    ----------
    latency_s : float
        Constant one-way delay.
    jitter_s : float
        Standard deviation of a Gaussian delay added per datagram (delay never below 0).
    loss : float
        Independent drop probability per datagram, [0, 1].
    outage_rate_hz : float
        Rate of burst outages (Poisson) during which every datagram is dropped.
    outage_duration_s : float
        Length of each outage.
    reorder : float
        Probability a datagram is held back by an extra ``reorder_delay_s``.
    reorder_delay_s : float
        Extra delay of a reordered datagram.
    duplicate : float
        Probability a datagram is delivered twice.
    corrupt : float
        Probability a datagram gets one byte flipped (fails the MAVLink CRC).
    in_order : bool
        Jitter never reorders: a datagram is not delivered before the one sent before it (a
        serial or USB link); the ``reorder`` fault still holds datagrams back.
    """

    latency_s: float = 0.0
    jitter_s: float = 0.0
    loss: float = 0.0
    outage_rate_hz: float = 0.0
    outage_duration_s: float = 0.0
    reorder: float = 0.0
    reorder_delay_s: float = 0.02
    duplicate: float = 0.0
    corrupt: float = 0.0
    in_order: bool = False

    def __post_init__(self) -> None:
        for name in ("latency_s", "jitter_s", "outage_rate_hz", "outage_duration_s", "reorder_delay_s"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0.0):
                raise FaultProfileError(f"{name} must be finite and >= 0, got {v}")
        for name in ("loss", "reorder", "duplicate", "corrupt"):
            v = getattr(self, name)
            if not (0.0 <= v <= 1.0):
                raise FaultProfileError(f"{name} must be a probability in [0, 1], got {v}")

    @property
    def is_clean(self) -> bool:
        return self == _CLEAN


_CLEAN = FaultProfile()  # compared with on every datagram: built once


PROFILES: Mapping[str, FaultProfile] = MappingProxyType({
    "clean": FaultProfile(),
    # The paper's experiment (DESIGN.md §4): 50 ms latency, 10 ms jitter, 5 % loss.
    "rc-lab": FaultProfile(latency_s=0.05, jitter_s=0.01, loss=0.05),
    "lossy": FaultProfile(latency_s=0.03, jitter_s=0.015, loss=0.2, reorder=0.05, duplicate=0.02, corrupt=0.02),
    # A 1.5 s blackout about every 10 s on top of a mildly bad link.
    "outage": FaultProfile(latency_s=0.02, jitter_s=0.005, loss=0.02, outage_rate_hz=0.1, outage_duration_s=1.5),
})


def profile(name: str) -> FaultProfile:
    """The named profile; raises :class:`FaultProfileError` naming the known ones."""
    try:
        return PROFILES[name]
    except KeyError:
        raise FaultProfileError(f"unknown fault profile {name!r}; known: {', '.join(PROFILES)}") from None


def worse(a: FaultProfile, b: FaultProfile) -> FaultProfile:
    """The field-by-field worse of two profiles (larger delay, probability, rate, duration;
    in order if either link is)."""
    return FaultProfile(**{k: max(getattr(a, k), getattr(b, k)) for k in FaultProfile.__dataclass_fields__})


@dataclass(frozen=True)
class ChannelCounters:
    """What a channel did so far."""

    submitted: int
    delivered: int
    lost: int
    outage_lost: int
    duplicated: int
    corrupted: int
    reordered: int


_BLOCK = 64  # draws taken from a stream's generator at once (a numpy call per datagram was measurable)


class _StreamDraws:
    """One message stream's fault draws: (loss, reorder, duplicate, corrupt, corrupt position,
    jitter) per datagram, five uniforms and a standard normal, drawn in blocks."""

    def __init__(self, seed: int, key: int) -> None:
        self._rng = np.random.default_rng(np.random.SeedSequence([seed, key + 1]))
        self._rows: list[tuple[float, ...]] = []
        self._i = 0

    def next(self) -> tuple[float, ...]:
        if self._i == len(self._rows):
            u = self._rng.random((_BLOCK, 5)).tolist()
            z = self._rng.standard_normal(_BLOCK).tolist()
            self._rows = [(*row, zi) for row, zi in zip(u, z)]
            self._i = 0
        self._i += 1
        return self._rows[self._i - 1]


def stream_key(datagram: bytes) -> int:
    """The message id of the datagram's first frame (MAVLink 2 or 1), -1 for anything else."""
    if len(datagram) >= 10 and datagram[0] == 0xFD:
        return datagram[7] | datagram[8] << 8 | datagram[9] << 16
    if len(datagram) >= 6 and datagram[0] == 0xFE:
        return datagram[5]
    return -1


class FaultyChannel:
    """One direction of a faulty link: ``submit(t, datagram)``, then ``deliver(t)``.

    Parameters
    ----------
    fault : FaultProfile
        The faults to apply.
    seed : int
        Seed of this channel's own random generator.
    """

    def __init__(self, fault: FaultProfile, seed: int = 0) -> None:
        self.fault = fault
        self._seed = int(seed)
        self._rng = np.random.default_rng(seed)  # the outages
        self._streams: dict[int, _StreamDraws] = {}
        self._heap: list[tuple[float, int, bytes]] = []
        self._seq = 0
        self._next_outage_t: float | None = None
        self._last_due = -math.inf  # in_order: the latest base delivery time so far
        self._outage_end_t = -math.inf
        self.extra: FaultProfile | None = None  # a scheduled fault window's profile (sitl_mock.faults)
        self._c = dict(submitted=0, delivered=0, lost=0, outage_lost=0, duplicated=0, corrupted=0, reordered=0)

    def counters(self) -> ChannelCounters:
        return ChannelCounters(**self._c)

    def in_outage(self, t_s: float) -> bool:
        """Whether ``t_s`` falls inside a burst outage (draws outage times lazily, in order)."""
        f = self.fault
        if f.outage_rate_hz <= 0.0 or f.outage_duration_s <= 0.0:
            return False
        if self._next_outage_t is None:
            self._next_outage_t = float(self._rng.exponential(1.0 / f.outage_rate_hz))
        while t_s >= self._next_outage_t:
            self._outage_end_t = self._next_outage_t + f.outage_duration_s
            self._next_outage_t = self._outage_end_t + float(self._rng.exponential(1.0 / f.outage_rate_hz))
        return t_s < self._outage_end_t

    def set_extra(self, extra: FaultProfile | None) -> None:
        """Apply ``extra`` on top of the channel's own profile until it is cleared (None).

        The two combine field by field, the worse value of each winning (`worse`), so a fault
        window on a lossy link is at least as bad as either. The window's random draws come
        from the channel's own generators: the same schedule and seed give the same bytes.
        """
        self.extra = None if extra is None else worse(self.fault, extra)

    def submit(self, t_s: float, datagram: bytes) -> None:
        """Queue a datagram sent at ``t_s`` (it may be dropped, delayed, duplicated, corrupted)."""
        f = self.fault if self.extra is None else self.extra
        self._c["submitted"] += 1
        if f.is_clean:
            self._push(t_s, bytes(datagram))
            return
        if self.in_outage(t_s):
            self._c["outage_lost"] += 1
            return
        # Draw every random number for every datagram so one fault's setting does not shift
        # the others' random streams; each message stream from its own generator.
        key = stream_key(datagram)
        draws = self._streams.get(key)
        if draws is None:
            draws = self._streams[key] = _StreamDraws(self._seed, key)
        u_loss, u_reorder, u_dup, u_corrupt, corrupt_at, z = draws.next()
        jitter = z * f.jitter_s
        if u_loss < f.loss:
            self._c["lost"] += 1
            return
        data = bytearray(datagram)
        if u_corrupt < f.corrupt and len(data) > 0:
            # Flip a payload or CRC byte (after the 10-byte MAVLink 2 header) so the frame still
            # parses but fails its CRC, like line noise that the checksum catches.
            lo = 10 if len(data) > 12 else 0
            i = lo + int(corrupt_at * (len(data) - lo))
            data[i] ^= 0xA5
            self._c["corrupted"] += 1
        delay = max(0.0, f.latency_s + jitter)
        if f.in_order:
            delay = max(delay, self._last_due - t_s)
            self._last_due = t_s + delay
        if u_reorder < f.reorder:
            delay += f.reorder_delay_s
            self._c["reordered"] += 1
        self._push(t_s + delay, bytes(data))
        if u_dup < f.duplicate:
            self._c["duplicated"] += 1
            self._push(t_s + delay, bytes(data))

    def _push(self, due_s: float, data: bytes) -> None:
        heapq.heappush(self._heap, (due_s, self._seq, data))
        self._seq += 1

    def deliver(self, t_s: float) -> list[bytes]:
        """Datagrams due by ``t_s``, in arrival order."""
        out = []
        while self._heap and self._heap[0][0] <= t_s + 1e-12:
            out.append(heapq.heappop(self._heap)[2])
        self._c["delivered"] += len(out)
        return out

    def pending(self) -> int:
        return len(self._heap)
