"""Keeping the camera on the car (issue 12, "Camera pointing").

Two actuators point the camera: the vehicle's yaw (``planner.yaw_mode: car``, at most
``planner.yaw_rate_max_rad_s``, `limit_yaw_rate`) and a gimbal, pointed through MAVLink
Gimbal Protocol v2 (`link.gimbal`: GIMBAL_MANAGER_SET_PITCHYAW, earth-frame yaw). Both aim at
where the car will be when the command takes effect: ``now + lead`` (the setpoint's lead, the
link latency plus half a period, plus ``camera.extra_lead_s`` for the gimbal's own lag), on the
planner's car prediction, from where the vehicle estimate says the quad will be then.

The camera is taken to sit at the vehicle's centre: a real one hangs a few centimetres below
it, which at the chase's 3-6 m is well under a tenth of a degree of the pointing error; it is
ignored here and in the error the simulation measures (`pointing_error_rad`).

Aim math is pure (arrays in, angles out, ENU with angles from +x counter-clockwise); the NED
heading MAVLink wants is made in `link/` (`link.frames`) at the boundary.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass
from typing import ClassVar

import numpy as np

from link.frames import wrap_angle
from link.ports import LinkError
from planner.types import CarPrediction, PlanResult

_log = logging.getLogger("companion")


@dataclass(frozen=True)
class CameraConfig:
    """The ``camera`` section: the gimbal the companion points (default off)."""

    gimbal: bool = False  # send GIMBAL_MANAGER_SET_PITCHYAW each setpoint while the chase streams
    gimbal_device_id: int = 0  # 0: every gimbal of the autopilot's manager
    target_height_m: float = 0.0  # aim this high above the car's ground (0: the car's ground point)
    extra_lead_s: float = 0.0  # added to the setpoint's lead: the gimbal's own lag, s
    pitch_min_rad: float = -1.5708  # the gimbal's pitch range (positive up); aims are clamped into it
    pitch_max_rad: float = 0.5236

    RANGES: ClassVar[dict[str, str]] = {
        "gimbal_device_id": "[0, 255]", "target_height_m": "[0, 10]", "extra_lead_s": "[0, 1]",
        "pitch_min_rad": "[-1.5708, 1.5708]", "pitch_max_rad": "[-1.5708, 1.5708]",
    }

    def validate(self) -> None:
        if not (math.isfinite(self.target_height_m) and math.isfinite(self.extra_lead_s)):
            raise ValueError("target_height_m: must be finite")
        if not -math.pi / 2 - 1e-4 <= self.pitch_min_rad < self.pitch_max_rad <= math.pi / 2 + 1e-4:
            raise ValueError(f"pitch_min_rad: need -pi/2 <= pitch_min_rad < pitch_max_rad <= pi/2, got "
                             f"{self.pitch_min_rad} and {self.pitch_max_rad}")


@dataclass(frozen=True)
class Aim:
    """Where the camera should look: ``pitch_rad`` from the horizon (positive up), ``yaw_rad``
    earth-frame ENU (from +x counter-clockwise); ``t_s`` the time it is for."""

    t_s: float
    pitch_rad: float
    yaw_rad: float


def aim_at(camera_p_m, target_p_m) -> tuple[float, float]:
    """(pitch, yaw) pointing from ``camera_p_m`` to ``target_p_m`` (3,) ENU, rad.

    Straight above the target the yaw is undefined: 0 is returned (any yaw looks straight down).
    """
    d = np.asarray(target_p_m, dtype=float) - np.asarray(camera_p_m, dtype=float)
    if d.shape != (3,) or not np.all(np.isfinite(d)):
        raise ValueError(f"aim_at: expected two finite (3,) positions, got {camera_p_m!r}, {target_p_m!r}")
    horizontal = math.hypot(d[0], d[1])
    yaw = math.atan2(d[1], d[0]) if horizontal > 1e-9 else 0.0
    return math.atan2(d[2], horizontal), yaw


def camera_axis(pitch_rad: float, yaw_rad: float) -> np.ndarray:
    """The unit vector (ENU) a camera at ``pitch_rad`` (up from the horizon) and ENU ``yaw_rad`` looks along."""
    c = math.cos(pitch_rad)
    return np.array([c * math.cos(yaw_rad), c * math.sin(yaw_rad), math.sin(pitch_rad)])


def pointing_error_rad(axis_enu, camera_p_m, target_p_m) -> float:
    """Angle between the camera axis and the line from the camera to the target, rad (NaN when undefined)."""
    a = np.asarray(axis_enu, dtype=float)
    d = np.asarray(target_p_m, dtype=float) - np.asarray(camera_p_m, dtype=float)
    na, nd = float(np.linalg.norm(a)), float(np.linalg.norm(d))
    if not (na > 0.0 and nd > 1e-9 and math.isfinite(na) and math.isfinite(nd)):
        return math.nan
    # atan2 of |cross| and dot: accurate at small angles, where acos of a ratio is not.
    return math.atan2(float(np.linalg.norm(np.cross(a, d))), float(np.dot(a, d)))


def predicted_car_xy(prediction: CarPrediction, t_s: float) -> np.ndarray:
    """The predicted car position (2,) at ``t_s``, interpolated between the horizon's stages
    (held at its ends)."""
    p = np.asarray(prediction.p_m, dtype=float)
    tau = (t_s - prediction.t_s) / prediction.dt_s
    n = p.shape[0] - 1
    if tau <= 0.0:
        return p[0].copy()
    if tau >= n:
        return p[-1].copy()
    k = int(tau)
    s = tau - k
    return (1.0 - s) * p[k] + s * p[k + 1]


def limit_yaw_rate(previous_rad: float, target_rad: float, rate_max_rad_s: float, dt_s: float) -> float:
    """``target_rad`` reached from ``previous_rad`` turning at most ``rate_max_rad_s`` for ``dt_s``
    (the short way round), wrapped."""
    if not math.isfinite(previous_rad):
        return wrap_angle(target_rad)
    step = rate_max_rad_s * max(dt_s, 0.0)
    return wrap_angle(previous_rad + min(max(wrap_angle(target_rad - previous_rad), -step), step))


def aim_from_plan(plan: PlanResult, t_s: float, quad_p_m, quad_v_m_s, lead_s: float, cfg: CameraConfig) -> Aim | None:
    """The aim at ``t_s + lead_s``: from the quad estimate moved by its velocity to the car's
    prediction then (at ``cfg.target_height_m``); None without a prediction or when not finite."""
    if plan.prediction is None:
        return None
    t_aim = t_s + lead_s
    cam = np.asarray(quad_p_m, dtype=float) + lead_s * np.asarray(quad_v_m_s, dtype=float)
    car = predicted_car_xy(plan.prediction, t_aim)
    target = np.array([car[0], car[1], cfg.target_height_m])
    if not (np.all(np.isfinite(cam)) and np.all(np.isfinite(target))):
        return None
    pitch, yaw = aim_at(cam, target)
    return Aim(t_aim, min(max(pitch, cfg.pitch_min_rad), cfg.pitch_max_rad), yaw)


class GimbalPointer:
    """Sends the aim to the autopilot's gimbal manager every setpoint cycle (``camera.gimbal``).

    Autopilot adapters without ``send_gimbal_pitchyaw`` are skipped, said once. A link
    error is counted and logged once: the camera is never a reason to stop the chase.
    """

    def __init__(self, cfg: CameraConfig) -> None:
        self.cfg = cfg
        self.sent = 0
        self.errors = 0
        self.last: Aim | None = None
        self._warned = False

    def point(self, autopilot, plan: PlanResult | None, t_s: float, quad_p_m, quad_v_m_s, lead_s: float) -> Aim | None:
        if plan is None:
            return None
        aim = aim_from_plan(plan, t_s, quad_p_m, quad_v_m_s, lead_s + self.cfg.extra_lead_s, self.cfg)
        if aim is None:
            return None
        send = getattr(autopilot, "send_gimbal_pitchyaw", None)
        if send is None:
            if not self._warned:
                _log.warning("camera.gimbal is on but this autopilot adapter cannot point a gimbal")
                self._warned = True
            return aim
        try:
            send(aim.pitch_rad, aim.yaw_rad, self.cfg.gimbal_device_id)
            self.sent += 1
            self.last = aim
        except LinkError as exc:
            self.errors += 1
            if not self._warned:
                _log.warning("gimbal command not sent: %s (further failures only counted)", exc)
                self._warned = True
        return aim
