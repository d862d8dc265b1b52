"""The App: one companion run wired together (DESIGN.md §5), and the operator's actions on it.

`App` builds (or is handed) the `Autopilot`, the `TargetSource`, the `ChaseLoop` (filters,
planner, mission), the `RunLog` and the `Notifier` from a `ChaseConfig` and a clock; `chase
run`, `chase sim --transport mavlink` and the control socket's commands all go through its
methods (``arm``, ``disarm``, ``takeoff``, ``land``, ``hold``, ``start_chase``, ``status``).

Stopping (SIGTERM under systemd): `request_stop` only sets a flag (signal-handler safe); the
loop notices it at the next cycle and `stop` does what ``service.on_sigterm`` says while in the
air — ``land`` (LAND mode, then keep logging until landed and disarmed, at most `STOP_WAIT_S`),
``hold`` (the autopilot's hold mode) or ``handback`` (stop streaming, change nothing: the
autopilot's own offboard-loss behaviour applies) — and flushes the logs.
"""

from __future__ import annotations

import dataclasses
import logging
import math
import time
from typing import Callable

from companion import mission as ms
from companion.config import ChaseConfig
from companion.errors import ChaseError
from companion.loop import ChaseLoop, Truth, heard
from companion.mission import IN_AIR_STATES, Mission, MissionState
from companion.notify import Notifier
from companion.operator import status_vector
from companion.runlog import RunLog, log_status
from link.mavlink_autopilot import MavlinkAutopilot
from link.ports import Autopilot, LinkError, NotReady, TargetSource
from link.target_sources import open_mavlink_car

_log = logging.getLogger("companion")

STOP_WAIT_S = 30.0  # after a stop request with on_sigterm=land: longest wait for touchdown
CONNECT_SLICE_S = 0.5  # connect waits this long at a time, then looks at stop requests
AIRBORNE_MARGIN_M = 0.3  # "at take-off altitude" once within this of it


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
        self.stop_requested = False
        self.stopped = False
        self.ready = False
        self.chase_started_s = math.nan
        self.control = None  # an object with poll(app), e.g. companion.control.ControlServer

    @classmethod
    def open(cls, cfg: ChaseConfig, clock, runlog: RunLog | None = None, notifier: Notifier | None = None,
             truth: Callable[[float], Truth] | None = None, unix_time_s: float | None = None) -> "App":
        """Open the MAVLink links named by ``cfg.link`` (the car on the vehicle's link unless
        ``link.target`` names another); the raw traffic goes to the run's ``flight.tlog``."""
        link = cfg.link
        if runlog is not None and cfg.log.tlog and not link.tlog_path:
            link = dataclasses.replace(link, tlog_path=str(runlog.tlog_path))
        unix = time.time() if unix_time_s is None else unix_time_s
        link_clock = KeepAliveClock(clock)
        ap = MavlinkAutopilot(link, link_clock, unix_time_s=unix)
        tlog = getattr(ap.conn, "tlog", None)
        if runlog is not None and tlog is not None and tlog.path == runlog.tlog_path:
            runlog.adopt_tlog(tlog)  # counted in log.max_run_mb; its errors show in status()
        try:
            car = open_mavlink_car(link, link_clock, origin_fn=lambda: ap.origin, autopilot_connection=ap.conn,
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

    def request_stop(self) -> None:
        """Ask the loop to stop at its next cycle (safe from a signal handler)."""
        self.stop_requested = True

    def stop(self, action: str | None = None) -> None:
        """End the run: ``land`` | ``hold`` | ``handback`` when in the air (default from config), flush logs."""
        action = action or self.cfg.service.on_sigterm
        if self.stopped:
            return
        self.notifier.stopping(status=f"stopping ({action}) in {self.mission.state.value}")
        try:
            self.loop.sync()
            if self.mission.state in IN_AIR_STATES:
                _log.info("stop in %s: %s", self.mission.state.value, action)
                if action == "land":
                    self.land()
                    self.loop.resync()
                    # On the ground and disarmed (PX4 and ArduPilot disarm by themselves after touchdown).
                    self.loop.run(until=lambda: self.mission.state not in ms.ARMED_STATES, duration_s=STOP_WAIT_S)
                elif action == "hold":
                    self.hold()
                else:
                    self.autopilot.stop_offboard()
        except (LinkError, ChaseError) as exc:
            _log.error("stop (%s) failed: %s", action, exc)
        finally:
            self.stopped = True
            if self.runlog is not None:
                self.runlog.flush()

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

    def _require(self, states, what: str) -> None:
        self.loop.sync()
        if self.mission.state not in states:
            raise AppError(f"cannot {what} in state {self.mission.state.value}")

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
        """Take off to ``alt_m`` (m above home); returns once the autopilot accepted it."""
        self._require((MissionState.ARMED,), "take off")
        self.autopilot.takeoff(alt_m)
        self._after_command()

    def wait_airborne(self, alt_m: float, timeout_s: float) -> None:
        """Run the loop until airborne within `AIRBORNE_MARGIN_M` of ``alt_m`` above home."""
        def up() -> bool:
            tel = self.loop.telemetry
            home_z = tel.home_enu_m[2] if math.isfinite(tel.home_enu_m[2]) else 0.0
            return self.mission.state is MissionState.AIRBORNE and tel.position_enu_m[2] - home_z >= alt_m - AIRBORNE_MARGIN_M
        self.run(until=up, duration_s=timeout_s)
        if not up() and not self.stop_requested:
            raise AppError(f"not airborne at {alt_m:g} m after {timeout_s:g} s (state {self.mission.state.value})")

    def land(self) -> None:
        self._require(IN_AIR_STATES, "land")
        self.loop.handle(ms.LandRequested())

    def hold(self) -> None:
        """Pause the chase: the autopilot holds position (its hold mode)."""
        self._require(IN_AIR_STATES, "hold")
        self.loop.handle(ms.HoldRequested())
        self.autopilot.hold()
        self._after_command()

    def return_to_launch(self) -> None:
        self._require(IN_AIR_STATES, "return")
        self.loop.handle(ms.ReturnRequested())

    def start_chase(self) -> None:
        """Take control (PX4 offboard / ArduPilot GUIDED) and chase the car."""
        self._require((MissionState.AIRBORNE, MissionState.LANDING, MissionState.RETURNING), "chase")
        self.autopilot.start_offboard()
        self.loop.resync()
        self.loop.handle(ms.ChaseRequested())
        self.chase_started_s = self.clock.now()

    def auto(self, alt_m: float, timeout_s: float = 30.0) -> None:
        """``run --auto``: arm, take off to ``alt_m``, chase."""
        self.arm()
        self.takeoff(alt_m)
        self.wait_airborne(alt_m, timeout_s)
        if not self.stop_requested:
            self.start_chase()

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
            **self.loop.safety_status(),
        }
