"""The car over the horizon: prediction strategies behind one interface (DESIGN.md §3).

``paper`` is the paper's bounds + Chebyshev-centre heuristic (III-D), ``cv`` constant velocity,
``ctrv`` constant turn rate and speed. Each predicts from the latest measurement: first
extrapolated from the measurement's time to the requested time (the measurement's latency),
then ``k = 0..N`` at ``t_s + k*dt``. Chosen by ``PlannerConfig.predictor``.
"""

from __future__ import annotations

import math
from typing import Callable, Protocol

import numpy as np

from planner.bounds_learner import (
    BoundsLearner,
    check_car_measurement,
    wrap_angle,
)
from planner.chebyshev import PredictedSet, chebyshev_centre, predicted_set
from planner.config import PREDICTORS, PlannerConfig
from planner.errors import PlanningError
from planner.types import CarMeasurement, CarPrediction

# Below this |omega * t| the arc formulas divide ~0 by ~0: use their Taylor series instead.
_SMALL_TURN_RAD = 1e-6
_SWAP_SIGN = np.array([-1.0, 1.0])  # (x, y) -> (-y, x) after a column swap: the turn by +90 degrees


_DECAY_SUBSTEPS = 8  # pieces per stage of the decaying turn (ConstantTurnRatePredictor._decaying)

MAX_CLOCK_SKEW_S = 0.05  # a measurement this far "in the future" is clock jitter, not an error


class Predictor(Protocol):
    """What the planner needs from a car predictor."""

    def update(self, car: CarMeasurement) -> None:
        """Take a new car measurement (times non-decreasing)."""

    def predict(self, t_s: float) -> CarPrediction:
        """The car at ``t_s + k*dt``, ``k = 0..N``, from the latest measurement."""


def _frozen(a: np.ndarray) -> np.ndarray:
    a.flags.writeable = False
    return a


_NO_CENTRE = _frozen(np.full(2, math.nan))  # read-only, shared by every prediction without a C_f (issue 11: time)


class _LatestMeasurement:
    """Shared lifecycle: validation, time order, latency extrapolation bookkeeping."""

    def __init__(self, cfg: PlannerConfig) -> None:
        n = cfg.mpc.horizon
        self._cfg = cfg
        self._n = n
        self._dt_s = float(cfg.mpc.dt_s)
        # B_f of Lemma 1 uses the known top speed, never the learned bound.
        self._bf_radius_m = cfg.bounds.v_max_m_s * n * self._dt_s
        self._car: CarMeasurement | None = None
        self._p_m = np.zeros(2)
        self._v_m_s = np.zeros(2)
        self._v_perp = np.zeros(2)  # (-vy, vx): the velocity turned by +90 degrees

    def _accept(self, car: CarMeasurement) -> tuple[np.ndarray, np.ndarray]:
        """Validate ``car`` and make it the latest; raises before changing anything."""
        p, v = check_car_measurement(car)
        if self._car is not None and car.t_s < self._car.t_s:
            raise PlanningError(
                f"car measurement at t={car.t_s} s is older than the latest at t={self._car.t_s} s"
            )
        return p, v

    def _store(self, car: CarMeasurement, p: np.ndarray, v: np.ndarray) -> None:
        self._car, self._p_m, self._v_m_s = car, p, v
        self._v_perp = np.array([-v[1], v[0]])

    def _latency_s(self, t_s: float) -> float:
        if self._car is None:
            raise PlanningError("predict called before any car measurement")
        if not math.isfinite(t_s):
            raise PlanningError(f"predict time must be finite, got {t_s!r}")
        latency = t_s - self._car.t_s
        if latency < -MAX_CLOCK_SKEW_S:
            raise PlanningError(
                f"predict time {t_s} s is before the latest measurement at {self._car.t_s} s"
            )
        # A measurement stamped a hair after "now" (float rounding, clock-offset jitter between the
        # car's clock and ours) is taken as current rather than extrapolated backwards.
        return max(latency, 0.0)

    def _result(
        self, t_s: float, p: np.ndarray, v: np.ndarray, a: np.ndarray,
        centre: np.ndarray | None = None, radius: float = math.nan,
    ) -> CarPrediction:
        if centre is None:
            centre = _NO_CENTRE
        return CarPrediction(
            t_s=float(t_s),
            dt_s=self._dt_s,
            p_m=_frozen(p),
            v_m_s=_frozen(v),
            a_m_s2=_frozen(a),
            bf_radius_m=self._bf_radius_m,
            centre_m=_frozen(np.asarray(centre, dtype=float)),
            radius_m=float(radius),
        )


class ConstantVelocityPredictor(_LatestMeasurement):
    """``cv``: the car keeps its measured velocity. ``centre_m``/``radius_m`` are NaN."""

    def update(self, car: CarMeasurement) -> None:
        """Take a measurement; `PlanningError` (nothing changed) if invalid or out of order."""
        p, v = self._accept(car)
        self._store(car, p, v)

    def predict(self, t_s: float) -> CarPrediction:
        """``p_k = p + v (t_s - t_car + k dt)``, ``v_k = v``, ``a_k = 0``."""
        tau = self._latency_s(t_s) + self._dt_s * np.arange(self._n + 1)
        p = self._p_m + tau[:, None] * self._v_m_s
        v = np.tile(self._v_m_s, (self._n + 1, 1))
        return self._result(t_s, p, v, np.zeros_like(p))


class ConstantTurnRatePredictor(_LatestMeasurement):
    """``ctrv``: constant speed, velocity turning at a constant rate omega.

    omega is the measurement's ``yaw_rate_rad_s`` when finite (a Kalman filter upstream);
    otherwise it is estimated here from successive directions, the heading when known (on a
    mocap far less noisy than a velocity direction) else the velocity direction, as the wrapped
    difference over the (irregular) time step, smoothed by a first-order filter with time constant
    ``yaw_rate_smoothing_s``: raw differences of directions with a few mrad of noise at 10 Hz
    give omega noise of tenths of rad/s, which moves the end point by
    ``omega_noise (N dt)^2 v / 2``, tenths of a metre. Samples slower than ``min_speed_m_s``
    leave the estimate unchanged and restart the differencing. omega is 0 before any estimate.
    """

    def __init__(self, cfg: PlannerConfig) -> None:
        super().__init__(cfg)
        tau = cfg.yaw_rate_smoothing_s
        if not (math.isfinite(tau) and tau >= 0.0):
            raise PlanningError(f"yaw_rate_smoothing_s must be >= 0, got {tau!r}")
        self._tau_s = float(tau)
        self._k_dt = self._dt_s * np.arange(self._n + 1)
        decay = cfg.yaw_rate_decay_s
        if not (math.isfinite(decay) and decay >= 0.0):
            raise PlanningError(f"yaw_rate_decay_s must be >= 0, got {decay!r}")
        self._decay_s = float(decay)
        self._omega_est: float | None = None
        # (t_s, direction_rad, from_heading) of the last sample used for differencing.
        self._ref: tuple[float, float, bool] | None = None

    @property
    def yaw_rate_estimate_rad_s(self) -> float:
        """The smoothed turn-rate estimate, rad/s (NaN before two usable samples)."""
        return math.nan if self._omega_est is None else self._omega_est

    def update(self, car: CarMeasurement) -> None:
        """Take a measurement and refine the turn-rate estimate.

        Raises
        ------
        PlanningError
            If invalid or older than the latest measurement; nothing is changed then.
        """
        p, v = self._accept(car)
        self._store(car, p, v)
        if math.hypot(v[0], v[1]) < self._cfg.bounds.min_speed_m_s:
            self._ref = None
            return
        from_heading = not math.isnan(car.heading_rad)
        direction = car.heading_rad if from_heading else math.atan2(v[1], v[0])
        ref = self._ref
        if ref is not None and ref[2] != from_heading:
            ref = None  # heading and velocity direction differ by the slip: never mix them
        if ref is None:
            self._ref = (car.t_s, direction, from_heading)
            return
        step_s = car.t_s - ref[0]
        if step_s <= 0.0:
            return  # a repeated timestamp carries no rate information
        raw = wrap_angle(direction - ref[1]) / step_s
        if self._omega_est is None:
            self._omega_est = raw
        else:
            gain = 1.0 if self._tau_s == 0.0 else -math.expm1(-step_s / self._tau_s)
            self._omega_est += gain * (raw - self._omega_est)
        self._ref = (car.t_s, direction, from_heading)

    def _omega(self) -> float:
        if self._car is None:
            raise PlanningError("predict called before any car measurement")
        w = self._car.yaw_rate_rad_s
        if math.isfinite(w):
            return float(w)
        return 0.0 if self._omega_est is None else self._omega_est

    def predict(self, t_s: float) -> CarPrediction:
        """Closed-form arc from the latest measurement.

        With ``x = omega tau``: ``p(tau) = p + [[S, -C], [C, S]] v`` where
        ``S = sin(x)/omega`` and ``C = (1 - cos x)/omega = 2 sin^2(x/2)/omega`` (no
        cancellation), replaced by their Taylor series ``tau(1 - x^2/6)``, ``tau(x/2 - x^3/24)``
        when ``|x| < 1e-6``; ``v(tau)`` is ``v`` rotated by ``x``; ``a = omega x v``.
        """
        tau = self._latency_s(t_s) + self._k_dt
        omega = self._omega()
        if self._decay_s > 0.0 and omega != 0.0:
            return self._decaying(t_s, tau, omega)
        x = omega * tau
        cos_x, sin_x = np.cos(x), np.sin(x)
        if abs(omega) * tau[-1] < _SMALL_TURN_RAD:  # every |x| small (omega may be 0): the series
            s = tau * (1.0 - x * x / 6.0)
            c = tau * (0.5 * x - x**3 / 24.0)
        else:
            # |omega| >= 1e-6 / tau_max: the closed form is exact to rounding at every stage, also at
            # the small |x| of the first ones (no cancellation in either formula).
            s = sin_x / omega
            c = 0.5 * x  # 2 sin^2(x/2) / omega, in place (the same operations)
            np.sin(c, out=c)
            np.square(c, out=c)
            c *= 2.0
            c /= omega
        # Both columns at once (issue 11: time; the same roundings as column by column): with
        # v = (vx, vy) and its perpendicular (-vy, vx), p = (s vx - c vy, c vx + s vy) is s v + c perp
        # (x - y is x + (-y) exactly), v the same with (cos x, sin x), a = omega (-vy, vx) per stage.
        vel, perp = self._v_m_s, self._v_perp
        p = s[:, None] * vel
        p += c[:, None] * perp
        p += self._p_m
        v = cos_x[:, None] * vel
        v += sin_x[:, None] * perp
        a = v[:, ::-1] * _SWAP_SIGN
        a *= omega
        return self._result(t_s, p, v, a)


    def _decaying(self, t_s: float, tau: np.ndarray, omega: float) -> CarPrediction:
        """The arc of a turn rate decaying as ``omega exp(-tau / T)`` (``T = yaw_rate_decay_s``).

        The heading is exact, ``psi(tau) = omega T (1 - exp(-tau / T))``; the position sums, over
        `_DECAY_SUBSTEPS` pieces per stage (and per latency), the chord of each piece's exact
        heading change at constant speed (``h sinc(d/2)`` along the mid heading), within
        ``h^3 omega'^2`` of the integral per piece.
        """
        m, big_t = _DECAY_SUBSTEPS, self._decay_s
        edges = np.concatenate((np.linspace(0.0, tau[0], m + 1), tau[0] + np.linspace(0.0, tau[-1] - tau[0],
                                                                                        self._n * m + 1)[1:]))
        psi = omega * big_t * -np.expm1(-edges / big_t)
        d = np.diff(psi)
        mid = psi[:-1] + 0.5 * d
        chord = np.diff(edges) * np.sinc(d / (2.0 * math.pi))  # np.sinc(x) = sin(pi x) / (pi x)
        cos_m, sin_m = np.cos(mid) * chord, np.sin(mid) * chord
        s = np.concatenate(([0.0], np.cumsum(cos_m)))[m::m]  # sum h cos(mid), at each stage
        c = np.concatenate(([0.0], np.cumsum(sin_m)))[m::m]
        ang = psi[m::m]
        vel, perp = self._v_m_s, self._v_perp
        p = s[:, None] * vel + c[:, None] * perp + self._p_m
        v = np.cos(ang)[:, None] * vel + np.sin(ang)[:, None] * perp
        a = v[:, ::-1] * _SWAP_SIGN * (omega * np.exp(-tau / big_t))[:, None]
        return self._result(t_s, p, v, a)


class PaperPredictor(_LatestMeasurement):
    """``paper``: the bounds learner and the Chebyshev centre of C_f (paper III-D).

    At ``predict`` the car (position extrapolated at its measured velocity over the latency)
    is rolled out at ``v_bar`` along ``psi + delta_lo`` and ``psi + delta_hi`` at constant
    heading ``psi`` (the car's heading, else its velocity direction, else the last known
    one), which for the point-mass model ``p_{k+1} = p_k + dt v_k`` ends at
    ``apex + v_bar N dt (cos, sin)``: C_f has radius ``R = v_bar N dt``. The prediction runs
    in a straight line from the apex to the Chebyshev centre, at constant velocity, zero
    acceleration. This is the paper's heuristic, not a model of the car: the centre is
    ``R/(1+sin a)`` from the apex, by construction short of a car driving at ``v_bar`` for any
    slip spread ``a > 0``, and ``v_bar/((1+sin a) v~)`` times the distance a car at its mean
    speed ``v~`` covers (with the default config and a 1 m/s car, about 1.18: beyond it), on a
    straight line that ignores any turn. With no direction ever known C_f is the whole disk
    (centre: the apex).
    """

    def __init__(self, cfg: PlannerConfig) -> None:
        super().__init__(cfg)
        self._learner = BoundsLearner(cfg.bounds)
        self._psi_rad: float | None = None
        self._last_set: PredictedSet | None = None

    @property
    def learner(self) -> BoundsLearner:
        """The bounds learner fed by `update`."""
        return self._learner

    @property
    def last_set(self) -> PredictedSet | None:
        """C_f of the latest `predict` (for plots), None before the first."""
        return self._last_set

    def update(self, car: CarMeasurement) -> None:
        """Take a measurement and feed the bounds learner.

        Raises
        ------
        PlanningError
            If invalid or older than the latest measurement; nothing is changed then.
        """
        p, v = self._accept(car)
        self._learner.update(car)
        self._store(car, p, v)
        if not math.isnan(car.heading_rad):
            self._psi_rad = float(car.heading_rad)
        elif math.hypot(v[0], v[1]) >= self._cfg.bounds.min_speed_m_s:
            self._psi_rad = math.atan2(v[1], v[0])

    def predict(self, t_s: float) -> CarPrediction:
        """The straight line from the extrapolated car to the Chebyshev centre of C_f."""
        latency = self._latency_s(t_s)
        apex = self._p_m + latency * self._v_m_s
        b = self._learner.bounds()
        horizon_s = self._n * self._dt_s
        radius = b.v_bar_m_s * horizon_s
        if self._psi_rad is None:
            c_f = predicted_set(apex, 0.0, 2.0 * math.pi, radius)
        else:
            c_f = predicted_set(
                apex, self._psi_rad + b.delta_lo_rad, self._psi_rad + b.delta_hi_rad, radius
            )
        centre, cheb_radius = chebyshev_centre(c_f)
        self._last_set = c_f
        frac = np.arange(self._n + 1) / self._n
        p = apex + frac[:, None] * (centre - apex)
        v = np.tile((centre - apex) / horizon_s, (self._n + 1, 1))
        return self._result(t_s, p, v, np.zeros_like(p), centre, cheb_radius)


_STRATEGIES: dict[str, Callable[[PlannerConfig], Predictor]] = {
    "paper": PaperPredictor,
    "cv": ConstantVelocityPredictor,
    "ctrv": ConstantTurnRatePredictor,
}


def make_predictor(cfg: PlannerConfig) -> Predictor:
    """The predictor named by ``cfg.predictor`` (one of `planner.config.PREDICTORS`).

    Raises
    ------
    PlanningError
        On an unknown name (listing the valid ones) or an invalid horizon/bounds config.
    """
    if cfg.predictor not in PREDICTORS or cfg.predictor not in _STRATEGIES:
        raise PlanningError(
            f"predictor: unknown {cfg.predictor!r}, expected one of {', '.join(PREDICTORS)}"
        )
    return _STRATEGIES[cfg.predictor](cfg)
