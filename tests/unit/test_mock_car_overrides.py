"""`chase mock` prints the --set options that tell `chase run` the car as `chase sim` tells its companion (issue 9)."""

import pytest

from companion.commands.mock import car_overrides
from companion.config import load_config
from companion.mavlink_sim import sim_config
from companion.config import ChaseConfig
from sitl_mock.scenarios import make_scenario


@pytest.mark.parametrize("name", ["circle", "random", "rc-driver"])
def test_the_printed_overrides_give_chase_run_what_chase_sim_knows_of_the_car(name):
    scenario = make_scenario(name, seed=0)
    sets = [s.removeprefix("--set ") for s in car_overrides(scenario)]
    run = load_config(None, sets)
    sim = sim_config(ChaseConfig(), scenario)
    assert run.estimation.car == sim.estimation.car
    assert run.planner.bounds == sim.planner.bounds
    assert run.estimation.car != ChaseConfig().estimation.car  # the defaults do not know it
