"""The one clock of a run: real time when flying, simulated time in lock-step runs.

Everything that waits (command ACKs, the loop's next cycle) calls ``clock.sleep``; with a
``SimClock`` that advances simulated time and steps whatever was registered (the simulated
world), so the same code flies a real vehicle and a 60 s simulation in a few seconds.
"""

from __future__ import annotations

import time
from typing import Callable


class RealClock:
    """Monotonic wall-clock time in seconds."""

    def __init__(self) -> None:
        self._t0 = time.monotonic()

    def now(self) -> float:
        return time.monotonic() - self._t0

    def sleep(self, duration_s: float) -> None:
        if duration_s > 0.0:
            time.sleep(duration_s)


class SimClock:
    """Simulated time advanced in fixed ticks; tickers run after each tick.

    ``sleep(d)`` advances time by ``d`` (rounded up to whole ticks) and calls every ticker with
    the new time, in registration order, once per tick. Deterministic: no wall clock at all.
    """

    def __init__(self, tick_s: float = 0.001, t0_s: float = 0.0) -> None:
        if tick_s <= 0.0:
            raise ValueError(f"tick_s must be positive, got {tick_s}")
        self.tick_s = tick_s
        self._ticks = 0
        self._t0 = t0_s
        self._tickers: list[Callable[[float], None]] = []

    def now(self) -> float:
        return self._t0 + self._ticks * self.tick_s

    def add_ticker(self, ticker: Callable[[float], None]) -> None:
        self._tickers.append(ticker)

    def sleep(self, duration_s: float) -> None:
        n = max(1, int(round(duration_s / self.tick_s))) if duration_s > 0.0 else 1
        for _ in range(n):
            self._ticks += 1
            t = self.now()
            for ticker in self._tickers:
                ticker(t)


# The machine's own clocks, read here and nowhere else in companion/ (tests/unit/test_architecture.py):
# wall-clock facts that are not the run's time (a tlog's Unix epoch, a progress bar, a benchmark's
# wall time, a socket's deadline). The run's time is always the injected `RealClock` / `SimClock`.
def unix_time_s() -> float:
    """Seconds since the Unix epoch (UTC), as a log stamp needs."""
    return time.time()


def monotonic_s() -> float:
    """A monotonic wall clock (s), for deadlines and pacing outside the run's clock."""
    return time.monotonic()


def wall_timer_s() -> float:
    """A high-resolution wall clock (s), to time a benchmark or a simulation."""
    return time.perf_counter()


def cpu_time_s() -> float:
    """This process's CPU time (s): a benchmark's cost that a loaded machine does not inflate."""
    return time.process_time()
