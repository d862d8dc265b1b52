"""Issue 9: the chase converges from any start on the stock mock, both flavours (lock-step, in process).

`benchmarks/far_start.py` flies the companion's own planning step (`companion.loop.plan_step`,
car and vehicle filters, planner) against the mock's vehicle under each flavour's stock position
controller (ArduCopter GUIDED's shaped controller, PX4 offboard's PositionControl). Starts 2, 5,
10 and 20 m behind-left of a car at 1 m/s (the 2 m circle) and 8 m/s (a gentle bend): the quad
reaches the car (within 0.2 m), never gets more than 1 m away again (overshoot), the error does
not grow, and in steady state (5 s after reaching the car) at most 5 % of plans use slack and
none falls back. The full sweep (more speeds, 40 s) is the benchmark; its table is in
docs/RESULTS.md.
"""

from __future__ import annotations

import importlib.util
import math
import sys
from pathlib import Path

import pytest

_SPEC = importlib.util.spec_from_file_location(
    "far_start", Path(__file__).resolve().parents[2] / "benchmarks" / "far_start.py")
far_start = importlib.util.module_from_spec(_SPEC)
sys.modules["far_start"] = far_start  # its dataclasses look their module up
_SPEC.loader.exec_module(far_start)

CASES = [(fl, s, v) for fl in ("ardupilot", "px4") for s, v in ((2.0, 1.0), (5.0, 8.0), (10.0, 1.0), (20.0, 8.0))]


@pytest.mark.parametrize("flavour,start_m,speed_m_s", CASES)
def test_a_far_start_converges_without_overshoot_and_then_chases(flavour, start_m, speed_m_s):
    # Long enough for the capture plus >= 5 s of steady state (a car at 8 m/s is caught after 12-17 s).
    duration_s = 16.0 if speed_m_s <= 1.0 else 26.0
    r = far_start.run_far_start(flavour, start_m, speed_m_s, world="stock", duration_s=duration_s)
    assert math.isfinite(r.capture_s), f"never within 0.2 m of the car: {r}"
    assert r.overshoot_m <= 1.0, r
    assert r.growth <= 1.5, r
    assert r.rms_m <= 0.3, r
    assert r.soft <= 0.05 and r.fallback == 0.0, r


def test_the_stock_arducopter_mock_catches_the_divergence_of_issue_9(monkeypatch):
    # The planner as it was (x0 restarts inside GUIDED's lag, plans above its limits, no approach):
    # the chase that diverged in ArduCopter SITL diverges on the mock too, so the test above can fail.
    # The companion then read no parameters: the in-process adapter answers none (it serves the
    # mock's real ones since issue 10, which would lower the planner's limits to GUIDED's).
    import dataclasses

    from companion.config import ChaseConfig
    from companion.sim_ports import SimAutopilot
    from link.params import ParamReadResult
    from planner.config import ApproachConfig, AutopilotLimitsConfig, LimitsConfig

    # It read no autopilot parameters (issue 9 added that; the in-process autopilot now answers them)
    # and had the 0.35 rad tilt box (issue 11 raised it), per axis (disk_polygon_sides 0: since branch
    # aptilt the limits are total, and with them alone this run peaks at 2.84 m, not > 3; so no
    # flavour tuning either, which since branch pursuit gives ArduPilot the total limits by default).
    monkeypatch.setattr(SimAutopilot, "read_params", lambda self, names, timeout_s=3.0: ParamReadResult(
        missing=tuple(names)))
    cfg = ChaseConfig()
    old = dataclasses.replace(cfg.planner, x0_reset="restart", x0_reset_m=0.5, x0_reset_m_s=1.0,
                              autopilot=AutopilotLimitsConfig(100.0, 100.0, 1000.0, 1.5),
                              approach=ApproachConfig(distance_m=1e6), model_preset="none", flavour_tuning="none",
                              mpc=dataclasses.replace(cfg.planner.mpc, limits=dataclasses.replace(
                                  LimitsConfig(), tilt_max_rad=0.35, tilt_cmd_max_rad=0.35, disk_polygon_sides=0)))
    r = far_start.run_far_start("ardupilot", 2.0, 1.0, world="stock", duration_s=16.0,
                                cfg=dataclasses.replace(cfg, planner=old))
    # Diverging: the error grows (1.9x from the first to the last 5 s), ~44 % of plans soft and ~22 %
    # fallbacks (SITL: ~90 % soft). Since the mock's GUIDED gained ATC_RATE_FF_ENAB (issue 9, better
    # damped, as the reference is), the 16 s run peaks at 3.9 m rather than > 5 m; flown 30 s it
    # reaches 7.6 m with RMS 5.2 m over the last 10 s and the convergence watch holding twice.
    assert r.max_m > 3.0 and r.growth > 1.3 and r.soft > 0.3 and r.fallback > 0.1, r


@pytest.mark.parametrize("flavour", ["ardupilot", "px4"])
def test_a_far_start_behind_a_10_m_s_car_never_oscillates_or_diverges(flavour):
    # 10 m behind-left of a car at 10 m/s. PX4 (MPC_XY_VEL_MAX 12 m/s) catches it; ArduCopter
    # cannot: the car drives at WPNAV_SPEED (10 m/s), the top speed GUIDED lets a setpoint fly, so
    # the gap opened while the quad accelerates (at WPNAV_ACCEL, PSC_JERK_XY) is only held, closing
    # a little in the bend. Either way: no growing error, no oscillation, no slack or fallback.
    r = far_start.run_far_start(flavour, 10.0, 10.0, world="stock", duration_s=25.0)
    assert r.growth <= 1.0, r
    assert r.soft_last10 <= 0.05 and r.fallback_last10 == 0.0, r
    if flavour == "px4":
        assert math.isfinite(r.capture_s) and r.overshoot_m <= 1.0, r
    else:
        assert r.max_m <= 35.0, r  # the gap of the acceleration (10 m + ~20 m), never more


def test_a_far_start_onto_a_car_turning_at_guideds_limit_never_cycles_through_safe_hold():
    # 10 m behind a car at 8 m/s turning at 0.3 rad/s: 2.4 m/s^2 of the 2.5 GUIDED flies, no room
    # left to close in. Before issue 9's fix the quad's lag passed x0_reset_m, the restart stepped
    # the setpoint, and the mission cycled chasing -> safe_hold (max 47.9 m, growth 4.3). Now the
    # chase stays a chase; it still swings 3-26 m with the car's turn (docs/RESULTS.md, a limit of
    # the 0.8 s horizon against a car at the autopilot's acceleration, not fixed here).
    r = far_start.run_far_start("ardupilot", 10.0, 8.0, world="stock", duration_s=25.0, yaw_rate_rad_s=0.3)
    assert r.safe_holds == 0, r
    assert r.max_m < 30.0, r
    assert r.soft_last10 <= 0.05 and r.fallback_last10 == 0.0, r
