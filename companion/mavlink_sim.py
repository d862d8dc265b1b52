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
import math
import socket
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np

from companion.app import App
from companion.camera import CameraConfig, pointing_error_rad
from companion.clock import SimClock
from companion.config import ChaseConfig
from companion.loop import CYCLE_COLUMNS, Truth
from companion.metrics import (OffsetFrameSummary, PointingSummary, TrackingSummary, offset_frame_summary,
                               offset_target_xy, pointing_summary, summary_from_rows)
from companion.notify import Notifier
from companion.runlog import RunLog
from companion.sim import lockstep_config, scenario_filter_config, scenario_planner_config
from link.frames import ned_to_enu
from sitl_mock.car import ParkedCar
from sitl_mock.scenarios import Scenario
from sitl_mock.world import MockWorld

CONNECT_TIMEOUT_S = 20.0  # simulated seconds
TAKEOFF_TIMEOUT_S = 30.0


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


@dataclass
class MavlinkSimRun:
    """A finished flight: the loop's rows, the mock's truth from the chase start, the summary."""

    rows: list[dict]
    truth_t_s: np.ndarray
    truth_quad_xy: np.ndarray
    truth_car_xy: np.ndarray
    summary: TrackingSummary
    chase_start_s: float
    wall_s: float
    stats: object
    final_state: str
    pointing: PointingSummary | None = None  # with camera.gimbal: the camera's pointing error
    offset_frame: OffsetFrameSummary | None = None  # with a car-frame offset: its heading's error x lever


def sim_config(cfg: ChaseConfig, scenario: Scenario) -> ChaseConfig:
    """The config a lock-step run uses: the scenario's car speed and sensor noise, no wall-clock budget."""
    planner = lockstep_config(scenario_planner_config(cfg.planner, scenario))
    estimation = dataclasses.replace(cfg.estimation, car=scenario_filter_config(cfg.estimation.car, scenario))
    return dataclasses.replace(cfg, planner=planner, estimation=estimation)


def _free_udp_port() -> int:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]
    finally:
        s.close()


def _truth_fn(world: MockWorld, camera: CameraConfig | None = None) -> Callable[[float], Truth]:
    def truth(t_s: float) -> Truth:
        car = world.scenario.car.state(t_s)
        vehicle = world.vehicle.truth()
        quad = ned_to_enu(vehicle.p_ned_m)
        pointing = math.nan
        if camera is not None and camera.gimbal:
            # The mock gimbal's true axis on the true vehicle, to the true car (companion.camera).
            axis = ned_to_enu(np.array(world.autopilot.gimbal.camera_axis_ned(vehicle.yaw_rad)))
            target = np.array([car.p_enu_m[0], car.p_enu_m[1], camera.target_height_m])
            pointing = math.degrees(pointing_error_rad(axis, quad, target))
        return Truth(quad_p_m=quad, car_p_m=np.asarray(car.p_enu_m, dtype=float),
                     car_v_m_s=np.asarray(car.v_enu_m_s, dtype=float), pointing_err_deg=pointing)
    return truth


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
    wall0 = time.perf_counter()
    port = _free_udp_port()
    cfg = sim_config(cfg, scenario)
    cfg = dataclasses.replace(cfg, link=dataclasses.replace(cfg.link, connect=f"udpin:127.0.0.1:{port}",
                                                            target="", autopilot=opts.autopilot))
    # The car waits, parked, until the chase starts (as a real one waits for the drone to be up).
    parked = ParkedCar(scenario.car)
    scenario = dataclasses.replace(scenario, car=parked)
    clock = SimClock(tick_s=opts.tick_s)
    world = MockWorld(autopilot=opts.autopilot, scenario=scenario, seed=opts.seed, quad=opts.quad,
                      faults=opts.faults, vehicle_endpoint=f"udpout:127.0.0.1:{port}", tick_s=opts.tick_s)
    runlog = None
    rows: list[dict] = []
    try:
        if out_dir is not None:
            runlog = RunLog(out_dir, CYCLE_COLUMNS, now_s=clock.now, flush_interval_s=cfg.log.flush_interval_s)
            runlog.write_config(cfg)
        clock.add_ticker(world.step_to)
        app = App.open(cfg, clock, runlog=runlog, notifier=Notifier(environ={}), truth=_truth_fn(world, cfg.camera),
                       unix_time_s=1.7e9)
        try:
            app.loop.on_cycle.append(lambda: _keep_row(app, rows, progress))
            app.connect(CONNECT_TIMEOUT_S)
            alt = cfg.planner.follow_height_m
            app.arm()
            app.takeoff(alt)
            app.wait_airborne(alt, TAKEOFF_TIMEOUT_S)
            if before_chase is not None:
                before_chase(app, world)
            app.start_chase()  # PX4: pre-streams setpoints, then OFFBOARD (~1-3 s of simulated time)
            t_chase = app.chase_started_s
            parked.release(clock.now())  # the car sets off once the chase has begun
            stop = (lambda: during_chase(app, world)) if during_chase is not None else None
            app.run(until=stop, duration_s=opts.duration_s)
            if app.stop_requested:  # a SIGTERM-like stop: do what service.on_sigterm says
                app.stop()
            stats = app.loop.stats
            final = app.mission.state.value
        finally:
            app.close()
    finally:
        world.close()
    truth = world.truth.arrays()
    keep = truth.t_s >= t_chase
    chase_rows = [r for r in rows if r["t"] >= t_chase and r.get("iterations") is not None]
    # Against the offset point (issue 12): the car itself without an offset.
    target = offset_target_xy(truth.t_s[keep], truth.car_p_enu_m[keep], rows)
    frame = offset_frame_summary(truth.t_s[keep], truth.car_p_enu_m[keep], truth.car_v_enu_m_s[keep], rows,
                                 getattr(app.loop.planner, "offset", None), t_chase + opts.steady_after_s,
                                 truth.car_heading_rad[keep])
    summary = summary_from_rows(truth.t_s[keep], truth.quad_p_enu_m[keep, :2], target, chase_rows,
                                opts.steady_after_s)
    return MavlinkSimRun(rows, truth.t_s[keep], truth.quad_p_enu_m[keep, :2], truth.car_p_enu_m[keep], summary,
                         t_chase, time.perf_counter() - wall0, stats, final,
                         pointing_summary(chase_rows, t_chase, opts.steady_after_s), frame)


def _keep_row(app: App, rows: list[dict], progress) -> None:
    row = app.loop.last_row
    if row is None:
        return
    rows.append(row)
    if progress is not None and math.isfinite(app.chase_started_s):
        progress(row["t"] - app.chase_started_s)
