"""`chase run`: the companion service (DESIGN.md §5 "CLI", "systemd").

Connects to the vehicle (and the car), waits until it is ready (READY to systemd), then either
flies at once (``--auto``: arm, take off to ``--alt``, chase) or waits for the operator's
commands on the control socket (`companion.control`), running the fixed-rate loop the whole
time (WATCHDOG each healthy cycle, STATUS with the mission state). SIGTERM/SIGINT stop it as
``service.on_sigterm`` says; the run folder is complete when it exits.

Everything that can be checked before opening a link is checked first, so a bad config (exit
2), a bad connection string (exit 2) or an unreachable vehicle (exit 1, after ``--timeout``)
is one line on stderr and nothing was sent to the vehicle.
"""

from __future__ import annotations

import argparse
import dataclasses
import logging
import signal

from companion.commands.conventions import Interrupted, positive_seconds
from companion.config import add_config_arguments, config_from_args
from companion.control import valid_takeoff_alt
from companion.errors import UsageError

_log = logging.getLogger("companion")


def register(sub) -> None:
    p = sub.add_parser(
        "run",
        help="the companion service: connect, then chase when commanded (or at once with --auto)",
        description="Run the companion: connect to the vehicle (--connect) and the car (--target, default the "
        "vehicle's link), wait until the vehicle is ready, then chase the car when `chase chase` asks (or at once "
        "with --auto: arm, take off to --alt, chase). Logs go to log.runs_dir/<UTC time>/. SIGTERM lands, holds or "
        "hands back control as service.on_sigterm says.",
    )
    add_config_arguments(p)
    p.add_argument("--connect", metavar="CONN", default=None,
                   help="vehicle connection (default link.connect: udpin:0.0.0.0:14540; udpout:, tcp:, /dev/tty...:BAUD)")
    p.add_argument("--target", metavar="CONN", default=None, help="car connection (default: the vehicle's link)")
    p.add_argument("--autopilot", choices=("auto", "px4", "ardupilot"), default=None,
                   help="autopilot dialect (default link.autopilot: auto, from HEARTBEAT)")
    p.add_argument("--auto", action="store_true", help="arm, take off and chase at once")
    p.add_argument("--alt", type=float, default=None, metavar="M",
                   help="take-off altitude for --auto, metres above home (default planner.follow_height_m)")
    p.add_argument("--duration", type=positive_seconds, default=None, metavar="S",
                   help="stop (as on SIGTERM) after S seconds of running (default: until stopped)")
    p.add_argument("--timeout", type=positive_seconds, default=60.0, metavar="S",
                   help="give up reaching a ready vehicle after S seconds (default 60)")
    p.set_defaults(func=run)


def _config(args: argparse.Namespace):
    from link.config import LinkConfig
    from link.connection import parse_connection_string

    cfg = config_from_args(args)
    changes = {k: v for k, v in (("connect", args.connect), ("target", args.target), ("autopilot", args.autopilot))
               if v is not None}
    link: LinkConfig = dataclasses.replace(cfg.link, **changes) if changes else cfg.link
    parse_connection_string(link.connect)  # ConnectionStringError (exit 2) before anything opens
    if link.target:
        parse_connection_string(link.target)
    if args.timeout is None or not args.timeout > 0:
        raise UsageError(f"--timeout must be positive, got {args.timeout}")
    if args.duration is not None and not args.duration > 0:
        raise UsageError(f"--duration must be positive, got {args.duration}")
    alt = cfg.planner.follow_height_m if args.alt is None else args.alt
    if not valid_takeoff_alt(alt):
        raise UsageError(f"--alt must be in [0.5, 500] m, got {alt}")
    return dataclasses.replace(cfg, link=link), alt


def run(args: argparse.Namespace) -> int:
    from companion.control import ControlServer, server_path

    cfg, alt = _config(args)
    # One service per control socket and per vehicle port: the socket and its locks are taken
    # before anything else, even the heavy imports (a second instance exits 2 here at once, with
    # no run folder and no link opened).
    links = [c for c in (cfg.link.connect, cfg.link.target) if c]
    control = ControlServer(server_path(cfg.service.control_socket), links=links)
    app = None
    runlog = None
    summary = None
    signals: list[int] = []  # Ctrl-C (SIGINT) ends with exit code 130, SIGTERM with 0
    try:
        from companion.app import App
        from companion.clock import RealClock
        from companion.loop import CYCLE_COLUMNS
        from companion.run_summary import SummaryWriter, app_providers, finish_runlog, runlog_on_ready
        from companion.runlog import RunLog

        clock = RealClock()
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)  # a file-size limit fails the write (EFBIG), not the flight
        runlog = RunLog.create(cfg.log.runs_dir, CYCLE_COLUMNS, now_s=clock.now,
                               flush_interval_s=cfg.log.flush_interval_s, max_bytes=cfg.log.max_run_bytes)
        runlog.write_config(cfg)
        app = App.open(cfg, clock, runlog=runlog)
        app.control = control  # answered from the first cycle, also while waiting for the vehicle
        summary = SummaryWriter(runlog, app_providers(app), clock.now)  # every minute, and at exit
        app.loop.on_cycle.append(summary.tick)
        stop = app.request_stop
        previous = {sig: signal.signal(sig, lambda signum, _f: (signals.append(signum), stop()))
                    for sig in (signal.SIGTERM, signal.SIGINT)}
        try:
            print(f"chase run: connecting to {cfg.link.connect} (logs in {runlog.path}, control socket {control.path})",
                  flush=True)
            if not app.connect(args.timeout):
                print("chase run: stopped before the vehicle was ready", flush=True)
                return 0
            runlog_on_ready(runlog, cfg.log.keep_runs)
            tel = app.loop.telemetry
            print(f"chase run: ready ({tel.flavour.value if tel.flavour else '?'}, mode {tel.mode})", flush=True)
            try:
                if args.auto:
                    app.auto(alt)
                    if not app.stop_requested:
                        print("chase run: chasing", flush=True)
                app.run(duration_s=None if args.duration is None else max(0.0, args.duration - clock.now()))
            finally:
                app.stop()  # whatever ended the run, the vehicle is left as on_sigterm says
            print(f"chase run: stopped in {app.mission.state.value} "
                  f"({app.loop.stats.cycles} cycles, {app.loop.stats.late_cycles} late)", flush=True)
        finally:
            for sig, handler in previous.items():
                signal.signal(sig, handler)
    finally:
        if app is not None:
            app.close()
        elif runlog is not None:
            runlog.close()
        if runlog is not None:
            finish_runlog(runlog, summary, reached_vehicle=app is not None and app.ready)
        control.close()  # last: the port's lock is released only once the link is closed
    if signal.SIGINT in signals:
        raise Interrupted(f"run stopped (Ctrl-C) as service.on_sigterm says; logs in {runlog.path}")
    return 0
