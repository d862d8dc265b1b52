"""``chase config``: print every key with its default, or check a config file.

``chase config --print-defaults`` writes YAML that ``chase config --check`` accepts as-is; the
units are in the key names, their meaning in docs/config.md. ``--check FILE`` loads the file
(with any ``--set`` overrides) exactly as ``chase run`` would, and exits 2 with the key path on
the first problem.
"""

from __future__ import annotations

import argparse
import sys

from companion.config import ChaseConfig, add_set_argument, dump_yaml, load_config
from companion.errors import UsageError

DEFAULTS_HEADER = (
    "chase configuration: every key with its default.\n"
    "Units are in the key names (_m, _s, _rad, _m_s); docs/config.md explains each key.\n"
    "Use: chase run --config chase.yaml [--set planner.mpc.horizon=30]"
)


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "config",
        help="print the default config or check a config file",
        description="Print every config key with its default, or check a YAML config file.",
    )
    what = parser.add_mutually_exclusive_group(required=True)
    what.add_argument("--print-defaults", action="store_true", help="print every key with its default (YAML)")
    what.add_argument("--check", metavar="FILE", help="load FILE as `chase run` would; exit 2 naming the bad key")
    add_set_argument(parser, "with --check: override one key, e.g. --set planner.mpc.horizon=30 (repeatable)")
    parser.add_argument("--dump", action="store_true", help="with --check: print the resulting config (YAML)")
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    if args.print_defaults:
        if args.overrides or args.dump:
            raise UsageError("--set and --dump go with --check, not --print-defaults")
        sys.stdout.write(dump_yaml(ChaseConfig(), header=DEFAULTS_HEADER))
        return 0
    cfg = load_config(args.check, args.overrides)
    if args.dump:
        sys.stdout.write(dump_yaml(cfg))
    else:
        print(f"{args.check}: ok")
    return 0
