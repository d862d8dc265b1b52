"""The fault matrix of docs/RELIABILITY.md, one case per fault (issue 8, "Faults and fuzzing").

Each case flies the real companion against MockWorld in lock-step (`companion.soak.fly_case`):
hovering, chasing the circle, then the case's seeded faults. Every case must end without a
crash, with the mock's setpoint audit clean (finite, inside the fence and altitude band, speed,
acceleration and step bounded), no setpoint gap over the bound while the companion means to
stream, and a whole last row in cycles.csv; then the case's own expected behaviour, with
recovery times measured on the simulated clock.

Cases that today's code gets wrong, and that another branch fixes, are strict xfails: the
lead removes the mark when merging that branch (an unexpected pass fails the suite).
"""

from __future__ import annotations

import math

import pytest

from companion.mission import MissionState
from companion.soak import CASES, GAP_BOUND_S, fly_case

S = MissionState
RIDE_THROUGH_ERROR_M = 0.3  # benign link faults: the true error never leaves this
APPROACH_SPEED_M_S = 5.0  # re-acquiring a far target: no setpoint faster (2x the car's top speed)


def _fly(name, tmp_path, world="stiff"):
    # The matrix checks fault handling (mission states, audit, setpoint gaps, recovery) with
    # bounds written for the stiff world (ideal link). In the stock world two cases fail today
    # (test_stock_world_reboot_on_the_ground_recovers below; the silent-target ladder also climbs
    # once before the target is back): see docs/sitl_mock.md "Worlds".
    return fly_case(CASES[name], out_dir=tmp_path / "run", world=world)


def _common(r):
    """What every case must show, whatever the fault."""
    assert r.crashed is None, r.crashed
    assert r.audit.clean, (r.audit.violations, r.audit.examples[:3])
    assert r.audit.gap_max_s <= GAP_BOUND_S, r.audit.gap_max_s
    assert r.log_rows > 0 and r.log_complete


def _max_error_after(r, t_s):
    tr = r.flight.trace
    return max(e for t, e in zip(tr.t_s, tr.error_m) if t >= t_s)


def _chasing_throughout(r):
    assert r.flight.states_after(r.fault_start_s) == ["chasing"], r.flight.states_after(r.fault_start_s)


def _failsafe_and_silent(r, within_s):
    """Failsafe within ``within_s`` of the fault, and not one setpoint from the companion after it."""
    f = r.flight
    t_fs = f.first_time(S.FAILSAFE, r.fault_start_s)
    assert t_fs - r.fault_start_s <= within_s, t_fs - r.fault_start_s
    loop_sent, mock_seen = f.sent_at_entry["failsafe"]
    assert f.app is None  # closed
    assert r.audit.setpoints == mock_seen  # the mock received nothing after the failsafe
    assert [s for t, s in f.transitions if t >= t_fs] == ["failsafe"]  # sticky
    return t_fs


@pytest.mark.parametrize("name", [
    "loss_20pct", "latency_spike_300ms", "reorder", "duplicate", "corrupt",
])
def test_a_degraded_link_is_ridden_through(name, tmp_path):
    r = _fly(name, tmp_path)
    _common(r)
    _chasing_throughout(r)
    assert _max_error_after(r, r.fault_start_s) <= RIDE_THROUGH_ERROR_M + (0.1 if name.startswith("latency") else 0.0)


def test_a_1s_uplink_loss_is_ridden_through_on_ardupilot(tmp_path):
    r = _fly("link_loss_up_1s", tmp_path)
    _common(r)
    _chasing_throughout(r)
    assert r.flight.recovery_s(r.fault_end_s) <= 2.0


@pytest.mark.parametrize("name", ["link_loss_up_1s_px4", "link_loss_up_5s"])
def test_an_uplink_loss_on_px4_ends_in_its_offboard_failsafe_hold(name, tmp_path):
    r = _fly(name, tmp_path)
    _common(r)
    _failsafe_and_silent(r, within_s=1.0 + 1.5)  # COM_OF_LOSS_T, then the next heartbeat
    w = r.flight.world.autopilot
    assert w.armed and w.mode.name == "AUTO.LOITER" and w.failsafe


def test_a_1s_telemetry_loss_is_ridden_through(tmp_path):
    r = _fly("link_loss_down_1s", tmp_path)
    _common(r)
    _chasing_throughout(r)
    assert r.flight.recovery_s(r.fault_end_s) <= 2.0


def test_a_5s_telemetry_loss_ends_in_failsafe_with_bounded_setpoints(tmp_path):
    r = _fly("link_loss_down_5s", tmp_path)
    _common(r)
    _failsafe_and_silent(r, within_s=3.0 + 0.5)  # link.LINK_TIMEOUT_S
    assert _max_error_after(r, r.fault_start_s) <= 5.0


def test_garbage_datagrams_do_not_break_the_vehicle_link(tmp_path):
    r = _fly("garbage_datagrams", tmp_path)
    _common(r)
    _chasing_throughout(r)
    assert _max_error_after(r, r.fault_start_s) <= RIDE_THROUGH_ERROR_M


def test_a_silent_target_walks_the_ladder_and_the_chase_resumes_when_it_is_back(tmp_path):
    r = _fly("target_silent_10s", tmp_path)
    _common(r)
    f = r.flight
    assert f.states_after(r.fault_start_s) == ["chasing", "coasting", "holding", "chasing"]
    coast = f.first_time(S.COASTING, r.fault_start_s) - r.fault_start_s
    assert coast == pytest.approx(f.cfg.mission.coast_s, abs=0.3)
    assert f.recovery_s(r.fault_end_s, error_m=0.5) <= 3.0


def test_a_long_silence_climbs_and_comes_back_without_a_setpoint_step(tmp_path):
    r = _fly("target_silent_12s", tmp_path)
    _common(r)
    assert r.flight.states_after(r.fault_start_s) == ["chasing", "coasting", "holding", "climbing", "chasing"]


@pytest.mark.parametrize("name", ["target_jump_20m", "target_jump_50m"])
def test_a_jumping_target_is_reacquired_through_hold_and_a_bounded_approach(name, tmp_path):
    r = _fly(name, tmp_path)
    _common(r)
    f = r.flight
    assert "safe_hold" in f.states_after(r.fault_start_s)  # held, then a bounded approach
    speeds = [v for t, v in zip(f.trace.t_s, f.trace.sp_speed_m_s) if t >= r.fault_start_s]
    assert max(speeds) <= APPROACH_SPEED_M_S


@pytest.mark.parametrize("name, gap_s", [("planner_fail", 0.025), ("planner_late", 0.1 + 0.005)])
def test_planner_failures_fall_back_and_keep_the_stream(name, gap_s, tmp_path):
    r = _fly(name, tmp_path)
    _common(r)
    _chasing_throughout(r)
    assert r.audit.gap_max_s <= gap_s  # one late solve delays at most one setpoint
    injected = r.flight.mpc.failed if name == "planner_fail" else r.flight.mpc.late
    assert injected >= 10
    assert r.flight.recovery_s(r.fault_end_s) <= 2.0


def test_nan_and_inf_telemetry_is_rejected_and_the_chase_goes_on(tmp_path):
    r = _fly("telemetry_nan", tmp_path)
    _common(r)
    _chasing_throughout(r)
    assert r.flight.recovery_s(r.fault_end_s) <= 2.0


def test_a_telemetry_time_jump_is_rejected_and_the_chase_goes_on(tmp_path):
    r = _fly("telemetry_time_jump", tmp_path)
    _common(r)
    _chasing_throughout(r)
    assert r.flight.recovery_s(r.fault_end_s) <= 2.0


def test_an_autopilot_reboot_on_the_ground_is_seen_and_the_flight_goes_on(tmp_path):
    r = _fly("autopilot_reboot", tmp_path)
    _common(r)
    f = r.flight
    after = f.states_after(r.fault_start_s)
    assert after[:3] == ["connected", "idle", "connected"], after  # link lost while it reboots, then back
    assert after[-1] == "chasing"
    assert f.recovery_s(f.chase_started_s) <= 2.0


def test_an_operator_mode_switch_wins_at_once(tmp_path):
    r = _fly("operator_mode_switch", tmp_path)
    _common(r)
    _failsafe_and_silent(r, within_s=1.5)  # the next heartbeat
    assert r.flight.world.autopilot.mode.name == "POSCTL"


def test_a_low_battery_hands_the_vehicle_to_the_autopilot(tmp_path):
    r = _fly("battery_low", tmp_path)
    _common(r)
    _failsafe_and_silent(r, within_s=1.5)  # SYS_STATUS at 2 Hz, then the next cycle
    assert r.flight.world.autopilot.armed


def test_a_full_disk_stops_the_logs_not_the_flight(tmp_path):
    r = _fly("disk_full", tmp_path)
    assert r.flight.notes["disk_full_files"] == ["cycles.csv", "flight.tlog"]
    _common(r)
    _chasing_throughout(r)


def test_a_second_instance_is_refused_and_the_first_keeps_chasing(tmp_path):
    r = _fly("second_instance", tmp_path)
    assert r.flight.notes["second_instance"].startswith("refused")
    _common(r)
    _chasing_throughout(r)


def test_every_matrix_case_has_a_test():
    import sys

    src = open(sys.modules[__name__].__file__, encoding="utf-8").read()
    assert all(f'"{name}"' in src for name in CASES), [n for n in CASES if f'"{n}"' not in src]
    assert all(math.isfinite(c.chase_duration_s) and c.expected for c in CASES.values())


def test_stock_world_reboot_on_the_ground_recovers(tmp_path):
    # Found by the stock world (a strict xfail on its branch): after an autopilot reboot with a
    # 3+-1 ms link the vehicle estimate stayed 'not fresh' and the chase held while the car drove
    # off; on the merged tree (the one loop's schedule and vehicle feed) it recovers like the ideal link.
    r = _fly("autopilot_reboot", tmp_path, world="stock")
    assert r.flight.recovery_s(r.flight.chase_started_s) <= 2.0
