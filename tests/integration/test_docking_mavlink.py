"""Landing on the moving car over MAVLink lock-step (issue 12): the whole companion (App, loop,
planner, setpoint gate, `chase land-on-car` as the control socket calls it) against sitl_mock with
a roof platform on the car; the verdict comes from the mock's contact model, not the companion."""

from __future__ import annotations

import pytest

from companion.config import ChaseConfig
from companion.docking_sim import TOUCHDOWN_BOUNDS, fly_land_on_car, landing_config
from sitl_mock.docking import RoofPlatform
from sitl_mock.scenarios import circle_scenario


@pytest.mark.timeout(600)
def test_land_on_car_on_the_1_m_s_circle_touches_down_inside_the_bounds_and_disarms_on_the_roof():
    platform = RoofPlatform()
    result = fly_land_on_car(landing_config(ChaseConfig(), platform), circle_scenario(1.0), seed=0,
                             platform=platform, request_after_s=6.0)
    assert result.outcome == "landed", (result.outcome, [e.describe() for e in result.run.docking_events])
    assert result.success
    assert result.offset_m <= TOUCHDOWN_BOUNDS["offset_m"]
    assert result.vz_m_s <= TOUCHDOWN_BOUNDS["vz_m_s"]
    assert result.vxy_rel_m_s <= TOUCHDOWN_BOUNDS["vxy_rel_m_s"]
    assert result.aborts == {} and result.attempts == 1
    # The companion disarmed (mission connected) and the quad stayed on the roof 2 s after.
    assert result.final_state == "connected"
    assert [e.kind for e in result.run.docking_events] == ["attach"]
    # It came down in docking, not in a LAND mode: the mission went chasing -> docking -> armed.
    missions = [r["mission"] for r in result.run.rows]
    assert "docking" in missions and "landing" not in missions


@pytest.mark.timeout(600)
def test_ardupilot_in_the_stock_world_lands_on_the_1_m_s_circle_and_disarms_on_the_roof():
    # Issue 12: ArduPilot's flavour in the stock world (the default) had never reached the chase.
    platform = RoofPlatform()
    result = fly_land_on_car(landing_config(ChaseConfig(), platform), circle_scenario(1.0), seed=0,
                             autopilot="ardupilot", world="stock", platform=platform, request_after_s=4.0)
    assert result.outcome == "landed", (result.outcome, [e.describe() for e in result.run.docking_events])
    assert result.offset_m <= TOUCHDOWN_BOUNDS["offset_m"] and result.vz_m_s <= TOUCHDOWN_BOUNDS["vz_m_s"]
    assert result.vxy_rel_m_s <= TOUCHDOWN_BOUNDS["vxy_rel_m_s"]
    assert result.final_state == "connected" and not result.autopilot_failsafe


@pytest.mark.timeout(600)
def test_ardupilot_on_the_2_m_s_circle_under_rc_lab_touches_down_at_the_final_speed_not_diving():
    # Issue 12: the r = 2 m circle at 2 m/s was ArduPilot's failing cell. Seed 1 under rc-lab came
    # down at 0.49 m/s: the press setpoint (0.3 m inside the roof) was sent while the quad was
    # still flying 0.1 m above it at 0.22 m/s (the touchdown's 0.1 m / 0.25 m/s tolerance), and
    # GUIDED's vertical loop dived at that 0.4 m error. With the press only on the roof
    # (docking.press_height_m, press_speed_m_s) the contact is at the final speed (0.23 m/s).
    platform = RoofPlatform()
    result = fly_land_on_car(landing_config(ChaseConfig(), platform), circle_scenario(2.0, 2.0), seed=1,
                             autopilot="ardupilot", world="stock", faults="rc-lab", platform=platform)
    assert result.outcome == "landed", (result.outcome, [e.describe() for e in result.run.docking_events])
    assert result.offset_m <= TOUCHDOWN_BOUNDS["offset_m"]
    assert result.vz_m_s <= ChaseConfig().docking.final_speed_m_s + 0.1, result.vz_m_s
    assert result.final_state == "connected" and not result.autopilot_failsafe
