"""`chase replay RUN`: a recorded flight flown again through the companion's one loop (DESIGN.md §5 "CLI").

A `chase run` folder holds the raw MAVLink traffic (``flight.tlog``), the loop's log
(``cycles.csv``) and the config it ran with (``config.yaml``). Replaying runs `ChaseLoop` (fresh
filters, planner, mission and setpoint gate, the same `ChaseConfig`) on tlog-backed ports: the
vehicle is `link.tlog.TlogAutopilot` (the recorded positions, attitudes and TIMESYNC, as the
live adapter reported them), the car `link.target_sources.TlogTargetSource`; the clock is set to
every loop cycle between the recorded planning steps (rows with a ``status``), which plan
exactly there (`companion.schedule.RecordedSchedule`), and the chase is requested where the
recorded mission first chased. Each replayed planning row is compared with the recorded one:
plan status mismatches, the prediction's end point, the setpoint and the vehicle estimate (X0).
On the same code and config the differences are the tlog's timing (arrival stamps to the
microsecond), so a large one points to a change in the code or to a problem in the run.

Time: the tlog stamps are ``unix_time_s + clock.now()`` of the run (`link.tlog.TlogWriter`).
The offset ``unix_time_s`` comes from ``--tlog-offset``, from ``summary.json`` (``tlog_epoch_s``),
from our own TIMESYNC requests in the tlog (each carries the run-clock time it was sent at), or,
failing all, is estimated: the one that best lines up the tlog's vehicle positions with the
recorded ``quad_x/y/z`` (the residual is reported). Every MAVLink detail (message types,
source ids, TIMESYNC) is read in `link.tlog`.
"""

from __future__ import annotations

import csv
import dataclasses
import json
import logging
import math
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Callable

import numpy as np

from companion import mission as ms
from companion.autopilot_limits import read_autopilot_limits
from companion.setpoint_gate import GateLimits
from companion.config import ChaseConfig, load_config
from companion.errors import ChaseError, UsageError
from companion.loop import ChaseLoop, setpoint_periods
from companion.mission import Mission
from companion.runlog import CONFIG_YAML, CYCLES_CSV, FLIGHT_TLOG, SUMMARY_JSON
from companion.schedule import RecordedSchedule
from link.ports import LinkError
from link.target_sources import TlogTargetSource
from link.tlog import EPS_S, TlogAutopilot, TlogReadError, VehicleTrack, clock_times, first_car_stamp_s, read_vehicle_track
from planner.controllers import make_controller
from planner.types import PlanStatus

_log = logging.getLogger("companion")

MAX_LISTED = 10  # status mismatches listed by time in the report
_PLAN_STATUSES = frozenset(s.value for s in PlanStatus)
_OFFSET_ROWS = 400  # rows used to line up the tlog with cycles.csv
_OFFSET_MARGIN_S = 0.5


class ReplayError(ChaseError):
    """The run folder cannot be replayed (missing data, nothing in common) (exit code 1)."""


@dataclass(frozen=True)
class StatusMismatch:
    t_s: float
    recorded: str
    replayed: str


@dataclass(frozen=True)
class ReplayReport:
    """Differences between a replay and the recorded run (m; NaN when nothing was compared)."""

    run_dir: str
    planning_cycles: int  # rows of cycles.csv with a plan status
    replayed: int  # of those, planned again (the rest had no estimate yet in the replay)
    status_mismatches: int
    mismatches: tuple[StatusMismatch, ...]  # the first MAX_LISTED
    pred_delta_rms_m: float
    pred_delta_p95_m: float
    pred_delta_max_m: float
    setpoint_delta_rms_m: float
    setpoint_delta_max_m: float
    x0_delta_rms_m: float
    x0_delta_max_m: float
    tlog_offset_s: float
    offset_source: str  # "given" | "summary" | "timesync" | "estimated"
    offset_residual_m: float
    vehicle_messages: int
    car_messages: int

    def as_dict(self) -> dict:
        d = asdict(self)
        d["mismatches"] = [asdict(m) for m in self.mismatches]
        return d


# ------------------------------------------------------------------------------------ inputs
def _require(folder: Path) -> None:
    if not folder.is_dir():
        raise UsageError(f"{folder}: not a run folder")
    missing = [n for n in (FLIGHT_TLOG, CYCLES_CSV, CONFIG_YAML) if not (folder / n).is_file()]
    if missing:
        hint = " (a `chase sim` folder has no tlog: replay needs a `chase run` folder)" if FLIGHT_TLOG in missing else ""
        raise UsageError(f"{folder}: missing {', '.join(missing)}{hint}")


def read_cycles(path: Path) -> list[dict]:
    """cycles.csv as dicts of strings (empty cells kept empty)."""
    try:
        with open(path, newline="", encoding="utf-8") as fh:
            reader = csv.DictReader(fh)
            if reader.fieldnames is None or "t" not in reader.fieldnames:
                raise UsageError(f"{path}: not a cycles.csv (no 't' column)")
            return list(reader)
    except (OSError, UnicodeDecodeError) as exc:
        raise UsageError(f"{path}: cannot read: {exc}") from exc


def _num(row: dict, key: str) -> float:
    try:
        return float(row.get(key) or "nan")
    except ValueError:
        return math.nan


def estimate_tlog_offset(stamp_s: np.ndarray, p_m: np.ndarray, t_s: np.ndarray, q_m: np.ndarray,
                         lo_s: float, hi_s: float) -> tuple[float, float]:
    """The offset ``c`` (s) with ``clock = stamp - c`` that best lines up two position tracks.

    For each recorded time ``t`` the track ``(stamp_s, p_m)`` is read at its latest sample with
    ``stamp <= t + c`` and compared with ``q_m``; ``c`` is searched over ``[lo_s, hi_s]`` on a
    10 ms grid, then to 1 ms. Returns ``(c, RMS position residual in m)``.
    """
    if len(stamp_s) == 0 or len(t_s) == 0:
        raise ReplayError("no vehicle positions to line up the tlog with cycles.csv")

    def cost(c: float) -> float:
        i = np.searchsorted(stamp_s, t_s + c, side="right") - 1
        ok = i >= 0
        if not np.any(ok):
            return math.inf
        err = p_m[i[ok]] - q_m[ok]
        # Rows before the first record cannot be compared: they count as far off, so an offset
        # that hides most rows before the tlog starts never wins.
        return float((np.sum(err * err) + (len(ok) - np.count_nonzero(ok)) * 1e4) / len(ok))

    grid = np.arange(lo_s, hi_s + 0.01, 0.01)
    costs = np.array([cost(c) for c in grid])
    best = float(grid[int(np.argmin(costs))])
    fine = np.arange(best - 0.01, best + 0.0105, 0.001)
    fine_costs = np.array([cost(c) for c in fine])
    best = float(fine[int(np.argmin(fine_costs))])
    return best, math.sqrt(max(0.0, float(np.min(fine_costs))))


def _offset(folder: Path, given: float | None, vehicle: VehicleTrack, rows: list[dict]) -> tuple[float, str, float]:
    stamps, pos = vehicle.pos_stamp_s, vehicle.p_m
    t = np.array([_num(r, "t") for r in rows])
    q = np.array([[_num(r, "quad_x"), _num(r, "quad_y"), _num(r, "quad_z")] for r in rows]).reshape(-1, 3)
    ok = np.isfinite(t) & np.all(np.isfinite(q), axis=1)
    t, q = t[ok], q[ok]
    step = max(1, len(t) // _OFFSET_ROWS)
    t, q = t[::step], q[::step]

    def residual(c: float) -> float:
        if len(t) == 0 or len(stamps) == 0:
            return math.nan
        i = np.searchsorted(stamps, t + c, side="right") - 1
        keep = i >= 0
        return float(np.sqrt(np.mean(np.sum((pos[i[keep]] - q[keep]) ** 2, axis=1)))) if np.any(keep) else math.nan

    if given is not None:
        return float(given), "given", residual(float(given))
    summary = folder / SUMMARY_JSON
    if summary.is_file():
        try:
            epoch = json.loads(summary.read_text(encoding="utf-8")).get("tlog_epoch_s")
        except (OSError, ValueError, AttributeError):
            epoch = None
        if isinstance(epoch, (int, float)) and not isinstance(epoch, bool) and math.isfinite(epoch):
            return float(epoch), "summary", residual(float(epoch))
    if len(vehicle.request_offsets_s):
        # Each of our TIMESYNC requests is recorded as sent, stamped unix + clock, and carries the
        # clock time it was made at: the difference is the offset to the tlog's microsecond.
        c = round(float(np.median(vehicle.request_offsets_s)) * 1e6) / 1e6
        return c, "timesync", residual(c)
    if len(t) == 0:
        raise ReplayError(f"{folder}: cycles.csv has no vehicle positions to line the tlog up with (pass --tlog-offset)")
    # The link opened before the first cycle and after the clock started (clock time >= 0).
    first = float(stamps[0]) if len(stamps) else math.nan
    c, res = estimate_tlog_offset(stamps, pos, t, q, first - float(t[0]) - _OFFSET_MARGIN_S, first + _OFFSET_MARGIN_S)
    return c, "estimated", res


class _SetClock:
    """The replay's clock: set, never slept on (`TlogTargetSource` reads it)."""

    def __init__(self, t_s: float) -> None:
        self.t = t_s

    def now(self) -> float:
        return self.t

    def sleep(self, duration_s: float) -> None:
        self.t += max(0.0, duration_s)


# ------------------------------------------------------------------------------------ the replay
def _stats(d: list[float]) -> tuple[float, float, float]:
    a = np.asarray([x for x in d if math.isfinite(x)])
    if a.size == 0:
        return math.nan, math.nan, math.nan
    return float(np.sqrt(np.mean(a * a))), float(np.percentile(a, 95)), float(np.max(a))


def replay_run(run_dir: str | Path, tlog_offset_s: float | None = None,
               progress: Callable[[int, int], None] | None = None) -> ReplayReport:
    """Replay one `chase run` folder (module docstring) and compare with its cycles.csv.

    ``progress(done, total)``, when given, is called once per planning row of cycles.csv
    (``done`` of ``total``), so a caller can show how far the replay got.

    Raises
    ------
    UsageError
        Not a run folder, a file missing or unreadable.
    ConfigError
        Its config.yaml does not load.
    ReplayError
        Nothing to compare (no planning rows, no car or vehicle data in the tlog).
    """
    folder = Path(run_dir)
    _require(folder)
    cfg: ChaseConfig = load_config(str(folder / CONFIG_YAML))
    rows = read_cycles(folder / CYCLES_CSV)
    planned = [r for r in rows if r.get("status") in _PLAN_STATUSES]
    if not planned:
        raise ReplayError(f"{folder}: cycles.csv has no planning cycles (the run never chased)")
    car_id = (cfg.link.target_sysid, cfg.link.target_compid)
    tlog = folder / FLIGHT_TLOG
    try:
        vehicle = read_vehicle_track(tlog, car_id)
    except TlogReadError as exc:
        raise UsageError(str(exc)) from exc
    if len(vehicle.pos_stamp_s) == 0:
        raise ReplayError(f"{tlog}: no vehicle LOCAL_POSITION_NED in the tlog")
    offset, source, residual = _offset(folder, tlog_offset_s, vehicle, rows)
    _log.info("tlog offset %.6f s (%s, residual %.3f m)", offset, source, residual)

    times = [t for t in (_num(r, "t") for r in planned) if math.isfinite(t)]
    period, per_plan = setpoint_periods(cfg)
    chase_t = next((_num(r, "t") for r in rows if ms.streams_setpoints(_state(r.get("mission", "")))), times[0])
    first_pos = float(clock_times(vehicle.pos_stamp_s[:1], offset)[0])
    cycles = [c for c in live_cycle_times([_num(r, "t") for r in rows], period, per_plan) if c >= first_pos - EPS_S]
    if not cycles:
        cycles = [times[-1]]  # the tlog starts after the last plan: nothing to replay
    t_request = chase_request_time(cycles, chase_t, period, clock_times(vehicle.control_stamp_s, offset))
    clock = _SetClock(cycles[0])
    try:
        cars = _CarReplay(tlog, car_id, offset, clock)
    except (LinkError, TlogReadError) as exc:
        raise ReplayError(str(exc)) from exc
    autopilot = TlogAutopilot(vehicle, clock, offset)
    planner, gate_limits = _planner(cfg, autopilot)
    loop = ChaseLoop(cfg, clock, autopilot, cars, Mission(cfg.mission, clock.now()), planner=planner,
                     schedule=RecordedSchedule(times, period, per_plan))
    loop.stream.gate.use_limits(gate_limits)  # as live (App.connect)
    chase = _ChaseRequest(loop, clock, t_request, chase_t)

    pred_d: list[float] = []
    sp_d: list[float] = []
    x0_d: list[float] = []
    mismatches: list[StatusMismatch] = []
    n_mismatch = 0
    replayed = 0
    last_t = -math.inf
    i_cycle = 0
    for n, row in enumerate(planned):
        t = _num(row, "t")
        if not math.isfinite(t) or t <= last_t:
            if progress is not None:
                progress(n + 1, len(planned))
            continue
        # Every loop cycle of the live run up to this planning row (before the first: from the tlog's start).
        last_t = t
        while i_cycle < len(cycles) and cycles[i_cycle] <= t + 1e-9:
            chase.before_cycle(cycles[i_cycle])
            loop.cycle()
            i_cycle += 1
        if progress is not None:
            progress(n + 1, len(planned))
        got = loop.last_row or {}
        if got.get("status") is None or abs(got["t"] - t) > 1e-9:
            continue  # no estimate yet in the replay
        replayed += 1
        recorded = row.get("status", "")
        if got["status"] != recorded:
            n_mismatch += 1
            if len(mismatches) < MAX_LISTED:
                mismatches.append(StatusMismatch(t, recorded, got["status"]))
        if math.isfinite(got.get("pred_x", math.nan)):
            pred_d.append(math.hypot(got["pred_x"] - _num(row, "pred_x"), got["pred_y"] - _num(row, "pred_y")))
        x0_d.append(math.dist((got["quad_x"], got["quad_y"], got["quad_z"]),
                              (_num(row, "quad_x"), _num(row, "quad_y"), _num(row, "quad_z"))))
        sp = (_num(row, "sp_x"), _num(row, "sp_y"), _num(row, "sp_z"))
        if "sp_x" in got and all(math.isfinite(v) for v in sp):
            sp_d.append(math.dist((got["sp_x"], got["sp_y"], got["sp_z"]), sp))
    pred = _stats(pred_d)
    spd = _stats(sp_d)
    x0s = _stats(x0_d)
    return ReplayReport(
        run_dir=str(folder), planning_cycles=len(planned), replayed=replayed, status_mismatches=n_mismatch,
        mismatches=tuple(mismatches), pred_delta_rms_m=pred[0], pred_delta_p95_m=pred[1], pred_delta_max_m=pred[2],
        setpoint_delta_rms_m=spd[0], setpoint_delta_max_m=spd[2], x0_delta_rms_m=x0s[0], x0_delta_max_m=x0s[2],
        tlog_offset_s=offset, offset_source=source, offset_residual_m=residual,
        vehicle_messages=len(vehicle.pos_stamp_s), car_messages=cars.count,
    )


def _state(value: str) -> ms.MissionState:
    try:
        return ms.MissionState(value)
    except ValueError:
        return ms.MissionState.IDLE


def _planner(cfg: ChaseConfig, autopilot: TlogAutopilot):
    """The planner and the setpoint gate's limits as the live `companion.app.App.connect` made them: the
    config's limits lowered to the autopilot's parameters recorded in the tlog (`companion.autopilot_limits`, issue 9)."""
    resolved = read_autopilot_limits(autopilot, cfg.planner.autopilot, autopilot.track.flavour)
    planner_cfg = dataclasses.replace(cfg.planner, autopilot=resolved.limits)
    # planner.controller's, as live; the gate from the same limits
    return make_controller(planner_cfg), GateLimits.from_planner(cfg.safety, planner_cfg, resolved)


def live_cycle_times(row_times, period_s: float, per_plan: int) -> list[float]:
    """When the live loop cycled (s, run clock): at every recorded row (each one a planning cycle,
    `companion.schedule.CycleSchedule`) and at the ``per_plan - 1`` cycles a period apart after it,
    before the next row. A gap between rows (a blocking command: arming, taking control) has no
    cycles in it, as live: the vehicle filter was not fed there, and replaying cycles in it fed the
    replay's filter positions the live one never saw (3 mm in the stock world's setpoints)."""
    ts = sorted({float(t) for t in row_times if math.isfinite(float(t))})
    out: list[float] = []
    for i, t in enumerate(ts):
        nxt = ts[i + 1] if i + 1 < len(ts) else t + 1e-6  # after the last row: nothing to compare
        out.extend(c for c in (t + j * period_s for j in range(per_plan)) if c < nxt - 1e-9)
    return out


def chase_request_time(cycles: list[float], chase_t: float, period_s: float, control_s) -> float:
    """When the live `companion.app.App.start_chase` read the vehicle for its hold point (s, run clock).

    It runs at the slot after the last cycle before the chase (the loop's schedule), before it sends
    anything to take control (``control_s``: our setpoints and mode commands, `link.tlog`); the
    chase itself starts at ``chase_t`` (the first recorded row in a streaming state), once control
    was taken."""
    before = [c for c in cycles if c < chase_t - 1e-9]
    if not before:
        return chase_t
    slot = before[-1] + period_s
    after = [float(c) for c in np.asarray(control_s, dtype=float) if c > before[-1] + EPS_S]
    return min(slot, after[0], chase_t) if after else min(slot, chase_t)


class _ChaseRequest:
    """What `companion.app.App.start_chase` did, on the replay's clock: at ``t_request`` the loop read
    the vehicle and took the hold point for the take-over (`ChaseLoop.offboard_hold_point`); at
    ``chase_t`` (control taken) the gate was told it (`ChaseLoop.took_control`) and the chase asked for."""

    _FROM = (ms.MissionState.AIRBORNE, ms.MissionState.LANDING, ms.MissionState.RETURNING)

    def __init__(self, loop: ChaseLoop, clock: _SetClock, t_request: float, chase_t: float) -> None:
        self.loop, self.clock = loop, clock
        self.t_request, self.chase_t = t_request, chase_t
        self.hold: np.ndarray | None = None
        self.read = False

    def before_cycle(self, ts: float) -> None:
        """Called with the clock about to be set to cycle ``ts``."""
        loop = self.loop
        if not self.read and self.t_request <= ts + 1e-9:
            self.read = True
            self.clock.t = self.t_request
            loop.sync(self.t_request)
            if loop.mission.state in self._FROM:
                self.hold = loop.offboard_hold_point(self.t_request)
        self.clock.t = ts
        if ts >= self.chase_t - 1e-9 and not ms.streams_setpoints(loop.mission.state):
            if self.hold is None:  # the replay's mission was not airborne at the request: read it now
                loop.sync(ts)
                self.hold = loop.offboard_hold_point(ts) if loop.mission.state in self._FROM else None
            if loop.mission.state in self._FROM:
                loop.took_control(self.hold)
                loop.handle(ms.ChaseRequested(), ts)
            self.hold = None


class _CarReplay:
    """The tlog's car messages on the run's clock: a `TargetSource` via `TlogTargetSource` (same decoding as live)."""

    def __init__(self, tlog: Path, car_id: tuple[int, int], offset_s: float, clock: _SetClock) -> None:
        first = first_car_stamp_s(tlog, car_id)
        if first is None:
            raise ReplayError(f"{tlog}: no car messages from {car_id[0]}/{car_id[1]}")
        # The source plays its first record at the clock time it is created: the record's own time.
        self.clock = clock
        self.car_clock = _SetClock(float(clock_times(np.array([first]), offset_s)[0]))
        self.source = TlogTargetSource(tlog, self.car_clock, car_id[0], car_id[1])
        self.count = 0

    def drain(self) -> list:
        self.car_clock.t = max(self.car_clock.t, self.clock.now() + EPS_S)
        obs = self.source.drain()
        self.count += len(obs)
        return obs

    def latest(self):
        return self.source.latest()

    def close(self) -> None:
        self.source.close()


def format_report(r: ReplayReport) -> str:
    """The report as a few lines for the terminal."""
    def m(x: float) -> str:
        return "n/a" if not math.isfinite(x) else f"{x:.3f} m"

    lines = [
        f"replay of {r.run_dir}: {r.planning_cycles} planning cycles, {r.replayed} replayed "
        f"({r.planning_cycles - r.replayed} before the replay had estimates)",
        f"tlog: {r.vehicle_messages} vehicle positions, {r.car_messages} car messages; offset {r.tlog_offset_s:.3f} s "
        f"({r.offset_source}, position residual {m(r.offset_residual_m)})",
        f"plan status: {r.status_mismatches} mismatch(es)"
        + "".join(f"\n  t={x.t_s:.3f} s: recorded {x.recorded or '-'}, replayed {x.replayed}" for x in r.mismatches)
        + (f"\n  ... and {r.status_mismatches - len(r.mismatches)} more" if r.status_mismatches > len(r.mismatches) else ""),
        f"prediction end point: rms {m(r.pred_delta_rms_m)}, p95 {m(r.pred_delta_p95_m)}, max {m(r.pred_delta_max_m)}",
        f"setpoint position: rms {m(r.setpoint_delta_rms_m)}, max {m(r.setpoint_delta_max_m)}",
        f"initial state X0 position: rms {m(r.x0_delta_rms_m)}, max {m(r.x0_delta_max_m)}",
    ]
    return "\n".join(lines)
