"""Real time against lock-step on the same seed (issue 9, "Real time as good as lock-step").

Both runs fly the same chase through MAVLink over UDP loopback with the same config: the
companion's `App` (connect, arm, take off, chase) against sitl_mock's `MockWorld`, the car
parked until the chase starts, then ``--duration`` seconds of chase; the error is the horizontal
distance between the mock's true quad and true car from 10 s after the chase start (the
steady state of docs/RESULTS.md).

- **lock-step**: `companion.mavlink_sim.run_mavlink`, as ``chase sim`` runs it (one process,
  one simulated clock stepping the mock; no wall-clock solve budget).
- **real time**: the mock in a child process on the wall clock (as ``chase mock`` runs it:
  `sitl_mock.realtime`'s stepping, its own interpreter), the companion in this one on a
  `RealClock` with the config's wall-clock solve budget (as ``chase run`` flies). The child
  releases the car when told the chase started, and sends its truth back at the end.

Prints both p95s (and RMS, max), the ratio real time / lock-step, the real-time loop's late
cycles and fallbacks. Target: the ratio <= 1.2.

    PYTHONPATH=$PWD python benchmarks/realtime_vs_lockstep.py [--scenario random] [--seed 0] [--duration 40]
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import multiprocessing as mp
import select
import sys
import time

import numpy as np

from companion.app import App
from companion.clock import RealClock
from companion.config import ChaseConfig
from companion.mavlink_sim import MavlinkSimOptions, free_udp_port, sim_config
from companion.notify import Notifier

STEADY_AFTER_S = 10.0


def _mock_child(pipe, port: int, scenario_name: str, seed: int, autopilot: str, tick_s: float) -> None:
    """The mock on the wall clock (sitl_mock.realtime's stepping) until told to stop; then its truth."""
    from sitl_mock.car import ParkedCar
    from sitl_mock.scenarios import make_scenario
    from sitl_mock.world import MockWorld

    scenario = make_scenario(scenario_name, seed=seed)
    parked = ParkedCar(scenario.car)
    scenario = dataclasses.replace(scenario, car=parked)
    world = MockWorld(autopilot=autopilot, scenario=scenario, seed=seed, vehicle_endpoint=f"udpout:127.0.0.1:{port}",
                      tick_s=tick_s)
    socks = [ep for ep in world.endpoints() if hasattr(ep, "fileno")]
    t0 = time.monotonic()
    released = math.nan
    pipe.send("up")
    while True:
        world.step_to(max(world.t_s, time.monotonic() - t0))
        if pipe.poll():
            cmd = pipe.recv()
            if cmd == "release":
                released = world.t_s
                parked.release(released)
            elif cmd == "stop":
                break
        select.select(socks, [], [], 0.005)
    truth = world.truth.arrays()
    world.close()
    pipe.send((released, truth.t_s, truth.quad_p_enu_m[:, :2], truth.car_p_enu_m[:, :2]))


def _figures(t_s, quad_xy, car_xy, t_chase_s: float, duration_s: float) -> dict:
    keep = (t_s >= t_chase_s + STEADY_AFTER_S) & (t_s <= t_chase_s + duration_s)
    d = np.hypot(*(quad_xy[keep] - car_xy[keep]).T)
    return {"rms_m": float(np.sqrt(np.mean(d * d))), "p95_m": float(np.percentile(d, 95)), "max_m": float(d.max()),
            "n": int(keep.sum())}


def lockstep(cfg: ChaseConfig, scenario_name: str, seed: int, duration_s: float, autopilot: str,
             as_sim: bool = True) -> dict:
    from companion import mavlink_sim
    from companion.sim import lockstep_config
    from sitl_mock.scenarios import make_scenario

    if not as_sim:  # chase run's defaults: only the lock-step's "no wall-clock budget"
        mavlink_sim.sim_config = lambda c, _s: dataclasses.replace(c, planner=lockstep_config(c.planner))
    run = mavlink_sim.run_mavlink(cfg, make_scenario(scenario_name, seed=seed),
                      MavlinkSimOptions(duration_s=duration_s, seed=seed, autopilot=autopilot))
    out = _figures(run.truth_t_s, run.truth_quad_xy, run.truth_car_xy, run.chase_start_s, duration_s)
    out.update(late_cycles=run.stats.late_cycles, fallbacks=_fallbacks(run.rows, run.chase_start_s), wall_s=run.wall_s,
               latency_ms=_latency_ms(run.rows, run.chase_start_s))
    return out


def _latency_ms(rows: list[dict], t_chase_s: float) -> float:
    """Median TIMESYNC one-way latency the loop compensated during the chase (ms)."""
    v = [r["link_latency_ms"] for r in rows if r["t"] >= t_chase_s and r.get("link_latency_ms") is not None]
    return float(np.median(v)) if v else math.nan


def _fallbacks(rows: list[dict], t_chase_s: float) -> int:
    return sum(1 for r in rows if r["t"] >= t_chase_s and str(r.get("status", "")).startswith("fallback"))


def realtime(cfg: ChaseConfig, scenario_name: str, seed: int, duration_s: float, autopilot: str,
             tick_s: float = 0.005, as_sim: bool = True) -> dict:
    from sitl_mock.scenarios import make_scenario

    port = free_udp_port()
    scenario = make_scenario(scenario_name, seed=seed)
    if as_sim:
        cfg = sim_config(cfg, scenario)  # the same car speed bound and sensor noise as lock-step...
    budget = ChaseConfig().planner.mpc.solver.time_budget_s  # ...but chase run's wall-clock solve budget
    solver = dataclasses.replace(cfg.planner.mpc.solver, time_budget_s=budget)
    planner = dataclasses.replace(cfg.planner, mpc=dataclasses.replace(cfg.planner.mpc, solver=solver))
    cfg = dataclasses.replace(cfg, planner=planner,
                              link=dataclasses.replace(cfg.link, connect=f"udpin:127.0.0.1:{port}", target="",
                                                       autopilot=autopilot))
    ctx = mp.get_context("fork")
    ours, theirs = ctx.Pipe()
    child = ctx.Process(target=_mock_child, args=(theirs, port, scenario_name, seed, autopilot, tick_s), daemon=True)
    wall0 = time.perf_counter()
    child.start()
    if not ours.poll(30.0) or ours.recv() != "up":
        child.kill()
        raise RuntimeError("the mock did not start")
    clock = RealClock()
    rows: list[dict] = []
    app = App.open(cfg, clock, notifier=Notifier(environ={}), unix_time_s=time.time())
    try:
        app.loop.on_cycle.append(lambda: rows.append(app.loop.last_row) if app.loop.last_row is not None else None)
        app.connect(30.0)
        alt = cfg.planner.follow_height_m
        app.arm()
        app.takeoff(alt)
        app.wait_airborne(alt, 30.0)
        app.start_chase()
        ours.send("release")
        t_chase_local = app.chase_started_s
        app.run(duration_s=duration_s)
        stats = app.loop.stats
    finally:
        app.close()
        ours.send("stop")
    released, t_s, quad_xy, car_xy = ours.recv()
    child.join(10.0)
    out = _figures(t_s, quad_xy, car_xy, released, duration_s)
    out.update(late_cycles=stats.late_cycles, fallbacks=_fallbacks(rows, t_chase_local),
               wall_s=time.perf_counter() - wall0, latency_ms=_latency_ms(rows, t_chase_local))
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", default="random")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--duration", type=float, default=40.0, help="seconds of chase (default 40)")
    ap.add_argument("--autopilot", default="px4", choices=("px4", "ardupilot"))
    ap.add_argument("--only", choices=("lockstep", "realtime"), default=None)
    ap.add_argument("--run-config", action="store_true",
                    help="both runs with chase run's defaults (not told the scenario's car speed bound and sensor noise)")
    args = ap.parse_args(argv)
    cfg = ChaseConfig()
    res = {}
    if args.only in (None, "lockstep"):
        res["lockstep"] = lockstep(cfg, args.scenario, args.seed, args.duration, args.autopilot,
                                   as_sim=not args.run_config)
    if args.only in (None, "realtime"):
        res["realtime"] = realtime(cfg, args.scenario, args.seed, args.duration, args.autopilot,
                                   as_sim=not args.run_config)
    print(f"{args.scenario} seed {args.seed}, {args.autopilot}, {args.duration:g} s of chase, steady state from "
          f"{STEADY_AFTER_S:g} s:")
    for name, r in res.items():
        print(f"  {name:<9} RMS {r['rms_m']:.3f} m  p95 {r['p95_m']:.3f} m  max {r['max_m']:.3f} m  "
              f"late cycles {r['late_cycles']}  fallbacks {r['fallbacks']}  TIMESYNC latency {r['latency_ms']:.1f} ms  "
              f"({r['n']} truth rows, {r['wall_s']:.0f} s wall)")
    if len(res) == 2:
        ratio = res["realtime"]["p95_m"] / res["lockstep"]["p95_m"]
        print(f"  p95 ratio real time / lock-step: {ratio:.2f} (target <= 1.20: {'met' if ratio <= 1.2 else 'NOT met'})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
