"""The car filter + predictor alone against the scenario's truth: prediction error vs horizon (issue 11).

Run::

    nice -n 10 .venv/bin/python benchmarks/car_prediction.py [--scenarios random,rc-driver] [--seeds 10-19]
        [--variant NAME='KEY=VALUE;KEY=VALUE' ...] [--duration 60]

No vehicle, no MPC: the scenario's car sensor (rate, noise, latency, jitter, loss) feeds the companion's car
track (`companion.car_track.CarTrack`, stamped by `companion.estimates.CarClockMapper` as the loop does,
drained every setpoint period; `companion.sim.sim_config` as every simulated run), and every planning step
(``planner.mpc.dt_s``) the estimate at ``t`` goes to the configured predictor, whose ``k = 0..N`` is compared
with the true car at ``t + k dt``. Prints, per variant and scenario (mean over the seeds), the RMS position
error at k = 0, 5, 10, 15, 20 and over the whole horizon (the mean over k of the RMS), from 10 s. Cheap (about
a second per 60 s run), for tuning the filter on seeds the closed-loop table does not score; the closed loop
(`benchmarks/prediction_gap.py`, `chase bench --part baselines`) has the final word.
"""

from __future__ import annotations

import argparse
import sys

import numpy as np

from companion.car_track import CarTrack, to_planner
from companion.config import load_config
from companion.estimates import CarClockMapper
from companion.sim import sim_config
from link.ports import TargetObservation
from planner.predictors import make_predictor
from sitl_mock.car_sensor import CarSensor
from sitl_mock.scenarios import make_scenario

STAGES = (0, 5, 10, 15, 20)


def _overrides(body: str) -> list[str]:
    return [kv.strip() for kv in body.split(";") if kv.strip()]


def errors(cfg, scenario: str, seed: int, duration_s: float = 60.0, steady_s: float = 10.0,
           true_stamps: bool = False) -> np.ndarray:
    """(steps, N+1) position error norms of the prediction, m, from ``steady_s``.

    ``true_stamps``: each sample stamped with its true sample time (a car clock synchronised with
    ours) instead of `CarClockMapper`'s sender time + smallest transit delay."""
    sc = make_scenario(scenario, seed=seed)
    cfg = sim_config(cfg, sc)  # the sensor's noise told to the filter, the car's top speed, as every sim run
    sensor = CarSensor(sc.measurement, sc.car, seed=seed + 1000)
    mapper = CarClockMapper(latency_s=cfg.estimation.car_latency_s)
    track = CarTrack(cfg.estimation.car)
    predictor = make_predictor(cfg.planner)
    n, dt = cfg.planner.mpc.horizon, cfg.planner.mpc.dt_s
    period = dt / 2.0
    out = []
    for i in range(int(round(duration_s / period))):
        t = i * period
        batch = [TargetObservation(t, t, s.t_stamp_s, np.array([*s.p_enu_m, 0.0]), np.array([*s.v_enu_m_s, 0.0]),
                                   s.heading_rad, "sim") for s in sensor.poll(t)]
        stamps = [o.t_sender_s for o in batch] if true_stamps else mapper.stamp_all(batch)
        for obs, stamp in zip(batch, stamps):
            track.observe(stamp, obs.position_enu_m[:2], obs.velocity_enu_m_s[:2], obs.heading_rad)
        if i % 2 or not track.ready:
            continue
        predictor.update(to_planner(track.estimate(t)))
        if t < steady_s:
            continue
        pred = predictor.predict(t)
        truth = np.array([sc.car.state(t + k * dt).p_enu_m for k in range(n + 1)])
        out.append(np.linalg.norm(pred.p_m - truth, axis=1))
    return np.array(out)


def _seeds(text: str) -> list[int]:
    if "-" in text:
        a, b = text.split("-")
        return list(range(int(a), int(b) + 1))
    return [int(s) for s in text.split(",")]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    ap.add_argument("--scenarios", default="random,rc-driver")
    ap.add_argument("--seeds", default="10-19", help="a-b or a comma list (the table scores 0-9 / 0-4)")
    ap.add_argument("--duration", type=float, default=60.0)
    ap.add_argument("--variant", action="append", default=[], help="NAME=KEY=VALUE;KEY=VALUE (full key paths)")
    ap.add_argument("--no-default", action="store_true")
    ap.add_argument("--true-stamps", action="store_true", help="stamp samples with their true time (synced clocks)")
    args = ap.parse_args(argv)
    variants = {} if args.no_default else {"default": []}
    for v in args.variant:
        name, _, body = v.partition("=")
        variants[name] = _overrides(body)
    seeds = _seeds(args.seeds)
    print(f"seeds {seeds}: RMS position error (m) at k = {STAGES} and the horizon mean", flush=True)
    for name, overrides in variants.items():
        cfg = load_config(None, overrides)
        for scenario in args.scenarios.split(","):
            per = [errors(cfg, scenario, s, args.duration, true_stamps=args.true_stamps) for s in seeds]
            rms = np.mean([np.sqrt(np.mean(e * e, axis=0)) for e in per], axis=0)
            cells = " ".join(f"{rms[k]:.4f}" for k in STAGES)
            print(f"  {name:>16} {scenario:>9}: {cells}  mean {rms.mean():.4f}", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
