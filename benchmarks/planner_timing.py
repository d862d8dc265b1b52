"""Planner cycle time: PIQP's KKT backends at N = 20, 40, 80, and N = 20 beside OSQP, in one run.

Run: nice -n 10 .venv/bin/python benchmarks/planner_timing.py [--cycles 400] [--horizons 20,40,80] [--json]
(needs the 'bench' extra for OSQP: pip install -e '.[bench]'). `chase bench --part timing` is the
older per-horizon table (PIQP's QP beside OSQP at several tolerances).

1. Backends: one planner per backend, fed the same chase (the `random` scenario's car, seed 0;
   each solve starts from the first backend's plan one step on), the backends interleaved cycle
   by cycle in alternating order so machine load hits both alike. Per backend: the planning
   cycle's wall time (prediction + reference + QP update + solve, `time.perf_counter`) and PIQP's
   own solve time, median and p90, and the cycle's CPU time (`time.process_time`: what a quiet
   machine would see, without the waits for the other processes); and how far apart their
   answers are (first input, planned positions).
2. N = 20, the default backend beside OSQP: the same planning cycle with the hard QP handed to a
   warm-started OSQP instead (same matrices, `planner.tracking_qp.qp_instance`), at two
   tolerances, with each one's first-input error against a 1e-10 PIQP solve.
Figures only: nothing here is asserted; ratios within one run are what the load leaves comparable.
``--json`` prints the figures as one JSON line instead (for `benchmarks/planner_side_by_side.py`,
which runs this file against two trees alternately).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import time

import numpy as np
import scipy.sparse as sp

from companion.bench import _chase_problems
from companion.sim import lockstep_config
from planner.config import PlannerConfig
from planner.mpc import DEFAULT_KKT_SOLVER, QpSolution, TrackingMpc
from planner.planner import Planner
from planner.tracking_qp import qp_instance
from planner.types import PlanStatus

BACKENDS = ("sparse_ldlt", "sparse_multistage")


def _timed_cycle(planner: Planner, car, t: float, x: np.ndarray, wall_s: list[float], cpu_s: list[float]):
    """One planner cycle (car update + plan) at ``t`` from ``x``; its wall and CPU time appended."""
    t0, c0 = time.perf_counter(), time.process_time()
    planner.update_car(car)
    res = planner.plan(t, x)
    cpu_s.append(time.process_time() - c0)
    wall_s.append(time.perf_counter() - t0)
    return res


def _config(horizon: int) -> PlannerConfig:
    base = lockstep_config(PlannerConfig())
    return dataclasses.replace(base, mpc=dataclasses.replace(base.mpc, horizon=horizon))


def _ms(a: list[float], q: float) -> float:
    return 1e3 * float(np.percentile(a, q))


def _start(cfg: PlannerConfig, car) -> np.ndarray:
    x = np.zeros(10)
    x[0], x[4], x[8] = car.p_m[0], car.p_m[1], cfg.follow_height_m
    return x


def backends(horizon: int, cycles: int) -> dict:
    cfg = _config(horizon)
    planners = {b: Planner(cfg, kkt_solver=b) for b in BACKENDS}
    cars = _chase_problems(cfg, cycles, seed=0)
    x = _start(cfg, cars[0])
    cycle = {b: [] for b in BACKENDS}
    cpu = {b: [] for b in BACKENDS}
    qp = {b: [] for b in BACKENDS}
    du0, dplan, soft = 0.0, 0.0, 0
    for k, car in enumerate(cars):
        t = k * cfg.mpc.dt_s
        order = BACKENDS if k % 2 == 0 else BACKENDS[::-1]
        res = {}
        for b in order:
            res[b] = _timed_cycle(planners[b], car, t, x, cycle[b], cpu[b])
            qp[b].append(res[b].solve_time_s)
        a, m = res[BACKENDS[0]], res[BACKENDS[1]]
        soft += a.status is not PlanStatus.OPTIMAL
        du0 = max(du0, float(np.max(np.abs(a.inputs[0, :2] - m.inputs[0, :2]))))
        dplan = max(dplan, float(np.max(np.abs(a.states[:, [0, 4, 8]] - m.states[:, [0, 4, 8]]))))
        x = a.states[1]
    row = {"horizon": horizon, "cycles": cycles, "not_optimal": soft, "u0_diff_max_rad": du0, "plan_diff_max_m": dplan}
    for b in BACKENDS:
        row[b] = {"cycle_median_ms": _ms(cycle[b], 50), "cycle_p90_ms": _ms(cycle[b], 90),
                  "cycle_p95_ms": _ms(cycle[b], 95), "cycle_cpu_median_ms": _ms(cpu[b], 50),
                  "cycle_cpu_p95_ms": _ms(cpu[b], 95),
                  "qp_median_ms": _ms(qp[b], 50), "qp_p90_ms": _ms(qp[b], 90)}
    return row


class OsqpMpc:
    """The planner's hard QP solved by a warm-started OSQP (the soft QP is not given to it)."""

    def __init__(self, mpc: TrackingMpc, eps: float) -> None:
        import osqp

        self.mpc, self.n = mpc, mpc.n
        h = mpc.qp.hard
        nz = h.p.shape[0]
        self.big = 1e30
        a = sp.vstack([h.a, h.g, sp.eye(nz, format="csc")]).tocsc()
        lo, hi = self._bounds(h.c, mpc.qp.b, h.h_u)
        self.solver = osqp.OSQP()
        self.solver.setup(sp.triu(h.p, format="csc"), h.c, a, lo, hi, eps_abs=eps, eps_rel=eps, warm_starting=True,
                          polishing=False, verbose=False, max_iter=20000)

    def _bounds(self, c, b, h_u):
        h, big = self.mpc.qp.hard, self.big
        lo = np.r_[b, np.maximum(h.h_l, -big), np.where(np.isfinite(h.x_l), h.x_l, -big)]
        hi = np.r_[b, h_u, np.where(np.isfinite(h.x_u), h.x_u, big)]
        return lo, hi

    def solve(self, x0, reference, car_p_m, bf_radius_m) -> QpSolution:
        q = qp_instance(self.mpc.qp, self.mpc.model, x0, reference, car_p_m, bf_radius_m)
        lo, hi = self._bounds(q.hard.c, q.b, q.hard.h_u)
        self.solver.update(q=q.hard.c, l=lo, u=hi)
        out = self.solver.solve(raise_error=False)
        z = out.x
        if z is None or not np.all(np.isfinite(z)) or out.info.status_val not in (1, 2):
            return QpSolution(False, str(out.info.status), None, None, math.inf, int(out.info.iter), out.info.run_time)
        h = q.hard
        states = np.empty((self.n + 1, 10))
        states[0] = x0
        states[1:] = z[h.ix[1:]]
        return QpSolution(True, "solved", states, z[h.iu], 0.0, int(out.info.iter), float(out.info.run_time))


def beside_osqp(cycles: int, eps_list: tuple[float, ...] = (1e-4, 1e-6)) -> dict:
    cfg = _config(20)
    names = [DEFAULT_KKT_SOLVER] + [f"osqp eps={e:g}" for e in eps_list]
    planners = {DEFAULT_KKT_SOLVER: Planner(cfg, kkt_solver=DEFAULT_KKT_SOLVER)}
    for e, name in zip(eps_list, names[1:]):
        p = Planner(cfg, kkt_solver=DEFAULT_KKT_SOLVER)
        p.mpc = OsqpMpc(p.mpc, e)  # type: ignore[assignment]
        planners[name] = p
    reference = Planner(cfg, kkt_solver="sparse_ldlt")
    for s in (solver.settings for solver in reference.mpc.solvers):
        s.eps_abs = s.eps_rel = s.eps_duality_gap_abs = s.eps_duality_gap_rel = 1e-10
        s.max_iter = 300
    cars = _chase_problems(cfg, cycles, seed=0)
    x = _start(cfg, cars[0])
    cycle = {n: [] for n in names}
    cpu = {n: [] for n in names}
    err = {n: [] for n in names}
    for k, car in enumerate(cars):
        t = k * cfg.mpc.dt_s
        reference.update_car(car)
        ref = reference.plan(t, x)
        order = names if k % 2 == 0 else names[::-1]
        res = {}
        for n in order:
            res[n] = _timed_cycle(planners[n], car, t, x, cycle[n], cpu[n])
        if ref.status is PlanStatus.OPTIMAL:
            for n in names:
                if res[n].status is PlanStatus.OPTIMAL:
                    err[n].append(float(np.max(np.abs(res[n].inputs[0, :2] - ref.inputs[0, :2]))))
        x = res[DEFAULT_KKT_SOLVER].states[1]
    return {n: {"cycle_median_ms": _ms(cycle[n], 50), "cycle_p90_ms": _ms(cycle[n], 90),
                "cycle_p95_ms": _ms(cycle[n], 95), "cycle_cpu_median_ms": _ms(cpu[n], 50),
                "cycle_cpu_p95_ms": _ms(cpu[n], 95),
                "u0_err_p99_rad": float(np.percentile(err[n], 99)) if err[n] else math.nan} for n in names}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cycles", type=int, default=400)
    ap.add_argument("--horizons", default="20,40,80")
    ap.add_argument("--json", action="store_true", help="one JSON line of every figure instead of the tables")
    args = ap.parse_args(argv)
    horizons = [int(h) for h in args.horizons.split(",")]
    if args.json:
        out: dict = {"cycles": args.cycles, "backends": [backends(n, args.cycles) for n in horizons]}
        try:
            import osqp  # noqa: F401
        except ImportError:
            out["beside_osqp"] = None
        else:
            out["beside_osqp"] = beside_osqp(args.cycles)
        print(json.dumps(out))
        return 0
    print(f"PIQP KKT backends ({args.cycles} cycles of the random chase, seed 0; default: {DEFAULT_KKT_SOLVER})")
    print(f"{'N':>4} {'backend':>18} {'cycle med':>10} {'cycle p95':>10} {'CPU med':>9} {'QP med':>8} {'QP p90':>8}"
          "   answers")
    for n in horizons:
        row = backends(n, args.cycles)
        base = row[BACKENDS[1]]["cycle_median_ms"]
        for b in BACKENDS:
            r = row[b]
            note = (f"|du0| <= {row['u0_diff_max_rad']:.1e} rad, |dp| <= {row['plan_diff_max_m']:.1e} m"
                    if b == BACKENDS[0] else f"ldlt/multistage cycle {row[BACKENDS[0]]['cycle_median_ms'] / base:.2f}")
            print(f"{n:>4} {b:>18} {r['cycle_median_ms']:>8.3f}ms {r['cycle_p95_ms']:>8.3f}ms "
                  f"{r['cycle_cpu_median_ms']:>7.3f}ms "
                  f"{r['qp_median_ms']:>6.3f}ms {r['qp_p90_ms']:>6.3f}ms   {note}")
    try:
        import osqp  # noqa: F401
    except ImportError:
        print("OSQP not installed: pip install -e '.[bench]' for the side-by-side")
        return 0
    print(f"\nN = 20 planning cycle, {args.cycles} cycles, the same chase: PIQP ({DEFAULT_KKT_SOLVER}) beside OSQP "
          "(warm-started, hard QP)")
    for name, r in beside_osqp(args.cycles).items():
        print(f"{name:>22}: cycle median {r['cycle_median_ms']:.3f} ms (CPU {r['cycle_cpu_median_ms']:.3f} ms), "
              f"p95 {r['cycle_p95_ms']:.3f} ms, "
              f"first-input error p99 {r['u0_err_p99_rad']:.1e} rad")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
