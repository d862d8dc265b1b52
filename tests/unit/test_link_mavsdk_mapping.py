"""MAVSDK adapter pieces that need no vehicle: URL mapping, error mapping, input checks."""

import math

import pytest
from mavsdk.asyncio.plugins.action import ActionError, ActionResult
from mavsdk.asyncio.plugins.offboard import OffboardError, OffboardResult

from companion.clock import SimClock
from link.config import LinkConfig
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
            ap.send_setpoint(position_enu_m=[0.0, math.nan, 1.0])
        with pytest.raises(InvalidSetpoint, match="yaw rate"):
            ap.send_setpoint(velocity_enu_m_s=[0.0, 0.0, 0.0], yaw_rate_rad_s=0.1)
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
