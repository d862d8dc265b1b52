"""MPC levers of issue 11, each behind a config flag, measured on sitl_mock's stock tuning.

Run: nice -n 10 .venv/bin/python benchmarks/mpc_levers.py [--seeds 0-4] [--set planner.KEY=VALUE ...]

What `chase sim --scenario random --seed S` flies (over MAVLink in lock-step, the companion's
own loop, PX4 flavour, 60 s, steady state from 10 s), with the mock's autopilot at its "stock"
tuning (`sitl_mock.params.TUNINGS`; passed to `MockWorld` here, whatever the world's default),
once with the default config and once per ``--set`` variant; prints RMS / p95 / max of the true
horizontal error per seed and their means. Figures only, nothing asserted.
"""

from __future__ import annotations

import argparse
import dataclasses
import functools

import numpy as np
import yaml

from companion import mavlink_sim
from companion.config import ChaseConfig
from sitl_mock.scenarios import make_scenario

VARIANTS = {"baseline": {}, "car_relative": {"reference_path": "car_relative"}}


def _seeds(text: str) -> list[int]:
    if "-" in text:
        lo, hi = text.split("-")
        return list(range(int(lo), int(hi) + 1))
    return [int(s) for s in text.split(",")]


def fly(planner_overrides: dict, seed: int, tuning: str, scenario: str = "random") -> tuple[float, float, float]:
    cfg = ChaseConfig()
    cfg = dataclasses.replace(cfg, planner=dataclasses.replace(cfg.planner, **planner_overrides))
    world = mavlink_sim.MockWorld
    mavlink_sim.MockWorld = functools.partial(world, tuning=tuning)  # type: ignore[misc]
    try:
        run = mavlink_sim.run_mavlink(cfg, make_scenario(scenario, seed=seed), mavlink_sim.MavlinkSimOptions(seed=seed))
    finally:
        mavlink_sim.MockWorld = world  # type: ignore[misc]
    s = run.summary
    return s.rms_m, s.p95_m, s.max_m


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", default="0-4")
    ap.add_argument("--tuning", default="stock")
    ap.add_argument("--scenario", default="random")
    ap.add_argument("--variant", action="append", default=[],
                    help="NAME=KEY:VALUE[,KEY:VALUE]: planner overrides (YAML values); default: "
                         + ", ".join(VARIANTS))
    ap.add_argument("--only-given", action="store_true", help="fly only the --variant ones")
    args = ap.parse_args(argv)
    variants = {} if args.only_given else dict(VARIANTS)
    for v in args.variant:
        name, _, body = v.partition("=")
        variants[name] = {k: yaml.safe_load(val) for k, val in (kv.split(":", 1) for kv in body.split(","))}
    seeds = _seeds(args.seeds)
    print(f"{args.scenario} over MAVLink, PX4 flavour, tuning {args.tuning}, seeds {seeds}: RMS / p95 / max (m)")
    for name, overrides in variants.items():
        rows = []
        for seed in seeds:
            rows.append(fly(overrides, seed, args.tuning, args.scenario))
            r = rows[-1]
            print(f"  {name:>14} seed {seed}: {r[0]:.3f} / {r[1]:.3f} / {r[2]:.3f}", flush=True)
        m = np.mean(rows, axis=0)
        print(f"  {name:>14} mean:   {m[0]:.3f} / {m[1]:.3f} / {m[2]:.3f}   (worst max {max(r[2] for r in rows):.3f})",
              flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
