"""The MAVSDK adapter's connection-string mapping and parameter read (its flight is in test_autopilot_contract.py)."""

import pytest

from companion.clock import RealClock
from link.config import LinkConfig
from link.mavsdk_autopilot import MavsdkAutopilot, mavsdk_url
from link.ports import LinkConfigError

from support import free_udp_port

pytestmark = pytest.mark.e2e


@pytest.mark.cpu_only
def test_connection_strings_become_mavsdk_urls():
    assert mavsdk_url("udpin:0.0.0.0:14540") == "udpin://0.0.0.0:14540"
    assert mavsdk_url("udp://:14540") == "udpin://0.0.0.0:14540"
    assert mavsdk_url("tcp:127.0.0.1:5760") == "tcpout://127.0.0.1:5760"
    assert mavsdk_url("/dev/ttyAMA0:921600") == "serial:///dev/ttyAMA0:921600"
    with pytest.raises(LinkConfigError):
        mavsdk_url("pipe:x")


# The MAVSDK adapter's flight against `chase mock` is in test_autopilot_contract.py, with every other adapter.


def test_mavsdk_adapter_reads_the_mocks_parameters(start_mock):
    # `chase mock --param` sets what the param server serves; MAVSDK's param plugin reads it (issue 9).
    port = free_udp_port()
    mock = start_mock(port, "--duration", "60", "--param", "MPC_XY_VEL_MAX=5")
    clock = RealClock()
    ap = MavsdkAutopilot(LinkConfig(connect=f"udpin:127.0.0.1:{port}", command_timeout_s=2.0, command_retries=1), clock)
    try:
        ap.wait_ready(timeout_s=20.0)
        res = ap.read_params(["MPC_XY_VEL_MAX", "MPC_TILTMAX_AIR", "NO_SUCH_PARAM"], timeout_s=15.0)
        assert res.values["MPC_XY_VEL_MAX"] == 5.0 and res.values["MPC_TILTMAX_AIR"] == 45.0
        assert res.missing == ("NO_SUCH_PARAM",)
    finally:
        ap.close()
        assert mock.proc.poll() is None, mock.stderr_text()
