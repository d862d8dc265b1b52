"""A 60 s circle in process: the whole process's CPU and the part spent planning and sampling setpoints.

Run: PYTHONPATH=$PWD .venv/bin/python benchmarks/sim_planner_share.py   (one JSON line)

The circle of `benchmarks/sim_speed_exactness.py inproc` (seed 0, stock world, `ChaseConfig()`),
with `Planner.plan` and the loop's `sample_plan` wrapped by `time.process_time` counters (the
wrappers' own cost is in both trees alike): their CPU seconds, call counts, the run's total CPU
and the flight's digest (`sim_speed_exactness.digest`: equal digests, the same flight bit for
bit). `benchmarks/planner_side_by_side.py --sim K` runs it per tree, alternately.
"""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

import companion.setpoint_policy as setpoint_policy  # noqa: E402
from companion.config import ChaseConfig  # noqa: E402
from companion.sim import SimOptions, run_inproc  # noqa: E402
from planner.planner import Planner  # noqa: E402
from sim_speed_exactness import digest  # noqa: E402
from sitl_mock.scenarios import make_scenario  # noqa: E402


def main() -> None:
    spent = {"plan": 0.0, "sample_plan": 0.0}
    calls = {"plan": 0, "sample_plan": 0}
    plan, sample = Planner.plan, setpoint_policy.sample_plan

    def timed_plan(self, *a, **k):  # type: ignore[no-untyped-def]
        c0 = time.process_time()
        try:
            return plan(self, *a, **k)
        finally:
            spent["plan"] += time.process_time() - c0
            calls["plan"] += 1

    def timed_sample(*a, **k):  # type: ignore[no-untyped-def]
        c0 = time.process_time()
        try:
            return sample(*a, **k)
        finally:
            spent["sample_plan"] += time.process_time() - c0
            calls["sample_plan"] += 1

    Planner.plan = timed_plan  # type: ignore[method-assign]
    setpoint_policy.sample_plan = timed_sample  # type: ignore[assignment]
    scenario = make_scenario("circle", seed=0)
    cpu0 = time.process_time()
    run = run_inproc(ChaseConfig(), scenario, SimOptions(duration_s=60.0))
    cpu_s = time.process_time() - cpu0
    print(json.dumps({"inproc": {"cpu_s": round(cpu_s, 3), "sim_s": run.simulated_s, "rms_m": run.summary.rms_m,
                                 "p95_m": run.summary.p95_m, "max_m": run.summary.max_m, "digest": digest(run),
                                 "plan_cpu_s": round(spent["plan"], 4), "plan_calls": calls["plan"],
                                 "sample_cpu_s": round(spent["sample_plan"], 4), "sample_calls": calls["sample_plan"]}}))


if __name__ == "__main__":
    main()
