"""When the loop cycles and which cycles plan (`companion.loop.ChaseLoop`'s scheduler).

`CycleSchedule` is the flight's: one slot per setpoint period on the injected clock, every
``per_plan``-th cycle plans; a cycle that starts after its slot is counted late and the
schedule restarts from now (no burst of catch-up setpoints, no skipped send); `resync` restarts
it after a blocking command. `RecordedSchedule` is the replay's: the clock is set from outside
and a cycle plans exactly when a recorded planning step was at that time (`companion.replay`).
"""

from __future__ import annotations

import logging
import math

_log = logging.getLogger("companion")


class CycleSchedule:
    """Fixed-rate slots of ``period_s`` on ``clock``; cycle 0, ``per_plan``, ``2 per_plan``, ... plan."""

    def __init__(self, clock, period_s: float, per_plan: int) -> None:
        self.clock = clock
        self.period_s = period_s
        self.per_plan = per_plan
        self.late_cycles = 0
        self.max_late_s = 0.0
        self._k = 0
        self._next_s: float | None = None

    def begin_cycle(self, now_s: float) -> bool:
        """A cycle starts at ``now_s``: True when it is a planning step."""
        planning = self._k % self.per_plan == 0
        self._k += 1
        return planning

    def wait_next(self) -> None:
        """Sleep (through the clock) to the next slot; a missed slot is counted, not caught up."""
        now = self.clock.now()
        if self._next_s is None:
            self._next_s = now
        self._next_s += self.period_s
        if now > self._next_s + 1e-9:
            self.late_cycles += 1
            self.max_late_s = max(self.max_late_s, now - self._next_s)
            _log.debug("cycle late by %.1f ms", 1e3 * (now - self._next_s))
            self._next_s = now + self.period_s  # one full period after the late send, no burst
        remaining = self._next_s - now
        if remaining > 1e-9:
            self.clock.sleep(remaining)

    def resync(self) -> None:
        """Restart the schedule from now (after a blocking command such as arming)."""
        self._next_s = None


class RecordedSchedule:
    """A replay's schedule: planning exactly at the recorded planning times (s, run clock)."""

    def __init__(self, planning_times_s, period_s: float, per_plan: int) -> None:
        self._times = sorted(float(t) for t in planning_times_s if math.isfinite(float(t)))
        self._i = 0
        self.period_s = period_s
        self.per_plan = per_plan
        self.late_cycles = 0
        self.max_late_s = 0.0

    def begin_cycle(self, now_s: float) -> bool:
        while self._i < len(self._times) and self._times[self._i] < now_s - 1e-9:
            self._i += 1
        return self._i < len(self._times) and abs(self._times[self._i] - now_s) <= 1e-9

    def wait_next(self) -> None:
        """The replay sets the clock itself."""

    def resync(self) -> None:
        """Nothing to restart: the replay sets the clock itself."""
