"""Replay a recorded ArduCopter SITL setpoint stream into the mock, and the step-response metrics.

The reference (tests/data/arducopter_sitl, copied from ArduCopter SITL V4.7.0-dev, see its
README.md) holds one row per 20 ms tick: the setpoint most recently sent (``sp_sent`` = 1 on the
ticks a message went out, type_mask as sent) and the vehicle's true response. :func:`replay`
sends exactly those messages, at those ticks, as SET_POSITION_TARGET_LOCAL_NED through the
mock's own Autopilot (so GUID_TIMEOUT is the mock's, as in the real stack), hovering in GUIDED
on the first row's setpoint for ``PREROLL_S`` first. :func:`metrics` computes the figures the
test compares (docs/sitl_mock.md defines them) on the reference's ``truthf_*`` and on the mock's
truth alike.
"""

from __future__ import annotations

import csv
import dataclasses
import functools
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from sitl_mock import codec, modes
from sitl_mock.autopilot import Autopilot
from sitl_mock.codec import Incoming
from sitl_mock.params import ARDUCOPTER_SITL_GUIDED, QUAD_PRESETS
from sitl_mock.vehicle import VehicleSim
from sitl_mock.world import _make_setpoint

DATA = Path(__file__).resolve().parent / "data" / "arducopter_sitl"
CASES = sorted(p.stem for p in DATA.glob("[01]*.csv"))
PREROLL_S = 1.0
PREROLL_CRUISE_S = 5.0  # case 10 starts from a 2 m/s cruise
TICK_S = 0.005
ROW_S = 0.02
# Twice the mock's default physics step: the same figures within 1 %, half the CPU.
PHYSICS_DT_S = 0.004


class _NoTelemetry:
    def set_interval(self, msg_id, interval_us):
        return False

    def request(self, msg_id):
        return False


def load(case: str) -> dict[str, np.ndarray]:
    """The case's columns as float arrays (blank = NaN)."""
    with open(DATA / f"{case}.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
    return {k: np.array([float(r[k]) if r[k] != "" else math.nan for r in rows]) for k in rows[0]}


def _setpoint_msg(ref: dict, i: int) -> Incoming:
    f = {"target_system": 1, "target_component": 1, "coordinate_frame": codec.MAV_FRAME_LOCAL_NED,
         "type_mask": int(ref["type_mask"][i]), "yaw": 0.0, "yaw_rate": 0.0, "time_boot_ms": 0}
    for name, col in (("x", "sp_n"), ("y", "sp_e"), ("z", "sp_d"), ("vx", "sp_vn"), ("vy", "sp_ve"),
                      ("vz", "sp_vd"), ("afx", "sp_an"), ("afy", "sp_ae"), ("afz", "sp_ad")):
        v = ref[col][i]
        f[name] = 0.0 if math.isnan(v) else float(v)
    return Incoming("SET_POSITION_TARGET_LOCAL_NED", 84, 255, 190, f)


def replay(case: str, flavour: str = "ardupilot", tuning: str = "stock", guided=None) -> dict[str, np.ndarray]:
    """The mock's response to the case's setpoint stream: t_s, n, e, vn, ve (truth, 50 Hz rows).

    The ArduPilot flavour flies ``ARDUCOPTER_SITL_GUIDED`` unless ``guided`` is given: the stock
    GUIDED parameters on ArduCopter SITL's EKF output, the estimate the recordings were flown on."""
    ref = load(case)
    t_rows = ref["t_s"]
    if guided is None and flavour == "ardupilot":
        # The reference's estimate: the truth as seen through ArduCopter SITL's EKF lag, with the
        # constant error its EKF showed in the flight's hovers (sitl_ekf_bias).
        guided = dataclasses.replace(ARDUCOPTER_SITL_GUIDED, **sitl_ekf_bias())
    vehicle = VehicleSim(QUAD_PRESETS["arducopter-sitl"], flavour=flavour, tuning=tuning, guided=guided,
                         physics_dt_s=PHYSICS_DT_S)
    p0 = np.array([ref["sp_n"][0], ref["sp_e"][0], -5.0])
    if math.isnan(p0[0]):
        p0[:2] = ref["truthf_n"][0], ref["truthf_e"][0]
    # Mock time starts at 0 at the start of the pre-roll; rows are placed by their own t_s.
    t0 = 0.0
    vehicle.reset(t0, p0, airborne=True)
    fl = modes.flavour(flavour)
    ap = Autopilot(fl, vehicle, _make_setpoint, _NoTelemetry(), lambda *a: np.zeros(3), landed=False,
                   ready_after_s=0.0, t0_s=t0)
    guided = fl.spec("GUIDED" if flavour == "ardupilot" else "OFFBOARD")
    ap.handle(Incoming("COMMAND_LONG", 76, 255, 190, {
        "target_system": 1, "target_component": 1, "command": 176, "confirmation": 0,
        "param1": 1.0, "param2": float(guided.custom_mode if flavour == "ardupilot" else 6),
        "param3": 0.0, "param4": 0.0, "param5": 0.0, "param6": 0.0, "param7": 0.0}), t0)
    out = {k: [] for k in ("t_s", "n", "e", "vn", "ve")}
    t = t0
    first = _setpoint_msg(ref, 0)
    n_pre = int(round((PREROLL_CRUISE_S if math.isnan(ref['sp_n'][0]) else PREROLL_S) / ROW_S))
    for k in range(n_pre + len(t_rows)):
        i = k - n_pre
        if i < 0:
            ap.handle(first, t)
        elif ref["sp_sent"][i] > 0.5:
            ap.handle(_setpoint_msg(ref, i), t)
        for _ in range(int(round(ROW_S / TICK_S))):
            ap.update(t)
            t += TICK_S
            vehicle.advance(t)
        if i >= 0:
            tr = vehicle.truth()
            # The row at t_s holds the response at t_s (the next row's setpoint goes out then).
            out["t_s"].append(float(t_rows[i]) + ROW_S)
            out["n"].append(float(tr.p_ned_m[0]))
            out["e"].append(float(tr.p_ned_m[1]))
            out["vn"].append(float(tr.v_ned_m_s[0]))
            out["ve"].append(float(tr.v_ned_m_s[1]))
    return {k: np.array(v) for k, v in out.items()}


def ekf_bias(case: str, k_s: float = ARDUCOPTER_SITL_GUIDED.ekf_lag_s) -> dict[str, tuple[float, float]]:
    """The reference EKF's constant error in the last 1 s before the case (LOCAL_POSITION_NED minus the
    step-free truth, North/East), as ``GuidedParams`` fields: velocity as read minus the truth's; position
    the same less the lag model's ``-k v`` (case 10 starts from a cruise, the others from a hover)."""
    ref = load(case)
    pre = ref["t_s"] < 0.0
    vel = tuple(float(np.mean(ref[f"lpn_v{a}"][pre] - ref[f"truth_v{b}"][pre])) for a, b in (("x", "n"), ("y", "e")))
    pos = tuple(float(np.mean(ref[f"lpn_{a}"][pre] - ref[f"truthf_{b}"][pre] + k_s * ref[f"truth_v{b}"][pre]))
                for a, b in (("x", "n"), ("y", "e")))
    return {"ekf_pos_bias_ne_m": pos, "ekf_vel_bias_ne_m_s": vel}


@functools.cache
def sitl_ekf_bias() -> dict[str, tuple[float, float]]:
    """The reference EKF's constant error over the recorded flight: the median over the 16 cases of
    :func:`ekf_bias` (each measured in the 1 s before its case, outside every figure's window)."""
    per_case = [ekf_bias(c) for c in CASES]
    return {k: tuple(float(np.median([b[k][i] for b in per_case])) for i in range(2))  # type: ignore[misc]
            for k in ("ekf_pos_bias_ne_m", "ekf_vel_bias_ne_m_s")}


def reference_response(case: str, frame: str = "truth") -> dict[str, np.ndarray]:
    """The recorded response in the same form as :func:`replay`: the truth (step-free
    ``truthf``) or, ``frame="ekf"``, LOCAL_POSITION_NED (the estimate ArduCopter flies on)."""
    ref = load(case)
    if frame == "ekf":
        return {"t_s": ref["t_s"], "n": ref["lpn_x"], "e": ref["lpn_y"], "vn": ref["lpn_vx"], "ve": ref["lpn_vy"]}
    return {"t_s": ref["t_s"], "n": ref["truthf_n"], "e": ref["truthf_e"], "vn": ref["truth_vn"],
            "ve": ref["truth_ve"]}


@dataclass(frozen=True)
class StepFigures:
    """Step/tracking figures of one response (NaN where the case has no such figure)."""

    rise_s: float
    overshoot: float
    settle_s: float
    lag_m: float
    peak_speed_m_s: float
    # The circle (08) only: its along-track lag over the last 10 s (t >= 10 s), the reference README's
    # and figures.json's own figure for that case (``along_track_lag_m_last10s``).
    lag_late_m: float = math.nan


def _axis(case: str) -> str:
    return "n" if case.startswith(("01", "02", "03")) else "e"


def metrics(case: str, resp: dict[str, np.ndarray]) -> StepFigures:
    """Figures of a response to ``case`` (definitions in docs/sitl_mock.md, "Reference tests").

    * steps (01-04 position along the step axis; 09-10 velocity): relative to the mean over the
      last 0.5 s before t = 0, with ``step`` = commanded change: rise = time from 10 % to 90 %
      of the step (first crossings); overshoot = max beyond the commanded final value, in the
      step's unit (m or m/s); settling = the last time after t = 0 the response is outside
      +-2 % of the step around the final value (the reference README's band, no floor: 2 cm on the
      1 m step; NaN if it is outside at the end of the case).
    * moving points (05-08, 11-16): lag = mean over 7-10 s of (setpoint - vehicle) along the
      motion direction (the ideal moving point ``p0 + v t`` for the gap cases; the circle's
      along-track component for 08). For 08 also ``lag_late_m``, the same over t >= 10 s (the
      README's circle figure: 0.8 of a lap, where 7-10 s is a quarter of one).
    * peak speed: max horizontal speed after t = 0.
    """
    ref = load(case)
    t = resp["t_s"]
    after = t >= 0.0
    before = (t < 0.0) & (t >= -0.5)
    speed = np.hypot(resp["vn"], resp["ve"])
    peak = float(np.max(speed[after]))
    nan = math.nan
    ax = _axis(case)
    if case[:2] in ("01", "02", "03", "04", "09", "10"):
        is_vel = case[:2] in ("09", "10")
        y = resp["v" + ax] if is_vel else resp[ax]
        y0 = float(np.mean(y[before]))
        if is_vel:
            final = float(np.nanmax(ref["sp_v" + ax][after])) if case.startswith("09") else 0.0
        else:
            # Relative to the hover: the commanded change added to where the vehicle rested (the
            # reference rests 1-3 cm off its setpoint, an EKF velocity bias; README, figures.json).
            sp = ref["sp_" + ax]
            final = y0 + float(sp[after][-1]) - float(np.mean(sp[(ref["t_s"] < 0.0) & (ref["t_s"] >= -0.5)]))
        step = final - y0
        yr = (y - y0) / step
        ta, ya = t[after], yr[after]
        t10 = ta[np.argmax(ya >= 0.1)]
        t90 = ta[np.argmax(ya >= 0.9)]
        over = max(0.0, float(np.max((y[after] - final) * np.sign(step))))
        band = 0.02 * abs(step)
        outside = np.abs(y[after] - final) > band
        settle = float(ta[np.nonzero(outside)[0][-1]]) if outside.any() else 0.0
        if outside[-1]:
            settle = nan
        return StepFigures(float(t90 - t10), over, settle, nan, peak)
    win = (t >= 7.0) & (t <= 10.0)
    if case.startswith("08"):
        # Circle centre 2 m south of the start point; along-track = tangential direction of travel.
        sp_n, sp_e = ref["sp_n"], ref["sp_e"]
        c = np.array([sp_n[ref["t_s"] >= 0][0] - 2.0, sp_e[ref["t_s"] >= 0][0]])

        def along(window: np.ndarray) -> float:
            lag = []
            for j in np.nonzero(window)[0]:
                k = int(np.argmin(np.abs(ref["t_s"] - t[j])))
                s = np.array([sp_n[k], sp_e[k]]) - c
                q = np.array([resp["n"][j], resp["e"][j]]) - c
                lag.append(2.0 * math.remainder(math.atan2(s[1], s[0]) - math.atan2(q[1], q[0]), 2.0 * math.pi))
            return float(np.mean(lag))

        return StepFigures(nan, nan, nan, along(win), peak, lag_late_m=along(t >= 10.0))
    # Moving east: ideal point p0 + v t with p0, v from the setpoints sent after t = 0.
    sent = (ref["t_s"] >= 0.0) & (ref["sp_sent"] > 0.5)
    ts, se = ref["t_s"][sent], ref["sp_e"][sent]
    v, p0 = np.polyfit(ts[ts < 3.0], se[ts < 3.0], 1)
    lag = (p0 + v * t[win]) - resp["e"][win]
    return StepFigures(nan, nan, nan, float(np.mean(lag)), peak)
