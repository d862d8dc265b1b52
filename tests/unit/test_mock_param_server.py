"""sitl_mock.param_server: the PARAM protocol as the stacks serve it, and the controller flies what it serves."""

import math
import struct

import numpy as np
import pytest

from sitl_mock.autopilot import Autopilot
from sitl_mock.codec import Incoming
from sitl_mock.modes import ARDUPILOT, PX4
from sitl_mock.param_server import MAV_PARAM_TYPE_INT16, MAV_PARAM_TYPE_INT32, ParamServer
from sitl_mock.params import QUAD_PRESETS
from sitl_mock.vehicle import LocalSetpoint, VehicleSim
from sitl_mock.world import _make_setpoint


def msg(name, **fields):
    return Incoming(name, 0, 255, 190, {"target_system": 1, "target_component": 1, **fields})


class _Streams:
    def set_interval(self, msg_id, interval_us):
        return True

    def request(self, msg_id):
        return True


def _autopilot(flavour, tuning="stock", quad="px4"):
    vehicle = VehicleSim(QUAD_PRESETS[quad], flavour=flavour.name, tuning=tuning)
    vehicle.reset(0.0, np.array([0.0, 0.0, -5.0]), airborne=True)
    ap = Autopilot(flavour, vehicle, _make_setpoint, _Streams(), lambda *a: np.zeros(3), landed=False)
    return ap, vehicle


def test_read_by_name_and_by_index_answer_one_value_and_unknown_ones_nothing():
    ap, _ = _autopilot(ARDUPILOT)
    (pv,) = ap.handle(msg("PARAM_REQUEST_READ", param_id="WPNAV_SPEED", param_index=-1), 1.0)
    assert pv.name == "PARAM_VALUE" and pv.fields["param_id"] == "WPNAV_SPEED" and pv.fields["param_value"] == 1000.0
    names = sorted(ap.params)
    (by_index,) = ap.handle(msg("PARAM_REQUEST_READ", param_id="", param_index=names.index("ANGLE_MAX")), 1.0)
    assert by_index.fields["param_id"] == "ANGLE_MAX" and by_index.fields["param_count"] == len(names)
    assert ap.handle(msg("PARAM_REQUEST_READ", param_id="NOPE", param_index=-1), 1.0) == []
    assert ap.handle(msg("PARAM_REQUEST_READ", param_id="", param_index=len(names)), 1.0) == []
    assert ap.handle(msg("PARAM_REQUEST_READ", param_id="WPNAV_SPEED", param_index=-1, target_system=9), 1.0) == []


def test_ardupilot_c_casts_its_integer_angle_max():
    ap, _ = _autopilot(ARDUPILOT)
    (pv,) = ap.handle(msg("PARAM_REQUEST_READ", param_id="ANGLE_MAX", param_index=-1), 1.0)
    assert pv.fields["param_type"] == MAV_PARAM_TYPE_INT16 and pv.fields["param_value"] == 3000.0


def test_px4_packs_integers_bytewise():
    server = ParamServer("px4", {"MAV_SYS_ID": 3.0}, {"MAV_SYS_ID": MAV_PARAM_TYPE_INT32})
    pv = server.value_message("MAV_SYS_ID")
    raw = struct.pack("<f", pv.fields["param_value"])
    assert struct.unpack("<i", raw)[0] == 3 and pv.fields["param_value"] != 3.0


def test_list_answers_every_parameter_in_index_order():
    ap, _ = _autopilot(PX4)
    out = ap.handle(msg("PARAM_REQUEST_LIST"), 1.0)
    assert [m.fields["param_index"] for m in out] == list(range(len(ap.params)))
    assert [m.fields["param_id"] for m in out] == sorted(ap.params)


def test_set_echoes_the_value_in_force_and_refuses_absurd_limits():
    ap, _ = _autopilot(ARDUPILOT)
    (echo,) = ap.handle(msg("PARAM_SET", param_id="WPNAV_SPEED", param_value=500.0, param_type=9), 1.0)
    assert echo.fields["param_value"] == 500.0 and ap.params["WPNAV_SPEED"] == 500.0
    (echo,) = ap.handle(msg("PARAM_SET", param_id="WPNAV_SPEED", param_value=-3.0, param_type=9), 1.0)
    assert echo.fields["param_value"] == 500.0  # refused: unchanged, echoed
    (echo,) = ap.handle(msg("PARAM_SET", param_id="ANGLE_MAX", param_value=3000.5, param_type=MAV_PARAM_TYPE_INT16), 1.0)
    assert echo.fields["param_value"] == 3000.0
    assert ap.handle(msg("PARAM_SET", param_id="NOPE", param_value=1.0, param_type=9), 1.0) == []


def test_px4_serves_its_airframes_speed_and_tilt():
    ap, _ = _autopilot(PX4, quad="crazyflie")
    assert ap.params["MPC_XY_VEL_MAX"] == QUAD_PRESETS["crazyflie"].max_vel_xy_m_s
    assert ap.params["MPC_TILTMAX_AIR"] == pytest.approx(math.degrees(QUAD_PRESETS["crazyflie"].max_tilt_rad))


def _top_speed(vehicle, seconds=10.0):
    vehicle.set_setpoint(LocalSetpoint(position_ned_m=np.array([60.0, 0.0, -5.0])))
    top, t = 0.0, 0.0
    while t < seconds:
        t += 0.02
        vehicle.advance(t)
        v = vehicle.truth().v_ned_m_s
        top = max(top, math.hypot(v[0], v[1]))
    return top


@pytest.mark.parametrize("flavour,name,value", [(ARDUPILOT, "WPNAV_SPEED", 500.0), (PX4, "MPC_XY_VEL_MAX", 5.0)])
def test_the_controller_flies_the_speed_limit_it_serves(flavour, name, value):
    _, stock = _autopilot(flavour)
    assert _top_speed(stock) > 8.0  # the stock limit (10 / 12 m/s) is far above
    ap, vehicle = _autopilot(flavour)
    ap.handle(msg("PARAM_SET", param_id=name, param_value=value, param_type=9), 0.0)
    top = _top_speed(vehicle)
    assert 4.5 < top < 5.5, top  # 5 m/s, within the velocity loop's overshoot (PX4: ~6 %)


def test_ardupilot_at_stiff_tuning_serves_the_cascades_limits_not_guideds():
    ap, _ = _autopilot(ARDUPILOT, tuning="stiff")
    quad = QUAD_PRESETS["px4"]
    assert ap.params["WPNAV_SPEED"] == pytest.approx(100.0 * quad.max_vel_xy_m_s)
    assert ap.params["ANGLE_MAX"] == pytest.approx(100.0 * math.degrees(quad.max_tilt_rad))
    assert ap.params["WPNAV_ACCEL"] > 500.0 and ap.params["PSC_JERK_XY"] > 20.0  # no shaper: beyond GUIDED's stock
    stock, _ = _autopilot(ARDUPILOT, tuning="stock")
    assert (stock.params["WPNAV_SPEED"], stock.params["WPNAV_ACCEL"], stock.params["PSC_JERK_XY"],
            stock.params["ANGLE_MAX"]) == (1000.0, 250.0, 5.0, 3000.0)
