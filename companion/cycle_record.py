"""The run log's record: the columns of ``cycles.csv`` and of ``chase sim``'s run.csv (`companion.runlog`).

One home for what a logged planning step holds, so the flight service (`companion.loop`) and the
simulators (`companion.sim`, `companion.mavlink_sim`) share it without the service loading the
simulator (issue 10: ``chase run`` must not import sitl_mock).
"""

from __future__ import annotations

import math

import numpy as np

from planner.setpoint import PlanSample
from planner.types import PlanResult

# chase sim's run.csv: the quad, the car, the prediction, the planner's result and the setpoint (ENU, m, m/s).
RUN_COLUMNS = (
    "t",
    "quad_x",
    "quad_y",
    "quad_z",
    "quad_vx",
    "quad_vy",
    "quad_vz",
    "car_x",
    "car_y",
    "car_vx",
    "car_vy",
    "meas_x",
    "meas_y",
    "pred_x",
    "pred_y",
    "status",
    "hard_feasible",
    "solve_ms",
    "iterations",
    "sp_x",
    "sp_y",
    "sp_z",
    "sp_vx",
    "sp_vy",
    "sp_vz",
    "sp_ax",
    "sp_ay",
    "sp_az",
    "off_x",
    "off_y",
    "off_z",
)

# chase sim's run.csv columns first (same meaning; quad_* are the vehicle estimate, car_* the ground
# truth when a simulator gives it, else the car estimate), then the estimate, freshness, slack,
# mission and timing of each planning step; truth_quad_* only in simulation. latency_ms is how
# far ahead of t the setpoint was sampled (`ChaseLoop.setpoint_lead_s`: what a replay needs),
# link_latency_ms the TIMESYNC one-way estimate.
CYCLE_COLUMNS = RUN_COLUMNS + (
    "est_x",
    "est_y",
    "est_vx",
    "est_vy",
    "est_heading",
    "est_yaw_rate",
    "car_freshness",
    "target_age_s",
    "slack_used",
    "x0_from_plan",
    "mission",
    "mode",
    "latency_ms",
    "link_latency_ms",
    "late_cycles",
    "truth_quad_x",
    "truth_quad_y",
    "pointing_err_deg",
)


def quad_columns(x: np.ndarray) -> dict:
    """The ``quad_*`` columns from the paper's 10-state X (DESIGN.md §2 order)."""
    return {"quad_x": x[0], "quad_y": x[4], "quad_z": x[8], "quad_vx": x[1], "quad_vy": x[5], "quad_vz": x[9]}


def setpoint_columns(s: PlanSample) -> dict:
    """The ``sp_*`` columns: a setpoint's position, velocity and acceleration (ENU)."""
    return {"sp_x": s.p_m[0], "sp_y": s.p_m[1], "sp_z": s.p_m[2], "sp_vx": s.v_m_s[0], "sp_vy": s.v_m_s[1],
            "sp_vz": s.v_m_s[2], "sp_ax": s.a_m_s2[0], "sp_ay": s.a_m_s2[1], "sp_az": s.a_m_s2[2]}


def offset_columns(plan: PlanResult) -> dict:
    """The ``off_*`` columns: the planner's follow offset now (ENU, m; planner/offset.py), NaN for a hold."""
    off = plan.offset_enu_m[0] if plan.offset_enu_m is not None else (math.nan,) * 3
    return {"off_x": off[0], "off_y": off[1], "off_z": off[2]}
