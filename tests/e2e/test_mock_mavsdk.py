"""Acceptance: MAVSDK (mavsdk==4.1.0, native, no server) flies `chase mock` in the PX4 flavour.

Connect, health all ok, arm, takeoff, offboard ``set_position_velocity_ned`` square, land
(issue 3, "What MAVSDK needs"). MAVSDK runs as a companion (system 1, component 195), so the
mock must not filter by system id alone. Every await has a timeout.
"""

from __future__ import annotations

import asyncio
import math

import pytest

from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
from mavsdk.asyncio.plugins.action import ActionAsync
from mavsdk.asyncio.plugins.offboard import OffboardAsync, PositionNedYaw, VelocityNedYaw
from mavsdk.asyncio.plugins.telemetry import FlightMode, TelemetryAsync

from support import free_udp_port

pytestmark = pytest.mark.e2e

ALT_M = 2.5  # PX4's MIS_TAKEOFF_ALT: MAVSDK's takeoff sends all-NaN parameters
SPEEDUP = 3.0  # simulated seconds per wall second


async def _until(probe, timeout_s: float, what: str, period_s: float = 0.1):
    loop = asyncio.get_running_loop()
    end = loop.time() + timeout_s
    while loop.time() < end:
        value = await probe()
        if value:
            return value
        await asyncio.sleep(period_s)
    raise AssertionError(f"timed out after {timeout_s} s waiting for {what}")


async def _vehicle(mavsdk, timeout_s: float = 10.0):
    """The mock's vehicle (sysid 1): the car beacon on the same link (sysid 2, compid 1) is an
    "autopilot" to MAVSDK too, and may be heard first (MAVSDK's first_autopilot would take it)."""
    loop = asyncio.get_running_loop()
    end = loop.time() + timeout_s
    while loop.time() < end:
        for system in await mavsdk.get_systems():
            if await system.has_autopilot() and await system.get_system_id() == 1:
                return system
        await asyncio.sleep(0.05)
    return None


async def _fly(port: int) -> dict:
    config = Configuration.create_with_component_type(ComponentType.COMPANION_COMPUTER)
    async with Mavsdk(config) as mavsdk:
        await mavsdk.add_any_connection(f"udpin://127.0.0.1:{port}")
        system = await _vehicle(mavsdk)
        assert system is not None, "no autopilot discovered"
        action, offboard, telemetry = ActionAsync(system), OffboardAsync(system), TelemetryAsync(system)
        await _until(telemetry.health_all_ok, 10.0, "health all ok")

        async def armable():
            # MAVSDK updates is_armable only when a HEARTBEAT arrives, after health_all_ok.
            return (await telemetry.health()).is_armable

        await _until(armable, 5.0, "armable")
        health = await telemetry.health()
        assert health.is_global_position_ok and health.is_home_position_ok and health.is_local_position_ok

        await action.arm()
        await _until(telemetry.armed, 5.0, "armed")
        await action.takeoff()

        async def at_altitude():
            pv = await telemetry.position_velocity_ned()
            return abs(pv.position.down_m + ALT_M) < 0.25 and abs(pv.velocity.down_m_s) < 0.2

        await _until(at_altitude, 15.0, "takeoff altitude")
        await _until(telemetry.in_air, 2.0, "in air")

        start = (await telemetry.position_velocity_ned()).position
        await offboard.set_position_velocity_ned(PositionNedYaw(start.north_m, start.east_m, -ALT_M, 0.0),
                                                 VelocityNedYaw(0.0, 0.0, 0.0, 0.0))
        await offboard.start()

        async def mode_is(mode):
            async def probe():
                return (await telemetry.flight_mode()) == mode
            return probe

        await _until(await mode_is(FlightMode.OFFBOARD), 3.0, "OFFBOARD")
        errors = []
        prev = (start.north_m, start.east_m)
        for dn, de in ((2.0, 0.0), (2.0, 2.0), (0.0, 2.0), (0.0, 0.0)):
            corner = (start.north_m + dn, start.east_m + de)
            # Move the setpoint along the edge at 1 m/s with the matching velocity feed-forward.
            steps = 40
            vn, ve = (corner[0] - prev[0]) / 2.0, (corner[1] - prev[1]) / 2.0
            for k in range(1, steps + 1):
                s = k / steps
                await offboard.set_position_velocity_ned(
                    PositionNedYaw(prev[0] + s * (corner[0] - prev[0]), prev[1] + s * (corner[1] - prev[1]),
                                   -ALT_M, 0.0),
                    VelocityNedYaw(vn if k < steps else 0.0, ve if k < steps else 0.0, 0.0, 0.0))
                await asyncio.sleep(0.05 / SPEEDUP)  # 2 s of simulated time per edge

            async def near(corner=corner):
                pv = await telemetry.position_velocity_ned()
                d = math.dist((pv.position.north_m, pv.position.east_m, pv.position.down_m),
                              (corner[0], corner[1], -ALT_M))
                return d if d < 0.2 and math.hypot(pv.velocity.north_m_s, pv.velocity.east_m_s) < 0.2 else None

            errors.append(await _until(near, 6.0, f"corner {corner}", period_s=0.05))
            prev = corner
        await offboard.stop()
        await _until(await mode_is(FlightMode.HOLD), 3.0, "HOLD after offboard stop")
        await action.land()

        async def disarmed():
            return not await telemetry.armed()

        await _until(disarmed, 20.0, "auto-disarm after landing")
        in_air = await telemetry.in_air()
        return {"errors": errors, "in_air": in_air}


def test_mavsdk_connects_arms_takes_off_flies_an_offboard_square_and_lands(start_mock):
    port = free_udp_port()  # MAVSDK binds the port itself: one the OS says is free right now
    # Faster than real time keeps the suite short; MAVSDK's 20 Hz re-sends are still ~7 Hz simulated.
    start_mock(port, "--speedup", str(SPEEDUP), autopilot="px4")
    result = asyncio.run(asyncio.wait_for(_fly(port), timeout=45.0))
    assert max(result["errors"]) < 0.2
    assert result["in_air"] is False


async def _fly_ardupilot(port: int) -> dict:
    config = Configuration.create_with_component_type(ComponentType.COMPANION_COMPUTER)
    async with Mavsdk(config) as mavsdk:
        await mavsdk.add_any_connection(f"udpin://127.0.0.1:{port}")
        system = await _vehicle(mavsdk)
        assert system is not None, "no autopilot discovered"
        action, offboard, telemetry = ActionAsync(system), OffboardAsync(system), TelemetryAsync(system)

        async def armable():
            return (await telemetry.health()).is_armable

        await _until(armable, 10.0, "armable")
        await action.set_takeoff_altitude(2.0)
        await action.arm()
        await action.takeoff()  # MAVSDK switches ArduPilot to GUIDED, then NAV_TAKEOFF

        async def at(n, e, d):
            async def probe():
                pv = await telemetry.position_velocity_ned()
                return math.dist((pv.position.north_m, pv.position.east_m, pv.position.down_m), (n, e, d)) < 0.2
            return probe

        await _until(await at(0.0, 0.0, -2.0), 15.0, "takeoff to 2 m")
        await offboard.set_position_velocity_ned(PositionNedYaw(1.5, 0.0, -2.0, 0.0), VelocityNedYaw(0, 0, 0, 0))
        await offboard.start()
        mode_offboard = await telemetry.flight_mode()
        await _until(await at(1.5, 0.0, -2.0), 10.0, "offboard target")
        await offboard.stop()  # MAVSDK switches ArduPilot to BRAKE
        await asyncio.sleep(1.0 / SPEEDUP)
        mode_stopped = await telemetry.flight_mode()
        await action.land()

        async def disarmed():
            return not await telemetry.armed()

        await _until(disarmed, 20.0, "disarm at touchdown")
        return {"offboard": mode_offboard, "stopped": mode_stopped}


def test_mavsdk_flies_the_ardupilot_flavour_through_guided_and_brake(start_mock):
    port = free_udp_port()  # MAVSDK binds the port itself: one the OS says is free right now
    start_mock(port, "--speedup", str(SPEEDUP), autopilot="ardupilot")
    result = asyncio.run(asyncio.wait_for(_fly_ardupilot(port), timeout=40.0))
    # MAVSDK reports ArduPilot GUIDED as OFFBOARD and BRAKE as HOLD.
    assert result["offboard"] == FlightMode.OFFBOARD
    assert result["stopped"] == FlightMode.HOLD
