"""Tracking error of every named scenario x predictor (60 s, seeded), plus random seeds 1-4.

Run: .venv/bin/python benchmarks/scenarios.py      Same as `chase bench --part scenarios`.
"""

import sys

from companion.cli import main

if __name__ == "__main__":
    sys.exit(main(["bench", "--part", "scenarios", *sys.argv[1:]]))
