"""`chase identify RUN`: the autopilot's closed-loop response fitted from a run's cycles.csv (issue 11).

Per axis (x East, y North, z Up) the acceleration the companion commanded (``sp_a*``, the
setpoint's feed-forward, sampled at ``t + lead``) drives the vehicle's acceleration (the
derivative of the vehicle estimate's velocity ``quad_v*``), fitted as a first-order lag or a
second-order loop, each behind a pure delay,

* first order: ``T y' = u(t - tau) - y``;
* second order: ``y'' = wn^2 (u(t - tau) - y) - 2 zeta wn y'``,

by least squares on the simulated response over the longest stretch of ``chasing`` rows. The
acceleration, not the position: a setpoint with velocity and acceleration feed-forward is
tracked in position within centimetres by any autopilot, so the lag hides there, while the
acceleration shows what the attitude loop, the motors, the estimator and the link add between
a command and the vehicle's response (the tilt the MPC's model predicts, DESIGN.md §2).

The horizontal fits are printed as ``planner.model`` YAML: the attitude loop
``dd_angle = -b0 angle - b1 d_angle + a cmd`` with ``a = b0 = wn^2``, ``b1 = 2 zeta wn`` (pitch
from x, roll from y), with the fit's whole mean lag, delay included (`AxisFit.loop`: the
planner's model has no delay; a first-order fit maps to the critically damped loop). The delay
is also printed on its own, as a comment.
"""

from __future__ import annotations

import csv
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.optimize import least_squares
from scipy.linalg import expm
from scipy.signal import lfilter

from companion.errors import UsageError

AXES = (("x", "sp_ax", "quad_vx"), ("y", "sp_ay", "quad_vy"), ("z", "sp_az", "quad_vz"))
MIN_EXCITATION_M_S2 = 0.05  # an axis commanded less than this (std) is not fitted: nothing to see
MIN_SAMPLES = 50
DELAY_MAX_S = 0.5
DRAG_MAX_1_S = 2.0
SECOND_ORDER_GAIN = 0.9  # the second-order model is chosen when its RMS is below this x the first order's
# The second-order fit's wn at most this x the Nyquist frequency (pi / dt): faster than that the
# sampled response cannot tell the loop's ringing from the sampling (on the stiff world's 25 Hz log
# the fit landed at wn 146 rad/s, zeta 0.05, above Nyquist: an alias, a loop that rings at every
# sample; bounded, wn 15.8, zeta 0.45, docs/RESULTS.md "The stiff world with its own identified model").
WN_MAX_NYQUIST = 0.5


@dataclass(frozen=True)
class AxisFit:
    """One axis's fits: the chosen ``order`` and both models' parameters and RMS errors (m)."""

    axis: str
    order: int
    delay_s: float  # of the chosen model
    time_constant_s: float  # first-order T
    delay1_s: float
    rms1: float  # m/s^2
    wn_rad_s: float  # second order
    zeta: float
    delay2_s: float
    rms2: float
    samples: int
    excitation: float  # standard deviation of the command over the stretch (m/s^2): how much there was to fit
    drag_1_s: float = 0.0  # of the chosen model: acceleration missing per m/s of the vehicle's velocity

    @property
    def loop(self) -> tuple[float, float]:
        """(wn rad/s, zeta) of the planner's attitude loop for this axis, delay folded in.

        The planner's model has no delay, so the loop gets the fit's whole mean lag (delay plus
        the lag's own, ``2 zeta / wn`` or ``T``) at the fit's damping (1 for a first-order fit):
        ``wn = 2 zeta / mean lag``.
        """
        if self.order == 2:
            zeta = self.zeta
            lag = 2.0 * zeta / self.wn_rad_s + self.delay2_s
        else:
            zeta = 1.0
            lag = self.time_constant_s + self.delay1_s
        return 2.0 * zeta / max(lag, 1e-3), zeta


def _delayed(t: np.ndarray, u: np.ndarray, tau: float) -> np.ndarray:
    return np.interp(t - tau, t, u)


def _respond(ad: np.ndarray, bd: np.ndarray, t: np.ndarray, u: np.ndarray, y0: float, tau: float) -> np.ndarray:
    """First state of ``x[k+1] = ad x[k] + bd u[k]`` (2 states) driven by ``u(t - tau)``, from rest at ``y0``."""
    # The transfer function of the first state, C adj(zI - ad) bd / det(zI - ad) with C = [1, 0].
    num = [0.0, bd[0], ad[0, 1] * bd[1] - ad[1, 1] * bd[0]]
    den = [1.0, -(ad[0, 0] + ad[1, 1]), ad[0, 0] * ad[1, 1] - ad[0, 1] * ad[1, 0]]
    return y0 + lfilter(num, den, _delayed(t, u, tau) - y0)


def _zoh(a: np.ndarray, b: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
    m = np.zeros((3, 3))
    m[:2, :2], m[:2, 2] = a, b
    e = expm(m * dt)
    return e[:2, :2], e[:2, 2]


def simulate_first(t, u, y0, tau, T):
    """Response of ``T y' = u(t - tau) - y`` from rest at ``y0`` (uniform ``t``)."""
    ad = math.exp(-float(t[1] - t[0]) / T)
    return y0 + lfilter([0.0, 1.0 - ad], [1.0, -ad], _delayed(t, u, tau) - y0)


def simulate_second(t, u, y0, tau, wn, zeta):
    """Response of ``y'' = wn^2 (u(t - tau) - y) - 2 zeta wn y'`` from rest at ``y0`` (uniform ``t``)."""
    w2 = wn * wn
    ad, bd = _zoh(np.array([[0.0, 1.0], [-w2, -2.0 * zeta * wn]]), np.array([0.0, w2]), float(t[1] - t[0]))
    return _respond(ad, bd, t, u, y0, tau)


def fit_axis(t: np.ndarray, u: np.ndarray, y: np.ndarray, axis: str = "x", settle_s: float = 0.5,
             v: np.ndarray | None = None) -> AxisFit:
    """Both models fitted to one axis: uniform ``t`` (s), command ``u``, response ``y`` (same unit).

    The simulations start from rest at ``y[0]``; the first ``settle_s`` of the residual are left
    out (the true start was not at rest). With the vehicle's velocity ``v`` (m/s), the chosen
    model's residual is then regressed on it: ``drag_1_s`` >= 0 is the acceleration the vehicle
    lacks per m/s of speed (air drag, less what the autopilot's velocity loop makes up for),
    fitted after the lag so the lag's fit is the same with or without it.
    """
    t, u, y = (np.asarray(a, dtype=float) for a in (t, u, y))
    if t.size < MIN_SAMPLES:
        raise UsageError(f"axis {axis}: {t.size} samples, at least {MIN_SAMPLES} needed")
    w = t >= t[0] + settle_s

    def r1(p):
        return (simulate_first(t, u, y[0], p[0], p[1]) - y)[w]

    def r2(p):
        return (simulate_second(t, u, y[0], p[0], p[1], p[2]) - y)[w]

    wn_max = min(200.0, WN_MAX_NYQUIST * math.pi / float(t[1] - t[0]))
    best1 = best2 = None
    for tau0 in (0.0, 0.1):
        s1 = least_squares(r1, [tau0, 0.1], bounds=([0.0, 0.002], [DELAY_MAX_S, 5.0]), x_scale=[0.05, 0.1])
        if best1 is None or s1.cost < best1.cost:
            best1 = s1
        for wn0 in (5.0, 20.0):
            s2 = least_squares(r2, [tau0, min(wn0, 0.9 * wn_max), 0.8], bounds=([0.0, 0.3, 0.05], [DELAY_MAX_S, wn_max, 3.0]),
                               x_scale=[0.05, 1.0, 0.1])
            if best2 is None or s2.cost < best2.cost:
                best2 = s2
    if best1 is None or best2 is None:  # unreachable: the loops above run
        raise UsageError(f"axis {axis}: no fit")
    rms1 = float(np.sqrt(np.mean(best1.fun ** 2)))
    rms2 = float(np.sqrt(np.mean(best2.fun ** 2)))
    order = 2 if rms2 < SECOND_ORDER_GAIN * rms1 else 1
    tau1, T = (float(x) for x in best1.x)
    tau2, wn, zeta = (float(x) for x in best2.x)
    drag = 0.0
    if v is not None:
        vw = np.asarray(v, dtype=float)[w]
        residual = (best2 if order == 2 else best1).fun  # model - response: the acceleration not delivered
        den = float(vw @ vw)
        drag = min(max(float(residual @ vw) / den, 0.0), DRAG_MAX_1_S) if den > 0.0 else 0.0
    return AxisFit(axis=axis, order=order, delay_s=tau2 if order == 2 else tau1, time_constant_s=T, delay1_s=tau1,
                   rms1=rms1, wn_rad_s=wn, zeta=zeta, delay2_s=tau2, rms2=rms2, samples=int(t.size),
                   excitation=float(np.std(u)), drag_1_s=drag)


# ------------------------------------------------------------------------------ run folders
def _float(cell: str | None) -> float:
    try:
        return float(cell) if cell not in (None, "") else math.nan
    except ValueError:
        return math.nan


def read_chase(path: Path, skip_s: float = 2.0) -> dict[str, np.ndarray]:
    """The longest stretch of ``chasing`` rows of a cycles.csv with finite setpoints and estimates,
    without its first ``skip_s`` (the chase's start), resampled on its median step; adds the
    vehicle's acceleration ``acc_*`` (central differences of ``quad_v*``)."""
    try:
        with open(path, newline="", encoding="utf-8") as fh:
            rows = list(csv.DictReader(fh))
    except (OSError, UnicodeDecodeError) as exc:
        raise UsageError(f"{path}: cannot read: {exc}") from exc
    cols = ["t"] + [c for _, *cs in AXES for c in cs]
    if not rows or any(c not in rows[0] for c in cols):
        raise UsageError(f"{path}: not a cycles.csv with {', '.join(cols)}")
    ok = []
    for r in rows:
        vals = [_float(r.get(c)) for c in cols]
        ok.append(r.get("mission") in ("chasing", None) and all(math.isfinite(x) for x in vals))
    best, start = (0, 0), None
    for i, good in enumerate([*ok, False]):
        if good and start is None:
            start = i
        elif not good and start is not None:
            if i - start > best[1] - best[0]:
                best = (start, i)
            start = None
    seg = rows[best[0]:best[1]]
    if not seg:
        raise UsageError(f"{path}: no chasing rows with setpoints and vehicle estimates")
    data = {c: np.array([_float(r[c]) for r in seg]) for c in cols}
    t = data["t"]
    keep = t >= t[0] + skip_s
    t = t[keep]
    if t.size < MIN_SAMPLES:
        raise UsageError(f"{path}: {t.size} chasing rows after the first {skip_s:g} s, at least {MIN_SAMPLES} needed")
    dt = float(np.median(np.diff(t)))
    grid = t[0] + dt * np.arange(int(round((t[-1] - t[0]) / dt)) + 1)
    out = {"t": grid}
    for c in cols[1:]:
        out[c] = np.interp(grid, t, data[c][keep])
    for axis, _, vq in AXES:
        out[f"acc_{axis}"] = np.gradient(out[vq], dt)
    return out


def identify_run(run_dir: str | Path, skip_s: float = 2.0) -> list[AxisFit]:
    """Fit every commanded axis of a run folder's cycles.csv (or of the csv itself)."""
    p = Path(run_dir)
    path = p / "cycles.csv" if p.is_dir() else p
    if not path.is_file():
        raise UsageError(f"{run_dir}: no cycles.csv")
    d = read_chase(path, skip_s)
    fits = [fit_axis(d["t"], d[sp], d[f"acc_{axis}"], axis, v=d[vq] if axis != "z" else None) for axis, sp, vq in AXES
            if np.std(d[sp]) >= MIN_EXCITATION_M_S2]
    if not any(f.axis in ("x", "y") for f in fits):
        raise UsageError(f"{path}: the horizontal acceleration was never commanded (std < {MIN_EXCITATION_M_S2} "
                         "m/s^2): nothing to identify")
    return fits


def config_yaml(fits: list[AxisFit], source: str) -> str:
    """The fits as commented ``planner.model`` YAML (module docstring)."""
    lines = [f"# chase identify {source}: commanded acceleration (sp_a*) -> vehicle acceleration (d quad_v*/dt),",
             f"# {fits[0].samples} chasing samples; chosen model marked *; RMS in m/s^2"]
    for f in fits:
        m1 = "*" if f.order == 1 else " "
        m2 = "*" if f.order == 2 else " "
        lines.append(f"#   {f.axis}: {m1}1st order T {f.time_constant_s:.3f} s, delay {f.delay1_s:.3f} s "
                     f"(RMS {f.rms1:.3f}) | {m2}2nd order wn {f.wn_rad_s:.2f} rad/s, zeta {f.zeta:.2f}, "
                     f"delay {f.delay2_s:.3f} s (RMS {f.rms2:.3f}) | drag {f.drag_1_s:.3f} 1/s | command std {f.excitation:.2f}")
    by = {f.axis: f for f in fits}
    delays = ", ".join(f"{f.axis} {f.delay_s:.3f} s" for f in fits)
    lines += ["# planner.model's attitude loops from the horizontal fits: a = b0 = wn^2, b1 = 2 zeta wn, with the",
              "# fit's mean lag delay included (wn = 2 zeta / (delay + 2 zeta / wn_fit), or 2 / (delay + T) for a first",
              "# order fit, zeta 1); pitch accelerates +x East, roll +y North.",
              f"# command -> response delay: {delays} (planner.setpoint_accel_lead_s leads the acceleration",
              "# feed-forward by about this delay plus the lag: docs/method.md)",
              "planner:", "  model_preset: none  # fly this model, not the flavour's preset", "  model:"]
    drags = []
    for key, axis in (("pitch", "x"), ("roll", "y")):
        if axis not in by:
            continue
        wn, zeta = by[axis].loop
        drags.append(by[axis].drag_1_s)
        lines.append(f"    {key}: {{a: {wn * wn:.2f}, b0: {wn * wn:.2f}, b1: {2.0 * zeta * wn:.2f}}}")
    lines.append(f"    drag_1_s: {float(np.mean(drags)):.3f}")
    return "\n".join(lines) + "\n"
