"""The car filter's models: CTRV and constant-velocity motion, and their measurement functions.

CTRV state ``[x, y, course, speed, yaw_rate]``: its position step is
``p += speed*dt*sinc(w*dt/2)*(cos, sin)(course + w*dt/2)``, which is exact for a constant turn
and smooth through ``w -> 0`` (no division by the yaw rate). CV state ``[x, y, vx, vy]``.
The prediction is written out here because filterpy's EKF predicts linearly; `CarFilter`
(``estimation.car_filter``) uses filterpy's update steps (written out) with the measurement functions below.
"""

from __future__ import annotations

import math

import numpy as np

_TWO_PI = 2.0 * math.pi
_SERIES_BELOW = 1.0e-3  # |w*dt/2| under which sinc uses its Taylor series (no 0/0)


def wrap_angle(a: float) -> float:
    """Wrap an angle (rad) to (-pi, pi]."""
    w = math.remainder(a, _TWO_PI)
    return math.pi if w == -math.pi else w


def _sinc(u: float) -> tuple[float, float]:
    """``sin(u)/u`` and its derivative, smooth at ``u = 0``."""
    if abs(u) < _SERIES_BELOW:
        u2 = u * u
        return 1.0 - u2 / 6.0 + u2 * u2 / 120.0, -u / 3.0 + u2 * u / 30.0
    s, c = math.sin(u), math.cos(u)
    return s / u, (u * c - s) / (u * u)


def ctrv_transition(x: np.ndarray, dt_s: float) -> tuple[np.ndarray, np.ndarray]:
    """CTRV mean step over ``dt_s`` (s, any sign) and its Jacobian.

    Parameters
    ----------
    x : (5,) array
        ``[x_m, y_m, course_rad, speed_m_s, yaw_rate_rad_s]``.
    dt_s : float
        Step (s).

    Returns
    -------
    x_next : (5,) array, course wrapped to (-pi, pi]
    F : (5, 5) array, d x_next / d x
    """
    px, py, h, s, w = x
    u = 0.5 * w * dt_s
    sig, dsig = _sinc(u)
    mid = h + u
    c, sn = math.cos(mid), math.sin(mid)
    arc = s * dt_s * sig
    x_next = np.array([px + arc * c, py + arc * sn, wrap_angle(h + w * dt_s), s, w])
    k = 0.5 * s * dt_s * dt_s
    F = np.array(
        [
            [1.0, 0.0, -arc * sn, dt_s * sig * c, k * (dsig * c - sig * sn)],
            [0.0, 1.0, arc * c, dt_s * sig * sn, k * (dsig * sn + sig * c)],
            [0.0, 0.0, 1.0, 0.0, dt_s],
            [0.0, 0.0, 0.0, 1.0, 0.0],
            [0.0, 0.0, 0.0, 0.0, 1.0],
        ]
    )
    return x_next, F


def ctrv_process_noise(
    x: np.ndarray,
    dt_s: float,
    accel_psd: float,
    lateral_psd: float,
    yaw_accel_psd: float,
    ref_speed_m_s: float = math.inf,
) -> np.ndarray:
    """Discrete process noise of CTRV over ``dt_s`` (s > 0), linearised about ``x``.

    White noise of density ``accel_psd`` (m^2/s^3) on the speed and ``yaw_accel_psd``
    (rad^2/s^5, reduced by ``(ref_speed_m_s / speed)^2`` above ``ref_speed_m_s``) on the
    yaw rate, integrated exactly through the linearised chains along-track
    ``[position, speed]`` and across-track ``[offset/speed, course, yaw_rate]``, plus
    ``lateral_psd`` (m^2/s^3) of across-track acceleration outside the turn model.
    """
    h, s, w = x[2], x[3], x[4]
    mid = h + 0.5 * w * dt_s
    ux, uy = math.cos(mid), math.sin(mid)  # along-track; across-track is (-uy, ux)
    qa, ql, qw = accel_psd, lateral_psd, yaw_accel_psd
    if abs(s) > ref_speed_m_s:
        # A car's lateral acceleration is speed * yaw rate and bounded by grip, so the faster
        # it goes the slower its yaw rate can change: scale the yaw noise by (v_ref / v)^2.
        qw *= (ref_speed_m_s / s) ** 2
    dt2 = dt_s * dt_s
    dt3 = dt2 * dt_s
    along = qa * dt3 / 3.0  # [position, speed] chain
    across = ql * dt3 / 3.0 + qw * s * s * dt3 * dt2 / 20.0  # [offset, course, yaw rate] chain
    pos_course = qw * s * dt2 * dt2 / 8.0
    pos_speed = qa * dt2 / 2.0
    pos_yaw = qw * s * dt3 / 6.0
    xy = (along - across) * ux * uy
    return np.array(
        [
            [along * ux * ux + across * uy * uy, xy, -pos_course * uy, pos_speed * ux, -pos_yaw * uy],
            [xy, along * uy * uy + across * ux * ux, pos_course * ux, pos_speed * uy, pos_yaw * ux],
            [-pos_course * uy, pos_course * ux, qw * dt3 / 3.0, 0.0, qw * dt2 / 2.0],
            [pos_speed * ux, pos_speed * uy, 0.0, qa * dt_s, 0.0],
            [-pos_yaw * uy, pos_yaw * ux, qw * dt2 / 2.0, 0.0, qw * dt_s],
        ]
    )


def cv_transition(dt_s: float) -> np.ndarray:
    """The (4, 4) constant-velocity transition over ``dt_s`` (s, any sign), state ``[x, y, vx, vy]``."""
    F = np.eye(4)
    F[0, 2] = F[1, 3] = dt_s
    return F


def cv_process_noise(dt_s: float, accel_psd: float) -> np.ndarray:
    """The (4, 4) CV process noise over ``dt_s`` (s > 0): white acceleration ``accel_psd`` (m^2/s^3) per axis."""
    dt2 = dt_s * dt_s
    Q = np.zeros((4, 4))
    Q[0, 0] = Q[1, 1] = accel_psd * dt2 * dt_s / 3.0
    Q[0, 2] = Q[2, 0] = Q[1, 3] = Q[3, 1] = accel_psd * dt2 / 2.0
    Q[2, 2] = Q[3, 3] = accel_psd * dt_s
    return Q


class CtrvRows:
    """CTRV measurement function and Jacobian for one observation's row layout."""

    __slots__ = ("rows", "heading_row")

    def __init__(self, rows: list[str]) -> None:
        self.rows = rows
        self.heading_row = rows.index("heading") if "heading" in rows else -1

    def residual(self, z_meas: np.ndarray, z_pred: np.ndarray) -> np.ndarray:
        y: np.ndarray = z_meas - z_pred
        if self.heading_row >= 0:
            y[self.heading_row] = wrap_angle(y[self.heading_row])
        return y

    def predict(self, x: np.ndarray) -> np.ndarray:
        h, s, w = x[2], x[3], x[4]
        values = {"x": x[0], "y": x[1], "vx": s * math.cos(h), "vy": s * math.sin(h), "heading": h, "yaw_rate": w}
        return np.array([values[r] for r in self.rows])

    def jacobian(self, x: np.ndarray) -> np.ndarray:
        h, s = x[2], x[3]
        c, sn = math.cos(h), math.sin(h)
        H = np.zeros((len(self.rows), 5))
        for i, r in enumerate(self.rows):
            if r == "x":
                H[i, 0] = 1.0
            elif r == "y":
                H[i, 1] = 1.0
            elif r == "vx":
                H[i, 2], H[i, 3] = -s * sn, c
            elif r == "vy":
                H[i, 2], H[i, 3] = s * c, sn
            elif r == "heading":
                H[i, 2] = 1.0
            else:
                H[i, 4] = 1.0
        return H


_CV_H = {"x": (1.0, 0.0, 0.0, 0.0), "y": (0.0, 1.0, 0.0, 0.0), "vx": (0.0, 0.0, 1.0, 0.0), "vy": (0.0, 0.0, 0.0, 1.0)}


def cv_h(rows: list[str]) -> np.ndarray:
    """The CV measurement matrix for one observation's row layout (``x``, ``y``, ``vx``, ``vy``)."""
    return np.array([_CV_H[r] for r in rows])


def normalise_ctrv(x: np.ndarray, P: np.ndarray, fold_speed: bool) -> tuple[np.ndarray, np.ndarray]:
    """Wrap the angle; with ``fold_speed`` keep the speed non-negative ((h, -s) is (h + pi, s)).

    A heading fused as course pins the angle to the body, so there the speed keeps its sign
    (negative = reversing) instead of flipping the angle away from the measurement.
    """
    x = x.copy()
    if fold_speed and x[3] < 0.0:
        x[3] = -x[3]
        x[2] += math.pi
        P = P.copy()
        P[3, :] = -P[3, :]
        P[:, 3] = -P[:, 3]
    x[2] = wrap_angle(x[2])
    return x, 0.5 * (P + P.T)
