"""What the car and vehicle filters share: input checks, stamp order, counters, query times.

Both filters follow one rule set (DESIGN.md §1, "Time": nothing here reads a clock): a
measurement with a stamp equal to the last accepted one is a duplicate, an older one is out of
order, and both are dropped and counted without touching the state; a query names its own
time ``t_s`` and is answered from the last accepted measurement, whose age gives the freshness.
"""

from __future__ import annotations

import math
from typing import Generic, TypeVar

import numpy as np

from estimation.types import EstimationError, FilterCounters

CfgT = TypeVar("CfgT")
ObsT = TypeVar("ObsT")


class StampedFilter(Generic[CfgT, ObsT]):
    """Base of `estimation.car_filter.CarFilter` and `estimation.vehicle_filter.VehicleFilter`.

    A subclass names its config and observation types and what it tracks (``_subject``, for
    error messages), calls ``super().__init__(cfg)`` first and ``self.reset()`` last.
    """

    _config_type: type[CfgT]
    _observation_type: type[ObsT]
    _subject: str

    def __init__(self, cfg: CfgT) -> None:
        if not isinstance(cfg, self._config_type):
            raise EstimationError(
                f"{type(self).__name__}: expected a {self._config_type.__name__}, got {type(cfg).__name__}"
            )
        self._cfg = cfg
        self._counts = {name: 0 for name in FilterCounters.__dataclass_fields__}

    def reset(self) -> None:
        """Forget the state (the counters are kept); the next measurement initialises."""
        self._x: np.ndarray | None = None
        self._P: np.ndarray | None = None
        self._t_last_s = math.nan

    @property
    def config(self) -> CfgT:
        return self._cfg

    @property
    def ready(self) -> bool:
        """True once a measurement was accepted, so `estimate` can answer."""
        return self._x is not None

    @property
    def last_measurement_t_s(self) -> float:
        """Stamp (s) of the last accepted measurement; NaN before the first."""
        return self._t_last_s

    @property
    def counters(self) -> FilterCounters:
        """A snapshot of what happened to the measurements so far (the vehicle filter never gates)."""
        return FilterCounters(**self._counts)

    def _state(self) -> tuple[np.ndarray, np.ndarray]:
        """The state and its covariance; only called once a measurement was accepted."""
        if self._x is None or self._P is None:
            raise EstimationError(f"{type(self).__name__}: no {self._subject} measurement accepted yet")
        return self._x, self._P

    def _check_observation(self, obs: object) -> None:
        if not isinstance(obs, self._observation_type):
            raise EstimationError(
                f"{type(self).__name__}.update: expected a {self._observation_type.__name__}, got {type(obs).__name__}"
            )

    def _stamp_rejected(self, t_s: float) -> bool:
        """True (and counted) for a stamp equal to or older than the last accepted one."""
        if self._x is None:
            return False
        if t_s == self._t_last_s:
            self._counts["duplicates"] += 1
            return True
        if t_s < self._t_last_s:
            self._counts["out_of_order"] += 1
            return True
        return False

    def _query_time(self, t_s: float) -> tuple[float, float]:
        """``(t_s, t_s - last accepted stamp)`` for `estimate`, both in s.

        Raises
        ------
        EstimationError
            Before the first accepted measurement, or for a non-finite ``t_s``.
        """
        name = type(self).__name__
        if self._x is None:
            raise EstimationError(f"{name}.estimate: no {self._subject} measurement accepted yet")
        t_s = float(t_s)
        if not math.isfinite(t_s):
            raise EstimationError(f"{name}.estimate: t_s must be finite, got {t_s}")
        return t_s, t_s - self._t_last_s


MemoKey = tuple[tuple[object, ...], tuple["np.ndarray | None", ...]]


def _same_query(key: MemoKey, values: tuple[object, ...], arrays: tuple[np.ndarray | None, ...]) -> bool:
    """A memoised estimate's key (``(values, arrays)``) matches: equal values, the very same arrays.

    The key holds the state arrays it was computed from, so their ids cannot be reused while it
    lives; the filters replace their state arrays on every change and never write into them.
    """
    return key[0] == values and all(a is b for a, b in zip(key[1], arrays))
