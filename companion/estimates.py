"""What the loop knows about the vehicle and the car: the two filters fed from the ports (`companion.loop`).

`Estimates` is `ChaseLoop`'s filters bundle: the vehicle filter (X0) fed with the newest
telemetry position + attitude, the car track fed with every target observation stamped on our
clock by `CarClockMapper`, the latest telemetry snapshot and target observation, and the
bookkeeping that goes with them (the last vehicle stamp judged, the re-initialisations seen).
"""

from __future__ import annotations

import math
from collections import deque

import numpy as np

from companion.car_track import CarTrack
from companion.config import ChaseConfig
from estimation.types import EstimationError, Freshness, VehicleObservation
from estimation.vehicle_filter import VehicleFilter
from link.ports import TargetObservation, Telemetry

CAR_CLOCK_WINDOW = 100  # car samples over which the smallest transit delay is sought


class CarClockMapper:
    """Stamps car observations on our clock from the car's own timestamps.

    The car's clock is not ours and it does not answer TIMESYNC, so the offset is estimated
    the one-way way: ``arrival - sender`` is offset plus transit delay, and the smallest value
    over the last ``window`` samples is the offset plus the smallest delay. Stamps then keep the
    car's own sample spacing (no arrival jitter, no tick quantisation) and are never later than
    the arrival (to the microsecond). Without a sender time the arrival time is used.

    The offset is kept to whole microseconds, a .tlog's resolution: arrival times rebuilt from a
    tlog (`chase replay`) differ from the live clock's in the last bits (0.005 + 0.195 is not
    0.2), the minimum keeps the most negative of those errors for good, and stamps a few 1e-16 s
    off flip ties such as the car filter's ``t - t_maneuver < maneuver_hold_s``. Rounded, the
    live and the replayed offset are the same number and so are the stamps.

    A batch (what one drain returned) is learnt whole before any of it is stamped: a backlog
    read at once (the link buffered while the loop was not reading: the start-up wait, a long
    command) shares one arrival time, so only its newest sample's offset is near the truth.
    Stamped one by one, the first sample of a backlog (no window yet) got "now" and its
    position seconds old, the track started there and the live samples after it were rejected
    until the filter re-initialised (issue 9: a burst of ``car filter re-initialised ... 5
    consecutive rejections`` at connect).

    With a known mean transit delay ``latency_s`` (> 0, `estimation.car_latency_s`, issue 11) the offset
    is instead the median of ``arrival - sender`` minus that delay (clipped to within that delay below the
    smallest value), and a stamp is at most its arrival: the smallest delay is then no longer left in
    every stamp as a lag of the car (rc-driver's 50 +- 10 ms link: ~25 ms; the outdoor GPS's 100 +- 20 ms:
    ~50 ms, 0.4 m at 8 m/s).
    """

    def __init__(self, window: int = CAR_CLOCK_WINDOW, latency_s: float = 0.0) -> None:
        self._offsets: deque[float] = deque(maxlen=window)
        self._latency_s = float(latency_s)

    def stamp(self, obs: TargetObservation) -> float:
        return self.stamp_all([obs])[0]

    def stamp_all(self, batch) -> list[float]:
        """Stamps of ``batch`` (observations in arrival order), on our clock."""
        for obs in batch:
            if math.isfinite(obs.t_sender_s):
                self._offsets.append(obs.t_arrival_s - obs.t_sender_s)
        if not self._offsets:
            return [float(obs.t_s) for obs in batch]
        if self._latency_s > 0.0:
            # The true offset lies in [smallest - latency, smallest] (no delay is negative or beyond the
            # mean): clipped there, a backlog drained at once (one arrival, late) cannot move it further.
            low = min(self._offsets)
            offset = min(max(float(np.median(self._offsets)) - self._latency_s, low - self._latency_s), low)
            offset = round(offset * 1e6) / 1e6
            return [float(min(obs.t_sender_s + offset, obs.t_arrival_s)) if math.isfinite(obs.t_sender_s)
                    else float(obs.t_s) for obs in batch]
        offset = round(min(self._offsets) * 1e6) / 1e6
        return [float(obs.t_sender_s + offset) if math.isfinite(obs.t_sender_s) else float(obs.t_s) for obs in batch]


def feed_vehicle(vehicle: VehicleFilter, t_s: float, p_m, v_m_s, tilt, t_arrival_s: float = math.nan) -> bool:
    """One position + velocity (ENU) with the tilt ``(theta, dtheta, phi, dphi)`` into the vehicle filter.

    ``t_arrival_s`` (when it arrived, same clock) lets the filter reject stamps from the future.
    False when the observation is malformed or the filter does not take it.
    """
    try:
        obs = VehicleObservation(t_s=float(t_s), p_m=p_m, v_m_s=v_m_s, theta_rad=tilt[0], dtheta_rad_s=tilt[1],
                                 phi_rad=tilt[2], dphi_rad_s=tilt[3], t_arrival_s=float(t_arrival_s))
    except EstimationError:
        return False
    return vehicle.update(obs)


def feed_car(track: CarTrack, mapper: CarClockMapper, obs: TargetObservation) -> None:
    """One car observation into the car filter, stamped on our clock by ``mapper``."""
    feed_cars(track, mapper, [obs])


def feed_cars(track: CarTrack, mapper: CarClockMapper, batch) -> None:
    """What one drain returned into the car filter, stamped together by ``mapper`` (`CarClockMapper`)."""
    batch = list(batch)
    for obs, t_s in zip(batch, mapper.stamp_all(batch)):
        # The car filter is planar: the car's altitude is not the chase's business.
        v = obs.velocity_enu_m_s[:2] if np.all(np.isfinite(obs.velocity_enu_m_s[:2])) else None
        track.observe(t_s, obs.position_enu_m[:2], v, obs.heading_rad)


class Estimates:
    """The vehicle filter and the car track of one run, and what last came in from the ports.

    Attributes
    ----------
    vehicle : VehicleFilter
        X0 for the planner (`estimation.vehicle_filter`).
    car : CarTrack
        The car filter with its re-acquisition (`companion.car_track`).
    car_clock : CarClockMapper
        Stamps the car's observations on our clock.
    telemetry : Telemetry or None
        The autopilot's last snapshot (None before the first `feed_telemetry`).
    last_target : TargetObservation or None
        The newest car observation drained.
    """

    def __init__(self, cfg: ChaseConfig) -> None:
        sf = cfg.safety
        self.vehicle = VehicleFilter(cfg.estimation.vehicle)
        self.car = CarTrack(cfg.estimation.car, sf.reacquire_distance_m, sf.approach_speed_m_s, sf.approach_done_m,
                            sf.approach_accel_m_s2, cfg.planner.mpc.horizon * cfg.planner.mpc.dt_s)
        self.car_clock = CarClockMapper(latency_s=cfg.estimation.car_latency_s)
        self.telemetry: Telemetry | None = None
        self.last_target: TargetObservation | None = None
        self._vehicle_t_s = math.nan  # the last position stamp judged by the vehicle filter
        self._vehicle_jumps = 0  # the vehicle filter's jump re-initialisations seen so far

    def feed_telemetry(self, tel: Telemetry) -> None:
        """Keep ``tel`` and feed its position + attitude to the vehicle filter, once per position stamp."""
        self.telemetry = tel
        t = tel.t_position_sender_s if math.isfinite(tel.t_position_sender_s) else tel.t_position_s
        if not math.isfinite(t) or t == self._vehicle_t_s:
            return
        # Whatever the filter decides, this stamp has been judged: not again next cycle.
        self._vehicle_t_s = t
        feed_vehicle(self.vehicle, t, tel.position_enu_m, tel.velocity_enu_m_s, tel.tilt, tel.t_position_s)

    def feed_targets(self, batch: list[TargetObservation]) -> None:
        """What one drain of the `TargetSource` returned, into the car track."""
        if batch:
            self.last_target = batch[-1]
            feed_cars(self.car, self.car_clock, batch)

    def jumped(self) -> tuple[bool, bool]:
        """(the vehicle estimate, the car track) restarted far away since the last call (issue 8)."""
        jumps = self.vehicle.counters.jump_reinits
        vehicle_jumped = jumps > self._vehicle_jumps
        self._vehicle_jumps = jumps
        car_jumped = self.car.reacquired
        self.car.reacquired = False
        return vehicle_jumped, car_jumped

    def vehicle_fresh(self, now: float) -> bool:
        return self.vehicle.ready and self.vehicle.estimate(now).freshness is Freshness.FRESH

    def target_age_s(self, now: float) -> float:
        """Seconds since the last car measurement the filter accepted (inf before the first)."""
        t = self.car.filter.last_measurement_t_s
        return max(0.0, now - t) if math.isfinite(t) else math.inf

    def home_enu_m(self) -> np.ndarray:
        """HOME_POSITION in the local frame from the last telemetry (NaN before any)."""
        return self.telemetry.home_enu_m if self.telemetry is not None else np.full(3, math.nan)
