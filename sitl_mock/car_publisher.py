"""The simulated car's MAVLink output: its own system id, a scenario's trajectory, seeded noise.

Each sample is taken at ``k / rate_hz`` of simulated time (the message timestamps say so), gets
Gaussian noise from the scenario's measurement model, and is released after the model's
latency plus jitter, unless dropped with its loss probability. It is published as
FOLLOW_TARGET and GLOBAL_POSITION_INT around home (what a GPS car module sends), ODOMETRY in
the vehicle's local NED frame (a mocap-style setup) and ATTITUDE (heading), plus a 1 Hz
HEARTBEAT as MAV_TYPE_GROUND_ROVER. The car's trajectory is ENU in the vehicle's local frame
(origin at home); conversions go through ``link.frames``.
"""

from __future__ import annotations

import heapq
import math
from typing import Any, Iterable

import numpy as np

from link.frames import enu_to_ned, yaw_enu_to_ned
from sitl_mock import codec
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
    """Publishes a scenario car's noisy state as MAVLink messages at a fixed rate.

    Parameters
    ----------
    scenario : Scenario
        ``scenario.car.state(t_s) -> CarTruth`` and ``scenario.measurement`` (noise, latency,
        jitter, loss, reports_yaw_rate).
    tangent : LocalTangent
        Home's tangent plane, for lat/lon/alt.
    rate_hz : float or None
        Publication rate; None uses the scenario's measurement rate (10 Hz if it has none).
    seed : int
        Seed of the measurement noise and loss.
    messages : iterable of str
        Which of ``CAR_MESSAGES`` to send per sample.
    """

    def __init__(self, scenario: Any, tangent: LocalTangent, *, rate_hz: float | None = None, seed: int = 0,
                 messages: Iterable[str] = CAR_MESSAGES, heartbeat_hz: float = 1.0) -> None:
        meas = scenario.measurement
        rate = float(rate_hz if rate_hz is not None else (getattr(meas, "rate_hz", None) or 10.0))
        if not (math.isfinite(rate) and 0.1 <= rate <= 500.0):
            raise CarPublisherError(f"car rate must be in [0.1, 500] Hz, got {rate}")
        self.messages = tuple(messages)
        unknown = [m for m in self.messages if m not in CAR_MESSAGES]
        if unknown:
            raise CarPublisherError(f"car cannot publish {unknown}; choose from {CAR_MESSAGES}")
        self.scenario = scenario
        self.meas = meas
        self.tangent = tangent
        self.rate_hz = rate
        self.heartbeat_interval_s = 1.0 / heartbeat_hz
        self._rng = np.random.default_rng(np.random.SeedSequence([int(seed), 0xCA2]))
        self._k = 0
        self._next_hb = 0.0
        self._queue: list[tuple[float, int, list[Outgoing]]] = []
        self._seq = 0
        self.samples = 0
        self.dropped = 0

    def due(self, t_s: float) -> list[Outgoing]:
        """Messages whose (sampled, delayed) release time is at or before ``t_s``."""
        while self._k / self.rate_hz <= t_s + 1e-9:
            t_meas = self._k / self.rate_hz
            self._k += 1
            self._sample(t_meas)
        out: list[Outgoing] = []
        if t_s + 1e-9 >= self._next_hb:
            self._next_hb += self.heartbeat_interval_s
            out.append(Outgoing("HEARTBEAT", {"type": codec.MAV_TYPE_GROUND_ROVER,
                                              "autopilot": codec.MAV_AUTOPILOT_INVALID, "base_mode": 0,
                                              "custom_mode": 0, "system_status": codec.MAV_STATE_ACTIVE,
                                              "mavlink_version": 3}))
        while self._queue and self._queue[0][0] <= t_s + 1e-9:
            out.extend(heapq.heappop(self._queue)[2])
        return out

    def _sample(self, t_meas: float) -> None:
        m = self.meas
        truth = self.scenario.car.state(t_meas)
        # Draw every random number every sample: the noise of one field does not depend on
        # whether another is configured.
        n_pos = self._rng.standard_normal(3)
        n_vel = self._rng.standard_normal(3)
        n_head, n_jit, u_loss = self._rng.standard_normal(), self._rng.standard_normal(), self._rng.random()
        self.samples += 1
        if u_loss < float(m.loss):
            self.dropped += 1
            return
        p_enu = _enu3(truth.p_enu_m) + float(m.pos_noise_m) * n_pos * np.array([1.0, 1.0, 0.5])
        v_enu = _enu3(truth.v_enu_m_s) + float(m.vel_noise_m_s) * n_vel * np.array([1.0, 1.0, 0.0])
        heading = float(truth.heading_rad) + float(m.heading_noise_rad) * n_head
        yaw_rate = float(truth.yaw_rate_rad_s) if m.reports_yaw_rate else math.nan
        delay = max(0.0, float(m.latency_s) + float(m.jitter_s) * n_jit)
        msgs = self._messages(t_meas, p_enu, v_enu, _enu3(truth.a_enu_m_s2), heading, yaw_rate)
        heapq.heappush(self._queue, (t_meas + delay, self._seq, msgs))
        self._seq += 1

    def _messages(self, t_s: float, p_enu, v_enu, a_enu, heading_enu: float, yaw_rate_enu: float) -> list[Outgoing]:
        p_ned = enu_to_ned(p_enu)
        v_ned = enu_to_ned(v_enu)
        a_ned = enu_to_ned(a_enu)
        yaw_ned = yaw_enu_to_ned(heading_enu)
        # ENU counter-clockwise yaw rate is NED clockwise rate with the opposite sign.
        r_ned = -yaw_rate_enu if math.isfinite(yaw_rate_enu) else 0.0
        lat, lon, alt = self.tangent.ned_to_geodetic(p_ned)
        t_ms = int(round(t_s * 1000.0))
        pos_var = float(self.meas.pos_noise_m) ** 2
        out = []
        for name in self.messages:
            if name == "FOLLOW_TARGET":
                caps = _CAP_POS | _CAP_VEL | _CAP_ACC | _CAP_ATT | (_CAP_RATES if math.isfinite(yaw_rate_enu) else 0)
                out.append(Outgoing(name, {
                    "timestamp": t_ms, "est_capabilities": caps, "lat": int(round(lat * 1e7)),
                    "lon": int(round(lon * 1e7)), "alt": float(alt), "vel": [float(x) for x in v_ned],
                    "acc": [float(x) for x in a_ned], "attitude_q": _quat_from_yaw(yaw_ned),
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
