"""`chase --help` and every `chase COMMAND --help` start without the heavy libraries (issue 10:
filterpy's import pulled scipy.stats into every CLI start). Which modules load is checked, not
how long they take: a fresh interpreter, as a user's shell starts one."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]

# Each is needed by some subcommands only; none is needed to print help.
HEAVY = ("scipy", "filterpy", "piqp", "osqp", "pymavlink", "mavsdk", "matplotlib", "tqdm", "pymap3d", "hypothesis")

SCRIPT = """
import contextlib, io, json, sys
from companion.cli import build_parser, main
commands = list(build_parser()._subparsers._group_actions[0].choices)
loaded = {}
for argv in [["--help"]] + [[c, "--help"] for c in commands]:
    with contextlib.redirect_stdout(io.StringIO()):
        code = main(argv)
    loaded[" ".join(argv)] = (code, sorted({m.split(".")[0] for m in sys.modules}))
print(json.dumps(loaded))
"""


def test_help_of_chase_and_of_every_command_loads_none_of_the_heavy_libraries():
    res = subprocess.run([sys.executable, "-c", SCRIPT], capture_output=True, text=True, cwd=ROOT, timeout=60)
    assert res.returncode == 0, res.stderr
    loaded = json.loads(res.stdout)
    assert len(loaded) >= 10 and "sim --help" in loaded and "run --help" in loaded  # every command was asked
    for argv, (code, modules) in loaded.items():
        assert code == 0, argv
        assert not set(HEAVY) & set(modules), f"chase {argv} imported {sorted(set(HEAVY) & set(modules))}"


def test_the_listing_of_chase_help_is_the_commands_own_names_and_help_in_order():
    import argparse

    from companion import cli

    action = next(a for a in cli.build_parser()._actions if isinstance(a, argparse._SubParsersAction))
    full = [(c.dest, c.help) for c in action._choices_actions]
    assert full == [(name, help_text) for name, _, help_text in cli.COMMANDS]
    assert {module for _, module, _ in cli.COMMANDS} == set(cli.COMMAND_MODULES)


def test_chase_help_imports_no_command_module_and_not_numpy():
    code = ("import contextlib, io, sys\nfrom companion.cli import main\n"
            "with contextlib.redirect_stdout(io.StringIO()):\n    main(['--help'])\n"
            "print(','.join(sorted(m for m in sys.modules if m == 'numpy' or m.startswith('companion.commands.'))))\n")
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT, timeout=60)
    assert res.returncode == 0, res.stderr
    assert res.stdout.strip() == "companion.commands.conventions"


def test_a_command_is_parsed_by_its_own_module_when_the_others_are_only_listed():
    from companion import cli

    args = cli.parse_args(["-v", "sim", "--scenario", "circle", "-v", "--seed", "3"])
    assert args.command == "sim" and args.seed == 3 and args.verbose == 2 and args.quiet == 0
    assert cli.command_named(["-vv", "--quiet", "offset", "1", "2", "3"]) == "offset"
    assert cli.command_named(["--help"]) is None


SERVICE_ONLY = """
import json, sys
from companion.cli import main
code = main(["chase", "--socket", sys.argv[1]])
print(json.dumps([code, sorted({m.split(".")[0] for m in sys.modules})]))
"""


def test_a_command_for_the_service_checks_its_input_without_loading_mavlink(tmp_path):
    # The operator commands parse the connection strings before a socket opens (link.connection_strings);
    # that used to import the whole MAVLink stack (pymavlink's dialects) into every `chase chase`.
    folder = tmp_path / "ctl"
    folder.mkdir(mode=0o700)
    res = subprocess.run([sys.executable, "-c", SERVICE_ONLY, str(folder / "none.sock")], capture_output=True, text=True,
                         cwd=ROOT, timeout=60)
    code, modules = json.loads(res.stdout)
    assert code == 1 and "needs a running `chase run` service" in res.stderr  # no service: a clear error
    assert "pymavlink" not in modules and "mavsdk" not in modules
