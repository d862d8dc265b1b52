"""The car's sensor as the companion hears it: rate, noise, latency, jitter, loss (DESIGN.md §6).

Samples are taken at ``k / rate_hz`` (k = 0, 1, ...), stamped with that time, and delivered at
``stamp + latency + N(0, jitter^2)`` but never before the stamp (so jitter can reorder
samples). Each sample is dropped with probability ``loss``. Noise is Gaussian and independent
per axis on position and velocity, and on heading (wrapped). All random draws are made per
sample in stamp order from one seeded generator, so what is delivered does not depend on how
often ``poll`` is called.
"""

from __future__ import annotations

import heapq
import math
from dataclasses import dataclass

import numpy as np

from link.frames import wrap_angle
from sitl_mock.car import CarTrajectory, ScenarioError
from sitl_mock.scenarios import MeasurementModel


@dataclass(frozen=True)
class CarSample:
    """One delivered car measurement (ENU).

    Attributes
    ----------
    t_stamp_s : when the sample was taken [s].
    t_arrival_s : when it reaches the companion [s], >= ``t_stamp_s``.
    p_enu_m, v_enu_m_s : (2,) measured position [m] and velocity [m/s].
    heading_rad : measured heading, (-pi, pi].
    yaw_rate_rad_s : measured yaw rate [rad/s]; NaN unless the model reports it.
    """

    t_stamp_s: float
    t_arrival_s: float
    p_enu_m: np.ndarray
    v_enu_m_s: np.ndarray
    heading_rad: float
    yaw_rate_rad_s: float


class CarSensor:
    """Noisy, delayed, lossy samples of ``car`` per ``model``; ``seed`` fixes every draw."""

    def __init__(self, model: MeasurementModel, car: CarTrajectory, seed: int = 0) -> None:
        self.model = model
        self.car = car
        self._rng = np.random.default_rng(seed)
        self._period = 1.0 / model.rate_hz
        self._next_k = 0
        self._pending: list[tuple[float, int, CarSample]] = []
        self._last_poll = -math.inf
        self.samples_taken = 0
        self.samples_lost = 0

    def _take(self, k: int) -> None:
        m = self.model
        t = k * self._period
        truth = self.car.state(t)
        # Fixed draw order per sample (loss, jitter, 2 pos, 2 vel, heading, yaw rate) whatever
        # the model, so two models with the same seed see the same underlying noise.
        u_loss, jit, n_px, n_py, n_vx, n_vy, n_h, n_r = (
            self._rng.random(), *self._rng.standard_normal(7))
        self.samples_taken += 1
        if u_loss < m.loss:
            self.samples_lost += 1
            return
        arrival = max(t, t + m.latency_s + m.jitter_s * float(jit))
        rate = truth.yaw_rate_rad_s + m.yaw_rate_noise_rad_s * float(n_r) if m.reports_yaw_rate else math.nan
        sample = CarSample(
            t_stamp_s=t,
            t_arrival_s=arrival,
            p_enu_m=truth.p_enu_m + m.pos_noise_m * np.array([n_px, n_py]),
            v_enu_m_s=truth.v_enu_m_s + m.vel_noise_m_s * np.array([n_vx, n_vy]),
            heading_rad=wrap_angle(truth.heading_rad + m.heading_noise_rad * float(n_h)),
            yaw_rate_rad_s=rate,
        )
        heapq.heappush(self._pending, (arrival, k, sample))

    def poll(self, t_s: float) -> list[CarSample]:
        """Samples that arrived in (previous poll, ``t_s``], in arrival order."""
        if not math.isfinite(t_s) or t_s < self._last_poll:
            raise ScenarioError(f"CarSensor.poll(t = {t_s!r}): time must be finite and not go backwards "
                                f"(last poll {self._last_poll})")
        # A sample arrives no earlier than its stamp: every one stamped up to t_s may be due.
        while self._next_k * self._period <= t_s + 1e-9:
            self._take(self._next_k)
            self._next_k += 1
        out = []
        # The tolerance absorbs k * period rounding (0.1 * 3 > 0.3) for zero-latency models.
        while self._pending and self._pending[0][0] <= t_s + 1e-9:
            out.append(heapq.heappop(self._pending)[2])
        self._last_poll = t_s
        return out
