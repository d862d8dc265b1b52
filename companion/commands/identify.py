"""`chase identify RUN`: the autopilot's per-axis closed-loop response from a run's log, as config."""

from __future__ import annotations

import argparse
import sys

from companion.commands.conventions import nonnegative_seconds


def register(sub) -> None:
    p = sub.add_parser(
        "identify",
        help="fit the autopilot's per-axis response (first/second order + delay) from a run's cycles.csv",
        description="Fit, per axis, how the vehicle's acceleration (the derivative of the logged vehicle estimate's "
        "velocity) answers the commanded one (the setpoints' acceleration feed-forward) over the run's chasing "
        "rows: a first-order lag and a second-order loop, each behind a pure delay. Prints the fits as comments "
        "and the horizontal ones as planner.model YAML (pitch from x East, roll from y North) to paste into "
        "chase.yaml. Works on `chase run` and `chase sim --transport mavlink --out` folders.",
    )
    p.add_argument("run", metavar="RUN", help="run folder (with cycles.csv) or a cycles.csv")
    p.add_argument("--skip", type=nonnegative_seconds, default=2.0, metavar="S",
                   help="seconds of the chase's start left out (default 2)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from companion.identify import config_yaml, identify_run

    if not args.quiet:
        print(f"fitting {args.run} ...", file=sys.stderr, flush=True)
    print(config_yaml(identify_run(args.run, args.skip), args.run), end="")
    return 0
