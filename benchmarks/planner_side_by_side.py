"""Two trees' planners side by side in ONE process, cycle by cycle; optionally a 60 s circle's CPU per tree.

Run (from the newer tree; ``--before`` is e.g. a ``git archive`` of main unpacked in /tmp)::

    nice -n 10 .venv/bin/python benchmarks/planner_side_by_side.py --before /tmp/before \\
        [--cycles 600] [--horizons 20,40] [--repeats 3] [--sim 3]

The ``before`` tree's ``planner`` package is copied to a temporary directory as ``planner_before``
(its ``from planner.`` imports renamed: the package is pure, it imports nothing else of the
project) and imported beside this tree's ``planner``. At each horizon both planners are fed the
same chase as `benchmarks/planner_timing.py` (the `random` car of seed 0, each solve from this
tree's plan one step on), one cycle each in a seeded random order per cycle, so the machine's
load and the caches fall on all alike; at N = 20 this tree's planner with its hard QP handed to a warm-started OSQP
(`planner_timing.OsqpMpc`, eps 1e-4 and 1e-6) runs in the same loop. Per planner: the cycle's
wall and CPU time (median, p95), PIQP's own time, the cycle minus PIQP's time (the Python
around the QP), and whether the two trees' plans are equal bit for bit. ``--repeats`` runs the
whole loop that many times (medians of the per-run medians). ``--sim K`` then runs
`benchmarks/sim_planner_share.py` (a 60 s circle in process: CPU s, the part in `Planner.plan`
and `sample_plan`, the flight's digest) K times per tree in alternating order, each in its own
process. On a shared machine only
the ratios within one run compare (issue 11: "measured side by side").
"""

from __future__ import annotations

import argparse
import dataclasses
import importlib
import json
import os
import re
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from companion.bench import _chase_problems
from companion.sim import lockstep_config
from planner.config import PlannerConfig
from planner.planner import Planner
from planner.types import PlanStatus

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
from planner_timing import OsqpMpc  # noqa: E402  (this directory's benchmark, not a package)


def import_before(tree: Path) -> object:
    """The ``before`` tree's planner package, imported as ``planner_before``."""
    tmp = Path(tempfile.mkdtemp(prefix="planner_before_"))
    dst = tmp / "planner_before"
    shutil.copytree(tree / "planner", dst, ignore=shutil.ignore_patterns("__pycache__"))
    for f in dst.glob("*.py"):
        f.write_text(re.sub(r"\b(from|import) planner\.", r"\1 planner_before.", f.read_text()))
    sys.path.insert(0, str(tmp))
    return importlib.import_module("planner_before")


def _configs(horizon: int, before_config: object) -> tuple[PlannerConfig, object]:
    new = lockstep_config(PlannerConfig())
    new = dataclasses.replace(new, mpc=dataclasses.replace(new.mpc, horizon=horizon))
    old = before_config.PlannerConfig()  # type: ignore[attr-defined]
    solver = dataclasses.replace(old.mpc.solver, time_budget_s=0.0)  # lockstep_config, in the old tree's types
    old = dataclasses.replace(old, mpc=dataclasses.replace(old.mpc, horizon=horizon, solver=solver))
    return new, old


def run_once(horizon: int, cycles: int, mods: dict) -> dict:
    """One interleaved loop at ``horizon``: per planner its cycle times, PIQP times and plans."""
    new_cfg, old_cfg = _configs(horizon, mods["config"])
    planners = {"before": mods["planner"].Planner(old_cfg), "after": Planner(new_cfg)}
    if horizon == 20:
        for eps in (1e-4, 1e-6):
            p = Planner(new_cfg)
            p.mpc = OsqpMpc(p.mpc, eps)  # type: ignore[assignment]
            planners[f"after, OSQP eps {eps:g}"] = p
    cars = _chase_problems(new_cfg, cycles, seed=0)
    old_cars = [mods["types"].CarMeasurement(c.t_s, c.p_m, c.v_m_s, c.heading_rad, c.yaw_rate_rad_s) for c in cars]
    x = np.zeros(10)
    x[0], x[4], x[8] = cars[0].p_m[0], cars[0].p_m[1], new_cfg.follow_height_m
    names = list(planners)
    wall = {n: [] for n in names}
    cpu = {n: [] for n in names}
    qp = {n: [] for n in names}
    identical, optimal = True, 0
    rng = np.random.default_rng(horizon)
    for k in range(cycles):
        t = k * new_cfg.mpc.dt_s
        res = {}
        # A seeded random order each cycle: every planner follows every other (and itself: warm
        # caches) equally often on average. A fixed rotation or reversal favours one of them.
        for n in (names[i] for i in rng.permutation(len(names))):
            car = old_cars[k] if n == "before" else cars[k]
            p = planners[n]
            t0, c0 = time.perf_counter(), time.process_time()
            p.update_car(car)
            res[n] = p.plan(t, x)
            cpu[n].append(time.process_time() - c0)
            wall[n].append(time.perf_counter() - t0)
            qp[n].append(res[n].solve_time_s)
        a, b = res["after"], res["before"]
        identical &= (np.array_equal(a.states, b.states) and np.array_equal(a.inputs, b.inputs)
                      and np.array_equal(a.reference, b.reference) and a.status.value == b.status.value)
        optimal += a.status is PlanStatus.OPTIMAL
        x = a.states[1]
    out = {"horizon": horizon, "cycles": cycles, "identical": bool(identical), "optimal": optimal, "planners": {}}
    for n in names:
        w, c, q = (1e3 * np.asarray(v) for v in (wall[n], cpu[n], qp[n]))
        out["planners"][n] = {
            "median_ms": float(np.median(w)), "p95_ms": float(np.percentile(w, 95)),
            "cpu_median_ms": float(np.median(c)), "cpu_p95_ms": float(np.percentile(c, 95)),
            "qp_median_ms": float(np.median(q)), "python_median_ms": float(np.median(c - q)),
        }
    return out


def _sim(tree: Path) -> dict:
    env = dict(os.environ, PYTHONPATH=str(tree))
    out = subprocess.run([sys.executable, str(HERE / "sim_planner_share.py")], cwd=tree, env=env,
                         check=True, capture_output=True, text=True).stdout
    return json.loads(out.strip().splitlines()[-1])["inproc"]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--before", type=Path, required=True)
    ap.add_argument("--cycles", type=int, default=600)
    ap.add_argument("--horizons", default="20,40")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--sim", type=int, default=0, help="60 s in-process circles per tree (0: none)")
    args = ap.parse_args(argv)
    before = args.before.resolve()
    import_before(before)
    mods = {m: importlib.import_module(f"planner_before.{m}") for m in ("planner", "config", "types")}
    print(f"before: {before} (as planner_before); after: {Path(__file__).resolve().parents[1]}")
    for n in (int(h) for h in args.horizons.split(",")):
        runs = [run_once(n, args.cycles, mods) for _ in range(args.repeats)]
        print(f"\nN = {n}, {args.cycles} cycles x {args.repeats} runs; plans bit-identical before/after: "
              f"{all(r['identical'] for r in runs)}; optimal {runs[0]['optimal']}/{args.cycles}")
        print(f"{'planner':>24} {'median':>8} {'p95':>8} {'CPU med':>8} {'CPU p95':>8} {'QP med':>8} {'CPU-QP':>8}"
              "   (ms; median over runs)")
        med = {}
        for name in runs[0]["planners"]:
            med[name] = {k: float(np.median([r["planners"][name][k] for r in runs])) for k in runs[0]["planners"][name]}
            m = med[name]
            print(f"{name:>24} {m['median_ms']:8.3f} {m['p95_ms']:8.3f} {m['cpu_median_ms']:8.3f} {m['cpu_p95_ms']:8.3f} "
                  f"{m['qp_median_ms']:8.3f} {m['python_median_ms']:8.3f}")
        a, b = med["after"], med["before"]
        print(f"{'after / before':>24} {a['median_ms'] / b['median_ms']:8.3f} {a['p95_ms'] / b['p95_ms']:8.3f} "
              f"{a['cpu_median_ms'] / b['cpu_median_ms']:8.3f} {a['cpu_p95_ms'] / b['cpu_p95_ms']:8.3f} "
              f"{a['qp_median_ms'] / b['qp_median_ms']:8.3f} {a['python_median_ms'] / b['python_median_ms']:8.3f}")
        print("per run, N = %d median (before, after): %s" % (n, ", ".join(
            f"{r['planners']['before']['median_ms']:.3f}/{r['planners']['after']['median_ms']:.3f}" for r in runs)))
    if args.sim:
        trees = {"before": before, "after": Path(__file__).resolve().parents[1]}
        sims: dict[str, list[dict]] = {k: [] for k in trees}
        for i in range(args.sim):
            for name in (list(trees) if i % 2 == 0 else list(trees)[::-1]):
                sims[name].append(_sim(trees[name]))
                r = sims[name][-1]
                print(f"circle {i + 1} {name:>6}: CPU {r['cpu_s']:.2f} s, Planner.plan {r['plan_cpu_s']:.3f} s "
                      f"({r['plan_calls']} calls), sample_plan {r['sample_cpu_s']:.3f} s ({r['sample_calls']} calls)",
                      flush=True)
        for name, s in sims.items():
            cpu = [r["cpu_s"] for r in s]
            print(f"circle 60 s in process, {name:>6}: CPU s {', '.join(f'{c:.2f}' for c in cpu)} (median {np.median(cpu):.2f}"
                  f" = {s[0]['sim_s'] / np.median(cpu):.1f}x real time), Planner.plan median "
                  f"{np.median([r['plan_cpu_s'] for r in s]):.3f} s, sample_plan median "
                  f"{np.median([r['sample_cpu_s'] for r in s]):.3f} s, RMS/p95/max {s[0]['rms_m']:.4f}/"
                  f"{s[0]['p95_m']:.4f}/{s[0]['max_m']:.4f} m, digests {sorted({r['digest'] for r in s})}")
        for key in ("cpu_s", "plan_cpu_s", "sample_cpu_s"):
            b_cpu, a_cpu = (float(np.median([r[key] for r in sims[k]])) for k in trees)
            print(f"circle {key} after / before: {a_cpu / b_cpu:.3f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
