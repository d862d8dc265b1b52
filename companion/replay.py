"""`chase replay RUN`: a recorded flight pushed through estimation + planner again (DESIGN.md §5 "CLI").

A `chase run` folder holds the raw MAVLink traffic (``flight.tlog``), the loop's log
(``cycles.csv``) and the config it ran with (``config.yaml``). Replaying feeds the tlog's
vehicle telemetry (LOCAL_POSITION_NED with the latest ATTITUDE's tilt, as `companion.loop`
does) into a fresh `VehicleFilter` and its car messages (through `link.target_sources.
TlogTargetSource` and the loop's `CarClockMapper`) into a fresh `CarTrack`, and plans at every
recorded planning step (rows with a ``status``) with the same `PlannerConfig`. It reports how
far the replay is from what was recorded: plan status mismatches, the prediction's end point,
the first setpoint, and the initial state X0. On the same code and config the differences are
the tlog's timing (arrival stamps to the microsecond, TIMESYNC-mapped vehicle times replaced
by arrival times), so a large one points to a change in the code or to a problem in the run.

Time: the tlog stamps are ``unix_time_s + clock.now()`` of the run (`link.tlog.TlogWriter`).
The offset ``unix_time_s`` comes from ``--tlog-offset``, from ``summary.json`` (``tlog_epoch_s``),
from our own TIMESYNC requests in the tlog (each carries the run-clock time it was sent at), or,
failing all, is estimated: the one that best lines up the tlog's vehicle positions with the
recorded ``quad_x/y/z`` (the residual is reported).
"""

from __future__ import annotations

import csv
import json
import logging
import math
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Callable

import numpy as np

from companion.car_track import CarTrack
from companion.config import ChaseConfig, load_config
from companion.errors import ChaseError, UsageError
from companion.loop import CarClockMapper, feed_cars, feed_vehicle, plan_step, setpoint_periods
from companion.runlog import CONFIG_YAML, CYCLES_CSV, FLIGHT_TLOG, SUMMARY_JSON
from estimation.vehicle_filter import VehicleFilter
from link import codec as _codec
from link import messages as M
from link.frames import paper_tilt_from_attitude
from link.ports import LinkError
from link.target_sources import CAR_MESSAGE_TYPES, TlogTargetSource
from link.timesync import TimeSync
from planner.controllers import make_controller
from planner.setpoint import sample_plan
from planner.types import PlanStatus

_log = logging.getLogger("companion")

MAX_LISTED = 10  # status mismatches listed by time in the report
_PLAN_STATUSES = frozenset(s.value for s in PlanStatus)
_OFFSET_ROWS = 400  # rows used to line up the tlog with cycles.csv
_OFFSET_MARGIN_S = 0.5
# tlog stamps are whole microseconds; a record stamped within this of a cycle arrived before it.
_EPS_S = 5e-7
_WARMUP_S = 3.0  # vehicle telemetry fed before the first planning row (the filter's memory is shorter)


class ReplayError(ChaseError):
    """The run folder cannot be replayed (missing data, nothing in common) (exit code 1)."""


@dataclass(frozen=True)
class VehicleTrack:
    """The autopilot's telemetry from the tlog: positions (ENU) and attitudes as the paper's tilt.

    ``pos_stamp_s`` / ``att_stamp_s`` are tlog stamps (s, unix + run clock), sorted.
    """

    pos_stamp_s: np.ndarray
    pos_sender_s: np.ndarray  # LOCAL_POSITION_NED.time_boot_ms on the autopilot's clock (s)
    p_m: np.ndarray  # (n, 3)
    v_m_s: np.ndarray  # (n, 3)
    att_stamp_s: np.ndarray
    tilt: np.ndarray  # (m, 4): theta, dtheta, phi, dphi
    sync_stamp_s: np.ndarray  # the autopilot's TIMESYNC answers: tlog stamp (s), tc1 and ts1 (ns)
    sync_tc1_ns: np.ndarray
    sync_ts1_ns: np.ndarray
    request_offsets_s: np.ndarray  # our TIMESYNC requests: tlog stamp minus the send time in ts1 (s)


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


def read_vehicle(tlog: Path, car_id: tuple[int, int]) -> VehicleTrack:
    """The autopilot's LOCAL_POSITION_NED, ATTITUDE and TIMESYNC answers (the first source sending positions)."""
    try:
        data = tlog.read_bytes()
    except OSError as exc:
        raise UsageError(f"{tlog}: cannot read: {exc.strerror or exc}") from exc
    decoder = M.Decoder()
    pos: list[tuple[float, float, np.ndarray, np.ndarray]] = []
    att: list[tuple[float, tuple]] = []
    syncs: list[tuple[float, tuple[int, int], int, int]] = []
    source: tuple[int, int] | None = None
    for t_us, msg in _codec.iter_tlog(data):
        kind = msg.get_type()
        if kind not in ("LOCAL_POSITION_NED", "ATTITUDE", "TIMESYNC"):
            continue
        src = (msg.get_srcSystem(), msg.get_srcComponent())
        if kind == "TIMESYNC":
            d = decoder.decode(msg, t_us * 1e-6)
            if isinstance(d, M.Timesync):
                syncs.append((t_us * 1e-6, src, d.tc1_ns, d.ts1_ns))
            continue
        if src == car_id or (source is not None and src != source):
            continue
        source = src
        d = decoder.decode(msg, t_us * 1e-6)
        if isinstance(d, M.Attitude):
            att.append((t_us * 1e-6, paper_tilt_from_attitude(d.roll_rad, d.pitch_rad, d.yaw_ned_rad, d.rollspeed_rad_s,
                                                              d.pitchspeed_rad_s, d.yawspeed_rad_s)))
        elif isinstance(d, M.LocalPosition):
            pos.append((t_us * 1e-6, d.t_sender_s, d.position_enu_m, d.velocity_enu_m_s))
    # The autopilot's answers to our requests (tc1 != 0 from it), and our own requests (tc1 = 0
    # from neither it nor the car): a request carries its send time on the run's clock.
    requests = [x for x in syncs if x[2] == 0 and x[1] not in (source, car_id)]
    syncs = [x for x in syncs if x[1] == source and x[2] != 0]
    return VehicleTrack(
        pos_stamp_s=np.array([r[0] for r in pos]), pos_sender_s=np.array([r[1] for r in pos]),
        p_m=np.array([r[2] for r in pos]).reshape(-1, 3), v_m_s=np.array([r[3] for r in pos]).reshape(-1, 3),
        att_stamp_s=np.array([r[0] for r in att]), tilt=np.array([r[1] for r in att], dtype=float).reshape(-1, 4),
        sync_stamp_s=np.array([x[0] for x in syncs]), sync_tc1_ns=np.array([x[2] for x in syncs], dtype=np.int64),
        sync_ts1_ns=np.array([x[3] for x in syncs], dtype=np.int64),
        request_offsets_s=np.array([x[0] - (x[3] - 1) / 1e9 for x in requests]),
    )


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


def _clock_times(stamp_s: np.ndarray, offset_s: float) -> np.ndarray:
    """Run-clock times of tlog stamps, rounded back to the tlog's microseconds.

    The stamps are ~1.7e9 s, where a float64 step is 0.24 us: without rounding, records that
    arrived exactly at a cycle (lock-step runs) would land on either side of it.
    """
    return np.round((np.asarray(stamp_s, dtype=float) - offset_s) * 1e6) / 1e6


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
    vehicle = read_vehicle(folder / FLIGHT_TLOG, car_id)
    if len(vehicle.pos_stamp_s) == 0:
        raise ReplayError(f"{folder / FLIGHT_TLOG}: no vehicle LOCAL_POSITION_NED in the tlog")
    offset, source, residual = _offset(folder, tlog_offset_s, vehicle, rows)
    _log.info("tlog offset %.6f s (%s, residual %.3f m)", offset, source, residual)

    try:
        cars = _CarReplay(folder / FLIGHT_TLOG, car_id, offset)
    except LinkError as exc:
        raise ReplayError(str(exc)) from exc
    vf = VehicleFilter(cfg.estimation.vehicle)
    track = CarTrack(cfg.estimation.car)
    mapper = CarClockMapper()
    planner = make_controller(cfg.planner)
    mass, g = cfg.planner.model.mass_kg, cfg.planner.model.g_m_s2

    # The loop syncs once per setpoint period and feeds the newest position with the newest
    # attitude of that moment (companion.loop.ChaseLoop.sync): the replay does the same.
    period, _ = setpoint_periods(cfg)
    pos_t = _clock_times(vehicle.pos_stamp_s, offset)
    att_t = _clock_times(vehicle.att_stamp_s, offset)
    sync_t = _clock_times(vehicle.sync_stamp_s, offset)
    timesync = TimeSync()
    n_sync = 0
    fed_t = math.nan
    last_t = -math.inf
    pred_d: list[float] = []
    sp_d: list[float] = []
    x0_d: list[float] = []
    mismatches: list[StatusMismatch] = []
    n_mismatch = 0
    replayed = 0
    for n, row in enumerate(planned):
        t = _num(row, "t")
        if not math.isfinite(t) or t <= last_t:
            if progress is not None:
                progress(n + 1, len(planned))
            continue
        # Every loop cycle since the previous planning row (before the first: a warm-up).
        start = last_t if math.isfinite(last_t) else max(float(pos_t[0]), t - _WARMUP_S)
        k = max(1, int(round((t - start) / period)))
        syncs = [t - j * period for j in range(k - 1, -1, -1)]
        last_t = t
        for ts in syncs:
            while n_sync < len(sync_t) and sync_t[n_sync] <= ts + _EPS_S:
                # Our request's send time is in its ts1 (our clock, ns + 1: link.timesync).
                ts1 = int(vehicle.sync_ts1_ns[n_sync])
                timesync.make_request((ts1 - 1) / 1e9)
                timesync.handle(int(vehicle.sync_tc1_ns[n_sync]), ts1, float(sync_t[n_sync]))
                n_sync += 1
            i = int(np.searchsorted(pos_t, ts + _EPS_S, side="right")) - 1
            if i < 0:
                continue
            # As the loop: the TIMESYNC-mapped sender time when synced, else the arrival time;
            # a position is fed again only when that time changed.
            mapped = timesync.to_local_s(float(vehicle.pos_sender_s[i]))
            tp = mapped if math.isfinite(mapped) else float(pos_t[i])
            if tp != fed_t:
                j = int(np.searchsorted(att_t, ts + _EPS_S, side="right")) - 1
                tilt = vehicle.tilt[j] if j >= 0 else np.full(4, math.nan)
                if feed_vehicle(vf, tp, vehicle.p_m[i], vehicle.v_m_s[i], tilt):
                    fed_t = tp
            feed_cars(track, mapper, cars.until(ts))  # one drain, stamped together as the loop does
        if progress is not None:
            progress(n + 1, len(planned))
        if not (vf.ready and track.ready):
            continue
        plan, x0 = plan_step(planner, track, vf, t)
        replayed += 1
        recorded = row.get("status", "")
        if plan.status.value != recorded:
            n_mismatch += 1
            if len(mismatches) < MAX_LISTED:
                mismatches.append(StatusMismatch(t, recorded, plan.status.value))
        if plan.prediction is not None:
            end = plan.prediction.p_m[-1]
            pred_d.append(math.hypot(end[0] - _num(row, "pred_x"), end[1] - _num(row, "pred_y")))
        x0_d.append(math.dist((x0[0], x0[4], x0[8]), (_num(row, "quad_x"), _num(row, "quad_y"), _num(row, "quad_z"))))
        latency = _num(row, "latency_ms") * 1e-3
        s = sample_plan(plan, t + (latency if math.isfinite(latency) else 0.0), mass, g)
        sp = (_num(row, "sp_x"), _num(row, "sp_y"), _num(row, "sp_z"))
        if all(math.isfinite(v) for v in sp):
            sp_d.append(math.dist(tuple(s.p_m), sp))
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


class _CarReplay:
    """The tlog's car messages on the run's clock, via `TlogTargetSource` (same decoding as live)."""

    def __init__(self, tlog: Path, car_id: tuple[int, int], offset_s: float) -> None:
        first = _first_car_stamp(tlog, car_id)
        if first is None:
            raise ReplayError(f"{tlog}: no car messages from {car_id[0]}/{car_id[1]}")
        # The source plays its first record at the clock time it is created: the record's own time.
        self.clock = _SetClock(float(_clock_times(np.array([first]), offset_s)[0]))
        self.source = TlogTargetSource(tlog, self.clock, car_id[0], car_id[1])
        self.count = 0

    def until(self, t_s: float) -> list:
        self.clock.t = max(self.clock.t, t_s + _EPS_S)
        obs = self.source.drain()
        self.count += len(obs)
        return obs


def _first_car_stamp(tlog: Path, car_id: tuple[int, int]) -> float | None:
    for t_us, msg in _codec.iter_tlog(tlog.read_bytes()):
        if (msg.get_srcSystem(), msg.get_srcComponent()) == car_id and msg.get_type() in CAR_MESSAGE_TYPES:
            return t_us * 1e-6
    return None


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
