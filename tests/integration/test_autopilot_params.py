"""The companion reads its planner limits from the mock's parameters over MAVLink, in lock-step (issue 9).

The App connects to a MockWorld through UDP loopback as `chase run` would; after connect the
planner flies min(planner.autopilot, the autopilot's parameters), units converted: ArduPilot's
WPNAV_SPEED in cm/s, PX4's MPC_XY_VEL_MAX in m/s. A parameter the autopilot never answers keeps
the configured value.
"""

import dataclasses
import math

import pytest

from companion.app import App
from companion.clock import SimClock
from companion.config import ChaseConfig
from companion.notify import Notifier
from planner.config import AutopilotLimitsConfig
from planner.planner import autopilot_bounded
from sitl_mock.scenarios import make_scenario
from sitl_mock.world import MockWorld

from support import free_udp_port


def _connect(flavour: str, params: dict[str, float], silent=(), tuning="stock", planner=None):
    port = free_udp_port()
    clock = SimClock(tick_s=0.005)
    world = MockWorld(autopilot=flavour, scenario=make_scenario("circle", seed=1), seed=1,
                      vehicle_endpoint=f"udpout:127.0.0.1:{port}", tuning=tuning)
    for name, value in params.items():
        assert world.autopilot.param_server.set(name, value)
    world.autopilot.param_server.silent = set(silent)
    clock.add_ticker(world.step_to)
    cfg = ChaseConfig()
    cfg = dataclasses.replace(cfg, link=dataclasses.replace(cfg.link, connect=f"udpin:127.0.0.1:{port}", target="",
                                                            autopilot=flavour))
    if planner is not None:
        cfg = dataclasses.replace(cfg, planner=planner)
    app = App.open(cfg, clock, notifier=Notifier(environ={}), unix_time_s=1.7e9)
    t0 = clock.now()
    try:
        app.connect(20.0)
    except BaseException:
        app.close()
        world.close()
        raise
    return app, world, clock.now() - t0


def _close(app, world):
    app.close()
    world.close()


def test_ardupilot_wpnav_speed_500_gives_a_5_m_s_planner():
    app, world, _ = _connect("ardupilot", {"WPNAV_SPEED": 500.0})
    try:
        ap = app.loop.planner.cfg.autopilot
        assert ap.speed_max_m_s == pytest.approx(5.0)
        # The stock ArduCopter limits came with it (WPNAV_ACCEL 250 cm/s^2, PSC_JERK_XY 5, ANGLE_MAX 3000 cdeg).
        assert ap.accel_max_m_s2 == pytest.approx(2.5) and ap.jerk_max_m_s3 == pytest.approx(5.0)
        assert ap.tilt_max_rad == pytest.approx(math.radians(30.0))
        # ...and the MPC's own boxes are inside them.
        assert autopilot_bounded(app.loop.planner.cfg).limits.v_xy_max_m_s <= 5.0 + 1e-9
        status = app.status()["autopilot_limits"]
        assert status["speed_max_m_s"]["param"] == "WPNAV_SPEED" and status["speed_max_m_s"]["raw"] == 500.0
        # The setpoint gate from the same limits: nothing above 5 m/s or 2.5 m/s^2 passes (review of issue 9).
        gate = app.status()["gate_limits"]
        assert gate["v_xy_max_m_s"] == {"value": pytest.approx(5.0), "source": "WPNAV_SPEED"}
        assert gate["a_xy_max_m_s2"] == {"value": pytest.approx(2.5), "source": "WPNAV_ACCEL"}
    finally:
        _close(app, world)


def test_px4_mpc_xy_vel_max_5_gives_a_5_m_s_planner():
    app, world, _ = _connect("px4", {"MPC_XY_VEL_MAX": 5.0})
    try:
        ap = app.loop.planner.cfg.autopilot
        assert ap.speed_max_m_s == pytest.approx(5.0)
        assert ap.tilt_max_rad == pytest.approx(AutopilotLimitsConfig().tilt_max_rad, abs=1e-4)  # 45 deg = the config
        assert ap.accel_max_m_s2 == AutopilotLimitsConfig().accel_max_m_s2  # MPC_ACC_HOR: not offboard's
    finally:
        _close(app, world)


def test_a_parameter_that_never_answers_keeps_the_config_value_within_the_bounded_wait():
    app, world, waited = _connect("ardupilot", {"WPNAV_SPEED": 500.0}, silent={"WPNAV_ACCEL"})
    try:
        ap = app.loop.planner.cfg.autopilot
        assert ap.speed_max_m_s == pytest.approx(5.0)
        assert ap.accel_max_m_s2 == AutopilotLimitsConfig().accel_max_m_s2
        item = app.status()["autopilot_limits"]["accel_max_m_s2"]
        assert item["source"] == "config" and "not answered" in item["note"]
        assert waited < 20.0  # the read gave up (3 s), the connect did not hang
    finally:
        _close(app, world)


def test_the_stock_px4_mock_changes_nothing():
    app, world, _ = _connect("px4", {})
    try:
        assert app.loop.planner.cfg.autopilot == AutopilotLimitsConfig()
    finally:
        _close(app, world)


def test_the_follow_controller_stays_the_follow_controller_with_the_autopilots_lower_limits():
    # A lowered limit rebuilt the planner as the MPC whatever planner.controller said.
    from planner.follow import FollowController

    follow = dataclasses.replace(ChaseConfig().planner, controller="follow")
    app, world, _ = _connect("ardupilot", {"WPNAV_SPEED": 500.0}, planner=follow)
    try:
        assert isinstance(app.loop.planner, FollowController)
        assert app.loop.planner.cfg.autopilot.speed_max_m_s == pytest.approx(5.0)
    finally:
        _close(app, world)
