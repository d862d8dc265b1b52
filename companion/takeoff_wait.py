"""How long a take-off may take, and the one bounded wait for "airborne" (issue 9).

`chase takeoff --alt M` returns once the vehicle is airborne at (about) ``M`` metres, so
``chase arm && chase takeoff --alt 2 && chase chase`` works: the service accepts ``chase``
only in state ``airborne``. The same wait serves the command through the service (reading
``status``) and straight to the vehicle (reading telemetry); ``chase run --auto`` waits the
same bound inside the service's loop (`companion.app.App.wait_airborne`).

Pure apart from the injected clock: ``progress()`` reads the vehicle, this module only decides.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable

from companion.errors import ChaseError

AIRBORNE_MARGIN_M = 0.3  # "at take-off altitude" once within this of it
TAKEOFF_WAIT_BASE_S = 10.0  # spin-up, the autopilot's take-off checks, the land detector
TAKEOFF_MIN_CLIMB_M_S = 0.5  # slowest climb we wait for (PX4 MPC_TKO_SPEED 1.5, ArduCopter ~1-2.5 m/s)
POLL_S = 0.1
# Mission states (values) that count as "up" for a take-off, and those it may pass on the way.
UP_STATES = frozenset({"airborne", "chasing", "coasting", "holding", "climbing"})
CLIMB_STATES = UP_STATES | {"armed"}


def takeoff_wait_s(alt_m: float) -> float:
    """The longest wait for a take-off to ``alt_m`` (m above home) before it counts as failed, s."""
    return TAKEOFF_WAIT_BASE_S + max(0.0, float(alt_m)) / TAKEOFF_MIN_CLIMB_M_S


def mission_progress(mission: str, height_m: float) -> TakeoffProgress:
    """The climb as the mission state (a `MissionState` value) and the height above home say."""
    gave_up = "" if mission in CLIMB_STATES else f"the mission went to {mission}"
    return TakeoffProgress(mission in UP_STATES, height_m, mission, gave_up)


class TakeoffFailed(ChaseError):
    """The vehicle did not become airborne in time, or the mission went elsewhere (exit code 1)."""


@dataclass(frozen=True)
class TakeoffProgress:
    """One look at the climb: ``airborne`` (the mission / land detector says in the air),
    ``height_m`` above home (nan if unknown), ``state`` (a word for messages), and
    ``gave_up`` (a reason when the climb can no longer succeed: landing, failsafe, disarmed)."""

    airborne: bool
    height_m: float
    state: str
    gave_up: str = ""


def wait_airborne(progress: Callable[[], TakeoffProgress], sleep: Callable[[float], None], now: Callable[[], float],
                  alt_m: float, timeout_s: float) -> TakeoffProgress:
    """Poll ``progress`` until airborne within `AIRBORNE_MARGIN_M` of ``alt_m``.

    At the deadline an airborne vehicle lower than asked is accepted (an autopilot may round
    the take-off altitude; `chase chase` works from there); anything else raises.

    Raises
    ------
    TakeoffFailed
        ``gave_up`` was set, or not airborne after ``timeout_s`` (s); the message names the
        state and height seen last.
    """
    deadline = now() + timeout_s
    while True:
        p = progress()
        if p.gave_up:
            raise TakeoffFailed(f"takeoff to {alt_m:g} m failed: {p.gave_up}")
        at_alt = math.isfinite(p.height_m) and p.height_m >= alt_m - AIRBORNE_MARGIN_M
        if p.airborne and (at_alt or not math.isfinite(p.height_m)):
            return p
        if now() >= deadline:
            if p.airborne:
                return p
            height = f"{p.height_m:.1f} m" if math.isfinite(p.height_m) else "unknown height"
            raise TakeoffFailed(f"takeoff to {alt_m:g} m: not airborne after {timeout_s:g} s (state {p.state}, {height})")
        sleep(POLL_S)
