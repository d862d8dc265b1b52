"""`chase sim`: fly a named scenario in lock-step simulated time and report the figures."""

from __future__ import annotations

import argparse
import csv
import dataclasses
import math
from pathlib import Path

from companion.config import add_config_arguments, check, config_from_args
from companion.commands.conventions import (Interrupted, Progress, add_duration_argument, add_world_argument,
                                            check_out_dir, left_behind, positive_int)
from companion.errors import UsageError
from companion.runlog import write_summary_json
from planner.config import PREDICTORS, PlannerConfig

TRANSPORTS = ("mavlink", "inproc")
DEFAULT_OUT = "runs/sim"
# What a sim writes in --out, per transport (the help names them; a test checks it against a run).
FILES_INPROC = ("run.csv", "summary.json", "chase.png")
FILES_MAVLINK = ("run.csv", "cycles.csv", "config.yaml", "flight.tlog", "summary.json", "chase.png")


def register(sub) -> None:
    from companion.sim_catalog import QUAD_PRESET_NAMES as QUAD_PRESETS
    from companion.sim_catalog import SCENARIO_NAMES

    p = sub.add_parser(
        "sim",
        help="fly a named car scenario in simulation (faster than real time)",
        description="Fly a named car scenario against the simulated quadrotor in lock-step simulated time and "
        "print the steady-state tracking-error summary. Files in DIR (regenerated on every run): "
        "run.csv (one row per planning step: true quad and car, prediction, setpoint, solve time), "
        "summary.json (the printed figures), chase.png (the figure, unless --no-plot); "
        "with --transport mavlink also cycles.csv (the companion's own log, with mission state), "
        "config.yaml (the config it ran with) and flight.tlog (every MAVLink message).",
    )
    p.add_argument("--scenario", default="circle", choices=SCENARIO_NAMES, metavar="NAME",
                   help=f"car scenario: {' | '.join(SCENARIO_NAMES)} (default circle)")
    p.add_argument("--car-path", metavar="FILE.csv",
                   help="replay a recorded car path (header t,x,y: seconds, metres ENU) with --scenario's sensor")
    p.add_argument("--predictor", default=None, choices=PREDICTORS, metavar="NAME",
                   help=f"car predictor: {' | '.join(PREDICTORS)} (default from config: ctrv)")
    p.add_argument("--horizon", type=positive_int, default=None, metavar="N", help="MPC horizon in steps (default 20)")
    p.add_argument("--seed", type=int, default=0, metavar="N", help="seed of the scenario's randomness (default 0)")
    add_duration_argument(p, "simulated seconds of chase (default 60)", 60.0)
    p.add_argument("--quad", default="px4", choices=tuple(QUAD_PRESETS), metavar="NAME",
                   help=f"simulated airframe: {' | '.join(QUAD_PRESETS)} (default px4)")
    p.add_argument("--out", default=DEFAULT_OUT, metavar="DIR",
                   help=f"output folder; its parent must exist (default {DEFAULT_OUT})")
    p.add_argument("--no-plot", action="store_true", help="skip chase.png")
    p.add_argument("--transport", choices=TRANSPORTS, default="mavlink",
                   help="mavlink: the companion service through MAVLink over UDP loopback against sitl_mock, "
                   "arming and taking off first; inproc: the same companion loop against the simulated vehicle in one "
                   "process, no MAVLink (default mavlink)")
    p.add_argument("--autopilot", choices=("px4", "ardupilot"), default="px4",
                   help="autopilot flavour (mode names, climb and descent; over MAVLink the mock's whole dialect) (default px4)")
    add_world_argument(p)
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

    return lockstep_config(check(cfg, "planner"))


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
    from sitl_mock.scenarios import ScenarioError, make_scenario

    from companion.sim import SimOptions, run_inproc

    out = check_out_dir(args.out, make_parents=args.out == DEFAULT_OUT)
    chase_cfg = config_from_args(args)
    cfg = _planner_config(args, chase_cfg.planner)
    try:
        # The car drives at most the chase's duration (it is parked until the chase starts): a recorded
        # path keeps only that, plus the planner's horizon and a second (issue 13).
        until = max(0.0, args.duration + cfg.mpc.horizon * cfg.mpc.dt_s + 1.0) if math.isfinite(args.duration) else None
        scenario = make_scenario(args.scenario, seed=args.seed, car_path=args.car_path, car_path_until_s=until)
    except ScenarioError as exc:
        raise UsageError(str(exc)) from exc
    if args.transport == "mavlink":
        return _run_mavlink(args, dataclasses.replace(chase_cfg, planner=cfg), scenario, out,
                            budget_ms=1e3 * chase_cfg.planner.mpc.solver.time_budget_s)
    opts = SimOptions(duration_s=args.duration, seed=args.seed, quad=args.quad, autopilot=args.autopilot,
                      world=args.world)
    with Progress(args.duration, f"sim {scenario.name}", enabled=not args.quiet) as bar:
        try:
            result = run_inproc(dataclasses.replace(chase_cfg, planner=cfg), scenario, opts, progress=bar.update)
        except KeyboardInterrupt:
            raise Interrupted(f"sim {scenario.name} stopped at t = {bar.done:.1f} of {args.duration:g} s; "
                              "nothing written") from None

    _start_outputs(out, FILES_INPROC)
    _write_truth_run_csv(out / "run.csv", result.rows)
    s = result.summary
    summary = {
        "scenario": scenario.name,
        "transport": "inproc",
        "world": args.world,
        "predictor": cfg.predictor,
        "horizon": cfg.mpc.horizon,
        "seed": args.seed,
        "duration_s": args.duration,
        "chase_start_s": result.chase_start_s,
        "wall_s": result.wall_s,
        "speedup": result.simulated_s / result.wall_s if result.wall_s > 0 else None,
        "late_cycles": result.stats.late_cycles,
        "setpoints_sent": result.stats.setpoints_sent,
        "final_state": result.final_state,
        **s.as_dict(),
        **(result.pointing.as_dict() if result.pointing is not None else {}),
        **(result.offset_frame.as_dict() if result.offset_frame is not None else {}),
    }
    write_summary_json(out / "summary.json", summary)  # NaN (no steady-state window) as null
    print(s.one_line(f"{scenario.name} [world {args.world}, {cfg.predictor}, N={cfg.mpc.horizon}, seed {args.seed}]")
          + f" | {result.simulated_s / result.wall_s:.0f}x real time")
    for extra in (result.offset_frame, result.pointing):  # issue 12's figures, when the run has them
        if extra is not None:
            print(extra.one_line())
    written = [out / "run.csv", out / "summary.json"]
    if not args.no_plot:
        from companion.plotting import plot_chase

        title = f"chase sim: {scenario.name} ({cfg.predictor}, world {args.world})"
        written.append(plot_chase(out / "run.csv", out / "chase.png", title=title,
                                  summary=s, budget_ms=1e3 * chase_cfg.planner.mpc.solver.time_budget_s))
    _print_written(args, written)
    return 0


def _write_truth_run_csv(path: Path, rows: list[dict]) -> None:
    """run.csv: the loop's planning rows with the quad's and the car's TRUE positions (both transports)."""
    from companion.cycle_record import RUN_COLUMNS

    write_run_csv(path, [dict(r, quad_x=r.get("truth_quad_x"), quad_y=r.get("truth_quad_y")) for r in rows], RUN_COLUMNS)


def _start_outputs(out: Path, names: tuple[str, ...]) -> None:
    """Make ``out`` and remove the files an earlier sim left there, so no two runs mix."""
    out.mkdir(parents=True, exist_ok=True)
    for name in names:
        (out / name).unlink(missing_ok=True)


def _print_written(args: argparse.Namespace, paths: list[Path]) -> None:
    if not args.quiet:
        print("wrote " + ", ".join(str(p) for p in paths))


def _run_mavlink(args: argparse.Namespace, cfg, scenario, out: Path, budget_ms: float) -> int:
    from companion.clock import unix_time_s
    from companion.mavlink_sim import MavlinkSimOptions, run_mavlink

    t0 = unix_time_s()
    _start_outputs(out, FILES_MAVLINK)
    opts = MavlinkSimOptions(duration_s=args.duration, seed=args.seed, autopilot=args.autopilot, quad=args.quad,
                             world=args.world)
    with Progress(args.duration, f"sim {scenario.name} (mavlink)", enabled=not args.quiet) as bar:
        try:
            result = run_mavlink(cfg, scenario, opts, out_dir=out, progress=bar.update)
        except KeyboardInterrupt:
            raise Interrupted(f"sim {scenario.name} stopped at chase t = {bar.done:.1f} of {args.duration:g} s; "
                              f"{left_behind(out, t0)}") from None
    _write_truth_run_csv(out / "run.csv", result.rows)
    s = result.summary
    summary = {
        "scenario": scenario.name,
        "transport": "mavlink",
        "world": args.world,
        "autopilot": args.autopilot,
        "predictor": cfg.planner.predictor,
        "horizon": cfg.planner.mpc.horizon,
        "seed": args.seed,
        "chase_start_s": result.chase_start_s,
        "wall_s": result.wall_s,
        "speedup": result.simulated_s / result.wall_s if result.wall_s > 0 else None,
        "late_cycles": result.stats.late_cycles,
        "setpoints_sent": result.stats.setpoints_sent,
        "final_state": result.final_state,
        **s.as_dict(),
        **(result.pointing.as_dict() if result.pointing is not None else {}),
        **(result.offset_frame.as_dict() if result.offset_frame is not None else {}),
    }
    write_summary_json(out / "summary.json", summary)  # NaN (no steady-state window) as null
    sim_s = result.simulated_s
    print(s.one_line(f"{scenario.name} over MAVLink [world {args.world}, {args.autopilot}, {cfg.planner.predictor}, "
                     f"N={cfg.planner.mpc.horizon}, seed {args.seed}]") + f" | {sim_s / result.wall_s:.0f}x real time")
    if result.offset_frame is not None:
        print(result.offset_frame.one_line())
    if result.pointing is not None:
        print(result.pointing.one_line())
    written = [out / n for n in FILES_MAVLINK if n != "chase.png"]
    if not args.no_plot:
        from companion.plotting import plot_chase

        # cycles.csv: the same true positions as run.csv plus the mission state (the phases).
        written.append(plot_chase(out / "cycles.csv", out / "chase.png", summary=s, budget_ms=budget_ms,
                                  title=f"chase sim: {scenario.name} over MAVLink ({args.autopilot}, "
                                  f"{cfg.planner.predictor}, world {args.world})"))
    _print_written(args, written)
    return 0
