"""Render the baselines table from the rows `chase bench --part baselines` wrote (baselines.jsonl).

For a table whose run was interrupted (the rows so far) or to re-render after a docs change:
``python benchmarks/baselines_markdown.py runs/bench/baselines.jsonl "chase bench --part baselines ..."``.
"""

from __future__ import annotations

import json
import sys

from companion.baselines_bench import markdown, with_ratios


def main(argv: list[str]) -> int:
    if len(argv) < 2:
        print(__doc__, file=sys.stderr)
        return 2
    with open(argv[1]) as fh:
        rows = [json.loads(line) for line in fh if line.strip()]
    print(markdown(with_ratios(rows), argv[2] if len(argv) > 2 else "chase bench --part baselines"), end="")
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv))
