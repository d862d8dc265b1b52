"""Which setpoint the loop streams this cycle (DESIGN.md §3 "Setpoints"): a pure function of its inputs.

In the states that stream the MPC (`SetpointKind.CHASE` / ``PREDICTION``) with a plan: the plan
sampled at ``now + lead`` (position, velocity, ``g*tilt`` acceleration; the lead is the link
latency plus half a period, which centres the autopilot's hold of the setpoint) and the held
yaw, turned toward the car's predicted position when ``planner.yaw_mode`` is ``car``. Otherwise
the latched hold point at rest; climbing, a ramp toward it at the planner's vertical speed limit
from the last setpoint sent (not a jump the gate refuses).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from companion.camera import limit_yaw_rate, predicted_car_xy
from companion.config import ChaseConfig
from companion.mission import SetpointKind
from link.ports import SetpointEnu
from planner.setpoint import PlanSample, sample_plan, yaw_toward
from planner.types import PlanResult


@dataclass(frozen=True)
class SetpointChoice:
    """The setpoint to gate and send, what to log as the cycle's setpoint, and the yaw to hold from now on."""

    setpoint: SetpointEnu
    sample: PlanSample
    hold_yaw_rad: float | None


def choose_setpoint(cfg: ChaseConfig, kind: SetpointKind, now_s: float, plan: PlanResult | None, lead_s: float,
                    hold_point_m: np.ndarray, hold_yaw_rad: float | None,
                    last_sent: SetpointEnu | None) -> SetpointChoice:
    """This cycle's setpoint (module docstring); ``hold_point_m`` (ENU, m) must be latched already."""
    yaw = hold_yaw_rad
    if kind in (SetpointKind.CHASE, SetpointKind.PREDICTION) and plan is not None:
        # The autopilot holds each setpoint for one period after it arrives: the plan's state in
        # the middle of that interval is the zero-order hold with the least error (circle over
        # MAVLink, both flavours: max 0.017 m whatever the cycle's phase against the autopilot's
        # loop, against 0.015-0.027 m sampling at arrival).
        s = sample_plan(plan, now_s + lead_s, cfg.planner.model.mass_kg, cfg.planner.model.g_m_s2,
                        cfg.planner.setpoint_accel_lead_s)
        if cfg.planner.yaw_mode == "car" and plan.prediction is not None and yaw is not None:
            # Toward the car's predicted position when the setpoint applies, turning at most
            # planner.yaw_rate_max_rad_s since the last setpoint sent (companion.camera, issue 12).
            target = yaw_toward(s.p_m, predicted_car_xy(plan.prediction, now_s + lead_s), yaw,
                                cfg.planner.yaw_min_distance_m)
            dt = now_s - last_sent.t_s if last_sent is not None else math.inf
            yaw = limit_yaw_rate(yaw, target, cfg.planner.yaw_rate_max_rad_s, dt)
        return SetpointChoice(SetpointEnu(now_s, s.p_m, s.v_m_s, s.a_m_s2, yaw), s, yaw)
    p, v = np.array(hold_point_m, dtype=float), np.zeros(3)
    # What was sent has a position (a gated setpoint or a hold, companion.setpoint_gate).
    if kind is SetpointKind.CLIMB and last_sent is not None and last_sent.position_m is not None:
        vz = cfg.planner.mpc.limits.v_z_max_m_s
        last_z = float(last_sent.position_m[2])
        dz = p[2] - last_z
        step = vz * max(now_s - last_sent.t_s, 0.0)
        if abs(dz) > step:
            p[2] = last_z + math.copysign(step, dz)
            v[2] = math.copysign(vz, dz)
    return SetpointChoice(SetpointEnu(now_s, p, v, None, yaw), PlanSample(now_s, p.copy(), v.copy(), np.zeros(3)), yaw)
