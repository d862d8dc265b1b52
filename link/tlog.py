"""The .tlog: recording raw MAVLink traffic (`TlogWriter`) and reading it back for a replay.

Reading (`read_vehicle_track`, `first_car_stamp_s`, `TlogAutopilot`) is the only place a
recorded flight's MAVLink is parsed: message types, source ids and TIMESYNC are link/'s
business, so `companion.replay` gets arrays and an `Autopilot` port, never a message.

Writing: raw MAVLink traffic in pymavlink format, never a reason to stop flying.

Each record is 8-byte big-endian microseconds then the packet (`link.codec.tlog_record`; the
reading side is `link.codec.iter_tlog`). The stamp is ``epoch_s + clock.now()``, so a
lock-step run writes simulated time.

Faults (issue 8): any ``OSError`` on open, write, flush or close (ENOSPC, EIO, EROFS, a deleted
folder, a file-size limit) stops the recording: the first error is logged once
(``logging.error``: it reaches the journal), kept in `TlogWriter.log_error`, and every later
record is counted in ``records_dropped`` instead of written. Nothing here raises ``OSError``
to the caller. A size limit (``budget``, set by the run folder, `companion.runlog.RunLog`)
stops it the same way, logged as a warning, with ``log_error`` left empty.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Callable

import numpy as np

from link import codec as _codec
from link import messages as _messages
from link.frames import paper_tilt_from_attitude
from link.params import ParamReader, ParamReadResult, ParamValue
from link.ports import Clock, Flavour, LandedState, LinkError, SetpointEnu, Telemetry
from link.timesync import NS_PER_S, TimeSync

_log = logging.getLogger("link")

_DO_SET_MODE = _codec.const("MAV_CMD_DO_SET_MODE")
FLUSH_INTERVAL_S = 0.5  # longest time (run clock) between flushes: a crash loses less, a full disk shows sooner


@dataclass(frozen=True)
class TlogStats:
    """What the recorder did so far (a snapshot). ``stopped``: "" while recording, else why."""

    path: str
    bytes_written: int
    records: int
    records_dropped: int
    stopped: str
    log_error: str


class TlogWriter:
    """Appends records to ``path``; survives every ``OSError`` (module docstring).

    Parameters
    ----------
    path : path
    clock : Clock
        Stamps (s, with ``epoch_s``) and the flush schedule.
    epoch_s : float
        Unix time of the clock's zero (s).
    budget : callable, optional
        ``budget(n_bytes) -> bool``, asked before each record: False stops the recording
        (a size cap). Can be set later (attribute).
    opener : callable
        ``opener(path, mode) -> binary file``; `open` unless a test injects a failing one.
    """

    def __init__(self, path: str | Path, clock: Clock, epoch_s: float = 0.0, *,
                 budget: Callable[[int], bool] | None = None, opener: Callable[..., IO[bytes]] = open) -> None:
        self.path = Path(path)
        self._clock, self._epoch_s = clock, epoch_s
        self.budget = budget
        self.bytes_written = 0
        self.records = 0
        self.records_dropped = 0
        self.stopped = ""
        self.log_error = ""
        self._last_flush_s = -math.inf
        self._f: IO[bytes] | None = None
        try:
            self._f = opener(self.path, "ab")
        except OSError as exc:
            self._fail("open", exc)

    @property
    def recording(self) -> bool:
        return not self.stopped

    def stats(self) -> TlogStats:
        return TlogStats(str(self.path), self.bytes_written, self.records, self.records_dropped, self.stopped,
                         self.log_error)

    def write(self, packet: bytes) -> None:
        """Record one packet (dropped, counted, when the recording has stopped)."""
        if self.stopped:
            self.records_dropped += 1
            return
        now = self._clock.now()
        record = _codec.tlog_record(int((self._epoch_s + now) * 1e6), packet)
        if self.budget is not None and not self.budget(len(record)):
            self.stop("size cap reached")
            self.records_dropped += 1
            return
        try:
            self._f.write(record)
            if now - self._last_flush_s >= FLUSH_INTERVAL_S:
                self._last_flush_s = now
                self._f.flush()
        except OSError as exc:
            self.records_dropped += 1
            self._fail("write", exc)
            return
        # Counted once accepted by the file object (a buffered write may fail at the next flush:
        # then this count is ahead of the disk by less than one buffer).
        self.bytes_written += len(record)
        self.records += 1

    def flush(self) -> None:
        if self.stopped:
            return
        try:
            self._f.flush()
        except OSError as exc:
            self._fail("flush", exc)

    def stop(self, reason: str) -> None:
        """Stop recording (a size cap): said once as a warning, the file closed."""
        if self.stopped:
            return
        _log.warning("tlog %s: recording stopped (%s) after %d bytes; the flight goes on", self.path, reason,
                     self.bytes_written)
        self.stopped = reason
        self._close_file()

    def close(self) -> None:
        """Flush and close; never raises (a failing close is logged as a write error)."""
        if self.stopped:
            return
        self.stopped = "closed"
        self._close_file()

    def _fail(self, what: str, exc: OSError) -> None:
        text = f"{what} {self.path}: {exc.strerror or exc}"
        if not self.log_error:
            self.log_error = text
            _log.error("tlog recording stopped: %s (the flight goes on without it)", text)
        self.stopped = "error"
        self._close_file()

    def _close_file(self) -> None:
        f, self._f = self._f, None
        if f is None:
            return
        try:
            f.close()  # a buffered file still closes its descriptor when the final flush fails
        except OSError as exc:
            if not self.log_error:
                self.log_error = f"close {self.path}: {exc.strerror or exc}"
                _log.error("tlog: %s (the end of the recording is lost)", self.log_error)
            if self.stopped == "closed":
                self.stopped = "error"


# ------------------------------------------------------------------------------------ reading
# tlog stamps are whole microseconds; a record stamped within this of a cycle arrived before it.
EPS_S = 5e-7


class TlogReadError(LinkError):
    """A tlog that cannot be read (exit code 1)."""


@dataclass(frozen=True)
class VehicleTrack:
    """The autopilot's telemetry from a tlog: positions (ENU) and attitudes as the paper's tilt.

    ``*_stamp_s`` are tlog stamps (s, unix + run clock), sorted.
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
    request_offsets_s: np.ndarray  # our TIMESYNC requests: tlog stamp minus the send time they carry (s)
    control_stamp_s: np.ndarray = field(default_factory=lambda: np.zeros(0))  # ours taking control: see below
    flavour: Flavour | None = None  # from the autopilot's HEARTBEAT
    params: tuple[ParamValue, ...] = ()  # the autopilot's PARAM_VALUE answers, as recorded


def _tlog_bytes(path: Path) -> bytes:
    try:
        return Path(path).read_bytes()
    except OSError as exc:
        raise TlogReadError(f"{path}: cannot read: {exc.strerror or exc}") from exc


def read_vehicle_track(path: str | Path, car_id: tuple[int, int]) -> VehicleTrack:
    """The autopilot's LOCAL_POSITION_NED, ATTITUDE and TIMESYNC answers (the first source sending positions).

    Our own TIMESYNC requests (``tc1 = 0`` from neither the autopilot nor the car) carry the
    run-clock time they were sent at (`link.timesync`): ``request_offsets_s`` is each one's tlog
    stamp minus that time, i.e. the tlog's offset to the run clock as it was recorded.
    ``control_stamp_s`` are the stamps of what we sent taking or holding control, sorted: our
    SET_POSITION_TARGET_LOCAL_NED (a PX4 pre-stream's first one is where the chase was asked for)
    and MAV_CMD_DO_SET_MODE commands (ArduPilot's GUIDED). ``flavour`` and ``params`` are the
    autopilot's HEARTBEAT type and PARAM_VALUE answers (the limits the live planner was built with).
    """
    decoder = _messages.Decoder()
    pos: list[tuple[float, float, np.ndarray, np.ndarray]] = []
    att: list[tuple[float, tuple]] = []
    syncs: list[tuple[float, tuple[int, int], int, int]] = []
    source: tuple[int, int] | None = None
    control: list[tuple[float, tuple[int, int]]] = []
    others: list[tuple[float, tuple[int, int], object]] = []
    for t_us, msg in _codec.iter_tlog(_tlog_bytes(Path(path))):
        kind = msg.get_type()
        if kind == "SET_POSITION_TARGET_LOCAL_NED" or (kind == "COMMAND_LONG" and msg.command == _DO_SET_MODE):
            control.append((t_us * 1e-6, (msg.get_srcSystem(), msg.get_srcComponent())))
            continue
        if kind not in ("LOCAL_POSITION_NED", "ATTITUDE", "TIMESYNC", "HEARTBEAT", "PARAM_VALUE"):
            continue
        src = (msg.get_srcSystem(), msg.get_srcComponent())
        if kind in ("HEARTBEAT", "PARAM_VALUE"):
            others.append((t_us * 1e-6, src, decoder.decode(msg, t_us * 1e-6)))
            continue
        if kind == "TIMESYNC":
            d = decoder.decode(msg, t_us * 1e-6)
            if isinstance(d, _messages.Timesync):
                syncs.append((t_us * 1e-6, src, d.tc1_ns, d.ts1_ns))
            continue
        if src == car_id or (source is not None and src != source):
            continue
        source = src
        d = decoder.decode(msg, t_us * 1e-6)
        if isinstance(d, _messages.Attitude):
            att.append((t_us * 1e-6, paper_tilt_from_attitude(d.roll_rad, d.pitch_rad, d.yaw_ned_rad, d.rollspeed_rad_s,
                                                              d.pitchspeed_rad_s, d.yawspeed_rad_s)))
        elif isinstance(d, _messages.LocalPosition):
            pos.append((t_us * 1e-6, d.t_sender_s, d.position_enu_m, d.velocity_enu_m_s))
    requests = [x for x in syncs if x[2] == 0 and x[1] not in (source, car_id)]
    beats = [d for _, src, d in others if src == source and isinstance(d, _messages.Heartbeat)]
    flavour = _codec.flavour_from_autopilot(beats[0].autopilot) if beats else None
    params = tuple(d for _, src, d in others if src == source and isinstance(d, ParamValue))
    syncs = [x for x in syncs if x[1] == source and x[2] != 0]
    return VehicleTrack(
        pos_stamp_s=np.array([r[0] for r in pos]), pos_sender_s=np.array([r[1] for r in pos]),
        p_m=np.array([r[2] for r in pos]).reshape(-1, 3), v_m_s=np.array([r[3] for r in pos]).reshape(-1, 3),
        att_stamp_s=np.array([r[0] for r in att]), tilt=np.array([r[1] for r in att], dtype=float).reshape(-1, 4),
        sync_stamp_s=np.array([x[0] for x in syncs]), sync_tc1_ns=np.array([x[2] for x in syncs], dtype=np.int64),
        sync_ts1_ns=np.array([x[3] for x in syncs], dtype=np.int64),
        request_offsets_s=np.array([x[0] - (x[3] - 1) / NS_PER_S for x in requests]),
        control_stamp_s=np.array(sorted(t for t, src in control if src not in (source, car_id))),
        flavour=flavour, params=params,
    )


def first_car_stamp_s(path: str | Path, car_id: tuple[int, int]) -> float | None:
    """The tlog stamp (s) of the car's first state message, None when the car never spoke."""
    from link.target_sources import CAR_MESSAGE_TYPES  # here: target_sources -> connection -> this module

    for t_us, msg in _codec.iter_tlog(_tlog_bytes(Path(path))):
        if (msg.get_srcSystem(), msg.get_srcComponent()) == car_id and msg.get_type() in CAR_MESSAGE_TYPES:
            return t_us * 1e-6
    return None


def clock_times(stamp_s, offset_s: float) -> np.ndarray:
    """Run-clock times of tlog stamps, rounded back to the tlog's microseconds.

    The stamps are ~1.7e9 s, where a float64 step is 0.24 us: without rounding, records that
    arrived exactly at a cycle (lock-step runs) would land on either side of it.
    """
    return np.round((np.asarray(stamp_s, dtype=float) - offset_s) * 1e6) / 1e6


class TlogAutopilot:
    """`link.ports.Autopilot` replaying a recorded vehicle on the replay's clock (nothing is sent).

    `telemetry` is what the live adapter reported at ``clock.now()``: the newest position and
    attitude that had arrived, the position's autopilot time mapped to our clock by a `TimeSync`
    fed the recorded requests and answers (NaN until the first answer, as live), the TIMESYNC
    latency, and an armed vehicle in the air under our control with a fresh heartbeat (a replay
    repeats the chase, not the take-off). Commands are accepted and forgotten; setpoints counted.
    """

    def __init__(self, track: VehicleTrack, clock: Clock, offset_s: float) -> None:
        self.track = track
        self.clock = clock
        self._pos_t = clock_times(track.pos_stamp_s, offset_s)
        self._att_t = clock_times(track.att_stamp_s, offset_s)
        self._sync_t = clock_times(track.sync_stamp_s, offset_s)
        self._n_sync = 0
        self._n_pos = 0
        self.timesync = TimeSync()
        self.setpoints = 0

    def poll(self) -> None:
        now = self.clock.now()
        # The answers and the positions' stamps in arrival order, as the live adapter fed them.
        n_pos, n_sync = len(self._pos_t), len(self._sync_t)
        while True:
            t_pos = float(self._pos_t[self._n_pos]) if self._n_pos < n_pos else math.inf
            t_sync = float(self._sync_t[self._n_sync]) if self._n_sync < n_sync else math.inf
            if min(t_pos, t_sync) > now + EPS_S:
                break
            if t_pos <= t_sync:
                self.timesync.note_stamp(float(self.track.pos_sender_s[self._n_pos]), t_pos)
                self._n_pos += 1
                continue
            ts1 = int(self.track.sync_ts1_ns[self._n_sync])
            self.timesync.make_request((ts1 - 1) / NS_PER_S)  # the request's send time (link.timesync: ns + 1)
            self.timesync.handle(int(self.track.sync_tc1_ns[self._n_sync]), ts1, t_sync)
            self._n_sync += 1

    def telemetry(self) -> Telemetry:
        now = self.clock.now()
        i = int(np.searchsorted(self._pos_t, now + EPS_S, side="right")) - 1
        j = int(np.searchsorted(self._att_t, now + EPS_S, side="right")) - 1
        nan3 = np.full(3, math.nan)
        kw = {}
        if i >= 0:
            kw = dict(t_position_s=float(self._pos_t[i]), position_enu_m=self.track.p_m[i].copy(),
                      velocity_enu_m_s=self.track.v_m_s[i].copy(),
                      t_position_sender_s=self.timesync.to_local_s(float(self.track.pos_sender_s[i])))
        tilt = tuple(float(x) for x in self.track.tilt[j]) if j >= 0 else (math.nan,) * 4
        return Telemetry(t_s=now, connected=True, flavour=None, armed=True, mode="replay",
                         landed_state=LandedState.IN_AIR, in_control=True, operator_took_over=False,
                         t_attitude_s=float(self._att_t[j]) if j >= 0 else math.nan, tilt=tilt, home_enu_m=nan3,
                         link_latency_s=self.timesync.read_latency_s, t_heartbeat_s=now, **kw)

    @property
    def finished(self) -> bool:
        return len(self._pos_t) == 0 or self.clock.now() > float(self._pos_t[-1])

    def wait_ready(self, timeout_s: float) -> None:
        return None

    def arm(self) -> None:
        return None

    def disarm(self, force: bool = False) -> None:
        return None

    def takeoff(self, alt_m: float) -> None:
        return None

    def land(self) -> None:
        return None

    def hold(self) -> None:
        return None

    def return_to_launch(self) -> None:
        return None

    def start_offboard(self, hold_position_enu_m=None) -> None:
        return None

    def stop_offboard(self) -> None:
        return None

    def send_setpoint(self, setpoint: SetpointEnu) -> None:
        setpoint.checked()
        self.setpoints += 1

    def read_params(self, names, timeout_s: float = 3.0) -> ParamReadResult:
        """The recorded answers to ``names`` (`link.params`: PX4 packs integers bytewise), whenever
        they arrived: the live read made the planner's limits once, at connect."""
        reader = ParamReader(names, bytewise=self.track.flavour is Flavour.PX4, timeout_s=max(timeout_s, 1e-3))
        for pv in self.track.params:
            reader.handle(pv)
        return reader.finish()

    def close(self) -> None:
        return None
