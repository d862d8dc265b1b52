"""The autopilot's EKF-like estimate of its own position and velocity (issue 11).

A real autopilot flies on, and reports, its EKF's output, not the truth. The model here is what
that output looks like from outside, per axis (North, East, Down):

    p_est(t) = p_true(t - delay) + b(t) + w_p(t)
    v_est(t) = v_true(t - delay) + w_v(t)

* ``delay``: the output lag (the EKF's output predictor hides most of the sensor delay; what
  is left shows as a lag of the estimate behind the motion);
* ``b``: a first-order Gauss-Markov bias (std ``pos_bias_m``, correlation time ``bias_tau_s``):
  the slow wander of a GNSS solution, or a mocap calibration offset;
* ``w_p``, ``w_v``: measurement-rate noise, modelled as a Gauss-Markov process with a short
  correlation time (``noise_tau_s``) so that it does not depend on the physics step.

Each of those has its own standard deviation horizontally and vertically. Everything is
seeded and driven by the ``dt`` the caller passes: time is an argument.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Mapping
from dataclasses import dataclass
from types import MappingProxyType

import numpy as np


class EstimateError(ValueError):
    """An unknown estimate preset or a parameter out of range."""


@dataclass(frozen=True)
class EstimatePreset:
    """Error model of an EKF output (1-sigma values; ``_xy`` per horizontal axis, ``_z`` vertical).

    Attributes
    ----------
    name : preset name.
    delay_s : lag of the estimate behind the true motion [s].
    pos_bias_xy_m, pos_bias_z_m : slowly wandering position bias [m].
    bias_tau_s : correlation time of the bias [s].
    pos_noise_xy_m, pos_noise_z_m : fast position noise [m].
    vel_noise_xy_m_s, vel_noise_z_m_s : fast velocity noise [m/s].
    noise_tau_s : correlation time of the fast noise [s] (about one sensor period).
    """

    name: str
    delay_s: float = 0.0
    pos_bias_xy_m: float = 0.0
    pos_bias_z_m: float = 0.0
    bias_tau_s: float = 10.0
    pos_noise_xy_m: float = 0.0
    pos_noise_z_m: float = 0.0
    vel_noise_xy_m_s: float = 0.0
    vel_noise_z_m_s: float = 0.0
    noise_tau_s: float = 0.05

    def __post_init__(self) -> None:
        for name in ("delay_s", "pos_bias_xy_m", "pos_bias_z_m", "pos_noise_xy_m", "pos_noise_z_m",
                     "vel_noise_xy_m_s", "vel_noise_z_m_s"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0.0):
                raise EstimateError(f"EstimatePreset.{name} must be finite and >= 0, got {v!r}")
        for name in ("bias_tau_s", "noise_tau_s"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0.0):
                raise EstimateError(f"EstimatePreset.{name} must be positive, got {v!r}")
        if self.delay_s > 1.0:
            raise EstimateError(f"EstimatePreset.delay_s must be at most 1 s, got {self.delay_s!r}")

    @property
    def is_truth(self) -> bool:
        return self.delay_s == 0.0 and not any(
            (self.pos_bias_xy_m, self.pos_bias_z_m, self.pos_noise_xy_m, self.pos_noise_z_m,
             self.vel_noise_xy_m_s, self.vel_noise_z_m_s))


ESTIMATE_PRESETS: Mapping[str, EstimatePreset] = MappingProxyType({
    # The stiff world's (and the reference tests') estimate: the truth.
    "truth": EstimatePreset("truth"),
    # Motion capture (Vicon/OptiTrack at 100-200 Hz) fused by the EKF: millimetres, ~10 ms.
    "mocap": EstimatePreset("mocap", delay_s=0.010, pos_bias_xy_m=0.003, pos_bias_z_m=0.003, bias_tau_s=30.0,
                            pos_noise_xy_m=0.001, pos_noise_z_m=0.001, vel_noise_xy_m_s=0.01,
                            vel_noise_z_m_s=0.01, noise_tau_s=0.01),
    # RTK-fixed GNSS (u-blox F9P class, 5-10 Hz) in an EKF: ~2 cm horizontal, ~4 cm vertical
    # (baro + GNSS), the 20-30 ms output lag ArduCopter SITL shows (reference/arducopter README).
    "rtk": EstimatePreset("rtk", delay_s=0.030, pos_bias_xy_m=0.02, pos_bias_z_m=0.04, bias_tau_s=20.0,
                          pos_noise_xy_m=0.005, pos_noise_z_m=0.01, vel_noise_xy_m_s=0.03,
                          vel_noise_z_m_s=0.05, noise_tau_s=0.1),
    # Plain GNSS (u-blox M8/M9 class, 5-10 Hz, CEP ~1-2 m) in an EKF: the position wanders by
    # ~0.5 m horizontally, ~1 m vertically (held by the baro) over tens of seconds; velocity
    # (Doppler) is good to ~0.1 m/s.
    "gps": EstimatePreset("gps", delay_s=0.050, pos_bias_xy_m=0.5, pos_bias_z_m=0.3, bias_tau_s=30.0,
                          pos_noise_xy_m=0.05, pos_noise_z_m=0.1, vel_noise_xy_m_s=0.1,
                          vel_noise_z_m_s=0.15, noise_tau_s=0.2),
})
ESTIMATE_NAMES = tuple(ESTIMATE_PRESETS)


def estimate_preset(name: str) -> EstimatePreset:
    """The named preset; raises :class:`EstimateError` naming the known ones."""
    try:
        return ESTIMATE_PRESETS[name]
    except KeyError:
        raise EstimateError(f"unknown estimate {name!r}; known: {', '.join(ESTIMATE_PRESETS)}") from None


class StateEstimator:
    """The estimate of one vehicle: call :meth:`update` every physics step with the truth.

    The bias and both noises are first-order Gauss-Markov processes (exact discretisation,
    started from their stationary distribution), three axes each.

    Parameters
    ----------
    preset : EstimatePreset
        The error model.
    seed : int
        Seed of the estimator's own generator (independent of the gusts').
    """

    def __init__(self, preset: EstimatePreset, seed: int = 0) -> None:
        self.preset = preset
        self._rng = np.random.default_rng(seed)
        p = preset
        self._sigma = (p.pos_bias_xy_m, p.pos_bias_xy_m, p.pos_bias_z_m,
                       p.pos_noise_xy_m, p.pos_noise_xy_m, p.pos_noise_z_m,
                       p.vel_noise_xy_m_s, p.vel_noise_xy_m_s, p.vel_noise_z_m_s)
        self._tau = (p.bias_tau_s,) * 3 + (p.noise_tau_s,) * 6
        n = self._rng.standard_normal(9)
        self._e = [s_ * float(x) for s_, x in zip(self._sigma, n)]
        self._noise: list = []  # rows of standard normals, drawn in blocks
        self._noise_i = 0
        self._dt_cached = -1.0
        self._ab: dict[float, tuple[tuple, tuple]] = {}  # step (s) -> (a, b) of the Gauss-Markov update
        self._a: tuple = ()
        self._b: tuple = ()
        self._history: deque = deque()
        self._t = 0.0
        self._history.append((0.0, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0)))

    def reset(self, t_s: float, p_ned_m, v_ned_m_s) -> None:
        """Restart at ``t_s`` with no history (the past is taken to be this state); errors keep going."""
        self._t = float(t_s)
        self._history.clear()
        self._history.append((self._t, tuple(float(x) for x in p_ned_m), tuple(float(x) for x in v_ned_m_s)))

    def update(self, dt: float, p_ned_m, v_ned_m_s) -> None:
        """Advance by ``dt`` [s] to the true state ``p_ned_m``, ``v_ned_m_s`` (NED, m and m/s)."""
        if dt <= 0.0:
            return
        self._t += dt
        hist = self._history
        hist.append((self._t, tuple(p_ned_m), tuple(v_ned_m_s)))
        cut = self._t - self.preset.delay_s + 1e-9
        while len(hist) > 1 and hist[1][0] <= cut:
            hist.popleft()
        if dt != self._dt_cached:
            self._dt_cached = dt
            # The steps alternate (a 5 ms tick is 2 + 2 + 1 ms): keep the coefficients of each step.
            ab = self._ab.get(dt)
            if ab is None:
                a_ = tuple(math.exp(-dt / tau) for tau in self._tau)
                ab = self._ab[dt] = (a_, tuple(s_ * math.sqrt(max(1.0 - a * a, 0.0)) for s_, a in zip(self._sigma, a_)))
            self._a, self._b = ab
        if self._noise_i >= len(self._noise):
            # One generator call per 1024 steps, not per step.
            self._noise = self._rng.standard_normal((1024, 9)).tolist()
            self._noise_i = 0
        n = self._noise[self._noise_i]
        self._noise_i += 1
        e, a, b = self._e, self._a, self._b
        for i in range(9):
            e[i] = a[i] * e[i] + b[i] * n[i]

    @property
    def p_ned_m(self) -> np.ndarray:
        """Estimated position now [m NED]."""
        return np.array(self.p_v[:3])

    @property
    def v_ned_m_s(self) -> np.ndarray:
        """Estimated velocity now [m/s NED]."""
        return np.array(self.p_v[3:])

    @property
    def p_v(self) -> tuple[float, float, float, float, float, float]:
        """(pn, pe, pd, vn, ve, vd) of the estimate now, as floats (the controller's input)."""
        _, p, v = self._history[0]
        e = self._e
        return (p[0] + e[0] + e[3], p[1] + e[1] + e[4], p[2] + e[2] + e[5], v[0] + e[6], v[1] + e[7], v[2] + e[8])
