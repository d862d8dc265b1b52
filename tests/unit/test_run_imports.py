"""The flight service does not load the simulator (issue 10: "the flight service must not load the simulator")."""

import subprocess
import sys

# What `chase run` imports on its way to flying (companion/commands/run.py::_run and what it opens).
RUN_PATH = ("companion.cli", "companion.commands.run", "companion.app", "companion.clock", "companion.loop",
            "companion.run_summary", "companion.runlog", "companion.control", "link.mavlink_autopilot",
            "link.target_sources")


def test_the_chase_run_path_imports_no_sitl_mock_module():
    code = ("import importlib, sys\n"
            f"for m in {RUN_PATH!r}:\n"
            "    importlib.import_module(m)\n"
            "print(','.join(sorted(m for m in sys.modules if m == 'sitl_mock' or m.startswith('sitl_mock.'))))\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60, check=True)
    assert out.stdout.strip() == "", f"chase run loads the simulator: {out.stdout.strip()}"
