"""Far-start chase benchmark (issue 9): start 2-20 m from the car, car at 1-10 m/s, both flavours.

Lock-step and in process: the mock's vehicle (``sitl_mock.vehicle.VehicleSim`` with the
flavour's position controller at ``stock`` or ``stiff`` tuning) flies the setpoints the
companion's own planning step (``companion.loop.plan_step``: car filter, vehicle filter, planner)
produces, at the configured setpoint rate, sampled ``latency + half a period`` ahead as the loop
does. The car drives a circle of radius ``v / yaw_rate`` from the origin heading East (1 m/s:
the circle scenario, r = 2 m; faster: a 0.05 rad/s bend), measured at 10 Hz without noise; the
quad starts at rest at follow height, ``start_m`` behind-left of the car. The planner's
``planner.autopilot`` limits are the flavour's: PX4's defaults, ArduCopter's stock GUIDED limits
(``planner.config.ARDUCOPTER_STOCK_LIMITS``) for ``ardupilot``, unless a config sets them.

Figures per run (docs/RESULTS.md, "Far start"): ``capture_s`` = first time the horizontal
distance to the car is below 0.2 m; ``overshoot_m`` = the largest distance after that;
``rms_m`` = RMS distance from ``capture + 5 s`` to the end (steady state); ``rms_last10_m`` =
RMS distance over the last 10 s (also when the car was never reached); ``growth`` = RMS of the last 5 s over the RMS of the
5 s before (> 1.5 with a non-trivial error: growing); ``soft`` / ``fallback`` = fractions of
plans from ``capture + 5 s`` on.

    PYTHONPATH=$PWD python benchmarks/far_start.py [--tuning stock|stiff] [--duration 40]
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import sys
from dataclasses import dataclass

import numpy as np

from companion.car_track import CarTrack
from companion.config import ChaseConfig
from companion.loop import feed_vehicle, plan_step, setpoint_periods
from companion.mavlink_sim import sim_config
from estimation.vehicle_filter import VehicleFilter
from link.frames import enu_to_ned, ned_to_enu, paper_tilt_from_attitude
from planner.config import ARDUCOPTER_STOCK_LIMITS, AutopilotLimitsConfig
from planner.planner import Planner
from planner.setpoint import sample_plan
from planner.types import PlanStatus
from sitl_mock.car import CarLimits, CarTrajectory
from sitl_mock.params import QUAD_PRESETS
from sitl_mock.scenarios import MOCAP_10HZ, ConstantDriver, Scenario
from sitl_mock.vehicle import LocalSetpoint, VehicleSim

CAR_RATE_HZ = 10.0
CAPTURE_M = 0.2  # "reached the car": the overshoot is the largest distance after this


@dataclass(frozen=True)
class FarStartResult:
    flavour: str
    tuning: str
    start_m: float
    car_speed_m_s: float
    capture_s: float
    overshoot_m: float
    rms_m: float
    rms_last10_m: float
    max_m: float
    growth: float
    soft: float
    fallback: float
    plans: int


def car_for(speed_m_s: float) -> CarTrajectory:
    rate = 0.5 if speed_m_s <= 1.0 + 1e-9 else 0.05
    return CarTrajectory(ConstantDriver(speed_m_s, rate), CarLimits(speed_m_s + 1e-6, 3.0, 3.0, 1.0, 2.0),
                         p0_enu_m=(0.0, 0.0), heading0_rad=0.0, speed0_m_s=speed_m_s, yaw_rate0_rad_s=rate)


def run_far_start(flavour: str, start_m: float, car_speed_m_s: float, tuning: str = "stock",
                  duration_s: float = 30.0, cfg: ChaseConfig | None = None,
                  physics_dt_s: float = 0.004) -> FarStartResult:
    """One far-start chase; see the module docstring for the figures."""
    car = car_for(car_speed_m_s)
    # As every lock-step run: the scenario's car top speed (V-bar) and sensor, no wall-clock budget.
    scenario = Scenario("far-start", f"{car_speed_m_s} m/s", car, MOCAP_10HZ, duration_s, car_speed_m_s, np.zeros(2))
    cfg = cfg or ChaseConfig()
    if flavour == "ardupilot" and cfg.planner.autopilot == AutopilotLimitsConfig():
        # Configured for the vehicle flown, as docs/config.md says: ArduCopter's GUIDED limits.
        cfg = dataclasses.replace(cfg, planner=dataclasses.replace(cfg.planner, autopilot=ARDUCOPTER_STOCK_LIMITS))
    cfg = sim_config(cfg, scenario)
    planner = Planner(cfg.planner)
    vf = VehicleFilter(cfg.estimation.vehicle)
    track = CarTrack(cfg.estimation.car)
    mass, g = cfg.planner.model.mass_kg, cfg.planner.model.g_m_s2
    period, per_plan = setpoint_periods(cfg)
    lead = cfg.estimation.query_time_s(0.0, 0.0) + 0.5 * period
    vehicle = VehicleSim(QUAD_PRESETS["px4"], flavour=flavour, tuning=tuning, physics_dt_s=physics_dt_s)
    ang = math.radians(135.0)  # behind-left of a car heading East
    start = np.array([start_m * math.cos(ang), start_m * math.sin(ang), cfg.planner.follow_height_m])
    vehicle.reset(0.0, enu_to_ned(start), airborne=True)
    next_car = 0.0
    t = 0.0
    n_cycles = int(round(duration_s / (period * per_plan)))
    ts_all, d_all, statuses, plan_t = [], [], [], []
    for _ in range(n_cycles):
        for j in range(per_plan):
            while next_car <= t + 1e-9:
                c = car.state(next_car)
                track.observe(next_car, c.p_enu_m, c.v_enu_m_s, c.heading_rad)
                next_car += 1.0 / CAR_RATE_HZ
            tr = vehicle.truth()
            rates = tr.rates_body_rad_s
            tilt = paper_tilt_from_attitude(tr.roll_rad, tr.pitch_rad, tr.yaw_rad, rates[0], rates[1], rates[2])
            feed_vehicle(vf, t, ned_to_enu(tr.p_ned_m), ned_to_enu(tr.v_ned_m_s), tilt)
            if j == 0 and vf.ready and track.ready:
                plan, _ = plan_step(planner, track, vf, t)
                statuses.append(plan.status)
                plan_t.append(t)
            if planner.previous is not None:
                s = sample_plan(planner.previous, t + lead, mass, g)
                vehicle.set_setpoint(LocalSetpoint(position_ned_m=enu_to_ned(s.p_m), velocity_ned_m_s=enu_to_ned(s.v_m_s),
                                                   accel_ned_m_s2=enu_to_ned(s.a_m_s2), yaw_rad=0.0))
            t += period
            vehicle.advance(t)
            q = ned_to_enu(vehicle.truth().p_ned_m)
            c = car.state(t)
            ts_all.append(t)
            d_all.append(math.hypot(q[0] - c.p_enu_m[0], q[1] - c.p_enu_m[1]))
    return _figures(flavour, tuning, start_m, car_speed_m_s, np.array(ts_all), np.array(d_all),
                    np.array(plan_t), statuses)


def _figures(flavour, tuning, start_m, speed, t, d, plan_t, statuses) -> FarStartResult:
    close = np.nonzero(d < CAPTURE_M)[0]
    nan = math.nan
    capture = float(t[close[0]]) if len(close) else nan
    over = float(d[close[0]:].max()) if len(close) else nan
    end = t[-1]
    steady_t = t >= capture + 5.0 if math.isfinite(capture) else np.zeros(len(t), bool)
    rms = float(np.sqrt(np.mean(d[steady_t] ** 2))) if steady_t.any() else nan
    a = np.sqrt(np.mean(d[t > end - 5.0] ** 2))
    b = np.sqrt(np.mean(d[(t > end - 10.0) & (t <= end - 5.0)] ** 2))
    growth = float(a / b) if b > 0.05 else 1.0
    steady = plan_t >= (capture + 5.0 if math.isfinite(capture) else math.inf)
    st = [s for s, k in zip(statuses, steady) if k]
    soft = sum(s is PlanStatus.SOFT for s in st) / len(st) if st else nan
    fallback = (PlanStatus.FALLBACK_SHIFTED, PlanStatus.FALLBACK_TERMINAL, PlanStatus.HOLD)
    fb = sum(s in fallback for s in st) / len(st) if st else nan
    rms10 = float(np.sqrt(np.mean(d[t > end - 10.0] ** 2)))
    return FarStartResult(flavour, tuning, start_m, speed, capture, over, rms, rms10, float(d.max()), growth, soft,
                          fb, len(statuses))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--tuning", default="stock", choices=("stock", "stiff"))
    ap.add_argument("--duration", type=float, default=40.0)
    ap.add_argument("--starts", default="2,5,10,20")
    ap.add_argument("--speeds", default="1,5,10")
    ap.add_argument("--flavours", default="ardupilot,px4")
    args = ap.parse_args(argv)
    print("| flavour | start (m) | car (m/s) | capture (s) | overshoot (m) | steady RMS (m) | RMS last 10 s (m) | max (m) "
          "| growth | soft | fallback |")
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    for fl in args.flavours.split(","):
        for s in (float(x) for x in args.starts.split(",")):
            for v in (float(x) for x in args.speeds.split(",")):
                r = run_far_start(fl, s, v, tuning=args.tuning, duration_s=args.duration)
                print(f"| {fl} | {s:g} | {v:g} | {r.capture_s:.1f} | {r.overshoot_m:.2f} | {r.rms_m:.3f} "
                      f"| {r.rms_last10_m:.2f} | {r.max_m:.1f} | "
                      f"{r.growth:.2f} | {100 * r.soft:.0f} % | {100 * r.fallback:.0f} % |", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
