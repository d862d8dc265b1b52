"""``planner.controller``: which controller turns the car estimate into setpoints.

Every controller has the `planner.planner.Planner` interface the loop uses (``update_car``,
``plan(t_s, x, approach)`` -> `PlanResult`, ``restart``, ``hold``), so the loop builds one with
`make_controller` and never asks which. Flight configs choose ``mpc`` or ``follow``
(`planner.config.CONTROLLERS`); the bench's baselines are built by `make_baseline`, which the
flight path never calls.
"""

from __future__ import annotations

import dataclasses

from planner.baseline_models import ArduPilotFollowModel, Px4FollowMeModel
from planner.config import BENCH_ONLY_CONTROLLERS, CONTROLLERS, PlannerConfig, is_controller
from planner.errors import PlanningError
from planner.follow import FollowController, SetpointPlanner
from planner.mpc import DEFAULT_KKT_SOLVER
from planner.oracle import Future, make_oracle
from planner.planner import Planner

BASELINES = CONTROLLERS + BENCH_ONLY_CONTROLLERS  # the bench's controller column, MPC first


def make_controller(cfg: PlannerConfig, kkt_solver: str = DEFAULT_KKT_SOLVER) -> Planner | SetpointPlanner:
    """The flight controller ``cfg.controller`` names (``mpc`` or ``follow``)."""
    if cfg.controller == "mpc":
        return Planner(cfg, kkt_solver=kkt_solver)
    if cfg.controller == "follow":
        return FollowController(cfg)
    if cfg.controller in BENCH_ONLY_CONTROLLERS:
        raise PlanningError(f"planner.controller: {cfg.controller!r} is a simulation-only baseline "
                            f"(chase bench --part baselines); expected one of {', '.join(CONTROLLERS)}")
    raise PlanningError(f"planner.controller: unknown {cfg.controller!r} (choose from {', '.join(CONTROLLERS)})")


def make_baseline(name: str, cfg: PlannerConfig, future: Future | None = None) -> Planner | SetpointPlanner:
    """Any controller of the bench's table; ``oracle`` needs the car's true ``future``."""
    if is_controller(name):
        return make_controller(dataclasses.replace(cfg, controller=name))
    if name == "px4-like":
        return Px4FollowMeModel(cfg)
    if name == "ardupilot-like":
        return ArduPilotFollowModel(cfg)
    if name == "oracle":
        if future is None:
            raise PlanningError("the oracle needs the car's true future (simulation only)")
        return make_oracle(cfg, future)
    raise PlanningError(f"unknown baseline {name!r} (choose from {', '.join(BASELINES)})")

