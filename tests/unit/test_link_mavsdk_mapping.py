"""MAVSDK adapter pieces that need no vehicle: URL mapping, error mapping, input checks."""

import math

import pytest

from mavsdk.asyncio.plugins.action import ActionError, ActionResult
from mavsdk.asyncio.plugins.offboard import OffboardError, OffboardResult

from companion.clock import SimClock
from companion.config import ConfigKeyError, check
from link.config import LinkConfig
from link.ports import SetpointEnu
from link.mavsdk_autopilot import MavsdkAutopilot, _map_error
from link.ports import (
    CommandDenied,
    CommandFailed,
    CommandTimeout,
    CommandUnsupported,
    InvalidSetpoint,
    LinkConfigError,
    NotReady,
)


@pytest.mark.parametrize("exc,error", [
    (ActionError(ActionResult.COMMAND_DENIED, "arm"), CommandDenied),
    (ActionError(ActionResult.UNSUPPORTED, "arm"), CommandUnsupported),
    (ActionError(ActionResult.FAILED, "arm"), CommandFailed),
    (ActionError(ActionResult.TIMEOUT, "arm"), CommandTimeout),
    (ActionError(ActionResult.NO_SYSTEM, "arm"), NotReady),
    (OffboardError(OffboardResult.NO_SETPOINT_SET, "start"), NotReady),
    (OffboardError(OffboardResult.COMMAND_DENIED, "start"), CommandDenied),
])
def test_mavsdk_results_map_to_our_typed_errors(exc, error):
    mapped = _map_error(exc, "what")
    assert type(mapped) is error


def test_mavsdk_adapter_checks_input_before_touching_the_vehicle():
    ap = MavsdkAutopilot(LinkConfig(connect="udpin:127.0.0.1:14999"), SimClock())
    try:
        with pytest.raises(InvalidSetpoint):
            ap.send_setpoint(SetpointEnu(0.0, position_m=[0.0, math.nan, 1.0]))
        with pytest.raises(InvalidSetpoint, match="yaw rate"):
            ap.send_setpoint(SetpointEnu(0.0, velocity_m_s=[0.0, 0.0, 0.0], yaw_rate_rad_s=0.1))
        with pytest.raises(InvalidSetpoint):
            ap.takeoff(math.inf)
        with pytest.raises(NotReady):
            ap.arm()
        assert not ap.telemetry().connected
    finally:
        ap.close()


def test_mavsdk_adapter_refuses_ardupilot_and_pipes():
    with pytest.raises(LinkConfigError, match="PX4 only"):
        MavsdkAutopilot(LinkConfig(connect="udpin:127.0.0.1:14999", autopilot="ardupilot"), SimClock())
    with pytest.raises(LinkConfigError, match="MAVSDK cannot open"):
        MavsdkAutopilot(LinkConfig(connect="pipe:x"), SimClock())


def test_link_api_is_a_choice_and_mavsdk_needs_px4_and_the_car_on_its_own_link():
    assert LinkConfig().api == "pymavlink"
    with pytest.raises(ConfigKeyError, match="link.api: expected one of"):
        check(LinkConfig(api="dronekit"), "link")  # type: ignore[arg-type]
    with pytest.raises(ConfigKeyError, match="PX4 only"):
        check(LinkConfig(api="mavsdk", autopilot="ardupilot", target="udpin:127.0.0.1:14541"), "link")
    for target in ("", "udpin:0.0.0.0:14540"):  # no car link, or the autopilot's own
        with pytest.raises(ConfigKeyError, match="link.target"):
            check(LinkConfig(api="mavsdk", connect="udpin:0.0.0.0:14540", target=target), "link")
    cfg = check(LinkConfig(api="mavsdk", autopilot="px4", target="udpin:0.0.0.0:14541"), "link")
    assert not cfg.car_on_autopilot_link


def _in_control(ap, clock):
    """The adapter as after start_offboard, without a vehicle: OFFBOARD not yet reported."""
    from mavsdk.asyncio.plugins.telemetry import FlightMode

    ap.in_control, ap.operator_took_over, ap.takeover_cause, ap._offboard_seen = True, False, "", False
    ap._t_offboard_start_s = clock.now()
    return FlightMode


def test_mavsdk_mode_lag_after_offboard_start_is_no_takeover_and_a_change_later_is():
    clock = SimClock()
    ap = MavsdkAutopilot(LinkConfig(connect="udpin:127.0.0.1:14999"), clock)
    try:
        FlightMode = _in_control(ap, clock)
        ap._on_mode(FlightMode.HOLD, clock.now())  # the old mode, reported once more after offboard.start()
        assert ap.in_control and not ap.telemetry().operator_took_over
        ap._on_mode(FlightMode.OFFBOARD, clock.now())
        clock.sleep(1.0)
        ap._on_mode(FlightMode.POSCTL, clock.now())  # RC switch: the operator
        tel = ap.telemetry()
        assert not tel.in_control and tel.operator_took_over and tel.takeover_cause == "operator"
        # OFFBOARD never reported: a mode change MODE_STREAM_LAG_S after the start is a takeover too.
        _in_control(ap, clock)
        clock.sleep(2.5)
        ap._on_mode(FlightMode.HOLD, clock.now())
        assert ap.telemetry().operator_took_over
    finally:
        ap.close()


@pytest.mark.parametrize("text, text_first, cause", [
    ("Failsafe activated: offboard signal lost", True, "offboard_loss"),
    ("Failsafe activated: offboard signal lost", False, "offboard_loss"),  # the text after the mode change
    ("Failsafe: battery low", True, "offboard_loss"),  # no setpoint for > 0.5 s before it: offboard loss too
    ("Navigation: takeoff", True, "operator"),  # not a failsafe text
])
def test_mavsdk_takeover_cause_follows_the_failsafe_text_rule(text, text_first, cause):
    clock = SimClock()
    ap = MavsdkAutopilot(LinkConfig(connect="udpin:127.0.0.1:14999"), clock)
    try:
        FlightMode = _in_control(ap, clock)
        ap._on_mode(FlightMode.OFFBOARD, clock.now())
        clock.sleep(1.0)
        if text_first:
            ap._on_text(text, clock.now())
        ap._on_mode(FlightMode.LAND, clock.now())
        if not text_first:
            clock.sleep(0.5)
            ap._on_text(text, clock.now())
        assert ap.telemetry().takeover_cause == cause
    finally:
        ap.close()


def test_mavsdk_battery_failsafe_while_setpoints_stream_is_the_autopilots_failsafe():
    clock = SimClock()
    ap = MavsdkAutopilot(LinkConfig(connect="udpin:127.0.0.1:14999"), clock)
    try:
        FlightMode = _in_control(ap, clock)
        ap._on_mode(FlightMode.OFFBOARD, clock.now())
        ap._t_setpoint_s = clock.now()  # a setpoint just went out
        ap._on_text("Failsafe: battery low", clock.now())
        ap._on_mode(FlightMode.RETURN_TO_LAUNCH, clock.now())
        assert ap.telemetry().takeover_cause == "autopilot_failsafe"
    finally:
        ap.close()
