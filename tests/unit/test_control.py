"""The control socket between operator commands and `chase run` (companion.control)."""

from __future__ import annotations

import json
import math
import os
import shutil
import socket
import tempfile
import threading

import numpy as np
import pytest

from companion.control import (
    MAX_MESSAGE_BYTES,
    ControlClient,
    ControlError,
    ControlServer,
    ControlTimeout,
    ServiceUnavailable,
    candidate_paths,
    client_paths,
    handle_request,
    server_path,
)
from companion.errors import UsageError
from companion.mission import MissionState
from link.ports import CommandDenied


class FakeApp:
    def __init__(self) -> None:
        self.calls: list[tuple] = []
        self.fail_with: Exception | None = None

    def _do(self, *call):
        self.calls.append(call)
        if self.fail_with is not None:
            raise self.fail_with

    def arm(self):
        self._do("arm")

    def disarm(self):
        self._do("disarm")

    def takeoff(self, alt_m):
        self._do("takeoff", alt_m)

    def land(self):
        self._do("land")

    def hold(self):
        self._do("hold")

    def start_chase(self):
        self._do("chase")

    def status(self):
        return {"mode": "OFFBOARD", "armed": True, "mission_state": MissionState.CHASING,
                "position_enu_m": np.array([1.0, 2.0, 3.0]), "target_age_s": math.nan}


@pytest.fixture
def sock_dir():
    # pytest's tmp_path can exceed the 107-byte sun_path limit; a short folder cannot.
    d = tempfile.mkdtemp(prefix="ctl", dir="/tmp")
    yield d
    shutil.rmtree(d, ignore_errors=True)


class Clock:
    def __init__(self) -> None:
        self.t = 0.0

    def __call__(self) -> float:
        return self.t


def _serve_until(server: ControlServer, app, done: threading.Event, max_polls: int = 20000) -> None:
    for _ in range(max_polls):
        server.poll(app)
        if done.wait(0.001):
            return


def _request(path: str, server: ControlServer, app, request: dict, timeout_s: float = 5.0) -> dict:
    """A real client in a thread, the server polled here (as the service loop does)."""
    out: dict = {}
    done = threading.Event()

    def client():
        try:
            out["answer"] = ControlClient(path).request(request, timeout_s)
        except ControlError as exc:
            out["error"] = exc
        finally:
            done.set()

    th = threading.Thread(target=client)
    th.start()
    _serve_until(server, app, done)
    th.join(timeout=10.0)
    if "error" in out:
        raise out["error"]
    return out["answer"]


def _raw_exchange(path: str, server: ControlServer, app, payload: bytes) -> dict:
    s = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    s.connect(path)
    s.sendall(payload)
    s.settimeout(0.0)
    buf = b""
    for _ in range(20000):
        server.poll(app)
        try:
            chunk = s.recv(65536)
        except BlockingIOError:
            continue
        if not chunk:
            break
        buf += chunk
    s.close()
    return json.loads(buf.decode())


def test_status_request_returns_the_apps_status_as_plain_json(sock_dir):
    path = os.path.join(sock_dir, "c.sock")
    app = FakeApp()
    with ControlServer(path) as server:
        answer = _request(path, server, app, {"cmd": "status"})
    assert answer["ok"] is True
    assert answer["result"] == {"mode": "OFFBOARD", "armed": True, "mission_state": "chasing",
                                "position_enu_m": [1.0, 2.0, 3.0], "target_age_s": None}
    assert app.calls == []


@pytest.mark.parametrize("request_, call", [
    ({"cmd": "arm"}, ("arm",)),
    ({"cmd": "disarm"}, ("disarm",)),
    ({"cmd": "takeoff", "alt_m": 2.5}, ("takeoff", 2.5)),
    ({"cmd": "land"}, ("land",)),
    ({"cmd": "hold"}, ("hold",)),
    ({"cmd": "chase"}, ("chase",)),
])
def test_each_action_request_calls_the_matching_app_method_once(sock_dir, request_, call):
    path = os.path.join(sock_dir, "c.sock")
    app = FakeApp()
    with ControlServer(path) as server:
        answer = _request(path, server, app, request_)
    assert answer["ok"] is True
    assert app.calls == [call]


@pytest.mark.parametrize("request_", [
    {"cmd": "selfdestruct"},
    {"cmd": "takeoff"},
    {"cmd": "takeoff", "alt_m": "high"},
    {"cmd": "takeoff", "alt_m": 0.1},
    {"cmd": "takeoff", "alt_m": True},
    {"cmd": "arm", "force": True},
    {"no": "cmd"},
])
def test_bad_requests_are_answered_with_a_usage_error_and_change_nothing(sock_dir, request_):
    path = os.path.join(sock_dir, "c.sock")
    app = FakeApp()
    with ControlServer(path) as server:
        answer = _request(path, server, app, request_)
    assert answer["ok"] is False and answer["exit_code"] == 2
    assert answer["error"]
    assert app.calls == []


def test_malformed_and_oversized_requests_get_an_error_answer_and_the_server_keeps_serving(sock_dir):
    path = os.path.join(sock_dir, "c.sock")
    app = FakeApp()
    with ControlServer(path) as server:
        bad_json = _raw_exchange(path, server, app, b"{not json\n")
        not_object = _raw_exchange(path, server, app, b"[1, 2]\n")
        huge = _raw_exchange(path, server, app, b"x" * (MAX_MESSAGE_BYTES + 10))
        ok = _request(path, server, app, {"cmd": "ping"})
    for answer in (bad_json, not_object, huge):
        assert answer["ok"] is False and answer["exit_code"] == 2
    assert "JSON" in bad_json["error"] and "object" in not_object["error"] and "longer" in huge["error"]
    assert ok == {"ok": True, "result": "pong"}
    assert app.calls == []


def test_poll_returns_at_once_on_a_half_sent_request_and_answers_when_the_rest_arrives(sock_dir):
    path = os.path.join(sock_dir, "c.sock")
    app = FakeApp()
    with ControlServer(path) as server:
        s = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        s.connect(path)
        s.sendall(b'{"cmd": "ar')
        assert [server.poll(app) for _ in range(50)] == [0] * 50
        assert app.calls == []
        s.sendall(b'm"}\n')
        answered = sum(server.poll(app) for _ in range(2000))
        s.settimeout(5.0)
        answer = json.loads(s.recv(4096).decode())
        s.close()
    assert answered == 1
    assert answer["ok"] is True and app.calls == [("arm",)]


def test_a_connection_that_never_finishes_its_request_is_dropped_after_the_timeout(sock_dir):
    path = os.path.join(sock_dir, "c.sock")
    clock = Clock()
    app = FakeApp()
    with ControlServer(path, request_timeout_s=1.0, now_s=clock) as server:
        s = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        s.connect(path)
        s.sendall(b'{"cmd"')
        server.poll(app)
        assert len(server._conns) == 1
        clock.t = 0.9
        server.poll(app)
        assert len(server._conns) == 1
        clock.t = 1.1
        server.poll(app)
        assert server._conns == []
        s.settimeout(5.0)
        assert s.recv(10) == b""  # closed by the server
        s.close()
    assert app.calls == []


def test_app_errors_become_error_answers_with_their_exit_code(sock_dir):
    path = os.path.join(sock_dir, "c.sock")
    app = FakeApp()
    app.fail_with = CommandDenied(400, 4, "not now")
    with ControlServer(path) as server:
        denied = _request(path, server, app, {"cmd": "arm"})
        app.fail_with = RuntimeError("bug in the app")
        crashed = _request(path, server, app, {"cmd": "land"})
        app.fail_with = None
        after = _request(path, server, app, {"cmd": "hold"})
    assert denied["ok"] is False and denied["exit_code"] == 1 and "refused" in denied["error"]
    assert crashed["ok"] is False and "internal error" in crashed["error"] and "bug in the app" in crashed["error"]
    assert after["ok"] is True


def test_client_reports_no_service_when_the_socket_is_missing_or_stale(sock_dir):
    missing = os.path.join(sock_dir, "none.sock")
    with pytest.raises(ServiceUnavailable, match="no chase service"):
        ControlClient(missing).request({"cmd": "status"}, 1.0)
    stale = os.path.join(sock_dir, "stale.sock")
    s = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    s.bind(stale)
    s.close()  # the file stays, nobody listens
    with pytest.raises(ServiceUnavailable):
        ControlClient(stale).request({"cmd": "status"}, 1.0)


def test_client_times_out_when_the_service_never_answers(sock_dir):
    path = os.path.join(sock_dir, "c.sock")
    with ControlServer(path):  # never polled
        with pytest.raises(ControlTimeout, match="did not answer"):
            ControlClient(path).request({"cmd": "status"}, 0.2)


def test_server_replaces_a_stale_socket_but_refuses_to_steal_a_live_one(sock_dir):
    path = os.path.join(sock_dir, "c.sock")
    s = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    s.bind(path)
    s.close()
    with ControlServer(path):
        with pytest.raises(ControlError, match="already answering"):
            ControlServer(path)
    assert not os.path.exists(path)  # close removed it
    with open(path, "w") as fh:
        fh.write("not a socket")
    with pytest.raises(ControlError, match="not a socket"):
        ControlServer(path)
    assert open(path).read() == "not a socket"


def test_bad_socket_paths_and_timeouts_are_usage_errors():
    with pytest.raises(UsageError):
        ControlClient("/tmp/" + "x" * 200)
    with pytest.raises(UsageError):
        ControlClient("")
    with pytest.raises(UsageError):
        ControlClient("/tmp/ok.sock").request({"cmd": "status"}, 0.0)


def test_default_socket_path_prefers_run_chase_then_xdg_runtime_dir_then_tmp(sock_dir):
    env = {"XDG_RUNTIME_DIR": sock_dir}
    assert candidate_paths(env, uid=1000) == [
        "/run/chase/control.sock", os.path.join(sock_dir, "chase", "control.sock"), "/tmp/chase-1000/control.sock"]
    assert candidate_paths({}, uid=7)[-1] == "/tmp/chase-7/control.sock"
    assert server_path("/x/y.sock", env) == "/x/y.sock"
    if not os.access("/run/chase", os.W_OK):
        assert server_path("", env) == os.path.join(sock_dir, "chase", "control.sock")
    assert client_paths("/x/y.sock", env) == ["/x/y.sock"]


def test_client_finds_the_service_wherever_a_default_socket_exists(sock_dir):
    env = {"XDG_RUNTIME_DIR": sock_dir}
    path = server_path("", env)
    app = FakeApp()
    with ControlServer(path) as server:
        assert path in client_paths("", env)
        answer = _request(client_paths("", env)[0], server, app, {"cmd": "ping"})
    assert answer["ok"] is True


def test_handle_request_without_a_socket_checks_takeoff_altitude_before_the_app_sees_it():
    app = FakeApp()
    assert handle_request(app, {"cmd": "takeoff", "alt_m": math.inf})["exit_code"] == 2
    assert handle_request(app, {"cmd": "takeoff", "alt_m": 3})["ok"] is True
    assert app.calls == [("takeoff", 3.0)]
