"""The simulator's names the CLI offers as choices, without loading the simulator.

`chase run` builds the whole command line (every subcommand's options), and ``chase sim`` /
``chase mock`` name sitl_mock's scenarios, airframes and link-fault profiles: read from sitl_mock
that would load it into the flight service (issue 10). The names are kept here; a unit test
(tests/unit/test_run_imports.py) checks they are exactly sitl_mock's.
"""

SCENARIO_NAMES = ("circle", "random", "rc-driver", "figure8", "outdoor")  # sitl_mock.scenarios.SCENARIO_NAMES
QUAD_PRESET_NAMES = ("px4", "crazyflie", "arducopter-sitl")  # sitl_mock.params.QUAD_PRESETS
FAULT_PROFILE_NAMES = ("clean", "rc-lab", "lossy", "outage")  # sitl_mock.link_faults.PROFILES
WORLD_NAMES = ("stock", "stiff")  # sitl_mock.worlds.WORLD_NAMES
DEFAULT_WORLD = "stock"  # sitl_mock.worlds.DEFAULT_WORLD
