"""The paper's figures from a run's CSV, readable at a glance (issue 13).

Three panels: the top view (predicted end points under the car, the quad on top, the legend
outside the axes), the horizontal quad-car distance against *seconds since the chase started*
with the mission phases shaded, the steady-state window marked and the steady-state figures
written on it, and the QP solve times against the per-cycle solve budget.

With a follow offset (``off_*`` columns, issue 12) the top view also draws the offset point
(car + the planner's offset) and the distance is the quad's to it; a run with camera pointing
data (``pointing_err_deg``) gets a fourth panel: the pointing error against time.

matplotlib is imported here and nowhere else (Agg backend: no screen needed).
"""

from __future__ import annotations

import csv
import math
import os
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

STEADY_AFTER_S = 10.0  # DESIGN.md §4: steady state starts 10 s after the chase starts
CHASE_STATES = ("chasing", "coasting")
# One colour per mission phase (the companion's MissionState values); unknown ones grey.
PHASE_COLOURS = {
    "idle": "#dddddd", "connected": "#d9d9d9", "armed": "#fde0c5", "airborne": "#c6dbef", "chasing": "#ffffff",
    "coasting": "#e5f5e0", "holding": "#fff3b0", "climbing": "#fdd0a2", "landing": "#d4b9da",
    "returning": "#d4b9da", "failsafe": "#fcbba1", "docking": "#e0ecf4",
}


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


def read_text_column(csv_path: str | Path, name: str) -> list[str] | None:
    """A text column (the mission state) of a run CSV, None when the file has no such column."""
    with open(csv_path, newline="") as f:
        reader = csv.DictReader(f)
        if name not in (reader.fieldnames or []):
            return None
        return [row.get(name) or "" for row in reader]


def _header(csv_path: str | Path) -> list[str]:
    with open(csv_path, newline="") as f:
        return next(csv.reader(f), [])


def phase_spans(t: np.ndarray, states: list[str]) -> list[tuple[str, float, float]]:
    """Consecutive runs of one mission state as (state, t_from, t_to); each ends where the next starts."""
    spans: list[tuple[str, float, float]] = []
    for i, s in enumerate(states):
        if spans and spans[-1][0] == s:
            continue
        if spans:
            spans[-1] = (spans[-1][0], spans[-1][1], float(t[i]))
        spans.append((s, float(t[i]), float(t[i])))
    if spans:
        spans[-1] = (spans[-1][0], spans[-1][1], float(t[-1]))
    return spans


def chase_start(t: np.ndarray, states: list[str] | None) -> float:
    """When the chase started on the log's clock: the first chasing row, else the first row."""
    if states is not None:
        for ti, s in zip(t, states):
            if s in CHASE_STATES:
                return float(ti)
    return float(t[0]) if t.size else 0.0


def steady_figures(tau_s: np.ndarray, dist_m: np.ndarray, chasing: np.ndarray,
                   steady_after_s: float = STEADY_AFTER_S) -> tuple[float, float, float, int]:
    """(RMS, p95, max, n) of the distance in the steady-state window while chasing; NaN when empty."""
    keep = (tau_s >= steady_after_s) & chasing & np.isfinite(dist_m)
    d = dist_m[keep]
    if d.size == 0:
        return math.nan, math.nan, math.nan, 0
    return float(np.sqrt(np.mean(d**2))), float(np.percentile(d, 95)), float(np.max(d)), int(d.size)


def _figures_text(rms: float, p95: float, mx: float, which: str, steady_after_s: float) -> str:
    if not math.isfinite(rms):
        return f"steady state (>= {steady_after_s:g} s of chase): n/a, the chase was shorter"
    return (f"steady state (>= {steady_after_s:g} s of chase, {which}):\n"
            f"RMS {rms:.3f} m   p95 {p95:.3f} m   max {mx:.3f} m")


def plot_chase(csv_path: str | Path, png_path: str | Path, title: str = "", solve_hist: bool = True,
               summary=None, budget_ms: float | None = None, steady_after_s: float = STEADY_AFTER_S) -> Path:
    """`chase_figure` to PNG (written whole or not at all); returns the PNG's path."""
    fig = chase_figure(csv_path, title, solve_hist, summary, budget_ms, steady_after_s)
    png_path = Path(png_path)
    png_path.parent.mkdir(parents=True, exist_ok=True)
    tmp = png_path.with_name(png_path.name + ".part")  # an interrupted save leaves no half PNG
    try:
        fig.savefig(tmp, dpi=110, format="png")
        os.replace(tmp, png_path)
    finally:
        tmp.unlink(missing_ok=True)
        plt.close(fig)
    return png_path


def chase_figure(csv_path: str | Path, title: str = "", solve_hist: bool = True, summary=None,
                 budget_ms: float | None = None, steady_after_s: float = STEADY_AFTER_S):
    """The three panels (module docstring) as a matplotlib figure (the caller closes it).

    Parameters
    ----------
    summary : TrackingSummary, optional
        The run's own steady-state figures (from ground truth); computed from the CSV otherwise.
    budget_ms : float, optional
        The per-cycle solve budget drawn on the solve-time panel [ms].
    solve_hist : bool
        Draw the solve-time panel (default True).
    """
    cols = read_columns(
        csv_path,
        ("t", "quad_x", "quad_y", "car_x", "car_y", "pred_x", "pred_y", "solve_ms", "truth_quad_x", "truth_quad_y",
         "off_x", "off_y", "pointing_err_deg"),
    )
    states = read_text_column(csv_path, "mission")
    t = cols["t"]
    # A `chase run` log holds estimates; a MAVLink simulation adds the quad's truth (truth_quad_*)
    # and puts the car's truth in car_*; an in-process `chase sim` run.csv is all truth.
    has_truth_columns = bool(np.any(np.isfinite(cols["truth_quad_x"])))
    is_run_log = "truth_quad_x" in _header(csv_path)
    if has_truth_columns:
        qx, qy, which = cols["truth_quad_x"], cols["truth_quad_y"], "truth"
    else:
        qx, qy, which = cols["quad_x"], cols["quad_y"], "estimate" if is_run_log else "truth"
    # The offset point: the car plus the planner's offset (a hold row has none: the last one holds).
    off = np.stack([_hold_last(cols["off_x"]), _hold_last(cols["off_y"])], axis=1)
    has_offset = bool(np.any(np.hypot(off[:, 0], off[:, 1]) > 1e-9))
    tx, ty = cols["car_x"] + off[:, 0], cols["car_y"] + off[:, 1]
    dist = np.hypot(qx - tx, qy - ty)
    t0 = chase_start(t, states)
    tau = t - t0
    chasing = np.array([s in CHASE_STATES for s in states]) if states is not None else np.ones(t.shape, bool)
    pointing = cols["pointing_err_deg"]
    has_pointing = bool(np.any(np.isfinite(pointing)))

    ncols = (3 if solve_hist else 2) + int(has_pointing)
    fig, axes = plt.subplots(1, ncols, figsize=(5.4 * ncols, 5.4))
    _top_view(axes[0], cols, qx, qy, which, (tx, ty) if has_offset else None)
    _distance(axes[1], tau, dist, states, chasing, summary, which, steady_after_s,
              "quad-offset point" if has_offset else "quad-car")
    if solve_hist:
        _solve_times(axes[2], cols["solve_ms"], budget_ms)
    if has_pointing:
        _pointing(axes[-1], tau, pointing, chasing, steady_after_s)
    if title:
        fig.suptitle(title)
    # Margins fixed in inches, not fig.tight_layout(): that measures every label's text extent and
    # was ~35 % of a plot's CPU (0.85 -> 0.55 s on a 60 s run), for a layout that does not change.
    width, height = fig.get_size_inches()
    fig.subplots_adjust(left=0.75 / width, right=1.0 - 0.2 / width, bottom=0.6 / height,
                        top=1.0 - (0.75 if title else 0.45) / height, wspace=1.0 / 5.4)
    return fig


def _hold_last(a: np.ndarray) -> np.ndarray:
    """NaN cells take the last finite value before them (0 before the first)."""
    out = np.array(a, dtype=float)
    last = 0.0
    for i, v in enumerate(out):
        if math.isfinite(v):
            last = v
        else:
            out[i] = last
    return out


def _top_view(ax, cols, qx, qy, which: str, target=None) -> None:
    # Drawn bottom to top: predictions, the car (wide, so the quad's line on it leaves it visible), the quad.
    ax.plot(cols["pred_x"], cols["pred_y"], ".", color="tab:green", ms=1.5, alpha=0.35, zorder=1,
            label="predicted car, end of horizon")
    ax.plot(cols["car_x"], cols["car_y"], "-", color="tab:orange", lw=3.0, alpha=0.8, zorder=2, label=f"car ({which})")
    if target is not None:
        ax.plot(target[0], target[1], "--", color="tab:gray", lw=2.0, alpha=0.9, zorder=2,
                label="offset point (car + offset)")
        step = max(1, len(qx) // 40)  # a few quad-to-car lines: where the camera looks from
        for i in range(0, len(qx), step):
            ax.plot([qx[i], cols["car_x"][i]], [qy[i], cols["car_y"][i]], "-", color="0.6", lw=0.4, zorder=1)
    ax.plot(qx, qy, "-", color="tab:blue", lw=1.0, zorder=3, label=f"quad ({which})")
    ax.set_xlabel("x East [m]")
    ax.set_ylabel("y North [m]")
    ax.set_aspect("equal", adjustable="datalim")
    ax.grid(True, alpha=0.3)
    ax.legend(loc="upper center", bbox_to_anchor=(0.5, -0.13), ncol=2, fontsize=8, frameon=False)
    ax.set_title("top view")


def _distance(ax, tau, dist, states, chasing, summary, which: str, steady_after_s: float,
              what: str = "quad-car") -> None:
    if states is not None:
        seen = set()
        for state, a, b in phase_spans(tau, states):
            colour = PHASE_COLOURS.get(state, "#eeeeee")
            ax.axvspan(a, b, color=colour, alpha=0.9, lw=0, zorder=0,
                       label=None if state in seen or state == "chasing" else state)
            seen.add(state)
    ax.axvline(0.0, color="k", lw=0.8, ls="--", zorder=1)
    ax.axvspan(steady_after_s, max(float(np.nanmax(tau)) if tau.size else 0.0, steady_after_s), color="tab:green",
               alpha=0.08, lw=0, zorder=0, label=f"steady state (>= {steady_after_s:g} s)")
    ax.plot(tau, dist, color="tab:red", lw=1.0, zorder=2)
    if summary is not None:
        rms, p95, mx = summary.rms_m, summary.p95_m, summary.max_m
    else:
        rms, p95, mx, _ = steady_figures(tau, dist, chasing, steady_after_s)
    ax.text(0.98, 0.97, _figures_text(rms, p95, mx, which, steady_after_s), transform=ax.transAxes, ha="right",
            va="top", fontsize=8, bbox=dict(boxstyle="round", fc="white", ec="0.7", alpha=0.9), zorder=5)
    ax.set_xlabel("time since the chase started [s]")
    ax.set_ylabel(f"horizontal {what} distance [m]")
    ax.set_yscale("log")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(loc="upper center", bbox_to_anchor=(0.5, -0.13), ncol=3, fontsize=8, frameon=False)
    ax.set_title("tracking distance (phases shaded)" if states is not None else "tracking distance")


def _solve_times(ax, solve_ms, budget_ms: float | None) -> None:
    s = solve_ms[np.isfinite(solve_ms) & (solve_ms > 0)]
    if s.size:
        hi = max(float(s.max()), budget_ms or 0.0) * 1.5
        bins = np.geomspace(max(float(s.min()) * 0.8, 1e-3), hi, 60)
        ax.hist(s, bins=bins, color="tab:purple")
        ax.set_xscale("log")
        ax.text(0.02, 0.97, f"median {np.median(s):.2f} ms\np99 {np.percentile(s, 99):.2f} ms\nmax {s.max():.2f} ms",
                transform=ax.transAxes, ha="left", va="top", fontsize=8,
                bbox=dict(boxstyle="round", fc="white", ec="0.7", alpha=0.9))
    if budget_ms is not None and budget_ms > 0:
        over = int(np.sum(s > budget_ms))
        ax.axvline(budget_ms, color="k", ls="--", lw=1.0, label=f"solve budget {budget_ms:g} ms ({over} over)")
        ax.legend(loc="upper center", bbox_to_anchor=(0.5, -0.13), fontsize=8, frameon=False)
    ax.set_xlabel("QP solve time [ms]")
    ax.set_ylabel("cycles")
    ax.set_title("QP solve time")


def plot_landing(t_s, height_m, error_m, cone_m, states: list[str], contact_t_s: float, png_path: str | Path,
                 title: str = "") -> None:
    """A landing on the car (issue 12): height above the roof and horizontal error against time.

    ``t_s`` (s since the chase started), ``height_m`` (quad above the roof), ``error_m`` (true
    horizontal quad-car distance), ``cone_m`` (the cone's radius at that height) and the mission
    ``states`` per sample; ``contact_t_s`` marks the roof contact (nan: none).
    """
    t = np.asarray(t_s, dtype=float)
    fig, (ax_h, ax_e) = plt.subplots(2, 1, figsize=(8.0, 5.6), sharex=True, constrained_layout=True)
    for ax in (ax_h, ax_e):
        for state, t0, t1 in phase_spans(t, states):
            ax.axvspan(t0, t1, color=PHASE_COLOURS.get(state, "#eeeeee"), lw=0)
        if math.isfinite(contact_t_s):
            ax.axvline(contact_t_s, color="k", ls=":", lw=1.0)
    ax_h.plot(t, height_m, color="C0", lw=1.5, label="quad above the roof")
    ax_h.axhline(0.0, color="k", lw=0.8)
    ax_h.set_ylabel("height above roof [m]")
    ax_h.legend(loc="upper right", fontsize=8)
    ax_e.plot(t, 100.0 * np.asarray(error_m), color="C3", lw=1.2, label="horizontal error (truth)")
    ax_e.plot(t, 100.0 * np.asarray(cone_m), color="C2", lw=1.0, ls="--", label="cone radius at that height")
    ax_e.set_ylim(0.0, 120.0 * max(0.05, float(np.nanmax(cone_m))))  # the cone in view; a far start clipped
    ax_e.set_ylabel("error [cm]")
    ax_e.set_xlabel("time since the chase started [s] (shaded: docking blue, armed orange, disarmed grey; "
                    "dotted: roof contact)")
    ax_e.legend(loc="upper right", fontsize=8)
    if title:
        ax_h.set_title(title, fontsize=10)
    fig.savefig(png_path, dpi=110)
    plt.close(fig)


def _pointing(ax, tau, err_deg, chasing, steady_after_s: float) -> None:
    """The camera's pointing error (angle between its axis and the true car) against time."""
    ax.axvline(0.0, color="k", lw=0.8, ls="--", zorder=1)
    ax.axvspan(steady_after_s, max(float(np.nanmax(tau)) if tau.size else 0.0, steady_after_s), color="tab:green",
               alpha=0.08, lw=0, zorder=0, label=f"steady state (>= {steady_after_s:g} s)")
    ax.plot(tau, err_deg, color="tab:brown", lw=1.0, zorder=2)
    keep = (tau >= steady_after_s) & chasing & np.isfinite(err_deg)
    if np.any(keep):
        e = err_deg[keep]
        text = (f"steady state: RMS {np.sqrt(np.mean(e ** 2)):.2f} deg\n"
                f"p95 {np.percentile(e, 95):.2f} deg   max {e.max():.2f} deg")
    else:
        text = "steady state: n/a"
    ax.text(0.98, 0.97, text, transform=ax.transAxes, ha="right", va="top", fontsize=8,
            bbox={"boxstyle": "round", "fc": "white", "ec": "0.7", "alpha": 0.9}, zorder=5)
    ax.set_xlabel("time since the chase started [s]")
    ax.set_ylabel("pointing error (camera axis to true car) [deg]")
    ax.set_yscale("log")  # the take-off's tens of degrees and the chase's tenths on one axis
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(loc="upper center", bbox_to_anchor=(0.5, -0.13), fontsize=8, frameon=False)
    ax.set_title("camera pointing error")
