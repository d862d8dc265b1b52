"""MPC levers of issue 11, each a set of config overrides, flown on the whole scenario suite.

Run::

    nice -n 10 .venv/bin/python benchmarks/mpc_levers.py [--transport inproc|mavlink] [--world stock]
        [--autopilot px4] [--suite full|random|quick] [--variant NAME=KEY=VALUE;KEY=VALUE ...]
        [--no-default] [--no-follow] [--oracle] [--only circle:0,random:3]

What `chase sim --scenario S --seed N` flies (the companion's own loop in lock-step, 60 s, steady
state from 10 s, true horizontal error), once per variant: ``baseline`` is the default config,
each ``--variant`` adds ``--set`` style overrides (``planner.`` may be left off); ``follow`` is
the same config with ``planner.controller: follow`` (the feed-forward follower), the baseline to
beat. Suites: ``full`` = circle, random seeds 0-4, rc-driver seeds 0-1, figure8, outdoor (issue
11's rule for a lever); ``random`` = random 0-4; ``quick`` = circle, random 0, rc-driver 0,
outdoor. Prints RMS / p95 / max per run, and per variant the p95 ratio to the follower's on the
same run. Figures only, nothing asserted.
"""

from __future__ import annotations

import argparse
import math
import sys

import numpy as np

from companion.baselines_bench import baseline_run
from companion.config import ChaseConfig, load_config
from companion.mavlink_sim import MavlinkSimOptions, run_mavlink
from companion.sim import SimOptions, run_inproc
from sitl_mock.scenarios import make_scenario

SUITES = {
    "full": [("circle", 0)] + [("random", s) for s in range(5)] + [("rc-driver", 0), ("rc-driver", 1),
                                                                    ("figure8", 0), ("outdoor", 0)],
    "random": [("random", s) for s in range(5)],
    "quick": [("circle", 0), ("random", 0), ("rc-driver", 0), ("outdoor", 0)],
}


def _overrides(body: str) -> list[str]:
    out = []
    for kv in filter(None, (s.strip() for s in body.split(";"))):
        key = kv.split("=", 1)[0]
        out.append(kv if key.split(".")[0] in ("planner", "estimation", "link", "mission") else "planner." + kv)
    return out


def fly(cfg: ChaseConfig, scenario: str, seed: int, transport: str, world: str, autopilot: str,
        duration_s: float, oracle: bool = False) -> tuple[float, float, float]:
    """One flight; (RMS, p95, max) of the true horizontal error in steady state, m."""
    sc = make_scenario(scenario, seed=seed)
    if oracle:  # the MPC given the car's true future (over MAVLink, PX4 flavour: chase bench --part baselines)
        row = baseline_run(scenario, seed, world, "oracle", duration_s, cfg=cfg)
        return row["rms_m"], row["p95_m"], row["max_m"]
    if transport == "mavlink":
        run = run_mavlink(cfg, sc, MavlinkSimOptions(seed=seed, world=world, autopilot=autopilot,
                                                     duration_s=duration_s))
    else:
        run = run_inproc(cfg, sc, SimOptions(seed=seed, world=world, autopilot=autopilot, duration_s=duration_s))
    s = run.summary
    return s.rms_m, s.p95_m, s.max_m


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    ap.add_argument("--transport", choices=("inproc", "mavlink"), default="inproc")
    ap.add_argument("--world", default="stock")
    ap.add_argument("--autopilot", default="px4")
    ap.add_argument("--suite", choices=tuple(SUITES), default="full")
    ap.add_argument("--only", default="", help="comma list of scenario:seed, instead of --suite")
    ap.add_argument("--duration", type=float, default=60.0)
    ap.add_argument("--variant", action="append", default=[], help="NAME=KEY=VALUE;KEY=VALUE (planner. implied)")
    ap.add_argument("--no-default", action="store_true", help="skip the default-config MPC")
    ap.add_argument("--no-follow", action="store_true", help="skip the follower baseline")
    ap.add_argument("--oracle", action="store_true", help="also the oracle (MPC + the true car future; MAVLink, PX4)")
    ap.add_argument("--set", action="append", default=[], help="applied to every variant, follower included")
    args = ap.parse_args(argv)
    runs = ([(o.split(":")[0], int(o.split(":")[1])) for o in args.only.split(",")] if args.only
            else SUITES[args.suite])
    common = _overrides(";".join(args.set))
    variants: dict[str, list[str]] = {}
    if not args.no_follow:
        variants["follow"] = ["planner.controller=follow"]
    if not args.no_default:
        variants["baseline"] = []
    for v in args.variant:
        name, _, body = v.partition("=")
        variants[name] = _overrides(body)
    if args.oracle:
        variants["oracle"] = []
    print(f"{args.transport}, world {args.world}, {args.autopilot}, {args.duration:g} s: RMS / p95 / max (m)"
          + (f"; common {common}" if common else ""), flush=True)
    table: dict[str, dict[tuple[str, int], tuple[float, float, float]]] = {}
    for name, overrides in variants.items():
        cfg = load_config(None, common + overrides)
        table[name] = {}
        for scenario, seed in runs:
            r = fly(cfg, scenario, seed, args.transport, args.world, args.autopilot, args.duration, name == "oracle")
            table[name][(scenario, seed)] = r
            ratio = ""
            if "follow" in table and name != "follow" and (scenario, seed) in table["follow"]:
                ratio = f"   p95/follow {r[1] / table['follow'][(scenario, seed)][1]:.2f}"
            print(f"  {name:>14} {scenario:>9} {seed}: {r[0]:.3f} / {r[1]:.3f} / {r[2]:.3f}{ratio}", flush=True)
    print("summary: p95 per run (ratio to follow)", flush=True)
    header = "  " + " ".join(f"{s[:6]}{n}".rjust(12) for s, n in runs)
    print(f"{'':>14}{header}  geo-mean ratio")
    for name, rows in table.items():
        cells, ratios = [], []
        for key in runs:
            p95 = rows[key][1]
            f = table.get("follow", {}).get(key)
            if f is not None and name != "follow":
                ratios.append(p95 / f[1])
                cells.append(f"{p95:.3f}({p95 / f[1]:.2f})".rjust(12))
            else:
                cells.append(f"{p95:.3f}".rjust(12))
        gm = math.exp(float(np.mean(np.log(ratios)))) if ratios else math.nan
        print(f"{name:>14}  " + " ".join(cells) + f"  {gm:.3f}", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
