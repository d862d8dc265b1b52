"""`chase sim`: the companion (`App` and its one `ChaseLoop`) against sitl_mock in lock-step simulated time.

Both transports fly the same procedure, `fly_chase`: wait for the vehicle, arm, take off to the
follow height, take control, release the parked car and chase for ``duration_s``; the figures
come from the simulator's ground truth (`companion.metrics`, steady state from
``steady_after_s`` after the chase started). Only the ports differ:

* ``--transport inproc`` (`run_inproc`): `companion.sim_ports.SimAutopilot` drives the vehicle of
  a `sitl_mock.world.MockWorld` directly and `SensorTargetSource` delivers the world's car sensor,
  both on one `SimClock` (no MAVLink, no bytes);
* ``--transport mavlink`` (`companion.mavlink_sim.run_mavlink`): the pymavlink adapter and the
  MAVLink car source over UDP loopback against the whole `MockWorld`.

So the in-process figures describe the code that flies: the vehicle filter, the car filter,
the mission and the setpoint gate are in the loop (issue 10: "one loop").
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Callable

import numpy as np

from companion.app import App
from companion.clock import SimClock, wall_timer_s
from companion.config import ChaseConfig
from companion.cycle_record import RUN_COLUMNS, quad_columns, setpoint_columns  # noqa: F401 (re-exported)
from companion.loop import LoopStats, Truth
from companion.camera import CameraConfig, pointing_error_rad
from companion.metrics import (OffsetFrameSummary, PointingSummary, TrackingSummary, offset_frame_summary,
                               offset_known, offset_target_xy, pointing_summary,
                               summary_from_rows)
from companion.notify import Notifier
from companion.scenario_config import scenario_filter_config, scenario_planner_config
from companion.sim_ports import SensorTargetSource, SimAutopilot
from link.frames import ned_to_enu
from link.ports import Flavour
from planner.config import PlannerConfig
from planner.offset import FollowOffset
from sitl_mock import transport
from sitl_mock.car import ParkedCar
from sitl_mock.scenarios import Scenario
from sitl_mock.world import MockWorld

CONNECT_TIMEOUT_S = 20.0  # simulated seconds
TAKEOFF_TIMEOUT_S = 30.0


@dataclass(frozen=True)
class SimOptions:
    """One lock-step in-process flight: ``duration_s`` of chase (simulated s) after take-off."""

    duration_s: float = 60.0
    seed: int = 0
    quad: str = "px4"
    steady_after_s: float = 10.0
    autopilot: str = "px4"
    tick_s: float = 0.005
    world: str = "stock"  # the simulated world (sitl_mock.worlds: stock | stiff)
    chase_at_s: float | None = None  # hover until the chase can start at this simulated time (lines up two runs)


@dataclass
class SimRun:
    """A finished flight: the loop's rows (every planning step), the truth from the chase start, the summary."""

    rows: list[dict]
    truth_t_s: np.ndarray
    truth_quad_xy: np.ndarray
    truth_car_xy: np.ndarray
    summary: TrackingSummary
    chase_start_s: float
    wall_s: float
    stats: LoopStats | None
    final_state: str
    docking_events: tuple = ()  # the mock's roof contacts (sitl_mock.docking.ContactEvent), with a platform
    truth_quad_z: np.ndarray | None = None  # the true quad's height above home, per truth sample (m)
    pointing: PointingSummary | None = None  # with camera.gimbal: the camera's pointing error (issue 12)
    offset_frame: OffsetFrameSummary | None = None  # with a car-frame offset: its heading's error x lever

    @property
    def simulated_s(self) -> float:
        """Simulated seconds of the whole flight (take-off and chase)."""
        return float(self.truth_t_s[-1]) if len(self.truth_t_s) else 0.0


def lockstep_config(cfg: PlannerConfig) -> PlannerConfig:
    """``cfg`` with no wall-clock solve budget: a lock-step run must not depend on the machine's speed."""
    solver = dataclasses.replace(cfg.mpc.solver, time_budget_s=0.0)
    return dataclasses.replace(cfg, mpc=dataclasses.replace(cfg.mpc, solver=solver))


def sim_config(cfg: ChaseConfig, scenario: Scenario) -> ChaseConfig:
    """The config a lock-step run uses: the scenario's car speed and sensor noise, no wall-clock budget."""
    planner = lockstep_config(scenario_planner_config(cfg.planner, scenario))
    estimation = dataclasses.replace(cfg.estimation, car=scenario_filter_config(cfg.estimation.car, scenario))
    return dataclasses.replace(cfg, planner=planner, estimation=estimation)


def truth_fn(world: MockWorld, camera: CameraConfig | None = None) -> Callable[[float], Truth]:
    """The world's ground truth for the loop's log (``truth_quad_*``, ``car_*``; with ``camera.gimbal``
    the pointing error: the mock gimbal's true axis on the true vehicle to the true car, issue 12)."""
    def truth(t_s: float) -> Truth:
        car = world.scenario.car.state(t_s)
        vehicle = world.vehicle.truth()
        quad = ned_to_enu(vehicle.p_ned_m)
        pointing = math.nan
        if camera is not None and camera.gimbal:
            axis = ned_to_enu(np.array(world.autopilot.gimbal.camera_axis_ned(vehicle.yaw_rad)))
            target = np.array([car.p_enu_m[0], car.p_enu_m[1], camera.target_height_m])
            pointing = math.degrees(pointing_error_rad(axis, quad, target))
        return Truth(quad_p_m=quad, car_p_m=np.asarray(car.p_enu_m, dtype=float),
                     car_v_m_s=np.asarray(car.v_enu_m_s, dtype=float), pointing_err_deg=pointing)
    return truth


def parked(scenario: Scenario) -> tuple[Scenario, ParkedCar]:
    """The scenario with its car waiting, parked, until the chase starts (as a real one waits for the drone)."""
    car = ParkedCar(scenario.car)
    return dataclasses.replace(scenario, car=car), car


@dataclass(frozen=True)
class Flight:
    """What `fly_chase` returns: when the chase began, the loop's counters, the last mission state."""

    chase_start_s: float
    stats: LoopStats
    final_state: str


def fly_chase(app: App, car: ParkedCar, duration_s: float, rows: list[dict],
              progress: Callable[[float], None] | None = None,
              before_chase: Callable[[App], None] | None = None,
              during_chase: Callable[[App], bool] | None = None) -> Flight:
    """The operator's flight, whatever the ports: connect, arm, take off, chase ``duration_s`` (s).

    Every planning row of the loop goes into ``rows``; ``progress`` gets the chase time (s).
    ``before_chase`` / ``during_chase`` are test hooks (the latter returning True ends the chase).
    A hook may call ``app.request_stop()``: the chase then ends as ``service.on_sigterm`` says.
    """
    app.loop.on_cycle.append(lambda: _keep_row(app, rows, progress))
    app.connect(CONNECT_TIMEOUT_S)
    alt = app.cfg.planner.follow_height_m
    app.arm()
    app.takeoff(alt)
    app.wait_airborne(alt, TAKEOFF_TIMEOUT_S)
    if before_chase is not None:
        before_chase(app)
    app.start_chase()  # PX4: pre-streams setpoints, then OFFBOARD
    car.release(app.clock.now())  # the car sets off once the chase has begun
    stop = (lambda: during_chase(app)) if during_chase is not None else None
    app.run(until=stop, duration_s=duration_s)
    if progress is not None:  # the last planning step started before the end: the chase ran to here
        progress(min(duration_s, app.clock.now() - app.chase_started_s))
    if app.stop_requested:  # a SIGTERM-like stop: do what service.on_sigterm says
        app.stop()
    return Flight(app.chase_started_s, app.loop.stats, app.mission.state.value)


def _keep_row(app: App, rows: list[dict], progress) -> None:
    row = app.loop.last_row
    if row is None:
        return
    rows.append(row)
    if progress is not None and math.isfinite(app.chase_started_s):
        progress(row["t"] - app.chase_started_s)


def finished_run(world: MockWorld, rows: list[dict], flight: Flight, steady_after_s: float, wall_s: float,
                 offset: FollowOffset | None = None) -> SimRun:
    """The flight's figures from the world's truth after the chase start (`companion.metrics`):
    the error against the offset point (the car itself without an offset, issue 12), the offset
    frame's heading error (``offset``: the planner's), the pointing error when logged."""
    truth = world.truth.arrays()
    keep = truth.t_s >= flight.chase_start_s
    chase_rows = [r for r in rows if r["t"] >= flight.chase_start_s and r.get("iterations") is not None]
    known = keep & offset_known(truth.t_s, rows)  # no offset point past the last planning row (issue 12)
    target = offset_target_xy(truth.t_s[known], truth.car_p_enu_m[known], rows)
    summary = summary_from_rows(truth.t_s[known], truth.quad_p_enu_m[known, :2], target, chase_rows, steady_after_s)
    frame = offset_frame_summary(truth.t_s[known], truth.car_p_enu_m[known], truth.car_v_enu_m_s[known], rows, offset,
                                 flight.chase_start_s + steady_after_s, truth.car_heading_rad[known])
    docking = getattr(world, "docking", None)
    return SimRun(rows, truth.t_s[keep], truth.quad_p_enu_m[keep, :2], truth.car_p_enu_m[keep], summary,
                  flight.chase_start_s, wall_s, flight.stats, flight.final_state,
                  docking_events=tuple(docking.events) if docking is not None else (),
                  truth_quad_z=truth.quad_p_enu_m[keep, 2],
                  pointing=pointing_summary(chase_rows, flight.chase_start_s, steady_after_s), offset_frame=frame)


def _hover_until(chase_at_s: float | None, takeover_s: float) -> Callable[[App], None] | None:
    """`fly_chase`'s hook that waits, airborne, so that taking control (``takeover_s``) ends at ``chase_at_s``."""
    if chase_at_s is None:
        return None
    return lambda app: app.run(until=lambda: app.clock.now() >= chase_at_s - takeover_s - 1e-9)


_worlds = 0


def run_inproc(cfg: ChaseConfig | PlannerConfig, scenario: Scenario, opts: SimOptions = SimOptions(),
               progress: Callable[[float], None] | None = None, runlog=None) -> SimRun:
    """Fly ``scenario`` in process (module docstring): `App` + `SimAutopilot` + `SensorTargetSource` on a `SimClock`.

    ``cfg`` is used as given except `sim_config`'s changes; a `PlannerConfig` alone runs with the
    defaults of everything else.
    """
    global _worlds
    wall0 = wall_timer_s()
    if isinstance(cfg, PlannerConfig):
        cfg = dataclasses.replace(ChaseConfig(), planner=cfg)
    cfg = sim_config(cfg, scenario)
    scenario, car = parked(scenario)
    clock = SimClock(tick_s=opts.tick_s)
    _worlds += 1
    pipe = f"chase-inproc-{_worlds}"  # the world's MAVLink side is built but never runs
    world = MockWorld(autopilot=opts.autopilot, scenario=scenario, seed=opts.seed, quad=opts.quad,
                      vehicle_endpoint=f"pipe:{pipe}", tick_s=opts.tick_s, world=opts.world)
    rows: list[dict] = []
    try:
        autopilot = SimAutopilot(clock, world, Flavour(opts.autopilot), prestream_s=cfg.link.offboard_prestream_s)
        clock.add_ticker(autopilot.step_to)
        target = SensorTargetSource(world.car.sensor, clock)
        app = App(cfg, clock, autopilot, target, runlog=runlog, notifier=Notifier(environ={}),
                  truth=truth_fn(world, cfg.camera))
        try:
            flight = fly_chase(app, car, opts.duration_s, rows, progress,
                               before_chase=_hover_until(opts.chase_at_s, autopilot.takeover_s))
        finally:
            app.close()
    finally:
        world.close()
        transport.close_pipe(pipe)
    return finished_run(world, rows, flight, opts.steady_after_s, wall_timer_s() - wall0,
                        getattr(app.loop.planner, "offset", None))
