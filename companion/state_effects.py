"""What entering each mission state does: one table (DESIGN.md §5 "Mission"; STYLE.md rule 6).

`companion.mission.transition` is pure; its side effects are here, applied by
`companion.loop.ChaseLoop.handle` in the table's order. A rule may ask for the state it was
entered from (``from_states``) or for the event that led there (``on_event``); a rule with
``on_event`` also applies when that event leaves the state unchanged (``chase hold`` while
already ``airborne`` still puts the autopilot in its hold mode). What `App.stop` does per phase
is `companion.app.STOP_TABLE`: a stop is an operator's request, not a state.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass

from companion import mission as ms
from companion.mission import MissionState

S = MissionState


class Effect(str, enum.Enum):
    LATCH_HOLD = "latch_hold"  # hold / climb point: where the gated vehicle estimate is
    LATCH_SAFE_HOLD = "latch_safe_hold"  # the gate's last good setpoint, clamped into the fence
    DROP_PLAN = "drop_plan"  # no stale plan streams; the next one starts from the measured state
    START_APPROACH = "start_approach"  # after a safe hold the car is approached at bounded speed
    COMMAND_LAND = "command_land"  # the autopilot's land mode (a failure is counted, not raised)
    COMMAND_RETURN = "command_return"  # the autopilot's return (a failure is counted, not raised)
    COMMAND_HOLD = "command_hold"  # the autopilot's hold mode (a failure is raised to the operator)
    STOP_COMMANDING = "stop_commanding"  # failsafe: the autopilot is in charge
    START_DESCENT = "start_descent"  # docking: a descent onto the car begins (companion.docking)
    END_DESCENT = "end_descent"  # left docking: the follow height again; disarm after a touchdown


@dataclass(frozen=True)
class Rule:
    effect: Effect
    from_states: frozenset[MissionState] | None = None  # None: from anywhere
    on_event: type | None = None  # None: whatever event


# A chase (re)starts from these: not from the ladder's own rungs (coasting, holding, climbing).
CHASE_STARTS_FROM = frozenset({S.AIRBORNE, S.LANDING, S.RETURNING, S.SAFE_HOLD})

ENTRY_TABLE: dict[MissionState, tuple[Rule, ...]] = {
    S.CHASING: (Rule(Effect.LATCH_HOLD, CHASE_STARTS_FROM), Rule(Effect.DROP_PLAN, CHASE_STARTS_FROM),
                Rule(Effect.START_APPROACH, frozenset({S.SAFE_HOLD}))),
    S.HOLDING: (Rule(Effect.LATCH_HOLD),),
    S.CLIMBING: (Rule(Effect.LATCH_HOLD),),
    S.SAFE_HOLD: (Rule(Effect.LATCH_SAFE_HOLD),),
    S.AIRBORNE: (Rule(Effect.COMMAND_HOLD, on_event=ms.HoldRequested),),
    # Also on a request while already there: `chase land` again re-sends a LAND the autopilot did not take.
    S.LANDING: (Rule(Effect.COMMAND_LAND), Rule(Effect.COMMAND_LAND, on_event=ms.LandRequested)),
    S.RETURNING: (Rule(Effect.COMMAND_RETURN), Rule(Effect.COMMAND_RETURN, on_event=ms.ReturnRequested)),
    S.FAILSAFE: (Rule(Effect.DROP_PLAN), Rule(Effect.STOP_COMMANDING)),
    S.DOCKING: (Rule(Effect.START_DESCENT),),
}
# Leaving docking, whatever comes next (an abort, a touchdown, the ladder, the operator, a failsafe).
for _state in MissionState:
    if _state is not S.DOCKING:
        ENTRY_TABLE[_state] = (Rule(Effect.END_DESCENT, frozenset({S.DOCKING})),) + ENTRY_TABLE.get(_state, ())


def effects(old: MissionState, new: MissionState, event: object) -> tuple[Effect, ...]:
    """The effects of ``event`` taking the mission from ``old`` to ``new``, in order (none if nothing applies)."""
    out = []
    for rule in ENTRY_TABLE.get(new, ()):
        if rule.on_event is not None and not isinstance(event, rule.on_event):
            continue
        if new is old and rule.on_event is None:
            continue
        if rule.from_states is not None and old not in rule.from_states:
            continue
        if rule.effect not in out:  # an entry rule and an on_event rule of the same effect: once
            out.append(rule.effect)
    return tuple(out)
