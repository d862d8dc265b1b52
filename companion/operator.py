"""What the operator commands do: `chase arm`, `disarm`, `takeoff --alt`, `land`, `hold`, `chase`, `offset`, `status`.

DESIGN.md §5 "CLI". Each command is one action and one line of output, the same line whichever
way it went (``disarm: disarmed (mode MANUAL, disarmed), done by the chase service on PATH`` or
``..., done directly over CONN``):

1. the request is checked first (config, connection string, altitude): bad input is a usage
   error (exit 2) before anything is opened or sent;
2. when a `chase run` service answers on the control socket (`companion.control`), the request
   goes to it, because the service owns the vehicle link and its mission state. A socket that
   an untrusted user owns is refused (`companion.control_paths`), never bypassed;
3. otherwise, only if no service holds the vehicle's port (`service_holding_link`), the command
   connects to the vehicle itself with the configured `Autopilot` (``--connect``,
   ``--autopilot``), waits a bounded time for its heartbeat, performs the action (ACK and
   confirmation inside the adapter, typed `link.ports` errors out), and closes. A service that
   holds the port but cannot be reached (its socket hidden, e.g. by ``PrivateTmp``) makes the
   command refuse, naming every socket it tried: a direct link would take the vehicle from it.
   ``chase`` and ``offset`` need the service: alone they would change a chase nobody flies.

Nothing here prints: `companion.commands.operator_cmds` prints the returned `OperatorResult`.
"""

from __future__ import annotations

import logging
import math
import os
from dataclasses import dataclass, field
from typing import Any, Callable, Iterable, Mapping, Sequence

import numpy as np

from companion.autopilot_limits import format_limits
from companion.control import (OFFSET_FIELDS, TAKEOFF_ALT_RANGE_M, ControlClient, ControlError, ServiceUnavailable,
                               valid_takeoff_alt)
from companion.control_paths import link_lock_name, lock_folders, lock_held, udp_port_in_use
from companion.errors import ChaseError, UsageError
from companion.setpoint_gate import format_gate_limits
from companion.takeoff_wait import TakeoffProgress, mission_progress, takeoff_wait_s, wait_airborne
from link.ports import Autopilot, Clock, LandedState, NotReady, Telemetry, TargetSource

_log = logging.getLogger("companion")

ACTIONS = ("arm", "disarm", "takeoff", "land", "hold", "chase", "land-on-car", "offset", "status")
NEEDS_SERVICE = ("chase", "land-on-car", "offset")  # alone they would change a chase nobody flies
STATUS_LISTEN_S = 1.5  # direct `status`: how long to listen for telemetry and the car
_POLL_S = 0.02


class VehicleUnreachable(ChaseError):
    """No autopilot heartbeat within the timeout (exit code 1)."""


class ServiceRequired(ChaseError):
    """The command needs a running `chase run` service and none answers (exit code 1)."""


class ServiceHoldsLink(ChaseError):
    """A service holds the vehicle's port but does not answer here: no direct link (exit code 1)."""


class ServiceRefused(ChaseError):
    """The service answered the request with an error; carries the service's exit code."""

    def __init__(self, message: str, exit_code: int = 1) -> None:
        super().__init__(message)
        self.exit_code = 2 if exit_code == 2 else 1


@dataclass(frozen=True)
class OperatorRequest:
    """One operator action; ``alt_m`` (m above home) only for ``takeoff``; ``offset_m`` (three
    numbers in ``frame``'s order, `companion.control.OFFSET_FIELDS`) only for ``offset``."""

    action: str
    alt_m: float | None = None
    offset_m: tuple[float, float, float] | None = None
    frame: str = "car"

    def __post_init__(self) -> None:
        if self.action not in ACTIONS:
            raise UsageError(f"unknown operator action {self.action!r} (known: {', '.join(ACTIONS)})")
        if self.action == "offset":
            if self.frame not in OFFSET_FIELDS:
                raise UsageError(f"offset frame must be one of {', '.join(OFFSET_FIELDS)}, got {self.frame!r}")
            v = self.offset_m
            if v is None or len(v) != 3 or not all(
                    isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x) for x in v):
                raise UsageError(f"offset needs three finite numbers of metres ({', '.join(OFFSET_FIELDS[self.frame])}), "
                                 f"got {v!r}")
        elif self.offset_m is not None:
            raise UsageError(f"{self.action} takes no offset")
        if self.action == "takeoff":
            if not valid_takeoff_alt(self.alt_m):
                lo, hi = TAKEOFF_ALT_RANGE_M
                raise UsageError(f"--alt must be a number of metres in [{lo:g}, {hi:g}], got {self.alt_m!r}")
        elif self.alt_m is not None:
            raise UsageError(f"{self.action} takes no altitude")

    def to_message(self) -> dict:
        """The control-protocol request (`companion.control.COMMANDS`)."""
        msg: dict[str, Any] = {"cmd": self.action}
        if self.action == "takeoff":
            msg["alt_m"] = float(self.alt_m)
        if self.action == "offset":
            msg["frame"] = self.frame
            msg.update({name: float(v) for name, v in zip(OFFSET_FIELDS[self.frame], self.offset_m)})
        return msg


@dataclass(frozen=True)
class OperatorResult:
    """What a command did: ``via`` is ``service`` or ``vehicle``; ``line`` is its one line of output.

    ``status`` holds the status object for ``status`` (see `direct_status` for the keys).
    """

    action: str
    via: str
    line: str
    status: dict | None = field(default=None)


# ------------------------------------------------------------------------------ one line, both ways
_DONE = {"arm": "armed", "disarm": "disarmed", "land": "landing", "hold": "holding", "chase": "chasing",
         "land-on-car": "landing on the car"}


def action_line(request: "OperatorRequest", mode: Any, armed: Any, done_by: str, outcome: str | None = None) -> str:
    """The one line an action prints, whether the service or the command itself did it (``done_by``)."""
    if outcome is None:
        outcome = f"takeoff to {request.alt_m:g} m accepted" if request.action == "takeoff" else _DONE[request.action]
    state = "armed" if armed is True else "disarmed" if armed is False else "armed ?"
    return f"{request.action}: {outcome} (mode {mode or '?'}, {state}), {done_by}"


# ------------------------------------------------------------------------------ through the service
def via_service(request: OperatorRequest, socket_paths: Sequence[str], timeout_s: float,
                trusted: Iterable[int] | None = None, clock: Clock | None = None) -> OperatorResult | None:
    """Send ``request`` to the first service answering on ``socket_paths``; None when none runs.

    ``takeoff`` returns once the service's ``status`` says airborne at the altitude
    (`companion.takeoff_wait`, bounded by `takeoff_wait_s`; needs ``clock``), so a ``chase``
    right after it is accepted.

    Raises
    ------
    ServiceRefused
        The service answered with an error (its exit code kept: 2 for a bad request).
    UntrustedService
        A socket (or its folder, or the process behind it) belongs to an untrusted user.
    ControlError
        A service is there but did not answer in time or answered nonsense.
    """
    for path in socket_paths:
        try:
            answer = ControlClient(path, trusted).request(request.to_message(), timeout_s)
        except ServiceUnavailable:
            continue
        if not answer["ok"]:
            raise ServiceRefused(f"{request.action}: the service refused: {answer.get('error', 'no reason given')}",
                                 int(answer.get("exit_code", 1)))
        result = answer.get("result")
        if request.action == "status":
            status = dict(result) if isinstance(result, Mapping) else {"service": result}
            status["source"] = "service"
            status["socket"] = path
            return OperatorResult("status", "service", format_status(status), status)
        vehicle = answer.get("vehicle") if isinstance(answer.get("vehicle"), Mapping) else {}
        if request.action == "takeoff" and clock is not None:
            p = _wait_airborne_via_service(ControlClient(path, trusted), clock, float(request.alt_m), timeout_s)
            return OperatorResult("takeoff", "service", action_line(
                request, vehicle.get("mode"), True, f"done by the chase service on {path}", f"airborne at {_height(p)}"))
        outcome = result if result == "already disarmed" or request.action == "offset" else None
        line = action_line(request, vehicle.get("mode"), vehicle.get("armed"), f"done by the chase service on {path}",
                           outcome)
        return OperatorResult(request.action, "service", line)
    return None


def service_holding_link(where: str, socket_paths: Sequence[str]) -> str:
    """Evidence that a `chase run` holds the vehicle link ``where`` ('' when none does).

    Two checks, both independent of whether its socket is visible from here:

    - its lock: every `chase run` holds ``link-<port key>.lock`` (flock) in its socket's folder
      (`companion.control_paths`); the folders of ``socket_paths`` and of every default socket
      location are looked at. Reliable across users and restarts (the kernel drops a dead
      process's flock), but invisible when the service's folder is in another mount namespace;
    - for ``udpin``: the UDP port itself. Binding it without SO_REUSEADDR fails while anyone
      listens there, whatever their namespace (the link shares ports with SO_REUSEADDR, which is
      how a second listener used to steal the autopilot's datagrams silently).
    """
    from link.connection_strings import parse_connection_string

    spec = parse_connection_string(where)
    name = link_lock_name(spec.kind, spec.host, spec.port, spec.device)
    if name is not None:
        for folder in lock_folders(socket_paths):
            path = os.path.join(folder, name)
            if lock_held(path):
                return f"its lock {path} is held"
    if spec.kind == "udpin" and udp_port_in_use(spec.host, spec.port):
        return f"UDP port {spec.port} is already bound by another process"
    return ""


def _height(p: TakeoffProgress) -> str:
    return f"{p.height_m:.1f} m" if math.isfinite(p.height_m) else "unknown height"


def _wait_airborne_via_service(client: ControlClient, clock: Clock, alt_m: float, timeout_s: float) -> TakeoffProgress:
    def progress() -> TakeoffProgress:
        answer = client.request({"cmd": "status"}, timeout_s)
        st = answer.get("result") if answer.get("ok") else None
        if not isinstance(st, Mapping):
            return TakeoffProgress(False, math.nan, "?", gave_up=f"status refused: {answer.get('error')}")
        mission = str(st.get("mission"))
        h = st.get("height_above_home_m")
        height = float(h) if isinstance(h, (int, float)) and not isinstance(h, bool) else math.nan
        return mission_progress(mission, height)

    return wait_airborne(progress, clock.sleep, clock.now, alt_m, takeoff_wait_s(alt_m))


def _wait_airborne_direct(autopilot: Autopilot, clock: Clock, alt_m: float) -> TakeoffProgress:
    def progress() -> TakeoffProgress:
        autopilot.poll()
        tel = autopilot.telemetry()
        home_z = tel.home_enu_m[2] if math.isfinite(tel.home_enu_m[2]) else 0.0
        state = tel.landed_state.name.lower()
        return TakeoffProgress(tel.armed and tel.landed_state is LandedState.IN_AIR,
                               float(tel.position_enu_m[2] - home_z), state,
                               "" if tel.armed else "the vehicle disarmed")

    return wait_airborne(progress, clock.sleep, clock.now, alt_m, takeoff_wait_s(alt_m))


# ------------------------------------------------------------------------------ straight to the vehicle
def wait_heard(autopilot: Autopilot, clock: Clock, timeout_s: float, where: str,
               tried: Sequence[str] = ()) -> Telemetry:
    """Poll until the autopilot's heartbeat is heard; `VehicleUnreachable` after ``timeout_s``.

    ``tried``: the control sockets that did not answer, named in the message.
    """
    deadline = clock.now() + timeout_s
    while True:
        autopilot.poll()
        tel = autopilot.telemetry()
        if tel.connected:
            return tel
        if clock.now() >= deadline:
            service = f"no chase service on {', '.join(tried)} and " if tried else ""
            raise VehicleUnreachable(
                f"{service}no vehicle heard on {where} within {timeout_s:g} s "
                "(is it running and sending to this port? check --connect" + (", --socket)" if tried else ")")
            )
        clock.sleep(_POLL_S)


def via_vehicle(request: OperatorRequest, autopilot: Autopilot, clock: Clock, timeout_s: float, where: str,
                target: TargetSource | None = None, listen_s: float = STATUS_LISTEN_S,
                tried: Sequence[str] = ()) -> OperatorResult:
    """Perform ``request`` on ``autopilot`` directly (no service).

    Parameters
    ----------
    timeout_s : float
        Bound on reaching the vehicle (heartbeat; for ``arm`` also a valid position) (s).
    where : str
        The connection string, for messages.
    target : TargetSource, optional
        The car, for ``status``'s target freshness.
    listen_s : float
        ``status``: how long to collect telemetry before reporting (s).
    tried : sequence of str
        The control sockets that did not answer (named when the vehicle does not either).
    """
    if request.action in NEEDS_SERVICE:
        raise ServiceRequired(f"{request.action}: needs a running `chase run` service (none answers on the control socket)")
    tel = wait_heard(autopilot, clock, timeout_s, where, tried)
    action = request.action
    done_by = f"done directly over {where}"
    if action == "status":
        end = clock.now() + listen_s
        while clock.now() < end:
            autopilot.poll()
            if target is not None:
                target.drain()
            clock.sleep(_POLL_S)
        status = direct_status(autopilot.telemetry(), target.latest() if target is not None else None, clock.now())
        status["connection"] = where
        return OperatorResult("status", "vehicle", format_status(status), status)
    outcome = None
    if action == "arm":
        autopilot.wait_ready(timeout_s)
        autopilot.arm()
    elif action == "disarm":
        if tel.armed:
            autopilot.disarm()
        else:
            outcome = "already disarmed"  # as the service answers: nothing sent
    elif action == "takeoff":
        autopilot.poll()
        if not autopilot.telemetry().armed:
            raise NotReady("takeoff needs an armed vehicle (run `chase arm` first)")
        autopilot.takeoff(float(request.alt_m))
        p = _wait_airborne_direct(autopilot, clock, float(request.alt_m))
        outcome = f"airborne at {_height(p)}"
    elif action == "land":
        autopilot.land()
    else:
        autopilot.hold()
    # The new mode arrives with the next HEARTBEAT (as through the service): the line shows what is known now.
    tel = autopilot.telemetry()
    return OperatorResult(action, "vehicle", action_line(request, tel.mode, tel.armed, done_by, outcome))


def status_vector(v: Any) -> list | None:
    """A vector as a JSON-ready list (mm resolution), None when any component is unknown."""
    arr = np.asarray(v, dtype=float)
    return None if not np.all(np.isfinite(arr)) else [round(float(x), 3) for x in arr]


def direct_status(tel: Telemetry, car, now_s: float) -> dict:
    """The status object when no service runs (the keys a service's status also uses).

    Keys (those of `companion.app.App.status` where they overlap): ``source``, ``connected``,
    ``autopilot`` (flavour), ``mode``, ``armed``, ``landed_state``, ``mission`` (None: no
    service), ``position_enu_m``, ``velocity_enu_m_s`` (None when unknown),
    ``battery_remaining_pct``, ``target_age_s`` (None: no car heard), ``target_position_enu_m``,
    ``plan_status`` (None: no service plans).
    """
    age = None if car is None else round(max(0.0, now_s - car.t_s), 3)
    battery = tel.battery_remaining_pct
    return {
        "source": "vehicle",
        "connected": bool(tel.connected),
        "autopilot": tel.flavour.value if tel.flavour is not None else None,
        "mode": tel.mode,
        "armed": bool(tel.armed),
        "landed_state": tel.landed_state.name.lower(),
        "mission": None,
        "position_enu_m": status_vector(tel.position_enu_m),
        "velocity_enu_m_s": status_vector(tel.velocity_enu_m_s),
        "battery_remaining_pct": None if not math.isfinite(battery) else float(battery),
        "target_age_s": age,
        "target_position_enu_m": None if car is None else status_vector(car.position_enu_m),
        "plan_status": None,
    }


def _int(value: Any) -> int:
    return value if isinstance(value, int) and not isinstance(value, bool) else 0


def _fmt(value: Any) -> str:
    if value is None:
        return "-"
    if isinstance(value, bool):
        return "yes" if value else "no"
    if isinstance(value, float):
        return f"{value:.2f}"
    return str(value)


def _fmt_xyz(v: Any) -> str:
    if not isinstance(v, (list, tuple)) or len(v) != 3 or any(x is None for x in v):
        return "unknown"
    return f"x {v[0]:+.2f}  y {v[1]:+.2f}  z {v[2]:+.2f} m (ENU)"


def format_status(status: Mapping[str, Any]) -> str:
    """One screen of status from a status object (service's or `direct_status`'s keys)."""
    age = status.get("target_age_s")
    fresh = status.get("target_freshness")
    fresh = None if fresh == "none" else fresh
    if age is None:
        target = "not heard"
    else:
        target = f"{fresh + ', ' if fresh else ''}{float(age):.2f} s old"
        if status.get("target_position_enu_m") is not None:
            target += f", at {_fmt_xyz(status.get('target_position_enu_m'))}"
    plan = status.get("plan_status")
    if plan is not None and status.get("plan_solve_ms") is not None:
        plan = f"{plan} ({float(status['plan_solve_ms']):.1f} ms)"
    at = status.get("socket") or status.get("connection")
    source = f"{status.get('source')} ({at})" if at else status.get("source")
    rows = [
        ("source", source),
        ("mission", status.get("mission") if status.get("mission") is not None else "- (no service)"),
        ("mode", status.get("mode") or "?"),
        ("armed", status.get("armed")),
        ("landed", status.get("landed_state")),
        ("position", _fmt_xyz(status.get("position_enu_m"))),
        ("target", target),
        ("last plan", plan if plan is not None else "- (no service)"),
    ]
    offset = status.get("offset_m")
    if offset is not None:  # the follow offset (planner/offset.py): now, and where it is moving to
        names = "behind/left/up" if status.get("offset_frame") == "car" else "north/east/up"
        target = status.get("offset_target_m")
        moving = f" -> {'/'.join(f'{v:g}' for v in target)}" if target is not None and target != offset else ""
        rows.append(("offset", f"{'/'.join(f'{v:g}' for v in offset)} m {names}{moving}"))
    if status.get("battery_remaining_pct") is not None:
        rows.append(("battery", f"{float(status['battery_remaining_pct']):.0f} %"))
    control = status.get("control")
    rejected = control.get("rejections") if isinstance(control, Mapping) else None
    if isinstance(rejected, Mapping) and rejected:
        by_reason = ", ".join(f"{k} {v}" for k, v in sorted(rejected.items(), key=lambda kv: -_int(kv[1]))[:4])
        rows.append(("control", f"{sum(_int(v) for v in rejected.values())} requests rejected ({by_reason})"))

    if status.get("logging") not in (None, "ok"):  # the service's run folder (companion.runlog.log_status)
        rows.append(("logging", f"{status['logging']}" + (f" ({status['log_error']})" if status.get("log_error") else "")))

    if status.get("converging") is not None:  # the planner's convergence watch (planner.convergence)
        rows.append(("converging", "yes" if status["converging"] else f"no: {status.get('converging_reason')}"))
    if isinstance(status.get("autopilot_limits"), Mapping):  # companion.autopilot_limits (issue 9)
        rows.append(("limits", format_limits(status["autopilot_limits"])))
    if isinstance(status.get("gate_limits"), Mapping):  # the setpoint gate's v/a limits and their sources
        rows.append(("gate lim", format_gate_limits(status["gate_limits"])))
    if status.get("failsafe_cause"):
        rows.append(("failsafe", status["failsafe_cause"]))
    elif status.get("last_failsafe_cause"):  # the mission moved on (disarmed after it): still said
        rows.append(("failsafe", f"{status['last_failsafe_cause']} (earlier this run)"))
    if status.get("gate_rejections"):  # the setpoint gate (companion.setpoint_gate)
        rows.append(("gate", f"{status['gate_rejections']} setpoints rejected, last: {status.get('gate_last_reason')}"))
    return "\n".join(f"{name:<10} {_fmt(value)}" for name, value in rows)


# ------------------------------------------------------------------------------ the whole command
def run_request(
    request: OperatorRequest,
    socket_paths: Sequence[str],
    connect_vehicle: Callable[[], tuple[Autopilot, TargetSource | None]],
    clock: Clock,
    timeout_s: float,
    where: str,
    service_timeout_s: float = 10.0,
    trusted: Iterable[int] | None = None,
    holder: Callable[[str, Sequence[str]], str] = service_holding_link,
) -> OperatorResult:
    """The service when one answers, else the vehicle (``connect_vehicle`` opens it, called only
    then, and only when ``holder(where, socket_paths)`` finds no service holding that link).

    ``service_timeout_s`` bounds the wait for each of the service's answers (an action it
    performs waits for the vehicle's ACK there); ``takeoff`` then waits for airborne
    (`takeoff_wait_s`). ``trusted``: uids that may own a control socket (default
    `companion.control_paths.trusted_uids`).
    """
    if not (math.isfinite(timeout_s) and timeout_s > 0.0):
        raise UsageError(f"--timeout must be a positive number of seconds, got {timeout_s}")
    try:
        result = via_service(request, socket_paths, service_timeout_s, trusted, clock)
    except ControlError as exc:
        raise ChaseError(f"{request.action}: {exc}") from exc
    if result is not None:
        return result
    tried = ", ".join(socket_paths)
    if request.action in NEEDS_SERVICE:
        raise ServiceRequired(
            f"{request.action}: needs a running `chase run` service; none answers on {tried} "
            "(start it with `chase run`, or set service.control_socket)"
        )
    evidence = holder(where, socket_paths)
    if evidence:
        raise ServiceHoldsLink(
            f"{request.action}: a chase service holds {where} ({evidence}) but none answers on {tried}: "
            "not taking the vehicle from it (use --socket with the service's control socket, docs/deploy.md)"
        )
    _log.info("no chase service on %s: talking to the vehicle on %s", tried, where)
    autopilot, target = connect_vehicle()
    try:
        return via_vehicle(request, autopilot, clock, timeout_s, where, target, tried=socket_paths)
    finally:
        if target is not None:
            target.close()
        autopilot.close()
