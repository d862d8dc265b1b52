"""Landing on the moving car over MAVLink lock-step (issue 12): the table over seeds.

Each landing is `companion.docking_sim.fly_land_on_car`: the real `App`, loop, planner and
setpoint gate against sitl_mock with a roof platform on the car (1.5 m high, 1.2 x 1.0 m), take
off, chase 1.5 m above the roof, ``chase land-on-car`` after 6 s of chase, run until disarmed on
the roof (+2 s: still attached) or 40 s. Tracks: ``straight`` (constant speed from the origin)
and ``circle`` (r = 2 m at 1 and 2 m/s, r = 4.5 m at 3 m/s: the car's lateral acceleration
stays <= 2 m/s^2), car speeds 1, 2 and 3 m/s; link ``clean`` and ``rc-lab`` (50 ms latency,
10 ms jitter, 5 % loss on every direction, sitl_mock.link_faults).

Extra rows (``--silence S``, default 0.8): the circle and the straight road at 1 m/s with the
car silent for S s 2 s into the first descent (sitl_mock's ``target_silent`` fault): the
``target_age`` abort, the climb back, the retry after ``docking.retry_after_s``.

Per cell: landings that succeeded (first contact attached inside the bounds, disarmed, still
on the roof), the worst contact's distance from the roof centre, vertical and horizontal
relative speed (max over seeds), the median time from request to touchdown, aborted descents
by reason, and the failures by outcome.

    PYTHONPATH=$PWD nice -n 15 python benchmarks/docking.py [--seeds 5] [--autopilot px4] [--world stock]
        [--faults clean,rc-lab]
    PYTHONPATH=$PWD python benchmarks/docking.py --autopilot ardupilot --set planner.flavour_tuning=none
    PYTHONPATH=$PWD python benchmarks/docking.py --plot docs/img/landing_circle.png --tracks circle \
        --speeds 2 --faults rc-lab
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from collections import Counter

import numpy as np

from companion.config import ChaseConfig, load_config
from companion.docking_sim import TOUCHDOWN_BOUNDS, RunNotFlown, fly_land_on_car, landing_config
from sitl_mock.docking import RoofPlatform
from sitl_mock.scenarios import circle_scenario, straight_scenario


def track(name: str, speed_m_s: float):
    if name == "straight":
        return straight_scenario(speed_m_s)
    return circle_scenario(speed_m_s, 2.0 if speed_m_s <= 2.0 else 4.5)


def bench_config(overrides: list[str], platform: RoofPlatform) -> ChaseConfig:
    """The landing config: the defaults with ``--set``'s overrides, the roof's heights (`landing_config`)."""
    return landing_config(load_config(None, overrides) if overrides else ChaseConfig(), platform)


def plot_one(cfg, platform: RoofPlatform, args) -> int:
    from companion.docking import cone_radius_m
    from companion.plotting import plot_landing

    name, speed, faults = args.tracks.split(",")[0], float(args.speeds.split(",")[0]), args.faults.split(",")[0]
    r = fly_land_on_car(cfg, track(name, speed), seed=0, autopilot=args.autopilot, world=args.world, faults=faults,
                        platform=platform)
    # The mock's truth at every tick (the rows' truth columns mix the row's time with the world's
    # "now" while a command waits for its ACK); the mission state from the nearest earlier row.
    run = r.run
    t = run.truth_t_s - run.chase_start_s
    height = run.truth_quad_z - platform.height_m
    error = np.hypot(*(run.truth_quad_xy - run.truth_car_xy).T)
    cone = np.array([cone_radius_m(cfg.docking, h) for h in height])
    row_t = np.array([row["t"] for row in run.rows])
    idx = np.clip(np.searchsorted(row_t, run.truth_t_s, side="right") - 1, 0, len(row_t) - 1)
    states = [run.rows[i]["mission"] for i in idx]
    first = next((e for e in r.run.docking_events if e.kind != "detach"), None)
    contact = first.t_s - r.run.chase_start_s if first is not None else math.nan
    title = (f"land-on-car, {name} {speed:g} m/s, {faults}, {args.autopilot}: {r.outcome}, {r.offset_m:.3f} m from "
             f"the roof centre, {r.vz_m_s:.2f} m/s down, {r.vxy_rel_m_s:.2f} m/s across")
    plot_landing(t, height, error, cone, states, contact, args.plot, title)
    print(title)
    print(f"wrote {args.plot}")
    return 0


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=5)
    ap.add_argument("--first-seed", type=int, default=0, help="seeds first-seed .. first-seed + seeds - 1")
    ap.add_argument("--autopilot", default="px4", choices=("px4", "ardupilot"))
    ap.add_argument("--world", default="stock", choices=("stiff", "stock"),
                    help="sitl_mock world (stock, the default: upstream tuning, estimate noise; "
                         "stiff: the controller the first landings were measured on)")
    ap.add_argument("--faults", default="clean,rc-lab",
                    help="link presets of the grid ('': no grid, the extra rows only)")
    ap.add_argument("--tracks", default="straight,circle")
    ap.add_argument("--speeds", default="1,2,3")
    ap.add_argument("--silence", type=float, default=0.8, metavar="S",
                    help="extra rows: the car silent S s in the middle of the first descent (0: none)")
    ap.add_argument("--plot", metavar="PNG", help="fly one landing (--tracks/--speeds/--faults: the first of each, "
                    "seed 0) and draw its height and error against time instead of the table")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                    help="override one config key as `chase sim --set` does (repeatable), e.g. "
                         "planner.flavour_tuning=none")
    args = ap.parse_args(argv)
    platform = RoofPlatform()
    cfg = bench_config(args.set, platform)
    if args.plot:
        return plot_one(cfg, platform, args)
    b = TOUCHDOWN_BOUNDS
    print(f"land-on-car, {args.autopilot} ({args.world} world), seeds {args.first_seed}..{args.first_seed + args.seeds - 1}; "
          f"bounds: "
          f"<= {b['offset_m']} m from the roof centre, <= {b['vz_m_s']} m/s down, <= {b['vxy_rel_m_s']} m/s across")
    print("| track | speed | link | landed | max offset | max v_down | max v_rel | median request->touchdown "
          "| aborts | failures |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    wall0, cpu0 = time.perf_counter(), time.process_time()
    total, ok = 0, 0
    for faults in args.faults.split(",") if args.faults else ():
        for name in args.tracks.split(","):
            for speed in (float(s) for s in args.speeds.split(",")):
                results, not_flown = [], []
                for seed in range(args.first_seed, args.first_seed + args.seeds):
                    try:
                        results.append(fly_land_on_car(cfg, track(name, speed), seed=seed, autopilot=args.autopilot,
                                                       world=args.world, faults=faults, platform=platform))
                    except RunNotFlown as exc:
                        not_flown.append(f"seed {seed}: {exc}")
                        print(f"    not flown: {name} {speed:g} m/s {faults} seed {seed}: {exc}", file=sys.stderr)
                landed = [r for r in results if r.success]
                contacts = [r for r in results if math.isfinite(r.offset_m)]
                aborts: Counter = Counter()
                for r in results:
                    aborts.update(r.aborts)
                failures = Counter(r.outcome for r in results if not r.success)
                if not_flown:
                    failures["not flown (arming refused)"] += len(not_flown)
                failsafes = sum(r.autopilot_failsafe for r in results)
                total += len(results)
                ok += len(landed)

                def worst(key: str, contacts: list = contacts) -> str:
                    vals = [getattr(r, key) for r in contacts]
                    return f"{max(vals):.3f}" if vals else "-"

                times = [r.request_to_touchdown_s for r in landed]
                median = f"{float(np.median(times)):.1f} s" if times else "-"
                print(f"| {name} | {speed:g} m/s | {faults} | {len(landed)}/{len(results)}"
                      f"{f' (+{len(not_flown)} not flown)' if not_flown else ''} | {worst('offset_m')} m "
                      f"| {worst('vz_m_s')} m/s | {worst('vxy_rel_m_s')} m/s | {median} "
                      f"| {', '.join(f'{k} {v}' for k, v in sorted(aborts.items())) or '0'} "
                      f"| {', '.join(f'{k} {v}' for k, v in sorted(failures.items())) or '-'}"
                      f"{f' (autopilot failsafe seen: {failsafes})' if failsafes else ''} |", flush=True)
                for r in results:
                    for t_s, reason in r.abort_log:
                        print(f"    abort: {name} {speed:g} m/s {faults}: {reason} at t={t_s:.1f} s", file=sys.stderr)
    if args.silence > 0.0:
        # The abort and the retry, on purpose: the car falls silent 2 s into the first descent.
        for name in args.tracks.split(","):
            results = [fly_land_on_car(cfg, track(name, 1.0), seed=seed, autopilot=args.autopilot, world=args.world,
                                       platform=platform, silence_s=args.silence)
                       for seed in range(args.first_seed, args.first_seed + args.seeds)]
            aborts: Counter = Counter()
            for r in results:
                aborts.update(r.aborts)
            landed = sum(r.success for r in results)
            total += len(results)
            ok += landed
            times = [r.request_to_touchdown_s for r in results if r.success]
            print(f"| {name}, car silent {args.silence:g} s mid-descent | 1 m/s | clean | {landed}/{len(results)} "
                  f"| {max(r.offset_m for r in results):.3f} m | {max(r.vz_m_s for r in results):.3f} m/s "
                  f"| {max(r.vxy_rel_m_s for r in results):.3f} m/s "
                  f"| {float(np.median(times)):.1f} s | {', '.join(f'{k} {v}' for k, v in sorted(aborts.items()))} "
                  f"| {', '.join(sorted(r.outcome for r in results if not r.success)) or '-'} |", flush=True)
    print(f"\n{ok}/{total} landings ({100.0 * ok / max(total, 1):.1f} %), {time.perf_counter() - wall0:.0f} s wall, "
          f"{time.process_time() - cpu0:.0f} s CPU")
    return 0


if __name__ == "__main__":
    sys.exit(main())
