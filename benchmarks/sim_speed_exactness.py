"""CPU time and a fingerprint of a 60 s circle over both transports, for before/after comparisons.

Run in two checkouts, alternately, in one session (issue 10: CPU time, not wall, on a loaded
machine), e.g.::

    for i in 1 2 3; do
      (cd /tmp/before && PYTHONPATH=$PWD .venv/bin/python benchmarks/sim_speed_exactness.py)
      (cd /work/after && PYTHONPATH=$PWD .venv/bin/python benchmarks/sim_speed_exactness.py)
    done

Each prints one JSON line per run: CPU seconds (``time.process_time``), simulated seconds, the
speed-up, the RMS, p95 and max, ``digest``, a sha1 of every logged row (solve times left out)
and of the truth arrays, and ``rows_digest``, the rows' alone. Equal digests: the two trees flew
bit for bit the same flight (equal ``rows_digest`` and figures with different ``digest``: the same
flight, its truth sampled differently).
"""

from __future__ import annotations

import hashlib
import json
import sys
import time

import numpy as np

from companion.config import ChaseConfig
from companion.mavlink_sim import MavlinkSimOptions, run_mavlink
from companion.sim import SimOptions, run_inproc
from sitl_mock.scenarios import make_scenario


def digest(run, truth: bool = True) -> str:
    """sha1 (12 hex digits) of the rows (values as floats, ``solve_ms`` left out, -0.0 as 0.0) and
    the truth (``truth=False``: the rows alone, the flight as the companion logged it)."""
    h = hashlib.sha1()
    for row in run.rows:
        # + 0.0: -0.0 and 0.0 are one value (a logged zero offset's sign follows the heading it was turned by)
        items = sorted((k, v if isinstance(v, (str, bool, type(None))) else float(v) + 0.0)
                       for k, v in row.items() if k != "solve_ms")
        h.update(repr(items).encode())
    if truth:
        h.update(np.ascontiguousarray(run.truth_quad_xy).tobytes())
        h.update(np.ascontiguousarray(run.truth_t_s).tobytes())
    return h.hexdigest()[:12]


def main(transports: list[str]) -> None:
    out = {}
    for transport in transports:
        scenario = make_scenario("circle", seed=0)
        cpu0 = time.process_time()
        if transport == "inproc":
            run = run_inproc(ChaseConfig(), scenario, SimOptions(duration_s=60.0))
        else:
            run = run_mavlink(ChaseConfig(), scenario, MavlinkSimOptions(duration_s=60.0))
        cpu_s = time.process_time() - cpu0
        out[transport] = {"cpu_s": round(cpu_s, 3), "sim_s": run.simulated_s, "x": round(run.simulated_s / cpu_s, 2),
                          "wall_s": round(run.wall_s, 2), "rms_m": run.summary.rms_m, "rows": len(run.rows),
                          "p95_m": run.summary.p95_m, "max_m": run.summary.max_m,
                          "digest": digest(run), "rows_digest": digest(run, truth=False)}
    print(json.dumps(out))


if __name__ == "__main__":
    main(sys.argv[1:] or ["inproc", "mavlink"])
