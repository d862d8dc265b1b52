"""`chase mock` starts without the companion's loop, planner solver or config (issue 10: every e2e
test starts one or more mocks, and the loop's imports cost ~0.4-0.7 s of CPU before the first heartbeat)."""

import subprocess
import sys

# What a `chase mock` start imports: its parser, the world it builds and the line it prints for `chase run`.
CODE = """
import sys
from companion import cli
args = cli.parse_args(["mock", "--autopilot", "px4", "--duration", "1"])
import sitl_mock.realtime, sitl_mock.world
from sitl_mock.scenarios import make_scenario
from companion.commands.mock import car_overrides
lines = car_overrides(make_scenario("circle", seed=0))
heavy = ("companion.sim", "companion.loop", "companion.app", "companion.config", "planner.mpc", "piqp", "yaml")
print(",".join(sorted(m for m in sys.modules if m in heavy)))
"""


def test_a_mock_start_loads_neither_the_loop_nor_the_config():
    out = subprocess.run([sys.executable, "-c", CODE], capture_output=True, text=True, timeout=60, check=True)
    assert out.stdout.strip() == "", f"chase mock loads {out.stdout.strip()}"
