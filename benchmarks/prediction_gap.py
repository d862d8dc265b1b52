"""Where the MPC loses to the oracle: the car's present estimate or its predicted future (issue 11).

Run::

    nice -n 10 .venv/bin/python benchmarks/prediction_gap.py [--only random:0,rc-driver:0]
        [--modes mpc,oracle,true-present,true-future] [--set KEY=VALUE ...] [--duration 60]

Each flight is the companion over MAVLink in lock-step against sitl_mock (stock world, PX4),
the default MPC, with its predictor wrapped (`GapPredictor`) to log, every planning step, the
predicted car against the scenario's truth at ``t + k dt`` (k = 0..N). Modes swap what the MPC is
given:

- ``mpc``: the configured predictor fed by the car filter (what flies);
- ``oracle``: the true future (as `planner.oracle`);
- ``true-present``: the configured predictor fed the TRUE car state at ``t`` (position, velocity,
  heading, yaw rate): no estimation error, the prediction model's own error;
- ``true-future``: the filter's present (``k = 0``) plus the true future's displacement
  from the true present: the estimate's error, a perfect prediction of the motion;
- ``driver-state``: the best any causal predictor can do (random, rc-driver, outdoor): the scenario's
  car rolled out from its TRUE state and its driver's internal state (the random driver's
  Ornstein-Uhlenbeck speed and turn-rate terms, the RC driver's current command held) with the
  driver's future noise set to zero; what is left is the driver's future randomness;
- ``true-until-K`` (K a stage): the true future up to stage K, then the configured predictor fed the
  true state at ``t + K dt``: how much of the horizon the MPC's figure depends on;
- ``MODE@D`` (e.g. ``oracle@0.02``): MODE's prediction moved D seconds back along its velocity
  (``p - D v``): the car as it was D s earlier, the frame of an autopilot estimate D s late.

Prints per mode RMS / p95 / max of the true horizontal tracking error (from 10 s), and the
prediction's position error (RMS and p95 over the planning steps from 10 s) at k = 0, 2, 5, 10,
15, 20, split along / across the car's true direction of motion. Figures only.
"""

from __future__ import annotations

import argparse
import copy
import math
import sys

import numpy as np

from companion.config import load_config
from companion.mavlink_sim import MavlinkSimOptions, run_mavlink
from planner.predictors import make_predictor
from planner.types import CarMeasurement, CarPrediction
from sitl_mock.car import CarTrajectory
from sitl_mock.scenarios import RandomDriver, make_scenario

MODES = ("mpc", "oracle", "true-present", "true-future", "driver-state")  # and "true-until-K"
STAGES = (0, 2, 5, 10, 15, 20)


class _NoNoise:
    def normal(self) -> float:
        return 0.0


class RecordingDriver:
    """Wraps a scenario's driver; keeps its internal state after every integration step."""

    def __init__(self, inner) -> None:
        self.inner = inner
        self.states: list = []

    def command(self, state, dt_s: float):
        cmd = self.inner.command(state, dt_s)
        d = self.inner
        if isinstance(d, RandomDriver):
            self.states.append((d._ds, d._r, d._guard.active))
        else:
            self.states.append((d._cmd, d._guard.active))
        return cmd


class DriverStateFuture:
    """The car from its true state and its driver's state, the driver's future noise zero (module docstring)."""

    def __init__(self, traj: CarTrajectory, parked, recorder: RecordingDriver) -> None:
        self.traj, self.parked, self.rec = traj, parked, recorder

    def __call__(self, t_s: float, taus: np.ndarray):
        """(p, v, a) at ``t_s + taus``."""
        tc = t_s - self.parked.release_s
        h = self.traj.step_s
        if not math.isfinite(tc) or tc < h:
            rows = [self.parked.state(max(t_s + float(u), 0.0)) for u in taus]
        else:
            self.traj.state(tc + 1.0)  # integrated (and recorded) past the row
            i = int(tc / h)
            x, y, psi, speed, rate, _ = self.traj._arr[i]
            d = copy.copy(self.rec.inner)
            guard = copy.copy(d._guard)
            d._guard = guard
            st = self.rec.states[i - 1]
            if isinstance(d, RandomDriver):
                d._noise = _NoNoise()
                d._ds, d._r, guard.active = st
            else:
                d._cmd, guard.active = st
                d._until = math.inf
            roll = CarTrajectory(d, self.traj.limits, (x, y), psi, min(speed, self.traj.limits.speed_max_m_s), rate,
                                 step_s=h)
            roll._CHUNK_S = 0.2
            rows = [roll.state(max(tc - i * h + float(u), 0.0)) for u in taus]
        return (np.array([r.p_enu_m for r in rows]), np.array([r.v_enu_m_s for r in rows]),
                np.array([r.a_enu_m_s2 for r in rows]))


class GapPredictor:
    """Wraps a predictor; logs its error against the truth and swaps present / future by ``mode``."""

    def __init__(self, inner, truth, mode: str, cfg, log: list, driver: DriverStateFuture | None = None) -> None:
        self.inner, self.truth, self.mode, self.log, self.driver = inner, truth, mode, log, driver
        self.n, self.dt, self.cfg = cfg.mpc.horizon, cfg.mpc.dt_s, cfg
        self.shadow = make_predictor(cfg) if mode == "true-present" else None

    def update(self, car: CarMeasurement) -> None:
        self.inner.update(car)

    def _true(self, t_s: float):
        rows = [self.truth(max(t_s + k * self.dt, 0.0)) for k in range(self.n + 1)]
        return (np.array([r.p_enu_m for r in rows]), np.array([r.v_enu_m_s for r in rows]),
                np.array([r.a_enu_m_s2 for r in rows]), rows[0])

    def predict(self, t_s: float) -> CarPrediction:
        mode, _, lag = self.mode.partition("@")
        self.mode = mode
        out = self._given(t_s)
        self.mode = self.mode if not lag else f"{mode}@{lag}"
        if lag:
            out = _replace(out, out.p_m - float(lag) * out.v_m_s, out.v_m_s, out.a_m_s2)
        p, v, _, _ = self._true(t_s)
        self.log.append((t_s, out.p_m.copy(), p, v))
        return out

    def _given(self, t_s: float) -> CarPrediction:
        pred = self.inner.predict(t_s)
        if self.mode == "mpc":
            return pred
        p, v, a, now = self._true(t_s)
        if self.mode == "oracle":
            return _replace(pred, p, v, a)
        if self.mode == "true-future":
            return _replace(pred, pred.p_m[0] + (p - p[0]), pred.v_m_s[0] + (v - v[0]), a)
        if self.mode.startswith("true-until-"):
            k = int(self.mode.rsplit("-", 1)[1])
            far = make_predictor(self.cfg)
            s = self.truth(t_s + k * self.dt)
            far.update(CarMeasurement(s.t_s, s.p_enu_m.copy(), s.v_enu_m_s.copy(), s.heading_rad, s.yaw_rate_rad_s))
            tail = far.predict(s.t_s)
            n = self.n - k + 1
            return _replace(pred, np.vstack([p[:k], tail.p_m[:n]]), np.vstack([v[:k], tail.v_m_s[:n]]),
                            np.vstack([a[:k], tail.a_m_s2[:n]]))
        if self.mode == "driver-state" and self.driver is not None:
            return _replace(pred, *self.driver(t_s, self.dt * np.arange(self.n + 1)))
        shadow = self.shadow if self.shadow is not None else make_predictor(self.cfg)
        self.shadow = shadow
        shadow.update(CarMeasurement(t_s, now.p_enu_m.copy(), now.v_enu_m_s.copy(), now.heading_rad,
                                     now.yaw_rate_rad_s))
        return shadow.predict(t_s)


def _replace(pred: CarPrediction, p, v, a) -> CarPrediction:
    return CarPrediction(t_s=pred.t_s, dt_s=pred.dt_s, p_m=p, v_m_s=v, a_m_s2=a, bf_radius_m=pred.bf_radius_m,
                         centre_m=p[-1].copy(), radius_m=0.0)


def prediction_errors(log: list, t0_s: float) -> dict[int, tuple[float, float, float, float]]:
    """Per stage k: (RMS, p95) of |error|, RMS along and across the true velocity, over steps after ``t0_s``."""
    rows = [r for r in log if r[0] >= t0_s]
    out = {}
    for k in STAGES:
        e = np.array([r[1][k] - r[2][k] for r in rows])
        v = np.array([r[3][k] for r in rows])
        sp = np.linalg.norm(v, axis=1)
        u = np.where(sp[:, None] > 0.05, v / np.maximum(sp, 1e-9)[:, None], 0.0)
        along = np.sum(e * u, axis=1)
        across = e[:, 0] * (-u[:, 1]) + e[:, 1] * u[:, 0]
        d = np.linalg.norm(e, axis=1)
        out[k] = (float(np.sqrt(np.mean(d * d))), float(np.percentile(d, 95)),
                  float(np.sqrt(np.mean(along**2))), float(np.sqrt(np.mean(across**2))))
    return out


def fly(cfg, scenario: str, seed: int, mode: str, duration_s: float, true_stamps: bool = False):
    log: list = []

    sc = make_scenario(scenario, seed=seed)
    recorder = None
    if mode == "driver-state":
        recorder = RecordingDriver(sc.car.driver)
        sc.car.driver = recorder

    def before(app, world):
        planner = app.loop.planner
        driver = None
        if recorder is not None:
            parked = world.scenario.car._car
            driver = DriverStateFuture(parked._car, parked, recorder)
        planner.predictor = GapPredictor(planner.predictor, world.scenario.car.state, mode, app.planner_cfg, log,
                                         driver)
        if true_stamps:  # the car's clock is the simulation's: its own stamps, no transit delay left in them
            app.loop.est.car_clock.stamp_all = lambda batch: [float(o.t_sender_s) for o in batch]

    run = run_mavlink(cfg, sc,
                      MavlinkSimOptions(duration_s=duration_s, seed=seed, world="stock"), before_chase=before)
    s = run.summary
    return (s.rms_m, s.p95_m, s.max_m), prediction_errors(log, run.chase_start_s + 10.0)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    ap.add_argument("--only", default="random:0,rc-driver:0")
    ap.add_argument("--modes", default=",".join(MODES))
    ap.add_argument("--duration", type=float, default=60.0)
    ap.add_argument("--set", action="append", default=[], help="config override KEY=VALUE (full key path)")
    ap.add_argument("--no-errors", action="store_true", help="only the tracking figures")
    ap.add_argument("--true-stamps", action="store_true", help="car samples stamped with their true time")
    args = ap.parse_args(argv)
    cfg = load_config(None, args.set)
    runs = [(o.split(":")[0], int(o.split(":")[1])) for o in args.only.split(",")]
    print(f"MAVLink lock-step, stock world, PX4, {args.duration:g} s; overrides {args.set}", flush=True)
    for scenario, seed in runs:
        for mode in args.modes.split(","):
            track, err = fly(cfg, scenario, seed, mode, args.duration, args.true_stamps)
            print(f"{scenario} {seed} {mode:>12}: tracking RMS / p95 / max {track[0]:.3f} / {track[1]:.3f} / "
                  f"{track[2]:.3f}", flush=True)
            if not args.no_errors:
                cells = "  ".join(f"k{k}({k * cfg.planner.mpc.dt_s:.2f}s) {e[0]:.3f}/{e[1]:.3f} "
                                  f"[{e[2]:.3f}|{e[3]:.3f}]" for k, e in err.items())
                print(f"    prediction error RMS/p95 [along|across RMS] m: {cells}", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
