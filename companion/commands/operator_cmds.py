"""`chase arm | disarm | takeoff --alt M | land | hold | chase | offset B L U [--local] | status [--json]` (DESIGN.md §5 "CLI").

One action each, one line out (``status``: one screen, or one JSON object with ``--json``), the
same line whichever way the action went. A running `chase run` service gets the request on its
control socket; without one the command talks to the vehicle itself (``--connect``,
``--autopilot``), unless a service holds that port while its socket is not reachable from here
(then it refuses, naming the sockets it tried). See `companion.operator`.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math

from companion.config import add_config_arguments, check, config_from_args
from companion.control import client_paths, jsonable, trusted_uids
from companion.errors import UsageError
from companion.operator import OperatorRequest, run_request

_HELP = {
    "arm": ("arm the vehicle", "Arm the vehicle (ArduPilot: switches to GUIDED first). Waits for the ACK and the armed flag."),
    "disarm": ("disarm the vehicle", "Disarm the vehicle (the autopilot refuses in the air)."),
    "takeoff": ("take off to --alt metres", "Take off to --alt metres above home (the vehicle must be armed)."),
    "land": ("land now", "Switch the autopilot to its land mode; the companion stops commanding."),
    "hold": ("hold position", "Switch the autopilot to its hold mode (PX4 AUTO.LOITER, ArduPilot LOITER); a chase pauses."),
    "chase": ("start chasing now (needs `chase run`)", "Tell the running `chase run` service to start chasing the car now."),
    "land-on-car": ("land on the moving car (needs `chase run`)",
                    "Tell the running `chase run` service to land on the car's roof: chase, descend inside a cone "
                    "that narrows with height (aborting back to the chase height when the error or the target's "
                    "age grows), touch down and disarm (docking section of the config)."),
    "offset": ("change the follow offset in flight (needs `chase run`)",
               ("Move the follow offset to BEHIND LEFT UP metres in the car's frame (with --local: NORTH EAST UP in "
                "the local frame), at planner.offset's speed and acceleration limits; out-of-range values change "
                "nothing.")),
    "status": ("one screen of vehicle and chase status", "Mode, armed, position, target freshness and the last plan status."),
}


def register(sub) -> None:
    for name in ("arm", "disarm", "takeoff", "land", "hold", "chase", "land-on-car", "offset", "status"):
        short, long = _HELP[name]
        p = sub.add_parser(
            name,
            help=short,
            description=f"{long} When a `chase run` service answers on the control socket the request goes to it; "
            "otherwise the command connects to the vehicle itself"
            + (f" ({name} cannot: it needs the service)." if name in ("chase", "land-on-car", "offset") else
               ", unless a service holds that port (then it refuses and names the sockets it tried)."),
        )
        if name == "takeoff":
            p.add_argument("--alt", type=float, required=True, metavar="M", help="altitude above home, metres (0.5..500)")
        if name == "offset":
            p.add_argument("behind", type=finite_metres, metavar="BEHIND",
                           help="metres behind the car (negative: ahead); with --local: NORTH")
            p.add_argument("left", type=finite_metres, metavar="LEFT",
                           help="metres to the car's left (negative: right); with --local: EAST")
            p.add_argument("up", type=finite_metres, metavar="UP", help="metres above the car's ground")
            p.add_argument("--local", action="store_true",
                           help="the three numbers are NORTH EAST UP in the local frame, not the car's")
        if name == "status":
            p.add_argument("--json", action="store_true", help="print one JSON object instead of the screen")
        if name not in ("chase", "land-on-car", "offset"):
            p.add_argument("--connect", metavar="CONN", default=None,
                           help="vehicle connection when no service runs (default link.connect: udpin:0.0.0.0:14540)")
            p.add_argument("--autopilot", choices=("auto", "px4", "ardupilot"), default=None,
                           help="autopilot dialect (default link.autopilot: auto, from HEARTBEAT)")
            p.add_argument("--timeout", type=float, default=5.0, metavar="S",
                           help="give up reaching the vehicle after S seconds (default 5)")
        p.add_argument("--socket", metavar="PATH", default=None,
                       help="control socket of the service (default service.control_socket)")
        add_config_arguments(p)
        p.set_defaults(func=run, action=name)


def finite_metres(text: str) -> float:
    """A finite number of metres (argparse type): ``nan`` and ``inf`` are usage errors."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number of metres, got {text!r}") from None
    if not math.isfinite(value):
        raise argparse.ArgumentTypeError(f"expected a finite number of metres, got {text!r}")
    return value


def _link_config(args: argparse.Namespace, cfg):
    """The config's link section with --connect/--autopilot (LinkConfigError, exit 2, when bad)."""
    changes = {"tlog_path": ""}  # a one-shot command records no flight log
    if getattr(args, "connect", None) is not None:
        changes["connect"] = args.connect
    if getattr(args, "autopilot", None) is not None:
        changes["autopilot"] = args.autopilot
    return check(dataclasses.replace(cfg.link, **changes), "link")


def run(args: argparse.Namespace) -> int:
    from companion.clock import RealClock
    from link.connection_strings import parse_connection_string

    # Everything the user typed is checked before a socket is opened (nothing reaches the vehicle).
    cfg = config_from_args(args)
    offset = (args.behind, args.left, args.up) if args.action == "offset" else None
    request = OperatorRequest(args.action, getattr(args, "alt", None), offset,
                              "local" if getattr(args, "local", False) else "car")
    link = _link_config(args, cfg)
    parse_connection_string(link.connect)
    if link.target:
        parse_connection_string(link.target)
    timeout_s = getattr(args, "timeout", 5.0)
    if not (timeout_s > 0.0 and timeout_s < 3600.0):
        raise UsageError(f"--timeout must be in (0, 3600) s, got {timeout_s}")
    socket_paths = client_paths(args.socket if args.socket is not None else cfg.service.control_socket)
    clock = RealClock()

    def connect_vehicle():
        from companion.clock import unix_time_s as wall_unix_s
        from link.mavlink_autopilot import MavlinkAutopilot
        from link.target_sources import open_mavlink_car

        autopilot = MavlinkAutopilot(link, clock, unix_time_s=wall_unix_s())
        target = None
        if args.action == "status":
            target = open_mavlink_car(link, clock, lambda: autopilot.origin, autopilot_connection=autopilot.conn,
                                      unix_time_s=wall_unix_s())
        return autopilot, target

    result = run_request(request, socket_paths, connect_vehicle, clock, timeout_s, link.connect,
                         trusted=trusted_uids(cfg.service.user))
    if args.action == "status" and args.json:
        print(json.dumps(jsonable(result.status), sort_keys=True))
    else:
        print(result.line)
    return 0
