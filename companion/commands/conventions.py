"""What every `chase` subcommand shares: argument types, output folders, progress, Ctrl-C.

One place for the conventions a user carries from one subcommand to the next (issue 13):
``--duration S`` is a positive, finite number of seconds everywhere; an output folder is
checked before anything runs (one line, exit 2, nothing written); a run that takes a while
shows a progress bar on a terminal (also a pseudo-terminal that reports no width) and a line
per tenth of the way otherwise; Ctrl-C ends with exit code 130 and a line saying what was left
behind (`Interrupted`).
"""

from __future__ import annotations

import argparse
import math
import os
import shutil
import sys
from pathlib import Path

from companion.clock import monotonic_s
from companion.errors import ChaseError, UsageError

INTERRUPTED_EXIT_CODE = 130  # 128 + SIGINT, what a shell reports for a Ctrl-C'd program
DEFAULT_BAR_WIDTH = 80  # columns when the terminal reports none (a bare pseudo-terminal, a CI log)
DEFAULT_BAR_ROWS = 24


class Interrupted(ChaseError):
    """Ctrl-C (SIGINT): the message says what the command left behind (exit code 130)."""

    exit_code = INTERRUPTED_EXIT_CODE


# ---------------------------------------------------------------- argument types (argparse `type=`)

def _number(text: str) -> float:
    try:
        return float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None


def positive_seconds(text: str) -> float:
    """A positive, finite number of seconds (``--duration S``, ``--timeout S``)."""
    v = _number(text)
    if not (math.isfinite(v) and v > 0.0):
        raise argparse.ArgumentTypeError(f"must be a positive, finite number of seconds, got {text!r}")
    return v


def nonnegative_seconds(text: str) -> float:
    """A finite number of seconds >= 0 (``--ready-after S``)."""
    v = _number(text)
    if not (math.isfinite(v) and v >= 0.0):
        raise argparse.ArgumentTypeError(f"must be a finite number of seconds >= 0, got {text!r}")
    return v


def finite_seconds(text: str) -> float:
    """Any finite number of seconds, negative included (an offset between two clocks)."""
    v = _number(text)
    if not math.isfinite(v):
        raise argparse.ArgumentTypeError(f"must be a finite number of seconds, got {text!r}")
    return v


def positive_number(text: str) -> float:
    """A positive, finite number (a rate in Hz, a speed-up factor)."""
    v = _number(text)
    if not (math.isfinite(v) and v > 0.0):
        raise argparse.ArgumentTypeError(f"must be a positive, finite number, got {text!r}")
    return v


def positive_int(text: str) -> int:
    """A whole number >= 1 (a horizon in steps, a count of cycles)."""
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a whole number, got {text!r}") from None
    if v < 1:
        raise argparse.ArgumentTypeError(f"must be >= 1, got {text!r}")
    return v


def add_duration_argument(parser: argparse.ArgumentParser, help_text: str, default: float | None) -> None:
    """``--duration S`` the same way on every subcommand."""
    parser.add_argument("--duration", type=positive_seconds, default=default, metavar="S", help=help_text)


# ---------------------------------------------------------------- output folders

def add_world_argument(parser: argparse.ArgumentParser) -> None:
    """``--world stock|stiff``: the simulated world (sitl_mock.worlds; docs/sitl_mock.md "Worlds"), for
    `chase sim` and `chase mock` (here, not in the sim command: a mock start must not load the config)."""
    from companion.sim_catalog import DEFAULT_WORLD, WORLD_NAMES

    parser.add_argument("--world", default=DEFAULT_WORLD, choices=WORLD_NAMES, metavar="NAME",
                        help="simulated world: stock (upstream autopilot tuning, EKF-like estimate, link latency, "
                        "outdoor wind) | stiff (stiff controller, perfect estimate, ideal link, still air) "
                        f"(default {DEFAULT_WORLD})")


def check_out_dir(path: str | Path, option: str = "--out", make_parents: bool = False) -> Path:
    """``path`` as an output folder this run can write, else `UsageError`; nothing is created.

    The folder may exist (its files are regenerated) or not (the command makes it when it
    writes). It must not be a file, and its parent must be a folder this user can write; a
    missing parent is an error (as with ``mkdir``) unless ``make_parents`` (the commands'
    built-in ``runs/...`` defaults, whose ``runs/`` a fresh clone does not have yet).
    """
    out = Path(path)
    if out.exists():
        if not out.is_dir():
            raise UsageError(f"{option} {out}: exists and is not a folder")
        probe = out
    else:
        probe = out.parent
        if make_parents:
            while not probe.exists() and probe.parent != probe:
                probe = probe.parent
        elif not probe.exists():
            raise UsageError(f"{option} {out}: folder {probe} does not exist (create it first: mkdir -p {probe})")
        if not probe.is_dir():
            raise UsageError(f"{option} {out}: {probe} is a file, not a folder")
    if not os.access(probe, os.W_OK | os.X_OK):
        raise UsageError(f"{option} {out}: cannot write in {probe} (permission denied)")
    return out


def files_written_since(folder: str | Path, since_epoch_s: float) -> list[Path]:
    """Files in ``folder`` modified at or after ``since_epoch_s`` (what an interrupted run left)."""
    folder = Path(folder)
    if not folder.is_dir():
        return []
    return sorted(p for p in folder.iterdir() if p.is_file() and p.stat().st_mtime >= since_epoch_s - 1.0)


def left_behind(folder: str | Path, since_epoch_s: float) -> str:
    """One phrase for `Interrupted`: the partial files, or that nothing was written."""
    files = files_written_since(folder, since_epoch_s)
    if not files:
        return "nothing written"
    return "left partial " + ", ".join(str(p) for p in files)


# ---------------------------------------------------------------- progress

class Progress:
    """Progress of a run towards ``total`` (simulated seconds, scenarios, ...) on ``stream``.

    A terminal gets a tqdm bar, 80 columns wide when the terminal reports no width (tqdm alone
    draws nothing there); anything else (a pipe, a log file) a line at every tenth of the way
    once the run has taken ``quiet_for_s`` of wall time, so a log shows a long run is alive and a
    short one stays one line. ``enabled=False`` (``-q``) prints nothing. A context manager.
    """

    def __init__(self, total: float, desc: str, unit: str = "sim s", enabled: bool = True, stream=None,
                 quiet_for_s: float = 2.0, wall_clock=monotonic_s) -> None:
        self.total = float(total)
        self.desc = desc
        self.unit = unit
        self.stream = sys.stderr if stream is None else stream
        self.enabled = enabled and self.total > 0.0
        self.done = 0.0  # where the run got to (what an `Interrupted` message reports)
        self._bar = None
        self._next_tenth = 1
        self._wall = wall_clock
        self._lines_from = wall_clock() + quiet_for_s
        if self.enabled and _isatty(self.stream):
            from tqdm import tqdm

            size = shutil.get_terminal_size((0, 0))
            try:
                size = os.get_terminal_size(self.stream.fileno())
            except (OSError, ValueError, AttributeError):
                pass
            # A terminal that reports 0 x 0 (a bare pty, some CI shells): tqdm would draw nothing
            # (no columns, and a bar below row 0 counts as hidden), so give it a standard size.
            self._bar = tqdm(total=self.total, unit=unit, desc=desc, file=self.stream,
                             ncols=size.columns if size.columns > 0 else DEFAULT_BAR_WIDTH,
                             nrows=size.lines if size.lines > 0 else DEFAULT_BAR_ROWS,
                             bar_format="{l_bar}{bar}| {n:.1f}/{total:g} " + unit + " [{elapsed}<{remaining}]")

    def update(self, done: float) -> None:
        """The run is at ``done`` (same unit as ``total``), clamped to [0, total]."""
        done = min(max(float(done), 0.0), self.total)
        self.done = done
        if not self.enabled:
            return
        if self._bar is not None:
            self._bar.update(done - self._bar.n)  # redraws at most every 0.1 s (tqdm's mininterval)
            return
        tenth = min(10, int(10.0 * done / self.total + 1e-9))
        if tenth < self._next_tenth:
            return
        self._next_tenth = tenth + 1
        if self._wall() < self._lines_from:
            return
        digits = 0 if self.total >= 10.0 else 1
        print(f"{self.desc}: {10 * tenth:3d} % ({done:.{digits}f}/{self.total:.{digits}f} {self.unit})",
              file=self.stream, flush=True)

    def close(self) -> None:
        if self._bar is not None:
            self._bar.close()
            self._bar = None

    def __enter__(self) -> Progress:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def _isatty(stream) -> bool:
    try:
        return bool(stream.isatty())
    except (AttributeError, ValueError):
        return False
