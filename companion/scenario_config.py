"""What the companion is told about a simulated scenario's car: its sensor's noise and its top speed.

`chase sim` configures its companion with these (`companion.sim.sim_config`) and `chase mock` prints
them as `chase run` options (`companion.commands.mock.car_overrides`). They live apart from
`companion.sim` so that a `chase mock` start does not load the loop, the planner and the run log to
print one line (issue 10: ~0.4-0.7 s of CPU per mock start, before its first heartbeat).
"""

from __future__ import annotations

import dataclasses
from typing import Any, Protocol

from estimation.config import CarFilterConfig
from planner.config import PlannerConfig


class ScenarioCar(Protocol):
    """What these functions read of a `sitl_mock.scenarios.Scenario`."""

    @property
    def car_speed_max_m_s(self) -> float: ...

    @property
    def measurement(self) -> Any: ...  # sitl_mock.car_sensor's noise: pos_noise_m, vel_noise_m_s, heading_noise_rad


def scenario_planner_config(cfg: PlannerConfig, scenario: ScenarioCar) -> PlannerConfig:
    """The planner's known car top speed (the paper's V-bar) from the scenario's."""
    bounds = dataclasses.replace(cfg.bounds, v_max_m_s=float(scenario.car_speed_max_m_s))
    return dataclasses.replace(cfg, bounds=bounds)


def scenario_filter_config(cfg: CarFilterConfig, scenario: ScenarioCar) -> CarFilterConfig:
    """The car filter told the sensor's noise, as a user configures it for their sensor.

    Zero-noise sensors get a small floor so the filter's covariance stays well conditioned.
    """
    m = scenario.measurement
    return dataclasses.replace(
        cfg,
        pos_sigma_m=max(m.pos_noise_m, 1e-3),
        vel_sigma_m_s=max(m.vel_noise_m_s, 1e-3),
        heading_sigma_rad=max(m.heading_noise_rad, 1e-3),
    )
