"""`chase plot RUN`: the paper's figures from a run's log, to PNG (DESIGN.md §5 "Logs")."""

from __future__ import annotations

import argparse
import csv
from pathlib import Path

from companion.errors import UsageError

# The run's CSV: `chase run` writes cycles.csv, `chase sim` run.csv (the same leading columns).
CSV_NAMES = ("cycles.csv", "run.csv")
NEEDED = ("t", "quad_x", "quad_y", "car_x", "car_y")


def register(sub) -> None:
    p = sub.add_parser(
        "plot",
        help="draw the paper's figures from a run folder (top view, tracking distance, solve times)",
        description="Draw the paper's figures to one PNG: the car's and the quad's paths from above with the "
        "predicted end points, the horizontal quad-car distance against seconds since the chase started (mission "
        "phases shaded, steady-state window and its RMS/p95/max marked), and the QP solve-time histogram against "
        "the solve budget (from RUN/config.yaml when there is one). RUN is a `chase run` folder (cycles.csv), a "
        "`chase sim` folder (cycles.csv or run.csv) or the CSV itself.",
    )
    p.add_argument("run", metavar="RUN", help="run folder or CSV file")
    p.add_argument("--out", metavar="FILE.png", default=None, help="output PNG (default RUN/chase.png)")
    p.add_argument("--title", default=None, help="figure title (default: the run folder's name)")
    p.set_defaults(func=run)


def find_csv(run: str | Path) -> Path:
    """The run's CSV: RUN itself when it is a file, else RUN/cycles.csv or RUN/run.csv."""
    path = Path(run)
    if path.is_file():
        return path
    if not path.is_dir():
        raise UsageError(f"{path}: no such run folder or CSV file")
    for name in CSV_NAMES:
        if (path / name).is_file():
            return path / name
    raise UsageError(f"{path}: no {' or '.join(CSV_NAMES)} in this folder")


def check_csv(path: Path) -> int:
    """Number of data rows; UsageError when the columns the figures need are missing or it is empty."""
    try:
        with open(path, newline="", encoding="utf-8") as fh:
            reader = csv.DictReader(fh)
            missing = [c for c in NEEDED if c not in (reader.fieldnames or [])]
            if missing:
                raise UsageError(f"{path}: not a run log (missing columns {', '.join(missing)})")
            rows = sum(1 for _ in reader)
    except (OSError, UnicodeDecodeError) as exc:
        raise UsageError(f"{path}: cannot read: {exc}") from exc
    if rows == 0:
        raise UsageError(f"{path}: no rows to plot")
    return rows


def solve_budget_ms(folder: Path) -> float:
    """The run's per-cycle solve budget [ms]: its config.yaml's, else the default config's.

    A lock-step simulation runs with no wall-clock budget (0); its figure shows the default
    budget a flight would have, which is what a reader compares the solve times with.
    """
    from companion.config import ChaseConfig, load_config

    cfg_file = folder / "config.yaml"
    budget_s = load_config(str(cfg_file), []).planner.mpc.solver.time_budget_s if cfg_file.is_file() else 0.0
    return 1e3 * (budget_s or ChaseConfig().planner.mpc.solver.time_budget_s)


def run(args: argparse.Namespace) -> int:
    from companion.plotting import plot_chase

    csv_path = find_csv(args.run)
    rows = check_csv(csv_path)
    out = Path(args.out) if args.out else csv_path.parent / "chase.png"
    if out.suffix.lower() != ".png":
        raise UsageError(f"--out must name a .png file, got {out}")
    title = args.title if args.title is not None else f"{csv_path.parent.name} ({rows} cycles)"
    try:
        png = plot_chase(csv_path, out, title=title, solve_hist=True, budget_ms=solve_budget_ms(csv_path.parent))
    except OSError as exc:
        raise UsageError(f"{out}: cannot write: {exc.strerror or exc}") from exc
    print(png)
    return 0
