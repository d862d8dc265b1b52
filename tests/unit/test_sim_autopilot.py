"""The in-process Autopilot port is sitl_mock's own autopilot (issue 10): the MAVLink mock's rules, no bytes."""

from __future__ import annotations

import numpy as np
import pytest

from companion.clock import SimClock
from companion.sim_ports import SimAutopilot
from link.ports import CommandDenied, Flavour, SetpointEnu
from sitl_mock.scenarios import make_scenario
from sitl_mock.world import MockWorld


def _rig(flavour: str):
    clock = SimClock(tick_s=0.005)
    world = MockWorld(autopilot=flavour, scenario=make_scenario("circle", seed=1), seed=1,
                      vehicle_endpoint=f"pipe:unit-sim-{flavour}")
    ap = SimAutopilot(clock, world, Flavour(flavour))
    clock.add_ticker(ap.step_to)
    return clock, ap, world


def _airborne(clock, ap) -> None:
    ap.wait_ready(5.0)
    ap.arm()
    ap.takeoff(2.0)
    end = clock.now() + 20.0
    while ap.mode != "AUTO.LOITER" and clock.now() < end:
        clock.sleep(0.05)


def test_arming_before_the_estimator_is_ready_is_refused_as_px4_refuses_it():
    clock, ap, world = _rig("px4")
    try:
        with pytest.raises(CommandDenied):
            ap.arm()  # t = 0: sitl_mock's autopilot is ready after 1 s
        assert not ap.armed and any("Arming denied" in t for t in ap.status_texts)
        ap.wait_ready(5.0)
        assert clock.now() >= 1.0 - 1e-9
        ap.arm()
        assert ap.telemetry().armed
    finally:
        world.close()


def test_px4_refuses_offboard_without_setpoints_and_its_offboard_loss_failsafe_ends_our_control():
    clock, ap, world = _rig("px4")
    try:
        _airborne(clock, ap)
        assert ap.mode == "AUTO.LOITER"  # the take-off ended in the hold mode, as PX4's
        with pytest.raises(CommandDenied):
            ap.set_mode("OFFBOARD")  # no setpoint in the last 0.5 s: TEMPORARILY_REJECTED
        here = ap.telemetry().position_enu_m.copy()
        ap.start_offboard(here)
        assert ap.mode == "OFFBOARD" and ap.telemetry().in_control
        ap.send_setpoint(SetpointEnu(clock.now(), position_m=here, velocity_m_s=np.zeros(3)))
        clock.sleep(1.5)  # silence longer than COM_OF_LOSS_T (1 s)
        tel = ap.telemetry()
        assert tel.mode == "AUTO.LOITER" and not tel.in_control
        assert tel.operator_took_over and tel.takeover_cause == "offboard_loss"
    finally:
        world.close()


def test_the_planner_limits_come_from_the_autopilots_parameters():
    clock, ap, world = _rig("ardupilot")
    try:
        res = ap.read_params(["WPNAV_SPEED", "ANGLE_MAX", "NOT_A_PARAM"])
        assert res.values["WPNAV_SPEED"] == pytest.approx(world.autopilot.params["WPNAV_SPEED"])
        assert res.values["ANGLE_MAX"] == pytest.approx(world.autopilot.params["ANGLE_MAX"], rel=1e-6)
        assert res.missing == ("NOT_A_PARAM",)
    finally:
        world.close()
