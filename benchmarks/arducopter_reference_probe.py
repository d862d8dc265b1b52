"""Where the mock's ArduPilot flavour and ArduCopter SITL part on 07 / 08 (issue 9, branch refgap4).

Prints, from the recorded 50 Hz columns of tests/data/arducopter_sitl (docs/sitl_mock.md,
"Reference tests", fourth pass):

1. the vehicle: ``a = G g tan(lean) - c1 v - c2 v|v|`` fitted over all 16 cases on the recorded
   ATTITUDE and truth, at 0 and 20 ms of delay (G ~ 1 and no delay: it answers its attitude as the
   mock's vehicle does);
2. SITL's EKF on 07: LOCAL_POSITION_NED position and velocity minus the truth, against the mock's
   lag model (position ``-k lp(v)``, velocity its derivative);
3. the closed loop with the recorded EKF error flown on the mock's truth (lag model off) against
   the model: 07 / 08 lag and the 1 m / 4 m overshoot;
4. 08 over the last 10 s (the README's circle figure) and over 7-10 s.

    PYTHONPATH=$PWD python benchmarks/arducopter_reference_probe.py
"""

from __future__ import annotations

import dataclasses
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
import mock_reference as mr  # noqa: E402

from sitl_mock import guided as _guided  # noqa: E402
from sitl_mock.params import ARDUCOPTER_SITL_GUIDED, GRAVITY_M_S2  # noqa: E402


def lean_acc(ref: dict) -> tuple[np.ndarray, np.ndarray]:
    """North/East acceleration of the recorded attitude's thrust at 1 g of lift."""
    r, p, y = ref["roll"], ref["pitch"], ref["yaw"]
    cr, sr, cp, sp, cy, sy = np.cos(r), np.sin(r), np.cos(p), np.sin(p), np.cos(y), np.sin(y)
    z = cp * cr
    return (GRAVITY_M_S2 * -(cy * sp * cr + sy * sr) / z, GRAVITY_M_S2 * -(sy * sp * cr - cy * sr) / z)


def vehicle_fit() -> None:
    for delay in (0, 1):
        rows, ys = [], []
        for case in mr.CASES:
            ref = mr.load(case)
            ln, le = lean_acc(ref)
            vn, ve = ref["truth_vn"], ref["truth_ve"]
            speed = np.hypot(vn, ve)
            for lean, v in ((ln, vn), (le, ve)):
                a = np.gradient(v, mr.ROW_S)
                sl = slice(30, -30)
                rows.append(np.c_[np.roll(lean, delay)[sl], -v[sl], -(v * speed)[sl]])
                ys.append(a[sl])
        a_mat, y = np.vstack(rows), np.concatenate(ys)
        coef, *_ = np.linalg.lstsq(a_mat, y, rcond=None)
        rms = float(np.sqrt(np.mean((y - a_mat @ coef) ** 2)))
        print(f"vehicle, lean delayed {delay * 20} ms: G {coef[0]:.4f} c1 {coef[1]:.4f} c2 {coef[2]:.4f} "
              f"RMS {100 * rms:.2f} cm/s^2")


def ekf_07() -> None:
    ref = mr.load("07_posvelacc_moving_3mps")
    t, v, p = ref["t_s"], ref["truth_ve"], ref["truthf_e"]
    k, tau = ARDUCOPTER_SITL_GUIDED.ekf_lag_s, ARDUCOPTER_SITL_GUIDED.ekf_lag_tau_s
    lp = np.empty_like(v)
    lp[0] = v[0]
    for i in range(1, len(v)):
        lp[i] = lp[i - 1] + (v[i] - lp[i - 1]) * mr.ROW_S / tau
    print("07 EKF - truth, East:   t   v | position rec / model | velocity rec / model")
    for i in range(50, len(t), 50):
        print(f"  {t[i]:5.2f} {v[i]:5.2f} | {ref['lpn_y'][i] - p[i]:+.3f} / {-k * lp[i]:+.3f} | "
              f"{ref['lpn_vy'][i] - v[i]:+.3f} / {-k / tau * (v[i] - lp[i]):+.3f}")


def recorded_ekf_closed_loop() -> None:
    cases = ("07_posvelacc_moving_3mps", "08_posvelacc_circle_r2_1mps", "01_pos_step_1m", "02_pos_step_4m")
    model = dataclasses.replace(ARDUCOPTER_SITL_GUIDED, **mr.sitl_ekf_bias())
    injected = dataclasses.replace(ARDUCOPTER_SITL_GUIDED, ekf_lag_s=0.0)
    update = _guided.GuidedXY.update
    state: dict = {}

    def with_recorded_error(self, dt, pn, pe, vn, ve, yaw_rad=None):
        ref, tt = state["ref"], self._clock + dt - mr.PREROLL_S
        t = ref["t_s"]
        pn += np.interp(tt, t, ref["lpn_x"] - ref["truthf_n"])
        pe += np.interp(tt, t, ref["lpn_y"] - ref["truthf_e"])
        vn += np.interp(tt, t, ref["lpn_vx"] - ref["truth_vn"])
        ve += np.interp(tt, t, ref["lpn_vy"] - ref["truth_ve"])
        return update(self, dt, pn, pe, vn, ve, yaw_rad)

    print("closed loop: reference / lag model / recorded EKF error  (lag m for 07 08, overshoot m for 01 02)")
    for case in cases:
        name = "lag_m" if case[:2] in ("07", "08") else "overshoot"
        want = getattr(mr.metrics(case, mr.reference_response(case)), name)
        got_model = getattr(mr.metrics(case, mr.replay(case, guided=model)), name)
        state["ref"] = mr.load(case)
        _guided.GuidedXY.update = with_recorded_error
        try:
            got_rec = getattr(mr.metrics(case, mr.replay(case, guided=injected)), name)
        finally:
            _guided.GuidedXY.update = update
        print(f"  {case}: {want:.3f} / {got_model:.3f} / {got_rec:.3f}")


def circle() -> None:
    case = "08_posvelacc_circle_r2_1mps"
    ref, mock = mr.metrics(case, mr.reference_response(case)), mr.metrics(case, mr.replay(case))
    print(f"08 along-track lag, reference / mock: 7-10 s {ref.lag_m:.3f} / {mock.lag_m:.3f}, "
          f"last 10 s {ref.lag_late_m:.3f} / {mock.lag_late_m:.3f}")


if __name__ == "__main__":
    vehicle_fit()
    ekf_07()
    recorded_ekf_closed_loop()
    circle()
