"""Benchmarks behind `chase bench` and `benchmarks/`: figures printed, never asserted in tests.

Three parts, each a function returning plain rows (lists of dicts):

* ``scenario_table``: every named scenario x predictor, seeded, 60 s, the tracking figures of
  DESIGN.md §4 (true quad vs true car), plus several seeds of ``random``;
* ``planner_timing``: the planning cycle (prediction + reference + QP update + solve) at several
  horizons on the problems a chase produces, with PIQP's QP time beside warm-started OSQP on the
  very same QPs, both against a 1e-10 reference solve for accuracy;
* ``sim_speed``: wall and CPU time of a 60 s circle simulation (take-off and chase), in process
  and over MAVLink lock-step.

OSQP comes from the ``bench`` extra and is imported here only.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import scipy.sparse as sp

from planner.config import PREDICTORS, PlannerConfig
from planner.planner import Planner
from planner.types import CarMeasurement, PlanStatus
from sitl_mock.scenarios import SCENARIO_NAMES, make_scenario

from companion.clock import cpu_time_s, wall_timer_s
from companion.sim import SimOptions, lockstep_config, run_inproc


def scenario_row(name: str, predictor: str, seed: int, duration_s: float, cfg: PlannerConfig | None = None,
                 world: str = "stock") -> dict:
    cfg = lockstep_config(dataclasses.replace(cfg or PlannerConfig(), predictor=predictor))
    scenario = make_scenario(name, seed=seed)
    run = run_inproc(cfg, scenario, SimOptions(duration_s=duration_s, seed=seed, world=world))
    s = run.summary
    return {
        "scenario": name,
        "world": world,
        "predictor": predictor,
        "seed": seed,
        "rms_m": s.rms_m,
        "p95_m": s.p95_m,
        "max_m": s.max_m,
        "infeasible_pct": 100.0 * s.infeasible_fraction,
        "fallback_pct": 100.0 * s.fallback_fraction,
        "solve_median_ms": s.solve_median_ms,
        "wall_s": run.wall_s,
    }


def scenario_table(duration_s: float = 60.0, seeds_random: int = 5, progress=None, world: str = "stock") -> list[dict]:
    rows = []
    jobs = [(n, p, 0) for n in SCENARIO_NAMES for p in PREDICTORS]
    jobs += [("random", "ctrv", s) for s in range(1, seeds_random)]
    for name, predictor, seed in jobs:
        rows.append(scenario_row(name, predictor, seed, duration_s, world=world))
        if progress is not None:
            progress(rows[-1])
    return rows


# ------------------------------------------------------------------------------ timing
def _chase_problems(cfg: PlannerConfig, cycles: int, seed: int):
    """Car measurements of the `random` scenario's true car, one per planning cycle."""
    scenario = make_scenario("random", seed=seed)
    dt = cfg.mpc.dt_s
    cars = []
    for k in range(cycles):
        c = scenario.car.state(k * dt)
        cars.append(CarMeasurement(k * dt, c.p_enu_m, c.v_enu_m_s, c.heading_rad, c.yaw_rate_rad_s))
    return cars


def osqp_available() -> bool:
    try:
        import osqp  # noqa: F401
    except ImportError:
        return False
    return True


def _osqp_solver(qp: dict, eps: float):
    import osqp

    n = qp["P"].shape[0]
    a = sp.vstack([qp["A"], qp["G"], sp.eye(n, format="csc")]).tocsc()
    big = 1e30
    lo = np.r_[qp["b"], np.maximum(qp["h_l"], -big), np.where(np.isfinite(qp["x_l"]), qp["x_l"], -big)]
    hi = np.r_[qp["b"], qp["h_u"], np.where(np.isfinite(qp["x_u"]), qp["x_u"], big)]
    solver = osqp.OSQP()
    solver.setup(
        sp.triu(qp["P"], format="csc"), qp["c"], a, lo, hi, eps_abs=eps, eps_rel=eps, warm_starting=True,
        polishing=False, verbose=False, max_iter=20000,
    )
    return solver, qp["A"].shape[0], qp["G"].shape[0]


def planner_timing(
    horizon: int, cycles: int = 600, seed: int = 0, osqp_eps: tuple[float, ...] = (1e-4, 1e-5, 1e-6, 1e-7, 1e-8)
) -> dict:
    """Cycle and QP times at one horizon, PIQP vs warm-started OSQP on the same hard QPs."""
    base = lockstep_config(PlannerConfig())
    cfg = dataclasses.replace(base, mpc=dataclasses.replace(base.mpc, horizon=horizon))
    planner = Planner(cfg, kkt_solver="sparse_ldlt")
    reference = Planner(cfg, kkt_solver="sparse_ldlt")
    for s in (solver.settings for solver in reference.mpc.solvers):
        s.eps_abs = s.eps_rel = s.eps_duality_gap_abs = s.eps_duality_gap_rel = 1e-10
        s.max_iter = 300
    cars = _chase_problems(cfg, cycles, seed)
    x = np.zeros(10)
    x[0], x[4], x[8] = cars[0].p_m[0], cars[0].p_m[1], cfg.follow_height_m
    cycle_s, solve_s, iters, err_piqp = [], [], [], []
    soft_cycles = 0
    osqp_solvers: dict[float, tuple] = {}
    osqp_s = {e: [] for e in osqp_eps}
    osqp_err = {e: [] for e in osqp_eps}
    osqp_iter = {e: [] for e in osqp_eps}
    for k, car in enumerate(cars):
        t = k * cfg.mpc.dt_s
        t0 = wall_timer_s()
        planner.update_car(car)
        res = planner.plan(t, x)
        cycle_s.append(wall_timer_s() - t0)
        solve_s.append(res.solve_time_s)
        iters.append(res.iterations)
        reference.update_car(car)
        ref = reference.plan(t, x)
        x_next = res.states[1]
        if res.status is not PlanStatus.OPTIMAL or ref.status is not PlanStatus.OPTIMAL:
            # The hard QP was infeasible: PIQP solved the soft one, which OSQP is not given here.
            soft_cycles += 1
            x = x_next
            continue
        u_ref = ref.inputs[0]
        err_piqp.append(float(np.max(np.abs(res.inputs[0, :2] - u_ref[:2]))))
        qp = planner.mpc.hard_qp()
        for eps in osqp_eps:
            if eps not in osqp_solvers:
                osqp_solvers[eps] = _osqp_solver(qp, eps)
            solver, n_eq, n_g = osqp_solvers[eps]
            big = 1e30
            lo = np.r_[qp["b"], np.maximum(qp["h_l"], -big), np.where(np.isfinite(qp["x_l"]), qp["x_l"], -big)]
            hi = np.r_[qp["b"], qp["h_u"], np.where(np.isfinite(qp["x_u"]), qp["x_u"], big)]
            t1 = wall_timer_s()
            solver.update(q=qp["c"], l=lo, u=hi)
            out = solver.solve(raise_error=False)
            osqp_s[eps].append(wall_timer_s() - t1)
            osqp_iter[eps].append(out.info.iter)
            z = out.x
            osqp_err[eps].append(float(np.max(np.abs(z[qp["iu0"][:2]] - u_ref[:2]))) if z is not None else math.inf)
        x = x_next
    ms = lambda a, q: 1e3 * float(np.percentile(a, q))  # noqa: E731
    row = {
        "horizon": horizon,
        "dt_s": cfg.mpc.dt_s,
        "cycles": cycles,
        "soft_cycles": soft_cycles,  # hard QP infeasible: not in the PIQP/OSQP comparison
        "cycle_median_ms": ms(cycle_s, 50),
        "cycle_p99_ms": ms(cycle_s, 99),
        "piqp_qp_median_ms": ms(solve_s, 50),
        "piqp_qp_p99_ms": ms(solve_s, 99),
        "piqp_iterations_mean": float(np.mean(iters)),
        "piqp_u0_err_p99_rad": float(np.percentile(err_piqp, 99)),
        "osqp": [
            {
                "eps": eps,
                "qp_median_ms": ms(osqp_s[eps], 50),
                "qp_p99_ms": ms(osqp_s[eps], 99),
                "iterations_mean": float(np.mean(osqp_iter[eps])),
                "u0_err_p99_rad": float(np.percentile(osqp_err[eps], 99)),
            }
            for eps in osqp_eps
        ],
    }
    return row


def sim_speed(duration_s: float = 60.0, world: str = "stock", transports: tuple[str, ...] = ("inproc", "mavlink")) -> dict:
    """A ``duration_s`` circle (take-off and chase) on ``world`` over each transport: simulated s per wall and CPU s.

    The CPU figure (``time.process_time`` of this process: the companion and, in lock-step, the
    mock too) is the one to compare on a loaded machine (issue 10's goals: >= 60x in process,
    >= 25x over MAVLink); wall time also counts the other processes' load. The top-level keys are
    the in-process run's (as before), ``transports`` holds one entry per transport.
    """
    from companion.config import ChaseConfig
    from companion.mavlink_sim import MavlinkSimOptions, run_mavlink

    out: dict = {"scenario": "circle", "world": world, "duration_s": duration_s, "transports": {}}
    for transport in transports:
        scenario = make_scenario("circle", seed=0)
        cpu0 = cpu_time_s()
        if transport == "inproc":
            run = run_inproc(lockstep_config(PlannerConfig()), scenario, SimOptions(duration_s=duration_s, world=world))
        elif transport == "mavlink":
            run = run_mavlink(ChaseConfig(), scenario, MavlinkSimOptions(duration_s=duration_s, world=world))
        else:
            raise ValueError(f"transport: expected inproc or mavlink, got {transport!r}")
        cpu_s = cpu_time_s() - cpu0
        # The whole flight is simulated (take-off and chase), so the speed-up is over all of it.
        out["transports"][transport] = {
            "simulated_s": run.simulated_s, "wall_s": run.wall_s, "speedup": run.simulated_s / run.wall_s,
            "cpu_s": cpu_s, "cpu_speedup": run.simulated_s / cpu_s, "rms_m": run.summary.rms_m}
    out.update(out["transports"].get("inproc", {}))
    return out
