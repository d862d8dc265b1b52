"""The vehicle filter: the MPC's initial state X0, smoothed and predicted past the link latency.

The planner needs ``X0 = [x, vx, theta, dtheta, y, vy, phi, dphi, z, vz]`` (DESIGN.md §2) at
"now + latency", but the autopilot reports position and velocity from its own EKF (already
filtered) and the tilts and body rates from its attitude estimator, late by the link. So this
is deliberately a *light* filter:

- one linear Kalman filter over the whole state whose horizontal axes are the
  chains ``p -> v -> tilt -> tilt rate`` with ``ddx = g*theta`` and ``ddy = -g*phi``, driven
  by white noise on the tilt acceleration, and a vertical ``[z, vz]`` with white
  acceleration;
- because the model integrates the *measured* tilt into the acceleration, it adds no lag on
  a constant-acceleration (constant tilt) track and predicts it forward exactly; the
  smoothing only trims the noise the autopilot's own filters left, with the default
  sigmas small so the lag on real manoeuvres stays at the level of the data's noise;
- latency compensation is the same model run forward to the query time, so the prediction
  uses the tilt -> acceleration relation of DESIGN.md §2 (``p + v*t + g*theta*t^2/2 +
  g*dtheta*t^3/6``);
- the same validation and staleness rules as the car filter: non-finite values, out-of-order
  and duplicate stamps are dropped and counted, and a track lost for ``lost_after_s`` is
  re-initialised from the next measurement;
- gates against what the autopilot's estimate cannot do, because a stranger on the link can
  send LOCAL_POSITION_NED with the autopilot's own ids (issue 8): a **time jump** (a stamp more
  than ``max_stamp_lead_s`` ahead of its arrival, or advancing that much faster than the
  arrivals did) is dropped and counted (``time_jumps``) without touching the state or the
  stamp order, so a flood stamped far ahead can neither move the estimate nor make the real
  stream "out of order"; an **implausible innovation** (position or velocity farther from the
  prediction than ``gate_position_m`` / ``gate_velocity_m_s`` plus three predicted sigmas: the
  autopilot's EKF is smooth) is gated (``gated``);
- **recovery from a real jump** (an EKF reset): ``reinit_after_rejections`` gated
  measurements in a row that agree with each other (each within the same gates of the previous
  one moved by its velocity) over at least ``reinit_min_span_s`` re-initialise the filter onto
  the new track (``jump_reinits``). Any accepted measurement breaks the run, so a flood
  interleaved with the real stream never takes the estimate; a consistent spoof that does is
  the companion's business: it goes to ``safe_hold`` on every ``jump_reinits`` and the setpoint
  gate bounds what is sent (`companion.setpoint_gate`).
"""

from __future__ import annotations

import functools
import logging
import math

import numpy as np

from estimation.config import VehicleFilterConfig
from estimation.stamped_filter import MemoKey, StampedFilter, _same_query
from estimation.types import N_VEHICLE_STATES, Freshness, VehicleEstimate, VehicleObservation

_log = logging.getLogger("estimation")

# (first state of the chain, sign of g in its acceleration): x accelerates with +g*theta,
# y with -g*phi (DESIGN.md §2).
_TILT_AXES = ((0, 1.0), (4, -1.0))
_IZ = 8


def vehicle_transition(dt_s: float, g_m_s2: float) -> np.ndarray:
    """The (10, 10) transition over ``dt_s`` (s, any sign) of the constant-tilt-rate model."""
    return _transition(float(dt_s), float(g_m_s2)).copy()


# The loop's updates and queries come at a few distinct steps (the telemetry and planning
# periods), so F and Q are built once per step and reused, read-only (issue 10: the filter was
# a fifth of the in-process sim's time, mostly in rebuilding them).
@functools.lru_cache(maxsize=256)
def _transition(dt_s: float, g_m_s2: float) -> np.ndarray:
    F = np.eye(N_VEHICLE_STATES)
    dt2 = dt_s * dt_s
    for i, sign in _TILT_AXES:
        sg = sign * g_m_s2
        F[i, i + 1] = dt_s
        F[i, i + 2] = sg * dt2 / 2.0
        F[i, i + 3] = sg * dt2 * dt_s / 6.0
        F[i + 1, i + 2] = sg * dt_s
        F[i + 1, i + 3] = sg * dt2 / 2.0
        F[i + 2, i + 3] = dt_s
    F[_IZ, _IZ + 1] = dt_s
    F.setflags(write=False)
    return F


def vehicle_process_noise(dt_s: float, cfg: VehicleFilterConfig) -> np.ndarray:
    """The (10, 10) discrete process noise over ``dt_s`` (s > 0).

    White noise of density ``tilt_jerk_psd_rad2_s5`` on each tilt acceleration, integrated
    exactly through ``[p, v, tilt, tilt rate]`` (the chain's impulse response is
    ``(sg*s^3/6, sg*s^2/2, s, 1)``), plus white accelerations ``accel_psd_m2_s3`` on each
    horizontal velocity (what the tilt does not explain: drag, thrust changes) and
    ``vert_accel_psd_m2_s3`` on the vertical one. A polynomial in ``dt_s`` with
    coefficients fixed by ``cfg``, evaluated in one product.
    """
    return _process_noise(float(dt_s), cfg).copy()


@functools.lru_cache(maxsize=256)
def _process_noise(dt_s: float, cfg: VehicleFilterConfig) -> np.ndarray:
    Q = np.tensordot(dt_s ** np.arange(8.0), _noise_polynomial(cfg), axes=1)
    Q.setflags(write=False)
    return Q


@functools.lru_cache(maxsize=8)
def _noise_polynomial(cfg: VehicleFilterConfig) -> np.ndarray:
    """Coefficients ``C[p]`` (8, 10, 10) with ``Q(dt) = sum_p C[p] * dt**p``."""
    C = np.zeros((8, N_VEHICLE_STATES, N_VEHICLE_STATES))
    powers = (3, 2, 1, 0)
    for i, sign in _TILT_AXES:
        sg = sign * cfg.g_m_s2
        coef = (sg / 6.0, sg / 2.0, 1.0, 1.0)
        for a in range(4):
            for b in range(4):
                p = powers[a] + powers[b] + 1
                C[p, i + a, i + b] += cfg.tilt_jerk_psd_rad2_s5 * coef[a] * coef[b] / p
    for i, q in ((0, cfg.accel_psd_m2_s3), (4, cfg.accel_psd_m2_s3), (_IZ, cfg.vert_accel_psd_m2_s3)):
        C[3, i, i] += q / 3.0
        C[2, i, i + 1] += q / 2.0
        C[2, i + 1, i] += q / 2.0
        C[1, i + 1, i + 1] += q
    C.setflags(write=False)
    return C


class VehicleFilter(StampedFilter[VehicleFilterConfig, VehicleObservation]):
    """Smooths the vehicle's reported state and predicts it to query times (module docstring).

    Parameters
    ----------
    cfg : VehicleFilterConfig
        Noise levels, gravity (must match the planner's model) and staleness thresholds.
    """

    _config_type = VehicleFilterConfig
    _observation_type = VehicleObservation
    _subject = "vehicle"

    def __init__(self, cfg: VehicleFilterConfig) -> None:
        super().__init__(cfg)
        n = N_VEHICLE_STATES
        sig = np.array([cfg.pos_sigma_m, cfg.vel_sigma_m_s, cfg.tilt_sigma_rad, cfg.tilt_rate_sigma_rad_s] * 2)
        self._r_diag = np.concatenate([sig, [cfg.pos_sigma_m, cfg.vel_sigma_m_s]]) ** 2
        self._R = np.diag(self._r_diag)
        self._I = np.eye(n)
        self.reset()

    def reset(self) -> None:
        """Forget the state (the counters are kept); the next measurement initialises."""
        super().reset()
        self._memo: tuple[MemoKey, VehicleEstimate] | None = None  # (query key, answer)
        self._t_arrival_last_s = math.nan
        self._run: list[tuple[float, np.ndarray]] = []  # consecutive gated measurements (t, z)

    def update(self, obs: VehicleObservation) -> bool:
        """Fuse one observation; True when accepted (rejections leave the state unchanged)."""
        self._check_observation(obs)
        z = obs.state_vector()
        if not (math.isfinite(obs.t_s) and np.isfinite(z).all()):
            self._counts["invalid"] += 1
            return False
        if self._time_jump(obs):
            self._counts["time_jumps"] += 1
            if self._counts["time_jumps"] == 1:
                _log.warning("vehicle filter: dropped a position stamped %.3f s ahead of its arrival (time jump; "
                             "counted, logged once)", obs.t_s - obs.t_arrival_s)
            return False
        if self._stamp_rejected(obs.t_s):
            return False
        if self._x is None or obs.t_s - self._t_last_s > self._cfg.lost_after_s:
            if self._x is not None:
                self._counts["reinitialised"] += 1
                gap = obs.t_s - self._t_last_s
                _log.info("vehicle filter re-initialised at t=%.3f s: no data for %.2f s", obs.t_s, gap)
            self._init(obs, z)
            return True
        x, P = self._predict(obs.t_s - self._t_last_s)
        if self._implausible(z, x, P):
            return self._gated(obs, z)
        self._x, self._P = self._correct(x, P, z)
        self._accept(obs)
        return True

    def _correct(self, x: np.ndarray, P: np.ndarray, z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The Kalman update with the Joseph-form covariance, as filterpy's ``KalmanFilter.update``
        computes it, written out for ``H = I`` (every product with ``H`` is exact, so the numbers
        are filterpy's) and a diagonal ``R`` (``K R = K * r``, also exact)."""
        K = P @ np.linalg.inv(P + self._R)
        x = x + K @ (z - x)
        I_KH = self._I - K
        return x, I_KH @ P @ I_KH.T + (K * self._r_diag) @ K.T

    def _init(self, obs: VehicleObservation, z: np.ndarray) -> None:
        self._x, self._P = z, np.diag(self._r_diag)
        self._accept(obs)

    def _accept(self, obs: VehicleObservation) -> None:
        self._t_last_s = obs.t_s
        self._t_arrival_last_s = obs.t_arrival_s
        self._run = []
        self._counts["accepted"] += 1

    def _time_jump(self, obs: VehicleObservation) -> bool:
        """A stamp ahead of its arrival, or advancing faster than the arrivals did (both beyond the lead)."""
        lead = self._cfg.max_stamp_lead_s
        if not math.isfinite(obs.t_arrival_s):
            return False
        if obs.t_s - obs.t_arrival_s > lead:
            return True
        if self._x is None or not math.isfinite(self._t_arrival_last_s):
            return False
        return (obs.t_s - self._t_last_s) - (obs.t_arrival_s - self._t_arrival_last_s) > lead

    @staticmethod
    def _pv(z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        return z[[0, 4, 8]], z[[1, 5, 9]]

    def _implausible(self, z: np.ndarray, x: np.ndarray, P: np.ndarray | None) -> bool:
        """Position or velocity of ``z`` beyond the gates around ``x`` (``P``: the prediction's spread)."""
        cfg = self._cfg
        sig_p = sig_v = 0.0
        if P is not None:
            sig_p = 3.0 * math.sqrt(max(P[0, 0], P[4, 4], P[8, 8]))
            sig_v = 3.0 * math.sqrt(max(P[1, 1], P[5, 5], P[9, 9]))
        # Scalar arithmetic: on three components numpy's per-call overhead was most of the filter's cost.
        zl, xl = z.tolist(), x.tolist()
        d_p = math.hypot(zl[0] - xl[0], zl[4] - xl[4], zl[8] - xl[8])
        d_v = math.hypot(zl[1] - xl[1], zl[5] - xl[5], zl[9] - xl[9])
        return d_p > cfg.gate_position_m + sig_p or d_v > cfg.gate_velocity_m_s + sig_v

    def _gated(self, obs: VehicleObservation, z: np.ndarray) -> bool:
        """Count a gated measurement; re-initialise on a long enough run of agreeing ones."""
        cfg = self._cfg
        self._counts["gated"] += 1
        if self._counts["gated"] == 1:
            _log.warning("vehicle filter: gated an implausible position/velocity at t=%.3f s (counted, logged once)",
                         obs.t_s)
        if self._run:
            t_prev, z_prev = self._run[-1]
            moved = z_prev.copy()
            moved[[0, 4, 8]] += (obs.t_s - t_prev) * z_prev[[1, 5, 9]]
            if obs.t_s <= t_prev or self._implausible(z, moved, None):
                self._run = []  # disagrees with the run: a new run starts here
        self._run.append((obs.t_s, z))
        if len(self._run) >= cfg.reinit_after_rejections and obs.t_s - self._run[0][0] >= cfg.reinit_min_span_s - 1e-9:
            n = len(self._run)
            self._counts["reinitialised"] += 1
            self._counts["jump_reinits"] += 1
            _log.warning("vehicle filter re-initialised at t=%.3f s onto %d agreeing gated measurements (a jump of %.1f m)",
                         obs.t_s, n, float(np.linalg.norm(self._pv(z)[0] - self._pv(self._state()[0])[0])))
            self._init(obs, z)
            return True
        return False

    def estimate(self, t_s: float) -> VehicleEstimate:
        """X0 predicted to ``t_s`` (s) with the tilt -> acceleration model; state unchanged.

        Raises
        ------
        EstimationError
            Before the first accepted measurement, or for a non-finite ``t_s``.
        """
        t_s, dt = self._query_time(t_s)
        # The loop asks several times per cycle at the same time: the (immutable) answer is kept
        # while the state it came from is (the key holds the arrays, so no id is reused).
        memo = self._memo
        if memo is not None and _same_query(memo[0], (t_s, self._t_last_s), (self._x, self._P)):
            return memo[1]
        x, P = self._predict(dt)
        x.setflags(write=False)
        P.setflags(write=False)
        cfg = self._cfg
        est = VehicleEstimate(
            t_s=t_s,
            x=x,
            cov=P,
            freshness=Freshness.from_age(dt, cfg.stale_after_s, cfg.lost_after_s),
            age_s=dt,
        )
        self._memo = (((t_s, self._t_last_s), (self._x, self._P)), est)
        return est

    def _predict(self, dt: float) -> tuple[np.ndarray, np.ndarray]:
        """Mean and covariance ``dt`` (s) after the last update (backwards: mean only)."""
        x0, P0 = self._state()
        if dt == 0.0:
            return x0.copy(), P0.copy()
        F = _transition(dt, self._cfg.g_m_s2)
        x = F @ x0
        if dt < 0.0:
            return x, P0.copy()
        return x, F @ P0 @ F.T + _process_noise(dt, self._cfg)
