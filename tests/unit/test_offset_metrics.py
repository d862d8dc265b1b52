"""companion/metrics.py for issue 12: error against the offset point, the offset frame's heading error, pointing."""

from __future__ import annotations

import math

import numpy as np
import pytest

from companion.metrics import (
    offset_frame_summary,
    offset_known,
    offset_target_xy,
    planner_offset_xy,
    pointing_summary,
)
from planner.config import OffsetConfig
from planner.offset import FollowOffset


def test_offset_target_is_the_true_car_plus_the_planners_offset_interpolated():
    rows = [{"t": 0.0, "off_x": 0.0, "off_y": -5.0}, {"t": 1.0, "off_x": math.nan, "off_y": math.nan},
            {"t": 2.0, "off_x": 2.0, "off_y": -5.0}]
    t = np.array([-1.0, 0.5, 1.0, 2.0, 3.0])
    np.testing.assert_allclose(planner_offset_xy(t, rows), [[0, -5], [0.5, -5], [1.0, -5], [2, -5], [2, -5]])
    car = np.tile([1.0, 1.0], (5, 1))
    np.testing.assert_allclose(offset_target_xy(t, car, rows)[1], [1.5, -4.0])


def test_without_offset_columns_the_target_is_the_car_itself():
    car = np.array([[1.0, 2.0], [3.0, 4.0]])
    assert np.array_equal(offset_target_xy([0.0, 1.0], car, [{"t": 0.0}, {"t": 1.0}]), car)


def test_a_turning_offset_is_not_known_past_the_last_planning_row_and_an_overhead_one_everywhere():
    rows = [{"t": 0.0, "off_x": 0.0, "off_y": -5.0}, {"t": 1.0, "off_x": math.nan, "off_y": math.nan},
            {"t": 2.0, "off_x": 2.0, "off_y": -5.0}, {"t": 3.0}]
    t = np.array([-1.0, 0.5, 2.0, 2.01, 3.0])
    assert offset_known(t, rows).tolist() == [True, True, True, False, False]
    above = [{"t": 0.0, "off_x": 0.0, "off_y": 0.0, "off_z": 2.0}, {"t": 1.0, "off_x": 0.0, "off_y": 0.0}]
    assert offset_known(t, above).all() and offset_known(t, [{"t": 0.0}]).all()


def test_offset_frame_error_is_the_planners_offset_against_the_true_heading():
    fo = FollowOffset(OffsetConfig(behind_m=5.0, up_m=3.0), 2.0)
    t = np.arange(0.0, 5.0, 0.01)
    car = np.stack([t, np.zeros_like(t)], axis=1)  # east at 1 m/s
    v = np.tile([1.0, 0.0], (t.size, 1))
    rows = [{"t": x, "off_x": -5.0 * math.cos(0.01), "off_y": -5.0 * math.sin(0.01)} for x in t[::4]]  # 10 mrad off
    s = offset_frame_summary(t, car, v, rows, fo, 1.0)
    assert s.rms_m == pytest.approx(0.05, rel=0.01)
    assert offset_frame_summary(t, car, v, rows, FollowOffset(OffsetConfig(), 2.0), 1.0) is None  # nothing to turn


def test_pointing_summary_over_the_steady_state_and_none_without_a_gimbal():
    rows = [{"t": 0.1 * k, "pointing_err_deg": 50.0 if k < 100 else 1.0} for k in range(300)]
    p = pointing_summary(rows, 0.0, 10.0)
    assert (p.rms_deg, p.p95_deg, p.max_deg, p.samples) == (1.0, 1.0, 1.0, 200)
    assert pointing_summary([{"t": 0.0}], 0.0) is None
