"""The MAVSDK adapter against `chase mock` run as a process, in real time (UDP loopback)."""

import numpy as np
import pytest

from companion.clock import RealClock
from link.config import LinkConfig
from link.mavsdk_autopilot import MavsdkAutopilot, mavsdk_url
from link.ports import LinkConfigError, SetpointEnu

from support import free_udp_port

pytestmark = pytest.mark.e2e


def test_connection_strings_become_mavsdk_urls():
    assert mavsdk_url("udpin:0.0.0.0:14540") == "udpin://0.0.0.0:14540"
    assert mavsdk_url("udp://:14540") == "udpin://0.0.0.0:14540"
    assert mavsdk_url("tcp:127.0.0.1:5760") == "tcpout://127.0.0.1:5760"
    assert mavsdk_url("/dev/ttyAMA0:921600") == "serial:///dev/ttyAMA0:921600"
    with pytest.raises(LinkConfigError):
        mavsdk_url("pipe:x")


def _until(clock, predicate, timeout_s):
    end = clock.now() + timeout_s
    while not predicate():
        assert clock.now() < end, "condition not reached in time"
        clock.sleep(0.05)


def test_mavsdk_adapter_flies_the_mock_px4(start_mock):
    port = free_udp_port()
    mock = start_mock(port, "--duration", "90")
    clock = RealClock()
    ap = MavsdkAutopilot(LinkConfig(connect=f"udpin:127.0.0.1:{port}", command_timeout_s=2.0, command_retries=1), clock)
    try:
        ap.wait_ready(timeout_s=20.0)
        ap.arm()
        _until(clock, lambda: ap.armed, 5.0)
        ap.takeoff(2.0)
        _until(clock, lambda: ap.telemetry().position_enu_m[2] > 1.7, 15.0)
        ap.start_offboard()
        assert ap.telemetry().in_control
        target = np.array([1.0, 0.5, 2.5])
        end = clock.now() + 5.0
        while clock.now() < end:
            ap.send_setpoint(SetpointEnu(0.0, position_m=target, velocity_m_s=np.zeros(3)))
            clock.sleep(0.05)
        tel = ap.telemetry()
        assert tel.mode == "OFFBOARD" and not tel.operator_took_over
        assert np.linalg.norm(tel.position_enu_m - target) < 0.4
        ap.land()
        _until(clock, lambda: ap.telemetry().position_enu_m[2] < 0.3, 15.0)
    finally:
        ap.close()
        assert mock.proc.poll() is None, mock.stderr_text()
