"""Planner cycle and QP time at N = 10, 20, 40, PIQP beside warm-started OSQP (same QPs).

Run: .venv/bin/python benchmarks/planner_timing.py   (needs the 'bench' extra: pip install -e '.[bench]')
Same as `chase bench --part timing`.
"""

import sys

from companion.cli import main

if __name__ == "__main__":
    sys.exit(main(["bench", "--part", "timing", *sys.argv[1:]]))
