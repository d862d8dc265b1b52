"""`chase bench --part baselines`: the MPC beside the follower baselines (issue 11).

Table: scenario (``circle``, ``random`` seeds 0-9, ``rc-driver`` seeds 0-4, ``figure8``,
``outdoor``) x world (sitl_mock tuning ``stock`` / ``stiff``) x controller (``mpc``, ``follow``,
``px4-like``, ``ardupilot-like``, ``oracle``; `planner.controllers`). Every run is the real
companion over MAVLink against sitl_mock in lock-step (`companion.mavlink_sim.run_mavlink`), the
same car, filters, link and vehicle; only the controller changes. Figures: RMS / p95 / max of
the TRUE horizontal error from ``steady_after_s`` after the chase starts (`companion.metrics`),
and each controller's ratio to the MPC's on the same run.

Each world flies the planner model `chase identify` fitted in it, as an operator puts their
vehicle's fit in config: ``stock`` the flavour's preset (``planner.model_preset: auto``),
``stiff`` the ``stiff`` preset (`WORLD_MODEL_PRESETS`; fitted on a stiff-world run the table does
not score, planner/config.py ``NAMED_MODELS``, with its planner settings ``NAMED_TUNING``). A
config whose ``model_preset`` is not ``auto`` keeps its own in every world. The row names the preset (``model_preset``).

``mpc`` and ``follow`` are built by the loop from ``planner.controller`` (the flight path); the
bench-only baselines are swapped in before the chase starts (``before_chase``), the oracle with
the scenario's true car trajectory as its future.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Callable

import numpy as np

from companion.config import ChaseConfig
from companion.mavlink_sim import MavlinkSimOptions, run_mavlink
from planner.config import ModelPreset, is_controller
from planner.controllers import BASELINES, make_baseline
from sitl_mock.scenarios import make_scenario

WORLDS = ("stock", "stiff")
SCENARIO_SEEDS: dict[str, tuple[int, ...]] = {
    "circle": (0,),
    "random": tuple(range(10)),
    "rc-driver": tuple(range(5)),
    "figure8": (0,),
    "outdoor": (0,),
}
METRICS = ("rms_m", "p95_m", "max_m")

# Issue 11's targets (true positions, steady state, default world = stock).
TARGET_ABS = {"circle": {"max_m": 0.05}, "random": {"p95_m": 0.10, "max_m": 0.20},
              "rc-driver": {"p95_m": 0.40, "max_m": 0.80}, "outdoor": {"p95_m": 1.0}}
TARGET_VS_BASELINE = {"stock": 0.8, "stiff": 1.0}  # MPC p95 / best non-oracle baseline p95
TARGET_VS_ORACLE_RANDOM = 1.5  # MPC p95 / oracle p95 on random
# The planner model each world flies when the config leaves planner.model_preset at auto (module docstring).
WORLD_MODEL_PRESETS: dict[str, ModelPreset] = {"stiff": "stiff"}


def world_config(cfg: ChaseConfig, world: str) -> ChaseConfig:
    """``cfg`` with the planner model `chase identify` fitted in ``world`` (`WORLD_MODEL_PRESETS`),
    when ``planner.model_preset`` is ``auto``; ``cfg`` itself otherwise."""
    preset = WORLD_MODEL_PRESETS.get(world)
    if preset is None or cfg.planner.model_preset != "auto":
        return cfg
    return dataclasses.replace(cfg, planner=dataclasses.replace(cfg.planner, model_preset=preset))


def _car_future(world) -> Callable[[float], tuple]:
    def future(t_s: float):
        c = world.scenario.car.state(max(t_s, 0.0))
        return np.asarray(c.p_enu_m, dtype=float), np.asarray(c.v_enu_m_s, dtype=float), \
            np.asarray(c.a_enu_m_s2, dtype=float)
    return future


def baseline_run(scenario: str, seed: int, world: str, controller: str, duration_s: float = 60.0,
                 steady_after_s: float = 10.0, cfg: ChaseConfig | None = None, progress=None) -> dict:
    """One flight of ``controller`` on ``scenario``/``seed`` in ``world``; a row of figures."""
    if controller not in BASELINES:
        raise ValueError(f"unknown controller {controller!r}; known: {', '.join(BASELINES)}")
    cfg = world_config(cfg or ChaseConfig(), world)
    before = None
    if is_controller(controller):
        cfg = dataclasses.replace(cfg, planner=dataclasses.replace(cfg.planner, controller=controller))
    else:
        def before(app, w):
            app.loop.planner = make_baseline(controller, app.planner_cfg, future=_car_future(w))
    opts = MavlinkSimOptions(duration_s=duration_s, seed=seed, steady_after_s=steady_after_s, world=world)
    run = run_mavlink(cfg, make_scenario(scenario, seed=seed), opts, progress=progress, before_chase=before)
    s = run.summary
    return {"scenario": scenario, "seed": seed, "world": world, "controller": controller, "rms_m": s.rms_m,
            "p95_m": s.p95_m, "max_m": s.max_m, "fallback_pct": 100.0 * s.fallback_fraction,
            "solve_median_ms": s.solve_median_ms, "final_state": run.final_state, "wall_s": run.wall_s,
            "duration_s": duration_s, "model_preset": cfg.planner.model_preset}


def jobs(scenarios=None, seeds=None, worlds=WORLDS, controllers=BASELINES) -> list[tuple[str, int, str, str]]:
    """(scenario, seed, world, controller); ``seeds`` overrides every scenario's.

    Seeds are interleaved across scenarios (every scenario's first seed, then every second
    seed, ...), so a table stopped early still covers every scenario and world.
    """
    per: list[list[tuple[str, int]]] = []
    for name in scenarios or SCENARIO_SEEDS:
        if name not in SCENARIO_SEEDS:
            raise ValueError(f"unknown scenario {name!r}; known: {', '.join(SCENARIO_SEEDS)}")
        per.append([(name, int(seed)) for seed in (SCENARIO_SEEDS[name] if seeds is None else seeds)])
    out = []
    for rank in range(max((len(p) for p in per), default=0)):
        for p in per:
            if rank < len(p):
                name, seed = p[rank]
                out += [(name, seed, world, controller) for world in worlds for controller in controllers]
    return out


def baseline_table(job_list, duration_s: float = 60.0, on_progress=None, on_row=None) -> list[dict]:
    """Run every job; ``on_progress(sim_s_done)`` as the flights go, ``on_row(row)`` after each."""
    rows: list[dict] = []
    for i, (name, seed, world, controller) in enumerate(job_list):
        base = i * duration_s
        cb = (lambda t, b=base: on_progress(b + min(t, duration_s))) if on_progress is not None else None
        rows.append(baseline_run(name, seed, world, controller, duration_s, progress=cb))
        if on_row is not None:
            on_row(rows[-1])
    return with_ratios(rows)


def with_ratios(rows: list[dict]) -> list[dict]:
    """Each row with ``<metric>_ratio``: its figure over the MPC's on the same scenario/seed/world."""
    mpc = {(r["scenario"], r["seed"], r["world"]): r for r in rows if r["controller"] == "mpc"}
    out = []
    for r in rows:
        ref = mpc.get((r["scenario"], r["seed"], r["world"]))
        extra = {}
        for m in METRICS:
            den = ref[m] if ref is not None else math.nan
            extra[f"{m}_ratio"] = r[m] / den if math.isfinite(den) and den > 0.0 else math.nan
        out.append({**r, **extra})
    return out


# ------------------------------------------------------------------------------ verdicts
def target_checks(rows: list[dict]) -> list[dict]:
    """Issue 11's targets against the table: one dict per check (what, value, bound, met)."""
    checks = []
    by = {(r["scenario"], r["seed"], r["world"], r["controller"]): r for r in rows}
    runs = sorted({(r["scenario"], r["seed"], r["world"]) for r in rows})
    for name, seed, world in runs:
        mpc = by.get((name, seed, world, "mpc"))
        if mpc is None:
            continue
        others = [by[(name, seed, world, c)] for c in BASELINES
                  if c not in ("mpc", "oracle") and (name, seed, world, c) in by]
        if others:
            best = min(others, key=lambda r: r["p95_m"])
            bound = TARGET_VS_BASELINE.get(world, 1.0)
            ratio = mpc["p95_m"] / best["p95_m"] if best["p95_m"] > 0 else math.inf
            checks.append({"what": f"{name} seed {seed} {world}: MPC p95 / best baseline ({best['controller']}) p95",
                           "value": ratio, "bound": bound, "met": ratio <= bound})
        oracle = by.get((name, seed, world, "oracle"))
        if name == "random" and world == "stock" and oracle is not None and oracle["p95_m"] > 0:
            ratio = mpc["p95_m"] / oracle["p95_m"]
            checks.append({"what": f"random seed {seed} stock: MPC p95 / oracle p95", "value": ratio,
                           "bound": TARGET_VS_ORACLE_RANDOM, "met": ratio <= TARGET_VS_ORACLE_RANDOM})
        if world == "stock":
            for metric, bound in TARGET_ABS.get(name, {}).items():
                checks.append({"what": f"{name} seed {seed} stock: MPC {metric[:-2]} (m)", "value": mpc[metric],
                               "bound": bound, "met": mpc[metric] <= bound})
    return checks


# ------------------------------------------------------------------------------ markdown
def _f(x: float, digits: int = 3) -> str:
    return f"{x:.{digits}f}" if math.isfinite(x) else "n/a"


def summary_rows(rows: list[dict]) -> list[dict]:
    """Per scenario x world x controller over the seeds: mean RMS, worst p95 and max, mean ratios."""
    out = []
    keys = []
    for r in rows:
        k = (r["scenario"], r["world"], r["controller"])
        if k not in keys:
            keys.append(k)
    for name, world, controller in keys:
        rs = [r for r in rows if (r["scenario"], r["world"], r["controller"]) == (name, world, controller)]
        ratios = [r["p95_m_ratio"] for r in rs if math.isfinite(r.get("p95_m_ratio", math.nan))]
        out.append({"scenario": name, "world": world, "controller": controller, "seeds": len(rs),
                    "rms_m": float(np.mean([r["rms_m"] for r in rs])),
                    "p95_m": float(np.max([r["p95_m"] for r in rs])),
                    "max_m": float(np.max([r["max_m"] for r in rs])),
                    "p95_ratio": float(np.mean(ratios)) if ratios else math.nan})
    return out


def _table_order(rows: list[dict]) -> list[dict]:
    names = list(SCENARIO_SEEDS)
    key = {c: i for i, c in enumerate(BASELINES)}
    return sorted(rows, key=lambda r: (names.index(r["scenario"]) if r["scenario"] in names else len(names),
                                       r["seed"], WORLDS.index(r["world"]) if r["world"] in WORLDS else 9,
                                       key.get(r["controller"], 99)))


def markdown(rows: list[dict], command: str) -> str:
    """The table docs/RESULTS.md records: a summary over seeds, every run, the target checks."""
    rows = _table_order(rows)
    presets: dict[str, list[str]] = {}
    for r in rows:  # rows from before the per-world presets flew auto
        names = presets.setdefault(r["world"], [])
        if r.get("model_preset", "auto") not in names:
            names.append(r.get("model_preset", "auto"))
    lines = [f"Regenerated by `{command}`.", "",
             "Planner model (`planner.model_preset`) per world: "
             + "; ".join(f"{w} `{', '.join(p)}`" for w, p in presets.items()) + ".", "",
             "Summary (over the seeds: mean RMS, worst p95, worst max; ratio = mean of p95 / MPC p95):", "",
             "| scenario | world | controller | seeds | RMS m | p95 m | max m | p95 / MPC |",
             "|---|---|---|---|---|---|---|---|"]
    for s in summary_rows(rows):
        lines.append(f"| {s['scenario']} | {s['world']} | {s['controller']} | {s['seeds']} | {_f(s['rms_m'])} | "
                     f"{_f(s['p95_m'])} | {_f(s['max_m'])} | {_f(s['p95_ratio'], 2)} |")
    lines += ["", "<details><summary>Every run</summary>", "",
              "| scenario | seed | world | controller | RMS m | p95 m | max m | RMS/MPC | p95/MPC | max/MPC |",
              "|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {r['scenario']} | {r['seed']} | {r['world']} | {r['controller']} | {_f(r['rms_m'])} | "
                     f"{_f(r['p95_m'])} | {_f(r['max_m'])} | {_f(r['rms_m_ratio'], 2)} | {_f(r['p95_m_ratio'], 2)} | "
                     f"{_f(r['max_m_ratio'], 2)} |")
    lines += ["", "</details>", ""]
    checks = target_checks(rows)
    met = sum(c["met"] for c in checks)
    lines += [f"Issue 11 targets: {met} of {len(checks)} checks met. Missed:", ""]
    missed = [c for c in checks if not c["met"]]
    for c in missed:
        lines.append(f"- {c['what']}: {_f(c['value'], 3)} > {c['bound']:g} ({c['value'] / c['bound']:.2f}x the bound)")
    if not missed:
        lines.append("- none")
    return "\n".join(lines) + "\n"
