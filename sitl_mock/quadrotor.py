"""The nonlinear quadrotor: rigid body, four lagged saturating rotors, drag, ground (DESIGN.md §6).

Frames: NED world with the origin at home (z down, so ``z <= 0`` is at or above the ground),
body FRD. Rotors sit in an X layout at +-45 deg; each rotor's thrust follows its command with a
first-order lag ``motor_tau_s`` and is limited to ``[0, max_thrust_n / 4]``. Forces: gravity,
collective thrust along body -z, linear drag on the air-relative velocity. Torques: rotor
thrust differences and rotor drag torque (yaw), plus the gyroscopic term ``omega x J omega``.

Integration is semi-implicit Euler (velocities first, then positions with the new velocities;
the quaternion by the exact exponential of the new body rate) at a fixed step. The state lives
in plain Python floats: at 2 ms steps a numpy array per operation would cost more than the
arithmetic itself, and the brief asks for well under 1 s of CPU per simulated minute.
"""

from __future__ import annotations

import math

from sitl_mock.params import GRAVITY_M_S2, QuadParams

# Mixer sign patterns of the X layout, motor order PX4's quad-X: 0 front-right (CCW),
# 1 rear-left (CCW), 2 front-left (CW), 3 rear-right (CW). Roll torque = -y*F, pitch = +x*F,
# yaw = +k*F for a CCW rotor (its reaction turns the body clockwise seen from above = +z FRD).
ROLL_SIGNS = (-1.0, 1.0, 1.0, -1.0)
PITCH_SIGNS = (1.0, -1.0, 1.0, -1.0)
YAW_SIGNS = (1.0, 1.0, -1.0, -1.0)


class QuadrotorBody:
    """State and dynamics of one quadrotor; the controller reads the attributes directly.

    Attributes (floats): position ``px, py, pz`` [m NED], velocity ``vx, vy, vz`` [m/s NED],
    acceleration of the last step ``ax, ay, az`` [m/s^2 NED], attitude quaternion
    ``qw, qx, qy, qz`` (body FRD -> NED), body rates ``wx, wy, wz`` [rad/s FRD], rotor thrusts
    ``f`` [N] (list of 4), ``on_ground`` (resting on the ground plane z = 0).
    """

    def __init__(self, params: QuadParams) -> None:
        self.params = params
        self._m = params.mass_kg
        self._ix, self._iy, self._iz = (float(i) for i in params.inertia_kg_m2)
        self._d = params.arm_length_m / math.sqrt(2.0)
        self._km = params.yaw_moment_m
        self._f_max = params.max_thrust_n / 4.0
        self._drag_per_kg = params.drag_coeff_n_s_m / params.mass_kg
        self._drag_quad_per_kg = params.drag_quad_n_s2_m2 / params.mass_kg
        self._tau = params.motor_tau_s
        self._lag_h = -1.0
        self._lag_alpha = 0.0
        self.place(0.0, 0.0, 0.0, 0.0)

    @property
    def rotor_thrust_max_n(self) -> float:
        """Maximum thrust of one rotor [N]."""
        return self._f_max

    def place(self, px: float, py: float, pz: float, yaw_rad: float, rotor_thrust_n: float = 0.0) -> None:
        """Put the body at rest, level, at a position [m NED] and yaw [rad], rotors at a thrust [N]."""
        self.px, self.py, self.pz = float(px), float(py), float(pz)
        self.vx = self.vy = self.vz = 0.0
        self.ax = self.ay = self.az = 0.0
        self.qw, self.qx, self.qy, self.qz = math.cos(0.5 * yaw_rad), 0.0, 0.0, math.sin(0.5 * yaw_rad)
        self.wx = self.wy = self.wz = 0.0
        f = min(max(float(rotor_thrust_n), 0.0), self._f_max)
        self.f = [f, f, f, f]
        self.on_ground = self.pz >= 0.0

    def thrust_n(self) -> float:
        """Current collective thrust [N]."""
        f = self.f
        return f[0] + f[1] + f[2] + f[3]

    def yaw_rad(self) -> float:
        """ZYX yaw of the current attitude [rad NED, clockwise from North]."""
        qw, qx, qy, qz = self.qw, self.qx, self.qy, self.qz
        return math.atan2(2.0 * (qw * qz + qx * qy), 1.0 - 2.0 * (qy * qy + qz * qz))

    def _rest_on_ground(self) -> None:
        # Inelastic contact with friction: the vehicle stops, sits level, keeps its heading.
        yaw = self.yaw_rad()
        self.pz = 0.0
        self.vx = self.vy = self.vz = 0.0
        self.ax = self.ay = self.az = 0.0
        self.qw, self.qx, self.qy, self.qz = math.cos(0.5 * yaw), 0.0, 0.0, math.sin(0.5 * yaw)
        self.wx = self.wy = self.wz = 0.0
        self.on_ground = True

    def step(self, h: float, f_cmd: list[float], wind_n: float, wind_e: float, wind_d: float) -> None:
        """Advance by ``h`` seconds with rotor thrust commands ``f_cmd`` [N] and wind [m/s NED]."""
        if h != self._lag_h:
            self._lag_h = h
            self._lag_alpha = 1.0 - math.exp(-h / self._tau)
        alpha = self._lag_alpha
        f_max = self._f_max
        f = self.f
        f0, f1, f2, f3 = f
        c0, c1, c2, c3 = f_cmd
        # Each rotor: command clipped to [0, f_max], first-order lag (unrolled: every physics step).
        c0 = 0.0 if c0 < 0.0 else (f_max if c0 > f_max else c0)
        c1 = 0.0 if c1 < 0.0 else (f_max if c1 > f_max else c1)
        c2 = 0.0 if c2 < 0.0 else (f_max if c2 > f_max else c2)
        c3 = 0.0 if c3 < 0.0 else (f_max if c3 > f_max else c3)
        f0 += alpha * (c0 - f0)
        f1 += alpha * (c1 - f1)
        f2 += alpha * (c2 - f2)
        f3 += alpha * (c3 - f3)
        f[0], f[1], f[2], f[3] = f0, f1, f2, f3
        thrust = f0 + f1 + f2 + f3
        d = self._d
        tx = d * (-f0 + f1 + f2 - f3)
        ty = d * (f0 - f1 + f2 - f3)
        tz = self._km * (f0 + f1 - f2 - f3)

        qw, qx, qy, qz = self.qw, self.qx, self.qy, self.qz
        # Body z axis (down) in NED: third column of the rotation matrix.
        bzx = 2.0 * (qx * qz + qw * qy)
        bzy = 2.0 * (qy * qz - qw * qx)
        bzz = 1.0 - 2.0 * (qx * qx + qy * qy)
        t_m = thrust / self._m
        vx, vy, vz = self.vx, self.vy, self.vz
        rx, ry, rz = vx - wind_n, vy - wind_e, vz - wind_d  # air-relative velocity
        k = self._drag_per_kg
        if self._drag_quad_per_kg > 0.0:
            k += self._drag_quad_per_kg * math.sqrt(rx ** 2 + ry ** 2 + rz ** 2)
        ax = -t_m * bzx - k * rx
        ay = -t_m * bzy - k * ry
        az = GRAVITY_M_S2 - t_m * bzz - k * rz

        if self.on_ground:
            if az >= 0.0:
                # Thrust does not lift the weight: stays resting (ground reaction force).
                self._rest_on_ground()
                return
            self.on_ground = False

        wx, wy, wz = self.wx, self.wy, self.wz
        ix, iy, iz = self._ix, self._iy, self._iz
        wx += h * (tx - (iz - iy) * wy * wz) / ix
        wy += h * (ty - (ix - iz) * wz * wx) / iy
        wz += h * (tz - (iy - ix) * wx * wy) / iz
        self.wx, self.wy, self.wz = wx, wy, wz

        wn = math.sqrt(wx * wx + wy * wy + wz * wz)
        if wn > 1e-12:
            half = 0.5 * wn * h
            s = math.sin(half) / wn
            dw, dx, dy, dz = math.cos(half), wx * s, wy * s, wz * s
            nw = qw * dw - qx * dx - qy * dy - qz * dz
            nx = qw * dx + qx * dw + qy * dz - qz * dy
            ny = qw * dy - qx * dz + qy * dw + qz * dx
            nz = qw * dz + qx * dy - qy * dx + qz * dw
            inv = 1.0 / math.sqrt(nw * nw + nx * nx + ny * ny + nz * nz)
            self.qw, self.qx, self.qy, self.qz = nw * inv, nx * inv, ny * inv, nz * inv

        self.ax, self.ay, self.az = ax, ay, az
        vx += h * ax
        vy += h * ay
        vz += h * az
        self.vx, self.vy, self.vz = vx, vy, vz
        self.px += h * vx
        self.py += h * vy
        pz = self.pz + h * vz
        self.pz = pz
        if pz >= 0.0:
            self._rest_on_ground()
