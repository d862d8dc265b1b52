"""`chase run`: the companion service (DESIGN.md §5 "CLI", "systemd").

Connects to the vehicle (and the car), waits until it is ready (READY to systemd), then either
flies at once (``--auto``: arm, take off to ``--alt``, chase) or waits for the operator's
commands on the control socket (`companion.control`), running the fixed-rate loop the whole
time (WATCHDOG each healthy cycle, STATUS with the mission state). SIGTERM/SIGINT stop it as
`companion.app.STOP_TABLE` says for the state it is in (docs/deploy.md "Stopping"); the run
folder is complete when it exits.

The signal handlers are the first thing `run` installs, before the slow imports (~2 s) and
before anything is created or opened: a signal that arrives earlier (interpreter start and
argument parsing, ~0.7 s) finds nothing to clean up. One signal is the stop, a second one the
faster stop (no more waiting for touchdown), and no number of signals skips the stop.

Everything that can be checked before opening a link is checked first, so a bad config (exit
2), a bad connection string (exit 2) or an unreachable vehicle (exit 1, after ``--timeout``)
is one line on stderr and nothing was sent to the vehicle.
"""

from __future__ import annotations

import argparse
import dataclasses
import logging
import math
import signal
from typing import Callable

from companion.commands.conventions import Interrupted, positive_seconds
from companion.config import add_config_arguments, check, config_from_args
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
    p.add_argument("--api", choices=("pymavlink", "mavsdk"), default=None,
                   help="autopilot adapter (default link.api: pymavlink); mavsdk is PX4 only and needs --target "
                   "(MAVSDK owns the vehicle's connection)")
    p.add_argument("--auto", action="store_true", help="arm, take off and chase at once")
    p.add_argument("--alt", type=float, default=None, metavar="M",
                   help="take-off altitude for --auto, metres above home (default planner.follow_height_m)")
    p.add_argument("--duration", type=positive_seconds, default=None, metavar="S",
                   help="stop (as on SIGTERM) S seconds after the chase starts (--auto, or `chase chase`); the wait "
                   "for the vehicle and the take-off do not count (default: until stopped)")
    p.add_argument("--timeout", type=positive_seconds, default=60.0, metavar="S",
                   help="give up reaching a ready vehicle after S seconds (default 60)")
    p.set_defaults(func=run)


def _config(args: argparse.Namespace):
    from link.config import LinkConfig
    from link.connection_strings import parse_connection_string

    cfg = config_from_args(args)
    given = (("connect", args.connect), ("target", args.target), ("autopilot", args.autopilot),
             ("api", getattr(args, "api", None)))
    changes = {k: v for k, v in given if v is not None}
    link: LinkConfig = check(dataclasses.replace(cfg.link, **changes), "link") if changes else cfg.link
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


class StopSignals:
    """SIGTERM/SIGINT counted from the first instant of `run`, handed to the App once it exists.

    The handler only counts (async-signal safe): before the App exists the count waits in
    ``pending``; `attach` replays it into ``request_stop`` and forwards every later signal.
    ``received`` keeps which signals came (Ctrl-C ends with exit code 130, SIGTERM with 0).
    `restore` puts the previous handlers back.
    """

    SIGNALS = (signal.SIGTERM, signal.SIGINT)

    def __init__(self) -> None:
        self.pending = 0
        self.received: list[int] = []
        self.logs = ""  # the run folder once `_run` kept one (named in the Ctrl-C line)
        self._forward: Callable[[], None] | None = None
        self._previous = {sig: signal.signal(sig, self._on_signal) for sig in self.SIGNALS}

    def _on_signal(self, signum, frame) -> None:  # noqa: ARG002 - signal API
        self.received.append(signum)
        if self._forward is not None:
            self._forward()
        else:
            self.pending += 1

    @property
    def requested(self) -> bool:
        return self.pending > 0

    @property
    def interrupted(self) -> bool:
        return signal.SIGINT in self.received

    def attach(self, request_stop: Callable[[], None]) -> None:
        for _ in range(self.pending):
            request_stop()
        self._forward = request_stop

    def restore(self) -> None:
        for sig, handler in self._previous.items():
            signal.signal(sig, handler)


def run(args: argparse.Namespace) -> int:
    signals = StopSignals()  # first: a stop is defined from here on
    try:
        code = _run(args, signals)
    finally:
        signals.restore()
    if signals.interrupted:
        where = f"; logs in {signals.logs}" if signals.logs else "; no run folder kept"
        raise Interrupted(f"run stopped (Ctrl-C) as docs/deploy.md \"Stopping\" says{where}")
    return code


def _run(args: argparse.Namespace, signals: StopSignals) -> int:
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
    try:
        from companion.app import App
        from companion.clock import RealClock
        from companion.loop import CYCLE_COLUMNS
        from companion.run_summary import SummaryWriter, app_providers, finish_runlog, runlog_on_ready
        from companion.runlog import RunLog

        if signals.requested:  # during the imports: nothing was created or opened yet
            print("chase run: stopped before connecting", flush=True)
            return 0
        clock = RealClock()
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)  # a file-size limit fails the write (EFBIG), not the flight
        runlog = RunLog.create(cfg.log.runs_dir, CYCLE_COLUMNS, now_s=clock.now,
                               flush_interval_s=cfg.log.flush_interval_s, max_bytes=cfg.log.max_run_bytes)
        runlog.write_config(cfg)
        app = App.open(cfg, clock, runlog=runlog)
        with app:  # stops (STOP_TABLE) and closes on the way out, whatever happened
            app.control = control  # answered from the first cycle, also while waiting for the vehicle
            summary = SummaryWriter(runlog, app_providers(app), clock.now)  # every minute, and at exit
            app.loop.on_cycle.append(summary.tick)
            signals.attach(app.request_stop)
            print(f"chase run: connecting to {cfg.link.connect} (logs in {runlog.path}, control socket {control.path})",
                  flush=True)
            if app.stop_requested or not app.connect(args.timeout):
                print("chase run: stopped before the vehicle was ready", flush=True)
                return 0
            runlog_on_ready(runlog, cfg.log.keep_runs)
            tel = app.loop.telemetry
            print(f"chase run: ready ({tel.flavour.value if tel.flavour else '?'}, mode {tel.mode})", flush=True)
            if args.auto:
                app.auto(alt)
                if not app.stop_requested:
                    print("chase run: chasing", flush=True)
            app.run(until=_chase_lasted(app, args.duration))
            outcome = app.stop()
            tel = app.loop.telemetry
            vehicle = f"vehicle {'armed' if tel.armed else 'disarmed'}, mode {tel.mode}" if tel is not None else "no vehicle"
            print(f"chase run: stopped in {outcome.final_state} (found {outcome.phase}: {outcome.done}; {vehicle}; "
                  f"{app.loop.stats.cycles} cycles, {app.loop.stats.late_cycles} late)", flush=True)
    finally:
        if app is None and runlog is not None:
            runlog.close()  # App.open failed; a running App closes it on leaving the with block
        if runlog is not None:
            if finish_runlog(runlog, summary, reached_vehicle=app is not None and app.ready):
                signals.logs = str(runlog.path)
        control.close()  # last: the port's lock is released only once the link is closed
    return 0


def _chase_lasted(app, duration_s: float | None) -> Callable[[], bool] | None:
    """``--duration`` counts from the chase start (`App.chase_started_s`), not from the process start."""
    if duration_s is None:
        return None
    return lambda: math.isfinite(app.chase_started_s) and app.clock.now() - app.chase_started_s >= duration_s
