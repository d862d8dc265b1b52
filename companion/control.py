"""The local control protocol between the operator commands and a running `chase run` (DESIGN.md §5 "CLI").

A unix-domain stream socket at ``service.control_socket``. One request per connection: the
client sends one JSON object and a newline, the service answers one JSON object and a newline
and closes. Requests are ``{"cmd": NAME, ...}`` with NAME one of `COMMANDS`; answers are
``{"ok": true, "result": ...}`` or ``{"ok": false, "error": "one line", "exit_code": 1|2}``.
Anything else (bad JSON, unknown command, a request longer than `MAX_MESSAGE_BYTES`) gets an
``ok: false`` answer with exit code 2 and changes nothing.

`ControlServer.poll(app)` never blocks: the listening socket and every accepted connection are
non-blocking, partial requests are kept between polls, and a connection that has not sent a
whole request within ``request_timeout_s`` is dropped. The service calls it once per cycle.
The app's actions run inside ``poll``: an app whose actions wait for an ACK should queue them.

Where the socket lives when the config says ``""`` (the default, so one config file works on
every machine): the first of `candidate_paths` whose folder the service can write; clients try
every candidate that exists, so an operator's shell finds a service started by systemd.
"""

from __future__ import annotations

import enum
import errno
import json
import logging
import math
import os
import socket
import stat
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Mapping, Protocol

from companion.errors import ChaseError, UsageError
from link.ports import LinkError

_log = logging.getLogger("companion")

# What the service answers. "status" reads; the others act on the vehicle.
COMMANDS = ("ping", "status", "arm", "disarm", "takeoff", "land", "hold", "chase")
MAX_MESSAGE_BYTES = 64 * 1024  # a status answer is ~1 kB; anything near this is not ours
MAX_CONNECTIONS = 8  # pending operator connections served at once; more wait in the backlog
SYSTEM_SOCKET = "/run/chase/control.sock"  # systemd RuntimeDirectory=chase
_SUN_PATH_MAX = 107  # bytes, unix(7): sun_path is 108 including the terminating NUL
TAKEOFF_ALT_RANGE_M = (0.5, 500.0)  # the adapters' own range; checked before anything reaches the vehicle


class ControlError(ChaseError):
    """The control socket cannot be served or the answer is not understood (exit code 1)."""


class ServiceUnavailable(ControlError):
    """No `chase run` answers on the control socket (no file, or nobody listening)."""


class ControlTimeout(ControlError):
    """The service accepted the connection but did not answer in time."""


class App(Protocol):
    """What `ControlServer` drives: the running service (companion.app.App)."""

    def arm(self) -> Any: ...

    def disarm(self) -> Any: ...

    def takeoff(self, alt_m: float) -> Any: ...

    def land(self) -> Any: ...

    def hold(self) -> Any: ...

    def start_chase(self) -> Any: ...

    def status(self) -> dict: ...


# ------------------------------------------------------------------------------------ paths
def candidate_paths(env: Mapping[str, str] | None = None, uid: int | None = None) -> list[str]:
    """Where a default (``""``) control socket may live, in order of preference."""
    env = os.environ if env is None else env
    uid = os.getuid() if uid is None else uid
    out = [SYSTEM_SOCKET]
    runtime = env.get("XDG_RUNTIME_DIR", "")
    if runtime:
        out.append(os.path.join(runtime, "chase", "control.sock"))
    out.append(os.path.join("/tmp", f"chase-{uid}", "control.sock"))
    return out


def server_path(configured: str, env: Mapping[str, str] | None = None, uid: int | None = None) -> str:
    """The socket path `chase run` binds: ``configured``, or the first candidate it can create."""
    if configured:
        return configured
    candidates = candidate_paths(env, uid)
    for path in candidates[:-1]:
        folder = os.path.dirname(path)
        if os.path.isdir(folder) and os.access(folder, os.W_OK | os.X_OK):
            return path
        if path != SYSTEM_SOCKET and os.access(os.path.dirname(folder), os.W_OK | os.X_OK):
            return path  # $XDG_RUNTIME_DIR/chase can be created
    return candidates[-1]


def client_paths(configured: str, env: Mapping[str, str] | None = None, uid: int | None = None) -> list[str]:
    """The socket paths a command tries: ``configured``, else every candidate that exists."""
    if configured:
        return [configured]
    found = [p for p in candidate_paths(env, uid) if _is_socket(p)]
    return found or [server_path("", env, uid)]


def _is_socket(path: str) -> bool:
    try:
        return stat.S_ISSOCK(os.stat(path).st_mode)
    except OSError:
        return False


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


def decode_message(data: bytes) -> dict:
    """The JSON object of one message (without its newline); ValueError when it is not one."""
    try:
        obj = json.loads(data.decode("utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise ValueError(f"not a JSON message: {exc}") from None
    if not isinstance(obj, dict):
        raise ValueError(f"expected a JSON object, got {type(obj).__name__}")
    return obj


def jsonable(value: Any) -> Any:
    """Plain JSON data for a status dict: numpy values as lists/floats, NaN/inf as None, enums as values."""
    if isinstance(value, enum.Enum):
        return jsonable(value.value)
    if isinstance(value, Mapping):
        return {str(k): jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [jsonable(v) for v in value]
    if hasattr(value, "tolist") and callable(value.tolist):
        return jsonable(value.tolist())
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if value is None or isinstance(value, (bool, int, float, str)):
        return value
    return str(value)


def valid_takeoff_alt(alt: object) -> bool:
    """``alt`` is a finite number of metres (not a bool) within `TAKEOFF_ALT_RANGE_M`."""
    lo, hi = TAKEOFF_ALT_RANGE_M
    return not isinstance(alt, bool) and isinstance(alt, (int, float)) and math.isfinite(alt) and lo <= alt <= hi


def error_answer(message: str, exit_code: int = 1) -> dict:
    return {"ok": False, "error": message, "exit_code": int(exit_code)}


def handle_request(app: App, request: Mapping[str, Any]) -> dict:
    """Run one decoded request against ``app`` and return the answer (never raises for bad input).

    ``takeoff`` needs ``alt_m`` (number, 0.5..500 m, checked here so a typo never reaches the
    vehicle). Errors the app raises become ``ok: false`` with their exit code.
    """
    cmd = request.get("cmd")
    if cmd not in COMMANDS:
        return error_answer(f"unknown request {cmd!r} (known: {', '.join(COMMANDS)})", 2)
    extra = set(request) - {"cmd"} - ({"alt_m"} if cmd == "takeoff" else set())
    if extra:
        return error_answer(f"{cmd}: unexpected field(s) {', '.join(sorted(map(str, extra)))}", 2)
    try:
        if cmd == "ping":
            return {"ok": True, "result": "pong"}
        if cmd == "status":
            return {"ok": True, "result": jsonable(app.status())}
        if cmd == "takeoff":
            alt = request.get("alt_m")
            if not valid_takeoff_alt(alt):
                return error_answer(f"takeoff: alt_m must be a number in [0.5, 500] m, got {alt!r}", 2)
            result = app.takeoff(float(alt))
        elif cmd == "chase":
            result = app.start_chase()
        else:
            result = getattr(app, cmd)()
    except (ChaseError, LinkError) as exc:
        return error_answer(str(exc), exc.exit_code)
    except ValueError as exc:  # the app rejecting an argument
        return error_answer(str(exc), 2)
    return {"ok": True, "result": jsonable(result) if result is not None else "done"}


# ------------------------------------------------------------------------------------ server
@dataclass
class _Conn:
    sock: socket.socket
    opened_s: float
    buf: bytearray = field(default_factory=bytearray)
    out: bytes = b""


class ControlServer:
    """Serves the control socket for the running service; `poll` never blocks.

    Parameters
    ----------
    path : str
        Socket path (resolve ``service.control_socket`` with `server_path`). Its folder is
        created (mode 0770) if missing. A stale socket file (nobody listening) is replaced;
        a live one means another service runs: `ControlError`.
    request_timeout_s : float
        A connection that has not sent a whole request (or taken its answer) after this long
        is dropped (s).
    now_s : callable
        Time source for that timeout only (s, monotonic).
    """

    def __init__(self, path: str, request_timeout_s: float = 1.0, now_s: Callable[[], float] = time.monotonic) -> None:
        self.path = _check_path(path)
        if not (math.isfinite(request_timeout_s) and request_timeout_s > 0.0):
            raise UsageError(f"request_timeout_s must be > 0, got {request_timeout_s}")
        self.request_timeout_s = request_timeout_s
        self._now_s = now_s
        self._conns: list[_Conn] = []
        self.served = 0
        self.rejected = 0
        folder = Path(self.path).parent
        try:
            folder.mkdir(mode=0o770, parents=True, exist_ok=True)
        except OSError as exc:
            raise ControlError(f"control socket folder {folder}: {exc.strerror or exc}") from exc
        self._replace_stale()
        self._sock = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        try:
            self._sock.bind(self.path)
            # Group members (the operator's account) may command; others may not.
            os.chmod(self.path, 0o660)
            self._sock.listen(MAX_CONNECTIONS)
        except OSError as exc:
            self._sock.close()
            raise ControlError(f"cannot serve the control socket {self.path}: {exc.strerror or exc}") from exc
        self._sock.setblocking(False)
        self.closed = False
        _log.info("control socket: %s", self.path)

    def _replace_stale(self) -> None:
        if not os.path.lexists(self.path):
            return
        if not _is_socket(self.path):
            raise ControlError(f"{self.path} exists and is not a socket: not replacing it")
        probe = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        probe.settimeout(0.2)
        try:
            probe.connect(self.path)
        except OSError:
            os.unlink(self.path)  # left behind by a service that died: nobody listens
            return
        finally:
            probe.close()
        raise ControlError(f"another chase service is already answering on {self.path}")

    def poll(self, app: App) -> int:
        """Accept, read, answer whatever is ready now; returns the number of requests answered."""
        if self.closed:
            return 0
        self._accept()
        answered = 0
        now = self._now_s()
        for conn in list(self._conns):
            if not conn.out:
                answered += self._read(conn, app)
            if conn.out:
                self._write(conn)
            if conn in self._conns and now - conn.opened_s > self.request_timeout_s:
                _log.info("control: dropping a connection that sent no whole request in %.1f s", self.request_timeout_s)
                self._drop(conn)
        return answered

    def _accept(self) -> None:
        while len(self._conns) < MAX_CONNECTIONS:
            try:
                sock, _ = self._sock.accept()
            except (BlockingIOError, InterruptedError):
                return
            except OSError as exc:
                _log.warning("control: accept failed: %s", exc)
                return
            sock.setblocking(False)
            self._conns.append(_Conn(sock, self._now_s()))

    def _read(self, conn: _Conn, app: App) -> int:
        while True:
            try:
                chunk = conn.sock.recv(4096)
            except (BlockingIOError, InterruptedError):
                return 0
            except OSError:
                self._drop(conn)
                return 0
            if not chunk:  # the client went away before finishing its request
                self._drop(conn)
                return 0
            conn.buf += chunk
            line, sep, _ = bytes(conn.buf).partition(b"\n")
            if sep:
                conn.out = encode_message(self._answer(app, line))
                self.served += 1
                return 1
            if len(conn.buf) > MAX_MESSAGE_BYTES:
                self.rejected += 1
                conn.out = encode_message(error_answer(f"request longer than {MAX_MESSAGE_BYTES} bytes", 2))
                return 1

    def _answer(self, app: App, line: bytes) -> dict:
        try:
            request = decode_message(line)
        except ValueError as exc:
            self.rejected += 1
            return error_answer(f"bad request: {exc}", 2)
        try:
            answer = handle_request(app, request)
        except Exception as exc:  # noqa: BLE001 - an operator request must never stop the flight loop
            _log.exception("control: request %r failed", request.get("cmd"))
            return error_answer(f"{request.get('cmd')}: internal error: {type(exc).__name__}: {exc}", 1)
        if not answer["ok"]:
            _log.info("control: %s refused: %s", request.get("cmd"), answer["error"])
        return answer

    def _write(self, conn: _Conn) -> None:
        try:
            sent = conn.sock.send(conn.out)
        except (BlockingIOError, InterruptedError):
            return
        except OSError:
            self._drop(conn)
            return
        conn.out = conn.out[sent:]
        if not conn.out:
            self._drop(conn)

    def _drop(self, conn: _Conn) -> None:
        conn.sock.close()
        if conn in self._conns:
            self._conns.remove(conn)

    def close(self) -> None:
        """Stop serving and remove the socket file; safe to call twice."""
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

    def __enter__(self) -> "ControlServer":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


# ------------------------------------------------------------------------------------ client
class ControlClient:
    """Sends one request to a running service and returns its answer."""

    def __init__(self, path: str) -> None:
        self.path = _check_path(path)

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
        ControlTimeout
            The service did not answer within ``timeout_s``.
        ControlError
            The answer is not a protocol message.
        """
        if not (math.isfinite(timeout_s) and timeout_s > 0.0):
            raise UsageError(f"timeout_s must be > 0, got {timeout_s}")
        data = encode_message(request)
        sock = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        deadline = time.monotonic() + timeout_s
        try:
            sock.settimeout(timeout_s)
            try:
                sock.connect(self.path)
            except (FileNotFoundError, ConnectionRefusedError) as exc:
                raise ServiceUnavailable(f"no chase service on {self.path}") from exc
            except PermissionError as exc:
                raise ControlError(f"no permission to use {self.path} (join the service's group)") from exc
            except socket.timeout as exc:
                raise ControlTimeout(f"chase service on {self.path} did not accept within {timeout_s:g} s") from exc
            except OSError as exc:
                if exc.errno in (errno.ENOTSOCK, errno.ECONNREFUSED, errno.ENOENT):
                    raise ServiceUnavailable(f"no chase service on {self.path}") from exc
                raise ControlError(f"cannot reach {self.path}: {exc.strerror or exc}") from exc
            sock.sendall(data)
            buf = bytearray()
            while b"\n" not in buf:
                remaining = deadline - time.monotonic()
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
        except ValueError as exc:
            raise ControlError(f"bad answer from {self.path}: {exc}") from exc
        if not isinstance(answer.get("ok"), bool):
            raise ControlError(f"bad answer from {self.path}: no 'ok' field")
        return answer
