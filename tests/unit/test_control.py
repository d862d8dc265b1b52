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
    ACCEPT_PER_POLL,
    MAX_CONNECTIONS,
    MAX_MESSAGE_BYTES,
    AlreadyRunning,
    UnsafeSocketPath,
    UntrustedService,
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

    def land_on_car(self):
        self._do("land-on-car")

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
    assert answer["result"].pop("control") == {"served": 0, "rejections": {}}
    assert answer["result"] == {"mode": "OFFBOARD", "armed": True, "mission_state": "chasing",
                                "position_enu_m": [1.0, 2.0, 3.0], "target_age_s": None}
    assert app.calls == []


def test_status_shows_the_servers_rejections_by_reason(sock_dir):
    path = os.path.join(sock_dir, "c.sock")
    with ControlServer(path) as server:
        _raw_exchange(path, server, FakeApp(), b"[[[[[[[[1]]]]]]]]\n")
        _raw_exchange(path, server, FakeApp(), b'{"cmd": "fly"}\n')
        answer = _request(path, server, FakeApp(), {"cmd": "status"})
    assert answer["result"]["control"] == {"served": 2, "rejections": {"too_deep": 1, "unknown_cmd": 1}}


@pytest.mark.parametrize("request_, call", [
    ({"cmd": "arm"}, ("arm",)),
    ({"cmd": "disarm"}, ("disarm",)),
    ({"cmd": "takeoff", "alt_m": 2.5}, ("takeoff", 2.5)),
    ({"cmd": "land"}, ("land",)),
    ({"cmd": "hold"}, ("hold",)),
    ({"cmd": "chase"}, ("chase",)),
    ({"cmd": "land-on-car"}, ("land-on-car",)),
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
    assert (bad_json["reason"], not_object["reason"], huge["reason"]) == ("bad_json", "not_object", "too_long")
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
        answer = json.loads(s.makefile("rb").readline())  # told why, then closed by the server
        assert answer["ok"] is False and answer["reason"] == "idle_timeout"
        assert s.recv(10) == b""
        s.close()
        assert server.rejections == {"idle_timeout": 1}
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
        with pytest.raises(AlreadyRunning, match="already holds the control socket") as info:
            ControlServer(path)
        assert info.value.exit_code == 2
    assert not os.path.exists(path)  # close removed it
    with open(path, "w") as fh:
        fh.write("not a socket")
    with pytest.raises(UnsafeSocketPath, match="not a socket"):
        ControlServer(path)
    assert open(path).read() == "not a socket"


def test_bad_socket_paths_and_timeouts_are_usage_errors():
    with pytest.raises(UsageError):
        ControlClient("/tmp/" + "x" * 200)
    with pytest.raises(UsageError):
        ControlClient("")
    with pytest.raises(UsageError):
        ControlClient("/tmp/ok.sock").request({"cmd": "status"}, 0.0)


def test_default_socket_path_prefers_runtime_directory_then_run_chase_then_xdg_runtime_dir_then_tmp(sock_dir):
    env = {"XDG_RUNTIME_DIR": sock_dir}
    assert candidate_paths(env, uid=1000) == [
        "/run/chase/control.sock", os.path.join(sock_dir, "chase", "control.sock"), "/tmp/chase-1000/control.sock"]
    assert candidate_paths({}, uid=7)[-1] == "/tmp/chase-7/control.sock"
    systemd = {"RUNTIME_DIRECTORY": f"{sock_dir}/rt:/other", "XDG_RUNTIME_DIR": sock_dir}
    assert candidate_paths(systemd, uid=7)[:2] == [os.path.join(sock_dir, "rt", "control.sock"), "/run/chase/control.sock"]
    assert server_path("", systemd) == os.path.join(sock_dir, "rt", "control.sock")
    assert server_path("/x/y.sock", env) == "/x/y.sock"
    if not os.path.lexists("/run/chase"):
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


# ------------------------------------------------------------------ hostile clients (issue 8)
def _connect(path: str, payload: bytes = b"") -> socket.socket:
    s = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    s.connect(path)
    if payload:
        s.sendall(payload)
    return s


def _answer_of(s: socket.socket) -> dict:
    s.settimeout(5.0)
    line = s.makefile("rb").readline()
    s.close()
    return json.loads(line)


def test_deep_long_and_non_utf8_requests_are_refused_by_reason_and_the_server_keeps_serving(sock_dir):
    path = os.path.join(sock_dir, "c.sock")
    app = FakeApp()
    payloads = {
        "too_long": b"[" * 60_000 + b"\n",  # the 60 kB nested array that killed the old server
        "too_deep": b"[" * 2000 + b"]" * 2000 + b"\n",  # short enough, but a RecursionError for json
        "too_deep ": b'{"cmd": "arm", "x": ' + b"[" * 10 + b"]" * 10 + b"}\n",
        "bad_utf8": b'{"cmd": "\xff\xfe"}\n',
        "bad_json": b'{"cmd": "arm"\n',
        "unknown_cmd": b'{"cmd": ["arm"]}\n',
        "bad_field": b'{"cmd": "land", "force": 1}\n',
        "bad_value": b'{"cmd": "takeoff", "alt_m": NaN}\n',
    }
    with ControlServer(path) as server:
        socks = {reason: _connect(path, data) for reason, data in payloads.items()}
        for _ in range(20):
            server.poll(app)
        answers = {reason: _answer_of(s) for reason, s in socks.items()}
        ok = _raw_exchange(path, server, app, b'{"cmd": "ping"}\n')
        for reason, answer in answers.items():
            assert answer["ok"] is False and answer["exit_code"] == 2 and answer["reason"] == reason.strip(), answer
        assert ok == {"ok": True, "result": "pong"}
        assert server.rejections == {"too_long": 1, "too_deep": 2, "bad_utf8": 1, "bad_json": 1, "unknown_cmd": 1,
                                     "bad_field": 1, "bad_value": 1}
    assert app.calls == []


def test_half_closed_reset_and_empty_connections_never_raise_and_are_counted(sock_dir):
    path = os.path.join(sock_dir, "c.sock")
    app = FakeApp()
    with ControlServer(path) as server:
        half = _connect(path, b'{"cmd": "land"}')  # no newline, then EOF: still a request
        half.shutdown(socket.SHUT_WR)
        empty = _connect(path)
        empty.shutdown(socket.SHUT_WR)
        gone = _connect(path, b'{"cmd": "hold"')
        gone.close()  # went away mid-request
        rude = _connect(path, b'{"cmd": "status"}\n')
        rude.close()  # never reads its answer
        for _ in range(20):
            server.poll(app)
        assert _answer_of(half)["ok"] is True
        empty.close()
        assert server._conns == []
        # The one that left mid-request sent a fragment: parsed and refused; its answer, like the one
        # the rude client never read, has nobody to go to (reset).
        assert server.rejections == {"incomplete": 1, "bad_json": 1, "reset": 2}, server.rejections
        assert _raw_exchange(path, server, app, b'{"cmd": "ping"}\n')["ok"] is True
    assert app.calls == [("land",)]


def test_two_hundred_concurrent_clients_all_get_answers(sock_dir):
    path = os.path.join(sock_dir, "c.sock")
    app = FakeApp()
    with ControlServer(path) as server:
        clients = [_connect(path, b'{"cmd": "status"}\n') for _ in range(200)]  # all queued before any accept
        polls = 0
        while server.served < 200 and polls < 100:
            server.poll(app)
            polls += 1
        answers = [_answer_of(s) for s in clients]
    assert all(a["ok"] and a["result"]["mode"] == "OFFBOARD" for a in answers)
    assert polls <= -(-200 // ACCEPT_PER_POLL) + 1  # a handful of loop cycles, not one per client
    assert server.rejected == 0


def test_land_and_hold_are_answered_with_the_table_full_of_idle_clients_and_the_idlest_is_evicted(sock_dir):
    path = os.path.join(sock_dir, "c.sock")
    clock = Clock()
    app = FakeApp()
    with ControlServer(path, request_timeout_s=10.0, now_s=clock) as server:
        idle = []
        for i in range(3 * MAX_CONNECTIONS):  # far more idle clients than the table holds
            clock.t = 0.001 * i
            idle.append(_connect(path, b'{"cmd"'))
            server.poll(app)
        assert len(server._conns) == MAX_CONNECTIONS
        clock.t = 1.0
        land = _connect(path, b'{"cmd": "land"}\n')
        hold = _connect(path, b'{"cmd": "hold"}\n')
        server.poll(app)
        assert _answer_of(land)["ok"] is True and _answer_of(hold)["ok"] is True
        assert server.rejections["evicted"] == 2 * MAX_CONNECTIONS
        # The ones left are the most recent idle clients; the evicted ones were told why.
        assert _answer_of(idle[0])["reason"] == "evicted"
        clock.t = 20.0
        server.poll(app)
        assert server._conns == [] and server.rejections["idle_timeout"] == MAX_CONNECTIONS
        for s in idle[1:]:
            s.close()
    assert app.calls == [("land",), ("hold",)]


def test_a_client_trickling_bytes_cannot_outlive_its_deadline(sock_dir):
    path = os.path.join(sock_dir, "c.sock")
    clock = Clock()
    with ControlServer(path, request_timeout_s=1.0, now_s=clock) as server:
        s = _connect(path)
        for i in range(11):  # one byte per 0.1 s: activity does not extend the deadline
            clock.t = 0.1 * i
            s.send(b" ")
            server.poll(FakeApp())
            assert len(server._conns) == 1
        clock.t = 1.01
        server.poll(FakeApp())
        assert server._conns == [] and server.rejections == {"idle_timeout": 1}
        assert _answer_of(s)["reason"] == "idle_timeout"


def test_app_bugs_and_unencodable_answers_are_internal_errors_not_crashes(sock_dir):
    path = os.path.join(sock_dir, "c.sock")

    class Broken(FakeApp):
        def status(self):
            return {"blob": "x" * (MAX_MESSAGE_BYTES + 1)}

    app = Broken()
    app.fail_with = KeyError("boom")
    with ControlServer(path) as server:
        too_big = _raw_exchange(path, server, app, b'{"cmd": "status"}\n')
        bug = _raw_exchange(path, server, app, b'{"cmd": "arm"}\n')
        assert too_big["reason"] == "internal_error" and bug["reason"] == "internal_error"
        assert server.rejections == {"internal_error": 2}
        assert _raw_exchange(path, server, FakeApp(), b'{"cmd": "ping"}\n')["ok"] is True


# ------------------------------------------------------------------ the socket's folder and file (issue 8)
def test_the_server_creates_its_folder_0750_and_its_socket_0660(sock_dir):
    path = os.path.join(sock_dir, "sub", "c.sock")
    with ControlServer(path):
        st = os.stat(os.path.dirname(path))
        assert st.st_uid == os.geteuid() and st.st_mode & 0o777 & ~0o750 == 0
        assert os.stat(path).st_mode & 0o777 & ~0o660 == 0


def test_the_server_refuses_a_folder_of_another_user_a_writable_one_or_a_symlink(sock_dir):
    path = os.path.join(sock_dir, "c.sock")
    with pytest.raises(UnsafeSocketPath, match=r"belongs to uid \d+, not to uid") as info:
        ControlServer(path, uid=os.geteuid() + 4242)  # as if another user had pre-created it
    assert info.value.exit_code == 2 and "\n" not in str(info.value)
    open_dir = os.path.join(sock_dir, "open")
    os.mkdir(open_dir)
    os.chmod(open_dir, 0o777)
    with pytest.raises(UnsafeSocketPath, match="writable by group or others"):
        ControlServer(os.path.join(open_dir, "c.sock"))
    link = os.path.join(sock_dir, "link")
    os.symlink(open_dir, link)
    with pytest.raises(UnsafeSocketPath, match="symbolic link"):
        ControlServer(os.path.join(link, "c.sock"))
    assert not os.path.exists(path) and os.listdir(open_dir) == []  # nothing created on refusal


def test_a_socket_that_is_not_ours_is_never_replaced(sock_dir):
    from companion.control_paths import check_own_socket_file

    path = os.path.join(sock_dir, "c.sock")
    s = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    s.bind(path)
    s.close()
    with pytest.raises(UnsafeSocketPath, match="not created by this service"):
        check_own_socket_file(path, uid=os.geteuid() + 4242)
    assert check_own_socket_file(path) is True
    assert check_own_socket_file(os.path.join(sock_dir, "none.sock")) is False


def test_one_service_per_socket_and_per_vehicle_port(sock_dir):
    a = os.path.join(sock_dir, "a.sock")
    b = os.path.join(sock_dir, "b.sock")
    with ControlServer(a, links=["udpin:0.0.0.0:14540"], other_lock_folders=[]):
        with pytest.raises(AlreadyRunning, match=r"pid \d+\) already holds the link udpin:127.0.0.1:14540"):
            # Same port, other address: the same datagrams.
            ControlServer(b, links=["udpin:127.0.0.1:14540"], other_lock_folders=[])
        assert not os.path.exists(b)  # the second one touched nothing
        with ControlServer(b, links=["udpin:0.0.0.0:14541", "pipe:car"], other_lock_folders=[]):
            pass
    with ControlServer(b, links=["udpin:0.0.0.0:14540"], other_lock_folders=[]):  # released by close
        pass


def test_a_port_locked_by_a_service_in_another_folder_is_refused_too(sock_dir):
    system = os.path.join(sock_dir, "system")  # as /run/chase of the systemd service
    mine = os.path.join(sock_dir, "mine")
    with ControlServer(os.path.join(system, "c.sock"), links=["udpin:0.0.0.0:14540"], other_lock_folders=[]):
        with pytest.raises(AlreadyRunning, match=r"holds the link udpin:0.0.0.0:14540 \(lock .*system/link-udp-14540"):
            ControlServer(os.path.join(mine, "c.sock"), links=["udpin:0.0.0.0:14540"], other_lock_folders=[system])
        assert not os.path.exists(os.path.join(mine, "c.sock"))


def test_the_client_refuses_a_socket_an_untrusted_user_owns_before_sending(sock_dir):
    path = os.path.join(sock_dir, "c.sock")
    app = FakeApp()
    with ControlServer(path) as server:
        with pytest.raises(UntrustedService, match="belongs to uid") as info:
            ControlClient(path, trusted={os.geteuid() + 4242}).request({"cmd": "land"}, 1.0)
        assert info.value.exit_code == 2
        server.poll(app)
        assert server.served == 0  # nothing was sent
        os.chmod(sock_dir, 0o770)
        with pytest.raises(UntrustedService, match="writable by group or others"):
            ControlClient(path).request({"cmd": "land"}, 1.0)
    assert app.calls == []


def test_the_client_checks_the_servers_uid_with_so_peercred(sock_dir):
    from companion.control_paths import peer_uid

    path = os.path.join(sock_dir, "c.sock")
    with ControlServer(path) as server:
        s = _connect(path)
        server.poll(FakeApp())
        assert peer_uid(s) == (os.geteuid() if hasattr(socket, "SO_PEERCRED") else None)
        s.close()


def test_the_service_unit_gives_the_socket_a_private_runtime_directory_operators_find():
    from pathlib import Path

    from companion.config import ServiceConfig

    unit: dict[str, list[str]] = {}
    for line in (Path(__file__).resolve().parents[2] / "docs" / "chase.service").read_text().splitlines():
        key, sep, value = line.strip().partition("=")
        if sep and not key.startswith("#"):
            unit.setdefault(key, []).append(value)
    assert unit["RuntimeDirectory"] == ["chase"] and unit["RuntimeDirectoryMode"] == ["0750"]
    assert unit["User"] == [ServiceConfig().user] and unit["Group"] == ["chase"]
    # systemd sets RUNTIME_DIRECTORY=/run/chase: the service binds where the commands look first.
    served = server_path("", {"RUNTIME_DIRECTORY": "/run/chase"}, uid=999)
    assert served == "/run/chase/control.sock" and served in candidate_paths({}, uid=1000)
