"""Where one planning cycle's CPU goes: PIQP's own time against the Python parts around it.

Run (per tree, e.g. alternately in two checkouts)::

    PYTHONPATH=$PWD nice -n 10 .venv/bin/python benchmarks/planner_parts.py [--horizon 20] [--cycles 600] [--runs 3]

The chase of `benchmarks/planner_timing.py` (the `random` car of seed 0, the planner fed its own
plan one step on), ``--runs`` times from the start; `time.process_time` around ``update_car``,
``plan`` and, inside ``plan``, the predictor, the follow offset, the initial state, the
reference, `TrackingMpc.solve` and the convergence monitor (the wrappers' own cost is in the
parts that hold them); PIQP's time is its own ``info.run_time``. Prints the median of each, us.
"""

from __future__ import annotations

import argparse
import collections
import sys
import time
from pathlib import Path
from typing import Any, Callable

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from companion.bench import _chase_problems  # noqa: E402
from planner.planner import Planner  # noqa: E402
from planner.predictors import make_predictor  # noqa: E402
from planner_timing import _config, _start  # noqa: E402


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--horizon", type=int, default=20)
    ap.add_argument("--cycles", type=int, default=600)
    ap.add_argument("--runs", type=int, default=3)
    args = ap.parse_args(argv)
    cfg = _config(args.horizon)
    planner = Planner(cfg)
    spent: dict[str, list[float]] = collections.defaultdict(list)
    clock = time.process_time

    def wrap(obj: Any, name: str, label: str) -> None:
        f: Callable[..., Any] = getattr(obj, name)

        def timed(*a: Any, **k: Any) -> Any:
            c0 = clock()
            out = f(*a, **k)
            spent[label].append(clock() - c0)
            return out

        setattr(obj, name, timed)

    for obj, name, label in ((planner.offset, "goal", "offset goal"), (planner, "initial_state", "initial state"),
                             (planner, "reference", "reference"), (planner.mpc, "solve", "TrackingMpc.solve"),
                             (planner.monitor, "update", "convergence monitor")):
        wrap(obj, name, label)
    cars = _chase_problems(cfg, args.cycles, seed=0)
    for _ in range(args.runs):
        planner.previous = None
        planner.predictor = make_predictor(cfg)
        wrap(planner.predictor, "predict", "prediction")
        x = _start(cfg, cars[0])
        for k, car in enumerate(cars):
            c0 = clock()
            planner.update_car(car)
            spent["update_car"].append(clock() - c0)
            c0 = clock()
            res = planner.plan(k * cfg.mpc.dt_s, x)
            spent["plan"].append(clock() - c0)
            spent["PIQP run_time"].append(res.solve_time_s)
            x = res.states[1]
    med = {k: 1e6 * float(np.median(v)) for k, v in spent.items()}
    parts = ("prediction", "offset goal", "initial state", "reference", "TrackingMpc.solve")
    med["TrackingMpc.solve minus PIQP"] = med["TrackingMpc.solve"] - med["PIQP run_time"]
    med["rest of plan"] = med["plan"] - sum(med[p] for p in parts)
    med["cycle (update_car + plan)"] = med["update_car"] + med["plan"]
    print(f"N = {args.horizon}, {args.runs} x {args.cycles} cycles, CPU medians (us):")
    for k in ("PIQP run_time", "TrackingMpc.solve minus PIQP", "reference", "initial state", "rest of plan",
              "prediction", "offset goal", "update_car", "cycle (update_car + plan)"):
        print(f"{k:>32}: {med[k]:7.1f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
