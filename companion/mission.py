"""The mission state machine (DESIGN.md §5 "Mission"): one enum, one pure `transition`.

``idle -> connected -> armed -> airborne -> chasing``, then the target-loss ladder
``chasing -> coasting -> holding -> climbing -> landing | returning`` driven by the target's age,
and ``failsafe`` whenever the operator takes over, the link is lost or the battery is low.

`transition` reads no clock and does nothing: the loop feeds it events (a `Tick` each cycle
with the target's age), and acts on the state it returns. `setpoint_kind` says what the
companion streams in each state. Rules that are easy to get wrong, stated once:

- **The operator always wins.** `OperatorTookOver` (the autopilot left offboard/GUIDED without
  our asking, via RC or a ground station) moves any armed state to `failsafe`, where the
  companion commands nothing. So do `BatteryLow` and `LinkLost`: the autopilot's own failsafe
  acts. `failsafe` is sticky: only disarming (`Disarmed` -> `connected`) leaves it, so a
  companion can never grab a vehicle back from the pilot mid-air.
- **The ladder counts from the later of "last fresh target" and "entered this rung".** A chase
  requested before any target was seen (age infinite) still coasts for ``coast_s`` and so on,
  instead of falling straight through to landing. A fresh target (age <= ``coast_s``) returns
  ``coasting``/``holding``/``climbing`` to ``chasing``; ``landing``/``returning`` are committed
  and need an explicit `ChaseRequested`.
- **"Hold" by request is the autopilot's hold.** `HoldRequested` pauses the chase: state
  ``airborne`` (the companion streams nothing; `companion.app.App.hold` puts the autopilot in
  its hold mode), so a returning target does not restart a chase the operator paused.
  ``holding`` is the ladder's rung, where the companion itself holds position waiting for the
  target.
- **``safe_hold`` is the safety net's hold** (issue 8). `SetpointsRejected` (the setpoint gate
  refused the stream for ``safety.reject_hold_s``) and `TargetReacquired` (the car track
  restarted far from its last estimate) move a ladder state there; the companion holds the last
  good setpoint. Only the loop's `ResumeChase` (after ``safety.safe_hold_s``, with a fresh
  target, the vehicle back at its hold point) returns to ``chasing``, and then through a
  speed-bounded approach (`companion.car_track`), never a sprint; a target lost for ``hold_s`` meanwhile joins the
  ladder at ``holding``, and ``land_s`` in ``safe_hold`` ends in the last step. A chase that
  keeps falling back (``mission.safe_hold_repeats`` resumes in a row back in ``safe_hold``
  within ``mission.safe_hold_grace_s``) is not resumed again: `SafeHoldRepeated`, the last step,
  with the cause ``safe_hold_repeated``. The count is part of the mission's state (`Progress`)
  and is kept by the pure `advance`, the whole transition: `transition` is its table of states.
- **``docking`` is the chase, descending** (issue 12): `DockRequested` enters it from
  ``chasing`` only; `DockAborted` (the cone or the target's age, `companion.docking`) returns to
  ``chasing``; `Landed` (touchdown on the roof) ends it in ``armed``, where the loop disarms. A
  stale target, the safety net and the operator act on it as on ``chasing``.
- **A failsafe names its cause** (`failsafe_cause`, kept in `Mission.failsafe_cause`):
  ``operator`` (a mode change by RC/GCS), ``offboard_loss`` (the autopilot's own offboard-loss
  failsafe), ``autopilot_failsafe`` (another failsafe it reported), ``battery_low``, ``link_lost``;
  and so does the companion's own giving up: ``safe_hold_repeated`` (the last step after
  `SafeHoldRepeated`). ``Mission.last_cause`` keeps the run's latest one after the state moved on
  (a failsafe ends disarmed in ``connected``): summary.json reports it.
"""

from __future__ import annotations

import enum
import logging
import math
from dataclasses import dataclass
import typing
from typing import ClassVar, Literal, Union

_log = logging.getLogger("companion")

LastStep = Literal["land", "return"]
LAST_STEPS: tuple[str, ...] = typing.get_args(LastStep)
MissionEnd = Literal["chase", "land-on-car"]  # what `run --auto` does after end_after_s of chase
MISSION_ENDS: tuple[str, ...] = typing.get_args(MissionEnd)


class MissionState(str, enum.Enum):
    IDLE = "idle"  # no link to the vehicle
    CONNECTED = "connected"  # link up, disarmed
    ARMED = "armed"  # armed on the ground
    AIRBORNE = "airborne"  # in the air, not chasing: the autopilot holds
    CHASING = "chasing"  # fresh target: MPC setpoints
    COASTING = "coasting"  # target stale: follow the prediction
    HOLDING = "holding"  # prediction too old: hold position
    CLIMBING = "climbing"  # held too long: climb to the safe altitude
    SAFE_HOLD = "safe_hold"  # the setpoint gate refused the chase, or the target re-appeared far away: hold
    DOCKING = "docking"  # landing on the moving car: the chase, descending inside the cone (companion.docking)
    LANDING = "landing"  # last step "land": the autopilot lands
    RETURNING = "returning"  # last step "return": the autopilot returns to launch
    FAILSAFE = "failsafe"  # operator, link or battery: command nothing


class SetpointKind(str, enum.Enum):
    """What the companion streams in a state (``NONE``: nothing, the autopilot is in charge)."""

    CHASE = "chase"
    PREDICTION = "prediction"
    HOLD = "hold"
    CLIMB = "climb"
    NONE = "none"


@dataclass(frozen=True)
class MissionConfig:
    """The target-loss ladder (DESIGN.md §5): thresholds on seconds without a fresh target."""

    coast_s: float = 1.0  # chasing -> coasting (follow the prediction)
    hold_s: float = 3.0  # coasting -> holding (hold position)
    climb_s: float = 10.0  # holding -> climbing (to safe_altitude_m)
    land_s: float = 30.0  # climbing -> the last step
    safe_altitude_m: float = 10.0  # climbing's target height above home (never descends to it)
    last_step: LastStep = "land"
    end: MissionEnd = "chase"  # run --auto: chase until stopped, or land-on-car after end_after_s of chase
    end_after_s: float = 30.0
    # A chase resumed from safe_hold that is back in safe_hold within safe_hold_grace_s failed to
    # make progress; after safe_hold_repeats of those in a row the mission stops resuming and
    # takes the last step (`SafeHoldRepeated`) instead of cycling chasing <-> safe_hold (issue 9).
    safe_hold_repeats: int = 3
    safe_hold_grace_s: float = 10.0
    # Battery remaining (%) below which the companion stops commanding and leaves the vehicle to
    # the autopilot's own battery failsafe (set it above that failsafe's threshold, e.g. BATT_LOW_MAH
    # / BAT_LOW_THR); 0 turns the companion's check off.
    battery_low_pct: float = 15.0

    # coast_s .. land_s: each after the previous one (validate), the whole ladder within an hour.
    RANGES: ClassVar[dict[str, str]] = {"coast_s": "(0, 3600]", "hold_s": "(0, 3600]", "climb_s": "(0, 3600]",
                                        "land_s": "(0, 3600]", "safe_altitude_m": "(0, 500]",
                                        "end_after_s": "[0, 86400]", "safe_hold_repeats": "[1, 1000]",
                                        "safe_hold_grace_s": "(0, 3600]", "battery_low_pct": "[0, 100)"}

    def validate(self) -> None:
        # Each threshold after the previous one (the first one that is not names itself), the
        # whole ladder within an hour; the safe altitude inside the take-off range (<= 500 m).
        previous = ("0", 0.0)
        for name in ("coast_s", "hold_s", "climb_s", "land_s"):
            value = getattr(self, name)
            if not previous[1] < value <= 3600.0:
                raise ValueError(
                    f"{name}: need 0 < coast_s < hold_s < climb_s < land_s <= 3600 s, got {value} after {previous[0]}")
            previous = (f"{name}={value:g}", value)


# --- Events: frozen dataclasses, so the ones that carry data look like the ones that do not.


@dataclass(frozen=True)
class LinkUp:
    """Heartbeats from the vehicle arrive."""


@dataclass(frozen=True)
class LinkLost:
    """No heartbeat from the vehicle within the link timeout."""


@dataclass(frozen=True)
class Armed:
    """The vehicle reports armed."""


@dataclass(frozen=True)
class Disarmed:
    """The vehicle reports disarmed."""


@dataclass(frozen=True)
class Airborne:
    """The vehicle left the ground (land detector / takeoff complete)."""


@dataclass(frozen=True)
class Landed:
    """The vehicle is on the ground, still armed."""


@dataclass(frozen=True)
class ChaseRequested:
    """The operator asked to chase (``chase chase``, ``run --auto``)."""


@dataclass(frozen=True)
class HoldRequested:
    """The operator asked to pause the chase and hold (``chase hold``)."""


@dataclass(frozen=True)
class LandRequested:
    """The operator asked to land (``chase land``, SIGTERM with on_sigterm=land)."""


@dataclass(frozen=True)
class DockRequested:
    """Start a descent onto the car (``chase land-on-car``, ``mission.end: land-on-car``)."""


@dataclass(frozen=True)
class DockAborted:
    """The descent left its cone too long or lost the target (`companion.docking`): chase again."""

    reason: str = "cone"


@dataclass(frozen=True)
class ReturnRequested:
    """The operator asked to return to launch."""


@dataclass(frozen=True)
class OperatorTookOver:
    """The autopilot left offboard/GUIDED without the companion asking (RC or GCS)."""


@dataclass(frozen=True)
class AutopilotFailsafe:
    """The autopilot's own failsafe took the vehicle: ``cause`` names why.

    ``offboard_loss``: it left offboard/GUIDED because our setpoints stopped reaching it (PX4
    COM_OF_LOSS_T); ``autopilot_failsafe``: any other failsafe it reported (HEARTBEAT
    system_status CRITICAL/EMERGENCY, a "failsafe" STATUSTEXT).
    """

    cause: str = "autopilot_failsafe"


@dataclass(frozen=True)
class BatteryLow:
    """The autopilot reports a low battery (its own failsafe will act)."""


@dataclass(frozen=True)
class SetpointsRejected:
    """The setpoint gate refused every setpoint for ``safety.reject_hold_s``: hold, stop chasing."""


@dataclass(frozen=True)
class TargetReacquired:
    """The car track restarted far from its last estimate (a jump): hold before approaching."""


@dataclass(frozen=True)
class ResumeChase:
    """``safe_hold`` is over (held ``safety.safe_hold_s``, target fresh, the vehicle within
    ``safety.safe_hold_resume_m`` of the hold point): chase again."""


@dataclass(frozen=True)
class SafeHoldRepeated:
    """``safe_hold`` again and again: ``mission.safe_hold_repeats`` resumed chases in a row fell
    back into it within ``mission.safe_hold_grace_s`` (`advance` turns the next `ResumeChase`
    into this): no more resumes, the ladder's last step (cause ``safe_hold_repeated``)."""


@dataclass(frozen=True)
class Tick:
    """One loop cycle: drives the target-loss ladder.

    ``target_age_s``: seconds since the last fresh target measurement (``math.inf`` if none
    yet); ``time_in_state_s``: seconds since the mission entered its current state.
    """

    target_age_s: float
    time_in_state_s: float

    def __post_init__(self) -> None:
        if math.isnan(self.target_age_s) or self.target_age_s < 0.0:
            raise ValueError(f"target_age_s must be >= 0, got {self.target_age_s}")
        if not math.isfinite(self.time_in_state_s) or self.time_in_state_s < 0.0:
            raise ValueError(f"time_in_state_s must be finite and >= 0, got {self.time_in_state_s}")


Event = Union[
    LinkUp, LinkLost, Armed, Disarmed, Airborne, Landed, ChaseRequested, HoldRequested, DockRequested, DockAborted,
    LandRequested, ReturnRequested, OperatorTookOver, AutopilotFailsafe, BatteryLow, SetpointsRejected,
    TargetReacquired, ResumeChase, SafeHoldRepeated, Tick,
]

# The name a failsafe (or the companion's own last step, ``safe_hold_repeated``) is reported
# under: the mission log line, ``chase status``'s and summary.json's failsafe_cause.
FAILSAFE_CAUSES = ("operator", "offboard_loss", "autopilot_failsafe", "battery_low", "link_lost",
                   "safe_hold_repeated", "target_lost", "safe_hold_timeout")

S = MissionState
# Armed, so the operator, the link and the battery can send us to failsafe.
ARMED_STATES = frozenset(
    {S.ARMED, S.AIRBORNE, S.CHASING, S.COASTING, S.HOLDING, S.CLIMBING, S.SAFE_HOLD, S.LANDING, S.RETURNING,
     S.DOCKING}
)
IN_AIR_STATES = ARMED_STATES - {S.ARMED}
LADDER_STATES = (S.CHASING, S.COASTING, S.HOLDING, S.CLIMBING)
# Where refused setpoints or a jumped estimate / car track send the mission to safe_hold.
SAFE_HOLD_FROM = LADDER_STATES + (S.DOCKING,)

_SETPOINTS = {
    S.CHASING: SetpointKind.CHASE,
    S.COASTING: SetpointKind.PREDICTION,
    S.HOLDING: SetpointKind.HOLD,
    S.CLIMBING: SetpointKind.CLIMB,
    S.SAFE_HOLD: SetpointKind.HOLD,
    S.DOCKING: SetpointKind.CHASE,
}


def setpoint_kind(state: MissionState) -> SetpointKind:
    """What the companion streams in ``state``; ``NONE`` in every state the autopilot leads."""
    return _SETPOINTS.get(MissionState(state), SetpointKind.NONE)


def streams_setpoints(state: MissionState) -> bool:
    """True in the states where the companion must keep the setpoint stream (>= 20 Hz) alive."""
    return setpoint_kind(state) is not SetpointKind.NONE


def _ladder(state: MissionState, tick: Tick, cfg: MissionConfig) -> MissionState:
    # Rung i starts at entry[i] s without a target and ends at limit[i]; the rung is left when
    # both the target's age and the time spent on this rung say so (see the module docstring).
    entry = {S.CHASING: 0.0, S.COASTING: cfg.coast_s, S.HOLDING: cfg.hold_s, S.CLIMBING: cfg.climb_s}
    limit = {S.CHASING: cfg.coast_s, S.COASTING: cfg.hold_s, S.HOLDING: cfg.climb_s, S.CLIMBING: cfg.land_s}
    if state is not S.CHASING and tick.target_age_s <= cfg.coast_s:
        return S.CHASING
    # 1e-9 s: loop times are sums of float ticks; 2.0 must not read as 1.9999999999999998.
    if tick.target_age_s > limit[state] and tick.time_in_state_s >= limit[state] - entry[state] - 1e-9:
        if state is S.CLIMBING:
            return S.LANDING if cfg.last_step == "land" else S.RETURNING
        return LADDER_STATES[LADDER_STATES.index(state) + 1]
    return state


def tick_lost(tick: Tick, after_s: float) -> bool:
    """The tick's target is older than ``after_s`` (s)."""
    return tick.target_age_s > after_s


def failsafe_cause(event: Event) -> str | None:
    """The `FAILSAFE_CAUSES` name of an event that sends an armed mission to failsafe (or, for
    `SafeHoldRepeated`, to the last step on the companion's own decision), else None."""
    if isinstance(event, SafeHoldRepeated):
        return "safe_hold_repeated"
    if isinstance(event, OperatorTookOver):
        return "operator"
    if isinstance(event, AutopilotFailsafe):
        return event.cause
    if isinstance(event, BatteryLow):
        return "battery_low"
    if isinstance(event, LinkLost):
        return "link_lost"
    return None


def transition(state: MissionState, event: Event, cfg: MissionConfig) -> MissionState:
    """The mission's next state: pure, total (an event that does not apply changes nothing).

    Parameters
    ----------
    state : MissionState
    event : one of the event dataclasses above
    cfg : MissionConfig
        The ladder thresholds (s) and the last step.

    Returns
    -------
    MissionState
        The new state; ``state`` itself when ``event`` means nothing there.
    """
    state = MissionState(state)
    if isinstance(event, (OperatorTookOver, AutopilotFailsafe, BatteryLow)):
        return S.FAILSAFE if state in ARMED_STATES else state
    if isinstance(event, LinkLost):
        if state is S.CONNECTED:
            return S.IDLE
        return S.FAILSAFE if state in ARMED_STATES else state
    if isinstance(event, Disarmed):
        return S.CONNECTED if state in ARMED_STATES or state is S.FAILSAFE else state
    if state is S.FAILSAFE:
        return state
    if isinstance(event, LinkUp):
        return S.CONNECTED if state is S.IDLE else state
    if isinstance(event, Armed):
        return S.ARMED if state is S.CONNECTED else state
    if isinstance(event, Airborne):
        return S.AIRBORNE if state is S.ARMED else state
    if isinstance(event, Landed):
        return S.ARMED if state in IN_AIR_STATES else state
    if state not in IN_AIR_STATES:
        return state  # requests and ticks mean nothing on the ground
    if isinstance(event, ChaseRequested):
        return S.CHASING if state in (S.AIRBORNE, S.LANDING, S.RETURNING) else state
    if isinstance(event, HoldRequested):
        return S.AIRBORNE
    if isinstance(event, LandRequested):
        return S.LANDING
    if isinstance(event, ReturnRequested):
        return S.RETURNING
    if isinstance(event, DockRequested):
        return S.DOCKING if state is S.CHASING else state
    if isinstance(event, DockAborted):
        return S.CHASING if state is S.DOCKING else state
    if isinstance(event, (SetpointsRejected, TargetReacquired)):
        return S.SAFE_HOLD if state in SAFE_HOLD_FROM else state
    if isinstance(event, ResumeChase):
        return S.CHASING if state is S.SAFE_HOLD else state
    if isinstance(event, SafeHoldRepeated):
        if state is not S.SAFE_HOLD:
            return state
        return S.LANDING if cfg.last_step == "land" else S.RETURNING
    if isinstance(event, Tick):
        if state is S.SAFE_HOLD:
            # Not resumed: a target gone for hold_s joins the loss ladder; land_s in it ends it.
            if tick_lost(event, cfg.hold_s):
                return S.HOLDING
            if event.time_in_state_s >= cfg.land_s - 1e-9:
                return S.LANDING if cfg.last_step == "land" else S.RETURNING
            return state
        if state is S.DOCKING:
            # Docking is the chase's rung: a stale target joins the ladder (the descent's own
            # target_age abort is meant to come first, companion.docking).
            return S.COASTING if tick_lost(event, cfg.coast_s) else state
        return _ladder(state, event, cfg) if state in LADDER_STATES else state
    raise TypeError(f"not a mission event: {event!r}")


@dataclass(frozen=True)
class Progress:
    """The mission's whole state: the `MissionState` and what its transitions remember.

    ``failed_resumes``: resumed chases in a row back in ``safe_hold`` within
    ``mission.safe_hold_grace_s``; ``resumed_s``: when the last `ResumeChase` took the mission
    back to ``chasing`` (run clock, s); ``cause``: why the mission is in ``failsafe`` or took the
    last step on its own (`FAILSAFE_CAUSES`), None otherwise; ``last_cause``: the latest cause of
    the run, kept when the state moves on.
    """

    state: MissionState
    failed_resumes: int = 0
    resumed_s: float = -math.inf
    cause: str | None = None
    last_cause: str | None = None


def advance(now: Progress, event: Event, t_s: float, cfg: MissionConfig) -> tuple[Progress, Event]:
    """The mission's whole transition: pure, total; `transition` plus the count of failed resumes.

    A `ResumeChase` after ``safe_hold_repeats`` failed resumes is a `SafeHoldRepeated`. A resume
    is failed when ``safe_hold`` is entered within ``safe_hold_grace_s`` of it. The count is of one
    unattended run of resumes: it starts over after `SafeHoldRepeated` and on `ChaseRequested`
    (else a new chase could be ended at its first ``safe_hold`` by the resumes of the one before).

    Parameters
    ----------
    now : Progress
    event : one of the event dataclasses above
    t_s : float
        When the event happens (s, the run's clock): the grace window is measured on it.
    cfg : MissionConfig

    Returns
    -------
    (Progress, Event)
        The new state and the event that was applied (``event``, or the `SafeHoldRepeated` a
        `ResumeChase` became).
    """
    old = MissionState(now.state)
    if isinstance(event, ResumeChase) and old is S.SAFE_HOLD and now.failed_resumes >= cfg.safe_hold_repeats:
        event = SafeHoldRepeated()
    new = transition(old, event, cfg)
    failed, resumed = now.failed_resumes, now.resumed_s
    if isinstance(event, (SafeHoldRepeated, ChaseRequested)):
        failed, resumed = 0, -math.inf
    elif new is S.SAFE_HOLD and old is not S.SAFE_HOLD:
        failed = failed + 1 if t_s - resumed <= cfg.safe_hold_grace_s + 1e-9 else 0
    elif new is S.CHASING and old is S.SAFE_HOLD:
        resumed = t_s
    cause, last = now.cause, now.last_cause
    if new is not old:
        cause = failsafe_cause(event) if new is S.FAILSAFE or isinstance(event, SafeHoldRepeated) else None
        if isinstance(event, Tick) and new in (S.LANDING, S.RETURNING):
            # The companion's own last step on a clock: the loss ladder ran out, or safe_hold did.
            cause = "target_lost" if old is S.CLIMBING else "safe_hold_timeout" if old is S.SAFE_HOLD else None
        last = cause or last
    return Progress(new, failed, resumed, cause, last), event


class Mission:
    """The `Progress` plus when its state was entered: turns loop time into `Tick` events and
    logs changes; every rule is in `advance`.

    Time is passed in (``t_s``, the run's clock), never read here.
    """

    def __init__(self, cfg: MissionConfig, t_s: float, state: MissionState = MissionState.IDLE) -> None:
        self.cfg = cfg
        self.progress = Progress(MissionState(state))
        self.entered_s = t_s

    @property
    def state(self) -> MissionState:
        return self.progress.state

    @property
    def failsafe_cause(self) -> str | None:
        """Why the mission is in failsafe or took the last step on its own (`FAILSAFE_CAUSES`); else None."""
        return self.progress.cause

    @property
    def last_cause(self) -> str | None:
        """The run's latest `failsafe_cause`, kept after the state moved on (summary.json)."""
        return self.progress.last_cause

    @property
    def failed_resumes(self) -> int:
        """Resumed chases in a row back in safe_hold within ``safe_hold_grace_s``."""
        return self.progress.failed_resumes

    def time_in_state_s(self, t_s: float) -> float:
        return max(0.0, t_s - self.entered_s)

    def handle(self, event: Event, t_s: float) -> MissionState:
        """Apply ``event`` at time ``t_s`` (`advance`); returns the (possibly unchanged) state."""
        old = self.progress
        self.progress, applied = advance(old, event, t_s, self.cfg)
        new = self.progress.state
        if isinstance(applied, SafeHoldRepeated) and not isinstance(event, SafeHoldRepeated):
            _log.error("mission: safe_hold %d times in a row within %.0f s of resuming the chase, no progress: "
                       "not resuming again, %s", old.failed_resumes + 1, self.cfg.safe_hold_grace_s,
                       self.cfg.last_step)
        if new is not old.state:
            cause = self.progress.cause
            why = f" ({cause})" if cause else ""
            log = _log.warning if new in (S.FAILSAFE, S.SAFE_HOLD) or cause else _log.info
            log("mission: %s -> %s on %s%s", old.state.value, new.value, type(applied).__name__, why)
            self.entered_s = t_s
        return new

    def tick(self, t_s: float, target_age_s: float) -> MissionState:
        """One loop cycle with the target's age (s, ``math.inf`` if never seen)."""
        return self.handle(Tick(target_age_s, self.time_in_state_s(t_s)), t_s)
