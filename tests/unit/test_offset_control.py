"""`chase offset` end to end: CLI request -> control protocol -> App -> planner (issue 12)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from test_app_stop import chasing, make_app

from companion import cli
from companion.control import handle_request
from companion.errors import UsageError
from companion.operator import OperatorRequest, ServiceRequired, via_vehicle


def _offset(app, t=None):
    return app.loop.planner.offset.current(app.clock.now() if t is None else t)


def test_operator_request_carries_the_frame_and_the_three_numbers():
    assert OperatorRequest("offset", offset_m=(5.0, 0.0, 3.0)).to_message() == {
        "cmd": "offset", "frame": "car", "behind_m": 5.0, "left_m": 0.0, "up_m": 3.0}
    assert OperatorRequest("offset", offset_m=(1, -2, 3), frame="local").to_message() == {
        "cmd": "offset", "frame": "local", "north_m": 1.0, "east_m": -2.0, "up_m": 3.0}


@pytest.mark.parametrize("kwargs", [{"offset_m": None}, {"offset_m": (1.0, math.nan, 3.0)},
                                    {"offset_m": (1.0, 2.0)}, {"offset_m": (True, 0, 3)},
                                    {"offset_m": (1, 2, 3), "frame": "body"}])
def test_operator_request_refuses_bad_offsets_before_anything_is_sent(kwargs):
    with pytest.raises(UsageError):
        OperatorRequest("offset", **kwargs)


def test_offset_needs_the_service():
    with pytest.raises(ServiceRequired):
        via_vehicle(OperatorRequest("offset", offset_m=(5.0, 0.0, 3.0)), None, None, 1.0, "udpin:0.0.0.0:1")


def test_cli_refuses_nan_with_exit_2(capsys):
    assert cli.main(["offset", "5", "0", "nan"]) == 2
    assert "finite" in capsys.readouterr().err


def test_offset_moves_the_running_chase_smoothly_behind_the_car():
    app, clock, _, _ = make_app()
    chasing(app, 1.0)
    t0 = clock.now()
    answer = handle_request(app, {"cmd": "offset", "behind_m": 5, "left_m": 0, "up_m": 3})
    assert answer["ok"], answer
    assert answer["result"] == "offset behind 5 left 0 up 3 m (car frame)"
    frame, now, target = _offset(app)
    assert frame == "car" and np.allclose(target, [5.0, 0.0, 3.0]) and np.allclose(now, [0.0, 0.0, 2.0])
    status = app.status()
    assert status["offset_frame"] == "car" and status["offset_target_m"] == [5.0, 0.0, 3.0]
    # Rate-limited: after 1 s at most 0.5 * 0.5 * 1^2 = 0.25 m of the 5.1 m move.
    app.run(duration_s=1.0)
    moved = np.linalg.norm(_offset(app)[1] - [0.0, 0.0, 2.0])
    assert 0.1 < moved <= 0.25 + 1e-6
    assert app.mission.state.value == "chasing"
    plan = app.loop.plan
    assert plan.offset_enu_m is not None
    np.testing.assert_allclose(plan.offset_enu_m[0, 2], _offset(app, plan.t0_s)[1][2], atol=1e-9)
    assert clock.now() - t0 >= 1.0


@pytest.mark.parametrize("request_, reason", [
    ({"cmd": "offset", "behind_m": 5, "left_m": 0}, "bad_value"),  # up missing
    ({"cmd": "offset", "behind_m": 5, "left_m": True, "up_m": 3}, "bad_value"),
    ({"cmd": "offset", "behind_m": "5", "left_m": 0, "up_m": 3}, "bad_value"),
    ({"cmd": "offset", "behind_m": 1e309, "left_m": 0, "up_m": 3}, "bad_value"),
    ({"cmd": "offset", "frame": "body", "behind_m": 5, "left_m": 0, "up_m": 3}, "bad_value"),
    ({"cmd": "offset", "behind_m": 5, "left_m": 0, "up_m": 3, "north_m": 1}, "bad_field"),
    ({"cmd": "offset", "frame": "local", "behind_m": 5, "east_m": 0, "up_m": 3}, "bad_field"),
    ({"cmd": "offset", "behind_m": 50, "left_m": 0, "up_m": 3}, "refused"),  # beyond horizontal_max_m
    ({"cmd": "offset", "behind_m": 5, "left_m": 0, "up_m": 0.1}, "refused"),  # below up_min_m
])
def test_bad_offsets_are_answered_with_a_reason_and_change_nothing(request_, reason):
    app, _clock, _, _ = make_app()
    chasing(app, 0.3)
    before = app.loop.planner.offset.transition
    answer = handle_request(app, request_)
    assert answer["ok"] is False and answer["reason"] == reason and answer["exit_code"] == 2, answer
    assert app.loop.planner.offset.transition is before


def test_local_offset_request_reaches_the_planner_in_the_local_frame():
    app, _, _, _ = make_app()
    chasing(app, 0.3)
    answer = handle_request(app, {"cmd": "offset", "frame": "local", "north_m": 0, "east_m": 4, "up_m": 2})
    assert answer["ok"], answer
    frame, _, target = _offset(app)
    assert frame == "local" and np.allclose(target, [0.0, 4.0, 2.0])


@pytest.mark.parametrize("name, expected", [("offset-behind", (5.0, 0.0, 3.0)), ("offset-beside", (0.0, 4.0, 3.0))])
def test_the_offset_presets_load_and_set_the_offset_and_the_camera(name, expected):
    from pathlib import Path

    from companion.config import load_config

    cfg = load_config(str(Path(__file__).resolve().parents[2] / "docs" / "presets" / f"{name}.yaml"))
    o = cfg.planner.offset
    assert (o.frame, o.behind_m, o.left_m, o.up_m) == ("car", *expected)
    assert cfg.camera.gimbal and cfg.planner.yaw_mode == "car"


def test_status_screen_shows_the_offset_and_where_it_is_moving():
    from companion.operator import format_status

    screen = format_status({"source": "service", "offset_frame": "car", "offset_m": [1.2, 0.0, 2.5],
                            "offset_target_m": [5.0, 0.0, 3.0]})
    assert "offset     1.2/0/2.5 m behind/left/up -> 5/0/3" in screen
    assert "offset" not in format_status({"source": "vehicle"})
