"""Is the chase converging? A watch on the planner's own outcomes (issue 9).

The divergent chases of issue 9 had one signature: most plans needed slack (or fell back) while
the distance to the car kept growing. :class:`ConvergenceMonitor` keeps the last ``window_s`` of
plans; when more than ``bad_fraction`` of them were soft or fallbacks and the distance to the car
grew by more than ``growth`` (and beyond ``min_distance_m``), the chase is *not converging*:
the planner holds for ``hold_s`` (hold plans at the measured state), then tries again from the
measurement. A far start that the autopilot's limits make slow (a fast car pulling away while
the quad accelerates) uses no slack and is not flagged.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass


@dataclass(frozen=True)
class ConvergenceConfig:
    window_s: float = 5.0
    bad_fraction: float = 0.5
    growth: float = 1.5
    min_distance_m: float = 2.0
    hold_s: float = 5.0


class ConvergenceMonitor:
    """Feed one plan outcome per cycle; ``diverging`` says whether to hold instead of chasing."""

    def __init__(self, cfg: ConvergenceConfig = ConvergenceConfig()) -> None:
        self.cfg = cfg
        self._hist: deque[tuple[float, float, bool]] = deque()  # (t_s, distance_m, bad)
        self._bad = 0  # how many of _hist are bad (kept as it goes: issue 11, time)
        self.hold_until_s = -float("inf")
        self.episodes = 0
        self.last_episode: tuple[float, float, float] | None = None  # (t_s, distance_m, bad fraction)

    def holding(self, t_s: float) -> bool:
        return t_s < self.hold_until_s

    def update(self, t_s: float, distance_m: float, bad: bool) -> bool:
        """Record one plan at ``t_s``; True when the chase just turned out not to converge."""
        c = self.cfg
        h = self._hist
        h.append((t_s, distance_m, bad))
        self._bad += bool(bad)
        while h and h[0][0] < t_s - c.window_s:
            self._bad -= bool(h.popleft()[2])
        if len(h) < 2 or h[-1][0] - h[0][0] < 0.9 * c.window_s:
            return False
        frac = self._bad / len(h)
        d0, d1 = h[0][1], h[-1][1]
        if frac > c.bad_fraction and d1 > c.min_distance_m and d1 > c.growth * d0:
            self.hold_until_s = t_s + c.hold_s
            self.episodes += 1
            self.last_episode = (t_s, d1, frac)
            h.clear()
            self._bad = 0
            return True
        return False
