"""The companion's fixed-rate loop (DESIGN.md §3 "Setpoints", §5 "Mission"; issue 5 "The loop").

One `ChaseLoop.cycle` per setpoint period (``1 / link.setpoint_rate_hz``, rounded so a whole
number of periods makes one planning step ``planner.mpc.dt_s``), on the injected clock:

1. ``autopilot.poll()`` and read the telemetry; feed the vehicle filter (X0) with the newest
   position + attitude, and the car filter (`CarTrack`) with everything the `TargetSource`
   drained, each stamped on our clock (`CarClockMapper`);
2. turn the telemetry into mission events (`companion.mission_events.telemetry_events`: link
   up/lost, armed, airborne, landed, operator took over, autopilot failsafe) plus a `Tick` with
   the target's age, and do what each state entered says (`companion.state_effects.ENTRY_TABLE`:
   land, return, hold, latch a hold point, stop commanding);
3. every planning step, in the states that stream the MPC (``chase``, ``prediction``): give the
   planner the car estimate at now and the vehicle estimate at now, and plan;
4. stream one setpoint per cycle while `setpoint_kind` says so (`companion.setpoint_policy`,
   a typed `link.ports.SetpointEnu` from there to the autopilot): the latest plan sampled at
   ``now + link latency + period/2`` (position, velocity, ``g*tilt`` acceleration, held yaw;
   the half period centres the autopilot's hold of the setpoint), or the latched hold / climb
   point, each through the setpoint gate (`companion.setpoint_gate`: a setpoint it rejects is
   never sent, the last good one's position is held instead; a streak of rejections, a vehicle
   estimate that jumped or a car re-acquired far away go to ``safe_hold``, and the chase resumes
   through a speed-bounded approach, `companion.car_track`);
5. log every planning step to the `RunLog` (`companion.cycle_record`).

`ChaseLoop` is the coordinator; each job has one home: when cycles run and which of them plan is
the injected schedule's (`companion.schedule`: the flight's fixed rate, or a replay's recorded
planning steps), the filters and what last came from the ports are `companion.estimates.Estimates`,
events from telemetry `companion.mission_events`, what entering a state does
`companion.state_effects`, the setpoint to send `companion.setpoint_policy`; the stream's state is
a `StreamState`, the log's a `LoopRecord`. The same loop flies a vehicle, the
in-process and the MAVLink simulation and the replay; only the ports differ (issue 10).

Single-threaded on purpose: the solve runs between two sends and is bounded by the planner's
``time_budget_s``, measured here on the run's clock (a late step flies the shifted plan,
`companion.plan_budget`; the planner itself reads no clock), so the stream never waits for
more than one solve. A cycle that starts after its slot is counted in `LoopStats.late_cycles`
and the schedule restarts from now: no burst of catch-up setpoints, no skipped send. Commands
that wait for an autopilot's confirmation (arming, mode changes) restart the schedule instead of
counting as late: the stream is not running then (on the ground, or the autopilot leads).
"""

from __future__ import annotations

import dataclasses
import logging
import math
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from companion import mission as ms
from companion.camera import GimbalPointer
from companion.car_track import CarTrack
from companion.cycle_record import CYCLE_COLUMNS, offset_columns, quad_columns, setpoint_columns  # noqa: F401 (CYCLE_COLUMNS re-exported)
from companion.docking import DockingSession, on_roof, press_setpoint, touched_down
from companion.config import ChaseConfig
from companion.mission import Mission, MissionState, SetpointKind, setpoint_kind
from companion.mission_events import LINK_TIMEOUT_S, heard, takeover_event, telemetry_events  # noqa: F401
from companion.plan_budget import PlanBudget
from companion.runlog import RunLog
from companion.schedule import CycleSchedule
from companion.setpoint_gate import GateLimits, SetpointGate, clamp_into_fence
from companion.setpoint_policy import choose_setpoint
from companion.state_effects import Effect, effects
from companion.estimates import Estimates
from estimation.vehicle_filter import VehicleFilter
from link.ports import Autopilot, LandedState, LinkError, SetpointEnu, TargetSource, Telemetry
from link.ports import OperatorTookOver as OperatorTookOverError
from planner.errors import PlanningError
from planner.controllers import make_controller
from planner.planner import Planner
from planner.setpoint import PlanSample
from planner.types import IX, IY, IZ, N_STATES, PlanResult, PlanStatus

_log = logging.getLogger("companion")


@dataclass(frozen=True)
class LoopStats:
    """What the loop did so far (a snapshot)."""

    cycles: int
    plans: int
    late_cycles: int
    max_lateness_s: float
    setpoints_sent: int
    setpoint_errors: int
    command_errors: int
    gate_rejections: int = 0  # setpoints the gate refused (a safe hold went instead)
    gate_clamped: int = 0  # setpoints sent with v or a clamped to the planner's limits
    holds_not_sent: int = 0  # a rejected setpoint with no finite hold to send instead
    late_plans: int = 0  # planning steps over the budget: the previous plan flown instead (companion.plan_budget)
    planning_errors: int = 0  # PlanningError while planning: the previous plan or a hold flown instead
    target_errors: int = 0  # the car's own link failed a read (LinkError): no car this cycle, the target ages


@dataclass(frozen=True)
class Truth:
    """Ground truth at one instant, when a simulator knows it (local ENU, m and m/s)."""

    quad_p_m: np.ndarray
    car_p_m: np.ndarray
    car_v_m_s: np.ndarray
    pointing_err_deg: float = math.nan  # camera axis to the true car, when the simulator has a gimbal


def setpoint_periods(cfg: ChaseConfig) -> tuple[float, int]:
    """(setpoint period s, setpoint periods per planning step), the rate never below the configured one."""
    dt = cfg.planner.mpc.dt_s
    per_plan = max(1, int(math.ceil(dt * cfg.link.setpoint_rate_hz - 1e-9)))
    return dt / per_plan, per_plan


def plan_step(planner: Planner, track: CarTrack, vehicle: VehicleFilter, t_s: float) -> tuple[PlanResult, np.ndarray]:
    """One planning step: the car and vehicle estimates at ``t_s`` to the planner; (plan, X0)."""
    car, _ = track.planner_input(t_s)
    x0 = vehicle.estimate(t_s).x
    planner.update_car(car)
    # While the target is the re-acquisition's bounded approach point, no second approach on top.
    return planner.plan(t_s, np.array(x0), approach=track.approach is None), x0


@dataclass
class StreamState:
    """What the setpoint stream flies from and what it last sent (`ChaseLoop`'s streaming state).

    ``plan`` is the plan streamed (None: nothing to stream from the planner), ``last_sample`` the
    setpoint last made (logged), ``hold_point_m`` / ``hold_yaw_rad`` the latched hold (ENU m, rad),
    ``vehicle_stale`` that the last planning step found the vehicle estimate stale and held,
    ``disarming_on_car`` / ``wait_next_s`` the press setpoints streamed while the disarm on the
    car's roof waits for its ACK (`ChaseLoop.stream_during_wait`).
    """

    gate: SetpointGate
    camera: GimbalPointer | None = None  # companion.camera, with camera.gimbal
    plan: PlanResult | None = None
    last_sample: PlanSample | None = None
    hold_point_m: np.ndarray | None = None
    hold_yaw_rad: float | None = None
    vehicle_stale: bool = False
    disarming_on_car: bool = False
    wait_next_s: float = -math.inf
    # A LAND / RTL the autopilot did not take (NACK, no ACK): tried again every COMMAND_RETRY_S
    # while the mission stays in the state that commanded it and the autopilot in the mode it was
    # in then (`ChaseLoop._retry_command`): (effect, state, when, mode).
    retry: tuple[Effect, MissionState, float, str] | None = None


COMMAND_RETRY_S = 2.0  # a failed LAND / RTL is sent again this often (s) while landing / returning


def _counts() -> dict[str, int]:
    return dict(cycles=0, plans=0, setpoints_sent=0, setpoint_errors=0, command_errors=0, holds_not_sent=0,
                target_errors=0)


@dataclass
class LoopRecord:
    """Where the loop's cycles go (`ChaseLoop`'s log state): the run log, the simulator's truth for
    it, the last planning row, the after-cycle hooks and the counters of `LoopStats`."""

    runlog: RunLog | None = None
    truth: Callable[[float], Truth] | None = None
    last_row: dict | None = None  # this cycle's log row (planning cycles only)
    on_cycle: list[Callable[[], None]] = field(default_factory=list)
    counts: dict[str, int] = field(default_factory=_counts)
    target_link_failing: bool = False  # the last car-link read failed (logged once per run of failures)


class ChaseLoop:
    """The loop of one run. Collaborators are built by `companion.app.App` and passed in.

    Parameters
    ----------
    cfg : ChaseConfig
    clock : Clock
        The run's one clock (real or simulated).
    autopilot : Autopilot
    target : TargetSource
    mission : Mission
    runlog : RunLog, optional
        Gets one row per planning step (`CYCLE_COLUMNS`).
    truth : callable, optional
        ``truth(t_s) -> Truth``: a simulator's ground truth, logged beside the estimates.
    planner : Planner, optional
        Injected for tests; built from ``cfg.planner`` otherwise.
    schedule : optional
        When cycles run and which plan (`companion.schedule`); the flight's `CycleSchedule`
        at the link's setpoint rate unless given (a replay's `RecordedSchedule`).
    """

    def __init__(self, cfg: ChaseConfig, clock, autopilot: Autopilot, target: TargetSource, mission: Mission,
                 runlog: RunLog | None = None, truth: Callable[[float], Truth] | None = None,
                 planner: Planner | None = None, schedule=None) -> None:
        self.cfg = cfg
        self.clock = clock
        self.autopilot = autopilot
        self.target = target
        self.mission = mission
        self.planner = planner if planner is not None else make_controller(cfg.planner)
        period_s, per_plan = setpoint_periods(cfg)
        self.schedule = schedule if schedule is not None else CycleSchedule(clock, period_s, per_plan)
        self.budget = PlanBudget.from_config(cfg.planner)
        self.est = Estimates(cfg)
        gate = SetpointGate(GateLimits.from_planner(cfg.safety, cfg.planner))  # App.connect: the autopilot's
        self.stream = StreamState(gate, GimbalPointer(cfg.camera) if cfg.camera.gimbal else None)
        self.docking = DockingSession(cfg.docking)  # landing on the car (issue 12): `_docking`
        self.record = LoopRecord(runlog, truth)

    # ------------------------------------------------------------------ the parts' state, read by the App and tests
    @property
    def vehicle(self) -> VehicleFilter:
        return self.est.vehicle

    @property
    def car(self) -> CarTrack:
        return self.est.car

    @property
    def telemetry(self) -> Telemetry | None:
        return self.est.telemetry

    @property
    def plan(self) -> PlanResult | None:
        return self.stream.plan

    @property
    def last_sample(self) -> PlanSample | None:
        return self.stream.last_sample

    @property
    def last_row(self) -> dict | None:
        """This cycle's log row (planning cycles only)."""
        return self.record.last_row

    @property
    def on_cycle(self) -> list[Callable[[], None]]:
        """Hooks called after every cycle."""
        return self.record.on_cycle

    @property
    def runlog(self) -> RunLog | None:
        return self.record.runlog

    @runlog.setter
    def runlog(self, runlog: RunLog | None) -> None:
        self.record.runlog = runlog

    @property
    def period_s(self) -> float:
        return self.schedule.period_s

    @property
    def per_plan(self) -> int:
        return self.schedule.per_plan

    # ------------------------------------------------------------------ schedule
    @property
    def stats(self) -> LoopStats:
        return LoopStats(late_cycles=self.schedule.late_cycles, max_lateness_s=self.schedule.max_late_s,
                         gate_rejections=self.stream.gate.rejections,
                         gate_clamped=sum(self.stream.gate.clamped.values()), **self.budget.status(), **self.record.counts)

    def run(self, until: Callable[[], bool] | None = None, duration_s: float | None = None) -> None:
        """Cycle at the fixed rate until ``until()`` is true or ``duration_s`` (s) have passed."""
        end = math.inf if duration_s is None else self.clock.now() + duration_s
        while not (until is not None and until()) and self.clock.now() < end - 1e-9:
            self.cycle()
            self.wait_next()

    def wait_next(self) -> None:
        """Sleep (through the clock) to the next slot (`companion.schedule.CycleSchedule.wait_next`)."""
        self.schedule.wait_next()

    def resync(self) -> None:
        """Restart the schedule from now (after a blocking command such as arming)."""
        self.schedule.resync()

    # ------------------------------------------------------------------ one cycle
    def cycle(self) -> None:
        """Read, estimate, decide, plan (every ``per_plan`` cycles), stream, log."""
        now = self.clock.now()
        self.sync(now)
        planning = self.schedule.begin_cycle(now)
        if planning:
            self._docking(now)
        kind = setpoint_kind(self.mission.state)
        if planning and kind in (SetpointKind.CHASE, SetpointKind.PREDICTION):
            self._plan(now)
        if setpoint_kind(self.mission.state) is not SetpointKind.NONE:
            self._stream(now)
        self.record.last_row = self.row(now) if planning else None
        if self.record.last_row is not None and self.record.runlog is not None and not self.record.runlog.closed:
            self.record.runlog.write_cycle(self.record.last_row)
        self.record.counts["cycles"] += 1
        for hook in self.record.on_cycle:
            hook()

    def sync(self, now: float | None = None) -> None:
        """Poll the link, update the filters and the mission from what arrived."""
        now = self.clock.now() if now is None else now
        try:
            self.autopilot.poll()
        except LinkError as exc:
            _log.warning("autopilot poll failed: %s", exc)
        tel = self.autopilot.telemetry()
        self.est.feed_telemetry(tel)
        self.drain_target()
        self._mission_events(tel, now)

    def drain_target(self) -> None:
        """Read the car's link into the car filter (also while the vehicle is awaited: no backlog).

        A failed read of the car's own link (a TCP reset, a serial radio unplugged: `LinkError`)
        is counted and logged on the first of a run of them: the target ages and the loss ladder
        acts, as for a silent car. It used to end the service (and land) mid-chase."""
        try:
            observations = self.target.drain()
        except LinkError as exc:
            if not self.record.target_link_failing:
                _log.warning("car link read failed (%s): no car measurement until it reads again", exc)
            self.record.target_link_failing = True
            self.record.counts["target_errors"] += 1
            return
        self.record.target_link_failing = False  # read again: the next failure is said
        self.est.feed_targets(observations)

    def _jump_events(self, now: float) -> None:
        """A vehicle estimate or a car track that restarted far away: hold before chasing on (issue 8)."""
        vehicle_jumped, car_jumped = self.est.jumped()
        if (vehicle_jumped or car_jumped) and self.mission.state in ms.SAFE_HOLD_FROM:
            _log.warning("%s jumped: safe hold", "the vehicle estimate" if vehicle_jumped else "the car track")
            self.handle(ms.TargetReacquired(), now)

    def healthy_cycle(self) -> bool:
        """The last cycle heard the autopilot within `LINK_TIMEOUT_S` (what WATCHDOG=1 vouches for)."""
        return self.est.telemetry is not None and heard(self.est.telemetry, self.clock.now())

    def target_age_s(self, now: float) -> float:
        """Seconds since the last car measurement the filter accepted (inf before the first)."""
        return self.est.target_age_s(now)

    # ------------------------------------------------------------------ mission
    def handle(self, event: ms.Event, now: float | None = None) -> MissionState:
        """Apply one event and do what the state it leads to says (`companion.state_effects.ENTRY_TABLE`)."""
        now = self.clock.now() if now is None else now
        old = self.mission.state
        new = self.mission.handle(event, now)
        for effect in effects(old, new, event):
            self._apply(effect, old, now)
        return new

    def _mission_events(self, tel: Telemetry, now: float) -> None:
        for event in telemetry_events(tel, now, self.mission.state, self.mission.cfg.battery_low_pct):
            self.handle(event, now)
        if not heard(tel, now):
            return
        self._jump_events(now)
        self.handle(ms.Tick(self.target_age_s(now), self.mission.time_in_state_s(now)), now)
        if self.mission.state is MissionState.SAFE_HOLD and self._may_resume(now):
            self.handle(ms.ResumeChase(), now)
        self._retry_command(now)

    def _retry_command(self, now: float) -> None:
        """A LAND / RTL that failed is sent again (every `COMMAND_RETRY_S`) while the mission is
        still in ``landing`` / ``returning``: the companion streams nothing there, so a lost
        command left the vehicle hovering in GUIDED (or in PX4's offboard-loss action) with the
        mission saying "landing", and a stop waited for a touchdown that never came."""
        retry = self.stream.retry
        if retry is None:
            return
        effect, state, at_s, mode = retry
        tel = self.est.telemetry
        if self.mission.state is not state:
            self.stream.retry = None
        elif tel is None or tel.mode != mode:
            # The mode changed since: the command went through after all, or the operator or the
            # autopilot's own failsafe decided. Never fight them.
            self.stream.retry = None
            _log.warning("mission %s: the autopilot is in %s now: not sending the %s again", state.value,
                         tel.mode if tel is not None else "?", effect.value)
        elif now >= at_s - 1e-9:
            _log.warning("mission %s: sending the %s again (it failed)", state.value, effect.value)
            self._apply(effect, state, now)

    def _may_resume(self, now: float) -> bool:
        """``safe_hold`` may end: held ``safety.safe_hold_s``, target fresh, vehicle estimate fresh,
        and the vehicle at its hold point (within ``safety.safe_hold_resume_m``): the resumed plan starts
        where the vehicle is, and from a vehicle still braking metres past the point the first
        setpoint was a step the gate refused, back to safe_hold, again and again (issue 9)."""
        return (self.mission.time_in_state_s(now) >= self.cfg.safety.safe_hold_s - 1e-9
                and self.target_age_s(now) <= self.cfg.mission.coast_s and self.est.vehicle_fresh(now)
                and self._at_hold_point(now))

    def _at_hold_point(self, now: float) -> bool:
        p = self.stream.hold_point_m
        if p is None or not np.all(np.isfinite(p)):
            return True
        q = self._vehicle_position(now)
        return bool(np.max(np.abs(q - p)) <= self.cfg.safety.safe_hold_resume_m)

    def _apply(self, effect: Effect, old: MissionState, now: float) -> None:
        """One side effect of entering a state (`companion.state_effects`)."""
        new = self.mission.state
        if effect is Effect.LATCH_HOLD:
            self._latch_hold(new)
        elif effect is Effect.LATCH_SAFE_HOLD:
            self._latch_safe_hold(now)
        elif effect is Effect.DROP_PLAN:
            self._drop_plan()  # never stream a plan from before the pause
        elif effect is Effect.START_APPROACH:
            if self.est.car.ready:
                self.est.car.start_approach(now, self.stream.hold_point_m)
        elif effect in (Effect.START_DESCENT, Effect.END_DESCENT):
            self._docking_entered(old, new, now)  # landing on the car (issue 12)
        elif effect in (Effect.COMMAND_LAND, Effect.COMMAND_RETURN):
            land = effect is Effect.COMMAND_LAND
            ok = self._command("land" if land else "return", self.autopilot.land if land else self.autopilot.return_to_launch)
            tel = self.est.telemetry
            self.stream.retry = None if ok else (effect, new, now + COMMAND_RETRY_S, tel.mode if tel is not None else "")
        elif effect is Effect.COMMAND_HOLD:
            try:
                self.autopilot.hold()  # raised to the operator (`App.hold`, `App.stop`): not counted here
            finally:
                self.resync()
        elif effect is Effect.STOP_COMMANDING:
            # Counted, never raised: MAVSDK's offboard.stop() is a command, and with the link lost
            # it timed out out of the loop and ended the service in the failsafe.
            self._command("stop offboard", self.autopilot.stop_offboard)
            _log.warning("failsafe in %s, cause %s: the companion stops commanding; the autopilot is in charge",
                         old.value, self.mission.failsafe_cause or "?")

    # ------------------------------------------------------------------ landing on the car (issue 12)
    def _docking(self, now: float) -> None:
        """Each planning step: start a requested descent in ``chasing``; in ``docking`` lower the
        planner's height above the car as `companion.docking.Descent` says, or abort."""
        S, d = MissionState, self.docking
        if d.should_start(now, self.mission.state is S.CHASING):
            self.handle(ms.DockRequested(), now)
        if self.mission.state is not S.DOCKING or not (self.est.vehicle.ready and self.est.car.ready):
            return
        x = self.est.vehicle.estimate(now).x
        car = self.est.car.estimate(now).p_m
        step = d.step(now, x[8] - self.cfg.docking.roof_height_m, math.hypot(x[0] - car[0], x[4] - car[1]),
                      self.target_age_s(now))
        if step is not None and step.abort is not None:
            _log.warning("docking aborted (%s) at %.2f m above the roof: chasing again", step.abort,
                         x[8] - self.cfg.docking.roof_height_m)
            d.abort(now, step.abort)
            self.handle(ms.DockAborted(step.abort), now)
        elif step is not None:
            self.planner.docking_height_m = self.cfg.docking.roof_height_m + step.height_ref_m

    def _docking_entered(self, old: MissionState, new: MissionState, now: float) -> None:
        S, d = MissionState, self.docking
        if new is S.DOCKING:
            z = self.est.vehicle.estimate(now).x[8] if self.est.vehicle.ready else self.cfg.planner.follow_height_m
            d.start(now, z - self.cfg.docking.roof_height_m)
            return
        self.planner.docking_height_m = None  # the chase's (offset) height again
        if new is S.ARMED:
            tel = self.est.telemetry
            x = self.est.vehicle.estimate(now).x if self.est.vehicle.ready else [math.nan] * 10
            landed = tel is not None and tel.landed_state is LandedState.ON_GROUND
            if touched_down(self.cfg.docking, landed, x[8] - self.cfg.docking.roof_height_m, x[9]):
                d.landed(now)
                _log.info("touchdown on the car at t=%.2f s: disarming", now)
                self.stream.disarming_on_car = True
                try:
                    self._command("disarm", self.autopilot.disarm)
                finally:
                    self.stream.disarming_on_car = False
            else:
                _log.warning("landed while docking but not on the roof (%.2f m above it): not disarming",
                             x[8] - self.cfg.docking.roof_height_m)
            d.cancel()
        elif new in (S.COASTING, S.SAFE_HOLD):
            d.abort(now, "target_lost" if new is S.COASTING else "safe_hold")  # tried again once chasing
        elif new is not S.CHASING:
            d.cancel()  # the operator (hold, land, return) or a failsafe decided otherwise

    def stream_during_wait(self, now: float) -> None:
        """From inside a blocking command wait (the link clock's sleeps, `companion.app.KeepAliveClock`):
        while the disarm on the car's roof waits for its ACK, keep streaming the last plan (it moves
        with the car, pressed into the roof). A lost COMMAND_LONG or ACK costs a retry of
        ``link.command_timeout_s``; without setpoints PX4 declares offboard loss after
        COM_OF_LOSS_T (1 s) and holds a point the car drives away from, pulling the quad off."""
        if not self.stream.disarming_on_car or now < self.stream.wait_next_s - 1e-9:
            return
        self.stream.wait_next_s = now + self.schedule.period_s
        self._press(now, force=True)

    def _press(self, now: float, force: bool = False) -> bool:
        """In ``docking`` with the quad on the roof (or ``force``: disarming there), send the press
        setpoint (`companion.docking.press_setpoint`) instead of the plan; True when sent."""
        if not (force or self.mission.state is MissionState.DOCKING) or not (self.est.vehicle.ready and self.est.car.ready):
            return False
        x = self.est.vehicle.estimate(now).x
        if not force and not on_roof(self.cfg.docking, x[8] - self.cfg.docking.roof_height_m, x[9]):
            return False
        p, v = press_setpoint(self.cfg.docking, (x[0], x[4]), self.est.car.estimate(now).v_m_s, self.setpoint_lead_s())
        self.stream.last_sample = PlanSample(now, np.array(p), np.array(v), np.zeros(3))
        self._send(SetpointEnu(now, np.array(p), np.array(v), None, self.stream.hold_yaw_rad))
        return True

    def _drop_plan(self) -> None:
        """No plan streams, and the next one starts from the measured state (`Planner.restart`)."""
        self.stream.plan = None
        self.planner.restart()

    def _latch_safe_hold(self, now: float) -> None:
        """``safe_hold``'s point: the gate's last good setpoint, clamped into the fence."""
        home = self.est.home_enu_m()
        fallback = self.stream.hold_point_m if self.stream.hold_point_m is not None else self._vehicle_position(now)
        hold = self.stream.gate.safe_hold(now, fallback, home, self.stream.hold_yaw_rad)
        if hold is not None:
            self.stream.hold_point_m = hold.position_m
        self.stream.plan = None

    def _vehicle_position(self, now: float) -> np.ndarray:
        """The gated vehicle estimate's position when fresh, else the last setpoint sent, else the
        raw telemetry's (ENU, m)."""
        if self.est.vehicle_fresh(now):
            x = self.est.vehicle.estimate(now).x
            return np.array([x[0], x[4], x[8]])
        if self.stream.gate.last_sent is not None:
            return self.stream.gate.last_sent.position_m.copy()
        tel = self.est.telemetry
        return np.array(tel.position_enu_m, dtype=float) if tel is not None else np.full(3, math.nan)

    def offboard_hold_point(self, now: float | None = None) -> np.ndarray | None:
        """What the autopilot holds while control is taken (PX4's pre-stream): the vehicle's gated
        estimate (or the last setpoint sent) clamped into the fence; None when nothing finite."""
        now = self.clock.now() if now is None else now
        home = self.est.home_enu_m()
        p = self._vehicle_position(now)
        if not np.all(np.isfinite(p)):
            return None
        return clamp_into_fence(p, self.stream.gate.limits, home)

    def took_control(self, hold_p_m) -> None:
        """Control was taken holding ``hold_p_m`` (PX4's pre-stream): the gate's previous setpoint,
        so the first streamed setpoint is stepped from what the autopilot really holds."""
        if hold_p_m is not None:
            self.stream.gate.sent(SetpointEnu(self.clock.now(), np.array(hold_p_m, dtype=float), np.zeros(3)), accepted=True)

    def _latch_hold(self, state: MissionState) -> None:
        tel = self.est.telemetry
        # The filter's estimate, not the raw telemetry: a spoofed LOCAL_POSITION_NED is gated there.
        p = self._vehicle_position(self.clock.now())
        if not np.all(np.isfinite(p)):
            p = self.stream.hold_point_m if self.stream.hold_point_m is not None else np.zeros(3)
        p = np.array(p, dtype=float)
        if state is MissionState.CLIMBING:
            if self.stream.hold_point_m is not None and np.all(np.isfinite(self.stream.hold_point_m)):
                p[:2] = self.stream.hold_point_m[:2]  # straight up from where the hold was
            home_z = tel.home_enu_m[2] if tel is not None and math.isfinite(tel.home_enu_m[2]) else 0.0
            p[2] = max(p[2], home_z + self.cfg.mission.safe_altitude_m)  # never descends to it
        self.stream.hold_point_m = p
        st = self.stream
        if tel is not None and math.isfinite(tel.yaw_enu_rad) and (st.hold_yaw_rad is None or state is MissionState.CHASING):
            st.hold_yaw_rad = float(tel.yaw_enu_rad)

    def _command(self, what: str, fn: Callable[[], None]) -> bool:
        """``fn()``; a link failure is counted and logged, never raised. True when it went through."""
        try:
            fn()
            return True
        except LinkError as exc:
            self.record.counts["command_errors"] += 1
            _log.error("%s failed: %s", what, exc)
            return False
        finally:
            self.resync()  # a mode change waits for its confirmation: not a late cycle

    # ------------------------------------------------------------------ plan and stream
    def _plan(self, now: float) -> None:
        if not (self.est.car.ready and self.est.vehicle.ready):
            return
        if not self.est.vehicle_fresh(now):
            # No plan from a stale X0 (telemetry gone, or every frame gated): hold the last good setpoint.
            if not self.stream.vehicle_stale:
                self.stream.vehicle_stale = True
                _log.warning("vehicle estimate not fresh at t=%.2f s: holding the last good setpoint", now)
                self._latch_safe_hold(now)
            self.stream.plan = None
            return
        if self.stream.vehicle_stale:
            self._resume_from_hold(now)
        self.stream.vehicle_stale = False
        # The planner reads no clock: the budget is held here, on the run's clock (companion.plan_budget).
        x_now, started_s = self.est.vehicle.estimate(now).x, self.clock.now()
        try:
            plan, _ = plan_step(self.planner, self.est.car, self.est.vehicle, now)
            self.stream.plan = self.budget.check(plan, self.clock.now() - started_s, self.stream.plan, x_now)
        except PlanningError as exc:  # a counted fallback, never the end of the service
            self.stream.plan = self.budget.failed(exc, now, self.stream.plan, x_now)
        self.record.counts["plans"] += 1

    def _resume_from_hold(self, now: float) -> None:
        """After a stale-estimate hold the plan (and a running approach) starts at the held setpoint,
        at rest: the old plan moved on along its horizon and the approach point by its velocity
        times the hold, and resuming from either stepped the setpoint by up to ~1 m (the 1 h soak's
        audit violation, docs/RELIABILITY.md; tests/unit/test_resume_after_stale_hold.py)."""
        p = self.stream.hold_point_m
        if p is None or not np.all(np.isfinite(p)):
            return
        x = np.zeros(N_STATES)
        x[[IX, IY, IZ]] = p
        self.planner.previous = self.planner.hold(now, x)  # the next solve starts from it (x0_source plan)
        if self.est.car.approach is not None:
            self.est.car.start_approach(now, p)

    def latency_s(self) -> float:
        """The link's one-way latency the setpoints make up for (0 when not compensating), s."""
        measured = self.est.telemetry.link_latency_s if self.est.telemetry is not None else math.nan
        return self.cfg.estimation.query_time_s(0.0, measured)

    def setpoint_lead_s(self) -> float:
        """How far ahead of now the plan is sampled for a setpoint: latency + half a period, s."""
        return self.latency_s() + 0.5 * self.schedule.period_s

    def _stream(self, now: float) -> None:
        if self._press(now):
            return
        kind = setpoint_kind(self.mission.state)
        if self.stream.hold_point_m is None and not (kind in (SetpointKind.CHASE, SetpointKind.PREDICTION)
                                              and self.stream.plan is not None):
            self._latch_hold(self.mission.state)
        choice = choose_setpoint(self.cfg, kind, now, self.stream.plan, self.setpoint_lead_s(), self.stream.hold_point_m,
                                 self.stream.hold_yaw_rad, self.stream.gate.last_sent)
        self.stream.last_sample = choice.sample
        self.stream.hold_yaw_rad = choice.hold_yaw_rad
        self._send(choice.setpoint)
        streaming_plan = self.stream.plan is not None and kind in (SetpointKind.CHASE, SetpointKind.PREDICTION)
        if self.stream.camera is not None and streaming_plan and self.est.vehicle_fresh(now):
            # The gimbal on the car's prediction at now + lead (companion.camera, Gimbal Protocol v2).
            x = self.est.vehicle.estimate(now).x
            self.stream.camera.point(self.autopilot, self.stream.plan, now, x[[0, 4, 8]], x[[1, 5, 9]], self.setpoint_lead_s())

    def _send(self, candidate: SetpointEnu) -> None:
        """Gate the setpoint (`companion.setpoint_gate`) and send it, or the gate's safe hold instead."""
        now = self.clock.now()
        home = self.est.home_enu_m()
        verdict = self.stream.gate.check(dataclasses.replace(candidate, t_s=now), home)
        sp = verdict.setpoint
        if sp is None:
            # Before any setpoint was sent: the latched hold point, else where the vehicle is (never the rejected p).
            fallback = self.stream.hold_point_m if self.stream.hold_point_m is not None else self._vehicle_position(now)
            sp = self.stream.gate.safe_hold(now, fallback, home, candidate.yaw_rad)
            if sp is None:
                self.record.counts["holds_not_sent"] += 1
                return
            self.stream.last_sample = PlanSample(now, sp.position_m.copy(), np.zeros(3), np.zeros(3))
        self._send_checked(sp, accepted=verdict.ok)
        if not verdict.ok and self.stream.gate.streak_s(now) >= self.cfg.safety.reject_hold_s - 1e-9:
            if self.mission.state in ms.SAFE_HOLD_FROM:
                self.handle(ms.SetpointsRejected(), now)

    def _send_checked(self, sp: SetpointEnu, accepted: bool) -> None:
        try:
            self.autopilot.send_setpoint(sp)
            self.record.counts["setpoints_sent"] += 1
            self.stream.gate.sent(sp, accepted)
        except OperatorTookOverError:
            tel = self.autopilot.telemetry()
            self.handle(takeover_event(tel))
        except LinkError as exc:
            self.record.counts["setpoint_errors"] += 1
            _log.warning("setpoint not sent: %s", exc)

    def safety_status(self) -> dict:
        """The gate's and the filters' rejection counters, for ``chase status`` (`companion.app.App.status`)."""
        vc, cc = self.est.vehicle.counters, self.est.car.filter.counters
        out = self.stream.gate.status()
        out.update(
            safe_hold=self.mission.state is MissionState.SAFE_HOLD,
            approach=self.est.car.approach is not None,
            planning=self.budget.status(),
            car_reacquisitions=self.est.car.reacquisitions,
            vehicle_rejected={"time_jumps": vc.time_jumps, "gated": vc.gated, "out_of_order": vc.out_of_order,
                              "invalid": vc.invalid, "jump_reinits": vc.jump_reinits},
            car_rejected={"gated": cc.gated, "out_of_order": cc.out_of_order, "invalid": cc.invalid,
                          "jump_reinits": cc.jump_reinits},
        )
        return out

    # ------------------------------------------------------------------ log
    def row(self, now: float) -> dict:
        """The cycle's log row (`CYCLE_COLUMNS`)."""
        nan = math.nan
        r: dict = {"t": now, "mission": self.mission.state.value, "late_cycles": self.schedule.late_cycles,
                   "latency_ms": 1e3 * self.setpoint_lead_s(), "target_age_s": self.target_age_s(now)}
        if self.est.telemetry is not None and math.isfinite(self.est.telemetry.link_latency_s):
            r["link_latency_ms"] = 1e3 * self.est.telemetry.link_latency_s
        if self.est.telemetry is not None:
            r["mode"] = self.est.telemetry.mode
        if self.est.vehicle.ready:
            x = self.est.vehicle.estimate(now).x
            r.update(quad_columns(x))
        if self.est.car.ready:
            est = self.est.car.estimate(now)
            r.update(est_x=est.p_m[0], est_y=est.p_m[1], est_vx=est.v_m_s[0], est_vy=est.v_m_s[1],
                     est_heading=est.heading_rad, est_yaw_rate=est.yaw_rate_rad_s, car_freshness=est.freshness.value,
                     car_x=est.p_m[0], car_y=est.p_m[1], car_vx=est.v_m_s[0], car_vy=est.v_m_s[1])
        if self.est.last_target is not None:
            r.update(meas_x=self.est.last_target.position_enu_m[0], meas_y=self.est.last_target.position_enu_m[1])
        if self.record.truth is not None:
            tr = self.record.truth(now)
            r.update(car_x=tr.car_p_m[0], car_y=tr.car_p_m[1], car_vx=tr.car_v_m_s[0], car_vy=tr.car_v_m_s[1],
                     truth_quad_x=tr.quad_p_m[0], truth_quad_y=tr.quad_p_m[1], pointing_err_deg=tr.pointing_err_deg)
        plan = self.stream.plan
        if plan is not None and abs(plan.t0_s - now) < 1e-9:
            pred = plan.prediction.p_m[-1] if plan.prediction is not None else (nan, nan)
            r.update(pred_x=pred[0], pred_y=pred[1], status=plan.status.value, hard_feasible=plan.hard_feasible,
                     slack_used=plan.status is PlanStatus.SOFT, solve_ms=1e3 * plan.solve_time_s, iterations=plan.iterations,
                     x0_from_plan=plan.x0_from_plan, **offset_columns(plan))
        s = self.stream.last_sample
        if s is not None and setpoint_kind(self.mission.state) is not SetpointKind.NONE:
            r.update(setpoint_columns(s))
        return r
