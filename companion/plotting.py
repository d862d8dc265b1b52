"""The paper's figures from a run's CSV: top view of both paths, tracking distance vs time.

matplotlib is imported here and nowhere else (Agg backend: no screen needed).
"""

from __future__ import annotations

import csv
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402


def read_columns(csv_path: str | Path, names: tuple[str, ...]) -> dict[str, np.ndarray]:
    """Numeric columns of a run CSV (missing or non-numeric cells become NaN)."""
    out: dict[str, list[float]] = {n: [] for n in names}
    with open(csv_path, newline="") as f:
        for row in csv.DictReader(f):
            for n in names:
                try:
                    out[n].append(float(row.get(n, "nan")))
                except (TypeError, ValueError):
                    out[n].append(float("nan"))
    return {n: np.asarray(v) for n, v in out.items()}


def _header(csv_path: str | Path) -> list[str]:
    with open(csv_path, newline="") as f:
        return next(csv.reader(f), [])


def plot_chase(csv_path: str | Path, png_path: str | Path, title: str = "", solve_hist: bool = False) -> Path:
    """Top view (car and quad paths, predicted end points) and distance vs time, to PNG."""
    cols = read_columns(
        csv_path,
        ("t", "quad_x", "quad_y", "car_x", "car_y", "pred_x", "pred_y", "solve_ms", "truth_quad_x", "truth_quad_y"),
    )
    t = cols["t"]
    # A `chase run` log holds estimates; a MAVLink simulation adds the quad's truth (truth_quad_*)
    # and puts the car's truth in car_*; an in-process `chase sim` run.csv is all truth.
    has_truth_columns = bool(np.any(np.isfinite(cols["truth_quad_x"])))
    is_run_log = "truth_quad_x" in _header(csv_path)
    if has_truth_columns:
        qx, qy, which = cols["truth_quad_x"], cols["truth_quad_y"], "truth"
    else:
        qx, qy, which = cols["quad_x"], cols["quad_y"], "estimate" if is_run_log else "truth"
    dist = np.hypot(qx - cols["car_x"], qy - cols["car_y"])
    ncols = 3 if solve_hist else 2
    fig, axes = plt.subplots(1, ncols, figsize=(5.2 * ncols, 4.6))
    ax = axes[0]
    ax.plot(cols["car_x"], cols["car_y"], "-", color="tab:orange", lw=2.0, label=f"car ({which})")
    ax.plot(qx, qy, "-", color="tab:blue", lw=1.0, label=f"quad ({which})")
    ax.plot(cols["pred_x"], cols["pred_y"], ".", color="tab:green", ms=1.5, alpha=0.5, label="predicted end point")
    ax.set_xlabel("x East [m]")
    ax.set_ylabel("y North [m]")
    ax.set_aspect("equal", adjustable="datalim")
    ax.grid(True, alpha=0.3)
    ax.legend(loc="best", fontsize=8)
    ax.set_title("top view")
    ax = axes[1]
    ax.plot(t, dist, color="tab:red", lw=1.0)
    ax.set_xlabel("t [s]")
    ax.set_ylabel("horizontal quad-car distance [m]")
    ax.set_yscale("log")
    ax.grid(True, which="both", alpha=0.3)
    ax.set_title("tracking distance")
    if solve_hist:
        ax = axes[2]
        s = cols["solve_ms"]
        ax.hist(s[np.isfinite(s)], bins=50, color="tab:purple")
        ax.set_xlabel("solve time [ms]")
        ax.set_ylabel("cycles")
        ax.set_title("QP solve time")
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    png_path = Path(png_path)
    png_path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(png_path, dpi=110)
    plt.close(fig)
    return png_path
