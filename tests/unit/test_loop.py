"""The companion loop and App against link.fake_autopilot.FakeAutopilot on a SimClock.

No sockets, no wall clock: the fake vehicle integrates on the simulated clock, the car is a
scripted circle that can go silent, and every assertion is on what the fake autopilot was told.
"""

import dataclasses
import math

import numpy as np
import pytest

from companion.app import App, AppError
from companion.clock import SimClock
from companion.config import ChaseConfig, ServiceConfig
from companion.loop import CYCLE_COLUMNS
from companion.estimates import CarClockMapper
from companion.mission import MissionConfig, MissionState
from companion.notify import Notifier
from companion.runlog import RunLog
from companion.cycle_record import RUN_COLUMNS
from link.fake_autopilot import FakeAutopilot
from link.ports import Flavour, SetpointEnu, TargetObservation

S = MissionState


class CircleCar:
    """A car on a 2 m circle at 1 m/s, sampled at 10 Hz on its own clock (offset 100 s)."""

    def __init__(self, clock, rate_hz=10.0, offset_s=100.0):
        self.clock = clock
        self.period = 1.0 / rate_hz
        self.offset_s = offset_s
        self.next_t = 0.0
        self.silent_after_s = math.inf
        self._latest = None

    def _obs(self, t):
        w = 0.5
        p = np.array([2.0 * math.sin(w * t), 2.0 - 2.0 * math.cos(w * t), 0.0])
        v = np.array([math.cos(w * t), math.sin(w * t), 0.0])
        return TargetObservation(t_s=self.clock.now(), t_arrival_s=self.clock.now(), t_sender_s=t + self.offset_s,
                                 position_enu_m=p, velocity_enu_m_s=v, heading_rad=w * t, source="test")

    def drain(self):
        out = []
        while self.next_t <= self.clock.now() + 1e-9:
            if self.next_t < self.silent_after_s:
                out.append(self._obs(self.next_t))
            self.next_t += self.period
        if out:
            self._latest = out[-1]
        return out

    def latest(self):
        return self._latest

    def close(self):
        pass


def make_app(tmp_path=None, flavour=Flavour.PX4, mission=None, service=None, safety=None):
    cfg = ChaseConfig()
    if safety is not None:
        cfg = dataclasses.replace(cfg, safety=safety)
    if mission is not None:
        cfg = dataclasses.replace(cfg, mission=mission)
    if service is not None:
        cfg = dataclasses.replace(cfg, service=service)
    solver = dataclasses.replace(cfg.planner.mpc.solver, time_budget_s=0.0)
    mpc = dataclasses.replace(cfg.planner.mpc, solver=solver)
    cfg = dataclasses.replace(cfg, planner=dataclasses.replace(cfg.planner, mpc=mpc))
    clock = SimClock(tick_s=0.005)
    ap = FakeAutopilot(clock, flavour=flavour)
    car = CircleCar(clock)
    runlog = RunLog(tmp_path / "run", CYCLE_COLUMNS, now_s=clock.now) if tmp_path is not None else None
    app = App(cfg, clock, ap, car, runlog=runlog, notifier=Notifier(environ={}))
    return app, clock, ap, car


def fly_to_chase(app, alt=2.0):
    app.connect(5.0)
    app.arm()
    app.takeoff(alt)
    app.wait_airborne(alt, 10.0)
    app.start_chase()


def test_taking_control_holds_the_gated_vehicle_estimate_not_raw_telemetry():
    app, clock, ap, car = make_app()
    fly_to_chase(app)
    hold = ap.offboard_hold_enu_m  # what the PX4 pre-stream held while OFFBOARD was entered
    x = app.loop.vehicle.estimate(clock.now()).x
    assert hold is not None and np.linalg.norm(hold - np.array([x[0], x[4], x[8]])) < 0.2


def test_setpoints_stream_at_the_link_rate_while_chasing():
    app, clock, ap, car = make_app()
    fly_to_chase(app)
    t0 = clock.now()
    app.run(duration_s=3.0)
    times = np.array([t for t, _ in ap.setpoints if t >= t0])
    assert len(times) >= 3.0 * 20
    gaps = np.diff(times)
    assert gaps.max() <= 1.0 / app.cfg.link.setpoint_rate_hz + 1e-6
    assert app.loop.stats.late_cycles == 0
    last = ap.setpoints[-1][1]
    # chase: position, velocity, acceleration feed-forward, held yaw
    assert all(x is not None for x in (last.position_m, last.velocity_m_s, last.accel_m_s2, last.yaw_rad))


def test_the_chase_follows_the_car_with_the_filters_in_the_loop():
    app, clock, ap, car = make_app()
    fly_to_chase(app)
    app.run(duration_s=12.0)
    est = app.loop.car.estimate(clock.now())
    assert app.mission.state is S.CHASING
    assert np.linalg.norm(est.p_m - car._obs(clock.now()).position_enu_m[:2]) < 0.05  # car clock mapped onto ours
    assert math.hypot(*(ap.p[:2] - est.p_m)) < 0.3  # the kinematic fake lags, but it is over the car
    assert abs(ap.p[2] - app.cfg.planner.follow_height_m) < 0.2


class SlowPlanner:
    """Wraps the planner: every ``every``-th solve takes ``slow_s`` of (simulated) time."""

    def __init__(self, planner, clock, every, slow_s):
        self.planner, self.clock, self.every, self.slow_s = planner, clock, every, slow_s
        self.calls = 0
        self.slow = 0

    def update_car(self, car):
        self.planner.update_car(car)

    def restart(self):
        self.planner.restart()

    def plan(self, t, x, approach=True):
        self.calls += 1
        if self.calls % self.every == 0:
            self.clock.sleep(self.slow_s)
            self.slow += 1
        return self.planner.plan(t, x, approach)


def test_a_slow_solve_is_counted_late_and_the_stream_goes_on_without_a_burst():
    app, clock, ap, car = make_app()
    fly_to_chase(app)
    slow = SlowPlanner(app.loop.planner, clock, every=10, slow_s=0.06)
    app.loop.planner = slow
    t0 = clock.now()
    late0 = app.loop.stats.late_cycles
    app.run(duration_s=4.0)
    assert slow.slow >= 3
    assert app.loop.stats.late_cycles - late0 == slow.slow
    gaps = np.diff([t for t, _ in ap.setpoints if t >= t0])
    assert gaps.max() <= 0.06 + 0.02 + 1e-6  # one solve plus one period, never more
    assert gaps.min() >= 0.02 - 1e-6  # no catch-up burst after a late cycle


def test_target_loss_walks_coast_hold_climb_and_lands(tmp_path):
    mission = MissionConfig(coast_s=1.0, hold_s=2.0, climb_s=3.0, land_s=4.0, safe_altitude_m=4.0)
    app, clock, ap, car = make_app(tmp_path, mission=mission)
    fly_to_chase(app)
    app.run(duration_s=3.0)
    car.silent_after_s = car.next_t  # the car goes quiet now
    t_lost = clock.now()
    seen = {}

    def record():
        seen.setdefault(app.mission.state, (clock.now() - t_lost, ap.setpoints[-1][1] if ap.setpoints else None))
    app.loop.on_cycle.append(record)
    app.run(until=lambda: app.mission.state is S.LANDING, duration_s=8.0)
    assert [s for s in seen] == [S.CHASING, S.COASTING, S.HOLDING, S.CLIMBING, S.LANDING]
    assert seen[S.COASTING][0] == pytest.approx(1.0, abs=0.15)
    assert seen[S.HOLDING][0] == pytest.approx(2.0, abs=0.15)
    assert seen[S.CLIMBING][0] == pytest.approx(3.0, abs=0.15)
    assert seen[S.LANDING][0] == pytest.approx(4.0, abs=0.15)
    hold_sp = [sp for t, sp in ap.setpoints if t_lost + 2.2 < t < t_lost + 2.9]
    assert hold_sp and all(np.allclose(sp.position_m, hold_sp[0].position_m) and not np.any(sp.velocity_m_s) for sp in hold_sp)
    assert hold_sp[0].accel_m_s2 is None  # holding: position + zero velocity only
    climb_sp = [sp for t, sp in ap.setpoints if t_lost + 3.2 < t < t_lost + 3.9]
    assert climb_sp and climb_sp[-1].position_m[2] == pytest.approx(4.0)
    assert np.allclose(climb_sp[-1].position_m[:2], hold_sp[0].position_m[:2])
    assert ap.commands[-1][1] == "land"
    n = len(ap.setpoints)
    app.run(duration_s=1.0)
    assert len(ap.setpoints) == n  # landing: the autopilot leads, nothing streamed
    app.runlog.close()
    import csv

    with open(app.runlog.cycles_path) as fh:
        rows = list(csv.DictReader(fh))
    assert set(RUN_COLUMNS) <= set(rows[0])
    assert {r["mission"] for r in rows} >= {"chasing", "coasting", "holding", "climbing", "landing"}
    assert any(r["status"] == "optimal" and r["x0_from_plan"] in ("0", "1") and r["est_x"] for r in rows)


def test_operator_takeover_stops_the_setpoints():
    app, clock, ap, car = make_app()
    fly_to_chase(app)
    app.run(duration_s=1.0)
    ap.operator_set_mode("POSCTL")
    t = clock.now()
    app.run(duration_s=1.0)
    assert app.mission.state is S.FAILSAFE
    assert [sp for ts, sp in ap.setpoints if ts > t] == []
    with pytest.raises(AppError):
        app.start_chase()  # failsafe is sticky: the companion never grabs the vehicle back


def test_a_hold_request_pauses_the_chase_in_the_autopilots_hold():
    app, clock, ap, car = make_app()
    fly_to_chase(app)
    app.run(duration_s=1.0)
    app.hold()
    t = clock.now()
    app.run(duration_s=2.0)
    assert app.mission.state is S.AIRBORNE and ap.mode == "AUTO.LOITER"
    assert [sp for ts, sp in ap.setpoints if ts > t] == []
    app.start_chase()
    app.run(duration_s=0.5)
    assert app.mission.state is S.CHASING and ap.setpoints[-1][0] > t + 2.0


@pytest.mark.parametrize("action, mode", [("land", "AUTO.LAND"), ("hold", "AUTO.LOITER"), ("handback", "OFFBOARD")])
def test_a_stop_request_mid_chase_does_what_on_sigterm_says(action, mode):
    app, clock, ap, car = make_app(service=ServiceConfig(on_sigterm=action))
    fly_to_chase(app)
    app.run(duration_s=1.0)
    app.request_stop()
    app.run(duration_s=5.0)
    assert app.loop.stats.cycles > 0 and clock.now() < app.chase_started_s + 1.2  # the loop ended at the request
    app.stop()
    assert ap.mode == mode and not ap.in_control
    if action == "land":
        assert not ap.armed and ap.p[2] == 0.0  # waited for touchdown
    n = len(ap.setpoints)
    app.run(duration_s=0.5)
    assert len(ap.setpoints) == n if action != "handback" else True


def test_operator_actions_that_do_not_apply_are_refused_and_send_nothing():
    app, clock, ap, car = make_app()
    app.connect(5.0)
    with pytest.raises(AppError, match="cannot chase in state connected"):
        app.start_chase()
    with pytest.raises(AppError):
        app.takeoff(2.0)
    with pytest.raises(AppError):
        app.land()
    assert ap.commands == [] and ap.setpoints == []


def test_status_reports_mode_armed_position_target_and_plan():
    app, clock, ap, car = make_app()
    fly_to_chase(app)
    app.run(duration_s=1.0)
    st = app.status()
    assert st["mission"] == "chasing" and st["armed"] and st["mode"] == "OFFBOARD"
    assert st["target_freshness"] == "fresh" and st["target_age_s"] < 0.2
    assert st["plan_status"] in ("optimal", "soft") and len(st["position_enu_m"]) == 3
    assert st["landed_state"] == "in_air" and st["source"] == "service" and len(st["target_position_enu_m"]) == 3
    ap.position_valid = False
    app.loop.sync()
    assert app.status()["position_enu_m"] is None  # unknown, never NaN in JSON


def test_status_says_when_the_chase_is_not_converging_and_why():
    """Issue 9: the planner's convergence watch (planner.convergence) in `chase status`."""
    from companion.operator import format_status
    from planner.convergence import ConvergenceConfig, ConvergenceMonitor

    app, clock, ap, car = make_app()
    assert app.status()["converging"] is None  # no plan yet
    fly_to_chase(app)
    app.run(duration_s=1.0)
    st = app.status()
    assert st["converging"] is True and st["converging_reason"] is None
    assert "converging yes" in format_status(st)
    # A watch that calls every chase diverging: the planner's own detection holds, the status says so.
    app.loop.planner.monitor = ConvergenceMonitor(ConvergenceConfig(window_s=0.5, bad_fraction=-1.0, growth=0.0,
                                                                    min_distance_m=0.0, hold_s=2.0))
    app.run(duration_s=1.0)
    st = app.status()
    assert st["converging"] is False and st["plan_status"] == "hold"
    assert "of plans soft or fallbacks" in st["converging_reason"] and "episode 1" in st["converging_reason"]
    assert "converging no: " in format_status(st)


def test_ardupilot_flavour_chases_in_guided():
    app, clock, ap, car = make_app(flavour=Flavour.ARDUPILOT)
    fly_to_chase(app)
    app.run(duration_s=2.0)
    assert ap.mode == "GUIDED" and app.mission.state is S.CHASING
    assert len([t for t, _ in ap.setpoints if t > clock.now() - 1.0]) >= 20


def test_car_stamps_map_the_cars_clock_by_the_smallest_transit_delay():
    mapper = CarClockMapper()
    stamps = []
    for k, delay in enumerate([0.03, 0.01, 0.05, 0.02]):
        t = 10.0 + 0.1 * k
        obs = TargetObservation(t_s=t + delay, t_arrival_s=t + delay, t_sender_s=500.0 + 0.1 * k,
                                position_enu_m=np.zeros(3), velocity_enu_m_s=np.zeros(3), heading_rad=0.0, source="x")
        stamps.append(mapper.stamp(obs))
    assert stamps[-1] == pytest.approx(10.3 + 0.01)  # smallest delay seen so far: 10 ms
    assert all(s <= 10.0 + 0.1 * k + d + 1e-12 for k, (s, d) in enumerate(zip(stamps, [0.03, 0.01, 0.05, 0.02])))
    no_sender = TargetObservation(t_s=7.0, t_arrival_s=7.0, t_sender_s=math.nan, position_enu_m=np.zeros(3),
                                  velocity_enu_m_s=np.zeros(3), heading_rad=0.0, source="x")
    assert mapper.stamp(no_sender) == 7.0


def test_car_stamps_are_the_same_number_whether_arrival_times_carry_last_bit_noise_or_not():
    # A replay rebuilds arrival times as first + elapsed (0.005 + 0.195 != 0.2): its stamps must
    # still equal the live run's bit for bit, or ties in the filter (t - t_maneuver < hold) flip.
    live, replay = CarClockMapper(), CarClockMapper()
    for k in range(30):
        sender = 4.0 + 0.1 * k
        exact = 0.2 + 0.1 * k
        noisy = 0.005 + (exact - 0.005)  # the same time reached by another float path
        noisy = np.nextafter(noisy, -np.inf) if k % 3 == 0 else noisy
        obs = lambda arrival, sender=sender: TargetObservation(t_s=arrival, t_arrival_s=arrival, t_sender_s=sender,  # noqa: E731
                                                position_enu_m=np.zeros(3), velocity_enu_m_s=np.zeros(3),
                                                heading_rad=0.0, source="x")
        assert live.stamp(obs(exact)) == replay.stamp(obs(noisy))


def _backlog_then_live(speed_m_s=3.0, backlog_s=10.0, rate_hz=20.0, now_s=50.0):
    """A car driving +x, its link unread for ``backlog_s`` (one drain at ``now_s``), then read live."""
    def obs(sender, arrival):
        return TargetObservation(t_s=arrival, t_arrival_s=arrival, t_sender_s=sender,
                                 position_enu_m=np.array([speed_m_s * sender, 0.0, 0.0]),
                                 velocity_enu_m_s=np.full(3, math.nan), heading_rad=math.nan, source="x")

    n = int(backlog_s * rate_hz)
    senders = [now_s - backlog_s + k / rate_hz for k in range(n)]
    backlog = [obs(s, now_s + 0.005) for s in senders]  # all read at once: one arrival time
    live = [[obs(now_s + k / rate_hz, now_s + k / rate_hz + 0.005)] for k in range(1, 3 * int(rate_hz))]
    return backlog, live


@pytest.mark.parametrize("batched", [True, False])
def test_a_backlog_read_at_connect_is_stamped_as_sent_and_restarts_no_track(batched):
    """Issue 9: the car's link buffered while the vehicle was awaited; read at once, the first
    stamps all became "now" with positions seconds old, and the car filter re-initialised."""
    from companion.car_track import CarTrack
    from companion.estimates import feed_car, feed_cars
    from estimation.config import CarFilterConfig

    backlog, live = _backlog_then_live()
    track, mapper = CarTrack(CarFilterConfig()), CarClockMapper()
    if batched:  # what ChaseLoop.sync does with one drain
        feed_cars(track, mapper, backlog)
    else:  # the old way: stamped one by one as they were read
        for o in backlog:
            feed_car(track, mapper, o)
    for batch in live:
        feed_cars(track, mapper, batch)
    reinit = track.filter.counters.reinitialised
    if batched:
        assert reinit == 0
        est = track.filter.estimate(live[-1][0].t_s)
        assert abs(est.p_m[0] - live[-1][0].position_enu_m[0]) < 0.1 and abs(est.v_m_s[0] - 3.0) < 0.2
    else:
        assert reinit >= 1  # the bug this guards against: the test sees it when the batch is split


def test_the_loop_reads_the_cars_link_while_the_vehicle_is_awaited():
    app, clock, ap, car = make_app()
    t0 = clock.now()
    ap.position_valid = False  # the EKF takes 5 s; the car drives meanwhile
    reads = []
    drain = car.drain

    def read():
        reads.append(clock.now())
        ap.position_valid = clock.now() - t0 >= 5.0
        return drain()

    car.drain = read
    assert app.connect(timeout_s=30.0)
    assert clock.now() - t0 >= 5.0 and len(reads) >= 9  # every CONNECT_SLICE_S, not once at the end
    assert max(np.diff(reads)) <= 0.5 + 0.05
    assert app.loop.car.ready and app.loop.car.filter.counters.reinitialised == 0


def test_connect_names_what_is_missing_after_the_whole_timeout_and_sends_nothing():
    app, clock, ap, car = make_app()
    ap.heard = False
    from link.ports import NotReady

    with pytest.raises(NotReady, match="not ready after 2 s"):
        app.connect(2.0)
    assert clock.now() == pytest.approx(2.0, abs=0.02)
    assert ap.commands == [] and ap.setpoints == [] and not app.ready


def test_a_stop_request_ends_the_wait_for_the_vehicle():
    app, clock, ap, car = make_app()
    ap.heard = False
    clock.add_ticker(lambda t: app.request_stop() if t >= 1.0 else None)
    assert app.connect(30.0) is False
    assert clock.now() < 2.0 and not app.ready


def test_after_a_takeover_and_landing_the_next_flight_is_not_in_failsafe():
    app, clock, ap, car = make_app()
    fly_to_chase(app)
    app.run(duration_s=0.5)
    ap.operator_set_mode("POSCTL")
    app.run(duration_s=0.2)
    assert app.mission.state is S.FAILSAFE
    ap.land()  # the pilot lands; the vehicle disarms at touchdown
    app.run(until=lambda: not ap.armed, duration_s=10.0)
    app.run(duration_s=0.1)
    assert app.mission.state is S.CONNECTED
    ap.operator_set_mode("AUTO.LOITER")  # the pilot leaves LAND on the ground
    app.arm()
    app.run(duration_s=0.2)
    assert app.mission.state is S.ARMED


def test_the_watchdog_is_fed_while_a_command_waits_through_the_link_clock(tmp_path):
    from companion.app import KeepAliveClock

    pings = []
    clock = SimClock(tick_s=0.005)
    wrapped = KeepAliveClock(clock, ping=pings.append)
    for _ in range(10):
        wrapped.sleep(0.5)  # what a command's ACK wait does
    assert wrapped.now() == clock.now() == pytest.approx(5.0)
    assert pings == pytest.approx([0.5 * (k + 1) for k in range(10)])


def test_yaw_mode_car_points_the_vehicle_at_the_car_and_holds_it_when_over_the_car():
    from planner.setpoint import yaw_toward

    assert yaw_toward([0.0, 0.0], [0.0, 5.0], 1.0, 1.0) == pytest.approx(math.pi / 2)
    assert yaw_toward([0.0, 0.0], [-3.0, 0.0], 0.0, 1.0) == pytest.approx(math.pi)
    assert yaw_toward([0.0, 0.0], [0.2, 0.1], 0.7, 1.0) == 0.7  # over the car: keep the last yaw

    from companion.camera import predicted_car_xy

    def chase_with(min_distance_m, rate_max=1000.0):
        app, clock, ap, car = make_app()
        planner_cfg = dataclasses.replace(app.cfg.planner, yaw_mode="car", yaw_min_distance_m=min_distance_m,
                                          yaw_rate_max_rad_s=rate_max)
        app.cfg = dataclasses.replace(app.cfg, planner=planner_cfg)
        app.loop.cfg = app.cfg
        fly_to_chase(app)
        app.run(duration_s=3.0)
        return app, ap

    # Always point (no rate limit to speak of): every chase setpoint looks from its position at the
    # car's predicted position when the setpoint applies (issue 12: now + the setpoint's lead).
    app, ap = chase_with(0.0)
    t_sent, sp = ap.setpoints[-1]
    car_p = predicted_car_xy(app.loop.plan.prediction, t_sent + app.loop.setpoint_lead_s())
    assert sp.yaw_rad == pytest.approx(math.atan2(car_p[1] - sp.position_m[1], car_p[0] - sp.position_m[0]))
    # With the rate limit the yaw never turns faster than planner.yaw_rate_max_rad_s.
    app, ap = chase_with(0.0, rate_max=0.5)
    yaws = np.array([s.yaw_rad for _, s in ap.setpoints[-100:]])
    steps = np.abs(np.angle(np.exp(1j * np.diff(yaws))))
    assert steps.max() <= 0.5 * app.loop.period_s + 1e-9 and steps.max() > 0.0
    app, ap = chase_with(100.0)  # always "over the car": the yaw the chase started with is held
    yaws = {round(s.yaw_rad, 12) for t, s in ap.setpoints[-100:]}
    assert len(yaws) == 1


class MadPlanner:
    """Wraps the planner: from ``after`` calls on, every plan is moved by ``offset_m`` (a diverged X0)."""

    def __init__(self, planner, after, offset_m, velocity_scale=1.0):
        self.planner, self.after, self.offset, self.velocity_scale = planner, after, np.asarray(offset_m), velocity_scale
        self.calls = 0

    def update_car(self, car):
        self.planner.update_car(car)

    def restart(self):
        self.planner.restart()

    def plan(self, t, x, approach=True):
        self.calls += 1
        result = self.planner.plan(t, x, approach)
        if self.calls < self.after:
            return result
        states = np.array(result.states)
        states[:, [0, 4, 8]] += self.offset
        states[:, [1, 5, 9]] *= self.velocity_scale
        return dataclasses.replace(result, states=states)


@pytest.mark.parametrize("offset, scale, reason", [
    ((1e12, 0.0, 0.0), 1.0, {"fence"}),  # the diverged filter of issue 8: setpoints of ~1e12 m ...
    ((0.0, 0.0, 0.0), 3e7, {"fence", "velocity"}),  # ... and ~3e7 m/s (which also throws the position out)
    ((0.0, 12.0, 0.0), 1.0, {"step"}),  # a 12 m spoof taken by the estimate: a 14 m step
])
def test_a_setpoint_the_gate_refuses_is_never_sent_a_hold_goes_instead_then_safe_hold(offset, scale, reason, caplog):
    app, clock, ap, car = make_app()
    fly_to_chase(app)
    app.run(duration_s=2.0)
    app.loop.planner = MadPlanner(app.loop.planner, 1, offset, scale)
    n0 = len(ap.setpoints)
    with caplog.at_level("ERROR", logger="companion"):
        app.run(duration_s=1.0)
    sent = [sp for _, sp in ap.setpoints[n0 - 1:]]  # from the last one before the mad planner
    assert len(sent) > 10, "the stream went on"
    # The setpoints of the plan already made may still go out (one planning step holds
    # per_plan of them); from the first mad plan on, only holds: the last good position, zero velocity.
    first_hold = next(i for i, sp in enumerate(sent) if not np.any(sp.velocity_m_s))
    assert 1 <= first_hold <= app.loop.per_plan
    last_good = sent[first_hold - 1].position_m
    for sp in sent[first_hold:]:
        assert np.linalg.norm(sp.position_m - last_good) < 1e-9 and not np.any(sp.velocity_m_s) and sp.accel_m_s2 is None
    status = app.status()
    assert status["gate_rejections"] >= 1 and status["gate_last_reason"] in reason
    by_reason = status["gate_rejected_by_reason"]
    assert set(by_reason) <= reason and sum(by_reason.values()) == status["gate_rejections"]
    assert caplog.text.count("setpoint gate: rejected") == len(by_reason)  # logged once per reason
    # a rejection streak of safety.reject_hold_s: the mission holds (not a silent loop)
    assert app.mission.state is S.SAFE_HOLD and status["safe_hold"]
    assert status["mission"] == "safe_hold"


@pytest.mark.parametrize("resume_m", [None, 0.3])
def test_safe_hold_resumes_only_once_the_vehicle_is_at_its_hold_point(resume_m):
    # Issue 9: the quad braked 11 m past its safe_hold point at 7 m/s; resumed after safe_hold_s
    # from there, the first chase setpoint was a step from the held one, refused, safe_hold again.
    # How close is safety.safe_hold_resume_m (default 1 m; it was step_margin_m itself).
    from companion.setpoint_gate import SafetyConfig

    app, clock, ap, car = make_app(safety=None if resume_m is None else SafetyConfig(safe_hold_resume_m=resume_m))
    fly_to_chase(app)
    app.run(duration_s=2.0)
    real = app.loop.planner
    app.loop.planner = MadPlanner(real, 1, (0.0, 12.0, 0.0))  # a step: safe_hold
    app.run(duration_s=1.0)
    assert app.mission.state is S.SAFE_HOLD
    app.loop.planner = real
    x = app.loop.vehicle.estimate(clock.now()).x
    far = np.array([x[0] + 15.0, x[4], x[8]])  # the held point 15 m from the vehicle (the fake flies <= 5 m/s)
    app.loop.stream.hold_point_m = far
    app.loop.stream.gate.sent(SetpointEnu(clock.now(), far.copy(), np.zeros(3)), accepted=True)
    entered, margin = app.mission.entered_s, app.cfg.safety.safe_hold_resume_m
    assert margin == (1.0 if resume_m is None else resume_m)
    while app.mission.state is S.SAFE_HOLD and clock.now() < entered + 10.0:
        app.run(duration_s=0.05)
    assert app.mission.state is S.CHASING
    assert clock.now() - entered >= app.cfg.safety.safe_hold_s + 0.5  # not at safe_hold_s: still flying back
    x = app.loop.vehicle.estimate(clock.now()).x
    assert np.max(np.abs(np.array([x[0], x[4], x[8]]) - far)) <= margin + 0.3  # <= 0.25 m flown in the last step


def test_refused_setpoints_while_docking_go_to_safe_hold_too():
    # Docking is the chase descending: the gate's safety net holds there as in the chase.
    app, clock, ap, car = make_app()
    fly_to_chase(app)
    app.run(duration_s=2.0)
    app.land_on_car()
    app.run(duration_s=0.5)
    assert app.mission.state is S.DOCKING
    app.loop.planner = MadPlanner(app.loop.planner, 1, (1e12, 0.0, 0.0))
    app.run(duration_s=1.0)
    assert app.mission.state is S.SAFE_HOLD and app.status()["gate_rejections"] >= 1


def test_the_operators_takeover_and_the_autopilots_failsafe_are_told_apart():
    from companion.loop import takeover_event
    from companion import mission as ms
    from link.ports import LandedState, Telemetry

    def tel(cause):
        return Telemetry(t_s=0.0, connected=True, flavour=Flavour.PX4, armed=True, mode="AUTO.LOITER",
                         landed_state=LandedState.IN_AIR, in_control=False, operator_took_over=True,
                         takeover_cause=cause)

    assert takeover_event(tel("operator")) == ms.OperatorTookOver()
    assert takeover_event(tel("")) == ms.OperatorTookOver()  # an adapter that cannot tell
    assert takeover_event(tel("offboard_loss")) == ms.AutopilotFailsafe("offboard_loss")
    app, clock, ap, car = make_app()
    fly_to_chase(app)
    app.run(duration_s=0.5)
    ap.battery_remaining_pct = 5.0
    app.run(duration_s=0.1)
    assert app.mission.state is S.FAILSAFE and app.status()["failsafe_cause"] == "battery_low"


@pytest.mark.parametrize("threshold, failsafe", [(30.0, True), (0.0, False)])
def test_the_battery_threshold_is_the_configs_and_zero_leaves_it_to_the_autopilot(threshold, failsafe):
    # mission.battery_low_pct (was a hard-coded 15 %): a pack at 20 % is low for a 30 % setting.
    from companion.mission import MissionConfig

    app, clock, ap, car = make_app(mission=MissionConfig(battery_low_pct=threshold))
    fly_to_chase(app)
    app.run(duration_s=0.5)
    ap.battery_remaining_pct = 20.0 if failsafe else 1.0
    app.run(duration_s=0.1)
    assert (app.mission.state is S.FAILSAFE) is failsafe
    assert app.status()["failsafe_cause"] == ("battery_low" if failsafe else None)


def test_a_rejected_first_setpoint_holds_where_the_vehicle_is_not_where_the_rejected_one_was():
    app, clock, ap, car = make_app()
    fly_to_chase(app)
    loop = app.loop
    loop.stream.gate.last_sent, loop.stream.hold_point_m = None, None  # nothing sent yet, nothing latched
    n0 = len(ap.setpoints)
    loop._send(SetpointEnu(clock.now(), np.array([1e12, 0.0, 2.0]), np.zeros(3)))
    p = ap.setpoints[n0][1].position_m
    assert np.linalg.norm(p - ap.p) < 0.1 and app.status()["gate_last_reason"] == "fence"


def test_the_loop_is_a_coordinator_each_job_in_its_own_part():
    # Issue 10: ChaseLoop had ~30 attributes and six jobs; each job now has one home.
    app, clock, ap, car = make_app()
    parts = set(vars(app.loop))
    assert parts == {"cfg", "clock", "autopilot", "target", "mission", "planner", "schedule", "budget", "est",
                     "stream", "docking", "record"}, parts
    fly_to_chase(app)
    app.run(duration_s=1.0)
    assert app.loop.vehicle is app.loop.est.vehicle and app.loop.plan is app.loop.stream.plan
    assert app.loop.last_row is app.loop.record.last_row and app.loop.last_row is not None
