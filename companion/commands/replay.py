"""`chase replay RUN`: a recorded flight through estimation + planner again, and the differences."""

from __future__ import annotations

import argparse
import json
import math

from companion.commands.conventions import finite_seconds
from companion.errors import UsageError


def register(sub) -> None:
    p = sub.add_parser(
        "replay",
        help="push a run's flight.tlog through estimation + planner and compare with its cycles.csv",
        description="Replay a `chase run` folder (flight.tlog, cycles.csv, config.yaml): the recorded vehicle and car "
        "messages go through fresh filters and the planner with the run's config, at the recorded planning times. "
        "Prints plan status mismatches and the prediction, setpoint and initial-state differences.",
    )
    p.add_argument("run", metavar="RUN", help="run folder (runs/<timestamp>)")
    p.add_argument("--tlog-offset", type=finite_seconds, default=None, metavar="S",
                   help="tlog stamp minus run clock, seconds (default: summary.json's tlog_epoch_s, else estimated)")
    p.add_argument("--json", action="store_true", help="print the report as one JSON object")
    p.add_argument("--fail-on-mismatch", action="store_true", help="exit 1 when any plan status differs")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from companion.control import jsonable
    from companion.replay import format_report, replay_run

    if args.tlog_offset is not None and not math.isfinite(args.tlog_offset):
        raise UsageError(f"--tlog-offset must be a finite number of seconds, got {args.tlog_offset}")
    report = replay_run(args.run, tlog_offset_s=args.tlog_offset)
    if args.json:
        print(json.dumps(jsonable(report.as_dict()), sort_keys=True))
    else:
        print(format_report(report))
    return 1 if args.fail_on_mismatch and report.status_mismatches else 0
