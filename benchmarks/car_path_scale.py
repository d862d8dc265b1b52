"""How long a big ``--car-path`` takes and how much memory it holds (issue 13).

Writes a recorded path of N rows (a 1 m/s circle sampled at 1 kHz, so N rows = N/1000 s), then
runs, each in a fresh process so the peak memory (max RSS) is the run's own:

- ``load``: ``sitl_mock.car_path.load_car_path`` alone (the start-up cost the issue measured);
- ``load, numpy reader``: the same with the decimal parser switched off, so every cell goes
  through numpy's C reader (``numpy.loadtxt`` in blocks of lines): the reader before the decimal
  parser, measured side by side at the same machine load;
- ``sim``: ``chase sim --transport inproc --car-path FILE --duration 12 --no-plot`` (the issue's
  12 s simulation), wall time and max RSS of the whole process.

Run: .venv/bin/python benchmarks/car_path_scale.py [ROWS ...]   (default 200000 2000000)
Prints one line per case; the figures go in docs/RESULTS.md. Timings depend on the machine.
"""

from __future__ import annotations

import math
import os
import subprocess
import sys
import tempfile
from pathlib import Path

LOAD = ("import sys, resource, time; t0 = time.perf_counter(); from sitl_mock.car_path import load_car_path; "
        "p = load_car_path(sys.argv[1]); print(f'{time.perf_counter() - t0:.2f} '"
        "f'{resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024:.0f} {p.duration_s:.1f} {p.speed_max_m_s:.3f}')")


LOAD_NUMPY_READER = LOAD.replace("from sitl_mock.car_path import load_car_path; ",
                                 "import sitl_mock.car_path as cp; cp._decimal_values = lambda *a: None; "
                                 "load_car_path = cp.load_car_path; ")

SIM = ("import sys, resource, time; from companion.cli import main; t0 = time.perf_counter(); rc = main(sys.argv[1:]); "
       "print(f'{time.perf_counter() - t0:.2f} {resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024:.0f}'); "
       "sys.exit(rc)")


def write_path(path: Path, rows: int, rate_hz: float = 1000.0) -> None:
    with open(path, "w") as f:
        f.write("t,x,y\n")
        chunk = []
        for i in range(rows):
            t = i / rate_hz
            chunk.append(f"{t:.3f},{2.0 * math.cos(0.5 * t):.6f},{2.0 * math.sin(0.5 * t):.6f}\n")
            if len(chunk) == 100_000:
                f.writelines(chunk)
                chunk.clear()
        f.writelines(chunk)


def _child(argv: list[str]) -> list[str]:
    """The child's last stdout line, split (it reports its own time and max RSS)."""
    res = subprocess.run(argv, capture_output=True, text=True, env=dict(os.environ), check=False)
    if res.returncode != 0:
        raise SystemExit(f"{argv}: exit {res.returncode}: {res.stderr.strip()}")
    return res.stdout.strip().splitlines()[-1].split()


def _load_average() -> str:
    return "/".join(f"{x:.1f}" for x in os.getloadavg())


def main(rows_list: list[int]) -> int:
    print(f"load average (1/5/15 min) at start: {_load_average()}", flush=True)
    with tempfile.TemporaryDirectory() as tmp:
        for rows in sorted(rows_list):
            csv_path = Path(tmp) / f"path_{rows}.csv"
            write_path(csv_path, rows)
            size_mb = csv_path.stat().st_size / 1e6
            load_s, load_rss, duration, vmax = _child([sys.executable, "-c", LOAD, str(csv_path)])
            old_s, old_rss, old_duration, old_vmax = _child([sys.executable, "-c", LOAD_NUMPY_READER, str(csv_path)])
            if (old_duration, old_vmax) != (duration, vmax):
                raise SystemExit(f"the two readers disagree: {old_duration} s / {old_vmax} m/s vs {duration} / {vmax}")
            wall, rss = _child([sys.executable, "-c", SIM, "-q", "sim", "--transport", "inproc", "--car-path",
                                str(csv_path), "--duration", "12", "--no-plot", "--out", str(Path(tmp) / "sim")])
            print(f"{rows:>9} rows ({size_mb:.0f} MB, {float(duration):.0f} s of path, top speed {vmax} m/s): "
                  f"load {load_s} s, max RSS {load_rss} MB (numpy reader: {old_s} s, {old_rss} MB) | "
                  f"12 s chase sim: {wall} s wall, max RSS {rss} MB | load average {_load_average()}",
                  flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main([int(a) for a in sys.argv[1:]] or [200_000, 2_000_000]))
