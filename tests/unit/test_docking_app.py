"""`chase land-on-car` and `mission.end: land-on-car` in the App and the loop (issue 12), against
the in-process fake autopilot (no sockets, simulated time)."""

from __future__ import annotations

import dataclasses

import pytest

from companion.app import AppError
from companion.mission import MissionConfig, MissionState
from test_app_stop import airborne, chasing, make_app

S = MissionState


def test_auto_with_mission_end_land_on_car_starts_the_descent_after_end_after_s():
    app, clock, ap, car = make_app(mission=MissionConfig(end="land-on-car", end_after_s=1.0))
    app.connect(5.0)
    app.auto(2.0)
    assert app.mission.state is S.CHASING
    app.run(duration_s=0.8)
    assert app.mission.state is S.CHASING and app.loop.planner.height_above_car_m == 2.0
    app.run(duration_s=1.0)
    assert app.mission.state is S.DOCKING
    # The descent lowers the planner's reference height above the car (roof 1.5 m + what is left).
    assert app.loop.planner.height_above_car_m < 2.0
    assert app.status()["docking"]["attempts"] == 1 and app.status()["docking"]["descending"]


def test_land_on_car_from_airborne_takes_control_and_descends():
    app, clock, ap, car = make_app()
    airborne(app)
    app.land_on_car()
    app.run(duration_s=0.3)
    assert app.mission.state is S.DOCKING


def test_land_on_car_is_refused_on_the_ground_and_with_a_config_that_cannot_land_on_the_car():
    app, clock, ap, car = make_app()
    app.connect(5.0)
    with pytest.raises(AppError, match="cannot land on the car in state connected"):
        app.land_on_car()
    app, clock, ap, car = make_app()
    app.cfg = dataclasses.replace(app.cfg, docking=dataclasses.replace(app.cfg.docking, roof_height_m=2.5))
    app.connect(5.0)
    with pytest.raises(AppError, match="docking.roof_height_m: must be below planner.follow_height_m"):
        app.land_on_car()


def test_a_hold_during_the_descent_cancels_it_and_restores_the_follow_height():
    app, clock, ap, car = make_app()
    chasing(app, seconds=3.0)  # on the car: inside the cone
    app.land_on_car()
    app.run(duration_s=1.0)
    assert app.mission.state is S.DOCKING and app.loop.planner.height_above_car_m < 2.0
    app.hold()
    assert app.mission.state is S.AIRBORNE
    assert app.loop.planner.height_above_car_m == 2.0
    assert not app.loop.docking.wanted
