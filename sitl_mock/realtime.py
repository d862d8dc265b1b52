"""Run a MockWorld against the wall clock, for external clients (MAVSDK, MAVProxy, QGC).

The world itself never reads a clock: this runner maps monotonic wall time (times an optional
speed-up) to simulated time and calls ``step_to`` whenever a datagram arrives or a short
period passes, so commands are answered within a few milliseconds.
"""

from __future__ import annotations

import math
import select
import time
from typing import Callable

from sitl_mock.world import MockWorld

POLL_PERIOD_S = 0.005


class RealtimeError(ValueError):
    """Bad runner arguments."""


def run_realtime(world: MockWorld, *, speedup: float = 1.0, duration_s: float | None = None,
                 should_stop: Callable[[], bool] = lambda: False) -> float:
    """Step ``world`` in real time until ``should_stop()`` or ``duration_s`` of simulated time.

    Parameters
    ----------
    world : MockWorld
    speedup : float
        Simulated seconds per wall second (1 = real time).
    duration_s : float or None
        Stop after this much simulated time; None runs until ``should_stop``.
    should_stop : callable
        Polled every cycle (a signal handler flips it).

    Returns
    -------
    float
        The simulated time reached, seconds.
    """
    if not (math.isfinite(speedup) and 0.01 <= speedup <= 100.0):
        raise RealtimeError(f"speedup must be in [0.01, 100], got {speedup}")
    if duration_s is not None and not (math.isfinite(duration_s) and duration_s > 0.0):
        raise RealtimeError(f"duration must be positive, got {duration_s}")
    socks = [ep for ep in world.endpoints() if hasattr(ep, "fileno")]
    t0_wall = time.monotonic()
    t_start = world.t_s
    while not should_stop():
        t_sim = t_start + (time.monotonic() - t0_wall) * speedup
        if duration_s is not None and t_sim >= duration_s:
            world.step_to(max(world.t_s, duration_s))
            break
        world.step_to(max(world.t_s, t_sim))
        if socks:
            try:
                select.select(socks, [], [], POLL_PERIOD_S)
            except InterruptedError:
                continue
        else:
            time.sleep(POLL_PERIOD_S)
    return world.t_s
