"""Issue 9's "what a user hits": take-off returns when airborne, --duration counts from the chase
start; and `chase run`'s signal handling (issue 8). Simulated clocks, no sockets."""

import argparse
import signal

import pytest

from companion.clock import SimClock
from companion.commands import run as run_cmd
from companion.operator import _wait_airborne_via_service
from companion.takeoff_wait import TakeoffFailed, TakeoffProgress, takeoff_wait_s, wait_airborne
from link.fake_autopilot import FakeAutopilot
from link.ports import Flavour
from test_app_stop import make_app


def _scripted(progress):
    """Each call the next scripted `TakeoffProgress`; the last one repeats."""
    it = iter(progress)
    last = [None]

    def next_progress():
        last[0] = next(it, last[0])
        return last[0]
    return next_progress


def test_the_take_off_wait_grows_with_altitude():
    assert takeoff_wait_s(2.0) == pytest.approx(14.0)
    assert takeoff_wait_s(20.0) > takeoff_wait_s(2.0)


def test_wait_airborne_returns_at_altitude_and_names_state_and_height_when_it_times_out():
    clock = SimClock(0.1)
    climb = [TakeoffProgress(False, 0.5 * k, "armed") for k in range(4)] + [TakeoffProgress(True, 1.9, "airborne")]
    p = wait_airborne(_scripted(climb), clock.sleep, clock.now, 2.0, 5.0)
    assert p.airborne and p.height_m == 1.9
    stuck = [TakeoffProgress(False, 0.2, "armed")]
    with pytest.raises(TakeoffFailed, match=r"not airborne after 5 s \(state armed, 0.2 m\)"):
        wait_airborne(_scripted(stuck), clock.sleep, clock.now, 2.0, 5.0)


def test_wait_airborne_gives_up_at_once_when_the_mission_leaves_the_climb():
    clock = SimClock(0.1)
    climb = [TakeoffProgress(False, 0.5, "armed"), TakeoffProgress(False, 0.4, "failsafe", "the mission went to failsafe")]
    t = clock.now()
    with pytest.raises(TakeoffFailed, match="failsafe"):
        wait_airborne(_scripted(climb), clock.sleep, clock.now, 2.0, 14.0)
    assert clock.now() - t < 0.5


def test_an_airborne_vehicle_short_of_the_asked_altitude_is_accepted_at_the_deadline():
    clock = SimClock(0.1)
    p = wait_airborne(_scripted([TakeoffProgress(True, 1.2, "airborne")]), clock.sleep, clock.now, 2.0, 3.0)
    assert p.height_m == 1.2 and clock.now() == pytest.approx(3.0, abs=0.11)


class ScriptedService:
    """A ControlClient stand-in: answers status with the scripted missions and heights."""

    def __init__(self, states):
        self.states = list(states)
        self.requests = []

    def request(self, req, timeout_s=5.0):
        self.requests.append(req)
        mission, h = self.states.pop(0) if len(self.states) > 1 else self.states[0]
        return {"ok": True, "result": {"mission": mission, "height_above_home_m": h}}


def test_takeoff_through_the_service_returns_once_its_status_says_airborne_at_altitude():
    clock = SimClock(0.1)
    svc = ScriptedService([("armed", 0.0), ("armed", 1.0), ("armed", 1.8), ("airborne", 2.0)])
    p = _wait_airborne_via_service(svc, clock, 2.0, 5.0)
    assert p.state == "airborne" and p.height_m == 2.0 and svc.requests[-1] == {"cmd": "status"}
    landing = ScriptedService([("armed", 0.5), ("landing", 0.4)])
    with pytest.raises(TakeoffFailed, match="landing"):
        _wait_airborne_via_service(landing, clock, 2.0, 5.0)


def test_app_take_off_then_chase_is_accepted_without_retrying():
    app, clock, ap, car = make_app()
    app.connect(5.0)
    app.arm()
    app.takeoff(2.0)  # returns at once (the loop and the control socket keep running) ...
    assert app.mission.state.value == "armed"
    app.wait_airborne(2.0)  # ... and the wait is the loop itself, bounded
    assert app.mission.state.value == "airborne" and ap.p[2] == pytest.approx(2.0, abs=0.31)
    app.start_chase()
    assert app.mission.state.value == "chasing"


def test_app_wait_airborne_fails_with_a_clear_message_when_the_vehicle_never_climbs():
    app, clock, ap, car = make_app()
    ap.climb_rate_m_s = 0.0
    app.connect(5.0)
    app.arm()
    app.takeoff(2.0)
    t = clock.now()
    with pytest.raises(TakeoffFailed, match=r"takeoff to 2 m: not airborne after 14 s \(state armed, 0.0 m\)"):
        app.wait_airborne(2.0)
    assert clock.now() - t == pytest.approx(takeoff_wait_s(2.0), abs=0.1)


def test_status_reports_the_height_above_home():
    app, clock, ap, car = make_app()
    app.connect(5.0)
    app.arm()
    app.takeoff(1.5)
    app.wait_airborne(1.5)
    assert app.status()["height_above_home_m"] == pytest.approx(1.5, abs=0.31)


def test_direct_takeoff_returns_airborne_and_fails_clearly_when_it_does_not_climb():
    from companion.operator import OperatorRequest, via_vehicle

    clock = SimClock(0.01)
    ap = FakeAutopilot(clock, Flavour.ARDUPILOT)
    ap.arm()
    res = via_vehicle(OperatorRequest("takeoff", 3.0), ap, clock, 2.0, "fake")
    assert res.line == "takeoff: airborne at 3.0 m (mode GUIDED, armed), done directly over fake"
    assert ap.p[2] == pytest.approx(3.0, abs=0.31)
    stuck = FakeAutopilot(clock)
    stuck.climb_rate_m_s = 0.0
    stuck.arm()
    with pytest.raises(TakeoffFailed, match="not airborne after 14 s"):
        via_vehicle(OperatorRequest("takeoff", 2.0), stuck, clock, 2.0, "fake")


# ------------------------------------------------------------------------------ chase run
def test_duration_counts_from_the_chase_start_not_from_the_process_start():
    app, clock, ap, car = make_app()
    until = run_cmd._chase_lasted(app, 3.0)
    clock.sleep(50.0)  # the EKF wait, the take-off: not counted
    assert not until()
    app.chase_started_s = clock.now()
    clock.sleep(2.9)
    assert not until()
    clock.sleep(0.2)
    assert until()
    assert run_cmd._chase_lasted(app, None) is None


def test_run_help_says_duration_counts_from_the_chase_start():
    from companion.cli import build_parser

    parser = build_parser()
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    text = " ".join(sub.choices["run"].format_help().split())
    assert "S seconds after the chase starts" in text


def test_signals_before_the_app_exists_are_kept_and_handed_over_and_later_ones_forwarded():
    before = {sig: signal.getsignal(sig) for sig in run_cmd.StopSignals.SIGNALS}
    signals = run_cmd.StopSignals()
    try:
        signal.raise_signal(signal.SIGTERM)
        signal.raise_signal(signal.SIGINT)  # Ctrl-C is a stop too, not a KeyboardInterrupt
        assert signals.requested and signals.pending == 2
        got = []
        signals.attach(lambda: got.append(1))
        assert len(got) == 2
        signal.raise_signal(signal.SIGTERM)
        assert len(got) == 3
    finally:
        signals.restore()
    assert {sig: signal.getsignal(sig) for sig in run_cmd.StopSignals.SIGNALS} == before


def test_a_signal_during_start_up_imports_stops_before_anything_is_created(tmp_path, capsys, monkeypatch):
    args = argparse.Namespace(config=None, overrides=[f"log.runs_dir={tmp_path / 'runs'}"], connect=None,
                              target=None, autopilot=None, auto=False, alt=None, duration=None, timeout=5.0)
    signals = run_cmd.StopSignals()
    try:
        signal.raise_signal(signal.SIGTERM)
        assert run_cmd._run(args, signals) == 0
    finally:
        signals.restore()
    assert "stopped before connecting" in capsys.readouterr().out
    assert not (tmp_path / "runs").exists()  # no run folder, no link opened
