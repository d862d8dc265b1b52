"""companion/camera.py and link/gimbal.py: aim math, pointing error, yaw-rate limit, the gimbal command."""

from __future__ import annotations

import math

import numpy as np
import pytest

from companion.camera import (
    CameraConfig,
    GimbalPointer,
    aim_at,
    aim_from_plan,
    camera_axis,
    limit_yaw_rate,
    pointing_error_rad,
    predicted_car_xy,
)
from link.codec import Codec
from link.fake_autopilot import FakeAutopilot
from link.gimbal import EARTH_FRAME_FLAGS, InvalidGimbalCommand, PitchYaw, pitchyaw_args
from link.ports import LinkError
from planner.types import CarPrediction, PlanResult, PlanStatus


def _prediction(t=0.0, v=(1.0, 0.0), n=20, dt=0.04):
    k = np.arange(n + 1)[:, None]
    p = np.array(v) * k * dt
    return CarPrediction(t, dt, p, np.tile(v, (n + 1, 1)), np.zeros((n + 1, 2)), 2.0, np.full(2, math.nan), math.nan)


def _plan(pred):
    n = pred.p_m.shape[0] - 1
    return PlanResult(pred.t_s, pred.dt_s, PlanStatus.OPTIMAL, True, 0.0, 0, np.zeros((n + 1, 10)),
                      np.zeros((n, 3)), np.zeros((n + 1, 10)), pred)


def test_aim_looks_down_at_a_car_below_and_ahead():
    pitch, yaw = aim_at([0.0, 0.0, 3.0], [0.0, 5.0, 0.0])  # 5 m north, 3 m below
    assert pitch == pytest.approx(-math.atan2(3.0, 5.0))
    assert yaw == pytest.approx(math.pi / 2)  # ENU: north is +90 deg from east
    assert aim_at([1.0, 1.0, 3.0], [1.0, 1.0, 0.0]) == (pytest.approx(-math.pi / 2), 0.0)  # straight down


def test_the_axis_of_an_aim_points_at_its_target():
    for target in ([4.0, -3.0, 0.0], [-5.0, 0.5, 1.0], [0.1, 0.0, -2.0]):
        cam = np.array([0.3, -0.2, 3.0])
        pitch, yaw = aim_at(cam, target)
        assert pointing_error_rad(camera_axis(pitch, yaw), cam, target) == pytest.approx(0.0, abs=1e-7)


def test_pointing_error_is_the_angle_between_axis_and_line_of_sight():
    axis = camera_axis(0.0, 0.0)  # level, east
    assert math.degrees(pointing_error_rad(axis, [0, 0, 0], [10.0, 10.0 * math.tan(math.radians(2.0)), 0.0])) \
        == pytest.approx(2.0)
    assert math.degrees(pointing_error_rad(axis, [0, 0, 0], [-1.0, 0.0, 0.0])) == pytest.approx(180.0)
    assert math.isnan(pointing_error_rad(axis, [0, 0, 0], [0, 0, 0]))


def test_yaw_rate_limit_turns_the_short_way_at_most_the_rate():
    assert limit_yaw_rate(0.0, 1.0, 0.5, 0.1) == pytest.approx(0.05)
    assert limit_yaw_rate(3.1, -3.1, 1.0, 1.0) == pytest.approx(-3.1)  # across +-pi: 0.08 rad, not 6.2
    assert limit_yaw_rate(3.0, -3.0, 0.1, 1.0) == pytest.approx(3.1)
    assert limit_yaw_rate(math.nan, 0.7, 0.1, 0.1) == pytest.approx(0.7)


def test_predicted_car_is_interpolated_and_held_at_the_ends():
    pred = _prediction(t=10.0)
    np.testing.assert_allclose(predicted_car_xy(pred, 10.1), [0.1, 0.0])
    np.testing.assert_allclose(predicted_car_xy(pred, 9.0), [0.0, 0.0])
    np.testing.assert_allclose(predicted_car_xy(pred, 20.0), [0.8, 0.0])


def test_aim_is_for_now_plus_the_lead():
    pred = _prediction()
    cfg = CameraConfig(target_height_m=0.5)
    aim = aim_from_plan(_plan(pred), 0.0, [-5.0, 0.0, 3.5], [1.0, 0.0, 0.0], 0.2, cfg)
    # At t = 0.2 s the car is at x = 0.2 and the quad at x = -4.8: 5 m behind, 3 m above the aim point.
    assert aim.t_s == pytest.approx(0.2)
    assert aim.yaw_rad == pytest.approx(0.0)
    assert aim.pitch_rad == pytest.approx(-math.atan2(3.0, 5.0))


def test_aim_is_clamped_into_the_gimbal_pitch_range():
    aim = aim_from_plan(_plan(_prediction()), 0.0, [0.0, -1.0, 0.0], [0, 0, 0], 0.0, CameraConfig(target_height_m=5.0))
    assert aim.pitch_rad == pytest.approx(CameraConfig().pitch_max_rad)


def test_pitchyaw_message_is_earth_frame_and_refuses_nan():
    args = pitchyaw_args(1, 1, PitchYaw(-0.5, 4.0))
    assert args[:4] == (1, 1, EARTH_FRAME_FLAGS, 0)
    assert args[4] == -0.5 and args[5] == pytest.approx(4.0 - 2 * math.pi)  # wrapped to (-pi, pi]
    assert math.isnan(args[6]) and math.isnan(args[7])  # rates not controlled
    for bad in (PitchYaw(math.nan, 0.0), PitchYaw(0.0, math.inf), PitchYaw(2.0, 0.0), PitchYaw(0.0, 0.0, 300)):
        with pytest.raises(InvalidGimbalCommand):
            pitchyaw_args(1, 1, bad)


def test_pitchyaw_message_encodes_and_decodes_with_the_fields_of_common_xml():
    codec = Codec(1, 191)
    data = codec.encode("GIMBAL_MANAGER_SET_PITCHYAW", *pitchyaw_args(1, 1, PitchYaw(-0.25, 1.5, 0)))
    (msg,) = Codec(1, 1).parse(data)
    assert msg.get_type() == "GIMBAL_MANAGER_SET_PITCHYAW"
    assert (msg.target_system, msg.target_component, msg.flags, msg.gimbal_device_id) == (1, 1, 16 | 64, 0)
    assert msg.pitch == pytest.approx(-0.25) and msg.yaw == pytest.approx(1.5)


class _Clock:
    def __init__(self):
        self.t = 0.0

    def now(self):
        return self.t

    def sleep(self, dt):
        self.t += dt


def test_gimbal_pointer_sends_every_cycle_and_survives_a_link_error():
    ap = FakeAutopilot(_Clock())
    pointer = GimbalPointer(CameraConfig(gimbal=True))
    plan = _plan(_prediction())
    aim = pointer.point(ap, plan, 0.0, [-5.0, 0.0, 3.0], [1.0, 0.0, 0.0], 0.0)
    assert pointer.sent == 1 and len(ap.gimbal_commands) == 1
    _, pitch, yaw = ap.gimbal_commands[0]
    assert (pitch, yaw) == (pytest.approx(aim.pitch_rad), pytest.approx(aim.yaw_rad))

    class Broken:
        def send_gimbal_pitchyaw(self, *a):
            raise LinkError("link down")

    pointer.point(Broken(), plan, 0.04, [-5.0, 0.0, 3.0], [1.0, 0.0, 0.0], 0.0)
    assert pointer.errors == 1 and pointer.sent == 1
    assert pointer.point(ap, None, 0.08, [0, 0, 3], [0, 0, 0], 0.0) is None  # no plan: nothing sent


@pytest.mark.parametrize("key, value", [("gimbal_device_id", 256), ("extra_lead_s", -0.1), ("pitch_min_rad", 0.6),
                                        ("target_height_m", 11.0)])
def test_camera_config_rejects_bad_values_naming_the_key(key, value):
    from companion.config import load_config
    from companion.errors import ConfigError

    with pytest.raises(ConfigError, match=f"camera.{key}"):
        load_config(None, [f"camera.{key}={value}"])
