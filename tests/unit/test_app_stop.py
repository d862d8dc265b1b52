"""`App.stop` in every state (issue 8): one row of `STOP_TABLE` each, on a simulated clock.

The vehicle is link.fake_autopilot.FakeAutopilot (it reports the take-off climb as landed state
TAKEOFF, as PX4, ArduCopter and sitl_mock do, lands at 0.7 m/s and disarms on touchdown). Every
assertion is on what the fake autopilot was told and where it ended.
"""

import dataclasses
import math
import re
from pathlib import Path

import numpy as np
import pytest

from companion.app import (
    LAND_WAIT_MAX_S,
    NOT_IN_COMMAND,
    STOP_TABLE,
    TAKING_OFF,
    App,
    StopAction,
    land_wait_s,
)
from companion.clock import SimClock
from companion.config import ChaseConfig, ServiceConfig
from companion.mission import MissionConfig, MissionState
from companion.notify import Notifier
from link.fake_autopilot import FakeAutopilot
from link.ports import CommandDenied, Flavour, TargetObservation

S = MissionState
ROOT = Path(__file__).resolve().parents[2]
FAST_LADDER = MissionConfig(coast_s=0.2, hold_s=0.4, climb_s=0.6, land_s=5.0, safe_altitude_m=3.0)


class StraightCar:
    """A car driving east at 1 m/s, 10 Hz, that can go silent."""

    def __init__(self, clock):
        self.clock = clock
        self.next_t = 0.0
        self.silent_after_s = math.inf
        self._latest = None

    def drain(self):
        out = []
        while self.next_t <= self.clock.now() + 1e-9:
            t = self.next_t
            if t < self.silent_after_s:
                out.append(TargetObservation(t_s=self.clock.now(), t_arrival_s=self.clock.now(), t_sender_s=t,
                                             position_enu_m=np.array([t, 0.0, 0.0]),
                                             velocity_enu_m_s=np.array([1.0, 0.0, 0.0]), heading_rad=0.0,
                                             source="test"))
            self.next_t += 0.1
        if out:
            self._latest = out[-1]
        return out

    def latest(self):
        return self._latest

    def close(self):
        pass


def make_app(on_sigterm="land", mission=None, flavour=Flavour.PX4):
    cfg = ChaseConfig()
    # 20 Hz (the lowest allowed rate) and 10 ms ticks: the same code paths, fewer cycles to simulate.
    cfg = dataclasses.replace(cfg, service=ServiceConfig(on_sigterm=on_sigterm), mission=mission or cfg.mission,
                              link=dataclasses.replace(cfg.link, setpoint_rate_hz=20.0))
    solver = dataclasses.replace(cfg.planner.mpc.solver, time_budget_s=0.0)
    cfg = dataclasses.replace(cfg, planner=dataclasses.replace(cfg.planner, mpc=dataclasses.replace(cfg.planner.mpc,
                                                                                                    solver=solver)))
    clock = SimClock(tick_s=0.01)
    ap = FakeAutopilot(clock, flavour=flavour)
    car = StraightCar(clock)
    return App(cfg, clock, ap, car, notifier=Notifier(environ={})), clock, ap, car


def commands(ap):
    return [c for _, c in ap.commands]


def airborne(app, alt=2.0):
    app.connect(5.0)
    app.arm()
    app.takeoff(alt)
    app.wait_airborne(alt)
    assert app.mission.state is S.AIRBORNE


def chasing(app, seconds=0.5):
    airborne(app)
    app.start_chase()
    app.run(duration_s=seconds)
    assert app.mission.state is S.CHASING


def stop_now(app):
    app.request_stop()
    app.run(duration_s=1.0)  # the loop ends at the request, as chase run's does
    return app.stop()


def later(ap, clock, seconds):
    """Let the (fake) autopilot fly on its own for ``seconds`` while the companion does nothing."""
    clock.sleep(seconds)
    ap.poll()


def assert_landed(ap):
    assert not ap.armed and ap.p[2] == 0.0 and ap.mode == "AUTO.LAND"


# ---------------------------------------------------------------------------------- the table
def test_the_stop_table_has_one_row_for_every_mission_state_and_the_take_off_climb():
    assert set(STOP_TABLE) == {s.value for s in MissionState} | {TAKING_OFF, NOT_IN_COMMAND}
    assert STOP_TABLE["armed"] is StopAction.DISARM and STOP_TABLE["landing"] is StopAction.KEEP_LANDING
    assert STOP_TABLE["failsafe"] is StopAction.AUTOPILOT
    assert all(STOP_TABLE[s] is StopAction.ON_SIGTERM
               for s in (TAKING_OFF, "airborne", "chasing", "coasting", "holding", "climbing"))


def test_docs_deploy_md_prints_the_same_stop_table_as_the_code():
    text = (ROOT / "docs" / "deploy.md").read_text()
    section = text.split("### Stopping in every state", 1)[1].split("\n## ", 1)[0]
    rows = dict(re.findall(r"^\| `(\w+)` \| `(\w+)` \|", section, flags=re.M))
    assert rows == {phase: action.value for phase, action in STOP_TABLE.items()}


def test_the_land_wait_grows_with_height_and_stays_inside_systemds_stop_timeout():
    assert land_wait_s(0.0) < land_wait_s(2.0) < land_wait_s(20.0)
    assert land_wait_s(2.0) >= 2.0 / 0.7 + 5.0  # PX4's MPC_LAND_SPEED plus touchdown and disarm
    assert land_wait_s(1e6) == land_wait_s(math.nan) == LAND_WAIT_MAX_S < 180.0  # TimeoutStopSec=180


# ---------------------------------------------------------------------------------- on the ground
def test_stop_before_the_vehicle_was_ever_ready_commands_nothing():
    app, clock, ap, car = make_app()
    ap.heard = False
    app.request_stop()
    assert app.connect(5.0) is False
    out = app.stop()
    assert (out.phase, out.action, out.done) == ("idle", StopAction.NOTHING, "nothing")
    assert ap.commands == [] and ap.setpoints == []


def test_stop_of_a_run_that_never_commanded_the_flying_vehicle_leaves_it_alone():
    app, clock, ap, car = make_app(on_sigterm="land")
    ap.armed, ap.p, ap.mode = True, np.array([0.0, 0.0, 5.0]), "AUTO.LOITER"  # restarted mid-air
    app.connect(5.0)
    app.run(duration_s=0.2)
    assert app.mission.state is S.AIRBORNE
    out = stop_now(app)
    assert out.phase == NOT_IN_COMMAND and out.done == "nothing" and ap.commands == [] and ap.setpoints == []
    assert ap.armed and ap.mode == "AUTO.LOITER"


def test_stop_when_connected_and_disarmed_commands_nothing():
    app, clock, ap, car = make_app()
    app.connect(5.0)
    out = stop_now(app)
    assert out.phase == "connected" and out.done == "nothing" and ap.commands == [] and not ap.armed


def test_stop_armed_on_the_ground_disarms():
    app, clock, ap, car = make_app()
    app.connect(5.0)
    app.arm()
    out = stop_now(app)
    assert out.phase == "armed" and out.done == "disarm" and out.final_state == "connected"
    assert commands(ap) == ["arm", "disarm"] and not ap.armed


def test_a_refused_disarm_on_the_ground_falls_back_to_the_in_air_stop():
    app, clock, ap, car = make_app(on_sigterm="land")
    app.connect(5.0)
    app.arm()
    ap.deny("disarm")
    out = stop_now(app)
    assert out.phase == "armed" and out.done.startswith("land") and out.errors
    assert commands(ap) == ["arm", "disarm", "land"] and not ap.armed


# ---------------------------------------------------------------------------------- take-off climb
def _climbing(app, ap, clock):
    app.connect(5.0)
    app.arm()
    app.takeoff(5.0)
    app.run(duration_s=1.0)  # 1.5 m up at 1.5 m/s; the land detector still says TAKEOFF
    assert app.mission.state is S.ARMED and ap.p[2] > 1.0 and app.stop_phase() == TAKING_OFF


@pytest.mark.parametrize("on_sigterm", ["land", "hold", "handback"])
def test_stop_during_the_take_off_climb_does_what_on_sigterm_says(on_sigterm):
    app, clock, ap, car = make_app(on_sigterm=on_sigterm)
    _climbing(app, ap, clock)
    out = stop_now(app)
    assert out.phase == TAKING_OFF and out.action is StopAction.ON_SIGTERM
    if on_sigterm == "land":
        assert out.done == "land+waited" and commands(ap)[-1] == "land"
        assert_landed(ap)
    elif on_sigterm == "hold":
        assert out.done == "hold" and commands(ap)[-1] == "hold" and ap.mode == "AUTO.LOITER"
        z = ap.p[2]
        later(ap, clock, 3.0)
        assert ap.armed and ap.p[2] == pytest.approx(z)  # holds where it was: no further climb
    else:
        assert out.done == "handback" and commands(ap) == ["arm", "takeoff"]  # nothing sent
        later(ap, clock, 5.0)
        assert ap.armed and ap.p[2] == pytest.approx(5.0, abs=0.05)  # the autopilot finished its take-off


def test_an_operator_land_during_the_take_off_climb_is_taken():
    app, clock, ap, car = make_app()
    _climbing(app, ap, clock)
    app.land()
    app.run(until=lambda: not ap.armed, duration_s=10.0)
    assert_landed(ap)


# ---------------------------------------------------------------------------------- in the air
@pytest.mark.parametrize("on_sigterm, mode", [("land", "AUTO.LAND"), ("hold", "AUTO.LOITER"), ("handback", "AUTO.LOITER")])
def test_stop_airborne_before_the_chase_does_what_on_sigterm_says(on_sigterm, mode):
    app, clock, ap, car = make_app(on_sigterm=on_sigterm)
    airborne(app)
    out = stop_now(app)
    assert out.phase == "airborne" and ap.mode == mode
    if on_sigterm == "land":
        assert_landed(ap)


@pytest.mark.parametrize("on_sigterm, mode", [("land", "AUTO.LAND"), ("hold", "AUTO.LOITER"), ("handback", "OFFBOARD")])
def test_stop_while_chasing_does_what_on_sigterm_says_and_the_stream_ends(on_sigterm, mode):
    app, clock, ap, car = make_app(on_sigterm=on_sigterm)
    chasing(app)
    out = stop_now(app)
    assert out.phase == "chasing" and ap.mode == mode and not ap.in_control
    n = len(ap.setpoints)
    later(ap, clock, 1.0)
    assert len(ap.setpoints) == n  # nothing streams after a stop
    if on_sigterm == "land":
        assert_landed(ap)


@pytest.mark.parametrize("rung", [S.COASTING, S.HOLDING, S.CLIMBING])
def test_stop_on_every_rung_of_the_target_loss_ladder_lands(rung):
    app, clock, ap, car = make_app(mission=FAST_LADDER)
    chasing(app)
    car.silent_after_s = car.next_t
    app.run(until=lambda: app.mission.state is rung, duration_s=3.0)
    assert app.mission.state is rung
    out = stop_now(app)
    assert out.phase == rung.value and out.done == "land+waited"
    assert_landed(ap)


def test_stop_while_landing_keeps_landing_until_touchdown_and_sends_nothing_new():
    app, clock, ap, car = make_app(on_sigterm="hold")  # on_sigterm does not apply: landing goes on
    airborne(app)
    app.land()
    app.run(duration_s=0.5)
    out = stop_now(app)
    assert out.phase == "landing" and out.done == "landing+waited" and out.final_state == "connected"
    assert commands(ap).count("land") == 1 and "hold" not in commands(ap)
    assert_landed(ap)


def test_stop_while_returning_leaves_the_autopilots_return_and_does_not_wait():
    app, clock, ap, car = make_app()
    airborne(app)
    app.return_to_launch()
    app.run(duration_s=0.2)
    t = clock.now()
    out = stop_now(app)
    assert out.phase == "returning" and commands(ap)[-1] == "rtl" and ap.mode == "AUTO.RTL"
    assert clock.now() - t < 1.5  # the loop's last second only: no wait for the return


def test_stop_in_failsafe_leaves_the_autopilot_in_charge():
    app, clock, ap, car = make_app()
    chasing(app)
    ap.operator_set_mode("POSCTL")
    app.run(duration_s=0.2)
    assert app.mission.state is S.FAILSAFE
    before = commands(ap)
    n = len(ap.setpoints)
    out = stop_now(app)
    assert out.phase == "failsafe" and commands(ap) == before and len(ap.setpoints) == n and ap.mode == "POSCTL"


# ---------------------------------------------------------------------------------- escalation
def test_a_second_request_during_the_landing_wait_exits_at_once_and_the_autopilot_still_lands():
    app, clock, ap, car = make_app()
    chasing(app)
    app.request_stop()
    t_stop = clock.now()
    clock.add_ticker(lambda t: app.request_stop() if app.stop_requests == 1 and t >= t_stop + 1.0 else None)
    out = app.stop()
    assert out.fast and out.done.startswith("land (second stop request")
    assert clock.now() - t_stop == pytest.approx(1.0, abs=0.1)  # did not wait for touchdown
    assert ap.armed and ap.mode == "AUTO.LAND"  # LAND was commanded before the second request
    later(ap, clock, 10.0)
    assert_landed(ap)  # the autopilot finishes it


@pytest.mark.parametrize("requests", [2, 5])
def test_many_requests_before_the_stop_are_the_faster_stop_never_no_stop(requests):
    app, clock, ap, car = make_app()
    _climbing(app, ap, clock)
    for _ in range(requests):
        app.request_stop()
    t = clock.now()
    out = app.stop()
    assert out.fast and commands(ap)[-1] == "land" and ap.mode == "AUTO.LAND"
    assert clock.now() - t < 0.5
    later(ap, clock, 10.0)
    assert_landed(ap)


def test_the_landing_wait_is_bounded_when_the_vehicle_never_touches_down():
    app, clock, ap, car = make_app()
    airborne(app)
    ap.land = lambda: ap.commands.append((clock.now(), "land"))  # accepted, but it stays up
    t = clock.now()
    out = stop_now(app)
    waited = clock.now() - t
    assert out.phase == "airborne" and "not down after" in out.done and ap.armed
    assert waited == pytest.approx(land_wait_s(2.0), abs=0.2)


def test_a_stop_that_cannot_land_holds_instead():
    from link.ports import CommandDenied

    app, clock, ap, car = make_app()
    chasing(app)
    ap.deny("land", CommandDenied(21, 4, "scripted"))
    out = stop_now(app)
    assert out.done == "hold" and ap.mode == "AUTO.LOITER" and any("land failed" in e for e in out.errors)


# ---------------------------------------------------------------------------------- with App(...) as app
def test_leaving_the_app_context_on_an_exception_stops_and_lands():
    app, clock, ap, car = make_app()
    with pytest.raises(RuntimeError, match="boom"):
        with app:
            chasing(app)
            raise RuntimeError("boom")
    assert app.stop_outcome.phase == "chasing" and app.stop_outcome.done == "land+waited"
    assert_landed(ap)


def test_a_flight_context_takes_off_on_entry_and_stops_on_an_exception_inside():
    app, clock, ap, car = make_app()
    app.connect(5.0)
    with pytest.raises(RuntimeError, match="boom"):
        with app.flight(2.0):
            assert app.mission.state is S.AIRBORNE and ap.p[2] > 1.5  # returned once airborne
            app.start_chase()
            app.run(duration_s=0.5)
            raise RuntimeError("boom")
    assert commands(ap)[:2] == ["arm", "takeoff"]
    assert app.stop_outcome.phase == "chasing" and app.stop_outcome.done == "land+waited"
    assert_landed(ap)


def test_a_flight_context_stops_when_the_take_off_itself_fails():
    app, clock, ap, car = make_app()
    app.connect(5.0)
    ap.deny("takeoff")
    with pytest.raises(CommandDenied):
        with app.flight(2.0):
            raise AssertionError("never reached: the take-off was refused")
    assert app.stop_outcome is not None and commands(ap)[0] == "arm"
    assert not ap.armed  # armed on the ground and refused: disarmed by the stop (STOP_TABLE "armed")


def test_stop_is_idempotent():
    app, clock, ap, car = make_app()
    app.connect(5.0)
    app.arm()
    first = stop_now(app)
    assert app.stop() is first and commands(ap) == ["arm", "disarm"]


class OperatorDuringStop:
    """A control socket stand-in: once the stop has begun, an operator asks for actions."""

    def __init__(self, *actions):
        self.actions = list(actions)
        self.answers = []

    def poll(self, app):
        if app.stopping and self.actions:
            name = self.actions.pop(0)
            try:
                getattr(app, name)()
                self.answers.append((name, "done"))
            except Exception as exc:  # noqa: BLE001 - recorded for the assertion
                self.answers.append((name, str(exc)))


def test_operator_actions_during_the_stops_landing_wait_are_refused_so_the_stop_is_not_undone():
    app, clock, ap, car = make_app()
    chasing(app)
    app.control = OperatorDuringStop("start_chase", "hold", "land")
    out = stop_now(app)
    assert app.control.answers[:2] == [("start_chase", "cannot chase: the service is stopping"),
                                       ("hold", "cannot hold: the service is stopping")]
    assert app.control.answers[2][0] == "land"  # repeating the stop's own action is harmless
    assert out.done == "land+waited" and commands(ap).count("start_offboard") == 1  # the chase start only
    assert_landed(ap)


def test_a_stop_whose_last_resort_fails_too_reports_it_and_does_not_raise():
    from link.ports import LinkError

    app, clock, ap, car = make_app()
    chasing(app)
    ap.operator_set_mode("POSCTL")
    app.run(duration_s=0.2)

    def broken():
        raise LinkError("link gone")
    ap.stop_offboard = broken
    out = stop_now(app)
    assert out.phase == "failsafe" and out.done == "failed (autopilot)" and "link gone" in out.errors[0]


def test_at_connect_the_car_filter_takes_the_flavour_s_tuning_under_planner_flavour_tuning_auto():
    # estimation.config.FLAVOUR_CAR_TUNING: ArduPilot flies without the trend lead (its p95 worse with it).
    for flavour, lead in ((Flavour.PX4, 0.05), (Flavour.ARDUPILOT, 0.0)):
        app, _, _, _ = make_app(flavour=flavour)
        app.connect(5.0)
        assert app.loop.est.car.filter.config.trend_lead_s == lead, flavour
    app, _, _, _ = make_app(flavour=Flavour.ARDUPILOT)
    app.cfg = dataclasses.replace(app.cfg, planner=dataclasses.replace(app.cfg.planner, flavour_tuning="none"))
    app.connect(5.0)
    assert app.loop.est.car.filter.config.trend_lead_s == 0.05
