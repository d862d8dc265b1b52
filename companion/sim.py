"""`chase sim` in process: the planner against sitl_mock's physics in lock-step simulated time.

Each planning cycle (every ``dt``) the planner gets the quad's true state and the car
measurements that have arrived (noise, delay and loss as the scenario says) and plans; between
cycles the latest plan is sampled into position/velocity/acceleration setpoints at
``setpoint_rate_hz`` (>= 20 Hz) for sitl_mock's PX4-like controller. Nothing reads a wall clock
except to time the solver.
"""

from __future__ import annotations

import dataclasses
import math
import time
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from estimation.config import CarFilterConfig
from link.frames import enu_to_ned, ned_to_enu, paper_tilt_from_attitude
from planner.config import PlannerConfig
from planner.planner import Planner
from planner.setpoint import PlanSample, sample_plan
from planner.types import CarMeasurement, PlanResult, PlanStatus
from sitl_mock.car_sensor import CarSensor
from sitl_mock.params import QUAD_PRESETS
from sitl_mock.scenarios import Scenario
from sitl_mock.vehicle import LocalSetpoint, VehicleSim, VehicleTruth

from companion.car_track import CarTrack
from companion.metrics import TrackingSummary, offset_target_xy, summary_from_rows

RUN_COLUMNS = (
    "t",
    "quad_x",
    "quad_y",
    "quad_z",
    "quad_vx",
    "quad_vy",
    "quad_vz",
    "car_x",
    "car_y",
    "car_vx",
    "car_vy",
    "meas_x",
    "meas_y",
    "pred_x",
    "pred_y",
    "status",
    "hard_feasible",
    "solve_ms",
    "iterations",
    "sp_x",
    "sp_y",
    "sp_z",
    "sp_vx",
    "sp_vy",
    "sp_vz",
    "sp_ax",
    "sp_ay",
    "sp_az",
    "off_x",
    "off_y",
    "off_z",
)


def quad_columns(x: np.ndarray) -> dict:
    """The ``quad_*`` columns from the paper's 10-state X (DESIGN.md §2 order)."""
    return {"quad_x": x[0], "quad_y": x[4], "quad_z": x[8], "quad_vx": x[1], "quad_vy": x[5], "quad_vz": x[9]}


def setpoint_columns(s: PlanSample) -> dict:
    """The ``sp_*`` columns: a setpoint's position, velocity and acceleration (ENU)."""
    return {"sp_x": s.p_m[0], "sp_y": s.p_m[1], "sp_z": s.p_m[2], "sp_vx": s.v_m_s[0], "sp_vy": s.v_m_s[1],
            "sp_vz": s.v_m_s[2], "sp_ax": s.a_m_s2[0], "sp_ay": s.a_m_s2[1], "sp_az": s.a_m_s2[2]}


def offset_columns(plan: PlanResult) -> dict:
    """The ``off_*`` columns: the planner's follow offset now (ENU, m; planner/offset.py), NaN for a hold."""
    off = plan.offset_enu_m[0] if plan.offset_enu_m is not None else (math.nan,) * 3
    return {"off_x": off[0], "off_y": off[1], "off_z": off[2]}


@dataclass(frozen=True)
class SimOptions:
    duration_s: float = 60.0
    seed: int = 0
    setpoint_rate_hz: float = 50.0
    quad: str = "px4"
    steady_after_s: float = 10.0
    # None: the planner reads raw car measurements (issue 2's baseline); else the car Kalman
    # filter runs in the loop and the planner gets its estimate at each cycle.
    car_filter: CarFilterConfig | None = field(default_factory=CarFilterConfig)


@dataclass
class SimRun:
    """A finished simulation: one row per planning cycle, truth at the setpoint rate, summary."""

    rows: list[dict]
    truth_t_s: np.ndarray
    truth_quad_xy: np.ndarray
    truth_car_xy: np.ndarray
    summary: TrackingSummary
    wall_s: float
    truth_target_xy: np.ndarray | None = None  # the offset point the error is measured against


def scenario_planner_config(cfg: PlannerConfig, scenario: Scenario) -> PlannerConfig:
    """The planner's known car top speed (the paper's V-bar) from the scenario's."""
    bounds = dataclasses.replace(cfg.bounds, v_max_m_s=float(scenario.car_speed_max_m_s))
    return dataclasses.replace(cfg, bounds=bounds)


def lockstep_config(cfg: PlannerConfig) -> PlannerConfig:
    """``cfg`` with no wall-clock solve budget: a lock-step run must not depend on the machine's speed."""
    solver = dataclasses.replace(cfg.mpc.solver, time_budget_s=0.0)
    return dataclasses.replace(cfg, mpc=dataclasses.replace(cfg.mpc, solver=solver))


def scenario_filter_config(cfg: CarFilterConfig, scenario: Scenario) -> CarFilterConfig:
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


def quad_state_from_truth(truth: VehicleTruth) -> np.ndarray:
    """The paper's 10-state X from the simulator's (NED) truth, via link.frames."""
    p = ned_to_enu(truth.p_ned_m)
    v = ned_to_enu(truth.v_ned_m_s)
    rates = truth.rates_body_rad_s
    th, dth, ph, dph = paper_tilt_from_attitude(truth.roll_rad, truth.pitch_rad, truth.yaw_rad, rates[0], rates[1], rates[2])
    return np.array([p[0], v[0], th, dth, p[1], v[1], ph, dph, p[2], v[2]])


def car_measurement(sample) -> CarMeasurement:
    return CarMeasurement(
        t_s=float(sample.t_stamp_s),
        p_m=np.asarray(sample.p_enu_m, dtype=float),
        v_m_s=np.asarray(sample.v_enu_m_s, dtype=float),
        heading_rad=float(sample.heading_rad),
        yaw_rate_rad_s=float(sample.yaw_rate_rad_s),
    )


class _CarInput:
    """Car samples to the planner: raw (dropping reordered ones, as a filter would) or filtered."""

    def __init__(self, planner: Planner, filter_cfg: CarFilterConfig | None) -> None:
        self.planner = planner
        self.track = CarTrack(filter_cfg) if filter_cfg is not None else None
        self.last: CarMeasurement | None = None

    def feed(self, samples) -> None:
        for sample in samples:
            if self.track is not None:
                self.track.observe(sample.t_stamp_s, sample.p_enu_m, sample.v_enu_m_s, sample.heading_rad,
                                   sample.yaw_rate_rad_s)
                continue
            if self.last is not None and sample.t_stamp_s <= self.last.t_s:
                continue
            self.last = car_measurement(sample)
            self.planner.update_car(self.last)

    def before_plan(self, t_s: float) -> bool:
        """Give the planner the car at ``t_s``; False while nothing is known yet."""
        if self.track is not None:
            if not self.track.ready:
                return False
            self.last, _ = self.track.planner_input(t_s)
            self.planner.update_car(self.last)
        return self.last is not None


def run_inproc(
    cfg: PlannerConfig,
    scenario: Scenario,
    opts: SimOptions = SimOptions(),
    progress: Callable[[float], None] | None = None,
) -> SimRun:
    """Fly ``scenario`` for ``opts.duration_s`` with the planner in the loop."""
    wall0 = time.perf_counter()
    dt = cfg.mpc.dt_s
    sp_period = 1.0 / opts.setpoint_rate_hz
    per_cycle = max(1, math.ceil(dt / sp_period - 1e-9))  # never below the configured rate
    sp_period = dt / per_cycle
    n_cycles = int(math.floor(opts.duration_s / dt + 1e-9))

    planner = Planner(cfg)
    sensor = CarSensor(scenario.measurement, scenario.car, seed=opts.seed)
    vehicle = VehicleSim(QUAD_PRESETS[opts.quad], seed=opts.seed)
    # The quad starts hovering at follow height over where the car starts (the origin for the
    # named scenarios; wherever a recorded path begins).
    start = np.asarray(scenario.start_p_enu_m, dtype=float)
    start_enu = np.array([start[0], start[1], cfg.follow_height_m])
    vehicle.reset(0.0, enu_to_ned(start_enu), yaw_rad=0.0, airborne=True)
    mass, g = cfg.model.mass_kg, cfg.model.g_m_s2

    rows: list[dict] = []
    tt, qxy, cxy = [], [], []
    filter_cfg = None if opts.car_filter is None else scenario_filter_config(opts.car_filter, scenario)
    car_in = _CarInput(planner, filter_cfg)
    plan: PlanResult | None = None
    for cycle in range(n_cycles):
        t = cycle * dt
        car_in.feed(sensor.poll(t))
        truth = vehicle.truth()
        x0 = quad_state_from_truth(truth)
        if car_in.before_plan(t):
            plan = planner.plan(t, x0)
        else:
            plan = planner.hold(t, x0)
        last_meas = car_in.last
        car = scenario.car.state(t)
        first_sp = None
        for j in range(per_cycle):
            ts = t + j * sp_period
            if j > 0:
                car_in.feed(sensor.poll(ts))
            s = sample_plan(plan, ts, mass, g)
            if first_sp is None:
                first_sp = s
            vehicle.set_setpoint(
                LocalSetpoint(
                    position_ned_m=enu_to_ned(s.p_m),
                    velocity_ned_m_s=enu_to_ned(s.v_m_s),
                    accel_ned_m_s2=enu_to_ned(s.a_m_s2),
                    yaw_rad=0.0,
                )
            )
            vehicle.advance(ts + sp_period)
            tr = vehicle.truth()
            cs = scenario.car.state(ts + sp_period)
            p = ned_to_enu(tr.p_ned_m)
            tt.append(ts + sp_period)
            qxy.append((p[0], p[1]))
            cxy.append((cs.p_enu_m[0], cs.p_enu_m[1]))
        pred_end = plan.prediction.p_m[-1] if plan.prediction is not None else (math.nan, math.nan)
        rows.append(
            {
                "t": t,
                **quad_columns(x0),
                "car_x": car.p_enu_m[0],
                "car_y": car.p_enu_m[1],
                "car_vx": car.v_enu_m_s[0],
                "car_vy": car.v_enu_m_s[1],
                "meas_x": last_meas.p_m[0] if last_meas else math.nan,
                "meas_y": last_meas.p_m[1] if last_meas else math.nan,
                "pred_x": pred_end[0],
                "pred_y": pred_end[1],
                "status": plan.status.value,
                "hard_feasible": int(plan.hard_feasible),
                "solve_ms": 1e3 * plan.solve_time_s,
                "iterations": plan.iterations,
                **setpoint_columns(first_sp),
                **offset_columns(plan),
            }
        )
        if progress is not None:
            progress(t + dt)

    planned = [r for r in rows if r["status"] != PlanStatus.HOLD.value or r["iterations"] > 0]
    # The error is measured against the offset point (issue 12); without an offset, the car.
    target = offset_target_xy(np.asarray(tt), np.asarray(cxy), rows)
    summary = summary_from_rows(np.asarray(tt), np.asarray(qxy), target, planned, opts.steady_after_s)
    return SimRun(rows, np.asarray(tt), np.asarray(qxy), np.asarray(cxy), summary, time.perf_counter() - wall0,
                  target)
