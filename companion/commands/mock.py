"""`chase mock`: run sitl_mock as a process, a MAVLink vehicle and car on UDP (DESIGN.md §5, §6).

Prints one line when the endpoints are up, runs in real time (optionally sped up) until
SIGTERM (exit 0), Ctrl-C (exit 130) or ``--duration`` (exit 0, with a progress bar on the way).
Bad options exit 2 with one line.
"""

from __future__ import annotations

import argparse
import math
import signal
import sys

from companion.commands.conventions import (Interrupted, Progress, add_duration_argument, add_world_argument,
                                            nonnegative_seconds, positive_number)
from companion.errors import UsageError

DEFAULT_VEHICLE = {"px4": "udpout:127.0.0.1:14540", "ardupilot": "udpout:127.0.0.1:14550"}
DEFAULT_CAR_ONLY = "udpout:127.0.0.1:14560"


def register(sub) -> None:
    from companion.sim_catalog import FAULT_PROFILE_NAMES as PROFILES
    from companion.sim_catalog import QUAD_PRESET_NAMES as QUAD_PRESETS
    from companion.sim_catalog import SCENARIO_NAMES

    p = sub.add_parser(
        "mock",
        help="run the simulated vehicle and car as a MAVLink process (for MAVSDK, MAVProxy, QGC)",
        description="Run sitl_mock in real time: a PX4- or ArduPilot-like copter and a car speaking MAVLink 2 "
        "over UDP. Defaults: px4 sends to udpout:127.0.0.1:14540 (where MAVSDK/the companion listens, like "
        "PX4 SITL's offboard link), ardupilot to udpout:127.0.0.1:14550 (the GCS port); the car shares the "
        "vehicle's endpoint unless --car is given. Writes no files. SIGTERM stops it (exit 0), Ctrl-C too "
        "(exit 130).",
    )
    p.add_argument("--autopilot", default="px4", choices=tuple(DEFAULT_VEHICLE),
                   help="autopilot flavour (default px4)")
    p.add_argument("--vehicle", metavar="CONN", help="vehicle endpoint: udpout:HOST:PORT | udpin:HOST:PORT")
    p.add_argument("--car", metavar="CONN", help="car endpoint (default: the vehicle's; --car-only: "
                   f"{DEFAULT_CAR_ONLY})")
    p.add_argument("--scenario", default="circle", choices=SCENARIO_NAMES, metavar="NAME",
                   help=f"car scenario: {' | '.join(SCENARIO_NAMES)} (default circle)")
    p.add_argument("--car-path", metavar="FILE.csv",
                   help="replay a recorded car path (header t,x,y: seconds, metres ENU) with --scenario's sensor")
    p.add_argument("--car-rate", type=positive_number, default=None, metavar="HZ",
                   help="car publication rate (default: scenario's)")
    p.add_argument("--seed", type=int, default=0, metavar="N", help="seed of noise and faults (default 0)")
    p.add_argument("--faults", default="clean", choices=tuple(PROFILES), metavar="NAME",
                   help=f"link fault profile: {' | '.join(PROFILES)} (default clean)")
    p.add_argument("--quad", default="px4", choices=tuple(QUAD_PRESETS), metavar="NAME",
                   help=f"airframe: {' | '.join(QUAD_PRESETS)} (default px4)")
    add_world_argument(p)
    p.add_argument("--home", default=None, metavar="LAT,LON,ALT", help="home in degrees and metres (default PX4 SITL's)")
    p.add_argument("--car-only", action="store_true", help="only the car (pair it with a real PX4/ArduPilot SITL)")
    p.add_argument("--speedup", type=positive_number, default=1.0, metavar="X",
                   help="simulated seconds per wall second, 0.01 to 100 (default 1)")
    add_duration_argument(p, "stop after S simulated seconds (default: until stopped)", None)
    p.add_argument("--heartbeat-hz", type=positive_number, default=1.0, metavar="HZ",
                   help="vehicle HEARTBEAT rate (default 1; tests use more)")
    p.add_argument("--ready-after", type=nonnegative_seconds, default=1.0, metavar="S",
                   help="seconds until ready to arm (default 1)")
    p.add_argument("--start-airborne", action="store_true", help="start hovering armed at 2 m")
    p.add_argument("--param", action="append", default=[], metavar="NAME=VALUE",
                   help="set an autopilot parameter the mock knows (as PARAM_SET would, e.g. COM_DISARM_PRFLT=30); "
                   "repeatable")
    p.set_defaults(func=run)


def _parse_params(items: list[str]) -> dict[str, float]:
    """``NAME=VALUE`` pairs, each a finite number (the names are checked against the flavour's table)."""
    out: dict[str, float] = {}
    for item in items:
        name, sep, text = item.partition("=")
        try:
            value = float(text)
        except ValueError:
            value = math.nan
        if not sep or not name.strip() or not math.isfinite(value):
            raise UsageError(f"--param must be NAME=VALUE with a finite number, got {item!r}")
        out[name.strip().upper()] = value
    return out


def car_overrides(scenario) -> list[str]:
    """``--set`` options that tell ``chase run`` the scenario's car as ``chase sim`` tells it
    (`companion.scenario_config`): sensor noise, top speed. The default configs are ChaseConfig's
    (not loaded here: companion.config and companion.sim cost a mock start ~0.4-0.7 s of CPU, issue 10)."""
    from companion.scenario_config import scenario_filter_config, scenario_planner_config
    from estimation.config import CarFilterConfig
    from planner.config import PlannerConfig

    car = scenario_filter_config(CarFilterConfig(), scenario)
    v_max = scenario_planner_config(PlannerConfig(), scenario).bounds.v_max_m_s
    return [f"--set estimation.car.pos_sigma_m={car.pos_sigma_m:g}", f"--set estimation.car.vel_sigma_m_s={car.vel_sigma_m_s:g}",
            f"--set estimation.car.heading_sigma_rad={car.heading_sigma_rad:g}", f"--set planner.bounds.v_max_m_s={v_max:g}"]


def _parse_home(text: str | None):
    from sitl_mock.world import DEFAULT_HOME

    if text is None:
        return DEFAULT_HOME
    parts = text.split(",")
    try:
        if len(parts) != 3:
            raise ValueError
        return tuple(float(x) for x in parts)
    except ValueError:
        raise UsageError(f"--home must be LAT,LON,ALT (numbers), got {text!r}") from None


def run(args: argparse.Namespace) -> int:
    from sitl_mock.realtime import RealtimeError, run_realtime
    from sitl_mock.scenarios import ScenarioError, make_scenario
    from sitl_mock.world import MockWorld, WorldError

    flavour = args.autopilot
    if not (0.01 <= args.speedup <= 100.0):
        raise UsageError(f"--speedup must be in [0.01, 100], got {args.speedup}")
    home = _parse_home(args.home)
    params = _parse_params(args.param)
    vehicle = args.vehicle or DEFAULT_VEHICLE[flavour]
    car = args.car or (DEFAULT_CAR_ONLY if args.car_only else None)
    try:
        scenario = make_scenario(args.scenario, seed=args.seed, car_path=args.car_path)
        world = MockWorld(autopilot=flavour, scenario=scenario, seed=args.seed,
                          vehicle_endpoint=None if args.car_only else vehicle, car_endpoint=car,
                          faults=args.faults, quad=args.quad, home=home, heartbeat_hz=args.heartbeat_hz,
                          car_only=args.car_only, car_rate_hz=args.car_rate, ready_after_s=args.ready_after,
                          start_airborne=args.start_airborne, world=args.world)
    except (ScenarioError, WorldError, ValueError) as exc:
        raise UsageError(str(exc)) from None
    if params:
        known = world.autopilot.params if world.autopilot is not None else {}
        unknown = sorted(set(params) - set(known))
        if unknown:
            raise UsageError(f"--param {unknown[0]}: not a parameter of the {flavour} mock "
                             f"(known: {', '.join(sorted(known))})")
        for name, value in params.items():  # through the param server: the controller flies them (issue 9)
            if not world.autopilot.param_server.set(name, value):
                raise UsageError(f"--param {name}={value:g}: out of the parameter's range")

    stop = {"flag": False, "signal": None}

    def _on_signal(signum, frame):  # noqa: ARG001 - signal API
        stop["flag"] = True
        stop["signal"] = signum

    signal.signal(signal.SIGINT, _on_signal)
    signal.signal(signal.SIGTERM, _on_signal)
    what = "car" if args.car_only else f"{flavour} vehicle on {vehicle}, car"
    print(f"chase mock: up: {what} sysid {world.car_sysid} on {car or vehicle}, scenario {scenario.name}, "
          f"faults {args.faults}; {world.setup.describe()}", flush=True)
    if not args.car_only:
        # What chase sim tells its companion and chase run cannot know (issue 9: a real-time chase
        # of the random car without it measured p95 0.148 m, 0.079 m with it; docs/RESULTS.md).
        print(f"chase mock: the car's sensor, for the companion: {' '.join(car_overrides(scenario))}", flush=True)
    bar = Progress(args.duration or 0.0, "mock", enabled=args.duration is not None and not args.quiet)

    def _should_stop() -> bool:
        bar.update(world.t_s)
        return stop["flag"]

    try:
        t = run_realtime(world, speedup=args.speedup, duration_s=args.duration, should_stop=_should_stop)
    except RealtimeError as exc:
        raise UsageError(str(exc)) from None
    finally:
        bar.close()
        world.close()
    c = world.counters
    print(f"chase mock: stopped at t={t:.1f} s; in {c.messages_in} msgs ({c.malformed} malformed, "
          f"{c.unknown} unknown), out {c.messages_out}", file=sys.stderr)
    if stop["signal"] == signal.SIGINT:
        raise Interrupted(f"mock stopped at t = {t:.1f} s; it writes no files, nothing left behind")
    return 0
