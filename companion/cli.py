"""The `chase` command line: one entry point, one module per subcommand.

Each module in `companion.commands` exposes ``register(subparsers)`` which adds its parser and
sets ``func`` (``func(args) -> int``). Exit codes: 0 ok, 1 runtime failure, 2 usage or config,
130 interrupted (Ctrl-C). ``-v``/``-q`` go before or after the subcommand (``chase sim -v``);
the conventions every subcommand shares are in `companion.commands.conventions`.
"""

from __future__ import annotations

import argparse
import importlib
import logging
import os
import sys
from typing import NoReturn

# One BLAS thread: the planner's matrices are tiny, and a thread pool spinning on them doubled the
# CPU of a lock-step run at no gain in wall time (a companion board has cores to spare for nothing).
# Must happen before numpy loads; an operator's own setting wins.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

from companion.commands.conventions import INTERRUPTED_EXIT_CODE, Interrupted
from companion.errors import ChaseError

# Subcommand modules, in the order `chase --help` lists them.
COMMAND_MODULES = (
    "companion.commands.run",
    "companion.commands.operator_cmds",
    "companion.commands.sim",
    "companion.commands.mock",
    "companion.commands.plot",
    "companion.commands.replay",
    "companion.commands.bench",
    "companion.commands.identify",
    "companion.commands.soak",
    "companion.commands.config_cmd",
)

_OPERATOR = "companion.commands.operator_cmds"
# Every command's module and one-line help, in COMMAND_MODULES' order: `chase --help` lists them from
# here without importing any command module (their imports are numpy, the config, the link: most of a
# start's time, issue 10: "`chase --help` <= 0.3 s"). The modules' own parsers give the same help
# (tests/unit/test_cli_startup.py compares them).
COMMANDS: tuple[tuple[str, str, str], ...] = (
    ("run", "companion.commands.run", "the companion service: connect, then chase when commanded (or at once with --auto)"),
    ("arm", _OPERATOR, "arm the vehicle"),
    ("disarm", _OPERATOR, "disarm the vehicle"),
    ("takeoff", _OPERATOR, "take off to --alt metres"),
    ("land", _OPERATOR, "land now"),
    ("hold", _OPERATOR, "hold position"),
    ("chase", _OPERATOR, "start chasing now (needs `chase run`)"),
    ("land-on-car", _OPERATOR, "land on the moving car (needs `chase run`)"),
    ("offset", _OPERATOR, "change the follow offset in flight (needs `chase run`)"),
    ("status", _OPERATOR, "one screen of vehicle and chase status"),
    ("sim", "companion.commands.sim", "fly a named car scenario in simulation (faster than real time)"),
    ("mock", "companion.commands.mock", "run the simulated vehicle and car as a MAVLink process (for MAVSDK, MAVProxy, QGC)"),
    ("plot", "companion.commands.plot", "draw the paper's figures from a run folder (top view, tracking distance, solve times)"),
    ("replay", "companion.commands.replay",
     "push a run's flight.tlog through estimation + planner and compare with its cycles.csv"),
    ("bench", "companion.commands.bench", "benchmarks: scenario table, planner timing vs horizon, simulation speed"),
    ("identify", "companion.commands.identify",
     "fit the autopilot's per-axis response (first/second order + delay) from a run's cycles.csv"),
    ("soak", "companion.commands.soak", "fly a long simulated session with random faults (lock-step), check the setpoint audit"),
    ("config", "companion.commands.config_cmd", "print the default config or check a config file"),
)

_log = logging.getLogger("companion")


class _Parser(argparse.ArgumentParser):
    """argparse with one-line errors and exit code 2."""

    def error(self, message: str) -> NoReturn:  # noqa: D401 - argparse API
        self.exit(2, f"chase: error: {message}\n")


def _version() -> str:
    from importlib.metadata import PackageNotFoundError, version

    try:
        v = version("chase")
    except PackageNotFoundError:  # run from a source tree that was never installed
        v = "unknown (not installed)"
    return f"chase {v} (Python {sys.version.split()[0]})"


class _VersionAction(argparse.Action):
    """``--version``: looked up only when asked (importlib.metadata costs ~0.1 s at every start)."""

    def __init__(self, option_strings, dest=argparse.SUPPRESS, default=argparse.SUPPRESS, help=None):
        super().__init__(option_strings, dest=dest, default=default, nargs=0,
                         help=help or "print chase's version and Python's, then exit")

    def __call__(self, parser, namespace, values, option_string=None):
        print(_version())  # on stdout, as argparse's own version action does
        parser.exit(0)


def _add_verbosity(parser: argparse.ArgumentParser, dest_prefix: str, default) -> None:
    parser.add_argument("-v", "--verbose", dest=f"{dest_prefix}verbose", action="count", default=default,
                        help="more log output (-vv for debug)")
    parser.add_argument("-q", "--quiet", dest=f"{dest_prefix}quiet", action="count", default=default,
                        help="errors only: no progress, no info lines (results still print)")


class _SubParsers(argparse._SubParsersAction):
    """Every subcommand also takes ``-v``/``-q`` (after its name, as users type them)."""

    def add_parser(self, name, **kwargs):
        parser = super().add_parser(name, **kwargs)
        _add_verbosity(parser, "sub_", argparse.SUPPRESS)
        return parser


def command_named(argv: list[str]) -> str | None:
    """The subcommand ``argv`` names: its first word that is not an option (chase's own options
    take no values), or None."""
    return next((a for a in argv if not a.startswith("-")), None)


def build_parser(argv: list[str] | None = None) -> argparse.ArgumentParser:
    """The parser of every command; given ``argv``, only the command it names is built in full
    (imported), the others are listed with their one-line help."""
    parser = _Parser(prog="chase", description="A multirotor that chases a ground vehicle (MAVLink companion).",
                     epilog="Exit codes: 0 ok, 1 runtime failure, 2 bad usage or config, 130 interrupted (Ctrl-C). "
                     "`chase COMMAND --help` for each command.")
    parser.add_argument("--version", action=_VersionAction)
    _add_verbosity(parser, "", 0)
    parser.register("action", "parsers", _SubParsers)
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    sub.required = True
    if argv is None:
        wanted = set(COMMAND_MODULES)
    else:
        named = command_named(argv)
        wanted = {module for name, module, _ in COMMANDS if name == named}
    registered: set[str] = set()
    for name, module, help_text in COMMANDS:
        if module in registered:
            continue
        if module in wanted:
            importlib.import_module(module).register(sub)
            registered.add(module)
        else:
            sub.add_parser(name, help=help_text)  # listed only: never parsed with (argv names another command)
    return parser


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    """Parsed arguments; ``verbose`` and ``quiet`` count the flags on both sides of the subcommand."""
    args = build_parser(sys.argv[1:] if argv is None else argv).parse_args(argv)
    args.verbose += getattr(args, "sub_verbose", 0)
    args.quiet += getattr(args, "sub_quiet", 0)
    if args.verbose and args.quiet:
        _Parser(prog="chase").error("-v and -q contradict each other: give one")
    return args


def main(argv: list[str] | None = None) -> int:
    try:
        args = parse_args(argv)
    except SystemExit as exc:  # --help, --version (0) or a usage error (2, its line already printed)
        return exc.code if isinstance(exc.code, int) else 2
    # The pure packages' errors, imported once a command runs (they bring numpy: not for --help).
    from estimation.types import EstimationError
    from link.ports import LinkError
    from planner.errors import PlanningError

    level = logging.ERROR if args.quiet else logging.WARNING - 10 * min(args.verbose, 2)
    logging.basicConfig(level=level, format="%(asctime)s %(name)s %(levelname)s: %(message)s")
    try:
        return int(args.func(args) or 0)
    except Interrupted as exc:
        print(f"chase: interrupted: {exc}", file=sys.stderr)
        return INTERRUPTED_EXIT_CODE
    except (ChaseError, LinkError) as exc:
        print(f"chase: error: {exc}", file=sys.stderr)
        return exc.exit_code
    except (PlanningError, EstimationError) as exc:
        # The pure packages reject bad configuration or input with these: a usage error.
        print(f"chase: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"chase: interrupted: {args.command} stopped before writing anything", file=sys.stderr)
        return INTERRUPTED_EXIT_CODE


if __name__ == "__main__":
    sys.exit(main())
