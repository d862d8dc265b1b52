"""The mission state machine: every state, every event, the target-loss ladder."""

from __future__ import annotations

import dataclasses
import math

import pytest

from companion.config import ChaseConfig, check
from companion.errors import ConfigError

from companion.mission import (
    Airborne,
    Armed,
    AutopilotFailsafe,
    BatteryLow,
    ResumeChase,
    SafeHoldRepeated,
    SetpointsRejected,
    TargetReacquired,
    ChaseRequested,
    Disarmed,
    DockAborted,
    DockRequested,
    HoldRequested,
    Landed,
    LandRequested,
    LinkLost,
    LinkUp,
    Mission,
    MissionConfig,
    MissionState,
    OperatorTookOver,
    ReturnRequested,
    SetpointKind,
    Tick,
    setpoint_kind,
    streams_setpoints,
    transition,
)

S = MissionState
CFG = MissionConfig()  # coast 1 s, hold 3 s, climb 10 s, land 30 s, last step land

# Ticks named by what they say about the target. Time in state is long enough for every rung,
# so only the target's age decides (the rung timing has its own tests below).
FRESH = Tick(target_age_s=0.2, time_in_state_s=100.0)
STALE = Tick(target_age_s=2.0, time_in_state_s=100.0)  # past coast_s
OLD = Tick(target_age_s=5.0, time_in_state_s=100.0)  # past hold_s
VERY_OLD = Tick(target_age_s=20.0, time_in_state_s=100.0)  # past climb_s
GONE = Tick(target_age_s=math.inf, time_in_state_s=100.0)  # past land_s

EVENTS = {
    "link_up": LinkUp(),
    "link_lost": LinkLost(),
    "armed": Armed(),
    "disarmed": Disarmed(),
    "airborne": Airborne(),
    "landed": Landed(),
    "chase_requested": ChaseRequested(),
    "hold_requested": HoldRequested(),
    "land_requested": LandRequested(),
    "return_requested": ReturnRequested(),
    "operator_took_over": OperatorTookOver(),
    "battery_low": BatteryLow(),
    "offboard_loss": AutopilotFailsafe("offboard_loss"),
    "setpoints_rejected": SetpointsRejected(),
    "target_reacquired": TargetReacquired(),
    "resume_chase": ResumeChase(),
    "safe_hold_repeated": SafeHoldRepeated(),
    "dock_requested": DockRequested(),
    "dock_aborted": DockAborted("cone"),
    "tick_fresh": FRESH,
    "tick_stale": STALE,
    "tick_old": OLD,
    "tick_very_old": VERY_OLD,
    "tick_gone": GONE,
}

IN_AIR = (S.AIRBORNE, S.CHASING, S.COASTING, S.HOLDING, S.CLIMBING, S.SAFE_HOLD, S.LANDING, S.RETURNING, S.DOCKING)
ARMED_ALL = (S.ARMED,) + IN_AIR

# Every transition that changes the state. Any (state, event) pair not listed must leave the
# state unchanged: the parametrised test below checks all 11 x 17 pairs against this table.
CHANGES: dict[tuple[MissionState, str], MissionState] = {
    (S.IDLE, "link_up"): S.CONNECTED,
    (S.CONNECTED, "link_lost"): S.IDLE,
    (S.CONNECTED, "armed"): S.ARMED,
    (S.ARMED, "airborne"): S.AIRBORNE,
    (S.AIRBORNE, "chase_requested"): S.CHASING,
    (S.AIRBORNE, "land_requested"): S.LANDING,
    (S.AIRBORNE, "return_requested"): S.RETURNING,
    (S.FAILSAFE, "disarmed"): S.CONNECTED,
    # the ladder, up ...
    (S.CHASING, "tick_stale"): S.COASTING,
    (S.CHASING, "tick_old"): S.COASTING,
    (S.CHASING, "tick_very_old"): S.COASTING,
    (S.CHASING, "tick_gone"): S.COASTING,
    (S.COASTING, "tick_old"): S.HOLDING,
    (S.COASTING, "tick_very_old"): S.HOLDING,
    (S.COASTING, "tick_gone"): S.HOLDING,
    (S.HOLDING, "tick_very_old"): S.CLIMBING,
    (S.HOLDING, "tick_gone"): S.CLIMBING,
    (S.CLIMBING, "tick_gone"): S.LANDING,
    # ... and down when the target is back
    (S.COASTING, "tick_fresh"): S.CHASING,
    (S.HOLDING, "tick_fresh"): S.CHASING,
    (S.CLIMBING, "tick_fresh"): S.CHASING,
    # a committed last step is left only by an explicit request
    (S.LANDING, "chase_requested"): S.CHASING,
    (S.RETURNING, "chase_requested"): S.CHASING,
    (S.LANDING, "return_requested"): S.RETURNING,
    (S.RETURNING, "land_requested"): S.LANDING,
    # safe_hold (issue 8): the gate or a far re-acquisition sends the ladder there; only the
    # loop's ResumeChase returns to the chase; a target gone for hold_s joins the ladder, and
    # land_s in it (these ticks say 100 s) ends in the last step
    (S.SAFE_HOLD, "resume_chase"): S.CHASING,
    (S.SAFE_HOLD, "safe_hold_repeated"): S.LANDING,  # the last step (issue 9)
    (S.SAFE_HOLD, "tick_old"): S.HOLDING,
    (S.SAFE_HOLD, "tick_very_old"): S.HOLDING,
    (S.SAFE_HOLD, "tick_gone"): S.HOLDING,
    (S.SAFE_HOLD, "tick_fresh"): S.LANDING,
    (S.SAFE_HOLD, "tick_stale"): S.LANDING,
    # docking (issue 12): from the chase only, back to it on an abort; a stale target joins the
    # ladder at coasting (the descent's own target_age abort comes first in the loop)
    (S.CHASING, "dock_requested"): S.DOCKING,
    (S.DOCKING, "dock_aborted"): S.CHASING,
    (S.DOCKING, "tick_stale"): S.COASTING,
    (S.DOCKING, "tick_old"): S.COASTING,
    (S.DOCKING, "tick_very_old"): S.COASTING,
    (S.DOCKING, "tick_gone"): S.COASTING,
}
for _s in (S.CHASING, S.COASTING, S.HOLDING, S.CLIMBING, S.DOCKING):
    CHANGES[(_s, "setpoints_rejected")] = S.SAFE_HOLD
    CHANGES[(_s, "target_reacquired")] = S.SAFE_HOLD
for _s in IN_AIR:
    CHANGES[(_s, "landed")] = S.ARMED
    if _s is not S.AIRBORNE:
        CHANGES[(_s, "hold_requested")] = S.AIRBORNE
    if _s in (S.CHASING, S.COASTING, S.HOLDING, S.CLIMBING, S.SAFE_HOLD, S.DOCKING):
        CHANGES[(_s, "land_requested")] = S.LANDING
        CHANGES[(_s, "return_requested")] = S.RETURNING
for _s in ARMED_ALL:
    CHANGES[(_s, "disarmed")] = S.CONNECTED
    # the operator always wins; link and battery hand over to the autopilot's failsafe
    CHANGES[(_s, "operator_took_over")] = S.FAILSAFE
    CHANGES[(_s, "battery_low")] = S.FAILSAFE
    CHANGES[(_s, "offboard_loss")] = S.FAILSAFE
    CHANGES[(_s, "link_lost")] = S.FAILSAFE

PAIRS = [(state, name) for state in MissionState for name in EVENTS]


@pytest.mark.parametrize(("state", "event_name"), PAIRS, ids=[f"{s.value}-{e}" for s, e in PAIRS])
def test_every_event_in_every_state_gives_the_tabled_state_or_leaves_it_unchanged(state, event_name):
    expected = CHANGES.get((state, event_name), state)
    assert transition(state, EVENTS[event_name], CFG) is expected


def test_the_table_changes_something_in_every_state():
    changed_from = {state for state, _ in CHANGES}
    assert changed_from == set(MissionState)


def test_every_state_is_reachable_from_idle():
    reached, frontier = {S.IDLE}, [S.IDLE]
    while frontier:
        state = frontier.pop()
        for event in EVENTS.values():
            new = transition(state, event, CFG)
            if new not in reached:
                reached.add(new)
                frontier.append(new)
    assert reached == set(MissionState)


def test_the_last_step_return_makes_the_ladder_end_in_returning():
    cfg = MissionConfig(last_step="return")
    assert transition(S.CLIMBING, GONE, cfg) is S.RETURNING


def test_a_non_event_is_a_type_error_not_a_silent_no_op():
    with pytest.raises(TypeError, match="not a mission event"):
        transition(S.CHASING, "link_lost", CFG)


def test_transition_accepts_the_state_by_its_value():
    assert transition("idle", LinkUp(), CFG) is S.CONNECTED


@pytest.mark.parametrize(
    ("state", "kind"),
    [
        (S.IDLE, SetpointKind.NONE),
        (S.CONNECTED, SetpointKind.NONE),
        (S.ARMED, SetpointKind.NONE),
        (S.AIRBORNE, SetpointKind.NONE),
        (S.CHASING, SetpointKind.CHASE),
        (S.COASTING, SetpointKind.PREDICTION),
        (S.HOLDING, SetpointKind.HOLD),
        (S.CLIMBING, SetpointKind.CLIMB),
        (S.LANDING, SetpointKind.NONE),
        (S.RETURNING, SetpointKind.NONE),
        (S.FAILSAFE, SetpointKind.NONE),
    ],
)
def test_each_state_streams_its_kind_of_setpoint_or_nothing(state, kind):
    assert setpoint_kind(state) is kind
    assert streams_setpoints(state) is (kind is not SetpointKind.NONE)


def test_the_failsafe_and_every_ground_state_stream_no_setpoints():
    for state in (S.IDLE, S.CONNECTED, S.ARMED, S.FAILSAFE):
        assert not streams_setpoints(state)


# --- The ladder in time, through Mission (time passed in, as the loop does).


def _run(mission: Mission, last_fresh_s: float | None, t_end_s: float, dt_s: float = 0.05):
    """Tick from the mission's entry time to t_end; returns (t, state) at each change."""
    changes = []
    n = int(round((t_end_s - mission.entered_s) / dt_s))
    t0 = mission.entered_s
    for i in range(1, n + 1):
        t = t0 + i * dt_s
        age = math.inf if last_fresh_s is None else t - last_fresh_s
        before = mission.state
        if mission.tick(t, age) is not before:
            changes.append((round(t, 6), mission.state))
    return changes


def test_a_lost_target_walks_the_ladder_at_the_configured_ages():
    mission = Mission(CFG, t_s=0.0, state=S.CHASING)
    changes = _run(mission, last_fresh_s=0.0, t_end_s=40.0)
    assert changes == [
        (1.05, S.COASTING),
        (3.05, S.HOLDING),
        (10.05, S.CLIMBING),
        (30.05, S.LANDING),
    ]


def test_a_chase_requested_before_any_target_still_coasts_holds_and_climbs_in_time():
    mission = Mission(CFG, t_s=0.0, state=S.AIRBORNE)
    mission.handle(ChaseRequested(), t_s=5.0)
    changes = _run(mission, last_fresh_s=None, t_end_s=40.0)
    assert changes == [
        (6.0, S.COASTING),
        (8.0, S.HOLDING),
        (15.0, S.CLIMBING),
        (35.0, S.LANDING),
    ]


def test_a_target_that_comes_back_while_holding_resumes_the_chase():
    mission = Mission(CFG, t_s=0.0, state=S.CHASING)
    _run(mission, last_fresh_s=0.0, t_end_s=5.0)
    assert mission.state is S.HOLDING
    assert mission.tick(5.05, target_age_s=0.0) is S.CHASING
    assert mission.entered_s == 5.05


def test_a_hold_request_is_not_undone_by_a_fresh_target():
    mission = Mission(CFG, t_s=0.0, state=S.CHASING)
    mission.handle(HoldRequested(), t_s=1.0)
    assert mission.tick(2.0, target_age_s=0.0) is S.AIRBORNE


def test_the_operator_taking_over_mid_chase_stops_the_ladder_for_good():
    mission = Mission(CFG, t_s=0.0, state=S.COASTING)
    mission.handle(OperatorTookOver(), t_s=1.0)
    for event in EVENTS.values():
        if not isinstance(event, Disarmed):
            assert mission.handle(event, t_s=2.0) is S.FAILSAFE
    assert mission.handle(Disarmed(), t_s=3.0) is S.CONNECTED


def test_mission_keeps_its_entry_time_when_an_event_changes_nothing():
    mission = Mission(CFG, t_s=0.0, state=S.CHASING)
    mission.handle(ChaseRequested(), t_s=4.0)
    assert mission.entered_s == 0.0
    assert mission.time_in_state_s(4.5) == 4.5


@pytest.mark.parametrize(
    ("age", "in_state"), [(-0.1, 0.0), (math.nan, 0.0), (0.0, -1.0), (0.0, math.inf), (0.0, math.nan)]
)
def test_a_tick_with_a_negative_or_undefined_time_is_rejected(age, in_state):
    with pytest.raises(ValueError):
        Tick(age, in_state)


@pytest.mark.parametrize(
    "kwargs",
    [
        {"coast_s": 0.0},
        {"coast_s": 3.0},  # not below hold_s
        {"climb_s": 40.0},  # not below land_s
        {"safe_altitude_m": 0.0},
        {"last_step": "crash"},
    ],
)
def test_mission_config_validation_rejects_an_unordered_or_unknown_ladder(kwargs):
    from companion.config import ConfigKeyError, check

    with pytest.raises(ConfigKeyError, match=r"^mission\.\w+: "):
        check(MissionConfig(**kwargs), "mission")


def test_the_default_mission_config_is_valid_and_has_the_design_thresholds():
    CFG.validate()
    assert (CFG.coast_s, CFG.hold_s, CFG.climb_s, CFG.land_s) == (1.0, 3.0, 10.0, 30.0)


def test_safe_hold_resumes_only_on_the_loops_request_and_streams_a_hold():
    assert setpoint_kind(S.SAFE_HOLD) is SetpointKind.HOLD and streams_setpoints(S.SAFE_HOLD)
    held = Tick(target_age_s=0.1, time_in_state_s=5.0)  # fresh target, 5 s in safe_hold
    assert transition(S.SAFE_HOLD, held, CFG) is S.SAFE_HOLD  # a fresh target alone does not end it
    assert transition(S.SAFE_HOLD, ResumeChase(), CFG) is S.CHASING
    assert transition(S.CHASING, ResumeChase(), CFG) is S.CHASING


@pytest.mark.parametrize("last_step, final", [("land", S.LANDING), ("return", S.RETURNING)])
def test_a_chase_that_keeps_falling_back_into_safe_hold_takes_the_last_step(last_step, final, caplog):
    # Issue 9: chasing -> safe_hold -> chasing -> ... while the car drove away, forever. Each
    # resume that is back in safe_hold within safe_hold_grace_s counts; after safe_hold_repeats
    # of them the next resume is the ladder's last step.
    cfg = MissionConfig(last_step=last_step)
    m = Mission(cfg, 0.0, S.CHASING)
    t = 0.0
    m.handle(SetpointsRejected(), t)  # the first safe_hold: not after a resume, counts nothing
    assert m.failed_resumes == 0
    for n in range(1, cfg.safe_hold_repeats + 1):
        t += cfg.safe_hold_grace_s / 2
        assert m.handle(ResumeChase(), t) is S.CHASING
        t += 1.0  # back in safe_hold 1 s after resuming: no progress
        assert m.handle(SetpointsRejected(), t) is S.SAFE_HOLD
        assert m.failed_resumes == n
    with caplog.at_level("ERROR", logger="companion"):
        assert m.handle(ResumeChase(), t + 2.0) is final
    assert "not resuming again" in caplog.text
    assert m.failed_resumes == 0  # the last step taken: the count starts over


def test_the_operators_chase_request_starts_the_count_of_failed_resumes_over():
    m = Mission(CFG, 0.0, S.SAFE_HOLD)
    t = 0.0
    for _ in range(CFG.safe_hold_repeats):
        m.handle(ResumeChase(), t)
        m.handle(SetpointsRejected(), t + 1.0)
        t += 2.0
    assert m.failed_resumes == CFG.safe_hold_repeats  # the next resume would take the last step
    m.handle(HoldRequested(), t)
    m.handle(ChaseRequested(), t + 1.0)  # the operator chases again, well within the grace
    assert m.state is S.CHASING and m.failed_resumes == 0
    m.handle(SetpointsRejected(), t + 2.0)
    assert m.state is S.SAFE_HOLD and m.failed_resumes == 0
    assert m.handle(ResumeChase(), t + 10.0) is S.CHASING  # not the last step


def test_a_resumed_chase_that_lasts_the_grace_starts_the_count_again():
    m = Mission(CFG, 0.0, S.SAFE_HOLD)
    t = 0.0
    for _ in range(CFG.safe_hold_repeats - 1):  # one short of giving up
        m.handle(ResumeChase(), t)
        m.handle(SetpointsRejected(), t + 1.0)
        t += 3.0
    assert m.failed_resumes == CFG.safe_hold_repeats - 1
    m.handle(ResumeChase(), t)
    m.handle(SetpointsRejected(), t + CFG.safe_hold_grace_s + 1.0)  # chased longer than the grace: progress
    assert m.failed_resumes == 0 and m.state is S.SAFE_HOLD
    assert m.handle(ResumeChase(), t + 20.0) is S.CHASING
    with pytest.raises(ConfigError, match="safe_hold_repeats"):
        check(dataclasses.replace(ChaseConfig(), mission=MissionConfig(safe_hold_repeats=0)))


@pytest.mark.parametrize("event, cause", [
    (OperatorTookOver(), "operator"),
    (AutopilotFailsafe("offboard_loss"), "offboard_loss"),
    (AutopilotFailsafe(), "autopilot_failsafe"),
    (BatteryLow(), "battery_low"),
    (LinkLost(), "link_lost"),
])
def test_a_failsafe_names_its_cause_and_the_log_line_says_it(event, cause, caplog):
    m = Mission(CFG, 0.0, S.CHASING)
    with caplog.at_level("INFO", logger="companion"):
        m.handle(event, 1.0)
    assert m.state is S.FAILSAFE and m.failsafe_cause == cause
    assert f"chasing -> failsafe on {type(event).__name__} ({cause})" in caplog.text
    m.handle(Disarmed(), 2.0)
    assert m.failsafe_cause is None


# --- The whole transition, counter included (advance): state in, state out.


def _advance_all(events, cfg=CFG, state=S.CHASING):
    """Fold ``(event, t_s)`` through `advance`; the Progress after each."""
    from companion.mission import Progress, advance

    p, out = Progress(state), []
    for event, t in events:
        p, _ = advance(p, event, t, cfg)
        out.append(p)
    return out


def test_advance_is_pure_and_holds_the_count_of_failed_resumes_in_the_state_it_returns():
    from companion.mission import Progress, advance

    before = Progress(S.SAFE_HOLD, failed_resumes=CFG.safe_hold_repeats, resumed_s=4.0)
    after, applied = advance(before, ResumeChase(), 5.0, CFG)
    assert before == Progress(S.SAFE_HOLD, failed_resumes=CFG.safe_hold_repeats, resumed_s=4.0)  # untouched
    assert isinstance(applied, SafeHoldRepeated) and after.state is S.LANDING
    assert (after.failed_resumes, after.resumed_s) == (0, -math.inf)  # the last step: the count starts over
    assert after.cause == after.last_cause == "safe_hold_repeated"
    assert advance(before, ResumeChase(), 5.0, CFG) == (after, applied)  # same in, same out


def test_advance_counts_a_resume_as_failed_only_back_in_safe_hold_within_the_grace():
    g = CFG.safe_hold_grace_s
    seq = _advance_all([(SetpointsRejected(), 0.0), (ResumeChase(), 3.0), (SetpointsRejected(), 4.0),  # failed: 1
                (ResumeChase(), 7.0), (SetpointsRejected(), 7.0 + g + 0.5),  # progress: 0
                (ResumeChase(), 30.0), (TargetReacquired(), 31.0)])  # failed: 1
    assert [p.failed_resumes for p in seq] == [0, 0, 1, 1, 0, 0, 1]
    assert [p.state for p in seq] == [S.SAFE_HOLD, S.CHASING] * 3 + [S.SAFE_HOLD]


def test_advance_starts_the_count_over_on_the_operators_chase_request():
    events = [(SetpointsRejected(), 0.0)]
    for k in range(CFG.safe_hold_repeats):
        events += [(ResumeChase(), 2.0 * k + 1.0), (SetpointsRejected(), 2.0 * k + 1.5)]
    seq = _advance_all(events)
    assert seq[-1].failed_resumes == CFG.safe_hold_repeats
    from companion.mission import advance

    paused, _ = advance(seq[-1], HoldRequested(), 20.0, CFG)
    assert paused.failed_resumes == CFG.safe_hold_repeats  # a pause alone keeps it
    chased, _ = advance(paused, ChaseRequested(), 21.0, CFG)
    assert chased.state is S.CHASING and (chased.failed_resumes, chased.resumed_s) == (0, -math.inf)


def test_the_last_step_after_repeated_safe_holds_names_its_cause_in_the_log_status_and_summary(caplog):
    # Issue 9 review: SafeHoldRepeated ended the chase in landing with no cause anywhere.
    from test_loop import fly_to_chase, make_app

    from companion.operator import format_status
    from companion.run_summary import app_providers

    app, clock, ap, car = make_app()
    fly_to_chase(app)
    m = app.mission
    with caplog.at_level("INFO", logger="companion"):
        app.loop.handle(SetpointsRejected(), 10.0)
        for k in range(CFG.safe_hold_repeats):
            app.loop.handle(ResumeChase(), 12.0 + 2 * k)
            app.loop.handle(SetpointsRejected(), 12.5 + 2 * k)
        assert app.loop.handle(ResumeChase(), 30.0) is S.LANDING
    assert "safe_hold -> landing on SafeHoldRepeated (safe_hold_repeated)" in caplog.text
    assert m.failsafe_cause == "safe_hold_repeated"
    assert app.status()["failsafe_cause"] == "safe_hold_repeated"
    assert "failsafe   safe_hold_repeated" in format_status(app.status())
    assert app_providers(app)["safety"]()["failsafe_cause"] == "safe_hold_repeated"
    app.loop.handle(Landed(), 40.0)
    app.loop.handle(Disarmed(), 41.0)
    # The state moved on; the summary (and chase status, as earlier) still say what ended the chase.
    assert m.state is S.CONNECTED and m.failsafe_cause is None
    assert app_providers(app)["safety"]()["failsafe_cause"] == "safe_hold_repeated"
    assert "safe_hold_repeated (earlier this run)" in format_status(app.status())


@pytest.mark.parametrize("state, tick, cause", [
    (S.CLIMBING, "ladder", "target_lost"),  # the loss ladder ran out
    (S.SAFE_HOLD, "land_s", "safe_hold_timeout"),  # safe_hold never resumed within land_s
])
def test_the_companions_own_last_steps_on_a_clock_name_their_cause(state, tick, cause):
    # Review of issue 9: the ladder's end and land_s spent in safe_hold landed with no cause.
    from companion.mission import Progress, Tick, advance

    ticks = {"ladder": Tick(math.inf, CFG.land_s), "land_s": Tick(0.0, CFG.land_s)}
    after, _ = advance(Progress(state), ticks[tick], 100.0, CFG)
    assert after.state in (S.LANDING, S.RETURNING)
    assert after.cause == after.last_cause == cause
    # A tick that changes nothing, or one inside the ladder, names no cause.
    assert advance(Progress(S.CHASING), Tick(math.inf, CFG.coast_s + 1.0), 100.0, CFG)[0].cause is None


def test_a_failsafe_cause_is_kept_for_the_summary_after_the_vehicle_disarmed():
    m = Mission(CFG, 0.0, S.CHASING)
    m.handle(BatteryLow(), 1.0)
    m.handle(Disarmed(), 2.0)
    assert m.failsafe_cause is None and m.last_cause == "battery_low"
    m.handle(Armed(), 3.0)
    assert m.last_cause == "battery_low"  # until a later cause replaces it


# --- A last step the autopilot did not take (review of issue 9: a state without a stop).


def _lands(ap):
    return [name for _, name in ap.commands if name == "land"]


def test_a_land_the_autopilot_did_not_take_is_sent_again_while_the_mission_is_landing():
    # The companion streams nothing in landing: a lost LAND left the vehicle hovering (GUIDED) with
    # the mission saying "landing", and a stop waited for a touchdown that never came.
    from test_loop import fly_to_chase, make_app

    from companion.loop import COMMAND_RETRY_S

    app, clock, ap, car = make_app()
    fly_to_chase(app)
    app.run(duration_s=1.0)
    ap.deny("land")
    app.loop.handle(LandRequested())  # as the ladder's or SafeHoldRepeated's last step would
    assert app.mission.state is S.LANDING and "LAND" not in ap.mode and app.loop.stats.command_errors == 1
    app.run(duration_s=COMMAND_RETRY_S - 0.2)
    assert len(_lands(ap)) == 1  # not at once: every COMMAND_RETRY_S
    app.run(duration_s=0.5)
    assert len(_lands(ap)) == 2 and "LAND" in ap.mode
    app.run(duration_s=3 * COMMAND_RETRY_S)
    assert len(_lands(ap)) == 2  # taken: no more


def test_chase_land_while_landing_sends_the_land_again_and_a_retry_stops_when_the_state_changes():
    from test_loop import fly_to_chase, make_app

    from companion.loop import COMMAND_RETRY_S

    app, clock, ap, car = make_app()
    fly_to_chase(app)
    ap.deny("land")
    app.loop.handle(LandRequested())
    assert app.mission.state is S.LANDING and "LAND" not in ap.mode
    app.land()  # the operator asks again at once (before: nothing was sent, the state did not change)
    assert len(_lands(ap)) == 2 and "LAND" in ap.mode
    ap.deny("land")
    app.loop.handle(LandRequested())  # a LAND again, refused: a retry is due ...
    app.loop.handle(ChaseRequested())  # ... but the operator chases instead
    app.run(duration_s=2 * COMMAND_RETRY_S)
    assert len(_lands(ap)) == 3 and app.mission.state is not S.LANDING


def test_a_failed_land_is_not_sent_again_once_the_operator_changed_the_mode():
    # The operator always wins: after a refused LAND the pilot flips to position control; the
    # companion must not keep commanding LAND over them.
    from test_loop import fly_to_chase, make_app

    from companion.loop import COMMAND_RETRY_S

    app, clock, ap, car = make_app()
    fly_to_chase(app)
    ap.deny("land")
    app.loop.handle(LandRequested())
    ap.operator_set_mode("POSCTL")
    app.run(duration_s=3 * COMMAND_RETRY_S)
    assert len(_lands(ap)) == 1 and ap.mode == "POSCTL"


def test_a_failing_car_link_is_a_silent_target_for_the_ladder_not_the_end_of_the_service(caplog):
    # Review of issue 9: a LinkError from the car's own link (a TCP reset, an unplugged radio)
    # propagated out of ChaseLoop.cycle and ended `chase run` mid-chase.
    from test_loop import fly_to_chase, make_app

    from link.ports import LinkError

    app, clock, ap, car = make_app()
    fly_to_chase(app)
    app.run(duration_s=1.0)
    real_drain = car.drain
    broken = {"on": True}

    def drain():
        if broken["on"]:
            raise LinkError("tcp:10.0.0.2:5762 read failed: Connection reset by peer")
        return real_drain()

    car.drain = drain
    with caplog.at_level("WARNING", logger="companion"):
        app.run(duration_s=2.0)  # past coast_s (1 s): the ladder, not an exception
    assert app.mission.state is S.COASTING
    assert app.loop.stats.target_errors >= 90 and caplog.text.count("car link read failed") == 1
    broken["on"] = False
    app.run(duration_s=1.0)
    assert app.mission.state is S.CHASING  # the car is back: chasing again


def test_a_failsafe_whose_stop_offboard_fails_is_counted_not_the_end_of_the_service():
    # MAVSDK's offboard.stop() is a command: with the link lost it raised (a timeout) out of the
    # loop's failsafe entry and ended `chase run` with an exception.
    from test_loop import fly_to_chase, make_app

    from link.ports import CommandTimeout

    app, clock, ap, car = make_app()
    fly_to_chase(app)
    app.run(duration_s=0.5)

    def stop_offboard():
        ap.in_control = False
        raise CommandTimeout(0, 1, 3.0)

    ap.stop_offboard = stop_offboard
    ap.battery_remaining_pct = 5.0
    app.run(duration_s=0.5)
    assert app.mission.state is S.FAILSAFE and app.loop.stats.command_errors == 1
    assert app.status()["failsafe_cause"] == "battery_low"
