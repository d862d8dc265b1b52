"""TIMESYNC: the autopilot's clock offset and the link's round-trip latency (DESIGN.md §5).

Protocol (MAVLink TIMESYNC): a request carries ``tc1 = 0`` and ``ts1 = `` the requester's
time in ns; the answer echoes ``ts1`` and fills ``tc1`` with the responder's time. With our
send time ``t0``, the responder's ``tc1`` and our receive time ``t1``, the round trip is
``t1 - t0`` and the offset (peer minus ours) ``tc1 - (t0 + t1)/2`` under a symmetric link.
The offset estimate uses the lowest-RTT sample of a recent window (the least queued one);
latency is half the median RTT. A sample whose offset differs from the window's by more than
`CLOCK_JUMP_S` (plus its own round trip) means the peer's clock jumped (an autopilot reboot
restarts ``time_boot``): the window is cleared and starts again from that sample, instead of
mapping the new clock with the old offset for a whole window (``resets`` counts them).
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

import numpy as np

NS_PER_S = 1_000_000_000
CLOCK_JUMP_S = 0.1  # far beyond any drift between two TIMESYNC answers, far below a reboot


@dataclass(frozen=True)
class TimesyncSample:
    t_s: float
    rtt_s: float
    offset_s: float


class TimeSync:
    """Offset/latency estimator. Pure: every method takes our clock time ``now_s``.

    Parameters
    ----------
    window : int
        How many recent samples the estimates use.
    max_rtt_s : float
        Answers slower than this are ignored (stale, or not ours).
    """

    def __init__(self, window: int = 16, max_rtt_s: float = 2.0) -> None:
        if window < 1 or not max_rtt_s > 0.0:
            raise ValueError("window must be >= 1 and max_rtt_s > 0")
        self._samples: deque[TimesyncSample] = deque(maxlen=window)
        self._pending: dict[int, float] = {}
        self.max_rtt_s = max_rtt_s
        self.rejected = 0
        self.resets = 0
        # The estimates change only when a sample comes or goes (handle); the loop reads them
        # every cycle (a median per telemetry read was ~1.5 % of the lock-step run, issue 10).
        self._rtt_s: float | None = None
        self._offset_s: float | None = None

    @staticmethod
    def _ns(t_s: float) -> int:
        # +1 ns so a request at t = 0 is not confused with an empty timestamp.
        return int(round(t_s * NS_PER_S)) + 1

    def make_request(self, now_s: float) -> tuple[int, int]:
        """``(tc1, ts1)`` of a request to send now; remembered until answered or stale."""
        ts1 = self._ns(now_s)
        self._pending = {k: v for k, v in self._pending.items() if now_s - v <= self.max_rtt_s}
        self._pending[ts1] = now_s
        return 0, ts1

    def handle(self, tc1_ns: int, ts1_ns: int, now_s: float) -> tuple[int, int] | None:
        """Process a received TIMESYNC. Returns ``(tc1, ts1)`` to send back for a peer's request."""
        if tc1_ns == 0:
            return self._ns(now_s), ts1_ns
        t0 = self._pending.pop(ts1_ns, None)
        if t0 is None:
            self.rejected += 1  # an answer to someone else's request, or a duplicate
            return None
        rtt = now_s - t0
        if not 0.0 <= rtt <= self.max_rtt_s:
            self.rejected += 1
            return None
        offset = tc1_ns / NS_PER_S - 0.5 * (t0 + now_s)
        if self._samples and abs(offset - self.offset_s) > CLOCK_JUMP_S + rtt:
            self._samples.clear()  # the peer's clock jumped (a reboot): the old samples describe another clock
            self.resets += 1
        self._samples.append(TimesyncSample(now_s, rtt, offset))
        self._rtt_s = self._offset_s = None
        return None

    @property
    def n_samples(self) -> int:
        return len(self._samples)

    @property
    def offset_s(self) -> float:
        """Peer clock minus ours (s); NaN before the first answer."""
        if not self._samples:
            return math.nan
        if self._offset_s is None:
            self._offset_s = min(self._samples, key=lambda s: s.rtt_s).offset_s
        return self._offset_s

    @property
    def rtt_s(self) -> float:
        """Median round-trip time (s); NaN before the first answer."""
        if not self._samples:
            return math.nan
        if self._rtt_s is None:
            self._rtt_s = float(np.median([s.rtt_s for s in self._samples]))
        return self._rtt_s

    @property
    def latency_s(self) -> float:
        """One-way latency estimate, half the median round trip (s)."""
        return 0.5 * self.rtt_s

    def to_local_s(self, t_peer_s: float) -> float:
        """A time on the peer's clock (e.g. ``time_boot_ms/1000``) on ours; NaN if unsynced."""
        return t_peer_s - self.offset_s
