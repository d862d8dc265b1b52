"""`chase sim --transport mavlink`: the real companion against sitl_mock, over UDP loopback, in lock-step.

The same `App` and `ChaseLoop` that fly a vehicle talk MAVLink through `link/` to a
`sitl_mock.world.MockWorld` on one `SimClock` whose ticker is ``world.step_to``: every sleep of
the companion (its loop, its command waits) advances simulated time and steps the mock, so a
run is deterministic and faster than real time. The flight is the operator's: wait for the
vehicle, arm, take off to the follow height, start the chase and chase for ``duration_s``; the
figures come from the mock's ground truth (`companion.metrics`, steady state from
``steady_after_s`` after the chase started), the per-cycle log from the companion's `RunLog`.
"""

from __future__ import annotations

import dataclasses
import socket
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

from companion.app import App
from companion.clock import SimClock, wall_timer_s
from companion.config import ChaseConfig
from companion.cycle_record import CYCLE_COLUMNS
from companion.notify import Notifier
from companion.runlog import RunLog
from companion.sim import CONNECT_TIMEOUT_S, TAKEOFF_TIMEOUT_S, SimRun, fly_chase, finished_run, parked, sim_config, truth_fn  # noqa: F401
from sitl_mock.docking import RoofPlatform
from sitl_mock.scenarios import Scenario
from sitl_mock.world import MockWorld

MavlinkSimRun = SimRun  # one result type for both transports


@dataclass(frozen=True)
class MavlinkSimOptions:
    """One lock-step MAVLink flight: ``duration_s`` of chase (simulated s) after take-off."""

    duration_s: float = 60.0
    seed: int = 0
    autopilot: str = "px4"
    quad: str = "px4"
    steady_after_s: float = 10.0
    faults: str = "clean"
    tick_s: float = 0.005
    world: str = "stock"  # sitl_mock.worlds: stock | stiff
    tuning: str | None = None  # the mock's position controller (sitl_mock.params.TUNINGS); None: the world's
    platform: RoofPlatform | None = None  # a landing platform on the car's roof (sitl_mock.docking)
    truth_period_s: float = 0.02  # the truth's sampling for the metrics, as in process (0: every tick; issue 10)


def free_udp_port() -> int:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]
    finally:
        s.close()


def run_mavlink(cfg: ChaseConfig, scenario: Scenario, opts: MavlinkSimOptions = MavlinkSimOptions(),
                out_dir: str | Path | None = None, progress: Callable[[float], None] | None = None,
                before_chase: Callable[[App, MockWorld], None] | None = None,
                during_chase: Callable[[App, MockWorld], bool] | None = None) -> MavlinkSimRun:
    """Fly ``scenario`` through MAVLink against the mock (module docstring).

    Parameters
    ----------
    cfg : ChaseConfig
        Used as given except `sim_config`'s changes and the link's connection string.
    out_dir : path, optional
        Run folder (cycles.csv, config.yaml, flight.tlog); None keeps the rows in memory only.
    progress : callable, optional
        Called with the chase time (s) every planning step.
    before_chase, during_chase : callable, optional
        Test hooks: called before the chase starts / every cycle of it (True ends it early).
        A hook may call ``app.request_stop()``: the chase then ends as ``service.on_sigterm`` says.
    """
    wall0 = wall_timer_s()
    port = free_udp_port()
    cfg = sim_config(cfg, scenario)
    cfg = dataclasses.replace(cfg, link=dataclasses.replace(cfg.link, connect=f"udpin:127.0.0.1:{port}",
                                                            target="", autopilot=opts.autopilot))
    scenario, car = parked(scenario)
    clock = SimClock(tick_s=opts.tick_s)
    world = MockWorld(autopilot=opts.autopilot, scenario=scenario, seed=opts.seed, quad=opts.quad,
                      faults=opts.faults, vehicle_endpoint=f"udpout:127.0.0.1:{port}", tick_s=opts.tick_s,
                      world=opts.world, tuning=opts.tuning, platform=opts.platform, truth_period_s=opts.truth_period_s)
    runlog = None
    rows: list[dict] = []
    try:
        if out_dir is not None:
            runlog = RunLog(out_dir, CYCLE_COLUMNS, now_s=clock.now, flush_interval_s=cfg.log.flush_interval_s)
            runlog.write_config(cfg)
        clock.add_ticker(world.step_to)
        app = App.open(cfg, clock, runlog=runlog, notifier=Notifier(environ={}), truth=truth_fn(world, cfg.camera),
                       unix_time_s=1.7e9)
        try:
            flight = fly_chase(app, car, opts.duration_s, rows, progress,
                               before_chase=None if before_chase is None else (lambda a: before_chase(a, world)),
                               during_chase=None if during_chase is None else (lambda a: during_chase(a, world)))
        finally:
            app.close()
    finally:
        world.close()
    return finished_run(world, rows, flight, opts.steady_after_s, wall_timer_s() - wall0,
                        getattr(app.loop.planner, "offset", None))
