"""The flight service does not load the simulator (issue 10: "the flight service must not load the simulator")."""

import subprocess
import sys

# What `chase run` imports on its way to flying (companion/commands/run.py::_run and what it opens).
RUN_PATH = ("companion.cli", "companion.commands.run", "companion.app", "companion.clock", "companion.loop",
            "companion.run_summary", "companion.runlog", "companion.control", "link.mavlink_autopilot",
            "link.target_sources")


def _sitl_mock_modules_after(code: str) -> str:
    probe = code + "\nprint(','.join(sorted(m for m in sys.modules if m == 'sitl_mock' or m.startswith('sitl_mock.'))))\n"
    out = subprocess.run([sys.executable, "-c", "import sys\n" + probe], capture_output=True, text=True, timeout=60,
                         check=True)
    return out.stdout.strip().splitlines()[-1] if out.stdout.strip() else ""


def test_the_chase_run_path_imports_no_sitl_mock_module():
    code = f"import importlib\nfor m in {RUN_PATH!r}:\n    importlib.import_module(m)\n"
    assert _sitl_mock_modules_after(code) == "", "chase run loads the simulator"


def test_building_the_command_line_for_chase_run_imports_no_sitl_mock_module():
    # `chase run` parses its arguments with the whole parser: every subcommand registers its options.
    code = "from companion import cli\ncli.build_parser().parse_args(['run'])\n"
    assert _sitl_mock_modules_after(code) == "", "the parser loads the simulator"


def test_the_cli_offers_exactly_sitl_mocks_names():
    from companion import sim_catalog
    from sitl_mock.link_faults import PROFILES
    from sitl_mock.params import QUAD_PRESETS
    from sitl_mock.scenarios import SCENARIO_NAMES
    from sitl_mock.worlds import DEFAULT_WORLD, WORLD_NAMES

    assert sim_catalog.SCENARIO_NAMES == tuple(SCENARIO_NAMES)
    assert sim_catalog.QUAD_PRESET_NAMES == tuple(QUAD_PRESETS)
    assert sim_catalog.FAULT_PROFILE_NAMES == tuple(PROFILES)
    assert sim_catalog.WORLD_NAMES == tuple(WORLD_NAMES) and sim_catalog.DEFAULT_WORLD == DEFAULT_WORLD
