"""The simulated car's MAVLink output: its own system id, a scenario's trajectory, seeded noise.

Each sample comes from ``sitl_mock.car_sensor.CarSensor`` (taken at ``k / rate_hz`` of simulated
time, which the message timestamps carry; seeded noise, latency, jitter and loss from the
scenario's measurement model) and is published, when it arrives, as
FOLLOW_TARGET and GLOBAL_POSITION_INT around home (what a GPS car module sends), ODOMETRY in
the vehicle's local NED frame (a mocap-style setup) and ATTITUDE (heading), plus a 1 Hz
HEARTBEAT as MAV_TYPE_GROUND_ROVER. The car's trajectory is ENU in the vehicle's local frame
(origin at home); conversions go through ``link.frames``.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any, Iterable

import numpy as np

from link.frames import enu_to_ned, yaw_enu_to_ned
from sitl_mock import codec
from sitl_mock.car_sensor import CarSensor
from sitl_mock.codec import Outgoing
from sitl_mock.telemetry import LocalTangent

CAR_MESSAGES = ("FOLLOW_TARGET", "GLOBAL_POSITION_INT", "ODOMETRY", "ATTITUDE")
# FOLLOW_TARGET.est_capabilities bits: position, velocity, acceleration, attitude, rates.
_CAP_POS, _CAP_VEL, _CAP_ACC, _CAP_ATT, _CAP_RATES = 1, 2, 4, 8, 16


class CarPublisherError(ValueError):
    """Bad publisher configuration (rate, message names, identity)."""


def _enu3(v) -> np.ndarray:
    """The car's planar (2,) ENU vectors as (3,) with zero Up (a (3,) input passes through)."""
    a = np.asarray(v, dtype=float).reshape(-1)
    return a if a.shape == (3,) else np.array([a[0], a[1], 0.0])


def _quat_from_yaw(yaw_rad: float) -> list[float]:
    return [math.cos(yaw_rad / 2.0), 0.0, 0.0, math.sin(yaw_rad / 2.0)]


class CarPublisher:
    """Publishes a scenario car's sensed state as MAVLink messages.

    Noise, latency, jitter and loss come from ``sitl_mock.car_sensor.CarSensor`` with the
    scenario's measurement model, so the MAVLink car and the in-process ``chase sim`` see the
    same samples for the same seed.

    Parameters
    ----------
    scenario : Scenario
        ``scenario.car`` (trajectory) and ``scenario.measurement`` (the sensor model).
    tangent : LocalTangent
        Home's tangent plane, for lat/lon/alt.
    rate_hz : float or None
        Publication rate; None keeps the scenario's measurement rate.
    seed : int
        Seed of the sensor's noise and loss.
    messages : iterable of str
        Which of ``CAR_MESSAGES`` to send per sample.
    heartbeat_hz : float
        Rate of the car's own HEARTBEAT.
    """

    def __init__(self, scenario: Any, tangent: LocalTangent, *, rate_hz: float | None = None, seed: int = 0,
                 messages: Iterable[str] = CAR_MESSAGES, heartbeat_hz: float = 1.0) -> None:
        model = scenario.measurement
        if rate_hz is not None:
            if not (math.isfinite(rate_hz) and 0.1 <= rate_hz <= 500.0):
                raise CarPublisherError(f"car rate must be in [0.1, 500] Hz, got {rate_hz}")
            model = dataclasses.replace(model, rate_hz=float(rate_hz))
        self.messages = tuple(messages)
        unknown = [m for m in self.messages if m not in CAR_MESSAGES]
        if unknown:
            raise CarPublisherError(f"car cannot publish {unknown}; choose from {CAR_MESSAGES}")
        if not (math.isfinite(heartbeat_hz) and heartbeat_hz > 0.0):
            raise CarPublisherError(f"car heartbeat rate must be positive, got {heartbeat_hz}")
        self.scenario = scenario
        self.model = model
        self.tangent = tangent
        self.rate_hz = float(model.rate_hz)
        self.heartbeat_interval_s = 1.0 / heartbeat_hz
        self.sensor = CarSensor(model, scenario.car, seed=seed)
        self._next_hb = 0.0

    def due(self, t_s: float) -> list[Outgoing]:
        """Messages of every sample that arrived by ``t_s`` (plus the car's HEARTBEAT when due)."""
        out: list[Outgoing] = []
        if t_s + 1e-9 >= self._next_hb:
            self._next_hb += self.heartbeat_interval_s
            out.append(Outgoing("HEARTBEAT", {"type": codec.MAV_TYPE_GROUND_ROVER,
                                              "autopilot": codec.MAV_AUTOPILOT_INVALID, "base_mode": 0,
                                              "custom_mode": 0, "system_status": codec.MAV_STATE_ACTIVE,
                                              "mavlink_version": 3}))
        for sample in self.sensor.poll(t_s):
            out.extend(self._messages(sample.t_stamp_s, _enu3(sample.p_enu_m), _enu3(sample.v_enu_m_s),
                                      sample.heading_rad, sample.yaw_rate_rad_s))
        return out

    def _messages(self, t_s: float, p_enu, v_enu, heading_enu: float, yaw_rate_enu: float) -> list[Outgoing]:
        p_ned = enu_to_ned(p_enu)
        v_ned = enu_to_ned(v_enu)
        yaw_ned = yaw_enu_to_ned(heading_enu)
        # ENU counter-clockwise yaw rate is NED clockwise rate with the opposite sign.
        r_ned = -yaw_rate_enu if math.isfinite(yaw_rate_enu) else 0.0
        lat, lon, alt = self.tangent.ned_to_geodetic(p_ned)
        t_ms = int(round(t_s * 1000.0))
        pos_var = float(self.model.pos_noise_m) ** 2
        out = []
        for name in self.messages:
            if name == "FOLLOW_TARGET":
                # No acceleration estimate: a car's sensor measures position, velocity, heading.
                caps = _CAP_POS | _CAP_VEL | _CAP_ATT | (_CAP_RATES if math.isfinite(yaw_rate_enu) else 0)
                out.append(Outgoing(name, {
                    "timestamp": t_ms, "est_capabilities": caps, "lat": int(round(lat * 1e7)),
                    "lon": int(round(lon * 1e7)), "alt": float(alt), "vel": [float(x) for x in v_ned],
                    "acc": [0.0, 0.0, 0.0], "attitude_q": _quat_from_yaw(yaw_ned),
                    "rates": [0.0, 0.0, r_ned], "position_cov": [pos_var, pos_var, pos_var], "custom_state": 0}))
            elif name == "GLOBAL_POSITION_INT":
                out.append(Outgoing(name, {
                    "time_boot_ms": t_ms, "lat": int(round(lat * 1e7)), "lon": int(round(lon * 1e7)),
                    "alt": int(round(alt * 1000.0)), "relative_alt": int(round(-p_ned[2] * 1000.0)),
                    "vx": int(round(v_ned[0] * 100.0)), "vy": int(round(v_ned[1] * 100.0)),
                    "vz": int(round(v_ned[2] * 100.0)),
                    "hdg": int(round(math.degrees(yaw_ned) % 360.0 * 100.0)) % 36000}))
            elif name == "ODOMETRY":
                c, s = math.cos(yaw_ned), math.sin(yaw_ned)
                v_body = [c * v_ned[0] + s * v_ned[1], -s * v_ned[0] + c * v_ned[1], float(v_ned[2])]
                nan21 = [math.nan] * 21
                pose_cov = [math.nan] * 21
                pose_cov[0] = pose_cov[6] = pose_cov[11] = pos_var
                out.append(Outgoing(name, {
                    "time_usec": int(round(t_s * 1e6)), "frame_id": codec.MAV_FRAME_LOCAL_NED,
                    "child_frame_id": 12, "x": float(p_ned[0]), "y": float(p_ned[1]), "z": float(p_ned[2]),
                    "q": _quat_from_yaw(yaw_ned), "vx": float(v_body[0]), "vy": float(v_body[1]),
                    "vz": float(v_body[2]), "rollspeed": 0.0, "pitchspeed": 0.0,
                    "yawspeed": r_ned if math.isfinite(yaw_rate_enu) else math.nan,
                    "pose_covariance": pose_cov, "velocity_covariance": nan21, "reset_counter": 0,
                    "estimator_type": codec.MAV_ESTIMATOR_TYPE_VIO, "quality": 100}))
            elif name == "ATTITUDE":
                out.append(Outgoing(name, {
                    "time_boot_ms": t_ms, "roll": 0.0, "pitch": 0.0, "yaw": float(yaw_ned),
                    "rollspeed": 0.0, "pitchspeed": 0.0, "yawspeed": r_ned}))
        return out
