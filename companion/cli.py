"""The `chase` command line: one entry point, one module per subcommand.

Each module in `companion.commands` exposes ``register(subparsers)`` which adds its parser and
sets ``func`` (``func(args) -> int``). Exit codes: 0 ok, 1 runtime failure, 2 usage or config.
"""

from __future__ import annotations

import argparse
import importlib
import logging
import os
import sys

# One BLAS thread: the planner's matrices are tiny, and a thread pool spinning on them doubled the
# CPU of a lock-step run at no gain in wall time (a companion board has cores to spare for nothing).
# Must happen before numpy loads; an operator's own setting wins.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

from companion.errors import ChaseError
from estimation.types import EstimationError
from link.ports import LinkError
from planner.errors import PlanningError

# Subcommand modules, in the order `chase --help` lists them.
COMMAND_MODULES = (
    "companion.commands.run",
    "companion.commands.operator_cmds",
    "companion.commands.sim",
    "companion.commands.mock",
    "companion.commands.plot",
    "companion.commands.replay",
    "companion.commands.bench",
    "companion.commands.soak",
    "companion.commands.config_cmd",
)

_log = logging.getLogger("companion")


class _Parser(argparse.ArgumentParser):
    """argparse with one-line errors and exit code 2."""

    def error(self, message: str) -> None:  # noqa: D401 - argparse API
        self.exit(2, f"chase: error: {message}\n")


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="chase", description="A multirotor that chases a ground vehicle (MAVLink companion).")
    parser.add_argument("-v", "--verbose", action="count", default=0, help="more log output (-vv for debug)")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    sub.required = True
    for name in COMMAND_MODULES:
        importlib.import_module(name).register(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    logging.basicConfig(
        level=logging.WARNING - 10 * min(args.verbose, 2),
        format="%(asctime)s %(name)s %(levelname)s: %(message)s",
    )
    try:
        return int(args.func(args) or 0)
    except (ChaseError, LinkError) as exc:
        print(f"chase: error: {exc}", file=sys.stderr)
        return exc.exit_code
    except (PlanningError, EstimationError) as exc:
        # The pure packages reject bad configuration or input with these: a usage error.
        print(f"chase: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("chase: interrupted", file=sys.stderr)
        return 1


if __name__ == "__main__":
    sys.exit(main())
