"""The App: one companion run wired together (DESIGN.md §5), and the operator's actions on it.

`App` builds (or is handed) the `Autopilot`, the `TargetSource`, the `ChaseLoop` (filters,
planner, mission), the `RunLog` and the `Notifier` from a `ChaseConfig` and a clock; `chase
run`, `chase sim --transport mavlink` and the control socket's commands all go through its
methods (``arm``, ``disarm``, ``takeoff``, ``land``, ``hold``, ``start_chase``, ``status``).

Stopping (SIGTERM/SIGINT, `chase run --duration`, an exception): `request_stop` only counts
the request (signal-handler safe); the loop and every wait notice it at the next cycle, and
`stop` looks the phase up in `STOP_TABLE` (the one table; docs/deploy.md prints it):

- nothing to command (``idle``, ``connected``; ``not_in_command``: armed, but this run never
  commanded the vehicle, e.g. a service restarted mid-air): nothing to do;
- armed on the ground: disarm (refused: as in the air);
- taking off or in the air (``taking_off``, ``airborne``, the chase ladder): what
  ``service.on_sigterm`` says: ``land`` (LAND, then keep the loop and the logs running until
  touchdown and disarm, at most `land_wait_s`), ``hold`` (the autopilot's hold mode) or
  ``handback`` (stop streaming, change nothing);
- ``landing``: keep landing, wait for touchdown as above; ``returning``: the autopilot's RTL
  flies home and lands, no wait; ``failsafe``: the autopilot is in charge, command nothing.

A second request during a stop is the faster stop: whatever was commanded stays commanded (a
land that was not yet sent is sent), and no wait runs any longer: the process exits and the
autopilot finishes the landing by itself. No request ever cancels a stop.

``with App.open(...) as app:`` (crazyflie's MotionCommander habit) stops and closes on the way
out whatever happened inside, exceptions included; ``with app.flight(alt_m):`` is the whole of
MotionCommander's habit: arm and take off on the way in (returning once airborne), stop on the
way out.
"""

from __future__ import annotations

import contextlib
import dataclasses
import enum
import logging
import math
from dataclasses import dataclass
from typing import Callable, Iterator

from companion.clock import unix_time_s as wall_unix_s
from companion import mission as ms
from companion.autopilot_limits import AutopilotLimits, read_autopilot_limits
from companion.config import ChaseConfig, docking_problem
from companion.errors import ChaseError
from companion.loop import ChaseLoop, Truth, heard
from companion.mission import IN_AIR_STATES, Mission, MissionState
from companion.notify import Notifier
from companion.operator import status_vector
from companion.runlog import RunLog, log_status
from companion.setpoint_gate import GateLimits
from companion.takeoff_wait import TakeoffProgress, mission_progress, takeoff_wait_s
from companion.takeoff_wait import wait_airborne as _wait_airborne
from estimation.config import car_flavour_tuning_changes
from link.mavlink_autopilot import MavlinkAutopilot
from link.ports import Autopilot, LandedState, LinkError, NotReady, TargetSource
from link.target_sources import open_mavlink_car
from planner.config import flavour_tuning_changes, with_flavour_tuning, with_model_preset
from planner.controllers import make_controller
from planner.offset import FollowOffset

_log = logging.getLogger("companion")

CONNECT_SLICE_S = 0.5  # connect waits this long at a time, then looks at stop requests
# Waiting for touchdown after a stop: a base (descent start, touchdown detection, the autopilot's
# disarm ~2 s later) plus the height at the slowest descent we expect (PX4 MPC_LAND_SPEED 0.7,
# ArduCopter LAND_SPEED 0.5 m/s), never beyond what TimeoutStopSec=180 leaves for flushing logs.
LAND_WAIT_BASE_S = 15.0
LAND_MIN_DESCENT_M_S = 0.4
LAND_WAIT_MAX_S = 170.0


def land_wait_s(height_m: float) -> float:
    """Longest wait (s) for touchdown and disarm from ``height_m`` above home (nan: the maximum)."""
    if not math.isfinite(height_m):
        return LAND_WAIT_MAX_S
    return min(LAND_WAIT_MAX_S, LAND_WAIT_BASE_S + max(0.0, height_m) / LAND_MIN_DESCENT_M_S)


class StopAction(str, enum.Enum):
    """What `App.stop` does in a phase (`STOP_TABLE`)."""

    NOTHING = "nothing"  # the companion does not have the vehicle: nothing to command
    DISARM = "disarm"  # armed on the ground (refused: ON_SIGTERM)
    ON_SIGTERM = "on_sigterm"  # in the air: service.on_sigterm (land | hold | handback)
    KEEP_LANDING = "keep_landing"  # already landing: wait for touchdown (bounded)
    KEEP_RETURNING = "keep_returning"  # the autopilot's RTL flies home and lands: no wait
    AUTOPILOT = "autopilot"  # failsafe: the autopilot's own failsafe acts, command nothing


TAKING_OFF = "taking_off"  # a stop phase, not a mission state: armed, take-off under way, not yet airborne
# A stop phase: the vehicle is armed (flying, perhaps) but this run never commanded it (a service
# restarted mid-air, or a second instance): a stop must not land what another flies.
NOT_IN_COMMAND = "not_in_command"

# The one stop table: phase (a mission state's value, or TAKING_OFF) -> what a stop does.
STOP_TABLE: dict[str, StopAction] = {
    MissionState.IDLE.value: StopAction.NOTHING,
    MissionState.CONNECTED.value: StopAction.NOTHING,
    MissionState.ARMED.value: StopAction.DISARM,
    NOT_IN_COMMAND: StopAction.NOTHING,
    TAKING_OFF: StopAction.ON_SIGTERM,
    MissionState.AIRBORNE.value: StopAction.ON_SIGTERM,
    MissionState.CHASING.value: StopAction.ON_SIGTERM,
    MissionState.COASTING.value: StopAction.ON_SIGTERM,
    MissionState.HOLDING.value: StopAction.ON_SIGTERM,
    MissionState.SAFE_HOLD.value: StopAction.ON_SIGTERM,
    MissionState.CLIMBING.value: StopAction.ON_SIGTERM,
    MissionState.DOCKING.value: StopAction.ON_SIGTERM,  # descending onto the car: as in the chase
    MissionState.LANDING.value: StopAction.KEEP_LANDING,
    MissionState.RETURNING.value: StopAction.KEEP_RETURNING,
    MissionState.FAILSAFE.value: StopAction.AUTOPILOT,
}


@dataclass(frozen=True)
class StopOutcome:
    """What `App.stop` did: the ``phase`` it found, the table's ``action``, what was commanded
    (``done``: "nothing", "disarm", "land", "hold", "handback", ...; "land+waited" once
    touchdown was seen), ``fast`` (a second request cut the waits), ``errors`` (one line each)
    and the mission ``final_state``."""

    phase: str
    action: StopAction
    done: str
    fast: bool
    final_state: str
    errors: tuple[str, ...] = ()


class AppError(ChaseError):
    """An operator action that does not apply now (e.g. chase while on the ground)."""


class KeepAliveClock:
    """The run's clock as the link sees it: every sleep also calls ``ping(now_s)``.

    A command that waits for its ACK and the new mode (entering offboard: the pre-stream plus
    a heartbeat, ~3.5 s) blocks the loop longer than ``WatchdogSec=2``; the process is alive
    and working, so the watchdog is fed from the waits too (the `Notifier` rate-limits it).
    """

    def __init__(self, clock, ping: Callable[[float], object] | None = None) -> None:
        self.clock = clock
        self.ping = ping

    def now(self) -> float:
        return self.clock.now()

    def sleep(self, duration_s: float) -> None:
        self.clock.sleep(duration_s)
        if self.ping is not None:
            self.ping(self.clock.now())


class App:
    """A companion run. Collaborators are passed in (tests, simulation) or built by `open`.

    Parameters
    ----------
    cfg : ChaseConfig
    clock : Clock
    autopilot : Autopilot
    target : TargetSource
    runlog : RunLog, optional
    notifier : Notifier, optional
        Default: a `Notifier` reading ``NOTIFY_SOCKET`` (a no-op outside systemd).
    truth : callable, optional
        A simulator's ground truth for the log (`companion.loop.Truth`).
    """

    def __init__(self, cfg: ChaseConfig, clock, autopilot: Autopilot, target: TargetSource,
                 runlog: RunLog | None = None, notifier: Notifier | None = None,
                 truth: Callable[[float], Truth] | None = None) -> None:
        self.cfg = cfg
        self.clock = clock
        self.autopilot = autopilot
        self.target = target
        self.runlog = runlog
        self.notifier = notifier if notifier is not None else Notifier()
        self.mission = Mission(cfg.mission, clock.now())
        self.loop = ChaseLoop(cfg, clock, autopilot, target, self.mission, runlog=runlog, truth=truth)
        self.loop.on_cycle.append(self._after_cycle)
        self.stop_requests = 0  # SIGTERM/SIGINT/--duration count: 1 stops, 2+ is the faster stop
        self.stopped = False
        self.stopping = False
        self.commanded = False  # this run sent the vehicle an action (arm, take-off, chase, ...)
        self.stop_outcome: StopOutcome | None = None
        self.ready = False
        self.chase_started_s = math.nan
        self._takeoff_spell_s = math.nan  # mission.entered_s of the ARMED spell a take-off was commanded in
        self.control = None  # an object with poll(app), e.g. companion.control.ControlServer
        self.autopilot_limits: AutopilotLimits | None = None  # read at connect (companion.autopilot_limits)
        self.planner_cfg = cfg.planner  # the controller's config: planner.autopilot and the model preset applied at connect

    @classmethod
    def open(cls, cfg: ChaseConfig, clock, runlog: RunLog | None = None, notifier: Notifier | None = None,
             truth: Callable[[float], Truth] | None = None, unix_time_s: float | None = None) -> "App":
        """Open the MAVLink links named by ``cfg.link`` (the car on the vehicle's link unless
        ``link.target`` names another); the raw traffic goes to the run's ``flight.tlog``."""
        link = cfg.link
        if runlog is not None and cfg.log.tlog and not link.tlog_path:
            link = dataclasses.replace(link, tlog_path=str(runlog.tlog_path))
        unix = wall_unix_s() if unix_time_s is None else unix_time_s
        link_clock = KeepAliveClock(clock)
        if link.api == "mavsdk":
            # MAVSDK owns the vehicle's connection (LinkConfig made sure the car has its own link);
            # imported here so a pymavlink run never loads mavsdk.
            from link.mavsdk_autopilot import MavsdkAutopilot

            ap = MavsdkAutopilot(link, link_clock)
        else:
            ap = MavlinkAutopilot(link, link_clock, unix_time_s=unix)
        conn = getattr(ap, "conn", None)
        tlog = getattr(conn, "tlog", None)
        if runlog is not None and tlog is not None and tlog.path == runlog.tlog_path:
            runlog.adopt_tlog(tlog)  # counted in log.max_run_mb; its errors show in status()
        try:
            car = open_mavlink_car(link, link_clock, origin_fn=lambda: ap.origin, autopilot_connection=conn,
                                   unix_time_s=unix)
        except (LinkError, OSError):
            ap.close()
            raise
        app = cls(cfg, clock, ap, car, runlog=runlog, notifier=notifier, truth=truth)
        link_clock.ping = app._keep_alive
        return app

    # ------------------------------------------------------------------ life cycle
    def connect(self, timeout_s: float) -> bool:
        """Wait for the vehicle (heartbeat, valid position, pre-arm ok); READY when it is there.

        Waits in slices of `CONNECT_SLICE_S` so a stop request (SIGTERM while the vehicle
        boots) ends the wait: returns False then. Raises `link.ports.NotReady` (naming what is
        missing) after ``timeout_s`` (s).
        """
        deadline = self.clock.now() + timeout_s
        while True:
            if self.control is not None:
                self.control.poll(self)  # `chase status` answers while the vehicle is awaited (issue 13)
            self.loop.drain_target()  # the car's link read while waiting: no seconds-old backlog at ready (issue 9)
            try:
                self.autopilot.wait_ready(max(0.0, min(CONNECT_SLICE_S, deadline - self.clock.now())))
                break
            except NotReady as exc:
                if self.stop_requested:
                    return False
                if self.clock.now() >= deadline - 1e-9:
                    missing = str(exc).rpartition(" s: ")[2]  # "no autopilot heartbeat", ...
                    raise NotReady(f"vehicle not ready after {timeout_s:g} s: {missing}") from None
        self.loop.sync()
        # The planner's limits: min(planner.autopilot, the autopilot's parameters) (issue 9).
        self.autopilot_limits = read_autopilot_limits(self.autopilot, self.cfg.planner.autopilot, self.loop.telemetry.flavour)
        # ... and the identified model planner.model_preset names (the flavour's with auto; issue 11).
        flavour = self.loop.telemetry.flavour
        flavour_name = flavour.value if flavour is not None else None
        planner_cfg = with_model_preset(dataclasses.replace(self.cfg.planner, autopilot=self.autopilot_limits.limits),
                                        flavour_name)
        tuning = flavour_tuning_changes(planner_cfg, flavour_name)  # planner.flavour_tuning (issue 9, pursuit)
        if tuning:  # only the keys applied: one the operator set keeps its value and is not named here
            _log.info("planner tuning for the %s autopilot (planner.flavour_tuning auto): %s", flavour_name,
                      ", ".join(f"{k} {v}" for k, v in tuning.items()))
        planner_cfg = with_flavour_tuning(planner_cfg, flavour_name)
        # ... and the car filter's under the same switch (estimation.config.FLAVOUR_CAR_TUNING).
        car_tuning = (car_flavour_tuning_changes(self.cfg.estimation.car, flavour_name)
                      if planner_cfg.flavour_tuning == "auto" else {})
        estimation_cfg = self.cfg.estimation
        if car_tuning:
            _log.info("car filter tuning for the %s autopilot (planner.flavour_tuning auto): %s", flavour_name,
                      ", ".join(f"estimation.car.{k} {v}" for k, v in car_tuning.items()))
            estimation_cfg = dataclasses.replace(estimation_cfg, car=dataclasses.replace(estimation_cfg.car, **car_tuning))
            self.loop.est.car.filter.retune(estimation_cfg.car)
        if planner_cfg.model != self.cfg.planner.model:
            _log.info("planner model: the preset `chase identify` fitted (planner.model_preset %s, %s autopilot)",
                      self.cfg.planner.model_preset, flavour_name or "unknown")
        if self.runlog is not None and (estimation_cfg != self.cfg.estimation or dataclasses.replace(
                planner_cfg, autopilot=self.cfg.planner.autopilot) != self.cfg.planner):
            # config.yaml says which model and tuning flew (chase replay rebuilds the planner and filters from it)
            self.runlog.write_config(dataclasses.replace(self.cfg, estimation=estimation_cfg, planner=dataclasses.replace(
                planner_cfg, autopilot=self.cfg.planner.autopilot, model_preset="none", flavour_tuning="none")))
        self.planner_cfg = planner_cfg  # what the controller flies with (the bench builds its baselines from it)
        if planner_cfg != self.cfg.planner:
            self.loop.planner = make_controller(planner_cfg)
        # The gate from the same limits the controller flies with (never above the autopilot's).
        self.loop.stream.gate.use_limits(GateLimits.from_planner(self.cfg.safety, planner_cfg, self.autopilot_limits))
        self.ready = True
        tel = self.loop.telemetry
        self.notifier.ready(status=f"{self.mission.state.value}: {tel.flavour.value if tel.flavour else '?'} "
                                   f"autopilot, mode {tel.mode}")
        _log.info("vehicle ready (%s, mode %s)", tel.flavour.value if tel.flavour else "?", tel.mode)
        return True

    def run(self, until: Callable[[], bool] | None = None, duration_s: float | None = None) -> None:
        """Run the loop until ``until()``, ``duration_s`` (s) or a stop request."""
        self.loop.resync()
        self.loop.run(until=lambda: self.stop_requested or (until is not None and until()), duration_s=duration_s)

    @property
    def stop_requested(self) -> bool:
        return self.stop_requests > 0

    @property
    def fast_stop(self) -> bool:
        """A second request came: stop without waiting (module docstring)."""
        return self.stop_requests > 1

    def request_stop(self) -> None:
        """Ask the loop to stop at its next cycle; a second call asks for the faster stop.

        Safe from a signal handler: it only counts.
        """
        self.stop_requests += 1

    def stop_phase(self) -> str:
        """The `STOP_TABLE` row that applies now (after a `loop.sync`)."""
        state = self.mission.state
        if not self.ready:
            return MissionState.IDLE.value  # never had the vehicle: a stop commands nothing
        if not self.commanded and state not in (MissionState.IDLE, MissionState.CONNECTED):
            return NOT_IN_COMMAND
        if state is MissionState.ARMED:
            tel = self.loop.telemetry
            leaving = tel is not None and tel.landed_state in (LandedState.TAKEOFF, LandedState.IN_AIR)
            if leaving or self.mission.entered_s == self._takeoff_spell_s:
                return TAKING_OFF
        return state.value

    def stop(self, action: str | None = None) -> StopOutcome:
        """End the run as `STOP_TABLE` says for the phase now; flush the logs. Idempotent.

        ``action`` overrides ``service.on_sigterm`` (``land`` | ``hold`` | ``handback``) for the
        in-air rows. Never raises for a link or command failure: each is logged and listed in
        the outcome, and the next safer thing is tried (a refused disarm -> as in the air, a
        failed land -> hold).
        """
        if self.stop_outcome is not None:
            return self.stop_outcome
        in_air = action or self.cfg.service.on_sigterm
        errors: list[str] = []
        phase = MissionState.IDLE.value
        row = StopAction.NOTHING
        done = "nothing"
        try:
            try:
                self.loop.sync()
            except (LinkError, ChaseError, OSError) as exc:
                errors.append(f"sync: {exc}")
            phase = self.stop_phase()
            row = STOP_TABLE[phase]
            self.stopping = True  # from here operator requests other than status and land are refused
            self.notifier.stopping(status=f"stopping in {phase}: {row.value}"
                                          + (f" ({in_air})" if row is StopAction.ON_SIGTERM else ""))
            _log.info("stop in %s: %s%s", phase, row.value, f" ({in_air})" if row is StopAction.ON_SIGTERM else "")
            try:
                done = self._do_stop(row, in_air, errors)
            except (LinkError, ChaseError, OSError) as exc:  # the last resort failed too: say so, never raise
                errors.append(f"{row.value}: {exc}")
                done = f"failed ({row.value})"
        finally:
            self.stopped = True
            if self.runlog is not None:
                try:
                    self.runlog.flush()
                except OSError as exc:
                    errors.append(f"log flush: {exc}")
        for e in errors:
            _log.error("stop: %s", e)
        self.stop_outcome = StopOutcome(phase, row, done, self.fast_stop, self.mission.state.value, tuple(errors))
        return self.stop_outcome

    def _do_stop(self, row: StopAction, in_air: str, errors: list[str]) -> str:
        if row is StopAction.NOTHING:
            return "nothing"
        if row is StopAction.AUTOPILOT:
            self.autopilot.stop_offboard()
            return "nothing (the autopilot is in charge)"
        if row is StopAction.KEEP_RETURNING:
            self.autopilot.stop_offboard()
            return "nothing (returning to launch)"
        if row is StopAction.KEEP_LANDING:
            return "landing" + self._wait_touchdown()
        if row is StopAction.DISARM:
            try:
                self.autopilot.disarm()
                self._after_command()
                return "disarm"
            except (LinkError, ChaseError) as exc:
                errors.append(f"disarm refused ({exc}): stopping as in the air")
        if in_air == "land":
            try:
                self._command_land()
                return "land" + self._wait_touchdown()
            except (LinkError, ChaseError) as exc:
                errors.append(f"land failed ({exc}): holding instead")
                in_air = "hold"
        if in_air == "hold":
            try:
                if self.mission.state in IN_AIR_STATES:
                    self.loop.handle(ms.HoldRequested())  # the entry table commands the autopilot's hold
                else:
                    self.autopilot.hold()
                self._after_command()
                return "hold"
            except (LinkError, ChaseError) as exc:
                errors.append(f"hold failed ({exc}): handing back")
        self.autopilot.stop_offboard()
        return "handback"

    def _command_land(self) -> None:
        if self.mission.state in IN_AIR_STATES:
            failed = self.loop.stats.command_errors
            self.loop.handle(ms.LandRequested())  # LANDING: the loop commands LAND, stops streaming
            if self.loop.stats.command_errors > failed:
                raise AppError("the autopilot did not take LAND")
        else:  # taking off (or a refused disarm): the mission still says "armed"
            self.autopilot.land()
            self._after_command()

    def _wait_touchdown(self) -> str:
        """Keep the loop (and the log) running until disarmed, bounded; "" or why it ended early."""
        if self.fast_stop:
            return " (second stop request: not waiting; the autopilot lands by itself)"
        tel = self.loop.telemetry
        height = tel.position_enu_m[2] - (tel.home_enu_m[2] if math.isfinite(tel.home_enu_m[2]) else 0.0) \
            if tel is not None else math.nan
        wait_s = land_wait_s(height)
        self.loop.resync()
        self.loop.run(until=lambda: self.mission.state not in ms.ARMED_STATES or self.fast_stop, duration_s=wait_s)
        if self.mission.state not in ms.ARMED_STATES:
            return "+waited"
        if self.fast_stop:
            return " (second stop request: stopped waiting; the autopilot lands by itself)"
        _log.error("still %s %.0f s after the stop: exiting, the autopilot keeps landing", self.mission.state.value,
                   wait_s)
        return f" (not down after {wait_s:.0f} s; the autopilot keeps landing)"

    def __enter__(self) -> "App":
        return self

    def __exit__(self, *exc: object) -> None:
        try:
            self.stop()
        finally:
            self.close()

    @contextlib.contextmanager
    def flight(self, alt_m: float, timeout_s: float | None = None) -> Iterator["App"]:
        """Arm, take off to ``alt_m`` and wait until airborne; on the way out, whatever happened
        inside (an exception included, or a failed take-off), `stop` as `STOP_TABLE` says.

        The links stay open (`close` is the `App` context's): ``with App.open(...) as app, app.flight(2.0):``.
        """
        try:
            self.arm()
            self.takeoff(alt_m)
            self.wait_airborne(alt_m, timeout_s)
            yield self
        finally:
            self.stop()

    def close(self) -> None:
        """Close the links and the log (after `stop`)."""
        try:
            self.target.close()
            self.autopilot.close()
        finally:
            if self.runlog is not None:
                self.runlog.close()
            self.notifier.close()

    def _keep_alive(self, now_s: float) -> None:
        # Fresh telemetry, not the loop's last snapshot: the wait may be longer than the link timeout.
        if self.ready and self.notifier.watchdog_enabled and heard(self.autopilot.telemetry(), now_s):
            self.notifier.watchdog(now_s)
        self.loop.stream_during_wait(now_s)  # only while disarming on the car's roof (issue 12)

    def _after_cycle(self) -> None:
        if self.control is not None:
            self.control.poll(self)
        if not self.ready:
            return
        self.notifier.status(f"{self.mission.state.value}")
        if self.loop.healthy_cycle():
            self.notifier.watchdog(self.clock.now())

    # ------------------------------------------------------------------ operator actions
    def _after_command(self) -> None:
        # A command waits for its ACK (seconds, through the clock): catch up on what arrived
        # and restart the schedule, so the wait is not counted as late cycles.
        self.loop.sync()
        self.loop.resync()

    def _refuse_while_stopping(self, what: str) -> None:
        # The stop's own landing wait runs the loop, which serves the control socket: a `chase
        # chase` or `takeoff` then must not undo the stop (a `land` may only repeat it).
        if self.stopping and what != "land":
            raise AppError(f"cannot {what}: the service is stopping")

    def _require(self, states, what: str) -> None:
        self._refuse_while_stopping(what)
        self.loop.sync()
        if self.mission.state not in states:
            raise AppError(f"cannot {what} in state {self.mission.state.value}")
        self.commanded = True

    def arm(self) -> None:
        """Arm on the ground (ArduPilot: GUIDED first)."""
        self._require((MissionState.CONNECTED,), "arm")
        self.autopilot.arm()
        self._after_command()

    def disarm(self, force: bool = False) -> None:
        self._require(ms.ARMED_STATES | {MissionState.FAILSAFE}, "disarm")
        self.autopilot.disarm(force=force)
        self._after_command()

    def takeoff(self, alt_m: float) -> None:
        """Command a take-off to ``alt_m`` (m above home); returns once the autopilot accepted it.

        The loop keeps running (the control socket stays answerable during the climb): callers
        that need "airborne" wait for it, `wait_airborne` in process, `chase takeoff` through
        the service's ``status`` (`companion.takeoff_wait`).
        """
        self._require((MissionState.ARMED,), "take off")
        self._takeoff_spell_s = self.mission.entered_s
        self.autopilot.takeoff(alt_m)
        self._after_command()

    def takeoff_progress(self) -> TakeoffProgress:
        """How the climb is going, for `companion.takeoff_wait.wait_airborne`."""
        return mission_progress(self.mission.state.value, self._height_m())

    def wait_airborne(self, alt_m: float, timeout_s: float | None = None) -> None:
        """Run the loop until airborne within `AIRBORNE_MARGIN_M` of ``alt_m`` above home.

        ``timeout_s`` defaults to `takeoff_wait_s`. Returns early on a stop request.

        Raises
        ------
        TakeoffFailed
            Not airborne in time, or the mission left ``armed``/``airborne`` (landing, failsafe).
        """
        timeout_s = takeoff_wait_s(alt_m) if timeout_s is None else timeout_s

        def sleep(_dt: float) -> None:  # one loop cycle: the loop's schedule paces it
            self.loop.cycle()
            self.loop.wait_next()

        def progress() -> TakeoffProgress:
            if self.stop_requested:  # stop: report "done" so the caller can look at stop_requested
                return TakeoffProgress(True, math.nan, self.mission.state.value)
            return self.takeoff_progress()

        self.loop.resync()
        _wait_airborne(progress, sleep, self.clock.now, alt_m, timeout_s)

    def _height_m(self) -> float:
        tel = self.loop.telemetry
        if tel is None:
            return math.nan
        home_z = tel.home_enu_m[2] if math.isfinite(tel.home_enu_m[2]) else 0.0
        return float(tel.position_enu_m[2] - home_z)

    def _require_in_air(self, what: str) -> bool:
        """In the air (True) or taking off (False: the mission still says ``armed``); else `AppError`."""
        self._refuse_while_stopping(what)
        self.loop.sync()
        in_air = self.mission.state in IN_AIR_STATES
        if not in_air and not (self.ready and self.mission.state is MissionState.ARMED
                               and self.stop_phase() == TAKING_OFF):
            raise AppError(f"cannot {what} in state {self.mission.state.value}")
        self.commanded = True
        return in_air

    def land(self) -> None:
        """Land now (the autopilot's land mode); during the take-off climb too."""
        if self._require_in_air("land"):
            self.loop.handle(ms.LandRequested())
        else:
            self.autopilot.land()
            self._after_command()

    def hold(self) -> None:
        """Pause the chase: the autopilot holds position (its hold mode); during the take-off climb too."""
        if self._require_in_air("hold"):
            self.loop.handle(ms.HoldRequested())  # the entry table commands the autopilot's hold
        else:
            self.autopilot.hold()
        self._after_command()

    def return_to_launch(self) -> None:
        self._require(IN_AIR_STATES, "return")
        self.loop.handle(ms.ReturnRequested())

    def start_chase(self) -> None:
        """Take control (PX4 offboard / ArduPilot GUIDED) and chase the car."""
        self._require((MissionState.AIRBORNE, MissionState.LANDING, MissionState.RETURNING), "chase")
        # The pre-stream before OFFBOARD holds the gated point, not raw telemetry (issue 8).
        hold = self.loop.offboard_hold_point()
        self.autopilot.start_offboard(hold_position_enu_m=hold)
        self.loop.took_control(hold)
        self.loop.resync()
        self.loop.handle(ms.ChaseRequested())
        self.chase_started_s = self.clock.now()

    def land_on_car(self) -> None:
        """Land on the moving car (issue 12): chase (taking control first when only airborne), then
        descend inside the cone, touch down on the roof and disarm (`companion.docking`)."""
        S = MissionState
        problem = docking_problem(self.cfg)
        if problem is not None:
            raise AppError(f"cannot land on the car: {problem}")
        self._require((S.AIRBORNE, S.CHASING, S.COASTING, S.HOLDING, S.SAFE_HOLD, S.DOCKING), "land on the car")
        if self.mission.state is S.AIRBORNE:
            self.start_chase()
        if self.mission.state is not S.DOCKING:
            self.loop.docking.request(self.clock.now())  # the loop starts the descent when chasing

    def set_offset(self, frame: str, vector) -> str:
        """Change the follow offset in flight (``chase offset``): the planner moves to it at
        ``planner.offset``'s speed and acceleration limits (planner/offset.py). A bad offset is a
        `ValueError` (the planner's `PlanningError`) and changes nothing."""
        self._refuse_while_stopping("offset")
        if not hasattr(self.loop.planner, "set_offset"):
            raise AppError(f"cannot change the offset: planner.controller {self.cfg.planner.controller} has none "
                           "(the offset moves the MPC's reference: planner.controller mpc)")
        self.loop.planner.set_offset(self.clock.now(), frame, vector)
        names = ("behind", "left", "up") if frame == "car" else ("north", "east", "up")
        return "offset " + " ".join(f"{n} {v:g}" for n, v in zip(names, vector)) + f" m ({frame} frame)"

    def auto(self, alt_m: float, timeout_s: float | None = None) -> None:
        """``run --auto``: arm, take off to ``alt_m``, chase; each step only if no stop was requested.

        With ``mission.end: land-on-car`` the chase lands on the car after ``mission.end_after_s``.
        """
        for step in (self.arm, lambda: self.takeoff(alt_m), lambda: self.wait_airborne(alt_m, timeout_s),
                     self.start_chase):
            if self.stop_requested:
                return
            step()
        if self.cfg.mission.end == "land-on-car":
            self.loop.docking.request(self.clock.now() + self.cfg.mission.end_after_s)

    def status(self) -> dict:
        """One screen of state: mode, armed, position, target freshness, last plan, mission.

        The keys of `companion.operator.direct_status` (what ``chase status`` prints without a
        service) plus the service's own: ``mission``, ``in_control``, ``target_freshness``,
        ``plan_solve_ms``, the loop's counters, the failsafe's cause, the setpoint gate's and the
        filters' rejection counters (`companion.loop.ChaseLoop.safety_status`) and the run folder's
        (`companion.runlog.log_status`: ``logging``, ``log_error``, ``log_bytes``). Unknown vectors
        are None, never NaN.
        """
        tel = self.loop.telemetry
        now = self.clock.now()
        plan = self.loop.plan
        age = self.loop.target_age_s(now)
        stats = self.loop.stats
        car = self.loop.car.estimate(now) if self.loop.car.ready else None
        battery = tel.battery_remaining_pct if tel is not None else math.nan
        return {
            "source": "service",
            "t_s": now,
            "mission": self.mission.state.value,
            "connected": bool(tel is not None and tel.connected),
            "autopilot": tel.flavour.value if tel is not None and tel.flavour else None,
            "mode": tel.mode if tel is not None else "",
            "armed": bool(tel is not None and tel.armed),
            "landed_state": tel.landed_state.name.lower() if tel is not None else None,
            "in_control": bool(tel is not None and tel.in_control),
            "position_enu_m": status_vector(tel.position_enu_m) if tel is not None else None,
            "height_above_home_m": round(h, 3) if math.isfinite(h := self._height_m()) else None,
            "velocity_enu_m_s": status_vector(tel.velocity_enu_m_s) if tel is not None else None,
            "battery_remaining_pct": float(battery) if math.isfinite(battery) else None,
            "target_age_s": round(age, 3) if math.isfinite(age) else None,
            "target_freshness": car.freshness.value if car is not None else "none",
            "target_position_enu_m": status_vector([car.p_m[0], car.p_m[1], 0.0]) if car is not None else None,
            "plan_status": plan.status.value if plan is not None else None,
            "plan_solve_ms": 1e3 * plan.solve_time_s if plan is not None else None,
            "cycles": stats.cycles,
            "late_cycles": stats.late_cycles,
            "setpoints_sent": stats.setpoints_sent,
            **log_status(self.runlog),
            "failsafe_cause": self.mission.failsafe_cause,
            "last_failsafe_cause": self.mission.last_cause,  # the run's latest, kept after the state moved on
            **self._convergence_status(now),
            "autopilot_limits": self.autopilot_limits.as_dict() if self.autopilot_limits is not None else None,
            **self.loop.safety_status(),
            "docking": self.loop.docking.status(),
            **self._offset_status(now),
        }

    def _offset_status(self, now: float) -> dict:
        """``offset_frame``, ``offset_m`` (now) and ``offset_target_m`` (planner/offset.py), in the
        frame's order (car: behind, left, up; local: north, east, up); None without an offset."""
        offset = getattr(self.loop.planner, "offset", None)
        if not isinstance(offset, FollowOffset):  # a test's planner wrapper
            return {"offset_frame": None, "offset_m": None, "offset_target_m": None}
        frame, current, target = offset.current(now)
        return {"offset_frame": frame, "offset_m": status_vector(current), "offset_target_m": status_vector(target)}

    def _convergence_status(self, now: float) -> dict:
        """``converging`` (None before any plan, False while the planner's convergence watch
        holds, `planner.convergence`) and ``converging_reason`` (why not, else None)."""
        monitor = getattr(self.loop.planner, "monitor", None)
        if monitor is None or self.loop.plan is None:
            return {"converging": None, "converging_reason": None}
        if not monitor.holding(now) or monitor.last_episode is None:
            return {"converging": True, "converging_reason": None}
        t, distance, bad = monitor.last_episode
        reason = (f"{bad:.0%} of plans soft or fallbacks over {monitor.cfg.window_s:g} s while the distance to the "
                  f"car grew to {distance:.1f} m: holding, chasing again in {monitor.hold_until_s - now:.1f} s "
                  f"(episode {monitor.episodes})")
        return {"converging": False, "converging_reason": reason}
