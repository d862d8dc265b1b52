"""Frame conversions: MAVLink's NED and the planner's ENU, in one place (DESIGN.md §2).

MAVLink local frames are North-East-Down; the planner works in East-North-Up with angles from
+x (East) counter-clockwise. Every conversion between the two lives here and nowhere else.
"""

from __future__ import annotations

import math

import numpy as np


def wrap_angle(a: float) -> float:
    """Wrap an angle to (-pi, pi]."""
    w = math.fmod(a + math.pi, 2.0 * math.pi)
    if w <= 0.0:
        w += 2.0 * math.pi
    return w - math.pi


def ned_to_enu(v_ned) -> np.ndarray:
    """(north, east, down) -> (east, north, up); works on (3,) or (..., 3) arrays."""
    return _swap_xy_flip_z(v_ned)


def enu_to_ned(v_enu) -> np.ndarray:
    """(east, north, up) -> (north, east, down); works on (3,) or (..., 3) arrays."""
    return _swap_xy_flip_z(v_enu)


def ned_to_enu_floats(v_ned) -> tuple[float, float, float]:
    """`ned_to_enu` of one (3,) vector as three Python floats (same numbers, no array: for hot loops)."""
    n, e, d = np.asarray(v_ned, dtype=float).tolist()
    return e, n, -d


def _swap_xy_flip_z(v) -> np.ndarray:
    """``(a, b, c) -> (b, a, -c)``, the conversion both ways (an involution)."""
    v = np.asarray(v, dtype=float)
    if v.shape == (3,):
        # One vector (every call in the loop): Python floats, ~5x cheaper than np.stack, same numbers.
        a, b, c = v.tolist()
        return np.array((b, a, -c))
    return np.stack([v[..., 1], v[..., 0], -v[..., 2]], axis=-1)


def yaw_ned_to_enu(yaw_ned_rad: float) -> float:
    """Heading clockwise from North -> angle counter-clockwise from East, wrapped."""
    return wrap_angle(math.pi / 2.0 - yaw_ned_rad)


def yaw_enu_to_ned(yaw_enu_rad: float) -> float:
    """Angle counter-clockwise from East -> heading clockwise from North, wrapped."""
    return wrap_angle(math.pi / 2.0 - yaw_enu_rad)


def rotation_ned_from_body(roll_rad: float, pitch_rad: float, yaw_rad: float) -> np.ndarray:
    """Body (FRD) to NED rotation for ZYX Euler angles as MAVLink's ATTITUDE gives them."""
    cr, sr = math.cos(roll_rad), math.sin(roll_rad)
    cp, sp = math.cos(pitch_rad), math.sin(pitch_rad)
    cy, sy = math.cos(yaw_rad), math.sin(yaw_rad)
    return np.array(
        [
            [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
            [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
            [-sp, cp * sr, cp * cr],
        ]
    )


def paper_tilt_from_attitude(
    roll_rad: float,
    pitch_rad: float,
    yaw_rad: float,
    rollspeed_rad_s: float = 0.0,
    pitchspeed_rad_s: float = 0.0,
    yawspeed_rad_s: float = 0.0,
) -> tuple[float, float, float, float]:
    """The paper's tilt states ``(theta, dtheta, phi, dphi)`` from a NED attitude.

    The paper's ``theta`` is the tilt that accelerates +x (East), ``ddx = g*theta``, and
    ``phi`` the tilt with ``ddy = -g*phi`` (DESIGN.md §2). With the thrust direction ``n``
    (body up axis in ENU) the horizontal thrust acceleration is ``g * n_h / n_up`` at constant
    altitude, so ``theta = n_E / n_U`` and ``phi = -n_N / n_U`` for any yaw. Rates follow from
    ``d(R e3)/dt = R (omega x e3)`` with the body rates (p, q, r) of MAVLink's ATTITUDE.
    """
    r_nb = rotation_ned_from_body(roll_rad, pitch_rad, yaw_rad)
    body_down = r_nb[:, 2]
    d_body_down = r_nb @ np.array([pitchspeed_rad_s, -rollspeed_rad_s, 0.0])
    # Thrust points along body up = -body down; express in (N, E, U).
    n_n, n_e, n_u = -body_down[0], -body_down[1], body_down[2]
    dn_n, dn_e, dn_u = -d_body_down[0], -d_body_down[1], d_body_down[2]
    theta = n_e / n_u
    phi = -n_n / n_u
    dtheta = (dn_e * n_u - n_e * dn_u) / (n_u * n_u)
    dphi = -(dn_n * n_u - n_n * dn_u) / (n_u * n_u)
    return float(theta), float(dtheta), float(phi), float(dphi)
