"""Operator commands (companion.operator): service first, else the vehicle; bad input changes nothing."""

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

from companion.clock import SimClock
from companion.control import ControlServer
from companion.errors import ChaseError, UsageError
from companion.operator import (
    OperatorRequest,
    ServiceRefused,
    ServiceRequired,
    VehicleUnreachable,
    direct_status,
    format_status,
    run_request,
    via_vehicle,
)
from link.fake_autopilot import FakeAutopilot
from link.ports import CommandDenied, Flavour, NotReady, TargetObservation


class FakeApp:
    def __init__(self) -> None:
        self.calls: list[tuple] = []

    def arm(self):
        self.calls.append(("arm",))

    def disarm(self):
        self.calls.append(("disarm",))

    def takeoff(self, alt_m):
        self.calls.append(("takeoff", alt_m))

    def land(self):
        self.calls.append(("land",))

    def hold(self):
        self.calls.append(("hold",))

    def start_chase(self):
        self.calls.append(("chase",))
        raise NotReady("chase needs an airborne vehicle")

    def status(self):
        # The keys of companion.app.App.status.
        return {"mission": "chasing", "mode": "OFFBOARD", "armed": True, "autopilot": "px4",
                "position_enu_m": [1.0, 2.0, 2.5], "target_age_s": 0.04, "target_freshness": "fresh",
                "plan_status": "optimal", "plan_solve_ms": 3.2}


class Target:
    def __init__(self, clock, p):
        self.clock, self.p = clock, np.asarray(p, float)

    def drain(self):
        return []

    def latest(self):
        t = self.clock.now() - 0.25
        return TargetObservation(t, t, math.nan, self.p, np.zeros(3), 0.0, "test")

    def close(self):
        pass


@pytest.fixture
def sock_dir():
    d = tempfile.mkdtemp(prefix="op", dir="/tmp")
    yield d
    shutil.rmtree(d, ignore_errors=True)


def _no_vehicle():
    raise AssertionError("the vehicle must not be contacted")


def _with_service(path, app, fn):
    """Run ``fn()`` while a service polls the control socket (like chase run's loop)."""
    server = ControlServer(path)
    stop = threading.Event()

    def serve():
        while not stop.wait(0.001):
            server.poll(app)

    th = threading.Thread(target=serve)
    th.start()
    try:
        return fn()
    finally:
        stop.set()
        th.join(timeout=5.0)
        server.close()


def test_a_running_service_gets_the_request_and_the_vehicle_is_not_contacted(sock_dir):
    path = os.path.join(sock_dir, "c.sock")
    app = FakeApp()
    clock = SimClock(0.01)
    res = _with_service(path, app, lambda: run_request(OperatorRequest("takeoff", 3.0), [path], _no_vehicle,
                                                          clock, 1.0, "udpin:0.0.0.0:14540"))
    assert res.via == "service" and res.action == "takeoff"
    assert app.calls == [("takeoff", 3.0)]


def test_status_through_the_service_shows_mission_target_and_plan(sock_dir):
    path = os.path.join(sock_dir, "c.sock")
    res = _with_service(path, FakeApp(), lambda: run_request(OperatorRequest("status"), [path], _no_vehicle,
                                                                SimClock(0.01), 1.0, "pipe:x"))
    assert res.status["source"] == "service" and res.status["plan_status"] == "optimal"
    assert "chasing" in res.line and "optimal (3.2 ms)" in res.line and "fresh, 0.04 s old" in res.line
    json.dumps(res.status)  # the --json output is plain JSON


def test_a_service_refusal_is_an_error_with_its_reason(sock_dir):
    path = os.path.join(sock_dir, "c.sock")
    app = FakeApp()
    with pytest.raises(ServiceRefused, match="airborne") as info:
        _with_service(path, app, lambda: run_request(OperatorRequest("chase"), [path], _no_vehicle,
                                                     SimClock(0.01), 1.0, "pipe:x"))
    assert info.value.exit_code == 1
    assert app.calls == [("chase",)]


@pytest.mark.parametrize("action", ["chase", "land-on-car"])
def test_chase_without_a_service_is_a_clear_error_and_contacts_nothing(sock_dir, action):
    missing = os.path.join(sock_dir, "none.sock")
    with pytest.raises(ServiceRequired, match=f"{action}: needs a running `chase run`"):
        run_request(OperatorRequest(action), [missing], _no_vehicle, SimClock(0.01), 1.0, "pipe:x")


@pytest.mark.parametrize("flavour", [Flavour.PX4, Flavour.ARDUPILOT])
def test_without_a_service_arm_takeoff_hold_land_fly_the_vehicle_directly(sock_dir, flavour):
    missing = os.path.join(sock_dir, "none.sock")
    clock = SimClock(0.01)
    ap = FakeAutopilot(clock, flavour)

    def do(action, alt=None):
        return run_request(OperatorRequest(action, alt), [missing], lambda: (ap, None), clock, 2.0, "pipe:fake")

    assert do("arm").via == "vehicle" and ap.armed
    assert do("takeoff", 2.0).line.startswith("takeoff: airborne at 2.0 m")  # returns once airborne (issue 9)
    assert ap.telemetry().position_enu_m[2] == pytest.approx(2.0, abs=0.05)
    assert do("hold").line.startswith("hold: holding (mode ")
    assert do("land").line.startswith("land: landing (mode ")
    clock.sleep(5.0)
    assert not ap.telemetry().armed  # landed and disarmed on touchdown
    assert [c for _, c in ap.commands] == ["arm", "takeoff", "hold", "land"]


def test_takeoff_on_a_disarmed_vehicle_says_to_arm_first_and_sends_nothing():
    clock = SimClock(0.01)
    ap = FakeAutopilot(clock)
    with pytest.raises(NotReady, match="chase arm"):
        via_vehicle(OperatorRequest("takeoff", 2.0), ap, clock, 1.0, "pipe:fake")
    assert ap.commands == []


def test_an_unreachable_vehicle_times_out_with_the_connection_in_the_message():
    clock = SimClock(0.01)
    ap = FakeAutopilot(clock)
    ap.heard = False
    with pytest.raises(VehicleUnreachable, match=r"no vehicle heard on udpin:0.0.0.0:14540 within 1.5 s"):
        via_vehicle(OperatorRequest("arm"), ap, clock, 1.5, "udpin:0.0.0.0:14540")
    assert clock.now() == pytest.approx(1.5, abs=0.05)
    assert ap.commands == []


def test_a_refused_arm_is_the_adapters_typed_error():
    clock = SimClock(0.01)
    ap = FakeAutopilot(clock)
    ap.deny("arm")
    with pytest.raises(CommandDenied):
        via_vehicle(OperatorRequest("arm"), ap, clock, 1.0, "pipe:fake")
    assert not ap.armed


def test_direct_status_reports_mode_position_and_target_age():
    clock = SimClock(0.01)
    ap = FakeAutopilot(clock)
    res = via_vehicle(OperatorRequest("status"), ap, clock, 1.0, "pipe:fake", target=Target(clock, [3.0, -1.0, 0.0]),
                      listen_s=0.2)
    st = res.status
    assert st["source"] == "vehicle" and st["mode"] == "AUTO.LOITER" and st["armed"] is False
    assert st["position_enu_m"] == [0.0, 0.0, 0.0]
    assert st["target_age_s"] == pytest.approx(0.25)
    assert st["target_position_enu_m"] == [3.0, -1.0, 0.0]
    assert st["plan_status"] is None and st["mission"] is None
    assert "no service" in res.line and "0.25 s old" in res.line
    assert ap.commands == []


@pytest.mark.parametrize("action, alt", [("takeoff", None), ("takeoff", 0.2), ("takeoff", math.nan), ("takeoff", "2"),
                                         ("land", 2.0), ("fly", None)])
def test_bad_requests_are_usage_errors_before_anything_is_opened(action, alt):
    with pytest.raises(UsageError):
        OperatorRequest(action, alt)


def test_a_non_positive_timeout_is_a_usage_error_and_contacts_nothing(sock_dir):
    with pytest.raises(UsageError, match="timeout"):
        run_request(OperatorRequest("arm"), [os.path.join(sock_dir, "n.sock")], _no_vehicle, SimClock(0.01), 0.0, "pipe:x")


def test_status_screen_handles_unknown_position_and_no_target():
    st = direct_status(FakeAutopilot(SimClock(0.01)).telemetry(), None, 0.0)
    st["position_enu_m"] = None
    text = format_status(st)
    assert "position   unknown" in text and "target     not heard" in text
    assert len(text.splitlines()) <= 12  # one screen


def test_service_errors_other_than_no_service_are_reported_not_bypassed(sock_dir):
    path = os.path.join(sock_dir, "c.sock")
    server = ControlServer(path)  # a service that never answers: must not fall back to the vehicle
    try:
        with pytest.raises(ChaseError, match="did not answer"):
            run_request(OperatorRequest("land"), [path], _no_vehicle, SimClock(0.01), 1.0, "pipe:x", service_timeout_s=0.2)
    finally:
        server.close()


# ------------------------------------------------------------------ one line both ways; no stealing the link
class DisarmableApp(FakeApp):
    """A service whose vehicle is armed in mode AUTO.LOITER until disarmed (as FakeAutopilot reports)."""

    def __init__(self, armed: bool) -> None:
        super().__init__()
        self.armed = armed

    def disarm(self):
        self.calls.append(("disarm",))
        self.armed = False

    def status(self):
        return {**super().status(), "mode": "AUTO.LOITER", "armed": self.armed}


@pytest.mark.parametrize("armed", [True, False])
def test_disarm_through_the_service_and_directly_behaves_and_prints_the_same_but_for_who_did_it(sock_dir, armed):
    path = os.path.join(sock_dir, "c.sock")
    app = DisarmableApp(armed)
    via_svc = _with_service(path, app, lambda: run_request(OperatorRequest("disarm"), [path], _no_vehicle,
                                                              SimClock(0.01), 1.0, "pipe:fake"))
    clock = SimClock(0.01)
    ap = FakeAutopilot(clock)
    if armed:
        ap.arm()
    direct = run_request(OperatorRequest("disarm"), [os.path.join(sock_dir, "none.sock")], lambda: (ap, None), clock,
                         1.0, "pipe:fake")
    assert via_svc.line == direct.line.replace("done directly over pipe:fake", f"done by the chase service on {path}")
    assert via_svc.line.startswith("disarm: disarmed (mode AUTO.LOITER, disarmed)" if armed else
                                   "disarm: already disarmed (mode AUTO.LOITER, disarmed)")
    # Already disarmed: neither way sends anything.
    assert app.calls == ([("disarm",)] if armed else [])
    assert [c for _, c in ap.commands] == (["arm", "disarm"] if armed else [])


def test_status_names_the_socket_or_the_connection_it_came_from(sock_dir):
    path = os.path.join(sock_dir, "c.sock")
    res = _with_service(path, FakeApp(), lambda: run_request(OperatorRequest("status"), [path], _no_vehicle,
                                                                SimClock(0.01), 1.0, "pipe:x"))
    assert res.line.splitlines()[0] == f"source     service ({path})"
    clock = SimClock(0.01)
    direct = via_vehicle(OperatorRequest("status"), FakeAutopilot(clock), clock, 1.0, "pipe:fake", listen_s=0.1)
    assert direct.line.splitlines()[0] == "source     vehicle (pipe:fake)"


def test_no_service_and_no_vehicle_names_every_socket_tried_and_the_connection():
    clock = SimClock(0.01)
    ap = FakeAutopilot(clock)
    ap.heard = False
    tried = ["/run/chase/control.sock", "/tmp/chase-0/control.sock"]
    with pytest.raises(VehicleUnreachable) as info:
        run_request(OperatorRequest("status"), tried, lambda: (ap, None), clock, 1.0, "pipe:fake")
    assert str(info.value) == ("no chase service on /run/chase/control.sock, /tmp/chase-0/control.sock and no vehicle "
                               "heard on pipe:fake within 1 s (is it running and sending to this port? check --connect, "
                               "--socket)")


def test_a_service_holding_the_port_by_its_lock_blocks_the_direct_link_and_names_the_sockets(sock_dir):
    from companion.control_paths import InstanceLock, link_lock_name

    lock = InstanceLock(os.path.join(sock_dir, link_lock_name("udpin", port=14999)), "the link")
    hidden = os.path.join(sock_dir, "hidden.sock")  # the service's socket is not where we look
    try:
        with pytest.raises(ChaseError) as info:
            run_request(OperatorRequest("land"), [hidden], _no_vehicle, SimClock(0.01), 1.0, "udpin:127.0.0.1:14999")
    finally:
        lock.release()
    msg = str(info.value)
    assert type(info.value).__name__ == "ServiceHoldsLink"
    assert "a chase service holds udpin:127.0.0.1:14999" in msg and "link-udp-14999.lock" in msg and hidden in msg
    assert "\n" not in msg


def test_a_bound_udp_port_blocks_the_direct_link(sock_dir):
    other = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    other.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)  # as the link binds: sharing would be silent
    other.bind(("0.0.0.0", 0))
    port = other.getsockname()[1]
    try:
        with pytest.raises(ChaseError, match=rf"UDP port {port} is already bound"):
            run_request(OperatorRequest("arm"), [os.path.join(sock_dir, "n.sock")], _no_vehicle, SimClock(0.01), 1.0,
                        f"udpin:127.0.0.1:{port}")
    finally:
        other.close()


def test_a_free_port_with_no_lock_lets_the_direct_link_through(sock_dir):
    from companion.operator import service_holding_link

    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    assert service_holding_link(f"udpin:127.0.0.1:{port}", [os.path.join(sock_dir, "n.sock")]) == ""
    assert service_holding_link("pipe:x", [os.path.join(sock_dir, "n.sock")]) == ""


def test_a_socket_owned_by_an_untrusted_user_is_refused_and_never_bypassed(sock_dir):
    from companion.control_paths import UntrustedService

    path = os.path.join(sock_dir, "c.sock")
    app = FakeApp()
    someone_else = {os.geteuid() + 4242}  # as if the socket and its folder were another user's
    with pytest.raises(UntrustedService, match="belongs to uid") as info:
        _with_service(path, app, lambda: run_request(OperatorRequest("land"), [path], _no_vehicle, SimClock(0.01),
                                                     1.0, "pipe:x", trusted=someone_else))
    assert info.value.exit_code == 2 and app.calls == []


def test_the_status_screen_shows_the_control_sockets_rejections_when_there_are_any():
    st = direct_status(FakeAutopilot(SimClock(0.01)).telemetry(), None, 0.0)
    assert "control" not in format_status(st)
    st["control"] = {"served": 9, "rejections": {"bad_json": 2, "too_deep": 5}}
    assert format_status(st).splitlines()[-1] == "control    7 requests rejected (too_deep 5, bad_json 2)"
