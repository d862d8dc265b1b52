"""companion/autopilot_limits.py: min(config, autopilot) per limit, units converted once, garbage refused."""

import logging
import math

import pytest

from companion.autopilot_limits import format_limits, param_names, read_autopilot_limits, resolve_limits
from link.fake_autopilot import FakeAutopilot
from link.ports import Flavour
from planner.config import AutopilotLimitsConfig

from companion.clock import SimClock

CFG = AutopilotLimitsConfig()  # 12 m/s, 3.58 m/s^2, 29.43 m/s^3, 45 deg
ARDU_STOCK = {"WPNAV_SPEED": 1000.0, "WPNAV_ACCEL": 250.0, "PSC_JERK_XY": 5.0, "ANGLE_MAX": 3000.0}


def test_ardupilot_stock_parameters_give_its_guided_limits_in_si():
    out = resolve_limits(CFG, Flavour.ARDUPILOT, ARDU_STOCK).limits
    assert out.speed_max_m_s == pytest.approx(10.0)
    assert out.accel_max_m_s2 == pytest.approx(2.5)
    assert out.jerk_max_m_s3 == pytest.approx(5.0)
    assert out.tilt_max_rad == pytest.approx(math.radians(30.0))


def test_a_limit_is_never_above_the_config_nor_the_autopilot():
    low = AutopilotLimitsConfig(speed_max_m_s=4.0, accel_max_m_s2=3.58, jerk_max_m_s3=29.43, tilt_max_rad=0.7854)
    res = resolve_limits(low, Flavour.ARDUPILOT, {**ARDU_STOCK, "WPNAV_SPEED": 500.0})
    assert res.limits.speed_max_m_s == 4.0  # the config is lower
    d = {x.limit: x for x in res.detail}
    assert d["speed_max_m_s"].source == "config" and d["speed_max_m_s"].autopilot == pytest.approx(5.0)
    assert d["accel_max_m_s2"].source == "autopilot" and d["accel_max_m_s2"].param == "WPNAV_ACCEL"


def test_a_parameter_that_did_not_answer_keeps_the_config_and_says_so_once(caplog):
    with caplog.at_level(logging.INFO, logger="companion"):
        res = resolve_limits(CFG, Flavour.ARDUPILOT, {"WPNAV_SPEED": 500.0})
    assert res.limits.speed_max_m_s == pytest.approx(5.0)
    assert res.limits.accel_max_m_s2 == CFG.accel_max_m_s2 and res.limits.jerk_max_m_s3 == CFG.jerk_max_m_s3
    lines = [r.getMessage() for r in caplog.records if "WPNAV_ACCEL" in r.getMessage() and "not answered" in r.getMessage()]
    assert len(lines) == 1


@pytest.mark.parametrize("bad", [math.nan, -500.0, 0.0, 1e9, math.inf])
def test_garbage_values_are_refused_with_a_log_line_and_never_used(caplog, bad):
    with caplog.at_level(logging.WARNING, logger="companion"):
        res = resolve_limits(CFG, Flavour.ARDUPILOT, {**ARDU_STOCK, "WPNAV_SPEED": bad})
    assert res.limits.speed_max_m_s == CFG.speed_max_m_s
    assert any("WPNAV_SPEED" in r.getMessage() and "ignored" in r.getMessage() for r in caplog.records)
    d = {x.limit: x for x in res.detail}
    assert d["speed_max_m_s"].source == "config" and "refused" in d["speed_max_m_s"].note


def test_a_value_the_link_could_not_decode_is_refused():
    res = resolve_limits(CFG, Flavour.ARDUPILOT, ARDU_STOCK | {}, refused={"ANGLE_MAX": "not an integer"})
    assert res.limits.tilt_max_rad == CFG.tilt_max_rad


def test_a_newer_arducopters_atc_angle_max_in_degrees_is_the_fallback():
    values = {k: v for k, v in ARDU_STOCK.items() if k != "ANGLE_MAX"} | {"ATC_ANGLE_MAX": 25.0}
    assert resolve_limits(CFG, Flavour.ARDUPILOT, values).limits.tilt_max_rad == pytest.approx(math.radians(25.0))


def test_px4_speed_and_tilt_apply_and_its_auto_mode_shaping_is_reported_not_applied():
    values = {"MPC_XY_VEL_MAX": 5.0, "MPC_ACC_HOR": 3.0, "MPC_JERK_AUTO": 4.0, "MPC_TILTMAX_AIR": 35.0}
    res = resolve_limits(CFG, Flavour.PX4, values)
    assert res.limits.speed_max_m_s == 5.0 and res.limits.tilt_max_rad == pytest.approx(math.radians(35.0))
    assert res.limits.accel_max_m_s2 == CFG.accel_max_m_s2 and res.limits.jerk_max_m_s3 == CFG.jerk_max_m_s3
    d = {x.limit: x for x in res.detail}
    assert d["accel_max_m_s2"].autopilot == 3.0 and "not applied" in d["accel_max_m_s2"].note
    assert "MPC_JERK_MAX" in param_names(Flavour.PX4)


def test_status_dict_and_line_name_each_limit_and_its_source():
    res = resolve_limits(CFG, Flavour.ARDUPILOT, {**ARDU_STOCK, "WPNAV_SPEED": 500.0})
    d = res.as_dict()
    assert d["speed_max_m_s"]["in_force"] == pytest.approx(5.0) and d["speed_max_m_s"]["param"] == "WPNAV_SPEED"
    line = format_limits(d)
    assert "speed 5 m/s (WPNAV_SPEED)" in line and "tilt 30 deg (ANGLE_MAX)" in line


def test_an_adapter_without_parameters_keeps_the_config():
    ap = FakeAutopilot(SimClock())
    res = read_autopilot_limits(ap, CFG, Flavour.ARDUPILOT)
    assert res.limits == CFG and ap.param_reads == [param_names(Flavour.ARDUPILOT)]
    ap.params = {"WPNAV_SPEED": 300.0}
    assert read_autopilot_limits(ap, CFG, Flavour.ARDUPILOT).limits.speed_max_m_s == pytest.approx(3.0)
    assert read_autopilot_limits(object(), CFG, Flavour.ARDUPILOT).limits == CFG
