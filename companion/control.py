"""The local control protocol between the operator commands and a running `chase run` (DESIGN.md §5 "CLI").

A unix-domain stream socket at ``service.control_socket``. One request per connection: the
client sends one JSON object and a newline (or closes its sending side after it), the service
answers one JSON object and a newline and closes. Requests are ``{"cmd": NAME, ...}`` with NAME
one of `COMMANDS`; answers are ``{"ok": true, "result": ..., "vehicle": {"mode", "armed"}}`` or
``{"ok": false, "error": "one line", "exit_code": 1|2, "reason": REASON}``.

Hostile input (issue 8): a request is at most `MAX_REQUEST_BYTES`, nested at most
`MAX_REQUEST_DEPTH` deep (checked before the JSON parser sees it), valid UTF-8, one JSON object
with known fields. Everything else gets an ``ok: false`` answer (exit code 2) naming the
reason, counted in `ControlServer.rejections` by reason (`REJECT_REASONS`), and changes
nothing. Nothing a client sends or does (floods, idle or half-closed connections, resets) can
raise out of `ControlServer.poll`.

`ControlServer.poll(app)` never blocks: the listening socket (backlog `BACKLOG`) and every
connection are non-blocking; each poll accepts up to `ACCEPT_PER_POLL` clients and reads each at
once (a client sends its request right after connecting, so most are answered in the poll that
accepts them); partial requests wait in a table of at most `MAX_CONNECTIONS`, and when it is
full the idlest one is evicted, so a new ``land``/``hold`` always gets a slot. Every connection
has a deadline (``request_timeout_s`` to send its request, as long again to take its answer).
The app's actions run inside ``poll``: an app whose actions wait for an ACK should queue them.

Where the socket lives, who may own it, and the one-service-per-port locks:
`companion.control_paths`.
"""

from __future__ import annotations

import enum
import errno
import json
import logging
import math
import os
import socket
from collections import Counter, abc
from dataclasses import dataclass, field
from typing import Any, Callable, Iterable, Mapping, Protocol

from companion.clock import monotonic_s
from companion.control_paths import (  # noqa: F401 - re-exported: the socket's paths belong to the protocol
    SOCKET_MODE,
    SYSTEM_SOCKET,
    AlreadyRunning,
    InstanceLock,
    UnsafeSocketPath,
    UntrustedService,
    candidate_paths,
    check_own_socket_file,
    check_service_path,
    client_paths,
    ensure_private_folder,
    link_lock_name,
    lock_folders,
    lock_held,
    peer_uid,
    server_path,
    trusted_uids,
)
from companion.errors import ChaseError, UsageError
from link.ports import LinkError

_log = logging.getLogger("companion")

# What the service answers. "status" reads; the others act on the vehicle.
COMMANDS = ("ping", "status", "arm", "disarm", "takeoff", "land", "hold", "chase", "land-on-car", "offset")
MAX_MESSAGE_BYTES = 64 * 1024  # an answer (a status is ~1 kB); anything near this is not ours
MAX_REQUEST_BYTES = 4096  # the longest real request is ~40 bytes
MAX_REQUEST_DEPTH = 4  # a request is a flat object; this leaves room, and stops the parser's recursion
MAX_ANSWER_DEPTH = 16  # a status answer nests 3 deep
MAX_CONNECTIONS = 64  # connections waiting for their request; the idlest is evicted past this
ACCEPT_PER_POLL = 32  # new connections taken per poll: bounds the CPU one loop cycle gives to clients (~0.25 ms each)
BACKLOG = 256  # kernel queue of connections not yet accepted (200 operators at once fit)
_RECV_BYTES = 4096
_DRAIN_RECVS = 4  # at most 256 kB of a client's surplus discarded before closing
_SUN_PATH_MAX = 107  # bytes, unix(7): sun_path is 108 including the terminating NUL
TAKEOFF_ALT_RANGE_M = (0.5, 500.0)  # the adapters' own range; checked before anything reaches the vehicle
# ``offset``'s fields per frame (planner/offset.py): car (behind, left, up), local (north, east, up), metres.
OFFSET_FIELDS = {"car": ("behind_m", "left_m", "up_m"), "local": ("north_m", "east_m", "up_m")}

# Why a request was not served (the keys of ControlServer.rejections).
REJECT_REASONS = (
    "too_long",        # no newline within MAX_REQUEST_BYTES
    "too_deep",        # JSON nested deeper than MAX_REQUEST_DEPTH
    "bad_utf8",        # not UTF-8
    "bad_json",        # not JSON
    "not_object",      # JSON, but not an object
    "unknown_cmd",     # no or an unknown "cmd"
    "bad_field",       # a field the command does not take
    "bad_value",       # a field's value out of range (takeoff alt_m)
    "refused",         # the app refused the action now (mission state, autopilot's NACK, ...)
    "internal_error",  # a bug: the app (or encoding its answer) raised something unexpected
    "idle_timeout",    # no whole request within request_timeout_s
    "write_timeout",   # the client did not take its answer within request_timeout_s
    "evicted",         # the table was full and this was the idlest connection
    "incomplete",      # the client closed before sending anything usable
    "reset",           # the connection failed (reset, broken pipe)
)


class ControlError(ChaseError):
    """The control socket cannot be served or the answer is not understood (exit code 1)."""


class ServiceUnavailable(ControlError):
    """No `chase run` answers on the control socket (no file, or nobody listening)."""


class ControlTimeout(ControlError):
    """The service accepted the connection but did not answer in time."""


class BadRequest(ValueError):
    """A request the protocol rejects; ``reason`` is one of `REJECT_REASONS`."""

    def __init__(self, reason: str, message: str) -> None:
        super().__init__(message)
        self.reason = reason


class App(Protocol):
    """What `ControlServer` drives: the running service (companion.app.App)."""

    def arm(self) -> Any: ...

    def disarm(self) -> Any: ...

    def takeoff(self, alt_m: float) -> Any: ...

    def land(self) -> Any: ...

    def hold(self) -> Any: ...

    def start_chase(self) -> Any: ...

    def set_offset(self, frame: str, vector: tuple[float, float, float]) -> Any: ...

    def status(self) -> dict: ...


def _check_path(path: str) -> str:
    if not isinstance(path, (str, os.PathLike)):
        raise UsageError(f"control socket path must be a string, got {path!r}")
    path = os.fspath(path)
    if not path or "\0" in path or len(path.encode()) > _SUN_PATH_MAX:
        raise UsageError(f"control socket path must be 1..{_SUN_PATH_MAX} bytes, got {path!r}")
    return path


# ------------------------------------------------------------------------------------ wire format
def encode_message(obj: Mapping[str, Any]) -> bytes:
    """One protocol message: compact JSON (NaN/inf as null) and a newline."""
    text = json.dumps(jsonable(obj), separators=(",", ":"), allow_nan=False)
    data = text.encode() + b"\n"
    if len(data) > MAX_MESSAGE_BYTES:
        raise ControlError(f"control message of {len(data)} bytes exceeds {MAX_MESSAGE_BYTES}")
    return data


def decode_message(data: bytes, max_bytes: int = MAX_MESSAGE_BYTES, max_depth: int = MAX_ANSWER_DEPTH) -> dict:
    """The JSON object of one message (without its newline).

    Checks, in order and before the JSON parser runs: length (``max_bytes``), UTF-8, nesting
    depth (``max_depth``; the server reads requests with `MAX_REQUEST_BYTES` and
    `MAX_REQUEST_DEPTH`); then JSON, then "is an object".

    Raises
    ------
    BadRequest
        With the reason (`REJECT_REASONS`) and a one-line message.
    """
    if len(data) > max_bytes:
        raise BadRequest("too_long", f"request longer than {max_bytes} bytes")
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise BadRequest("bad_utf8", f"not UTF-8 at byte {exc.start}") from None
    depth = nesting_depth(text, max_depth)
    if depth > max_depth:
        raise BadRequest("too_deep", f"JSON nested more than {max_depth} deep")
    try:
        obj = json.loads(text)
    except (json.JSONDecodeError, RecursionError, ValueError) as exc:
        raise BadRequest("bad_json", f"not a JSON message: {exc}") from None
    if not isinstance(obj, dict):
        raise BadRequest("not_object", f"expected a JSON object, got {type(obj).__name__}")
    return obj


def nesting_depth(text: str, limit: int = MAX_ANSWER_DEPTH) -> int:
    """The deepest nesting of ``[``/``{`` in JSON ``text``, ignoring brackets inside strings.

    Runs before `json.loads` so a deep request never reaches the (recursive) parser; stops
    scanning once past ``limit`` (the result is then ``limit + 1``).
    """
    if "[" not in text and "{" not in text:
        return 0
    depth = deepest = 0
    in_string = escaped = False
    for ch in text:
        if in_string:
            if escaped:
                escaped = False
            elif ch == "\\":
                escaped = True
            elif ch == '"':
                in_string = False
        elif ch == '"':
            in_string = True
        elif ch in "[{":
            depth += 1
            if depth > deepest:
                deepest = depth
                if deepest > limit:
                    return deepest  # enough to refuse; no need to scan a 4 kB bracket wall
        elif ch in "]}":
            depth -= 1
    return deepest


def jsonable(value: Any) -> Any:
    """Plain JSON data for a status dict: numpy values as lists/floats, NaN/inf as None, enums as values."""
    kind = type(value)
    if value is None or kind is str or kind is int or kind is bool:  # the common cases first: a status is hot
        return value
    if kind is float:
        return value if math.isfinite(value) else None
    if kind is dict:
        return {str(k): jsonable(v) for k, v in value.items()}
    if kind is list or kind is tuple:
        return [jsonable(v) for v in value]
    if isinstance(value, enum.Enum):
        return jsonable(value.value)
    if isinstance(value, abc.Mapping):
        return {str(k): jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [jsonable(v) for v in value]
    if hasattr(value, "tolist") and callable(value.tolist):
        return jsonable(value.tolist())
    if isinstance(value, float):
        return jsonable(float(value))
    if isinstance(value, (bool, int, str)):
        return value
    return str(value)


def valid_takeoff_alt(alt: object) -> bool:
    """``alt`` is a finite number of metres (not a bool) within `TAKEOFF_ALT_RANGE_M`."""
    lo, hi = TAKEOFF_ALT_RANGE_M
    return not isinstance(alt, bool) and isinstance(alt, (int, float)) and math.isfinite(alt) and lo <= alt <= hi


def offset_vector(frame: str, request: Mapping[str, Any]) -> tuple[float, float, float] | str:
    """``offset``'s three numbers (`OFFSET_FIELDS` of ``frame``), or why not (each a finite number,
    not a bool). The ranges are the planner's (``planner.offset``): `App.set_offset` checks them."""
    values = []
    for name in OFFSET_FIELDS[frame]:
        v = request.get(name)
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
            return f"offset: {name} must be a finite number of metres, got {str(v)[:40]!r}"
        values.append(float(v))
    return values[0], values[1], values[2]


def error_answer(message: str, exit_code: int = 1, reason: str = "refused") -> dict:
    return {"ok": False, "error": message, "exit_code": int(exit_code), "reason": reason}


def _vehicle(app: App) -> dict | None:
    """Mode and armed after an action, so the client prints the same line as a direct command."""
    try:
        st = app.status()
    except Exception:  # noqa: BLE001 - a status failure must not turn a done action into an error
        _log.exception("control: status after an action failed")
        return None
    if not isinstance(st, Mapping):
        return None
    return {"mode": jsonable(st.get("mode")), "armed": jsonable(st.get("armed"))}


def handle_request(app: App, request: Mapping[str, Any]) -> dict:
    """Run one decoded request against ``app`` and return the answer (never raises for bad input).

    ``takeoff`` needs ``alt_m`` (number, 0.5..500 m, checked here so a typo never reaches the
    vehicle). ``offset`` takes ``frame`` (``car``, the default, or ``local``) and that frame's
    `OFFSET_FIELDS`, each a finite number (the planner refuses out-of-range ones, changing
    nothing). ``disarm`` of a vehicle the app reports disarmed answers "already disarmed" without
    acting (as the direct command does). Errors the app raises (`ChaseError`, `LinkError`,
    `ValueError`) become ``ok: false`` with their exit code; anything else propagates (the
    server answers it as ``internal_error``).
    """
    cmd = request.get("cmd")
    if not isinstance(cmd, str) or cmd not in COMMANDS:
        shown = cmd if isinstance(cmd, (str, int, float, bool, type(None))) else type(cmd).__name__
        return error_answer(f"unknown request {str(shown)[:40]!r} (known: {', '.join(COMMANDS)})", 2, "unknown_cmd")
    frame = request.get("frame", "car") if cmd == "offset" else None
    if cmd == "offset" and frame not in OFFSET_FIELDS:
        return error_answer(f"offset: frame must be one of {', '.join(OFFSET_FIELDS)}, got {str(frame)[:40]!r}",
                            2, "bad_value")
    allowed = {"alt_m"} if cmd == "takeoff" else {"frame", *OFFSET_FIELDS[frame]} if cmd == "offset" else set()
    extra = set(request) - {"cmd"} - allowed
    if extra:
        names = ", ".join(sorted(repr(str(k)[:40]) for k in extra)[:5])
        return error_answer(f"{cmd}: unexpected field(s) {names}", 2, "bad_field")
    try:
        if cmd == "ping":
            return {"ok": True, "result": "pong"}
        if cmd == "status":
            return {"ok": True, "result": jsonable(app.status())}
        if cmd == "takeoff":
            alt = request.get("alt_m")
            if not valid_takeoff_alt(alt):
                lo, hi = TAKEOFF_ALT_RANGE_M
                return error_answer(f"takeoff: alt_m must be a number in [{lo:g}, {hi:g}] m, got {str(alt)[:40]!r}",
                                    2, "bad_value")
            result = app.takeoff(float(alt))
        elif cmd == "chase":
            result = app.start_chase()
        elif cmd == "land-on-car":
            result = app.land_on_car()
        elif cmd == "offset":
            vector = offset_vector(frame, request)
            if isinstance(vector, str):
                return error_answer(vector, 2, "bad_value")
            result = app.set_offset(frame, vector)
        elif cmd == "disarm" and (_vehicle(app) or {}).get("armed") is False:
            result = "already disarmed"
        else:
            result = getattr(app, cmd)()
    except (ChaseError, LinkError) as exc:
        return error_answer(str(exc), exc.exit_code, "refused")
    except ValueError as exc:  # the app rejecting an argument
        return error_answer(str(exc), 2, "refused")
    answer = {"ok": True, "result": jsonable(result) if result is not None else "done"}
    vehicle = _vehicle(app)
    if vehicle is not None:
        answer["vehicle"] = vehicle
    return answer


# ------------------------------------------------------------------------------------ server
@dataclass
class _Conn:
    sock: socket.socket
    deadline_s: float
    last_rx_s: float
    buf: bytearray = field(default_factory=bytearray)
    out: bytes = b""
    answered: bool = False
    closed: bool = False


class ControlServer:
    """Serves the control socket for the running service; `poll` never blocks and never raises.

    Parameters
    ----------
    path : str
        Socket path (resolve ``service.control_socket`` with `server_path`). Its folder is
        created mode 0750 if missing and must be ours and writable by nobody else
        (`UnsafeSocketPath`, exit 2). The socket is locked (``<path>.lock``, `AlreadyRunning`,
        exit 2, when another service holds it); a stale socket of ours is replaced; anything
        else at the path is refused.
    request_timeout_s : float
        A connection has this long to send its whole request, and as long again to take its
        answer; then it is dropped (s).
    now_s : callable
        Time source for those deadlines only (s, monotonic; a simulated clock in tests).
    links : iterable of str
        Connection strings this service will open: each is locked in the socket's folder
        (`companion.control_paths.link_lock_name`), so a second service on the same vehicle
        port fails here, before it opens anything (`AlreadyRunning`, exit 2).
    uid : int, optional
        The uid that must own the folder and a stale socket (default: ours; tests pass another).
    max_connections : int
        Size of the table of connections waiting for their request.
    other_lock_folders : iterable of str, optional
        Where other services' link locks may be (default: every default socket folder,
        `companion.control_paths.lock_folders`): a link locked there is `AlreadyRunning` too.
    """

    def __init__(self, path: str, request_timeout_s: float = 1.0, now_s: Callable[[], float] = monotonic_s,
                 links: Iterable[str] = (), uid: int | None = None, max_connections: int = MAX_CONNECTIONS,
                 other_lock_folders: Iterable[str] | None = None) -> None:
        self.path = _check_path(path)
        if not (math.isfinite(request_timeout_s) and request_timeout_s > 0.0):
            raise UsageError(f"request_timeout_s must be > 0, got {request_timeout_s}")
        if max_connections < 1:
            raise UsageError(f"max_connections must be >= 1, got {max_connections}")
        self.request_timeout_s = request_timeout_s
        self.max_connections = int(max_connections)
        self._now_s = now_s
        self._conns: list[_Conn] = []
        self.served = 0  # requests answered (ok or not)
        self.rejections: Counter[str] = Counter()  # by reason, REJECT_REASONS
        self.closed = True
        self._locks: list[InstanceLock] = []
        uid = os.geteuid() if uid is None else uid
        folder = os.path.dirname(os.path.abspath(self.path))
        ensure_private_folder(folder, uid)
        try:
            self._locks.append(InstanceLock(self.path + ".lock", f"the control socket {self.path}"))
            others = [f for f in (lock_folders([]) if other_lock_folders is None else other_lock_folders)
                      if os.path.abspath(f) != folder]
            for conn in links:
                name = _link_lock_name(conn)
                if name is None:
                    continue
                self._locks.append(InstanceLock(os.path.join(folder, name), f"the link {conn}"))
                for other in others:  # a service with its socket elsewhere (the system one, say)
                    held = os.path.join(other, name)
                    if lock_held(held):
                        raise AlreadyRunning(f"another chase service holds the link {conn} (lock {held}): not starting")
            self._replace_stale(uid)
            self._sock = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        except BaseException:
            self._release()
            raise
        try:
            self._sock.bind(self.path)
            # The group (the operators, docs/deploy.md) may command; others may not.
            os.chmod(self.path, SOCKET_MODE)
            self._sock.listen(BACKLOG)
            self._sock.setblocking(False)
        except OSError as exc:
            self._sock.close()
            self._release()
            raise ControlError(f"cannot serve the control socket {self.path}: {exc.strerror or exc}") from exc
        self.closed = False
        _log.info("control socket: %s", self.path)

    @property
    def rejected(self) -> int:
        """All rejections, whatever the reason."""
        return sum(self.rejections.values())

    def _replace_stale(self, uid: int) -> None:
        if not check_own_socket_file(self.path, uid):
            return
        probe = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        probe.settimeout(0.2)
        try:
            probe.connect(self.path)
        except OSError:
            os.unlink(self.path)  # left behind by a service that died: nobody listens
            return
        finally:
            probe.close()
        # We hold the lock, so this is a service that does not lock (an older chase): still ours to respect.
        raise AlreadyRunning(f"another chase service is already answering on {self.path}: not starting")

    # ---------------------------------------------------------------- serving
    def poll(self, app: App) -> int:
        """Accept, read, answer whatever is ready now; returns the number of requests answered."""
        if self.closed:
            return 0
        answered = 0
        try:
            answered += self._accept(app)
        except Exception:  # noqa: BLE001 - nothing a client does may stop the flight loop
            _log.exception("control: accept failed")
        now = self._now_s()
        for conn in list(self._conns):
            try:
                answered += self._serve(conn, app, now)
            except Exception:  # noqa: BLE001 - same: drop this client, keep serving the others
                _log.exception("control: a connection failed")
                self._count("internal_error")
                self._drop(conn)
        return answered

    def _accept(self, app: App) -> int:
        answered = 0
        for _ in range(ACCEPT_PER_POLL):
            try:
                sock, _ = self._sock.accept()
            except (BlockingIOError, InterruptedError):
                break
            except OSError as exc:  # EMFILE, ENFILE, ...: try again next poll
                _log.warning("control: accept failed: %s", exc)
                break
            now = self._now_s()
            conn = _Conn(sock, now + self.request_timeout_s, now)
            try:
                sock.setblocking(False)
                answered += self._serve(conn, app, now)  # most clients have sent their request already
            except Exception:  # noqa: BLE001
                _log.exception("control: a new connection failed")
                self._count("internal_error")
                self._drop(conn)
            if conn.closed:
                continue
            if len(self._conns) >= self.max_connections:
                self._evict_idlest()
            self._conns.append(conn)
        return answered

    def _serve(self, conn: _Conn, app: App, now: float) -> int:
        answered = 0
        if not conn.answered:
            answered = self._read(conn, app, now)
        if conn.out and not conn.closed:
            self._write(conn)
        if not conn.closed and now > conn.deadline_s:
            if conn.answered:
                self._reject_and_drop(conn, "write_timeout")
            else:
                self._reject_and_drop(conn, "idle_timeout", f"no whole request within {self.request_timeout_s:g} s")
        return answered

    def _read(self, conn: _Conn, app: App, now: float) -> int:
        while True:
            try:
                chunk = conn.sock.recv(_RECV_BYTES)
            except (BlockingIOError, InterruptedError):
                return 0
            except OSError:
                self._reject_and_drop(conn, "reset")
                return 0
            if not chunk:  # the client closed its sending side
                if conn.buf.strip():
                    return self._finish(conn, app, bytes(conn.buf), now)  # a request without its newline
                self._reject_and_drop(conn, "incomplete")
                return 0
            conn.last_rx_s = now
            start = len(conn.buf)
            conn.buf += chunk
            nl = conn.buf.find(b"\n", start)
            if nl >= 0:
                return self._finish(conn, app, bytes(conn.buf[:nl]), now)
            if len(conn.buf) > MAX_REQUEST_BYTES:
                return self._finish(conn, app, bytes(conn.buf), now)  # decode_message says too_long

    def _finish(self, conn: _Conn, app: App, line: bytes, now: float) -> int:
        answer = self._answer(app, line)
        try:
            conn.out = encode_message(answer)
        except (ControlError, TypeError, ValueError) as exc:
            _log.error("control: cannot encode the answer to a request: %s", exc)
            answer = error_answer(f"internal error: answer not encodable: {exc}", 1, "internal_error")
            conn.out = encode_message(answer)
        if not answer["ok"]:
            self._count(answer.get("reason", "refused"))
        conn.answered = True
        conn.buf = bytearray()
        conn.deadline_s = now + self.request_timeout_s
        self.served += 1
        return 1

    def _answer(self, app: App, line: bytes) -> dict:
        try:
            request = decode_message(line, MAX_REQUEST_BYTES, MAX_REQUEST_DEPTH)
        except BadRequest as exc:
            return error_answer(f"bad request: {exc}", 2, exc.reason)
        try:
            answer = handle_request(app, request)
            if request.get("cmd") == "status" and answer["ok"] and isinstance(answer["result"], dict):
                answer["result"]["control"] = {"served": self.served, "rejections": dict(self.rejections)}
        except Exception as exc:  # noqa: BLE001 - an operator request must never stop the flight loop
            _log.exception("control: request %r failed", request.get("cmd"))
            return error_answer(f"{str(request.get('cmd'))[:40]}: internal error: {type(exc).__name__}: {exc}",
                                1, "internal_error")
        if not answer["ok"]:
            _log.info("control: %s refused: %s", str(request.get("cmd"))[:40], answer["error"])
        return answer

    def _write(self, conn: _Conn) -> None:
        try:
            sent = conn.sock.send(conn.out)
        except (BlockingIOError, InterruptedError):
            return
        except OSError:
            self._reject_and_drop(conn, "reset")
            return
        conn.out = conn.out[sent:]
        if not conn.out:
            self._drop(conn)

    def _evict_idlest(self) -> None:
        waiting = [c for c in self._conns if not c.answered] or self._conns
        idlest = min(waiting, key=lambda c: c.last_rx_s)
        self._reject_and_drop(idlest, "evicted", "too many connections: this one was the idlest")

    def _count(self, reason: str) -> None:
        self.rejections[reason] += 1
        if self.rejections[reason] == 1 and reason != "refused":  # a flood must not flood the journal
            _log.warning("control: rejected a client (%s); further ones are only counted (chase status)", reason)

    def _reject_and_drop(self, conn: _Conn, reason: str, message: str = "") -> None:
        self._count(reason)
        if message and not conn.answered:
            try:  # best effort: the client learns why, when it still listens
                conn.sock.send(encode_message(error_answer(f"dropped: {message}", 1, reason)))
            except OSError:
                pass
        self._drop(conn)

    def _drop(self, conn: _Conn) -> None:
        if not conn.closed:
            conn.closed = True
            try:
                # Unread bytes make close() reset the connection, and the client would lose its
                # answer: discard what is queued (bounded) first.
                for _ in range(_DRAIN_RECVS):
                    if not conn.sock.recv(65536):
                        break
            except OSError:
                pass
            try:
                conn.sock.close()
            except OSError:
                pass
        if conn in self._conns:
            self._conns.remove(conn)

    def _release(self) -> None:
        for lock in self._locks:
            lock.release()
        self._locks = []

    def close(self) -> None:
        """Stop serving, remove the socket file, release the locks; safe to call twice."""
        if self.closed:
            return
        self.closed = True
        for conn in list(self._conns):
            self._drop(conn)
        self._sock.close()
        try:
            os.unlink(self.path)
        except FileNotFoundError:
            pass
        except OSError as exc:
            _log.warning("control: cannot remove %s: %s", self.path, exc)
        self._release()

    def __enter__(self) -> "ControlServer":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def _link_lock_name(conn: str) -> str | None:
    from link.connection_strings import parse_connection_string

    spec = parse_connection_string(conn)
    return link_lock_name(spec.kind, spec.host, spec.port, spec.device)


# ------------------------------------------------------------------------------------ client
class ControlClient:
    """Sends one request to a running service and returns its answer.

    ``trusted`` : uids that may own the socket, its folder and the serving process
    (default `companion.control_paths.trusted_uids`: root, the caller, the ``chase`` user).
    """

    def __init__(self, path: str, trusted: Iterable[int] | None = None) -> None:
        self.path = _check_path(path)
        self.trusted = frozenset(trusted_uids() if trusted is None else trusted)

    def request(self, request: Mapping[str, Any], timeout_s: float = 5.0) -> dict:
        """Send ``request`` (a JSON object), wait up to ``timeout_s`` (s) for the answer.

        Returns
        -------
        dict
            The service's answer: ``{"ok": True, "result": ...}`` or ``{"ok": False, "error": ..., "exit_code": ...}``.

        Raises
        ------
        ServiceUnavailable
            Nothing listens on the path (no file, connection refused): no service runs.
        UntrustedService
            The socket, its folder or the process serving it belongs to an untrusted user.
        ControlTimeout
            The service did not answer within ``timeout_s``.
        ControlError
            The answer is not a protocol message, or no permission to use the socket.
        """
        if not (math.isfinite(timeout_s) and timeout_s > 0.0):
            raise UsageError(f"timeout_s must be > 0, got {timeout_s}")
        data = encode_message(request)
        try:
            if not check_service_path(self.path, self.trusted):
                raise ServiceUnavailable(f"no chase service on {self.path}")
        except PermissionError as exc:
            raise ControlError(f"no permission to use {self.path} (join the chase group: docs/deploy.md)") from exc
        sock = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        deadline = monotonic_s() + timeout_s
        try:
            sock.settimeout(timeout_s)
            try:
                sock.connect(self.path)
            except (FileNotFoundError, ConnectionRefusedError) as exc:
                raise ServiceUnavailable(f"no chase service on {self.path}") from exc
            except PermissionError as exc:
                raise ControlError(f"no permission to use {self.path} (join the chase group: docs/deploy.md)") from exc
            except socket.timeout as exc:
                raise ControlTimeout(f"chase service on {self.path} did not accept within {timeout_s:g} s") from exc
            except OSError as exc:
                if exc.errno in (errno.ENOTSOCK, errno.ECONNREFUSED, errno.ENOENT):
                    raise ServiceUnavailable(f"no chase service on {self.path}") from exc
                raise ControlError(f"cannot reach {self.path}: {exc.strerror or exc}") from exc
            uid = peer_uid(sock)
            if uid is not None and uid not in self.trusted:
                raise UntrustedService(f"the process serving {self.path} runs as uid {uid}, "
                                       f"not as uid {' or '.join(map(str, sorted(self.trusted)))}: not talking to it")
            sock.sendall(data)
            buf = bytearray()
            while b"\n" not in buf:
                remaining = deadline - monotonic_s()
                if remaining <= 0.0:
                    raise ControlTimeout(f"chase service on {self.path} did not answer within {timeout_s:g} s")
                sock.settimeout(remaining)
                try:
                    chunk = sock.recv(4096)
                except socket.timeout as exc:
                    raise ControlTimeout(f"chase service on {self.path} did not answer within {timeout_s:g} s") from exc
                if not chunk:
                    raise ControlError(f"chase service on {self.path} closed the connection without an answer")
                buf += chunk
                if len(buf) > MAX_MESSAGE_BYTES:
                    raise ControlError(f"answer from {self.path} longer than {MAX_MESSAGE_BYTES} bytes")
        except (BrokenPipeError, ConnectionResetError) as exc:
            raise ControlError(f"chase service on {self.path} dropped the connection") from exc
        finally:
            sock.close()
        try:
            answer = decode_message(bytes(buf).partition(b"\n")[0])
        except BadRequest as exc:
            raise ControlError(f"bad answer from {self.path}: {exc}") from exc
        if not isinstance(answer.get("ok"), bool):
            raise ControlError(f"bad answer from {self.path}: no 'ok' field")
        return answer
