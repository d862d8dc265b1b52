"""One contract every `Autopilot` adapter keeps (issue 10): the companion may swap them blindly.

The same checks run on each adapter: the in-process fake, the simulator's in-process adapter
(`companion.sim_ports.SimAutopilot`, both flavours), the pymavlink adapter against
sitl_mock over UDP loopback in lock-step (PX4 and ArduPilot flavours) and the MAVSDK adapter
against a `chase mock` process in real time (PX4 only; marked e2e). The flight: input checks
before anything, ready, arm, take-off to the asked height, take control holding a given point,
fly a setpoint, refuse a bad one without moving, land.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Callable

import numpy as np
import pytest

from companion.clock import RealClock, SimClock
from link.config import LinkConfig
from link.ports import Autopilot, Flavour, InvalidSetpoint, SetpointEnu

from support import QUICK_FLIGHT, free_udp_port


@dataclass
class Rig:
    """An adapter, its clock, and how long the vehicle may take (simulated or real seconds)."""

    name: str
    ap: Any
    clock: Any
    flavour: Flavour
    step_s: float = 0.02

    def until(self, predicate: Callable[[], bool], timeout_s: float, what: str) -> None:
        end = self.clock.now() + timeout_s
        while not predicate():
            assert self.clock.now() < end, f"{self.name}: {what} not reached in {timeout_s} s"
            self.clock.sleep(self.step_s)
            self.ap.poll()

    def stream(self, seconds: float, **fields: Any) -> None:
        end = self.clock.now() + seconds
        while self.clock.now() < end:
            self.ap.send_setpoint(SetpointEnu(self.clock.now(), **fields))
            self.clock.sleep(self.step_s)
            self.ap.poll()


def _fake_rig() -> tuple[Rig, Callable[[], None]]:
    from link.fake_autopilot import FakeAutopilot

    clock = SimClock(tick_s=0.01)
    ap = FakeAutopilot(clock)
    return Rig("fake", ap, clock, Flavour.PX4), ap.close


def _mavlink_rig(flavour: str) -> tuple[Rig, Callable[[], None]]:
    from link.connection import MavlinkConnection
    from link.mavlink_autopilot import MavlinkAutopilot
    from sitl_mock.scenarios import make_scenario
    from sitl_mock.world import MockWorld

    port = free_udp_port()
    clock = SimClock(tick_s=0.005)
    cfg = LinkConfig(connect=f"udpin:127.0.0.1:{port}", command_timeout_s=0.5, command_retries=2)
    conn = MavlinkConnection(cfg.connect, clock, sysid=1, compid=cfg.own_compid, unix_time_s=1.7e9)
    world = MockWorld(autopilot=flavour, scenario=make_scenario("circle", seed=1), seed=1,
                      vehicle_endpoint=f"udpout:127.0.0.1:{port}")
    clock.add_ticker(world.step_to)
    ap = MavlinkAutopilot(cfg, clock, connection=conn)

    def close() -> None:
        ap.close()
        world.close()

    return Rig(f"pymavlink-{flavour}", ap, clock, Flavour(flavour)), close


def _sim_rig(flavour: str) -> tuple[Rig, Callable[[], None]]:
    from companion.sim_ports import SimAutopilot
    from sitl_mock.scenarios import make_scenario
    from sitl_mock.world import MockWorld

    clock = SimClock(tick_s=0.005)
    world = MockWorld(autopilot=flavour, scenario=make_scenario("circle", seed=1), seed=1,
                      vehicle_endpoint=f"pipe:contract-{flavour}")  # its MAVLink side never runs
    ap = SimAutopilot(clock, world, Flavour(flavour))
    clock.add_ticker(ap.step_to)
    return Rig(f"sim-{flavour}", ap, clock, Flavour(flavour)), world.close


def _mavsdk_rig(start_mock) -> tuple[Rig, Callable[[], None]]:
    from link.mavsdk_autopilot import MavsdkAutopilot

    port = free_udp_port()
    mock = start_mock(port, "--duration", "90", *QUICK_FLIGHT["px4"])
    clock = RealClock()
    ap = MavsdkAutopilot(LinkConfig(connect=f"udpin:127.0.0.1:{port}", command_timeout_s=2.0, command_retries=1),
                         clock)

    def close() -> None:
        ap.close()
        assert mock.proc.poll() is None, mock.stderr_text()

    return Rig("mavsdk-px4", ap, clock, Flavour.PX4, step_s=0.05), close


ADAPTERS = [
    "fake",
    "pymavlink-px4",
    "pymavlink-ardupilot",
    "sim-px4",
    "sim-ardupilot",
    "mavsdk-px4",
]
# Only the MAVSDK adapter flies in real time (a `chase mock` process); the others run on a SimClock,
# in process or in lock-step, and need no e2e lane (tests/conftest.py).
_REAL_TIME = {"mavsdk-px4"}


@pytest.fixture(params=[a if a in _REAL_TIME else pytest.param(a, marks=pytest.mark.cpu_only) for a in ADAPTERS])
def rig(request):
    if request.param == "fake":
        made = _fake_rig()
    elif request.param.startswith("pymavlink-"):
        made = _mavlink_rig(request.param.removeprefix("pymavlink-"))
    elif request.param.startswith("sim-"):
        made = _sim_rig(request.param.removeprefix("sim-"))
    else:
        made = _mavsdk_rig(request.getfixturevalue("start_mock"))
    r, close = made
    try:
        yield r
    finally:
        close()


BAD_SETPOINTS = [
    SetpointEnu(0.0, position_m=np.array([math.nan, 0.0, 2.0])),
    SetpointEnu(0.0, velocity_m_s=np.array([0.0, math.inf, 0.0])),
    SetpointEnu(0.0, position_m=np.array([0.0, 0.0])),  # not 3 numbers
    SetpointEnu(0.0),  # no field at all
]


def test_every_adapter_flies_the_same_contract(rig):
    ap = rig.ap
    assert isinstance(ap, Autopilot)
    for bad in BAD_SETPOINTS:  # input checks come before any state: refused even unconnected
        with pytest.raises(InvalidSetpoint):
            ap.send_setpoint(bad)
    with pytest.raises(InvalidSetpoint):
        ap.takeoff(math.nan)

    ap.wait_ready(timeout_s=20.0)
    assert ap.telemetry().flavour is rig.flavour
    tel = ap.telemetry()
    assert np.all(np.isfinite(tel.position_enu_m)) and abs(tel.position_enu_m[2]) < 0.3  # on the ground, ENU

    ap.arm()
    rig.until(lambda: ap.armed, 5.0, "armed")
    ap.takeoff(2.0)
    rig.until(lambda: ap.telemetry().position_enu_m[2] > 1.7, 20.0, "take-off height (ENU z up)")

    here = ap.telemetry().position_enu_m.copy()
    ap.start_offboard(hold_position_enu_m=here)
    assert ap.telemetry().in_control
    target = here + np.array([1.0, -0.5, 0.5])
    # Inside 0.4 m for good after 1.3-1.4 s (PX4) and 2.7-2.8 s (ArduPilot) of the stream, in
    # process and over MAVLink in lock-step (seed 1); 4 s leaves both a margin (was 6 s).
    rig.stream(4.0, position_m=target, velocity_m_s=np.zeros(3))
    tel = ap.telemetry()
    assert np.linalg.norm(tel.position_enu_m - target) < 0.4, f"{rig.name} flew to {tel.position_enu_m}"
    assert not tel.operator_took_over

    for bad in BAD_SETPOINTS:  # in control too: refused, and the vehicle keeps holding the target
        with pytest.raises(InvalidSetpoint):
            ap.send_setpoint(bad)
    rig.stream(1.0, position_m=target)
    assert np.linalg.norm(ap.telemetry().position_enu_m - target) < 0.4

    ap.land()
    rig.until(lambda: ap.telemetry().position_enu_m[2] < 0.3, 30.0, "landed")


def test_the_mavsdk_adapter_points_the_mock_gimbal_at_the_commanded_angles(start_mock):
    # The pymavlink adapter's gimbal contract (link.gimbal) through MAVSDK's gimbal plugin (issue 12):
    # take control, set_angles in YAW_LOCK streamed; the mock's gimbal device reports the angles back
    # in GIMBAL_DEVICE_ATTITUDE_STATUS, read here through MAVSDK's own gimbal telemetry.
    import asyncio

    from link.gimbal import InvalidGimbalCommand
    from link.ports import NotReady

    r, close = _mavsdk_rig(start_mock)
    try:
        ap = r.ap
        with pytest.raises(NotReady):
            ap.send_gimbal_pitchyaw(-0.3, 0.5)  # before the autopilot is found
        ap.wait_ready(timeout_s=20.0)
        for bad in ((math.nan, 0.0), (0.0, math.inf), (math.radians(120.0), 0.0)):
            with pytest.raises(InvalidGimbalCommand):
                ap.send_gimbal_pitchyaw(*bad)
        pitch_deg, yaw_enu_deg = -20.0, 30.0  # ENU 30 deg from East = NED heading 60 deg
        end = r.clock.now() + 1.0
        while r.clock.now() < end:
            ap.send_gimbal_pitchyaw(math.radians(pitch_deg), math.radians(yaw_enu_deg))
            r.clock.sleep(0.05)
            ap.poll()

        async def attitude():
            for _ in range(80):  # the mock announces its gimbal every 5 s (GIMBAL_MANAGER_INFORMATION)
                if (await ap._gimbal.gimbal_list()).gimbals:
                    return await ap._gimbal.get_attitude(1)
                await asyncio.sleep(0.1)
            return None

        att = asyncio.run_coroutine_threadsafe(attitude(), ap._loop).result(timeout=15.0)
        assert att is not None, "MAVSDK never listed the mock's gimbal"
        assert att.euler_angle_north.pitch_deg == pytest.approx(pitch_deg, abs=1.0)
        assert att.euler_angle_north.yaw_deg == pytest.approx(90.0 - yaw_enu_deg, abs=1.0)
    finally:
        close()
