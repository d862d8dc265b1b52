"""Named, seeded car scenarios and their measurement models (DESIGN.md §4, issue 2).

``make_scenario(name, seed)`` gives the same car trajectory and sensor model for the same name
and seed, so every figure is comparable. Fields are squares centred on the origin and every
car starts at the origin (the quad's home); the ``circle`` is centred at (0, 2 m) so that its
car starts there too. Random drivers draw from their own seeded generator, step by step in
time order, so a trajectory depends on (name, seed) only.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from link.frames import wrap_angle
from sitl_mock.car import CarLimits, CarState, CarTrajectory, ScenarioError
from sitl_mock.car_path import load_car_path

__all__ = [
    "SCENARIO_NAMES",
    "MeasurementModel",
    "Scenario",
    "ScenarioError",
    "circle_scenario",
    "make_scenario",
    "straight_scenario",
]


@dataclass(frozen=True)
class MeasurementModel:
    """How the companion hears the car: rate, Gaussian noise (1-sigma per axis), delay, loss.

    ``latency_s`` is the mean delivery delay after the sample time, ``jitter_s`` the standard
    deviation of a Gaussian added to it (delivery is never before the sample time), ``loss``
    the probability a sample is dropped. ``yaw_rate_noise_rad_s`` applies when
    ``reports_yaw_rate``.
    """

    rate_hz: float
    pos_noise_m: float
    vel_noise_m_s: float
    heading_noise_rad: float
    latency_s: float = 0.0
    jitter_s: float = 0.0
    loss: float = 0.0
    reports_yaw_rate: bool = False
    yaw_rate_noise_rad_s: float = 0.0

    def __post_init__(self) -> None:
        if not (math.isfinite(self.rate_hz) and self.rate_hz > 0.0):
            raise ScenarioError(f"MeasurementModel.rate_hz must be positive, got {self.rate_hz!r}")
        for name in ("pos_noise_m", "vel_noise_m_s", "heading_noise_rad", "latency_s", "jitter_s",
                     "yaw_rate_noise_rad_s"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0.0):
                raise ScenarioError(f"MeasurementModel.{name} must be >= 0, got {value!r}")
        if not (0.0 <= self.loss < 1.0):
            raise ScenarioError(f"MeasurementModel.loss must be in [0, 1), got {self.loss!r}")


@dataclass(frozen=True)
class Scenario:
    """A named chase scenario.

    Attributes
    ----------
    name, description : identification, one line of text.
    car : the car's true motion (``car.state(t_s)``).
    measurement : the sensor model for the car.
    duration_s : suggested run length [s].
    car_speed_max_m_s : the car's true top speed in this scenario (for the planner's V-bar).
    start_p_enu_m : (2,) where the car is at t = 0 [m ENU]; the quad's home is the origin.
    field_half_m : half side of the square the car stays in [m] (inf if unbounded).
    environment : ``"indoor"`` or ``"outdoor"`` (the world's estimate and wind follow it).
    """

    name: str
    description: str
    car: CarTrajectory
    measurement: MeasurementModel
    duration_s: float
    car_speed_max_m_s: float
    start_p_enu_m: np.ndarray
    field_half_m: float = math.inf
    # "indoor" (mocap, still air) or "outdoor" (GNSS, wind): picks the world's estimate and wind
    # (sitl_mock.worlds).
    environment: str = "indoor"


# ----------------------------------------------------------------------------- drivers
class ConstantDriver:
    """Constant speed and turn rate (the ``circle``)."""

    def __init__(self, speed_m_s: float, yaw_rate_rad_s: float) -> None:
        self._cmd = (float(speed_m_s), float(yaw_rate_rad_s))

    def command(self, state: CarState, dt_s: float) -> tuple[float, float]:
        return self._cmd


class LemniscateDriver:
    """Speed and turn rate of Gerono's lemniscate x = a sin(Wt), y = a sin(Wt) cos(Wt).

    Peak speed ``a W sqrt(2)`` at the crossing, least ``0.66 a W`` where |cos Wt|^2 = 3/8 (never stops).
    """

    def __init__(self, half_width_m: float, peak_speed_m_s: float) -> None:
        self.a = float(half_width_m)
        self.w = float(peak_speed_m_s) / (self.a * math.sqrt(2.0))

    def speed_and_rate(self, t_s: float) -> tuple[float, float]:
        a, w = self.a, self.w
        dx, dy = a * w * math.cos(w * t_s), a * w * math.cos(2.0 * w * t_s)
        ddx, ddy = -a * w * w * math.sin(w * t_s), -2.0 * a * w * w * math.sin(2.0 * w * t_s)
        v2 = dx * dx + dy * dy
        return math.sqrt(v2), (dx * ddy - dy * ddx) / v2

    def command(self, state: CarState, dt_s: float) -> tuple[float, float]:
        return self.speed_and_rate(state.t_s + dt_s)


class _Noise:
    """Seeded standard normals drawn in blocks (one generator call per 1024 draws)."""

    def __init__(self, rng: np.random.Generator) -> None:
        self._rng = rng
        self._buf = np.empty(0)
        self._i = 0

    def normal(self) -> float:
        if self._i >= len(self._buf):
            self._buf = self._rng.standard_normal(1024)
            self._i = 0
        self._i += 1
        return float(self._buf[self._i - 1])


class _WallGuard:
    """Turns the car back toward the field centre before it reaches a wall.

    Triggers when the point ``lookahead_s`` ahead leaves the inner square of half side
    ``inner_half_m``; turns at the full rate toward the centre until heading within 20 deg of it.
    """

    def __init__(self, inner_half_m: float, lookahead_s: float, turn_rate_rad_s: float) -> None:
        self.inner = inner_half_m
        self.lookahead = lookahead_s
        self.rate = turn_rate_rad_s
        self.active = False

    def rate_override(self, s: CarState) -> float | None:
        to_centre = math.atan2(-s.y_m, -s.x_m)
        err = wrap_angle(to_centre - s.heading_rad)
        if self.active:
            if abs(err) < math.radians(20.0):
                self.active = False
                return None
        else:
            d = max(s.speed_m_s, 0.3) * self.lookahead
            ax, ay = s.x_m + d * math.cos(s.heading_rad), s.y_m + d * math.sin(s.heading_rad)
            if max(abs(ax), abs(ay)) <= self.inner:
                return None
            self.active = True
        return math.copysign(self.rate, err)


class RandomDriver:
    """Paper simulation 2: smooth random speed and turn rate (Ornstein-Uhlenbeck) in a square field.

    Beyond ``centre_from_m`` (Chebyshev distance from the centre) the turn rate is pulled
    toward the centre's bearing with a gain growing linearly to ``centre_gain`` at the wall,
    and the speed cap falls linearly to ``wall_speed_m_s``, so the car curves back from the
    walls like a driver would; ``guard`` is the hard last resort (rarely used).
    """

    def __init__(self, seed: int, speed_mean: float, speed_std: float, speed_lo: float, speed_hi: float,
                 rate_std: float, rate_max: float, tau_speed_s: float, tau_rate_s: float,
                 guard: _WallGuard, half_m: float, centre_from_m: float, centre_gain: float,
                 wall_speed_m_s: float) -> None:
        self._noise = _Noise(np.random.default_rng(seed))
        self._mean, self._sstd, self._lo, self._hi = speed_mean, speed_std, speed_lo, speed_hi
        self._rstd, self._rmax = rate_std, rate_max
        self._ts, self._tr = tau_speed_s, tau_rate_s
        self._half, self._d0, self._kc, self._v_wall = half_m, centre_from_m, centre_gain, wall_speed_m_s
        self._ds = 0.0
        self._r = 0.0
        self._guard = guard
        self.guard_steps = 0

    def command(self, state: CarState, dt_s: float) -> tuple[float, float]:
        n1, n2 = self._noise.normal(), self._noise.normal()
        self._ds += -self._ds * dt_s / self._ts + self._sstd * math.sqrt(2.0 * dt_s / self._ts) * n1
        self._r += -self._r * dt_s / self._tr + self._rstd * math.sqrt(2.0 * dt_s / self._tr) * n2
        speed = min(max(self._mean + self._ds, self._lo), self._hi)
        d = max(abs(state.x_m), abs(state.y_m))
        w = min(max((d - self._d0) / (self._half - self._d0), 0.0), 1.0)
        speed = max(min(speed, self._hi - w * (self._hi - self._v_wall)), self._lo)
        to_centre = wrap_angle(math.atan2(-state.y_m, -state.x_m) - state.heading_rad)
        rate = self._r + self._kc * w * to_centre
        override = self._guard.rate_override(state)
        if override is not None:
            self.guard_steps += 1
            return speed, override
        return speed, min(max(rate, -self._rmax), self._rmax)


class RcDriver:
    """An RC driver: cruises, turns sharply, stops and bursts; manoeuvres drawn from a seeded RNG."""

    _KINDS = ("cruise", "turn", "stop", "burst")
    _P = (0.35, 0.3, 0.15, 0.2)

    def __init__(self, seed: int, speed_max: float, guard: _WallGuard) -> None:
        self._rng = np.random.default_rng(seed)
        self._vmax = speed_max
        self._guard = guard
        self._until = 0.0
        self._cmd = (0.0, 0.0)

    def _next_manoeuvre(self, t_s: float) -> None:
        rng = self._rng
        kind = self._KINDS[int(rng.choice(4, p=self._P))]
        sign = 1.0 if rng.random() < 0.5 else -1.0
        if kind == "cruise":
            cmd, dur = (rng.uniform(1.0, self._vmax), rng.uniform(-0.3, 0.3)), rng.uniform(1.0, 3.0)
        elif kind == "turn":
            cmd, dur = (rng.uniform(0.8, 1.5), sign * rng.uniform(1.5, 2.5)), rng.uniform(0.5, 1.5)
        elif kind == "stop":
            cmd, dur = (0.0, 0.0), rng.uniform(0.5, 1.5)
        else:
            cmd, dur = (self._vmax, 0.0), rng.uniform(0.8, 2.0)
        self._cmd = (float(cmd[0]), float(cmd[1]))
        self._until = t_s + float(dur)

    def command(self, state: CarState, dt_s: float) -> tuple[float, float]:
        if state.t_s >= self._until:
            self._next_manoeuvre(state.t_s)
        override = self._guard.rate_override(state)
        if override is not None:
            return min(max(self._cmd[0], 0.8), 1.2), override
        return self._cmd


# ----------------------------------------------------------------------------- scenarios
MOCAP_10HZ = MeasurementModel(rate_hz=10.0, pos_noise_m=0.005, vel_noise_m_s=0.02, heading_noise_rad=0.01)
RC_EXPERIMENT = MeasurementModel(rate_hz=10.0, pos_noise_m=0.005, vel_noise_m_s=0.02, heading_noise_rad=0.01,
                                 latency_s=0.05, jitter_s=0.01, loss=0.05)
GPS_5HZ = MeasurementModel(rate_hz=5.0, pos_noise_m=0.5, vel_noise_m_s=0.1, heading_noise_rad=0.05,
                           latency_s=0.1, jitter_s=0.02, loss=0.02)


def _circle(seed: int) -> Scenario:
    radius, speed = 2.0, 1.0
    # Counter-clockwise around (0, radius): starts at the origin heading East.
    car = CarTrajectory(ConstantDriver(speed, speed / radius),
                        CarLimits(speed, 2.0, 2.0, 1.0, 2.0), p0_enu_m=(0.0, 0.0), heading0_rad=0.0,
                        speed0_m_s=speed, yaw_rate0_rad_s=speed / radius)
    return Scenario("circle", "circle r = 2 m at 1 m/s, 10 Hz mocap (5 mm), no latency", car, MOCAP_10HZ,
                    60.0, speed, np.zeros(2), 2.0 * radius)


def circle_scenario(speed_m_s: float, radius_m: float = 2.0) -> Scenario:
    """The ``circle`` at another speed or radius (the docking benchmark's circle tracks, issue 12)."""
    if not (math.isfinite(speed_m_s) and speed_m_s > 0.0 and math.isfinite(radius_m) and radius_m > 0.0):
        raise ScenarioError(f"circle needs speed and radius > 0, got {speed_m_s!r} m/s, {radius_m!r} m")
    rate = speed_m_s / radius_m
    car = CarTrajectory(ConstantDriver(speed_m_s, rate),
                        CarLimits(speed_m_s, 2.0, 2.0, max(1.0, 1.5 * rate), 2.0), p0_enu_m=(0.0, 0.0),
                        heading0_rad=0.0, speed0_m_s=speed_m_s, yaw_rate0_rad_s=rate)
    return Scenario(f"circle-{speed_m_s:g}", f"circle r = {radius_m:g} m at {speed_m_s:g} m/s, 10 Hz mocap (5 mm)",
                    car, MOCAP_10HZ, 60.0, speed_m_s, np.zeros(2), 2.0 * radius_m)


def straight_scenario(speed_m_s: float, heading_rad: float = 0.0) -> Scenario:
    """A car on a straight road at a constant speed from the origin (issue 12's straight track)."""
    if not (math.isfinite(speed_m_s) and speed_m_s > 0.0 and math.isfinite(heading_rad)):
        raise ScenarioError(f"straight needs a speed > 0 and a finite heading, got {speed_m_s!r}, {heading_rad!r}")
    car = CarTrajectory(ConstantDriver(speed_m_s, 0.0), CarLimits(speed_m_s, 2.0, 2.0, 1.0, 2.0),
                        p0_enu_m=(0.0, 0.0), heading0_rad=float(heading_rad), speed0_m_s=speed_m_s)
    return Scenario(f"straight-{speed_m_s:g}", f"straight road at {speed_m_s:g} m/s, 10 Hz mocap (5 mm)", car,
                    MOCAP_10HZ, 60.0, speed_m_s, np.zeros(2), math.inf)


def _random(seed: int) -> Scenario:
    half = 4.0
    limits = CarLimits(speed_max_m_s=1.5, accel_max_m_s2=0.8, decel_max_m_s2=1.2, yaw_rate_max_rad_s=1.0,
                       yaw_accel_max_rad_s2=1.5)
    guard = _WallGuard(inner_half_m=half - 0.8, lookahead_s=0.8, turn_rate_rad_s=1.0)
    driver = RandomDriver(seed, speed_mean=1.0, speed_std=0.35, speed_lo=0.5, speed_hi=1.5, rate_std=0.3,
                          rate_max=1.0, tau_speed_s=4.0, tau_rate_s=3.0, guard=guard, half_m=half,
                          centre_from_m=1.0, centre_gain=1.5, wall_speed_m_s=0.6)
    heading0 = float(np.random.default_rng(seed).uniform(-math.pi, math.pi))
    car = CarTrajectory(driver, limits, speed0_m_s=1.0, heading0_rad=heading0)
    return Scenario("random", "random drive in an 8 m square, 0.5-1.5 m/s (paper sim. 2), 10 Hz mocap",
                    car, MOCAP_10HZ, 60.0, 1.5, np.zeros(2), half)


def _rc_driver(seed: int) -> Scenario:
    half = 4.0
    limits = CarLimits(speed_max_m_s=2.0, accel_max_m_s2=3.0, decel_max_m_s2=5.0, yaw_rate_max_rad_s=2.5,
                       yaw_accel_max_rad_s2=8.0, lateral_accel_max_m_s2=4.0)
    guard = _WallGuard(inner_half_m=half - 1.8, lookahead_s=0.8, turn_rate_rad_s=2.5)
    car = CarTrajectory(RcDriver(seed, 2.0, guard), limits)
    return Scenario("rc-driver", "RC car: sharp turns, stops, bursts to 2 m/s; 50 ms latency, 10 ms jitter, "
                    "5 % loss, 5 mm noise", car, RC_EXPERIMENT, 60.0, 2.0, np.zeros(2), half)


def _figure8(seed: int) -> Scenario:
    driver = LemniscateDriver(half_width_m=3.0, peak_speed_m_s=1.0)
    speed0, rate0 = driver.speed_and_rate(0.0)
    limits = CarLimits(speed_max_m_s=1.0 + 1e-6, accel_max_m_s2=5.0, decel_max_m_s2=5.0, yaw_rate_max_rad_s=5.0,
                       yaw_accel_max_rad_s2=50.0)
    car = CarTrajectory(driver, limits, heading0_rad=math.pi / 4.0, speed0_m_s=speed0, yaw_rate0_rad_s=rate0)
    return Scenario("figure8", "lemniscate 6 m x 3 m, 1 m/s at the crossing, 10 Hz mocap", car, MOCAP_10HZ,
                    60.0, 1.0, np.zeros(2), 3.5)


def _outdoor(seed: int) -> Scenario:
    half = 150.0
    limits = CarLimits(speed_max_m_s=10.0, accel_max_m_s2=2.0, decel_max_m_s2=4.0, yaw_rate_max_rad_s=0.6,
                       yaw_accel_max_rad_s2=0.5, lateral_accel_max_m_s2=3.0)
    guard = _WallGuard(inner_half_m=half - 40.0, lookahead_s=3.0, turn_rate_rad_s=0.6)
    driver = RandomDriver(seed, speed_mean=7.5, speed_std=1.5, speed_lo=5.0, speed_hi=10.0, rate_std=0.2,
                          rate_max=0.4, tau_speed_s=6.0, tau_rate_s=4.0, guard=guard, half_m=half,
                          centre_from_m=50.0, centre_gain=0.4, wall_speed_m_s=5.0)
    heading0 = float(np.random.default_rng(seed).uniform(-math.pi, math.pi))
    car = CarTrajectory(driver, limits, speed0_m_s=5.0, heading0_rad=heading0)
    return Scenario("outdoor", "road car at 5-10 m/s with turns in a 300 m square; GPS 5 Hz, 0.5 m, 100 ms",
                    car, GPS_5HZ, 120.0, 10.0, np.zeros(2), half, environment="outdoor")


_BUILDERS = {
    "circle": _circle,
    "random": _random,
    "rc-driver": _rc_driver,
    "figure8": _figure8,
    "outdoor": _outdoor,
}
SCENARIO_NAMES: tuple[str, ...] = tuple(_BUILDERS)


def make_scenario(name: str, seed: int = 0, car_path=None, car_path_until_s: float | None = None) -> Scenario:
    """Build scenario ``name`` with ``seed``.

    With ``car_path`` (a CSV file, see ``sitl_mock.car_path``) the car replays the recorded path
    and the named scenario contributes only its measurement model; duration and top speed then
    come from the path. ``car_path_until_s``: a run that long (car time) keeps only the rows it
    drives (`sitl_mock.car_path.load_car_path`'s ``keep_until_s``; every row is still checked).

    Raises
    ------
    ScenarioError
        Unknown name (the message lists the valid ones) or an unreadable car path.
    """
    builder = _BUILDERS.get(name)
    if builder is None:
        raise ScenarioError(f"unknown scenario {name!r}; valid: {', '.join(SCENARIO_NAMES)}")
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ScenarioError(f"seed must be a non-negative integer, got {seed!r}")
    scenario = builder(int(seed))
    if car_path is None:
        return scenario
    path = load_car_path(car_path, keep_until_s=car_path_until_s)
    return Scenario(
        name=f"{name}+car-path",
        description=f"recorded path {car_path} with the {name} measurement model",
        car=path,
        measurement=scenario.measurement,
        duration_s=path.duration_s,
        car_speed_max_m_s=path.speed_max_m_s,
        start_p_enu_m=path.state(0.0).p_enu_m,
        field_half_m=math.inf,
        environment=scenario.environment,
    )
