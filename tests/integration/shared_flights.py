"""What tests/integration/conftest.py's shared flights are, for the tests that read them (importable
as ``shared_flights``: pytest puts this directory on sys.path for its test modules)."""

from __future__ import annotations

import csv
from pathlib import Path

CIRCLE_S = 25.0  # the circle, PX4, seed 0: test_companion_loop's circle test and test_sim_transports
RANDOM_S = 40.0  # the random car, PX4, seed 0: test_companion_loop's random-car test and test_identify_sim


def first_seconds_of_chase(run, folder: Path, seconds: float, dst: Path) -> Path:
    """A run folder with the cycles.csv rows of ``folder`` up to ``seconds`` after the chase started.

    A lock-step flight's rows do not depend on how long it goes on: the first rows of a 40 s
    chase are those of a 20 s one (checked: every column equal except the wall-clock solve_ms),
    so this is the shorter flight's log without flying it.
    """
    with open(folder / "cycles.csv", newline="") as fh:
        reader = csv.DictReader(fh)
        fields, rows = reader.fieldnames, [r for r in reader if float(r["t"]) < run.chase_start_s + seconds - 1e-6]
    dst.mkdir(parents=True)
    with open(dst / "cycles.csv", "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=fields, lineterminator="\n")
        w.writeheader()
        w.writerows(rows)
    return dst
