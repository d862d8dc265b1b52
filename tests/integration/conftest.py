"""Lock-step MAVLink flights shared by several integration modules, each flown once per session.

A flight is deterministic (seeded, simulated time): tests that flew the same scenario, seed,
flavour and world each flew it again. Each fixture's users are one xdist group (their marks say
which), so a flight is flown on one worker, once. Users must not change what they get: a test
that needs to change a run folder copies it first.
"""

from __future__ import annotations

import pytest

from shared_flights import CIRCLE_S, RANDOM_S


@pytest.fixture(scope="session")
def circle_px4_run(tmp_path_factory):
    """(run, run folder) of ``CIRCLE_S`` of chase of the circle, PX4 flavour, seed 0, stock world."""
    from companion.config import ChaseConfig
    from companion.mavlink_sim import MavlinkSimOptions, run_mavlink
    from sitl_mock.scenarios import make_scenario

    folder = tmp_path_factory.mktemp("circle_px4") / "run"
    run = run_mavlink(ChaseConfig(), make_scenario("circle", seed=0), MavlinkSimOptions(duration_s=CIRCLE_S, seed=0),
                      out_dir=folder)
    return run, folder


@pytest.fixture(scope="session")
def random_px4_run(tmp_path_factory):
    """(run, run folder) of ``RANDOM_S`` of chase of the random car, PX4 flavour, seed 0, stock world."""
    from companion.config import ChaseConfig
    from companion.mavlink_sim import MavlinkSimOptions, run_mavlink
    from sitl_mock.scenarios import make_scenario

    folder = tmp_path_factory.mktemp("random_px4") / "run"
    run = run_mavlink(ChaseConfig(), make_scenario("random", seed=0), MavlinkSimOptions(duration_s=RANDOM_S),
                      out_dir=folder)
    return run, folder
