"""Named simulated worlds: how real the mock's vehicle, estimate, link and air are (issue 11).

A world is everything about the simulation that is not the scenario (the car) or the airframe:

* ``stock`` (the default): each autopilot flavour at its upstream tuning (PX4 offboard's
  PositionControl at the MPC_* defaults; ArduCopter GUIDED's shaped controller), flying on an
  EKF-like estimate (`sitl_mock.estimate`: ``mocap`` indoors, ``rtk`` outdoors), a companion
  link with a few milliseconds of latency and jitter (a UART/USB link on the vehicle), and, in
  the outdoor scenarios, a mean wind with Dryden-like gusts.
* ``stiff``: the world every figure was measured in before issue 11: the stiff PX4-like cascade
  for both flavours, the truth as the estimate, an ideal link, still air.

`resolve` turns a world name and a scenario's environment (``"indoor"`` / ``"outdoor"``) into the
concrete `WorldSetup`. Gusts and estimate noise are seeded from the run's seed.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from types import MappingProxyType

import numpy as np

from sitl_mock.estimate import ESTIMATE_PRESETS
from sitl_mock.link_faults import FaultProfile

WORLD_NAMES = ("stock", "stiff")
DEFAULT_WORLD = "stock"
ENVIRONMENTS = ("indoor", "outdoor")


class WorldPresetError(ValueError):
    """An unknown world or environment name."""


@dataclass(frozen=True)
class WindModel:
    """Mean wind plus first-order (Ornstein-Uhlenbeck) gusts per axis: a "Dryden-lite".

    Dryden's longitudinal gust spectrum is first order with time constant L_u / V; at 5-10 m
    above ground MIL-F-8785C gives L_u ~ 35 m and, for a 20 ft wind W20,
    sigma_w = 0.1 W20, sigma_u ~ 2 sigma_w. The defaults are W20 = 4 m/s with L_u / V ~ 3 s.

    Attributes
    ----------
    mean_m_s : mean horizontal wind speed [m/s]; its direction is drawn from the run's seed.
    gust_xy_m_s, gust_z_m_s : gust standard deviation per horizontal axis / vertically [m/s].
    gust_tau_s : gust correlation time [s].
    """

    mean_m_s: float = 4.0
    gust_xy_m_s: float = 0.8
    gust_z_m_s: float = 0.4
    gust_tau_s: float = 3.0

    def mean_ned_m_s(self, seed: int) -> np.ndarray:
        """The mean wind vector [m/s NED] for ``seed`` (direction uniform, from the seed alone)."""
        heading = float(np.random.default_rng([int(seed), 23]).uniform(0.0, 2.0 * math.pi))
        return np.array([self.mean_m_s * math.cos(heading), self.mean_m_s * math.sin(heading), 0.0])


@dataclass(frozen=True)
class WorldPreset:
    """One named world (module docstring).

    Attributes
    ----------
    name : ``stock`` or ``stiff``.
    tuning : position-controller tuning (``sitl_mock.params.TUNINGS``).
    estimate_indoor, estimate_outdoor : estimate preset per environment (`sitl_mock.estimate`).
    link : latency/jitter of the vehicle link, each direction (combined with any fault profile,
        the worse of each field winning).
    wind_outdoor : wind in the outdoor scenarios (None: still air); indoors is always still.
    """

    name: str
    tuning: str
    estimate_indoor: str
    estimate_outdoor: str
    link: FaultProfile
    wind_outdoor: WindModel | None


WORLDS: Mapping[str, WorldPreset] = MappingProxyType({
    # A companion on the vehicle talks to the autopilot over a UART (921600 baud) or USB: a
    # 280-byte MAVLink frame takes ~3 ms on the wire, and the autopilot's serial task adds ~1 ms.
    "stock": WorldPreset("stock", tuning="stock", estimate_indoor="mocap", estimate_outdoor="rtk",
                         link=FaultProfile(latency_s=0.003, jitter_s=0.001, in_order=True), wind_outdoor=WindModel()),
    "stiff": WorldPreset("stiff", tuning="stiff", estimate_indoor="truth", estimate_outdoor="truth",
                         link=FaultProfile(), wind_outdoor=None),
})


@dataclass(frozen=True)
class WorldSetup:
    """A world resolved for one environment: what the vehicle and the link get."""

    world: str
    environment: str
    tuning: str
    estimate: str
    link: FaultProfile
    wind_ned_m_s: np.ndarray
    gust_xy_m_s: float
    gust_z_m_s: float
    gust_tau_s: float

    def describe(self) -> str:
        """One line naming what is simulated (the runs print and record it)."""
        wind = "still air"
        if self.gust_xy_m_s > 0.0 or float(np.linalg.norm(self.wind_ned_m_s)) > 0.0:
            wind = (f"wind {np.linalg.norm(self.wind_ned_m_s):.1f} m/s, gusts {self.gust_xy_m_s:g} m/s "
                    f"(tau {self.gust_tau_s:g} s)")
        link = "ideal link" if self.link.is_clean else (
            f"link {1e3 * self.link.latency_s:g}+-{1e3 * self.link.jitter_s:g} ms")
        return f"world {self.world}: {self.tuning} tuning, {self.estimate} estimate, {link}, {wind}"


def world_preset(name: str) -> WorldPreset:
    try:
        return WORLDS[name]
    except KeyError:
        raise WorldPresetError(f"unknown world {name!r}; known: {', '.join(WORLDS)}") from None


def resolve(world: str, environment: str = "indoor", seed: int = 0) -> WorldSetup:
    """The `WorldSetup` of ``world`` in ``environment`` for the run seeded ``seed``."""
    w = world_preset(world)
    if environment not in ENVIRONMENTS:
        raise WorldPresetError(f"unknown environment {environment!r}; known: {', '.join(ENVIRONMENTS)}")
    outdoor = environment == "outdoor"
    estimate = w.estimate_outdoor if outdoor else w.estimate_indoor
    if estimate not in ESTIMATE_PRESETS:
        raise WorldPresetError(f"world {world!r} names an unknown estimate {estimate!r}")
    wind = w.wind_outdoor if outdoor else None
    if wind is None:
        return WorldSetup(w.name, environment, w.tuning, estimate, w.link, np.zeros(3), 0.0, 0.0, 2.0)
    return WorldSetup(w.name, environment, w.tuning, estimate, w.link, wind.mean_ned_m_s(seed),
                      wind.gust_xy_m_s, wind.gust_z_m_s, wind.gust_tau_s)


def make_vehicle(setup: WorldSetup, params, seed: int = 0, flavour: str = "px4", physics_dt_s: float = 0.002):
    """A `sitl_mock.vehicle.VehicleSim` for ``params`` (a ``QuadParams``) in ``setup``'s world."""
    from sitl_mock.vehicle import VehicleSim

    return VehicleSim(params, seed=seed, flavour=flavour, tuning=setup.tuning, estimate=setup.estimate,
                      wind_ned_m_s=setup.wind_ned_m_s, gust_std_m_s=setup.gust_xy_m_s,
                      gust_std_z_m_s=setup.gust_z_m_s, gust_tau_s=setup.gust_tau_s, physics_dt_s=physics_dt_s)
