"""The simulated ground vehicle: a unicycle with speed, acceleration and turn-rate limits.

Planner convention (DESIGN.md §2): ENU, x East, y North, heading from +x counter-clockwise,
wrapped to (-pi, pi]. The car has no slip: its velocity points along its heading.

A *driver* chooses a speed and a turn rate at each integration step (seeded random drivers,
scripted ones); the unicycle follows them within its limits. The trajectory is integrated
lazily at a fine fixed step as later times are asked for, so ``state(t)`` is deterministic
for a given driver and seed however it is queried; between integration steps the state is
interpolated (cubic Hermite on position, linear on the rest).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from link.frames import wrap_angle


class ScenarioError(ValueError):
    """A scenario or car path that cannot be built (unknown name, bad file, bad limits)."""


@dataclass(frozen=True)
class CarTruth:
    """The car's true state at ``t_s`` (ENU).

    Attributes
    ----------
    t_s : time [s].
    p_enu_m, v_enu_m_s, a_enu_m_s2 : (2,) position [m], velocity [m/s], acceleration [m/s^2].
    heading_rad : body heading, from +x counter-clockwise, in (-pi, pi].
    yaw_rate_rad_s : heading rate [rad/s].
    """

    t_s: float
    p_enu_m: np.ndarray
    v_enu_m_s: np.ndarray
    a_enu_m_s2: np.ndarray
    heading_rad: float
    yaw_rate_rad_s: float


@dataclass(frozen=True)
class CarLimits:
    """What the car can do: speed [m/s], acceleration/braking [m/s^2], turn rate [rad/s] and its rate."""

    speed_max_m_s: float
    accel_max_m_s2: float
    decel_max_m_s2: float
    yaw_rate_max_rad_s: float
    yaw_accel_max_rad_s2: float
    lateral_accel_max_m_s2: float = math.inf

    def __post_init__(self) -> None:
        for name in ("speed_max_m_s", "accel_max_m_s2", "decel_max_m_s2", "yaw_rate_max_rad_s",
                     "yaw_accel_max_rad_s2", "lateral_accel_max_m_s2"):
            value = getattr(self, name)
            if not value > 0.0:
                raise ScenarioError(f"CarLimits.{name} must be positive, got {value!r}")


@dataclass
class CarState:
    """Mutable unicycle state handed to a driver each step (ENU, SI)."""

    t_s: float
    x_m: float
    y_m: float
    heading_rad: float
    speed_m_s: float
    yaw_rate_rad_s: float


class CarDriver(Protocol):
    """Chooses ``(speed_cmd_m_s, yaw_rate_cmd_rad_s)`` for the next step of ``dt_s`` seconds.

    Called once per integration step in time order, so a driver may keep state (its own
    seeded random generator, a manoeuvre schedule).
    """

    def command(self, state: CarState, dt_s: float) -> tuple[float, float]: ...


class CarTrajectory:
    """A unicycle driven by ``driver`` from an initial state, integrated lazily at ``step_s``.

    Parameters
    ----------
    driver : the input policy.
    limits : speed, acceleration and turn-rate limits.
    p0_enu_m : (2,) start position [m]; ``heading0_rad`` start heading; ``speed0_m_s`` and
        ``yaw_rate0_rad_s`` start speed and turn rate (a car may already be moving at t = 0).
    step_s : integration step [s].
    """

    _CHUNK_S = 5.0

    def __init__(
        self,
        driver: CarDriver,
        limits: CarLimits,
        p0_enu_m=(0.0, 0.0),
        heading0_rad: float = 0.0,
        speed0_m_s: float = 0.0,
        yaw_rate0_rad_s: float = 0.0,
        step_s: float = 0.01,
    ) -> None:
        p0 = np.asarray(p0_enu_m, dtype=float).reshape(-1)
        if p0.shape != (2,) or not np.all(np.isfinite(p0)):
            raise ScenarioError(f"p0_enu_m must be 2 finite numbers, got {p0_enu_m!r}")
        if not (math.isfinite(step_s) and 0.0 < step_s <= 0.1):
            raise ScenarioError(f"step_s must be in (0, 0.1] s, got {step_s!r}")
        if not (0.0 <= speed0_m_s <= limits.speed_max_m_s):
            raise ScenarioError(f"speed0_m_s must be in [0, {limits.speed_max_m_s}], got {speed0_m_s!r}")
        self.driver = driver
        self.limits = limits
        self.step_s = float(step_s)
        self._state = CarState(0.0, float(p0[0]), float(p0[1]), wrap_angle(heading0_rad),
                               float(speed0_m_s), float(yaw_rate0_rad_s))
        # Columns: x, y, heading (unwrapped), speed, yaw rate, dspeed/dt.
        self._rows: list[tuple[float, float, float, float, float, float]] = []
        self._heading_unwrapped = self._state.heading_rad
        self._pending_accel = 0.0
        self._append_row(0.0)
        self._arr = np.empty((0, 6))

    # ----------------------------------------------------------------- integration
    def _append_row(self, accel: float) -> None:
        s = self._state
        self._rows.append((s.x_m, s.y_m, self._heading_unwrapped, s.speed_m_s, s.yaw_rate_rad_s, accel))

    def _integrate_step(self) -> None:
        s = self._state
        lim = self.limits
        h = self.step_s
        speed_cmd, rate_cmd = self.driver.command(s, h)
        speed_cmd = min(max(float(speed_cmd), 0.0), lim.speed_max_m_s)
        dv = speed_cmd - s.speed_m_s
        dv = min(max(dv, -lim.decel_max_m_s2 * h), lim.accel_max_m_s2 * h)
        speed1 = s.speed_m_s + dv
        v_mid = 0.5 * (s.speed_m_s + speed1)
        # Turn rate: its own limit and the lateral-acceleration limit at the current speed.
        r_max = lim.yaw_rate_max_rad_s
        if v_mid > 1e-6:
            r_max = min(r_max, lim.lateral_accel_max_m_s2 / v_mid)
        rate_cmd = min(max(float(rate_cmd), -r_max), r_max)
        dr = min(max(rate_cmd - s.yaw_rate_rad_s, -lim.yaw_accel_max_rad_s2 * h), lim.yaw_accel_max_rad_s2 * h)
        rate1 = s.yaw_rate_rad_s + dr
        rate_mid = 0.5 * (s.yaw_rate_rad_s + rate1)
        dpsi = rate_mid * h
        psi_mid = self._heading_unwrapped + 0.5 * dpsi
        # Exact for constant speed and turn rate over the step (chord of the arc).
        half = 0.5 * dpsi
        chord = 1.0 if abs(half) < 1e-9 else math.sin(half) / half
        s.x_m += v_mid * h * chord * math.cos(psi_mid)
        s.y_m += v_mid * h * chord * math.sin(psi_mid)
        self._heading_unwrapped += dpsi
        s.heading_rad = wrap_angle(self._heading_unwrapped)
        s.speed_m_s = speed1
        s.yaw_rate_rad_s = rate1
        s.t_s = len(self._rows) * h
        # The speed derivative over this step belongs to the step's start row.
        row = self._rows[-1]
        self._rows[-1] = row[:5] + (dv / h,)
        self._append_row(dv / h)

    def _extend_to(self, t_s: float) -> None:
        n_needed = int(math.ceil(t_s / self.step_s)) + 2
        if n_needed <= len(self._rows):
            return
        n_target = n_needed + int(self._CHUNK_S / self.step_s)
        n_done = len(self._arr)
        while len(self._rows) < n_target:
            self._integrate_step()
        # Convert only the new rows (and the last old one, whose acceleration was just set).
        keep = max(n_done - 1, 0)
        self._arr = np.concatenate([self._arr[:keep], np.array(self._rows[keep:])])

    # ----------------------------------------------------------------- queries
    def state(self, t_s: float) -> CarTruth:
        """The car at time ``t_s`` >= 0 [s]."""
        if not (math.isfinite(t_s) and t_s >= 0.0):
            raise ScenarioError(f"car state asked for t = {t_s!r} s; must be finite and >= 0")
        self._extend_to(t_s)
        h = self.step_s
        k = min(int(t_s / h), len(self._arr) - 2)
        u = t_s / h - k
        r0, r1 = self._arr[k], self._arr[k + 1]
        x0, y0, psi0, s0, w0, a0 = r0
        x1, y1, psi1, s1, w1, _ = r1
        vx0, vy0 = s0 * math.cos(psi0), s0 * math.sin(psi0)
        vx1, vy1 = s1 * math.cos(psi1), s1 * math.sin(psi1)
        # Cubic Hermite position from the step's end positions and velocities.
        u2, u3 = u * u, u * u * u
        h00, h10, h01, h11 = 2 * u3 - 3 * u2 + 1, u3 - 2 * u2 + u, -2 * u3 + 3 * u2, u3 - u2
        px = h00 * x0 + h10 * h * vx0 + h01 * x1 + h11 * h * vx1
        py = h00 * y0 + h10 * h * vy0 + h01 * y1 + h11 * h * vy1
        psi = psi0 + u * (psi1 - psi0)
        speed = s0 + u * (s1 - s0)
        rate = w0 + u * (w1 - w0)
        c, s = math.cos(psi), math.sin(psi)
        # a = dspeed/dt along the heading + speed * turn rate across it.
        return CarTruth(
            t_s=float(t_s),
            p_enu_m=np.array([px, py]),
            v_enu_m_s=np.array([speed * c, speed * s]),
            a_enu_m_s2=np.array([a0 * c - speed * rate * s, a0 * s + speed * rate * c]),
            heading_rad=wrap_angle(psi),
            yaw_rate_rad_s=float(rate),
        )

    def sample(self, t_s) -> dict[str, np.ndarray]:
        """States at many times (for plots and tests).

        Returns arrays ``t_s`` (n,), ``p_enu_m``, ``v_enu_m_s``, ``a_enu_m_s2`` (n, 2) and ``heading_rad`` (n,).
        """
        ts = np.asarray(t_s, dtype=float).reshape(-1)
        states = [self.state(float(t)) for t in ts]
        return {
            "t_s": ts,
            "p_enu_m": np.array([s.p_enu_m for s in states]).reshape(-1, 2),
            "v_enu_m_s": np.array([s.v_enu_m_s for s in states]).reshape(-1, 2),
            "a_enu_m_s2": np.array([s.a_enu_m_s2 for s in states]).reshape(-1, 2),
            "heading_rad": np.array([s.heading_rad for s in states]),
        }


class ParkedCar(CarTrajectory):
    """A car parked where ``car`` starts until ``release(t_s)``, then driving ``car`` from there.

    A real car waits for the drone to be in the air; a simulated one that drives off at t = 0
    leaves a fast car (the outdoor scenario: 5-10 m/s) tens of metres away before the take-off
    is over, and the chase measures the catch-up instead. The MAVLink simulation releases the
    car when the chase starts. Same ``state``/``sample`` interface as ``CarTrajectory``.
    """

    def __init__(self, car: CarTrajectory) -> None:  # noqa: D107 - no unicycle of its own
        self._car = car
        self.release_s = math.inf

    def release(self, t_s: float) -> None:
        """Start driving at ``t_s`` (the first call counts)."""
        if not (math.isfinite(t_s) and t_s >= 0.0):
            raise ScenarioError(f"release time must be finite and >= 0, got {t_s!r}")
        if math.isinf(self.release_s):
            self.release_s = float(t_s)

    def state(self, t_s: float) -> CarTruth:
        if not (math.isfinite(t_s) and t_s >= 0.0):
            raise ScenarioError(f"car state asked for t = {t_s!r} s; must be finite and >= 0")
        if t_s < self.release_s:
            start = self._car.state(0.0)
            zero = np.zeros(2)
            return CarTruth(t_s, start.p_enu_m, zero, zero, start.heading_rad, 0.0)
        s = self._car.state(t_s - self.release_s)
        return CarTruth(t_s, s.p_enu_m, s.v_enu_m_s, s.a_enu_m_s2, s.heading_rad, s.yaw_rate_rad_s)
