"""The run folder (DESIGN.md §5 "Logs"): ``runs/<UTC timestamp>/`` with everything of one run.

- ``cycles.csv``: one row per loop cycle, columns chosen by the caller (at least
  `REQUIRED_COLUMNS`, the columns of ``chase sim``'s run.csv, local ENU), flushed at least every
  ``flush_interval_s`` of the run's clock so a crash loses less than that;
- ``config.yaml``: the config used (`companion.config.dump_yaml`), loadable as-is;
- ``summary.json``: the run's figures, written atomically (NaN becomes null);
- ``flight.tlog``: only its path lives here, `link` writes it.

Two runs started in the same second get distinct folders (``...Z``, ``...Z-1``, ...): folders
are claimed with ``mkdir``, which fails if another process got there first.
"""

from __future__ import annotations

import csv
import dataclasses
import datetime as dt
import enum
import json
import logging
import math
import os
import time
from pathlib import Path
from typing import Any, Callable, Mapping, Sequence

from companion.config import dump_yaml
from companion.errors import ChaseError

_log = logging.getLogger("companion")

REQUIRED_COLUMNS = ("t", "quad_x", "quad_y", "quad_z", "car_x", "car_y", "pred_x", "pred_y", "status", "solve_ms")
CYCLES_CSV = "cycles.csv"
CONFIG_YAML = "config.yaml"
SUMMARY_JSON = "summary.json"
FLIGHT_TLOG = "flight.tlog"


class RunLogError(ChaseError):
    """The run folder cannot be created or written, or a row does not fit the columns."""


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
    """

    def __init__(
        self,
        folder: str | os.PathLike[str],
        columns: Sequence[str],
        *,
        now_s: Callable[[], float] = time.monotonic,
        flush_interval_s: float = 0.5,
    ) -> None:
        columns = tuple(columns)
        _check_args(columns, flush_interval_s)
        self.path = Path(folder)
        if (self.path / CYCLES_CSV).exists():
            raise RunLogError(f"{self.path}: already holds a run ({CYCLES_CSV}); choose another folder")
        try:
            self.path.mkdir(parents=True, exist_ok=True)
            self._fh = open(self.path / CYCLES_CSV, "x", newline="", encoding="utf-8")
        except OSError as exc:
            raise RunLogError(f"{self.path}: cannot create the run folder: {exc.strerror or exc}") from exc
        self.columns = columns
        self._writer = csv.writer(self._fh, lineterminator="\n")
        self._writer.writerow(columns)
        self._fh.flush()
        self._now_s = now_s
        self.flush_interval_s = flush_interval_s
        self._last_flush_s = now_s()
        self.rows = 0
        self.closed = False
        _log.info("run log: %s", self.path)

    @classmethod
    def create(
        cls,
        runs_dir: str | os.PathLike[str],
        columns: Sequence[str],
        *,
        utc_now: dt.datetime | None = None,
        now_s: Callable[[], float] = time.monotonic,
        flush_interval_s: float = 0.5,
    ) -> "RunLog":
        """A new run folder ``<runs_dir>/<UTC timestamp>[-n]/`` (unique even within a second)."""
        _check_args(tuple(columns), flush_interval_s)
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
            return cls(folder, columns, now_s=now_s, flush_interval_s=flush_interval_s)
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

    def write_cycle(self, values: Mapping[str, Any]) -> None:
        """One CSV row; missing columns are left empty, unknown ones are an error (nothing written).

        Floats are written exactly (shortest round-trip form), enums as their value, bools as
        0/1, None as empty.
        """
        if self.closed:
            raise RunLogError(f"{self.path}: run log is closed")
        unknown = [k for k in values if k not in self.columns]
        if unknown:
            raise RunLogError(f"cycle row has unknown columns: {', '.join(map(str, unknown))}")
        self._writer.writerow([_cell(values.get(name)) for name in self.columns])
        self.rows += 1
        now = self._now_s()
        if now - self._last_flush_s >= self.flush_interval_s:
            self.flush(now)

    def flush(self, now_s: float | None = None) -> None:
        if self.closed:
            return
        self._fh.flush()
        self._last_flush_s = self._now_s() if now_s is None else now_s

    def write_config(self, cfg: Any) -> Path:
        """``config.yaml``: the config this run used (reads back with `load_config`)."""
        header = "The configuration of this run (chase config --check accepts it as-is)."
        _write_atomic(self.config_path, dump_yaml(cfg, header=header))
        return self.config_path

    def write_summary(self, summary: Mapping[str, Any]) -> Path:
        """``summary.json``: plain JSON (numpy values converted, NaN/inf written as null)."""
        text = json.dumps(_jsonable(summary), indent=2, allow_nan=False) + "\n"
        _write_atomic(self.summary_path, text)
        return self.summary_path

    def close(self) -> None:
        """Flush and sync ``cycles.csv`` to disk; safe to call twice."""
        if self.closed:
            return
        self._fh.flush()
        try:
            os.fsync(self._fh.fileno())
        except OSError as exc:  # e.g. a filesystem without fsync: the data is flushed anyway
            _log.warning("fsync of %s failed: %s", self.cycles_path, exc)
        self._fh.close()
        self.closed = True

    def __enter__(self) -> "RunLog":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def _check_args(columns: tuple[str, ...], flush_interval_s: float) -> None:
    # Checked before anything touches the disk: bad arguments leave no empty run folder behind.
    if not flush_interval_s > 0.0:
        raise RunLogError(f"flush_interval_s must be > 0, got {flush_interval_s}")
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


def _jsonable(value: Any) -> Any:
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return _jsonable(dataclasses.asdict(value))
    if isinstance(value, Mapping):
        return {str(k): _jsonable(v) for k, v in value.items()}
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


def _write_atomic(path: Path, text: str) -> None:
    # Write beside, then rename: a crash leaves the old file or the new one, never half of one.
    tmp = path.with_name(path.name + ".tmp")
    try:
        with open(tmp, "w", encoding="utf-8") as fh:
            fh.write(text)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except OSError as exc:
        raise RunLogError(f"{path}: cannot write: {exc.strerror or exc}") from exc
