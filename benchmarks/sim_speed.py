"""Wall and CPU time of a 60 s circle simulation, in process and over MAVLink lock-step: how much faster than real time.

Run: .venv/bin/python benchmarks/sim_speed.py      Same as `chase bench --part speed`.
"""

import sys

from companion.cli import main

if __name__ == "__main__":
    sys.exit(main(["bench", "--part", "speed", *sys.argv[1:]]))
