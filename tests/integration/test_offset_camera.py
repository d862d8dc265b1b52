"""Issue 12 end to end over MAVLink against sitl_mock: follow offsets, `chase offset` in flight,
and the gimbal kept on the car (Gimbal Protocol v2), on both autopilot flavours.

Short chases (the figures in docs/RESULTS.md come from 60 s `chase sim` runs); the steady
state starts 5 s after the chase starts here.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from companion.config import ChaseConfig
from companion.control import handle_request
from companion.mavlink_sim import MavlinkSimOptions, run_mavlink
from planner.config import OffsetConfig
from sitl_mock.scenarios import make_scenario


def _config(**offset) -> ChaseConfig:
    cfg = ChaseConfig()
    planner = dataclasses.replace(cfg.planner, yaw_mode="car", offset=dataclasses.replace(OffsetConfig(), **offset))
    return dataclasses.replace(cfg, planner=planner, camera=dataclasses.replace(cfg.camera, gimbal=True))


# p95 bounds against the offset point on the default (stock) world, 18 s chases from 10 s on:
# the car starts turning at 0.5 rad/s at once, and the jerk-limited heading (orbit_jerk_max_m_s3,
# issue 12's third pass) swings the point onto that turn over ~5 s, ArduPilot's stock GUIDED
# (PSC_JERK_XY 5 m/s^3, WPNAV_ACCEL 2.5 m/s^2) is on it from ~9 s (6 s before the jerk limit; from
# 5 s on its p95 was 0.33 m, and 1.26 m with it). Over 60 s from 10 s on: 0.028 m PX4, 0.068 m
# ArduPilot (docs/RESULTS.md "Offsets, third pass").
@pytest.mark.parametrize("autopilot, p95_max_m", [("px4", 0.06), ("ardupilot", 0.15)])
def test_five_metres_behind_the_circle_with_the_camera_on_the_car(autopilot, p95_max_m):
    run = run_mavlink(_config(behind_m=5.0, up_m=3.0), make_scenario("circle", seed=0),
                      MavlinkSimOptions(duration_s=18.0, autopilot=autopilot, steady_after_s=10.0))
    s, p = run.summary, run.pointing
    assert run.final_state == "chasing" and run.stats.gate_rejections == 0
    assert s.p95_m <= p95_max_m, s.one_line("circle behind")  # against the offset point, not the car
    assert p is not None and p.samples > 100
    assert p.p95_deg <= 2.0, p.one_line()
    # The quad really is ~5 m from the car (the error is not measured against the car by mistake).
    rows = [r for r in run.rows if r["t"] > run.chase_start_s + 5.0 and "truth_quad_x" in r]
    d = [np.hypot(r["truth_quad_x"] - r["car_x"], r["truth_quad_y"] - r["car_y"]) for r in rows]
    assert 4.8 < np.median(d) < 5.2


def test_chase_offset_in_flight_moves_the_quad_smoothly_to_the_new_offset():
    sent = {}

    def during(app, world):
        t = app.clock.now() - app.chase_started_s
        if t >= 3.0 and "answer" not in sent:
            sent["answer"] = handle_request(app, {"cmd": "offset", "behind_m": 0.0, "left_m": 4.0, "up_m": 3.0})
            sent["t"] = app.clock.now()
        return False

    run = run_mavlink(_config(), make_scenario("circle", seed=0), MavlinkSimOptions(duration_s=20.0),
                      during_chase=during)
    assert sent["answer"]["ok"], sent["answer"]
    assert run.final_state == "chasing" and run.stats.gate_rejections == 0
    rows = [r for r in run.rows if "truth_quad_x" in r and r["t"] >= sent["t"]]
    t = np.array([r["t"] for r in rows]) - sent["t"]
    d = np.array([np.hypot(r["truth_quad_x"] - r["car_x"], r["truth_quad_y"] - r["car_y"]) for r in rows])
    # 4 m away at <= 1 m/s and 0.5 m/s^2 (plus the car's turning): not a jump, done within ~6 s.
    assert d[t < 1.0].max() < 0.5
    assert np.median(d[t > 10.0]) == pytest.approx(4.0, abs=0.15)
    speed_away = np.diff(d) / np.diff(t)
    assert speed_away.max() < 1.5
    # After the move the error is measured against the new offset point and is small again.
    assert run.summary.p95_m <= 0.15, run.summary.one_line("after chase offset")


def test_in_process_the_gimbal_is_pointed_too():
    """`chase sim --transport inproc`: SimAutopilot hands the command to the world's gimbal."""
    from companion.sim import SimOptions, run_inproc

    run = run_inproc(_config(behind_m=5.0, up_m=3.0), make_scenario("circle", seed=0),
                     SimOptions(duration_s=12.0, steady_after_s=5.0))
    assert run.pointing is not None and run.pointing.p95_deg <= 2.0, run.pointing
    assert run.summary.p95_m <= 0.15, run.summary.one_line("inproc circle behind")
