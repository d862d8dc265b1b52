"""`chase bench`: the scenario table, planner timing vs horizon (PIQP beside OSQP), sim speed."""

from __future__ import annotations

import argparse
import json
import sys

from companion.commands.conventions import (Interrupted, Progress, add_duration_argument, add_world_argument, check_out_dir,
                                            positive_int)
from companion.errors import UsageError

PARTS = ("all", "scenarios", "timing", "speed", "baselines")
DEFAULT_OUT = "runs/bench"


def register(sub) -> None:
    p = sub.add_parser(
        "bench",
        help="benchmarks: scenario table, planner timing vs horizon, simulation speed",
        description="Print the figures docs/RESULTS.md records: tracking error per scenario and predictor, "
        "the planning cycle at several horizons (PIQP beside warm-started OSQP on the same QPs), and "
        "how much faster than real time a 60 s simulation runs. Needs the 'bench' extra for OSQP.",
    )
    p.add_argument("--part", choices=PARTS, default="all", metavar="PART",
                   help="which figures: scenarios (tracking error per scenario and predictor, in process), "
                   "timing (planner cycle vs horizon, PIQP beside OSQP), speed (simulated vs wall time), "
                   "all (default: the three above), baselines (the MPC beside the follower, PX4-like, "
                   "ArduPilot-like and oracle controllers over MAVLink, per world: long, not in all)")
    p.add_argument("--scenarios", default=None, metavar="NAME,...",
                   help="baselines: scenarios to run (default circle,random,rc-driver,figure8,outdoor)")
    p.add_argument("--seeds", default=None, metavar="N,...",
                   help="baselines: seeds for every scenario (default: random 0-9, rc-driver 0-4, others 0)")
    p.add_argument("--worlds", default="stock,stiff", metavar="NAME,...",
                   help="baselines: sitl_mock tunings (default stock,stiff)")
    p.add_argument("--controllers", default=None, metavar="NAME,...",
                   help="baselines: controllers (default mpc,follow,px4-like,ardupilot-like,oracle; mpc always runs)")
    p.add_argument("--markdown", default=None, metavar="FILE",
                   help="baselines: also write the markdown table docs/RESULTS.md records to FILE")
    p.add_argument("--horizons", default="10,20,40", metavar="N,N,...",
                   help="comma-separated horizons for the timing part (default 10,20,40)")
    p.add_argument("--cycles", type=positive_int, default=600, metavar="N",
                   help="planning cycles per horizon, >= 10 (default 600)")
    add_duration_argument(p, "simulated seconds per scenario (default 60)", 60.0)
    add_world_argument(p)
    p.add_argument("--out", default=DEFAULT_OUT, metavar="DIR",
                   help=f"where bench.json goes; its parent must exist (default {DEFAULT_OUT})")
    p.set_defaults(func=run)


def _print_scenario(r: dict) -> None:
    print(
        f"  {r['scenario']:<10} {r['predictor']:<6} seed {r['seed']} world {r.get('world', '?')}: "
        f"RMS {r['rms_m']:.3f}  p95 {r['p95_m']:.3f}  "
        f"max {r['max_m']:.3f} m | infeasible {r['infeasible_pct']:.1f} % | fallback {r['fallback_pct']:.1f} %",
        flush=True,
    )


def run(args: argparse.Namespace) -> int:
    try:
        horizons = [int(h) for h in args.horizons.split(",") if h.strip()]
    except ValueError as exc:
        raise UsageError(f"--horizons: expected comma-separated integers, got {args.horizons!r}") from exc
    if not horizons or any(h <= 0 for h in horizons):
        raise UsageError(f"--horizons must be positive, got {args.horizons!r}")
    if args.cycles < 10:
        raise UsageError(f"--cycles must be >= 10, got {args.cycles}")
    path = check_out_dir(args.out, make_parents=args.out == DEFAULT_OUT)
    try:
        out = _measure(args, horizons)
    except KeyboardInterrupt:
        raise Interrupted(f"bench stopped; {path / 'bench.json'} not written (the lines above are all it "
                          "measured)") from None
    path.mkdir(parents=True, exist_ok=True)
    (path / "bench.json").write_text(json.dumps(out, indent=2) + "\n")
    if not args.quiet:
        print(f"wrote {path / 'bench.json'}", file=sys.stderr)
    return 0


def _measure(args: argparse.Namespace, horizons: list[int]) -> dict:
    from companion import bench

    out: dict = {"world": args.world}
    if args.part in ("all", "speed"):
        if not args.quiet:
            print(f"simulation speed: running a {args.duration:g} s circle in process and over MAVLink ...",
                  file=sys.stderr, flush=True)
        s = bench.sim_speed(args.duration, world=args.world)
        out["speed"] = s
        for name, t in s["transports"].items():
            print(f"simulation speed ({name}, world {args.world}): {s['duration_s']:.0f} s circle "
                  f"({t['simulated_s']:.1f} s with the take-off) in {t['wall_s']:.2f} s = {t['speedup']:.0f}x real "
                  f"time ({t['cpu_s']:.2f} s CPU = {t['cpu_speedup']:.1f}x)", flush=True)
    if args.part in ("all", "timing"):
        if not bench.osqp_available():
            raise UsageError("the timing part compares with OSQP: pip install -e '.[bench]'")
        out["timing"] = []
        print("planner cycle (prediction + reference + QP update + solve), random-scenario problems:", flush=True)
        for h in horizons:
            r = bench.planner_timing(h, cycles=args.cycles)
            out["timing"].append(r)
            print(
                f"  N={h:<3} cycle median {r['cycle_median_ms']:.3f} ms  p99 {r['cycle_p99_ms']:.3f} ms | "
                f"PIQP QP median {r['piqp_qp_median_ms']:.3f} ms p99 {r['piqp_qp_p99_ms']:.3f} ms "
                f"({r['piqp_iterations_mean']:.1f} it, u0 err p99 {r['piqp_u0_err_p99_rad']:.1e} rad; "
                f"{r['soft_cycles']} soft cycles left out of the comparison)",
                flush=True,
            )
            for o in r["osqp"]:
                print(
                    f"        OSQP eps {o['eps']:.0e}: median {o['qp_median_ms']:.3f} ms p99 {o['qp_p99_ms']:.3f} ms "
                    f"({o['iterations_mean']:.0f} it, u0 err p99 {o['u0_err_p99_rad']:.1e} rad)",
                    flush=True,
                )
    if args.part == "baselines":
        out["baselines"] = _baselines(args)
    if args.part in ("all", "scenarios"):
        print(f"scenarios (world {args.world}, {args.duration:.0f} s each, steady state from t = 10 s):", flush=True)
        out["scenarios"] = bench.scenario_table(args.duration, progress=_print_scenario, world=args.world)
    return out


def _csv(text: str | None, what: str, known=None, cast=str) -> list | None:
    if text is None:
        return None
    try:
        items = [cast(x.strip()) for x in text.split(",") if x.strip()]
    except ValueError as exc:
        raise UsageError(f"--{what}: cannot read {text!r}") from exc
    bad = [x for x in items if known is not None and x not in known]
    if bad or not items:
        raise UsageError(f"--{what}: unknown {', '.join(map(str, bad)) or 'empty list'}; known: {', '.join(known or ())}")
    return items


def _baselines(args: argparse.Namespace) -> list[dict]:
    from companion import baselines_bench as bb
    from planner.controllers import BASELINES

    scenarios = _csv(args.scenarios, "scenarios", tuple(bb.SCENARIO_SEEDS))
    seeds = _csv(args.seeds, "seeds", None, int)
    if seeds is not None and any(s < 0 for s in seeds):
        raise UsageError(f"--seeds must be >= 0, got {args.seeds!r}")
    worlds = _csv(args.worlds, "worlds", bb.WORLDS)
    controllers = _csv(args.controllers, "controllers", BASELINES) or list(BASELINES)
    if "mpc" not in controllers:
        controllers = ["mpc", *controllers]  # every ratio is to the MPC on the same run
    jobs = bb.jobs(scenarios, seeds, worlds, [c for c in BASELINES if c in controllers])
    print(f"baselines: {len(jobs)} flights over MAVLink in lock-step, {args.duration:g} s of chase each, "
          "steady state from 10 s:", flush=True)

    rows_path = check_out_dir(args.out, make_parents=args.out == DEFAULT_OUT)
    rows_path.mkdir(parents=True, exist_ok=True)
    rows_path = rows_path / "baselines.jsonl"
    rows_path.write_text("")

    def line(r: dict) -> None:
        with open(rows_path, "a") as fh:  # each flight as it ends: a long table interrupted keeps its rows
            fh.write(json.dumps(r) + "\n")
        print(f"  {r['scenario']:<9} seed {r['seed']} {r['world']:<5} {r['controller']:<14} RMS {r['rms_m']:.3f}  "
              f"p95 {r['p95_m']:.3f}  max {r['max_m']:.3f} m | {r['final_state']}", flush=True)

    with Progress(len(jobs) * args.duration, "baselines", enabled=not args.quiet) as bar:
        rows = bb.baseline_table(jobs, args.duration, on_progress=bar.update, on_row=line)
    command = "chase bench --part baselines" + "".join(
        f" --{k} {v}" for k, v in (("scenarios", args.scenarios), ("seeds", args.seeds),
                                   ("worlds", None if args.worlds == "stock,stiff" else args.worlds),
                                   ("controllers", args.controllers),
                                   ("duration", None if args.duration == 60.0 else f"{args.duration:g}")) if v)
    text = bb.markdown(rows, command)
    print(text, end="")
    if args.markdown:
        from pathlib import Path

        Path(args.markdown).write_text(text)
    return rows
