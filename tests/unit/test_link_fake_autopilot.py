"""The in-process fake Autopilot behaves like the port promises (so companion tests can trust it)."""

import numpy as np
import pytest

from companion.clock import SimClock
from link.fake_autopilot import FakeAutopilot
from link.ports import Autopilot, CommandDenied, Flavour, InvalidSetpoint, LandedState, NotReady, OperatorTookOver, SetpointEnu


def _fly(ap, clock, seconds, **setpoint):
    for _ in range(int(seconds / 0.02)):
        if setpoint:
            ap.send_setpoint(SetpointEnu(0.0, **setpoint))
        clock.sleep(0.02)


def test_fake_flies_takeoff_offboard_and_land_on_the_injected_clock():
    clock = SimClock(tick_s=0.01)
    ap = FakeAutopilot(clock)
    assert isinstance(ap, Autopilot)
    ap.wait_ready(1.0)
    ap.arm()
    ap.takeoff(2.0)
    _fly(ap, clock, 3.0)
    assert ap.telemetry().position_enu_m[2] == pytest.approx(2.0, abs=0.05)
    ap.start_offboard()
    _fly(ap, clock, 4.0, position_m=[3.0, 1.0, 2.0], velocity_m_s=[0.0, 0.0, 0.0])
    tel = ap.telemetry()
    assert np.allclose(tel.position_enu_m, [3.0, 1.0, 2.0], atol=0.05) and tel.in_control
    assert tel.landed_state is LandedState.IN_AIR
    ap.land()
    _fly(ap, clock, 5.0)
    assert not ap.telemetry().armed and ap.telemetry().position_enu_m[2] == 0.0
    assert [c for _, c in ap.commands] == ["arm", "takeoff", "start_offboard", "land"]


def test_fake_scripted_refusal_and_operator_takeover():
    clock = SimClock(tick_s=0.01)
    ap = FakeAutopilot(clock, flavour=Flavour.ARDUPILOT)
    ap.deny("arm")
    with pytest.raises(CommandDenied):
        ap.arm()
    assert not ap.armed
    ap.arm()
    assert ap.mode == "GUIDED"
    ap.start_offboard()
    ap.operator_set_mode("LOITER")
    assert ap.telemetry().operator_took_over and not ap.in_control
    with pytest.raises(OperatorTookOver):
        ap.send_setpoint(SetpointEnu(0.0, position_m=[0.0, 0.0, 1.0]))
def test_fake_rejects_bad_input_and_unready_states():
    clock = SimClock(tick_s=0.01)
    ap = FakeAutopilot(clock)
    with pytest.raises(InvalidSetpoint):
        ap.send_setpoint(SetpointEnu(0.0, velocity_m_s=[1.0, float("nan"), 0.0]))
    with pytest.raises(NotReady):
        ap.takeoff(2.0)
    ap.position_valid = False
    with pytest.raises(NotReady):
        ap.wait_ready(0.1)
    assert ap.setpoints == [] and ap.commands == []
