"""The MAVSDK adapter's connection-string mapping (its flight is in test_autopilot_contract.py)."""

import pytest

from link.mavsdk_autopilot import mavsdk_url
from link.ports import LinkConfigError

pytestmark = pytest.mark.e2e


def test_connection_strings_become_mavsdk_urls():
    assert mavsdk_url("udpin:0.0.0.0:14540") == "udpin://0.0.0.0:14540"
    assert mavsdk_url("udp://:14540") == "udpin://0.0.0.0:14540"
    assert mavsdk_url("tcp:127.0.0.1:5760") == "tcpout://127.0.0.1:5760"
    assert mavsdk_url("/dev/ttyAMA0:921600") == "serial:///dev/ttyAMA0:921600"
    with pytest.raises(LinkConfigError):
        mavsdk_url("pipe:x")


# The MAVSDK adapter's flight against `chase mock` is in test_autopilot_contract.py, with every other adapter.
