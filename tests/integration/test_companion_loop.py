"""The whole companion (App + ChaseLoop + filters + planner) through link/ against MockWorld.

Lock-step over UDP loopback on one SimClock (`companion.mavlink_sim.run_mavlink`): the
companion waits for the mock vehicle, arms, takes off, chases; the figures come from the
mock's ground truth. Chase durations are shortened from the 60 s of `chase sim` to keep the
suite fast; the steady-state window still starts 10 s after the chase starts.
"""

import dataclasses

import pytest

from companion.config import ChaseConfig, ServiceConfig
from companion.mavlink_sim import MavlinkSimOptions, run_mavlink
from companion.mission import MissionConfig, MissionState
from link.mavlink_autopilot import MAV_CMD_DO_SET_MODE
from link.modes import MODE_TABLES
from sitl_mock.scenarios import make_scenario

from shared_flights import CIRCLE_S

S = MissionState


# The PX4 circle and the random car are tests/integration/conftest.py's shared flights (the same
# flights as before: 25 s and 40 s, seed 0), also read by test_sim_transports and test_identify_sim.
@pytest.mark.parametrize("autopilot", [pytest.param("px4", marks=pytest.mark.xdist_group("circle_px4")), "ardupilot"])
def test_the_circle_is_chased_within_5_cm_over_mavlink(autopilot, tmp_path, request):
    if autopilot == "px4":
        run, folder = request.getfixturevalue("circle_px4_run")
    else:
        folder = tmp_path / "run"
        run = run_mavlink(ChaseConfig(), make_scenario("circle", seed=0),
                          MavlinkSimOptions(duration_s=CIRCLE_S, autopilot=autopilot), out_dir=folder)
    s = run.summary
    assert s.max_m <= 0.05, s.one_line("circle")
    assert run.final_state == "chasing" and run.stats.late_cycles == 0
    assert s.fallback_fraction == 0.0
    assert (folder / "cycles.csv").stat().st_size > 0 and (folder / "flight.tlog").stat().st_size > 0
    # >= 20 Hz setpoints for the whole chase
    assert run.stats.setpoints_sent >= 20 * CIRCLE_S
    assert run.stats.gate_rejections == 0  # the setpoint gate never fires on a normal chase


@pytest.mark.xdist_group("random_px4")
def test_the_random_car_is_chased_within_the_planner_figures_over_mavlink(random_px4_run):
    run, _ = random_px4_run  # RANDOM_S = 40 s of chase: the bounds below were measured on that length
    s = run.summary
    # Stock world (PX4 stock gains, mocap estimate, 3 ms link): measured p95 0.117 m, max 0.177 m
    # (the stiff world gave p95 <= 0.10); bounds = measurement + ~10 %.
    assert s.p95_m <= 0.13 and s.max_m <= 0.20, s.one_line("random")
    assert run.stats.gate_rejections == 0 and run.stats.gate_clamped == 0


def _gcs_set_mode(app, mode):
    """A ground station on the same link switches the mode (its own MAVLink identity, 255/190)."""
    ap = app.autopilot
    codec = ap.conn.codec
    own = (codec.sysid, codec.compid)
    codec.set_source(255, 190)
    try:
        p1, p2, p3 = MODE_TABLES[ap.flavour].do_set_mode_params(mode)
        ap.conn.send("COMMAND_LONG", ap.ap_id[0], ap.ap_id[1], MAV_CMD_DO_SET_MODE, 0, p1, p2, p3, 0, 0, 0, 0)
    finally:
        codec.set_source(*own)


@pytest.mark.parametrize("autopilot, mode", [("px4", "POSCTL"), ("ardupilot", "LOITER")])
def test_an_operator_mode_change_stops_the_setpoints(autopilot, mode):
    seen = {}

    def during(app, world):
        t = app.clock.now() - app.chase_started_s
        if "switched" not in seen and t >= 3.0:
            _gcs_set_mode(app, mode)
            seen["switched"] = app.clock.now()
        if app.mission.state is S.FAILSAFE and "failsafe" not in seen:
            seen["failsafe"] = app.clock.now()
            seen["sent"] = app.loop.stats.setpoints_sent
            seen["world"] = world
        return "failsafe" in seen and app.clock.now() > seen["failsafe"] + 2.0

    run = run_mavlink(ChaseConfig(), make_scenario("circle"), MavlinkSimOptions(duration_s=10.0, autopilot=autopilot),
                      during_chase=during)
    assert run.final_state == "failsafe"
    assert seen["failsafe"] - seen["switched"] < 1.5  # noticed with the next heartbeat
    assert run.stats.setpoints_sent == seen["sent"]  # not one setpoint after the takeover
    assert seen["world"].autopilot.mode.name == mode  # the operator's mode stands


def test_target_loss_walks_the_coast_hold_climb_ladder_to_landing_over_mavlink():
    mission = MissionConfig(coast_s=0.5, hold_s=1.0, climb_s=2.0, land_s=4.0, safe_altitude_m=3.0)
    cfg = dataclasses.replace(ChaseConfig(), mission=mission)
    seen = {}

    def during(app, world):
        now = app.clock.now()
        if "lost" not in seen and now - app.chase_started_s >= 5.0:
            world.car.messages = ()  # the car's sensor goes quiet (its heartbeat goes on)
            seen["lost"] = now
            seen["world"] = world
        if "lost" in seen:
            # entered_s: when the mission changed state (the land command then waits for its ACK)
            seen.setdefault(app.mission.state, (app.mission.entered_s - seen["lost"], app.loop.telemetry.position_enu_m[2]))
        return app.mission.state is S.LANDING and now > seen[S.LANDING][0] + seen["lost"] + 1.0

    run = run_mavlink(cfg, make_scenario("circle"), MavlinkSimOptions(duration_s=20.0), during_chase=during)
    order = [k for k in seen if isinstance(k, MissionState)]
    assert order == [S.CHASING, S.COASTING, S.HOLDING, S.CLIMBING, S.LANDING]
    assert seen[S.COASTING][0] == pytest.approx(0.5, abs=0.15)
    assert seen[S.HOLDING][0] == pytest.approx(1.0, abs=0.15)
    assert seen[S.CLIMBING][0] == pytest.approx(2.0, abs=0.15)
    assert seen[S.LANDING][0] == pytest.approx(4.0, abs=0.15)
    assert seen[S.LANDING][1] > 2.5  # it climbed toward the safe altitude (3 m) before landing
    assert run.final_state == "landing" and seen["world"].autopilot.mode.name == "AUTO.LAND"


@pytest.mark.parametrize("action, autopilot, mode, final", [
    ("land", "px4", None, {"connected"}),
    ("hold", "ardupilot", "LOITER", {"airborne"}),
])
def test_a_stop_request_mid_chase_lands_or_holds(action, autopilot, mode, final, tmp_path):
    cfg = dataclasses.replace(ChaseConfig(), service=ServiceConfig(on_sigterm=action))
    seen = {}

    def during(app, world):
        seen["world"] = world
        if app.clock.now() - app.chase_started_s >= 3.0:
            app.request_stop()
        return False

    run = run_mavlink(cfg, make_scenario("circle"), MavlinkSimOptions(duration_s=10.0, autopilot=autopilot),
                      out_dir=tmp_path / "run", during_chase=during)
    world = seen["world"]
    assert run.final_state in final
    if action == "hold":
        assert world.autopilot.mode.name == mode and world.autopilot.armed
    else:  # landed, and the mock disarmed at touchdown (then reports its idle mode)
        assert not world.autopilot.armed and world.vehicle.truth().p_ned_m[2] > -0.1  # on the ground, disarmed
    lines = (tmp_path / "run" / "cycles.csv").read_text().splitlines()
    assert lines[-1].count(",") == lines[0].count(",")  # the log ends with a whole row
