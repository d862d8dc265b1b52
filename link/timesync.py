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

**The read wait** (issue 9). An answer is seen when the link is *read*, not when it arrives: a
companion that reads once per loop cycle adds the wait for its next read (0 to one loop period)
to ``t1``, so ``t1 - t0`` overstates the round trip by it and the offset is off by half of it
(against the mock: latency ~13 ms for a true 3 ms at a 20 ms loop). The two legs can be measured
apart instead, each free of that wait where it can be: ``a = tc1 - t0`` (the peer's time when
the request reached it, minus our send time: uplink + offset, no read involved) and, for every
message the peer stamps with its clock (:meth:`note_stamp`; the adapter and the tlog replay pass
every LOCAL_POSITION_NED's ``time_boot_ms``), ``b = t_read - t_stamp`` (downlink - offset + the read wait + the peer's
stamp-to-send lag). Over the many stamped messages of a window, at phases that drift against the
reads, the smallest ``b`` is one read just after it arrived: ``min b`` = downlink - offset. Then,
on a symmetric link, offset = ``(median a - min b) / 2`` and latency = ``(median a + min b) / 2``
(the median of ``a``: the typical uplink, and robust to a peer whose clock stalls under load, as
the real-time mock's does when its process falls behind). Used when the window has stamps and the
legs are consistent (``0 <= median a + min b <= min(t1 - t0)``, within 2 ms: the peer stamps its
messages on the clock it answers TIMESYNC with); otherwise the estimates above.

**The lead.** The adapters still report :attr:`read_latency_s` as ``Telemetry.link_latency_s``
(the loop's setpoint lead, ``companion.loop``): against the mock that lead, one-way latency plus
half the read wait, is what makes a MAVLink chase fly like the in-process one (the read wait
stands in for the age of the telemetry the plan starts from, which the lead does not add).
With :attr:`latency_s` there instead, the circle is 4 mm RMS worse over MAVLink than in process
(tests/integration/test_sim_transports.py). Switching is the loop's change (lead = one-way
latency + the position's age, now measurable with this offset): docs/RESULTS.md, issue 9, refgap.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

import numpy as np

NS_PER_S = 1_000_000_000
CLOCK_JUMP_S = 0.1  # far beyond any drift between two TIMESYNC answers, far below a reboot
STAMP_BUCKET_S = 1.0  # note_stamp keeps the smallest read-minus-stamp per bucket of our time...
STAMP_BUCKETS = 16  # ...for this many buckets (the TIMESYNC window at its 1 Hz)
STAMP_SLACK_S = 0.002  # two of the peers' millisecond stamps


@dataclass(frozen=True)
class TimesyncSample:
    """One answer read at ``t_s``: round trip (read wait included), offset, and ``up_s`` =
    ``tc1 - t0`` (uplink + offset)."""

    t_s: float
    rtt_s: float
    offset_s: float
    up_s: float = math.nan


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
        self._stamps: deque[list[float]] = deque(maxlen=STAMP_BUCKETS)  # [bucket, min(read - stamp)]
        self.max_rtt_s = max_rtt_s
        self.rejected = 0
        self.resets = 0
        # The medians change only when a sample comes or goes (handle); the loop reads the
        # estimates every cycle (a median per telemetry read was ~1.5 % of the lock-step run, issue 10).
        self._rtt_s: float | None = None
        self._up_s: float | None = None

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

    def note_stamp(self, t_peer_s: float, now_s: float) -> None:
        """A message the peer stamped ``t_peer_s`` on its clock was read at ``now_s`` (ours)."""
        if not math.isfinite(t_peer_s):
            return
        b = now_s - t_peer_s
        k = math.floor(now_s / STAMP_BUCKET_S)
        if self._stamps and self._stamps[-1][0] == k:
            if b < self._stamps[-1][1]:
                self._stamps[-1][1] = b
        else:
            self._stamps.append([k, b])

    def _legs(self) -> tuple[float, float] | None:
        """(median a, min b) when both legs are measured and consistent (module docstring)."""
        if not self._samples or not self._stamps:
            return None
        if self._up_s is None:
            self._up_s = float(np.median([s.up_s for s in self._samples]))
        a, b = self._up_s, min(x[1] for x in self._stamps)
        # Consistent within the peers' millisecond stamps (time_boot_ms), else two different clocks.
        if not -STAMP_SLACK_S <= a + b <= min(s.rtt_s for s in self._samples) + STAMP_SLACK_S:
            return None
        return a, b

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
            self._stamps.clear()
            self.resets += 1
        self._samples.append(TimesyncSample(now_s, rtt, offset, tc1_ns / NS_PER_S - t0))
        self._rtt_s = self._up_s = None
        # The answer is itself stamped (tc1) and read now.
        self.note_stamp(tc1_ns / NS_PER_S, now_s)
        return None

    @property
    def n_samples(self) -> int:
        return len(self._samples)

    @property
    def offset_s(self) -> float:
        """Peer clock minus ours (s); NaN before the first answer."""
        if not self._samples:
            return math.nan
        legs = self._legs()
        if legs is not None:
            return 0.5 * (legs[0] - legs[1])
        return min(self._samples, key=lambda s: s.rtt_s).offset_s

    @property
    def rtt_s(self) -> float:
        """Median round-trip time (s); NaN before the first answer."""
        if not self._samples:
            return math.nan
        if self._rtt_s is None:
            self._rtt_s = float(np.median([s.rtt_s for s in self._samples]))
        return self._rtt_s

    @property
    def read_latency_s(self) -> float:
        """Half the median round trip as read (s), the read wait included: the estimate before
        issue 9, still what `Telemetry.link_latency_s` reports (module docstring, "The lead")."""
        return 0.5 * self.rtt_s

    @property
    def latency_s(self) -> float:
        """One-way latency estimate (s): half the round trip without the read wait (module
        docstring), else half the median round trip."""
        legs = self._legs()
        if legs is not None:
            return max(0.0, 0.5 * (legs[0] + legs[1]))
        return self.read_latency_s

    def to_local_s(self, t_peer_s: float) -> float:
        """A time on the peer's clock (e.g. ``time_boot_ms/1000``) on ours; NaN if unsynced."""
        return t_peer_s - self.offset_s
