"""The run folder (DESIGN.md §5 "Logs"): ``runs/<UTC timestamp>/`` with everything of one run.

- ``cycles.csv``: one row per loop cycle, columns chosen by the caller (at least
  `REQUIRED_COLUMNS`, the columns of ``chase sim``'s run.csv, local ENU), flushed at least every
  ``flush_interval_s`` of the run's clock so a crash loses less than that;
- ``config.yaml``: the config used (`companion.config.dump_yaml`), loadable as-is;
- ``summary.json``: the run's counters and figures, written atomically (NaN becomes null);
- ``flight.tlog``: written by `link.tlog.TlogWriter`; the run log only caps its size
  (`RunLog.adopt_tlog`).

Two runs started in the same second get distinct folders (``...Z``, ``...Z-1``, ...): folders
are claimed with ``mkdir``, which fails if another process got there first.

Logging never stops flying (issue 8). A run that cannot create its folder does not start
(`RunLogError`, before anything is sent to the vehicle); once the folder exists, an ``OSError``
on any write, flush or close (ENOSPC, EIO, EROFS, a deleted folder, a file-size limit) stops
that file only: the first error is logged once (``logging.error``, the journal), kept in
`RunLog.log_error`, and later rows are counted in ``rows_dropped``. Nothing raises then.

Size cap (``max_bytes``, ``log.max_run_mb``): the bulky files stop in order, each said once as
a warning: ``flight.tlog`` when the folder reaches `TLOG_SHARE` of the cap, ``cycles.csv`` at
the cap. ``config.yaml`` and ``summary.json`` (a few kB) are always written. `prune_runs` keeps
the newest ``log.keep_runs`` run folders.
"""

from __future__ import annotations

import csv
import dataclasses
import datetime as dt
import enum
import io
import json
import logging
import math
import os
import re
from pathlib import Path
from typing import IO, Any, Callable, Mapping, Sequence

from companion.clock import monotonic_s
from companion.config import dump_yaml
from companion.errors import ChaseError

_log = logging.getLogger("companion")

REQUIRED_COLUMNS = ("t", "quad_x", "quad_y", "quad_z", "car_x", "car_y", "pred_x", "pred_y", "status", "solve_ms")
CYCLES_CSV = "cycles.csv"
CONFIG_YAML = "config.yaml"
SUMMARY_JSON = "summary.json"
FLIGHT_TLOG = "flight.tlog"
RUN_FILES = (CYCLES_CSV, CONFIG_YAML, SUMMARY_JSON, FLIGHT_TLOG, CONFIG_YAML + ".tmp", SUMMARY_JSON + ".tmp")
RUN_FOLDER_RE = re.compile(r"^(\d{8}T\d{6}Z)(?:-(\d{1,3}))?$")  # what run_folder_name and RunLog.create make
TLOG_SHARE = 0.9  # flight.tlog stops when the folder reaches this share of the cap; cycles.csv at the cap
BYTES_PER_MB = 1_000_000


class RunLogError(ChaseError):
    """The run folder cannot be created, or a row or summary does not fit (a caller's bug)."""


@dataclasses.dataclass(frozen=True)
class RunLogStats:
    """The run folder's files so far (a snapshot). ``cycles_stopped``: "" while writing, else why."""

    folder: str
    bytes_written: int  # cycles.csv + config.yaml + summary.json + flight.tlog (as adopted)
    cycles_bytes: int
    tlog_bytes: int
    rows: int
    rows_dropped: int
    cycles_stopped: str
    tlog_stopped: str
    max_bytes: int | None
    log_error: str  # the first write error of any file of the folder, "" when none
    cycles_error: str  # the first error of cycles.csv, config.yaml or summary.json
    tlog_error: str


def run_folder_name(utc: dt.datetime) -> str:
    """``20261213T114430Z``: sortable, no colons (FAT-formatted SD cards reject them)."""
    if utc.tzinfo is None:
        raise RunLogError("run folder time must be timezone-aware (UTC)")
    return utc.astimezone(dt.timezone.utc).strftime("%Y%m%dT%H%M%SZ")


class RunLog:
    """Writes one run folder. Use `RunLog.create` for a new timestamped folder.

    Parameters
    ----------
    folder : path
        The run folder; created if missing. It must not already hold a ``cycles.csv``.
    columns : sequence of str
        The CSV header, in order; must contain `REQUIRED_COLUMNS`, no duplicates.
    now_s : callable returning float, optional
        The run's clock (s), used only to pace flushes (default ``time.monotonic``; pass
        ``clock.now`` so simulated runs flush on simulated time).
    flush_interval_s : float
        Longest time between flushes of ``cycles.csv`` (s).
    max_bytes : int, optional
        The folder's size cap (module docstring); None: no cap.
    opener : callable
        ``opener(path, mode, **kw) -> text file`` for ``cycles.csv``; `open` unless a test
        injects a failing file.
    """

    def __init__(
        self,
        folder: str | os.PathLike[str],
        columns: Sequence[str],
        *,
        now_s: Callable[[], float] = monotonic_s,
        flush_interval_s: float = 0.5,
        max_bytes: int | None = None,
        opener: Callable[..., IO[str]] = open,
    ) -> None:
        columns = tuple(columns)
        _check_args(columns, flush_interval_s, max_bytes)
        self.path = Path(folder)
        if (self.path / CYCLES_CSV).exists():
            raise RunLogError(f"{self.path}: already holds a run ({CYCLES_CSV}); choose another folder")
        try:
            self.path.mkdir(parents=True, exist_ok=True)
            self._fh: IO[str] | None = opener(self.path / CYCLES_CSV, "x", newline="", encoding="utf-8")
        except OSError as exc:
            raise RunLogError(f"{self.path}: cannot create the run folder: {exc.strerror or exc}") from exc
        self.columns = columns
        self.max_bytes = max_bytes
        self._line = io.StringIO()
        self._writer = csv.writer(self._line, lineterminator="\n")
        self._now_s = now_s
        self.flush_interval_s = flush_interval_s
        self.rows = 0
        self.rows_dropped = 0
        self.cycles_bytes = 0
        self.cycles_stopped = ""
        self.log_error = ""  # this object's own files; `first_error` includes the tlog's
        self._tlog_failed_first = False
        self._small_bytes: dict[str, int] = {}  # config.yaml, summary.json: their current sizes
        self._tlog = None  # a link.tlog.TlogWriter once adopted
        self.closed = False
        self._write_line(columns)
        self.flush()
        self._last_flush_s = now_s()
        _log.info("run log: %s", self.path)

    @classmethod
    def create(
        cls,
        runs_dir: str | os.PathLike[str],
        columns: Sequence[str],
        *,
        utc_now: dt.datetime | None = None,
        now_s: Callable[[], float] = monotonic_s,
        flush_interval_s: float = 0.5,
        max_bytes: int | None = None,
    ) -> "RunLog":
        """A new run folder ``<runs_dir>/<UTC timestamp>[-n]/`` (unique even within a second)."""
        _check_args(tuple(columns), flush_interval_s, max_bytes)
        name = run_folder_name(utc_now or dt.datetime.now(dt.timezone.utc))
        root = Path(runs_dir)
        try:
            root.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise RunLogError(f"{root}: cannot create the runs folder: {exc.strerror or exc}") from exc
        for n in range(1000):
            folder = root / (name if n == 0 else f"{name}-{n}")
            try:
                folder.mkdir()
            except FileExistsError:
                continue
            except OSError as exc:
                raise RunLogError(f"{folder}: cannot create the run folder: {exc.strerror or exc}") from exc
            try:
                log = cls(folder, columns, now_s=now_s, flush_interval_s=flush_interval_s, max_bytes=max_bytes)
            except RunLogError:
                _remove_run_folder(folder)
                raise
            return log
        raise RunLogError(f"{root}: 1000 runs already started at {name}")

    @property
    def cycles_path(self) -> Path:
        return self.path / CYCLES_CSV

    @property
    def config_path(self) -> Path:
        return self.path / CONFIG_YAML

    @property
    def summary_path(self) -> Path:
        return self.path / SUMMARY_JSON

    @property
    def tlog_path(self) -> Path:
        """Where `link` records the raw MAVLink stream (pymavlink .tlog format)."""
        return self.path / FLIGHT_TLOG

    # ------------------------------------------------------------------ size and faults
    def adopt_tlog(self, tlog) -> None:
        """Count ``tlog`` (a `link.tlog.TlogWriter` writing into this folder) in the size cap."""
        self._tlog = tlog
        if self.max_bytes is not None:
            tlog.budget = self._tlog_allows

    def _tlog_allows(self, n_bytes: int) -> bool:
        return self.bytes_written + n_bytes <= TLOG_SHARE * self.max_bytes

    @property
    def tlog_bytes(self) -> int:
        return self._tlog.bytes_written if self._tlog is not None else 0

    @property
    def bytes_written(self) -> int:
        """What this run put in its folder so far (bytes)."""
        return self.cycles_bytes + sum(self._small_bytes.values()) + self.tlog_bytes

    @property
    def tlog_error(self) -> str:
        return self._tlog.log_error if self._tlog is not None else ""

    @property
    def first_error(self) -> str:
        """The first write error of the folder's files, the tlog's included ("" when none)."""
        if self.tlog_error and (self._tlog_failed_first or not self.log_error):
            return self.tlog_error
        return self.log_error

    def stats(self) -> RunLogStats:
        tlog_stopped = self._tlog.stopped if self._tlog is not None else ""
        return RunLogStats(str(self.path), self.bytes_written, self.cycles_bytes, self.tlog_bytes, self.rows,
                           self.rows_dropped, self.cycles_stopped, tlog_stopped, self.max_bytes, self.first_error,
                           self.log_error, self.tlog_error)

    def _fail(self, what: str, exc: OSError) -> None:
        text = f"{what}: {exc.strerror or exc}"
        if not self.log_error:
            self.log_error = text
            self._tlog_failed_first = bool(self.tlog_error)
            _log.error("run log: %s (this file stops; the flight goes on)", text)
        else:
            _log.debug("run log: %s", text)

    def _stop_cycles(self, reason: str) -> None:
        self.cycles_stopped = reason
        fh, self._fh = self._fh, None
        if fh is not None:
            try:
                fh.close()
            except OSError as exc:
                self._fail(f"close {self.cycles_path}", exc)

    # ------------------------------------------------------------------ writing
    def write_cycle(self, values: Mapping[str, Any]) -> None:
        """One CSV row; missing columns are left empty, unknown ones are an error (nothing written).

        Floats are written exactly (shortest round-trip form), enums as their value, bools as
        0/1, None as empty. After a write error or at the size cap the row is counted in
        ``rows_dropped`` instead.
        """
        if self.closed:
            raise RunLogError(f"{self.path}: run log is closed")
        unknown = [k for k in values if k not in self.columns]
        if unknown:
            raise RunLogError(f"cycle row has unknown columns: {', '.join(map(str, unknown))}")
        if self.cycles_stopped:
            self.rows_dropped += 1
            return
        if not self._write_line([_cell(values.get(name)) for name in self.columns]):
            self.rows_dropped += 1
            return
        self.rows += 1
        now = self._now_s()
        if now - self._last_flush_s >= self.flush_interval_s:
            self.flush(now)

    def _write_line(self, cells: Sequence[Any]) -> bool:
        self._line.seek(0)
        self._line.truncate()
        self._writer.writerow(cells)
        text = self._line.getvalue()
        n = len(text.encode("utf-8"))
        if self.max_bytes is not None and self.bytes_written + n > self.max_bytes:
            _log.warning("run log: %s stops at the size cap (log.max_run_mb: %.3g MB reached); the flight goes on",
                         self.cycles_path, self.max_bytes / BYTES_PER_MB)
            self._stop_cycles("size cap reached")
            return False
        try:
            self._fh.write(text)
        except OSError as exc:
            self._fail(f"write {self.cycles_path}", exc)
            self._stop_cycles("error")
            return False
        self.cycles_bytes += n
        return True

    def flush(self, now_s: float | None = None) -> None:
        """Push ``cycles.csv`` (and the tlog) to the OS; never raises."""
        if self._tlog is not None:
            self._tlog.flush()
        if self.closed or self.cycles_stopped:
            return
        try:
            self._fh.flush()
        except OSError as exc:
            self._fail(f"write {self.cycles_path}", exc)
            self._stop_cycles("error")
        self._last_flush_s = self._now_s() if now_s is None else now_s

    def write_config(self, cfg: Any) -> Path | None:
        """``config.yaml``: the config this run used (reads back with `load_config`); None if not written."""
        header = "The configuration of this run (chase config --check accepts it as-is)."
        return self._write_small(self.config_path, dump_yaml(cfg, header=header))

    def write_summary(self, summary: Mapping[str, Any]) -> Path | None:
        """``summary.json``: plain JSON (numpy values converted, NaN/inf written as null).

        None when the disk refused it (the error is kept, as for every file); a value that is
        not JSON is a `RunLogError` and leaves the previous file.
        """
        return self._write_small(self.summary_path, summary_text(summary))

    def _write_small(self, path: Path, text: str) -> Path | None:
        try:
            write_text_atomic(path, text)
        except OSError as exc:
            self._fail(f"write {path}", exc)
            return None
        self._small_bytes[path.name] = len(text.encode("utf-8"))
        return path

    def close(self) -> None:
        """Flush and sync ``cycles.csv`` to disk, close the tlog's account; safe to call twice, never raises."""
        if self.closed:
            return
        self.closed = True
        fh, self._fh = self._fh, None
        if fh is None:
            return
        try:
            fh.flush()
            try:
                os.fsync(fh.fileno())
            except OSError as exc:  # e.g. a filesystem without fsync: the data is flushed anyway
                _log.warning("fsync of %s failed: %s", self.cycles_path, exc)
        except OSError as exc:
            self._fail(f"write {self.cycles_path}", exc)
            self.cycles_stopped = "error"
        try:
            fh.close()
        except OSError as exc:
            self._fail(f"close {self.cycles_path}", exc)

    def discard(self) -> bool:
        """Close and delete this run's folder (a start that never reached the vehicle).

        Only the run's own files go, then the folder if it is empty; True when it is gone.
        """
        self.close()
        if self._tlog is not None:
            self._tlog.close()
        return _remove_run_folder(self.path)

    def __enter__(self) -> "RunLog":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def log_status(runlog: "RunLog | None") -> dict:
    """The status keys of the run folder (`companion.app.App.status`): ``logging`` ("ok",
    "stopped: <why>" or "off"), ``log_error`` (the first write error or None), ``log_bytes``."""
    if runlog is None:
        return {"logging": "off", "log_error": None, "log_bytes": 0}
    st = runlog.stats()
    stopped = [f"{name} {why}" for name, why in ((CYCLES_CSV, st.cycles_stopped), (FLIGHT_TLOG, st.tlog_stopped))
               if why and why != "closed"]
    return {"logging": "stopped: " + ", ".join(stopped) if stopped else "ok", "log_error": st.log_error or None,
            "log_bytes": st.bytes_written}


def prune_runs(runs_dir: str | os.PathLike[str], keep: int, current: str | os.PathLike[str] | None = None) -> list[Path]:
    """Delete the oldest run folders of ``runs_dir`` beyond the newest ``keep``; the deleted ones.

    Only real folders named as `RunLog.create` names them and holding nothing but a run's
    files (`RUN_FILES`) are run folders; anything else is never touched (nor counted), and
    ``current`` is never deleted. Errors are logged, never raised: pruning must not stop a run.
    ``chase run`` prunes once the vehicle is ready, so failing starts (a restart loop) never
    eat the old runs.
    """
    if keep < 1:
        raise RunLogError(f"keep must be >= 1, got {keep}")
    root = Path(runs_dir)
    current_path = Path(current).resolve() if current is not None else None
    try:
        entries = list(os.scandir(root))
    except OSError as exc:
        _log.warning("log.keep_runs: cannot list %s: %s", root, exc.strerror or exc)
        return []
    runs = []
    for e in entries:
        m = RUN_FOLDER_RE.match(e.name)
        if m and e.is_dir(follow_symlinks=False) and _only_run_files(Path(e.path)):
            runs.append(((m.group(1), int(m.group(2) or 0)), Path(e.path)))
    runs.sort()
    removed = []
    for _, folder in runs[: max(0, len(runs) - keep)]:
        if current_path is not None and folder.resolve() == current_path:
            continue
        if _remove_run_folder(folder):
            removed.append(folder)
    if removed:
        _log.info("log.keep_runs=%d: deleted %d old run folder(s) from %s, the oldest %s", keep, len(removed), root,
                  removed[0].name)
    return removed


def _only_run_files(folder: Path) -> bool:
    try:
        return all(e.name in RUN_FILES and e.is_file(follow_symlinks=False) for e in os.scandir(folder))
    except OSError:
        return False


def _remove_run_folder(folder: Path) -> bool:
    # File by file, only the run's own names, never recursive: a folder holding anything else stays.
    try:
        for name in RUN_FILES:
            p = folder / name
            if p.is_file() and not p.is_symlink():
                p.unlink()
        folder.rmdir()
    except OSError as exc:
        _log.warning("cannot delete run folder %s: %s", folder, exc.strerror or exc)
        return False
    return True


def _check_args(columns: tuple[str, ...], flush_interval_s: float, max_bytes: int | None = None) -> None:
    # Checked before anything touches the disk: bad arguments leave no empty run folder behind.
    if not flush_interval_s > 0.0:
        raise RunLogError(f"flush_interval_s must be > 0, got {flush_interval_s}")
    if max_bytes is not None and not max_bytes > 0:
        raise RunLogError(f"max_bytes must be > 0, got {max_bytes}")
    missing = [c for c in REQUIRED_COLUMNS if c not in columns]
    if missing:
        raise RunLogError(f"cycles.csv columns must include {', '.join(missing)}")
    if len(set(columns)) != len(columns):
        dupes = sorted({c for c in columns if columns.count(c) > 1})
        raise RunLogError(f"cycles.csv columns repeated: {', '.join(dupes)}")
    bad = [c for c in columns if not isinstance(c, str) or not c or any(ch in c for ch in ',"\n\r')]
    if bad:
        raise RunLogError(f"cycles.csv column names must be plain non-empty strings, got {bad!r}")


def _cell(value: Any) -> Any:
    if value is None:
        return ""
    if isinstance(value, enum.Enum):
        return value.value
    if isinstance(value, bool):
        return int(value)
    if isinstance(value, float):
        return repr(float(value))  # float(): numpy 2 reprs np.float64 as "np.float64(...)"
    if hasattr(value, "item") and callable(value.item) and getattr(value, "ndim", None) == 0:
        return _cell(value.item())  # numpy scalar: its Python value, written like one
    return value


def _key(key: Any) -> str:
    # Counters keyed by (sysid, compid) read as "1/191", enums as their value.
    if isinstance(key, tuple):
        return "/".join(_key(k) for k in key)
    return str(key.value) if isinstance(key, enum.Enum) else str(key)


def _jsonable(value: Any) -> Any:
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return _jsonable(dataclasses.asdict(value))
    if isinstance(value, Mapping):
        return {_key(k): _jsonable(v) for k, v in value.items()}
    if isinstance(value, enum.Enum):
        return _jsonable(value.value)
    if isinstance(value, (list, tuple)):
        return [_jsonable(v) for v in value]
    if hasattr(value, "tolist") and callable(value.tolist):
        return _jsonable(value.tolist())  # numpy arrays and scalars
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if value is None or isinstance(value, (bool, int, float, str)):
        return value
    if isinstance(value, os.PathLike):
        return os.fspath(value)
    raise RunLogError(f"summary value of type {type(value).__name__} is not JSON: {value!r}")


def summary_text(summary: Mapping[str, Any]) -> str:
    """``summary`` as JSON text: numpy values converted, NaN and infinities as null (valid JSON)."""
    return json.dumps(_jsonable(summary), indent=2, allow_nan=False) + "\n"


def write_summary_json(path: str | os.PathLike[str], summary: Mapping[str, Any]) -> Path:
    """Write ``summary`` to ``path`` atomically as `summary_text` (``chase sim``'s summary.json).

    Raises `RunLogError` naming the file when it cannot be written or a value is not JSON.
    """
    path = Path(path)
    text = summary_text(summary)
    try:
        write_text_atomic(path, text)
    except OSError as exc:
        raise RunLogError(f"{path}: cannot write: {exc.strerror or exc}") from exc
    return path


def write_text_atomic(path: Path, text: str) -> None:
    """Write beside, then rename: a crash leaves the old file or the new one, never half of one.

    Raises ``OSError`` (the ``.tmp`` file is removed).
    """
    tmp = path.with_name(path.name + ".tmp")
    try:
        with open(tmp, "w", encoding="utf-8") as fh:
            fh.write(text)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except OSError:
        try:
            tmp.unlink(missing_ok=True)
        except OSError:
            pass
        raise
