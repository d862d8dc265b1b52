"""`chase replay RUN`: a recorded flight through estimation + planner again, and the differences."""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

from companion.clock import monotonic_s
from companion.commands.conventions import Interrupted, Progress, finite_seconds
from companion.errors import UsageError

QUIET_FOR_S = 2.0  # wall time from the command's start before off-terminal progress lines appear
wall_clock = monotonic_s  # the progress's clock (tests give a simulated one)


def register(sub) -> None:
    p = sub.add_parser(
        "replay",
        help="push a run's flight.tlog through estimation + planner and compare with its cycles.csv",
        description="Replay a `chase run` folder (flight.tlog, cycles.csv, config.yaml): the recorded vehicle and car "
        "messages go through fresh filters and the planner with the run's config, at the recorded planning times. "
        "Prints plan status mismatches and the prediction, setpoint and initial-state differences. "
        "Shows its progress over the planning cycles on stderr (a bar on a terminal, a line per tenth "
        "otherwise once it has run a few seconds; none with -q); writes nothing.",
    )
    p.add_argument("run", metavar="RUN", help="run folder (runs/<timestamp>)")
    p.add_argument("--tlog-offset", type=finite_seconds, default=None, metavar="S",
                   help="tlog stamp minus run clock, seconds (default: summary.json's tlog_epoch_s, else estimated)")
    p.add_argument("--json", action="store_true", help="print the report as one JSON object")
    p.add_argument("--fail-on-mismatch", action="store_true", help="exit 1 when any plan status differs")
    p.set_defaults(func=run)


class _ReplayProgress:
    """`replay_run`'s ``progress(done, total)`` hook as a shared `Progress` bar over planning cycles.

    The total is known only once cycles.csv is read, so the bar starts at the first report; its
    quiet time counts from the command's start (reading the tlog is part of the wait).
    """

    def __init__(self, desc: str, enabled: bool, wall_clock) -> None:
        self.desc = desc
        self.enabled = enabled
        self._wall = wall_clock
        self._start = wall_clock()
        self.bar: Progress | None = None
        self.total = 0

    def __call__(self, done: int, total: int) -> None:
        if self.bar is None:
            self.total = total
            quiet = max(0.0, QUIET_FOR_S - (self._wall() - self._start))
            self.bar = Progress(total, self.desc, unit="cycles", enabled=self.enabled, quiet_for_s=quiet,
                                wall_clock=self._wall)
        self.bar.update(done)

    @property
    def done(self) -> int:
        return 0 if self.bar is None else int(self.bar.done)

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()


def run(args: argparse.Namespace) -> int:
    from companion.control import jsonable
    from companion.replay import format_report, replay_run

    if args.tlog_offset is not None and not math.isfinite(args.tlog_offset):
        raise UsageError(f"--tlog-offset must be a finite number of seconds, got {args.tlog_offset}")
    progress = _ReplayProgress(f"replay {Path(args.run).name}", enabled=not args.quiet, wall_clock=wall_clock)
    try:
        report = replay_run(args.run, tlog_offset_s=args.tlog_offset, progress=progress)
    except KeyboardInterrupt:
        where = (f"at planning cycle {progress.done} of {progress.total}" if progress.total
                 else "while reading the run")
        raise Interrupted(f"replay of {args.run} stopped {where}; nothing written (replay writes no files)") from None
    finally:
        progress.close()
    if args.json:
        print(json.dumps(jsonable(report.as_dict()), sort_keys=True))
    else:
        print(format_report(report))
    return 1 if args.fail_on_mismatch and report.status_mismatches else 0
