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


def plot_chase(csv_path: str | Path, png_path: str | Path, title: str = "", solve_hist: bool = False) -> Path:
    """Top view (car and quad paths, predicted end points) and distance vs time, to PNG."""
    cols = read_columns(csv_path, ("t", "quad_x", "quad_y", "car_x", "car_y", "pred_x", "pred_y", "solve_ms"))
    t = cols["t"]
    dist = np.hypot(cols["quad_x"] - cols["car_x"], cols["quad_y"] - cols["car_y"])
    ncols = 3 if solve_hist else 2
    fig, axes = plt.subplots(1, ncols, figsize=(5.2 * ncols, 4.6))
    ax = axes[0]
    ax.plot(cols["car_x"], cols["car_y"], "-", color="tab:orange", lw=2.0, label="car (truth)")
    ax.plot(cols["quad_x"], cols["quad_y"], "-", color="tab:blue", lw=1.0, label="quad (truth)")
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
