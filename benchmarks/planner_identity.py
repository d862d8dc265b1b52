"""Every plan of a few recorded chases, written to a file, to compare two trees bit for bit.

Run in each checkout, then compare (issue 11/10: a faster planner must plan exactly as before)::

    (cd /tmp/before && PYTHONPATH=$PWD .venv/bin/python benchmarks/planner_identity.py record /tmp/a.npz)
    (cd /work/after && PYTHONPATH=$PWD .venv/bin/python benchmarks/planner_identity.py record /tmp/b.npz)
    .venv/bin/python benchmarks/planner_identity.py compare /tmp/a.npz /tmp/b.npz

The chases (the `random` car of seed 0, one planner fed its own plan one step on, as
`benchmarks/planner_timing.py` does): N = 20 and N = 40 with the default (PX4) config; N = 20
with the ArduPilot flavour tuning (total-limit polygons, the car_relative reference with its
stretched closings: the box-then-faces path of `TrackingMpc.solve`); and a start 30 m from the
car (the bounded approach reference and its widened terminal disk); and N = 20 with the vehicle
kicked upward by 6 m/s every 25th cycle and restarted there (beyond the vertical speed box: soft plans). Per cycle: the plan's
states, inputs, reference, status, iteration count and whether it started from the plan.
``compare`` prints the largest difference per array and exits 1 unless every array is equal
(``np.array_equal``: NaN-free, so bit for bit up to the sign of zero).
"""

from __future__ import annotations

import dataclasses
import sys

import numpy as np

from companion.bench import _chase_problems
from companion.sim import lockstep_config
from planner.config import PlannerConfig, with_flavour_tuning
from planner.planner import Planner


def _cases() -> dict[str, tuple[PlannerConfig, int, float, float]]:
    """name -> (config, cycles, start distance from the car in m, upward kick every 25th cycle in m/s)."""
    base = lockstep_config(PlannerConfig())
    n40 = dataclasses.replace(base, mpc=dataclasses.replace(base.mpc, horizon=40))
    return {"n20": (base, 600, 0.0, 0.0), "n40": (n40, 600, 0.0, 0.0),
            "ardupilot_n20": (with_flavour_tuning(base, "ardupilot"), 600, 0.0, 0.0), "far_n20": (base, 300, 30.0, 0.0),
            "kicked_n20": (base, 300, 0.0, 6.0)}


def record(path: str) -> None:
    out: dict[str, np.ndarray] = {}
    for name, (cfg, cycles, start_m, kick_m_s) in _cases().items():
        planner = Planner(cfg)
        cars = _chase_problems(cfg, cycles, seed=0)
        x = np.zeros(10)
        x[0], x[4], x[8] = cars[0].p_m[0] + start_m, cars[0].p_m[1], cfg.follow_height_m
        rows: dict[str, list] = {"states": [], "inputs": [], "reference": [], "status": [], "iterations": [],
                                 "from_plan": []}
        for k, car in enumerate(cars):
            if kick_m_s and k % 25 == 24:
                x = x.copy()
                x[9] += kick_m_s
                planner.restart()  # the solve starts from the kicked state itself
            planner.update_car(car)
            res = planner.plan(k * cfg.mpc.dt_s, x)
            rows["states"].append(res.states)
            rows["inputs"].append(res.inputs)
            rows["reference"].append(res.reference)
            rows["status"].append(res.status.value)
            rows["iterations"].append(res.iterations)
            rows["from_plan"].append(res.x0_from_plan)
            x = res.states[1]
        for key, value in rows.items():
            out[f"{name}.{key}"] = np.array(value)
        statuses = {s: rows["status"].count(s) for s in sorted(set(rows["status"]))}
        print(f"{name}: {cycles} cycles, statuses {statuses}")
    np.savez(path, **out)
    print(f"wrote {path}")


def compare(path_a: str, path_b: str) -> int:
    a, b = np.load(path_a), np.load(path_b)
    same = set(a.files) == set(b.files)
    if not same:
        print(f"different arrays: {sorted(set(a.files) ^ set(b.files))}")
    for key in sorted(set(a.files) & set(b.files)):
        x, y = a[key], b[key]
        equal = x.shape == y.shape and np.array_equal(x, y)
        same &= equal
        diff = (float(np.max(np.abs(x - y))) if x.shape == y.shape and x.dtype.kind == "f" else None)
        print(f"{key:>26}: {'equal' if equal else 'DIFFERENT'}{'' if diff is None else f', max |diff| {diff:.3g}'}")
    print("bit-identical" if same else "NOT identical")
    return 0 if same else 1


def main(argv: list[str]) -> int:
    if len(argv) == 2 and argv[0] == "record":
        record(argv[1])
        return 0
    if len(argv) == 3 and argv[0] == "compare":
        return compare(argv[1], argv[2])
    print(__doc__)
    return 2


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
