"""The car filter: constant velocity (linear KF) or constant turn rate and velocity (EKF).

Implements issue 4's car estimator for DESIGN.md §3's Kalman-filter predictor and the paper's
car measurements (section III, "Updating B_v"): the planner needs the car's position,
velocity, heading and yaw rate at "now + link latency", so the filter

- takes each measurement at its own time stamp (irregular dt; process noise scales with dt),
  drops out-of-order and duplicate stamps, and drops non-finite values without touching the
  state (all counted);
- gates outliers by the squared Mahalanobis distance of the innovation against a chi-square
  quantile, and any fix farther than ``max_innovation_m`` (plus ``reinit_max_speed_m_s`` times
  the time since the last fix) from the prediction whatever the noise level, but re-initialises
  once the track is lost, or onto a measurement that agrees with a run of
  ``reinit_after_rejections`` consecutive rejections that agree with each other and span
  ``reinit_min_span_s``, so a real jump is not gated forever while a flood of scattered
  spoofed fixes, or one interleaved with the real car's stream (every accepted fix breaks the
  run), never takes the track (issue 8);
- estimates the course and, for CTRV, the yaw rate from the track when the car does not send
  them (a second position without velocity initialises the velocity by finite difference);
- switches its process noise between a quiet and a manoeuvre level by the innovations
  (see ``CarFilter._fuse``), so it averages well on steady motion and still follows sharp
  turns and bursts without gating them; at the manoeuvre level the estimate between fixes
  follows the speed's and the yaw rate's change over the last update for up to
  ``trend_lead_s`` (``CarFilter._follow_trend``) instead of holding them (issue 11);
- predicts to any query time without changing its state, and reports freshness by the age of
  the last accepted measurement.

Both models use filterpy's update step (``KalmanFilter`` for CV, ``ExtendedKalmanFilter``
with a wrapped angle residual for CTRV), written out here in the same operations so the numbers
are filterpy's bit for bit (`CarFilter._try_update`; importing ``filterpy.kalman`` loads scipy.stats,
40 MB a process, issue 13); the models themselves (transitions, process noise,
measurement functions) are in `estimation.car_models`. The CTRV speed is kept non-negative
(a reversing car turns its course around), except with ``fuse_heading_as_course``, where the
angle is pinned to the body heading and the speed is signed.
"""

from __future__ import annotations

import dataclasses
import logging
import math
import typing

import numpy as np
import scipy.linalg
from scipy.special import chdtri

from estimation.car_models import (
    CtrvRows,
    ctrv_process_noise,
    ctrv_transition,
    cv_h,
    cv_process_noise,
    cv_transition,
    normalise_ctrv,
    wrap_angle,
)
from estimation.config import CarFilterConfig
from estimation.stamped_filter import MemoKey, StampedFilter, _same_query
from estimation.types import CarEstimate, CarObservation, Freshness

_log = logging.getLogger("estimation")

_MAX_MEAS_DIM = 6
# "car filter re-initialised" is logged at most once per this many seconds of measurement time;
# the line says how many were not logged since the previous one (all are in the counters).
REINIT_LOG_INTERVAL_S = 5.0


def _finite_or_nan(value: float) -> bool:
    return not math.isinf(value)


class CarFilter(StampedFilter[CarFilterConfig, CarObservation]):
    """Tracks one car from time-stamped observations (see the module docstring).

    Parameters
    ----------
    cfg : CarFilterConfig
        Model, noise, gate and staleness thresholds.
    """

    _config_type = CarFilterConfig
    _observation_type = CarObservation
    _subject = "car"

    def __init__(self, cfg: CarFilterConfig) -> None:
        super().__init__(cfg)
        self._ctrv = cfg.model == "ctrv"
        n = 5 if self._ctrv else 4
        self._eye = np.eye(n)
        self._y = np.zeros(2)  # the last update's innovation and its covariance
        self._S = np.eye(2)
        # Index k holds the squared-distance gate for a k-dimensional measurement.
        self._gate = [math.inf] + [float(chdtri(k, 1.0 - cfg.gate_probability)) for k in range(1, _MAX_MEAS_DIM + 1)]
        self._reinit_logged_t_s = -math.inf  # measurement time of the last re-initialisation line
        self._reinit_unlogged = 0  # re-initialisations since, not logged
        self.reset()

    # -- public interface -------------------------------------------------------------------

    _memo: tuple[MemoKey, CarEstimate] | None  # (query key, answer) of `estimate`
    # The keys `retune` may change on a running filter: read live, nothing derived from them.
    RETUNABLE: typing.ClassVar[frozenset[str]] = frozenset({"trend_lead_s"})

    def retune(self, cfg: CarFilterConfig) -> None:
        """Fly ``cfg`` from now on, keeping the track: it may differ from the config in force only in
        `RETUNABLE` keys (the flavour's tuning at connect, `estimation.config.FLAVOUR_CAR_TUNING`)."""
        cfg.validate()
        changed = {f.name for f in dataclasses.fields(cfg) if getattr(cfg, f.name) != getattr(self._cfg, f.name)}
        if not changed <= self.RETUNABLE:
            raise ValueError(f"retune: only {sorted(self.RETUNABLE)} can change on a running car filter, "
                             f"not {sorted(changed - self.RETUNABLE)}")
        self._cfg = cfg
        self._memo = None
        self._trend_reset()

    def reset(self) -> None:
        """Forget the track (the counters are kept); the next measurement initialises."""
        super().reset()
        self._memo = None
        self._rejections = 0
        self._run: list[tuple[float, np.ndarray]] = []  # the consecutive rejections (t, p) that agree
        self._nis_avg = 1.0  # fading-memory mean of d2 / dim(z); 1 when the model fits
        self._t_maneuver_s = -math.inf  # last manoeuvre detection
        self._q_scale = 1.0  # process-noise level in effect after the last update
        self._first: tuple[float, np.ndarray, float] | None = None  # awaiting a 2nd position
        self._heading: tuple[float, float] | None = None  # last measured body heading (t, rad)
        self._trend_reset()

    def update(self, obs: CarObservation) -> bool:
        """Fuse one observation; True when accepted.

        Rejections (invalid values, out-of-order or duplicate stamps, gated outliers) are
        counted and leave the state exactly as it was.
        """
        self._check_observation(obs)
        sigma = self._position_sigma(obs)
        if sigma is None:
            self._counts["invalid"] += 1
            return False
        if self._x is None:
            self._initialise(obs, sigma, "")
            return True
        if self._stamp_rejected(obs.t_s):
            return False
        if obs.t_s - self._t_last_s > self._cfg.lost_after_s:
            self._initialise(obs, sigma, "track lost")
            return True
        if self._jump_confirmed(obs):
            self._counts["jump_reinits"] += 1
            self._initialise(obs, sigma, f"{len(self._run)} consecutive agreeing rejections")
            return True
        if self._first is not None:
            # The track has one position and no velocity yet: start it properly now.
            if obs.v_m_s is None:
                self._initialise_two_point(self._first, obs, sigma)
            else:
                self._initialise(obs, sigma, "")
            return True
        return self._fuse(obs, sigma)

    def estimate(self, t_s: float) -> CarEstimate:
        """The state predicted to ``t_s`` (s); the filter is not changed.

        Raises
        ------
        EstimationError
            Before the first accepted measurement, or for a non-finite ``t_s``.
        """
        t_s, dt = self._query_time(t_s)
        # Asked several times per cycle at the same time: the immutable answer is kept (`_same_query`).
        values, arrays = (t_s, self._t_last_s, self._q_scale, self._heading), (self._x, self._P)
        memo = self._memo
        if memo is not None and _same_query(memo[0], values, arrays):
            return memo[1]
        est = self._estimate(t_s, dt)
        self._memo = ((values, arrays), est)
        return est

    def _estimate(self, t_s: float, dt: float) -> CarEstimate:
        x, P = self._predict(*self._state(), dt, self._q_scale)
        if self._ctrv:
            x = self._follow_trend(x, dt)
            h, s, w = x[2], x[3], x[4]
            c, sn = math.cos(h), math.sin(h)
            v = np.array([s * c, s * sn])
            a = np.array([-w * s * sn, w * s * c])
            speed, course, yaw_rate = abs(s), (h if s >= 0.0 else wrap_angle(h + math.pi)), w
        else:
            v = x[2:4].copy()
            a = np.zeros(2)
            speed = math.hypot(v[0], v[1])
            course, yaw_rate = math.atan2(v[1], v[0]), 0.0
        if self._heading is not None and self._t_last_s - self._heading[0] <= self._cfg.stale_after_s:
            heading = wrap_angle(self._heading[1] + yaw_rate * (t_s - self._heading[0]))
        else:
            heading = course
        p = x[:2].copy()
        for arr in (p, v, a, P):
            arr.setflags(write=False)
        return CarEstimate(
            t_s=t_s,
            p_m=p,
            v_m_s=v,
            a_m_s2=a,
            heading_rad=heading,
            yaw_rate_rad_s=float(yaw_rate),
            speed_m_s=float(speed),
            cov=P,
            freshness=Freshness.from_age(dt, self._cfg.stale_after_s, self._cfg.lost_after_s),
            age_s=dt,
            model=self._cfg.model,
        )

    # -- internals --------------------------------------------------------------------------

    def _trend_reset(self) -> None:
        self._trend = np.zeros(2)  # the posterior's (speed, yaw rate) rates over the last update: m/s^2, rad/s^2
        self._trend_from: tuple[float, float, float] | None = None  # (t_s, speed, yaw rate) of the last update

    def _trend_update(self, t_s: float, x: np.ndarray) -> None:
        """The change of the posterior's speed and yaw rate since the previous update, per second."""
        prev = self._trend_from
        if prev is not None and t_s > prev[0]:
            h = t_s - prev[0]
            self._trend = np.array([(x[3] - prev[1]) / h, (x[4] - prev[2]) / h])
        self._trend_from = (t_s, float(x[3]), float(x[4]))

    def _follow_trend(self, x: np.ndarray, dt: float) -> np.ndarray:
        """The CTRV mean at ``dt`` after the last update, moved along the trend while the car manoeuvres.

        Between fixes CTRV holds the speed and the yaw rate; through a manoeuvre (a speed or turn
        ramp at the car's limits: an RC car brakes at 5 m/s^2, turns in at 8 rad/s^2) they keep
        changing, so the estimate is late by up to a sample interval. At the manoeuvre noise level
        (`_fuse`) the speed and yaw rate continue at their rates over the last update for
        ``min(dt, trend_lead_s)`` (``x`` is already the CTRV step: the second-order terms are added;
        a braking car stops, it does not reverse). At the quiet level the rates are the sensor's
        noise differentiated, and are not followed (circle p95 0.016 -> 0.019 m when they were).
        """
        lead = min(dt, self._cfg.trend_lead_s)
        if lead <= 0.0 or self._q_scale == 1.0:
            return x
        ds, dw = self._trend
        x = x.copy()
        h = x[2]
        half = 0.5 * lead * lead
        x[0] += half * ds * math.cos(h)
        x[1] += half * ds * math.sin(h)
        x[2] = wrap_angle(h + half * dw)
        s = x[3] + ds * lead
        x[3] = 0.0 if s * x[3] < 0.0 else s
        x[4] += dw * lead
        return x

    def _position_sigma(self, obs: CarObservation) -> float | None:
        """The position sigma to use (m), or None when any value is unusable."""
        if not (math.isfinite(obs.t_s) and np.isfinite(obs.p_m).all()):
            return None
        if obs.v_m_s is not None and not np.isfinite(obs.v_m_s).all():
            return None
        if not (_finite_or_nan(obs.heading_rad) and _finite_or_nan(obs.yaw_rate_rad_s)):
            return None
        sigma = obs.pos_sigma_m
        if math.isnan(sigma):
            return self._cfg.pos_sigma_m
        return sigma if math.isfinite(sigma) and sigma > 0.0 else None

    def _predict(
        self, x: np.ndarray, P: np.ndarray, dt: float, q_scale: float = 1.0
    ) -> tuple[np.ndarray, np.ndarray]:
        """Mean and covariance at ``dt`` (s) after the last update.

        Backwards (``dt < 0``, a query before the last stamp) moves only the mean: process
        noise does not shrink going back, so the last covariance is kept as a bound.
        """
        cfg = self._cfg
        if dt == 0.0:
            return x.copy(), P.copy()
        if self._ctrv:
            x_next, F = ctrv_transition(x, dt)
            if dt < 0.0:
                return x_next, P.copy()
            Q = ctrv_process_noise(
                x,
                dt,
                q_scale * cfg.accel_psd_m2_s3,
                q_scale * cfg.lateral_accel_psd_m2_s3,
                q_scale * cfg.yaw_accel_psd_rad2_s5,
                cfg.yaw_noise_ref_speed_m_s,
            )
        else:
            F = cv_transition(dt)
            x_next = F @ x
            if dt < 0.0:
                return x_next, P.copy()
            Q = cv_process_noise(dt, q_scale * cfg.accel_psd_m2_s3)
        return x_next, F @ P @ F.T + Q

    def _fuse(self, obs: CarObservation, sigma: float) -> bool:
        """Predict to the stamp, update, gate; commit only an accepted update.

        Process noise has two levels (Bar-Shalom, Li & Kirubarajan, "Estimation with
        Applications to Tracking and Navigation", §11.2, noise-level switching): a quiet
        level that averages well on steady motion (constant turns included) and a manoeuvre
        level ``maneuver_q_factor`` times larger. The manoeuvre level is used for
        ``maneuver_hold_s`` after the fading-memory average of the normalised innovation
        squared exceeds ``maneuver_nis_threshold``, or after a measurement that the quiet
        level would gate passes the gate at the manoeuvre level.
        """
        cfg = self._cfg
        dt = obs.t_s - self._t_last_s
        # A fix farther from the prediction than any car can get is not a manoeuvre, whatever
        # the noise level (the manoeuvre level alone took a 50 m jump within 0.2 s; issue 8).
        # The car's own unpredicted motion grows with the time since the last fix, up to the time
        # a jump takes to be confirmed (reinit_min_span_s): rejections do not widen it further.
        miss = float(np.linalg.norm(obs.p_m - self._predict(*self._state(), dt)[0][:2]))
        if miss > cfg.max_innovation_m + cfg.reinit_max_speed_m_s * min(dt, cfg.reinit_min_span_s):
            return self._reject(obs, math.inf)
        z, r_diag, rows = self._measurement(obs, sigma)
        gate = self._gate[len(z)]
        maneuvering = obs.t_s - self._t_maneuver_s < cfg.maneuver_hold_s
        scale = cfg.maneuver_q_factor if maneuvering else 1.0
        x, P, d2 = self._try_update(dt, z, np.diag(r_diag), rows, scale)
        if d2 > gate and not maneuvering and cfg.maneuver_q_factor > 1.0:
            x, P, d2 = self._try_update(dt, z, np.diag(r_diag), rows, cfg.maneuver_q_factor)
            if d2 <= gate:
                self._t_maneuver_s = obs.t_s
        # Only a position jump is an outlier: velocity and heading change legitimately and
        # fast when the car manoeuvres (an RC car turns at 8 rad/s^2), and gating on the whole
        # vector rejected valid fixes for most of a second (rc-driver max error 2.4 -> 0.9 m).
        if d2 > gate and self._position_d2() > self._gate[2]:
            return self._reject(obs, d2)
        a = cfg.nis_memory
        self._nis_avg = a * self._nis_avg + (1.0 - a) * d2 / len(z)
        if self._nis_avg > cfg.maneuver_nis_threshold:
            self._t_maneuver_s = obs.t_s
        if self._ctrv:
            x, P = normalise_ctrv(x, P, fold_speed=not cfg.fuse_heading_as_course)
            if cfg.trend_lead_s > 0.0:
                self._trend_update(obs.t_s, x)
        self._x, self._P = x, P
        self._q_scale = cfg.maneuver_q_factor if obs.t_s - self._t_maneuver_s < cfg.maneuver_hold_s else 1.0
        self._accept(obs)
        return True

    def _try_update(
        self, dt: float, z: np.ndarray, R: np.ndarray, rows: list[str], q_scale: float
    ) -> tuple[np.ndarray, np.ndarray, float]:
        """filterpy's update from the prediction over ``dt``; returns (x, P, squared distance)."""
        x, P = self._predict(*self._state(), dt, q_scale)
        if self._ctrv:  # ExtendedKalmanFilter.update: the Jacobian, a wrapped-angle residual, scipy's inverse
            layout = CtrvRows(rows)
            H = layout.jacobian(x)
            y = layout.residual(z, layout.predict(x))
            inv = scipy.linalg.inv
        else:  # KalmanFilter.update with H given
            H = cv_h(rows)
            y = z - np.dot(H, x)
            inv = np.linalg.inv
        # The rest is the same in both (the same products in the same order: filterpy's numbers).
        PHT = np.dot(P, H.T)
        S = np.dot(H, PHT) + R
        SI = inv(S)
        K = np.dot(PHT, SI)
        x = x + np.dot(K, y)
        I_KH = self._eye - np.dot(K, H)
        P = np.dot(np.dot(I_KH, P), I_KH.T) + np.dot(np.dot(K, R), K.T)
        self._y, self._S = y, S
        return x, P, float(y @ SI @ y)

    def _reject(self, obs: CarObservation, d2: float) -> bool:
        """Count a gated fix and add it to the run of rejections (a new run if it disagrees)."""
        self._rejections += 1
        self._counts["gated"] += 1
        if self._run and obs.t_s <= self._run[-1][0]:
            return False  # not newer than the run (a second message of the same sample): neither joins nor breaks it
        if self._run and not self._agrees(obs):
            self._run = []  # scattered: a new run starts here
        self._run.append((obs.t_s, obs.p_m.copy()))
        if self._rejections == 1:
            _log.debug("car measurement at t=%.3f s gated (d2=%.1f)", obs.t_s, d2)
        return False

    def _agrees(self, obs: CarObservation) -> bool:
        """``obs`` is within reach of the last rejection of the run (``reinit_agree_m`` plus top speed)."""
        t_prev, p_prev = self._run[-1]
        dt = obs.t_s - t_prev
        reach = self._cfg.reinit_agree_m + self._cfg.reinit_max_speed_m_s * max(dt, 0.0)
        return dt > 0.0 and float(np.linalg.norm(obs.p_m - p_prev)) <= reach

    def _jump_confirmed(self, obs: CarObservation) -> bool:
        """A run of agreeing rejections long and old enough, and ``obs`` agrees with it."""
        cfg = self._cfg
        run = self._run
        return (len(run) >= cfg.reinit_after_rejections and obs.t_s - run[0][0] >= cfg.reinit_min_span_s - 1e-9
                and self._agrees(obs))

    def _position_d2(self) -> float:
        """Squared Mahalanobis distance of the last update's position innovation alone."""
        y = self._y[:2]
        return float(y @ np.linalg.solve(self._S[:2, :2], y))

    def _measurement(self, obs: CarObservation, sigma: float) -> tuple[np.ndarray, list[float], list[str]]:
        cfg = self._cfg
        z = [obs.p_m[0], obs.p_m[1]]
        r = [sigma * sigma, sigma * sigma]
        rows = ["x", "y"]
        if obs.v_m_s is not None:
            z += [obs.v_m_s[0], obs.v_m_s[1]]
            r += [cfg.vel_sigma_m_s**2] * 2
            rows += ["vx", "vy"]
        if self._ctrv:
            if cfg.fuse_heading_as_course and not math.isnan(obs.heading_rad):
                z.append(wrap_angle(obs.heading_rad))
                r.append(cfg.heading_sigma_rad**2)
                rows.append("heading")
            if not math.isnan(obs.yaw_rate_rad_s):
                z.append(obs.yaw_rate_rad_s)
                r.append(cfg.yaw_rate_sigma_rad_s**2)
                rows.append("yaw_rate")
        return np.array(z), r, rows

    def _accept(self, obs: CarObservation) -> None:
        self._t_last_s = obs.t_s
        self._rejections = 0
        self._run = []
        self._counts["accepted"] += 1
        if not math.isnan(obs.heading_rad):
            self._heading = (obs.t_s, wrap_angle(obs.heading_rad))

    def _initialise(self, obs: CarObservation, sigma: float, reason: str) -> None:
        """Start the track from one observation (velocity unknown unless measured)."""
        cfg = self._cfg
        if reason:
            self._counts["reinitialised"] += 1
            self._log_reinit(obs.t_s, reason)
        self._heading = None
        self._trend_reset()
        self._rejections = 0
        self._nis_avg = 1.0
        self._t_maneuver_s = -math.inf
        self._q_scale = 1.0
        if obs.v_m_s is not None:
            self._first = None
            v, v_var = obs.v_m_s, cfg.vel_sigma_m_s**2
        else:
            self._first = (obs.t_s, obs.p_m.copy(), sigma)
            v, v_var = np.zeros(2), cfg.init_speed_sigma_m_s**2
        self._set_state(obs, sigma, v, v_var)
        self._accept(obs)

    def _log_reinit(self, t_s: float, reason: str) -> None:
        """One line per `REINIT_LOG_INTERVAL_S` at most, with the count of those not logged."""
        since = t_s - self._reinit_logged_t_s
        if 0.0 <= since < REINIT_LOG_INTERVAL_S:
            self._reinit_unlogged += 1
            return
        more = (f"; {self._reinit_unlogged} more since t={self._reinit_logged_t_s:.3f} s not logged"
                if self._reinit_unlogged else "")
        _log.info("car filter re-initialised at t=%.3f s: %s%s", t_s, reason, more)
        self._reinit_logged_t_s = t_s
        self._reinit_unlogged = 0

    def _initialise_two_point(self, first: tuple[float, np.ndarray, float], obs: CarObservation, sigma: float) -> None:
        """Second position of a new track (``first``: the first one's t, p, sigma): velocity by finite difference."""
        t0, p0, sigma0 = first
        dt = obs.t_s - t0
        v = (obs.p_m - p0) / dt
        # The chord's velocity is the mean over dt; the acceleration noise adds the rest.
        v_var = (sigma0 * sigma0 + sigma * sigma) / (dt * dt) + self._cfg.accel_psd_m2_s3 * dt
        self._first = None
        self._set_state(obs, sigma, v, v_var)
        self._accept(obs)

    def _set_state(self, obs: CarObservation, sigma: float, v: np.ndarray, v_var: float) -> None:
        cfg = self._cfg
        if not self._ctrv:
            self._x = np.array([obs.p_m[0], obs.p_m[1], v[0], v[1]])
            self._P = np.diag([sigma * sigma, sigma * sigma, v_var, v_var])
            return
        speed = math.hypot(v[0], v[1])
        # The best-known direction wins: the velocity's (when the speed stands out of its
        # noise), a heading fused as course, or a body heading (off by the unknown slip).
        candidates = [(math.pi**2, 0.0)]
        if speed > math.sqrt(v_var):
            candidates.append((v_var / (speed * speed), math.atan2(v[1], v[0])))
        if not math.isnan(obs.heading_rad):
            heading_var = cfg.heading_sigma_rad**2 if cfg.fuse_heading_as_course else (math.pi / 2.0) ** 2
            candidates.append((heading_var, wrap_angle(obs.heading_rad)))
        course_var, course = min(candidates)
        if math.isnan(obs.yaw_rate_rad_s):
            w, w_var = 0.0, cfg.init_yaw_rate_sigma_rad_s**2
        else:
            w, w_var = obs.yaw_rate_rad_s, cfg.yaw_rate_sigma_rad_s**2
        self._x = np.array([obs.p_m[0], obs.p_m[1], course, speed, w])
        self._P = np.diag([sigma * sigma, sigma * sigma, course_var, v_var, w_var])
