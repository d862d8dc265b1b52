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
    import dataclasses

    from companion.config import ChaseConfig
    from companion.sim_ports import SimAutopilot
    from link.params import ParamReadResult
    from planner.config import ApproachConfig, AutopilotLimitsConfig, LimitsConfig

    # It read no autopilot parameters (issue 9 added that; the in-process autopilot now answers them)
    # and had the 0.35 rad tilt box (issue 11 raised it).
    monkeypatch.setattr(SimAutopilot, "read_params", lambda self, names, timeout_s=3.0: ParamReadResult(
        missing=tuple(names)))
    cfg = ChaseConfig()
    old = dataclasses.replace(cfg.planner, x0_reset_m=0.5, x0_reset_m_s=1.0,
                              autopilot=AutopilotLimitsConfig(100.0, 100.0, 1000.0, 1.5),
                              approach=ApproachConfig(distance_m=1e6), model_preset="none",
                              mpc=dataclasses.replace(cfg.planner.mpc, limits=dataclasses.replace(
                                  LimitsConfig(), tilt_max_rad=0.35, tilt_cmd_max_rad=0.35)))
    r = far_start.run_far_start("ardupilot", 2.0, 1.0, world="stock", duration_s=16.0,
                                cfg=dataclasses.replace(cfg, planner=old))
    assert r.max_m > 5.0 and r.rms_last10_m > 2.0, r
