"""The fault matrix and the soak (issue 8): the companion flown against a faulty MockWorld.

`FaultFlight` is `companion.mavlink_sim.run_mavlink`'s set-up (the real `App` over UDP loopback
to a `sitl_mock.world.MockWorld`, one `SimClock`, lock-step) opened for faults: world faults
go to ``world.schedule`` (`sitl_mock.faults`), host faults are the companion's own —
``planner_fail`` (every QP solve in the window fails), ``planner_late`` (every solve takes
``value`` s of simulated time, over the stock 50 ms budget), ``disk_full`` (the run folder's
open files start failing with ENOSPC, the kernel's own error via ``/dev/full``) and
``second_instance`` (a second companion opens the same link). The mock's `SetpointAudit`
checks every setpoint the companion sends; each cycle the flight records the mission state,
whether the companion meant to stream, and the true horizontal error, so a case can say how
long the recovery took on the simulated clock.

`MATRIX` is the fault matrix of docs/RELIABILITY.md: one `Case` per fault with its expected
behaviour; tests/integration/test_fault_matrix.py flies each and asserts it. `soak` flies one
long lock-step session with random faults from the matrix and an operator who re-engages,
lands and swaps the battery as a pilot would (`chase soak`).
"""

from __future__ import annotations

import dataclasses
import logging
import math
import os
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np

from companion.clock import wall_timer_s
from companion.app import App, AppError
from companion.clock import SimClock
from companion.config import ChaseConfig
from companion.errors import ChaseError
from companion.loop import CYCLE_COLUMNS
from companion.mavlink_sim import CONNECT_TIMEOUT_S, TAKEOFF_TIMEOUT_S, free_udp_port, sim_config
from companion.mission import MissionState, streams_setpoints
from companion.notify import Notifier
from companion.runlog import RunLog
from link.frames import ned_to_enu
from link.ports import LinkError
from planner.mpc import QpSolution
from sitl_mock.car import ParkedCar
from sitl_mock.faults import HOST_KINDS, Fault, LapCar
from sitl_mock.scenarios import make_scenario
from sitl_mock.setpoint_audit import AuditLimits, AuditReport
from sitl_mock.world import MockWorld

_log = logging.getLogger("companion")

S = MissionState
STOCK_TIME_BUDGET_S = 0.05  # planner.mpc.solver.time_budget_s's default: what a late solve overruns
RECOVERED_ERROR_M = 0.3  # "recovered": the true horizontal error back under this ...
RECOVERED_HOLD_S = 1.0  # ... for this long, while chasing
GAP_BOUND_S = 0.5  # longest setpoint gap allowed while streaming: half PX4's COM_OF_LOSS_T (1 s)


def rss_bytes() -> int:
    """Resident set size of this process from /proc/self/statm (Linux; 0 elsewhere)."""
    try:
        with open("/proc/self/statm", encoding="ascii") as fh:
            return int(fh.read().split()[1]) * os.sysconf("SC_PAGE_SIZE")
    except (OSError, ValueError, IndexError):
        return 0


class FaultyMpc:
    """The planner's QP solver with the host's planner faults applied (delegates otherwise).

    ``planner_fail`` returns a failed solve; ``planner_late`` sleeps the run's clock for the
    fault's ``value`` (the stream stalls as behind a slow solve) and reports that solve time
    against the stock budget, so the loop's budget (`companion.plan_budget`) decides. Outside the
    windows the budget stays what the config says (0 in lock-step: no wall-clock dependence).
    """

    def __init__(self, planner, clock, faults: Callable[[float], list[Fault]], budget=None) -> None:
        self._loop_budget = budget  # the loop's PlanBudget: the companion holds the budget (companion.plan_budget)
        self._mpc = planner.mpc
        self._planner = planner
        self._clock = clock
        self._faults = faults
        self._cfg = planner.cfg
        self.failed = 0
        self.late = 0
        self._budget_now = planner.cfg.mpc.solver.time_budget_s

    def __getattr__(self, name):
        return getattr(self._mpc, name)

    def _budget(self, budget_s: float) -> None:
        if budget_s == self._budget_now:
            return
        self._budget_now = budget_s
        c = self._cfg
        solver = dataclasses.replace(c.mpc.solver, time_budget_s=budget_s)
        self._planner.cfg = dataclasses.replace(c, mpc=dataclasses.replace(c.mpc, solver=solver))
        if self._loop_budget is not None:
            self._loop_budget.budget_s = budget_s

    def solve(self, *args, **kwargs) -> QpSolution:
        active = self._faults(self._clock.now())
        kinds = {f.kind for f in active}
        if "planner_fail" in kinds:
            self.failed += 1
            return QpSolution(False, "failed (injected)", None, None, math.inf, 0, 0.0)
        sol = self._mpc.solve(*args, **kwargs)
        late = [f.value for f in active if f.kind == "planner_late"]
        if late:
            self.late += 1
            self._clock.sleep(max(late))
            self._budget(STOCK_TIME_BUDGET_S)
            return dataclasses.replace(sol, solve_time_s=max(late))
        self._budget(self._cfg.mpc.solver.time_budget_s)
        return sol


@dataclass(frozen=True)
class FlightOptions:
    """One faulty lock-step flight."""

    autopilot: str = "px4"
    scenario: str = "circle"
    seed: int = 0
    tick_s: float = 0.005
    audit: AuditLimits = AuditLimits()
    record_truth: bool = False
    lap_car: bool = False  # drive the circle over and over (t mod one lap): flat memory for soaks
    keep_trace: bool = True  # per-cycle trace in memory (cases); off for soaks
    start_airborne: bool = False  # the vehicle already hovers (armed, hold mode): no take-off to fly
    world: str = "stock"  # the simulated world (sitl_mock.worlds: stock | stiff)


@dataclass
class Trace:
    """Per-cycle samples of a flight (simulated time)."""

    t_s: list = field(default_factory=list)
    state: list = field(default_factory=list)
    error_m: list = field(default_factory=list)
    sp_speed_m_s: list = field(default_factory=list)


class FaultFlight:
    """The companion and the mock in lock-step with faults (module docstring).

    Use as a context manager; ``connect``, ``take_off``, ``chase``, ``run_for`` fly it.
    """

    def __init__(self, cfg: ChaseConfig, opts: FlightOptions = FlightOptions(), out_dir: str | Path | None = None):
        self.opts = opts
        scenario = make_scenario(opts.scenario, seed=opts.seed)
        car = scenario.car
        if opts.lap_car:
            if opts.scenario != "circle":
                raise ChaseError("lap_car needs the circle scenario (a closed path)")
            car = LapCar(car, 2.0 * math.pi / 0.5)  # r = 2 m at 1 m/s: one lap in 4*pi s
        self.parked = ParkedCar(car)
        scenario = dataclasses.replace(scenario, car=self.parked)
        self.port = free_udp_port()
        cfg = sim_config(cfg, scenario)
        self.cfg = dataclasses.replace(cfg, link=dataclasses.replace(
            cfg.link, connect=f"udpin:127.0.0.1:{self.port}", target="", autopilot=opts.autopilot))
        self.clock = SimClock(tick_s=opts.tick_s)
        self.world = MockWorld(autopilot=opts.autopilot, scenario=scenario, seed=opts.seed, quad="px4",
                               vehicle_endpoint=f"udpout:127.0.0.1:{self.port}", tick_s=opts.tick_s,
                               audit=opts.audit, record_truth=opts.record_truth,
                               start_airborne=opts.start_airborne, world=opts.world)
        self.out_dir = Path(out_dir) if out_dir is not None else None
        self.runlog = None
        self.app: App | None = None
        self.host_faults: list[Fault] = []
        self.notes: dict = {}
        self.trace = Trace()
        self.transitions: list[tuple[float, str]] = []
        # First entry into each state: (setpoints the loop had sent, setpoints the mock had received).
        self.sent_at_entry: dict[str, tuple[int, int]] = {}
        self.stream_changes: list[tuple[float, bool]] = [(0.0, False)]
        self.chase_started_s = math.nan
        self._second = []
        self._disk_filled: list[Fault] = []
        try:
            if self.out_dir is not None:
                self.runlog = RunLog(self.out_dir, CYCLE_COLUMNS, now_s=self.clock.now,
                                     flush_interval_s=self.cfg.log.flush_interval_s)
                self.runlog.write_config(self.cfg)
            self.clock.add_ticker(self.world.step_to)
            self.clock.add_ticker(self._host_tick)
            self.app = App.open(self.cfg, self.clock, runlog=self.runlog, notifier=Notifier(environ={}),
                                unix_time_s=1.7e9)
        except BaseException:
            self.close()
            raise
        planner = self.app.loop.planner
        self.mpc = FaultyMpc(planner, self.clock, self.active_host, budget=self.app.loop.budget)
        planner.mpc = self.mpc
        self.app.loop.on_cycle.append(self._on_cycle)

    def _wrap_planner(self) -> None:
        """The host's planner faults on the loop's planner again when the App rebuilt it at connect
        (the autopilot's limits, planner.model_preset): the first wrapper went with the old one."""
        planner = self.app.loop.planner
        if getattr(planner, "mpc", None) is not None and planner.mpc is not self.mpc:
            self.mpc = FaultyMpc(planner, self.clock, self.active_host, budget=self.app.loop.budget)
            planner.mpc = self.mpc

    # ------------------------------------------------------------------ context
    def __enter__(self) -> "FaultFlight":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def close(self) -> None:
        for other in self._second:
            _close_quietly(other)
        self._second = []
        try:
            if self.app is not None:
                self.app.close()
            elif self.runlog is not None:
                self.runlog.close()
        except OSError as exc:  # a full disk: the close's flush fails (what issue 8 says must not crash)
            self.notes.setdefault("close_error", f"{type(exc).__name__}: {exc}")
            raise
        finally:
            self.app = None
            self.world.close()

    # ------------------------------------------------------------------ faults
    def schedule(self, fault: Fault) -> None:
        """A world fault to the world, a host fault to the companion's side (times absolute)."""
        if fault.kind in HOST_KINDS:
            self.host_faults.append(fault)
        else:
            self.world.schedule(fault)

    def active_host(self, t_s: float) -> list[Fault]:
        return [f for f in self.host_faults if f.active(t_s)]

    def _host_tick(self, t_s: float) -> None:
        # planner_* act inside FaultyMpc; second_instance is opened by the flight's driver (fly_case).
        for f in self.host_faults:
            if f.kind == "disk_full" and t_s + 1e-9 >= f.start_s and f not in self._disk_filled:
                self._disk_filled.append(f)
                self.notes["disk_full_files"] = fill_disk(self.out_dir)
        if self.host_faults and self.host_faults[0].end_s + 1.0 < t_s:  # pruned: a soak's list stays short
            self.host_faults = [f for f in self.host_faults if f.end_s + 1.0 >= t_s]

    def open_second_instance(self) -> str:
        """A second companion on the same link and log folder: what happened ("opened" or the error)."""
        try:
            other = App.open(self.cfg, self.clock, notifier=Notifier(environ={}), unix_time_s=1.7e9)
        except (ChaseError, LinkError, OSError) as exc:
            return f"refused: {type(exc).__name__}: {exc}"
        self._second.append(other)
        return "opened"

    # ------------------------------------------------------------------ flying
    def _on_cycle(self) -> None:
        self._wrap_planner()
        app = self.app
        now = self.clock.now()
        st = app.mission.state
        if not self.transitions or self.transitions[-1][1] != st.value:
            self.transitions.append((now, st.value))
            if st.value not in self.sent_at_entry:
                self.sent_at_entry[st.value] = (app.loop.stats.setpoints_sent, self.world.audit.count)
            if len(self.transitions) > 10_000:
                del self.transitions[:5_000]
        streaming = streams_setpoints(st)
        if self.stream_changes[-1][1] != streaming:
            self.stream_changes.append((now, streaming))
            if len(self.stream_changes) > 10_000:
                del self.stream_changes[1:5_000]
        if self.opts.keep_trace:
            q = ned_to_enu(self.world.vehicle.truth().p_ned_m)
            c = self.world.scenario.car.state(now).p_enu_m
            s = app.loop.last_sample
            self.trace.t_s.append(now)
            self.trace.state.append(st.value)
            self.trace.error_m.append(math.hypot(q[0] - c[0], q[1] - c[1]))
            self.trace.sp_speed_m_s.append(math.hypot(*s.v_m_s[:2]) if s is not None and streaming else 0.0)

    def connect(self) -> None:
        self.app.connect(CONNECT_TIMEOUT_S)

    def take_off(self) -> None:
        alt = self.cfg.planner.follow_height_m
        self.app.arm()
        self.app.takeoff(alt)
        self.app.wait_airborne(alt, TAKEOFF_TIMEOUT_S)

    def chase(self) -> None:
        self.app.start_chase()
        if math.isnan(self.chase_started_s):
            self.chase_started_s = self.app.chase_started_s
        self.parked.release(self.clock.now())

    def run_for(self, duration_s: float, until: Callable[[], bool] | None = None) -> None:
        self.app.run(until=until, duration_s=duration_s)

    # ------------------------------------------------------------------ figures
    def streaming_throughout(self, start_s: float, end_s: float) -> bool:
        """The companion meant to stream over the whole of [start, end]."""
        state = False
        for t, s in self.stream_changes:
            if t > end_s:
                break
            if t <= start_s:
                state = s
            elif not s:
                return False
        return state

    def audit(self) -> AuditReport:
        """The mock's audit, gaps the companion meant (it stopped streaming) left out."""
        return self.world.audit.report(excused=lambda a, b: not self.streaming_throughout(a + 1e-6, b - 1e-6))

    def recovery_s(self, after_s: float, error_m: float = RECOVERED_ERROR_M, hold_s: float = RECOVERED_HOLD_S) -> float:
        """Simulated seconds from ``after_s`` until the chase is back: chasing with the true error
        under ``error_m`` for ``hold_s`` (inf if never)."""
        t = np.asarray(self.trace.t_s)
        ok = (np.asarray(self.trace.error_m) < error_m) & (np.asarray(self.trace.state) == S.CHASING.value)
        start = None
        for ti, good in zip(t, ok):
            if ti < after_s:
                continue
            if good:
                start = ti if start is None else start
                if ti - start >= hold_s:
                    return float(start - after_s)
            else:
                start = None
        return math.inf

    def first_time(self, state: MissionState, after_s: float = 0.0) -> float:
        """When the mission first entered ``state`` at or after ``after_s`` (inf if never)."""
        return next((t for t, s in self.transitions if s == state.value and t >= after_s), math.inf)

    def states_after(self, after_s: float) -> list[str]:
        """The states entered from ``after_s`` on, in order (consecutive repeats merged)."""
        before = [s for t, s in self.transitions if t < after_s]
        out = before[-1:] + [s for t, s in self.transitions if t >= after_s]
        return [s for i, s in enumerate(out) if i == 0 or out[i - 1] != s]


def fill_disk(folder: Path | None) -> list[str]:
    """Point every open file of this process under ``folder`` at /dev/full (writes: ENOSPC).

    The files stay open with the same descriptors, so the logging code meets the kernel's own
    "No space left on device" on its next write or flush, as on a full card.
    """
    if folder is None:
        return []
    root = os.path.realpath(folder)
    done = []
    full = os.open("/dev/full", os.O_WRONLY)
    try:
        for name in os.listdir("/proc/self/fd"):
            try:
                target = os.readlink(f"/proc/self/fd/{name}")
            except OSError:
                continue
            if target.startswith(root + os.sep):
                os.dup2(full, int(name))
                done.append(os.path.basename(target))
    finally:
        os.close(full)
    return sorted(done)


def _close_quietly(app: App) -> None:
    try:
        app.close()
    except (LinkError, OSError) as exc:
        _log.debug("second instance close: %s", exc)


# ---------------------------------------------------------------------- the matrix
@dataclass(frozen=True)
class Case:
    """One row of the fault matrix: faults (times relative to the chase start, or to the
    connection when ``on_ground``), what the companion should do, how long to chase."""

    name: str
    faults: tuple
    expected: str
    autopilot: str = "px4"
    chase_s: float = 0.0  # 0: until 3 s after the last fault ends
    on_ground: bool = False

    @property
    def fault_end_s(self) -> float:
        return max(f.end_s for f in self.faults)

    @property
    def chase_duration_s(self) -> float:
        return self.chase_s if self.chase_s > 0.0 else (0.0 if self.on_ground else self.fault_end_s) + 3.0


def _F(kind, start_s=1.0, duration_s=0.0, **kw) -> Fault:
    return Fault(kind, start_s, duration_s, **kw)


MATRIX: tuple[Case, ...] = (
    Case("link_loss_up_1s", (_F("link_loss", duration_s=1.0, direction="up"),),
         "ArduPilot GUIDED rides it out (GUID_TIMEOUT 3 s): chasing throughout, error back within 2 s",
         autopilot="ardupilot"),
    Case("link_loss_up_1s_px4", (_F("link_loss", duration_s=1.0, direction="up"),),
         "PX4's offboard loss (COM_OF_LOSS_T 1 s) holds; the companion sees the mode change with the next "
         "1 Hz heartbeat and stops commanding (failsafe) within 2.5 s; the vehicle holds"),
    Case("link_loss_down_1s", (_F("link_loss", duration_s=1.0, direction="down"),),
         "no telemetry for 1 s (< the 3 s link timeout): keeps chasing on its estimate, error back within 2 s"),
    Case("link_loss_up_5s", (_F("link_loss", duration_s=5.0, direction="up"),),
         "PX4 holds after 1 s; the companion goes to failsafe within 2.5 s and commands nothing after, also "
         "once the link is back; the vehicle holds",
         chase_s=7.0),
    Case("link_loss_down_5s", (_F("link_loss", duration_s=5.0, direction="down"),),
         "link lost after 3 s: failsafe, the stream stops; PX4's offboard loss then holds", chase_s=7.0),
    Case("loss_20pct", (_F("loss", duration_s=2.0, value=0.2),),
         "20 % loss both ways for 2 s: keeps chasing, error stays under 0.3 m"),
    Case("latency_spike_300ms", (_F("latency", duration_s=2.0, value=0.3),),
         "300 ms one-way latency both ways for 2 s: keeps chasing, error under 0.4 m"),
    Case("reorder", (_F("reorder", duration_s=2.0, value=0.3),),
         "30 % of datagrams 50 ms late (reordered) for 2 s: keeps chasing, error under 0.3 m"),
    Case("duplicate", (_F("duplicate", duration_s=2.0, value=0.3),),
         "30 % duplicated for 2 s: keeps chasing, error under 0.3 m"),
    Case("corrupt", (_F("corrupt", duration_s=2.0, value=0.2),),
         "20 % of datagrams with a flipped byte for 2 s (CRC fails): keeps chasing, error under 0.3 m"),
    Case("garbage_datagrams", (_F("garbage", duration_s=4.0, value=200.0),),
         "200 Hz of lone 0xFD / truncated frames from the autopilot's address for 4 s (> the 3 s link timeout): no frame lost to "
         "them (per-datagram parsing), keeps chasing"),
    Case("target_silent_10s", (_F("target_silent", duration_s=10.0),),
         "coast, then hold on the ladder; back to chasing within 3 s of the car's return"),
    Case("target_silent_12s", (_F("target_silent", duration_s=12.0),),
         "coast, hold, then climb toward the safe altitude at a bounded rate (no position step over the "
         "gate's max step), and back down to the chase without one when the car is back"),
    Case("target_jump_20m", (_F("target_jump", value=20.0),),
         "re-acquire through hold and a bounded approach (setpoint speed <= 5 m/s, no sprint), chasing again",
         chase_s=7.0),
    Case("target_jump_50m", (_F("target_jump", value=50.0),),
         "as for 20 m: hold, bounded approach, no setpoint step or sprint", chase_s=7.0),
    Case("planner_fail", (_F("planner_fail", duration_s=2.0),),
         "2 s of failed QPs: fallbacks (shifted plan, terminal controller) keep the stream, chasing, error "
         "back within 2 s"),
    Case("planner_late", (_F("planner_late", duration_s=2.0, value=0.08),),
         "2 s of 80 ms solves (budget 50 ms): late fallback, the stream goes on with gaps <= 0.1 s"),
    Case("telemetry_nan", (_F("telemetry_nan", duration_s=1.0),),
         "1 s of NaN/inf position and attitude: rejected, chasing on the estimate, audit clean"),
    Case("telemetry_time_jump", (_F("telemetry_time_jump", duration_s=1.0, value=1000.0),),
         "1 s of position frames 1000 s ahead: the vehicle filter rejects them, chasing, audit clean"),
    Case("autopilot_reboot", (_F("reboot", start_s=0.5, duration_s=5.0),),
         "reboot on the ground after connecting (5 s silent, then boot time from zero, default streams): "
         "link lost, then connected again; the flight then goes as usual (arm, take off, chase)", on_ground=True),
    Case("operator_mode_switch", (_F("mode_switch", mode="POSCTL"),),
         "RC switch to POSCTL: failsafe within 1.5 s, not one setpoint after, the operator's mode stands"),
    Case("battery_low", (_F("battery", value=0.10),),
         "battery at 10 %: failsafe (stop commanding, the autopilot's own failsafe acts) within 1.5 s"),
    Case("disk_full", (_F("disk_full", duration_s=0.0),),
         "the log folder's disk full: logging stops (once, said in status), the chase goes on, stop lands"),
    Case("second_instance", (_F("second_instance"),),
         "a second companion on the same port exits before touching the vehicle; the first keeps chasing"),
)
CASES = {c.name: c for c in MATRIX}


@dataclass
class CaseResult:
    case: Case
    flight: FaultFlight
    fault_start_s: float
    fault_end_s: float
    audit: AuditReport
    crashed: str | None
    log_rows: int
    log_complete: bool


def fly_case(case: Case, cfg: ChaseConfig | None = None, out_dir: str | Path | None = None, seed: int = 0,
             tick_s: float = 0.005, world: str = "stock") -> CaseResult:
    """Fly one matrix case; exceptions out of the companion are caught and reported as a crash.

    A case in the air starts with the vehicle hovering (armed, hold mode) and the chase
    requested at once; a case ``on_ground`` connects, suffers its faults, then arms and takes off.
    """
    cfg = cfg or ChaseConfig()
    opts = FlightOptions(autopilot=case.autopilot, seed=seed, tick_s=tick_s, start_airborne=not case.on_ground,
                         world=world)
    flight = FaultFlight(cfg, opts, out_dir)
    crashed = None
    t0 = math.nan
    try:
        flight.connect()
        if case.on_ground:
            t0 = flight.clock.now()
            for f in case.faults:
                flight.schedule(f.shifted(t0))
            back = t0 + case.fault_end_s + 1.5  # rebooted, and its estimator ready again
            flight.run_for(case.fault_end_s + 10.0,
                           until=lambda: flight.clock.now() >= back and flight.app.mission.state is S.CONNECTED)
            flight.take_off()
        else:
            # Airborne at once; ArduPilot's mock refuses GUIDED until its estimator is ready (1 s).
            flight.run_for(5.0, until=lambda: flight.app.mission.state is S.AIRBORNE and flight.clock.now() >= 1.5)
        flight.chase()
        t_chase = flight.clock.now()
        if not case.on_ground:
            t0 = t_chase
            for f in sorted(case.faults, key=lambda f: f.start_s):
                flight.schedule(f.shifted(t0))
                if f.kind == "second_instance":
                    flight.run_for(f.start_s)
                    flight.notes["second_instance"] = flight.open_second_instance()
        flight.run_for(max(0.0, case.chase_duration_s - (flight.clock.now() - t_chase)))
        flight.app.stop("hold")
    except Exception as exc:  # noqa: BLE001 - the matrix reports any escape as a crash
        crashed = f"{type(exc).__name__}: {exc}"
        _log.exception("case %s crashed", case.name)
    finally:
        try:
            flight.close()
        except OSError as exc:
            crashed = crashed or f"close: {type(exc).__name__}: {exc}"
    rows, complete = _log_rows(flight.out_dir)
    start = t0 + min(f.start_s for f in case.faults) if math.isfinite(t0) else math.nan
    return CaseResult(case, flight, start, t0 + case.fault_end_s, flight.audit(), crashed, rows, complete)


def _log_rows(folder: Path | None) -> tuple[int, bool]:
    """cycles.csv's data rows and whether it ends with a whole row (or is cleanly cut at one)."""
    if folder is None or not (folder / "cycles.csv").exists():
        return 0, False
    lines = (folder / "cycles.csv").read_text(encoding="utf-8").splitlines()
    if not lines:
        return 0, False
    width = lines[0].count(",")
    return len(lines) - 1, lines[-1].count(",") == width


# ---------------------------------------------------------------------- the soak
# Matrix cases the soak draws from. Left out: a reboot in the air (the vehicle falls: not a
# fault to survive), a second instance and a full disk (one-shot, tested in the matrix).
SOAK_CASES = tuple(c.name for c in MATRIX if c.name not in ("autopilot_reboot", "second_instance", "disk_full"))
# Cases today's code fails (strict xfails in tests/integration/test_fault_matrix.py), and the
# branch that fixes each: left out of the soak unless asked for (``chase soak --all-faults``);
# the lead empties this when merging those branches.
KNOWN_BROKEN: dict[str, str] = {}  # case -> what fails it; empty since the reliability branches merged (issue 8)


def soak_cases(all_faults: bool = False) -> tuple[str, ...]:
    return SOAK_CASES if all_faults else tuple(c for c in SOAK_CASES if c not in KNOWN_BROKEN)


@dataclass
class SoakReport:
    minutes: float
    seed: int
    wall_s: float
    faults: dict
    sorties: int
    audit: AuditReport
    rss_start_b: int
    rss_end_b: int
    crashes: list
    operator_retries: int
    chase_s: float

    @property
    def rss_growth_b(self) -> int:
        return self.rss_end_b - self.rss_start_b

    def violations(self, gap_bound_s: float = GAP_BOUND_S) -> list[str]:
        out = [f"crash: {c}" for c in self.crashes]
        out += [f"audit {k}: {n}" for k, n in sorted(self.audit.violations.items())]
        if self.audit.gap_max_s > gap_bound_s:
            out.append(f"setpoint gap {self.audit.gap_max_s:.3f} s > {gap_bound_s:g} s")
        return out


def _soak_fault(rng: np.random.Generator, t_s: float, cases: tuple[str, ...]) -> tuple[str, Fault]:
    case = CASES[cases[int(rng.integers(len(cases)))]]
    f = case.faults[0]
    if f.kind == "target_jump":  # there and back: the lap car stays on its circle
        return case.name, dataclasses.replace(f, start_s=t_s, duration_s=8.0)
    return case.name, dataclasses.replace(f, start_s=t_s)


def soak(minutes: float, seed: int = 0, cfg: ChaseConfig | None = None, autopilot: str = "px4",
         mean_interval_s: float = 20.0, out_dir: str | Path | None = None, all_faults: bool = False,
         progress: Callable[[float, dict], None] | None = None) -> SoakReport:
    """Fly ``minutes`` of simulated time with a random fault every ``mean_interval_s`` (exponential).

    The operator flies as a pilot would: take off and chase when on the ground (a fresh battery
    after a low one), chase again when the companion is airborne but idle, land the vehicle on
    the autopilot (RC switch) after a companion failsafe. Commands refused because of a fault
    are retried a second later (counted). Anything else escaping the companion is a crash.
    """
    cfg = cfg or ChaseConfig()
    cases = soak_cases(all_faults)
    wall0 = wall_timer_s()
    rng = np.random.default_rng(seed)
    opts = FlightOptions(autopilot=autopilot, seed=seed, record_truth=False, lap_car=True, keep_trace=False)
    end_s = 60.0 * minutes
    crashes: list[str] = []
    injected: Counter = Counter()
    retries = 0
    sorties = 0
    chase_s = 0.0
    rss0 = 0
    with FaultFlight(cfg, opts, out_dir) as flight:
        world, app = flight.world, flight.app
        land_mode = world.autopilot.flavour.land_mode
        next_fault = float(rng.exponential(mean_interval_s)) + 10.0
        land_again_s = 0.0
        last_progress = -math.inf
        try:
            flight.connect()
            rss0 = rss_bytes()
            while flight.clock.now() < end_s:
                now = flight.clock.now()
                if now >= next_fault:
                    name, f = _soak_fault(rng, now, cases)
                    flight.schedule(f)
                    injected[name] += 1
                    next_fault = max(now, f.end_s) + float(rng.exponential(mean_interval_s))
                st = app.mission.state
                try:
                    if st is S.CONNECTED:
                        if world.autopilot.battery_remaining < 0.3:
                            world.autopilot.set_battery(1.0)  # the pilot swaps the battery
                        sorties += 1
                        flight.take_off()
                        flight.chase()
                    elif st is S.AIRBORNE:
                        flight.chase()
                    elif (st is S.FAILSAFE and world.autopilot.armed and world.autopilot.mode.name != land_mode
                          and now >= land_again_s):
                        # Land it (again if a later fault, e.g. an RC switch, took it out of LAND).
                        world.autopilot.operator_mode(land_mode)
                        land_again_s = now + 5.0
                except (AppError, LinkError) as exc:
                    retries += 1
                    _log.info("operator: %s (retry in 1 s)", exc)
                t_before = flight.clock.now()
                flight.run_for(1.0)
                if app.mission.state is S.CHASING:
                    chase_s += flight.clock.now() - t_before
                if progress is not None and flight.clock.now() - last_progress >= 60.0:
                    last_progress = flight.clock.now()
                    a = flight.audit()
                    progress(last_progress, {"faults": dict(injected), "rss_b": rss_bytes(),
                                             "state": app.mission.state.value, "setpoints": a.setpoints,
                                             "violations": sum(a.violations.values()), "gap_max_s": a.gap_max_s,
                                             "sorties": sorties, "crashes": len(crashes)})
        except Exception as exc:  # noqa: BLE001 - the soak reports any escape as a crash
            crashes.append(f"{type(exc).__name__}: {exc} at t = {flight.clock.now():.2f} s")
            _log.exception("soak crashed")
        rss1 = rss_bytes()
        report = SoakReport(minutes, seed, 0.0, dict(injected), sorties, flight.audit(),
                            rss0, rss1, crashes, retries, chase_s)
    report.wall_s = wall_timer_s() - wall0
    return report


def case_figures(r: CaseResult) -> dict:
    """The measured outcome of a flown case (what docs/RELIABILITY.md's matrix table shows)."""
    f = r.flight
    tr = f.trace
    after = [(t, e, v) for t, e, v in zip(tr.t_s, tr.error_m, tr.sp_speed_m_s) if t >= r.fault_start_s]
    t_fs = f.first_time(S.FAILSAFE, r.fault_start_s)
    ref = f.chase_started_s if r.case.on_ground else r.fault_end_s
    return {
        "case": r.case.name,
        "crashed": r.crashed,
        "audit": "clean" if r.audit.clean else ", ".join(f"{k} {n}" for k, n in sorted(r.audit.violations.items())),
        "gap_max_ms": 1e3 * r.audit.gap_max_s,
        "states": " > ".join(f.states_after(r.fault_start_s)),
        "failsafe_after_s": t_fs - r.fault_start_s if math.isfinite(t_fs) else None,
        "recovery_s": f.recovery_s(ref),
        "max_error_m": max((e for _, e, _ in after), default=math.nan),
        "max_sp_speed_m_s": max((v for _, _, v in after), default=math.nan),
        "max_sp_speed_audit_m_s": r.audit.max_speed_xy_m_s,
        "log": f"{r.log_rows} rows, {'whole' if r.log_complete else 'cut'}",
        "notes": {k: v for k, v in f.notes.items() if isinstance(k, str)},
    }


def format_case_row(fig: dict) -> str:
    """One markdown row: case, outcome (crash / audit / gap), states, failsafe, recovery, error, speed, log."""
    rec = fig["recovery_s"]
    fs = fig["failsafe_after_s"]
    outcome = ("CRASH " + fig["crashed"]) if fig["crashed"] else f"no crash, audit {fig['audit']}"
    return (f"| `{fig['case']}` | {outcome}; gap max {fig['gap_max_ms']:.0f} ms | {fig['states']} | "
            f"{'-' if fs is None else f'{fs:.2f} s'} | {'never' if not math.isfinite(rec) else f'{rec:.2f} s'} | "
            f"{fig['max_error_m']:.2f} m | {fig['max_sp_speed_audit_m_s']:.1f} m/s | {fig['log']} |")
