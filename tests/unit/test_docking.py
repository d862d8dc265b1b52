"""Landing on the car, the pure logic (companion/docking.py) and its mission state (issue 12)."""

from __future__ import annotations

import math

import pytest

from companion import mission as ms
from companion.docking import (DockingConfig, DockingSession, Descent, cone_radius_m, descent_rate_m_s,
                               touched_down)
from companion.mission import MissionConfig, MissionState, SetpointKind, setpoint_kind, transition

CFG = DockingConfig(cone_r0_m=0.08, cone_k=0.3, descent_speed_m_s=0.5, final_speed_m_s=0.3, final_height_m=0.6,
                    push_m=0.3, outside_abort_s=2.0, target_age_abort_s=0.5)
S = MissionState
M = MissionConfig()


def test_the_cone_narrows_with_height_down_to_r0_at_the_roof():
    assert cone_radius_m(CFG, 0.0) == pytest.approx(0.08)
    assert cone_radius_m(CFG, 1.5) == pytest.approx(0.08 + 0.45)
    assert cone_radius_m(CFG, -0.2) == pytest.approx(0.08)  # pressed into the roof: the narrowest


def test_the_descent_is_slower_in_the_final_phase():
    assert descent_rate_m_s(CFG, 1.0) == 0.5
    assert descent_rate_m_s(CFG, 0.5) == 0.3


def _fly(descent, heights_errors, dt=0.1, t0=0.0, age=0.05):
    t, out = t0, []
    for h, e in heights_errors:
        t += dt
        out.append(descent.update(t, h, e, age))
    return out


def test_inside_the_cone_the_reference_comes_down_at_the_scheduled_rate_and_stops_below_the_roof():
    d = Descent(CFG, 0.0, 1.5)
    steps = _fly(d, [(1.5, 0.01)] * 10)
    assert steps[-1].height_ref_m == pytest.approx(1.5 - 0.5 * 1.0)
    assert all(s.inside and s.abort is None for s in steps)
    steps = _fly(d, [(0.0, 0.01)] * 100, t0=1.0)
    assert steps[-1].height_ref_m == pytest.approx(-CFG.push_m)


def test_outside_the_cone_the_reference_holds_and_never_goes_below_the_quad():
    d = Descent(CFG, 0.0, 1.0)
    _fly(d, [(1.0, 0.01)] * 5)  # down to 0.75
    held = _fly(d, [(0.9, 0.5)] * 5, t0=0.5)  # 0.5 m off at 0.9 m: cone 0.35 m
    assert all(not s.inside and s.abort is None for s in held)
    assert held[-1].height_ref_m == pytest.approx(0.9)  # up to the quad's height, not lower


def test_outside_the_cone_too_long_aborts_with_the_reason():
    d = Descent(CFG, 0.0, 1.0)
    steps = _fly(d, [(1.0, 1.0)] * 25)
    first_abort = next(i for i, s in enumerate(steps) if s.abort is not None)
    assert steps[first_abort].abort == "cone"
    assert (first_abort + 1) * 0.1 - 0.1 == pytest.approx(2.0)  # outside since the first step at 0.1 s


def test_back_inside_the_cone_resets_the_abort_timer():
    d = Descent(CFG, 0.0, 1.0)
    steps = _fly(d, ([(1.0, 1.0)] * 15 + [(1.0, 0.0)]) * 3)
    assert all(s.abort is None for s in steps)


def test_an_old_target_aborts_at_once():
    d = Descent(CFG, 0.0, 1.0)
    assert d.update(0.1, 1.0, 0.0, 0.6).abort == "target_age"
    assert Descent(CFG, 0.0, 1.0).update(0.1, 1.0, 0.0, math.inf).abort == "target_age"


def test_a_nan_error_is_outside_the_cone():
    assert not Descent(CFG, 0.0, 1.0).update(0.1, 1.0, math.nan, 0.0).inside


def test_touchdown_needs_the_autopilot_landed_the_roof_height_and_no_vertical_speed():
    assert touched_down(CFG, True, 0.02, 0.05)
    assert not touched_down(CFG, False, 0.02, 0.05)  # the land detector has not said so
    assert not touched_down(CFG, True, -1.5, 0.0)  # landed on the ground, not the roof
    assert not touched_down(CFG, True, 0.02, 0.6)
    assert not touched_down(CFG, True, math.nan, 0.0)


def test_the_session_retries_after_an_abort_and_gives_up_after_max_attempts():
    s = DockingSession(DockingConfig(max_attempts=2, retry_after_s=4.0))
    s.request(10.0)
    assert not s.should_start(9.0, True) and not s.should_start(10.0, False)
    assert s.should_start(10.0, True)
    s.start(10.0, 1.5)
    s.abort(12.0, "cone")
    assert not s.should_start(15.0, True) and s.should_start(16.0, True)
    s.start(16.0, 1.5)
    s.abort(18.0, "target_age")
    assert not s.wanted and not s.should_start(30.0, True)
    assert s.aborts == {"cone": 1, "target_age": 1} and s.status()["attempts"] == 2


def test_bad_docking_config_names_the_key():
    from companion.config import load_config
    from companion.errors import ConfigError

    with pytest.raises(ValueError, match="final_speed_m_s"):
        DockingConfig(final_speed_m_s=1.0, descent_speed_m_s=0.5).validate()
    with pytest.raises(ConfigError, match="docking.max_attempts"):
        load_config(None, ["docking.max_attempts=0"])


# --- the mission state


def test_docking_is_entered_from_chasing_only_and_streams_the_chase():
    assert transition(S.CHASING, ms.DockRequested(), M) is S.DOCKING
    for state in (S.AIRBORNE, S.COASTING, S.HOLDING, S.LANDING, S.ARMED):
        assert transition(state, ms.DockRequested(), M) is state
    assert setpoint_kind(S.DOCKING) is SetpointKind.CHASE


def test_an_aborted_descent_chases_again():
    assert transition(S.DOCKING, ms.DockAborted("cone"), M) is S.CHASING
    assert transition(S.CHASING, ms.DockAborted("cone"), M) is S.CHASING


def test_touchdown_on_the_roof_ends_docking_on_the_ground_armed_then_disarmed():
    assert transition(S.DOCKING, ms.Landed(), M) is S.ARMED
    assert transition(S.DOCKING, ms.Disarmed(), M) is S.CONNECTED


def test_docking_joins_the_loss_ladder_the_safety_net_and_yields_to_the_operator():
    assert transition(S.DOCKING, ms.Tick(M.coast_s + 0.1, 3.0), M) is S.COASTING
    assert transition(S.DOCKING, ms.Tick(0.1, 3.0), M) is S.DOCKING
    assert transition(S.DOCKING, ms.SetpointsRejected(), M) is S.SAFE_HOLD
    assert transition(S.DOCKING, ms.OperatorTookOver(), M) is S.FAILSAFE
    assert transition(S.DOCKING, ms.HoldRequested(), M) is S.AIRBORNE
    assert transition(S.DOCKING, ms.LandRequested(), M) is S.LANDING


def test_mission_end_must_be_known():
    from companion.config import load_config
    from companion.errors import ConfigError

    with pytest.raises(ConfigError, match="mission.end"):
        load_config(None, ["mission.end=dock"])
    assert load_config(None, ["mission.end=land-on-car"]).mission.end == "land-on-car"


def test_on_the_roof_the_press_setpoint_is_where_the_quad_is_at_the_car_velocity_pressed_down():
    from companion.docking import on_roof, press_setpoint

    assert on_roof(CFG, 0.02, 0.05) and not on_roof(CFG, 0.3, 0.0) and not on_roof(CFG, 0.02, 0.4)
    p, v = press_setpoint(CFG, (10.0, 5.0), (2.0, -1.0), 0.1)
    assert p == pytest.approx([10.2, 4.9, CFG.roof_height_m - CFG.push_m])
    assert v == pytest.approx([2.0, -1.0, -CFG.final_speed_m_s])


def test_a_quad_still_flying_a_few_centimetres_above_the_roof_gets_no_press_but_touchdown_keeps_its_tolerance():
    # ArduPilot circle 2 m/s rc-lab seed 1: the estimate read 0.097 m above the roof at 0.22 m/s
    # down (truth: 0.09 m, still flying); the press (0.3 m inside the roof) made GUIDED dive.
    from companion.docking import on_roof, touched_down

    # With the height alone (0.04 m) it still came 0.027 m up at 0.18 m/s down: 0.35 m/s at contact.
    assert not on_roof(CFG, 0.097, -0.22) and not on_roof(CFG, 0.027, -0.18)
    assert not on_roof(CFG, 0.05, -0.05)
    assert on_roof(CFG, 0.03, -0.08) and on_roof(CFG, -0.02, 0.0)
    assert touched_down(CFG, True, 0.08, 0.1) and not touched_down(CFG, False, 0.0, 0.0)
