"""`chase sim`: fly a named scenario in lock-step simulated time and report the figures."""

from __future__ import annotations

import argparse
import csv
import dataclasses
import sys
from pathlib import Path

from companion.config import add_config_arguments, config_from_args
from companion.errors import UsageError
from companion.runlog import write_summary_json
from planner.config import PREDICTORS, PlannerConfig

TRANSPORTS = ("mavlink", "inproc")


def register(sub) -> None:
    p = sub.add_parser(
        "sim",
        help="fly a named car scenario in simulation (faster than real time)",
        description="Fly a named car scenario against the simulated quadrotor in lock-step simulated time, "
        "print the tracking-error summary and write DIR/run.csv and DIR/chase.png.",
    )
    p.add_argument("--scenario", default="circle", help="circle | random | rc-driver | figure8 | outdoor (default circle)")
    p.add_argument("--car-path", metavar="FILE.csv", help="replay a recorded car path (columns t,x,y in metres, ENU)")
    p.add_argument("--predictor", default=None, help=f"{' | '.join(PREDICTORS)} (default from config: ctrv)")
    p.add_argument("--horizon", type=int, default=None, help="MPC horizon N in steps (default 20)")
    p.add_argument("--seed", type=int, default=0, help="seed of the scenario's randomness (default 0)")
    p.add_argument("--duration", type=float, default=60.0, help="simulated seconds (default 60)")
    p.add_argument("--quad", default="px4", help="simulated airframe: px4 | crazyflie (default px4)")
    p.add_argument("--out", default="runs/sim", metavar="DIR", help="output folder (default runs/sim)")
    p.add_argument("--no-plot", action="store_true", help="skip chase.png")
    p.add_argument("--transport", choices=TRANSPORTS, default="mavlink",
                   help="mavlink: the companion service through MAVLink over UDP loopback against sitl_mock, "
                   "arming and taking off first; inproc: the planner against the physics in one process "
                   "(default mavlink)")
    p.add_argument("--autopilot", choices=("px4", "ardupilot"), default="px4",
                   help="mock autopilot flavour for --transport mavlink (default px4)")
    add_config_arguments(p)
    p.set_defaults(func=run)


def _planner_config(args, base: PlannerConfig | None = None) -> PlannerConfig:
    cfg = PlannerConfig() if base is None else base
    if args.predictor is not None:
        if args.predictor not in PREDICTORS:
            raise UsageError(f"unknown predictor {args.predictor!r} (choose from {', '.join(PREDICTORS)})")
        cfg = dataclasses.replace(cfg, predictor=args.predictor)
    if args.horizon is not None:
        if args.horizon <= 0:
            raise UsageError(f"--horizon must be a positive number of steps, got {args.horizon}")
        cfg = dataclasses.replace(cfg, mpc=dataclasses.replace(cfg.mpc, horizon=args.horizon))
    from companion.sim import lockstep_config

    return lockstep_config(cfg)


def _progress_bar(duration_s: float, desc: str):
    """(tqdm bar, progress(t_s) callback) in simulated seconds on a TTY stderr, else (None, None)."""
    if not sys.stderr.isatty():
        return None, None
    from tqdm import tqdm

    bar = tqdm(total=duration_s, unit="sim s", desc=desc, file=sys.stderr)

    def progress(t: float) -> None:
        bar.n = round(min(max(t, 0.0), duration_s), 2)
        bar.refresh()

    return bar, progress


def _cell(v):
    """One CSV cell: floats to 6 decimals, flags as 1/0 (both transports write the same)."""
    if isinstance(v, bool):
        return int(v)
    if isinstance(v, float):
        return f"{v:.6f}"
    return v


def write_run_csv(path: Path, rows: list[dict], columns: tuple[str, ...]) -> None:
    with open(path, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(columns), extrasaction="ignore")
        w.writeheader()
        for r in rows:
            w.writerow({k: _cell(v) for k, v in r.items()})


def run(args: argparse.Namespace) -> int:
    from sitl_mock.scenarios import SCENARIO_NAMES, ScenarioError, make_scenario

    from companion.sim import RUN_COLUMNS, SimOptions, run_inproc, scenario_planner_config

    if args.duration <= 0:
        raise UsageError(f"--duration must be positive, got {args.duration}")
    if not args.car_path and args.scenario not in SCENARIO_NAMES:
        raise UsageError(f"unknown scenario {args.scenario!r} (choose from {', '.join(SCENARIO_NAMES)})")
    from sitl_mock.params import QUAD_PRESETS

    if args.quad not in QUAD_PRESETS:
        raise UsageError(f"unknown quad {args.quad!r} (choose from {', '.join(QUAD_PRESETS)})")
    chase_cfg = config_from_args(args)
    cfg = _planner_config(args, chase_cfg.planner)
    try:
        scenario = make_scenario(args.scenario, seed=args.seed, car_path=args.car_path)
    except ScenarioError as exc:
        raise UsageError(str(exc)) from exc
    if args.transport == "mavlink":
        return _run_mavlink(args, dataclasses.replace(chase_cfg, planner=cfg), scenario)
    cfg = scenario_planner_config(cfg, scenario)
    opts = SimOptions(duration_s=args.duration, seed=args.seed, quad=args.quad)

    bar, progress = _progress_bar(args.duration, f"sim {scenario.name}")
    try:
        result = run_inproc(cfg, scenario, opts, progress=progress)
    finally:
        if bar is not None:
            bar.close()

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    write_run_csv(out / "run.csv", result.rows, RUN_COLUMNS)
    s = result.summary
    summary = {
        "scenario": scenario.name,
        "predictor": cfg.predictor,
        "horizon": cfg.mpc.horizon,
        "seed": args.seed,
        "duration_s": args.duration,
        "wall_s": result.wall_s,
        "speedup": args.duration / result.wall_s if result.wall_s > 0 else None,
        **s.as_dict(),
    }
    write_summary_json(out / "summary.json", summary)  # NaN (no steady-state window) as null
    print(s.one_line(f"{scenario.name} [{cfg.predictor}, N={cfg.mpc.horizon}, seed {args.seed}]")
          + f" | {args.duration / result.wall_s:.0f}x real time")
    if not args.no_plot:
        from companion.plotting import plot_chase

        png = plot_chase(out / "run.csv", out / "chase.png", title=f"chase sim: {scenario.name} ({cfg.predictor})")
        print(f"wrote {out / 'run.csv'} and {png}")
    else:
        print(f"wrote {out / 'run.csv'}")
    return 0


def _run_mavlink(args: argparse.Namespace, cfg, scenario) -> int:
    from companion.mavlink_sim import MavlinkSimOptions, run_mavlink
    from companion.sim import RUN_COLUMNS

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    for stale in ("cycles.csv", "flight.tlog"):  # a sim's outputs are regenerated, like run.csv
        (out / stale).unlink(missing_ok=True)
    opts = MavlinkSimOptions(duration_s=args.duration, seed=args.seed, autopilot=args.autopilot, quad=args.quad)
    bar, progress = _progress_bar(args.duration, f"sim {scenario.name} (mavlink)")
    try:
        result = run_mavlink(cfg, scenario, opts, out_dir=out, progress=progress)
    finally:
        if bar is not None:
            bar.close()
    # run.csv as the in-process sim writes it: the quad's and the car's TRUE positions.
    rows = [dict(r, quad_x=r.get("truth_quad_x"), quad_y=r.get("truth_quad_y")) for r in result.rows]
    write_run_csv(out / "run.csv", rows, RUN_COLUMNS)
    s = result.summary
    summary = {
        "scenario": scenario.name,
        "transport": "mavlink",
        "autopilot": args.autopilot,
        "predictor": cfg.planner.predictor,
        "horizon": cfg.planner.mpc.horizon,
        "seed": args.seed,
        "chase_start_s": result.chase_start_s,
        "wall_s": result.wall_s,
        "speedup": (result.chase_start_s + args.duration) / result.wall_s if result.wall_s > 0 else None,
        "late_cycles": result.stats.late_cycles,
        "setpoints_sent": result.stats.setpoints_sent,
        "final_state": result.final_state,
        **s.as_dict(),
    }
    write_summary_json(out / "summary.json", summary)  # NaN (no steady-state window) as null
    sim_s = result.chase_start_s + args.duration
    print(s.one_line(f"{scenario.name} over MAVLink [{args.autopilot}, {cfg.planner.predictor}, "
                     f"N={cfg.planner.mpc.horizon}, seed {args.seed}]") + f" | {sim_s / result.wall_s:.0f}x real time")
    if not args.no_plot:
        from companion.plotting import plot_chase

        png = plot_chase(out / "run.csv", out / "chase.png",
                         title=f"chase sim: {scenario.name} over MAVLink ({args.autopilot}, {cfg.planner.predictor})")
        print(f"wrote {out / 'run.csv'}, {out / 'cycles.csv'} and {png}")
    else:
        print(f"wrote {out / 'run.csv'} and {out / 'cycles.csv'}")
    return 0
