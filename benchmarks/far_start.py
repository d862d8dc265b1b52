"""Far-start chase benchmark (issue 9): start 2-20 m from the car, car at 1-10 m/s, both flavours.

The real loop (issue 10: `ChaseLoop` is the only loop): `companion.sim.run_inproc` flies the
operator's flight in process and lock-step (`App` + `ChaseLoop` + the simulator's
`SimAutopilot` over sitl_mock's vehicle in the chosen world) with the car parked
``start_m`` ahead-right of home (so the quad, taking off at home, starts behind-left of it), released
when the chase starts. The car drives a circle of radius ``v / yaw_rate`` heading East (1 m/s:
the circle scenario, r = 2 m; faster: a 0.05 rad/s bend), measured at 10 Hz by a mocap-grade
sensor. The planner's ``planner.autopilot`` limits are what the autopilot's parameters say
(`companion.autopilot_limits`, read from the mock's param server), never above the config.

Figures per run (docs/RESULTS.md, "Far start"), true horizontal quad-car distance from the chase
start: ``capture_s`` = first time it is below 0.2 m; ``overshoot_m`` = the largest distance
after that; ``rms_m`` = RMS distance from ``capture + 5 s`` to the end (steady state);
``rms_last10_m`` = RMS distance over the last 10 s (also when the car was never reached);
``growth`` = RMS of the last 5 s over the RMS of the 5 s before (> 1.5 with a non-trivial error:
growing); ``soft`` / ``fallback`` = fractions of plans from ``capture + 5 s`` on.

    PYTHONPATH=$PWD python benchmarks/far_start.py [--world stock|stiff] [--duration 40]
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import sys
from dataclasses import dataclass

import numpy as np

from companion.config import ChaseConfig
from companion.sim import SimOptions, run_inproc
from sitl_mock.car import CarLimits, CarTrajectory
from sitl_mock.scenarios import MOCAP_10HZ, ConstantDriver, Scenario

CAPTURE_M = 0.2  # "reached the car": the overshoot is the largest distance after this
FALLBACK_STATUSES = ("fallback_shifted", "fallback_terminal", "hold")


@dataclass(frozen=True)
class FarStartResult:
    flavour: str
    world: str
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
    soft_last10: float = math.nan  # soft / fallback over the last 10 s (also when the car was never reached)
    fallback_last10: float = math.nan
    safe_holds: int = 0  # times the mission entered safe_hold during the chase


def car_for(speed_m_s: float, start_m: float, yaw_rate_rad_s: float | None = None) -> CarTrajectory:
    """The far start's car; ``yaw_rate_rad_s`` (None: 0.5 rad/s at 1 m/s, else 0.05) sets its turn."""
    rate = (0.5 if speed_m_s <= 1.0 + 1e-9 else 0.05) if yaw_rate_rad_s is None else float(yaw_rate_rad_s)
    ang = math.radians(-45.0)  # the quad at home is behind-left (135 deg) of a car heading East
    p0 = (start_m * math.cos(ang), start_m * math.sin(ang))
    return CarTrajectory(ConstantDriver(speed_m_s, rate), CarLimits(speed_m_s + 1e-6, 3.0, 3.0, 1.0, 2.0),
                         p0_enu_m=p0, heading0_rad=0.0, speed0_m_s=speed_m_s, yaw_rate0_rad_s=rate)


def run_far_start(flavour: str, start_m: float, car_speed_m_s: float, world: str = "stock",
                  duration_s: float = 30.0, cfg: ChaseConfig | None = None,
                  yaw_rate_rad_s: float | None = None) -> FarStartResult:
    """One far-start chase through the one loop; see the module docstring for the figures."""
    car = car_for(car_speed_m_s, start_m, yaw_rate_rad_s)
    scenario = Scenario("far-start", f"{car_speed_m_s} m/s from {start_m} m", car, MOCAP_10HZ, duration_s,
                        car_speed_m_s, np.array(car.state(0.0).p_enu_m, dtype=float))
    run = run_inproc(cfg or ChaseConfig(), scenario,
                     SimOptions(duration_s=duration_s, autopilot=flavour, world=world, steady_after_s=0.0))
    t = run.truth_t_s - run.chase_start_s
    d = np.hypot(*(run.truth_quad_xy - run.truth_car_xy).T)
    rows = [r for r in run.rows if r["t"] >= run.chase_start_s and r.get("status")]
    plan_t = np.array([r["t"] - run.chase_start_s for r in rows])
    statuses = [getattr(r["status"], "value", r["status"]) for r in rows]
    states = [r.get("mission") for r in run.rows if r["t"] >= run.chase_start_s]
    entries = sum(1 for a, b in zip(states, states[1:]) if b == "safe_hold" and a != "safe_hold")
    return dataclasses.replace(_figures(flavour, world, start_m, car_speed_m_s, t, d, plan_t, statuses),
                               safe_holds=entries)


def _figures(flavour, world, start_m, speed, t, d, plan_t, statuses) -> FarStartResult:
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
    soft = sum(s == "soft" for s in st) / len(st) if st else nan
    fb = sum(s in FALLBACK_STATUSES for s in st) / len(st) if st else nan
    rms10 = float(np.sqrt(np.mean(d[t > end - 10.0] ** 2)))
    last = [s for s, k in zip(statuses, plan_t > plan_t[-1] - 10.0) if k] if len(plan_t) else []
    soft10 = sum(s == "soft" for s in last) / len(last) if last else nan
    fb10 = sum(s in FALLBACK_STATUSES for s in last) / len(last) if last else nan
    return FarStartResult(flavour, world, start_m, speed, capture, over, rms, rms10, float(d.max()), growth, soft,
                          fb, len(statuses), soft10, fb10)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--world", default="stock", choices=("stock", "stiff"))
    ap.add_argument("--duration", type=float, default=40.0)
    ap.add_argument("--starts", default="2,5,10,20")
    ap.add_argument("--speeds", default="1,5,10")
    ap.add_argument("--flavours", default="ardupilot,px4")
    args = ap.parse_args(argv)
    print("| flavour | start (m) | car (m/s) | capture (s) | overshoot (m) | steady RMS (m) | RMS last 10 s (m) "
          "| max (m) | growth | soft | fallback |")
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    for fl in args.flavours.split(","):
        for s in (float(x) for x in args.starts.split(",")):
            for v in (float(x) for x in args.speeds.split(",")):
                r = run_far_start(fl, s, v, world=args.world, duration_s=args.duration)
                # Never reached (a car at the autopilot's top speed): soft / fallback over the last 10 s, marked *.
                caught = math.isfinite(r.capture_s)
                soft, fb, mark = (r.soft, r.fallback, "") if caught else (r.soft_last10, r.fallback_last10, "*")
                print(f"| {fl} | {s:g} | {v:g} | {r.capture_s:.1f} | {r.overshoot_m:.2f} | {r.rms_m:.3f} "
                      f"| {r.rms_last10_m:.2f} | {r.max_m:.1f} | "
                      f"{r.growth:.2f} | {100 * soft:.0f} %{mark} | {100 * fb:.0f} %{mark} |", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
