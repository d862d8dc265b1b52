"""A PX4-like cascaded multicopter controller for the simulated vehicle (DESIGN.md §6).

Structure of PX4's ``PositionControl`` / ``AttitudeControl`` / rate controller / mixer:

- position P -> velocity setpoint (+ velocity feed-forward), limited per MPC_XY_VEL_MAX and
  MPC_Z_VEL_MAX;
- velocity PID -> acceleration (+ acceleration feed-forward) -> thrust vector, tilt-limited
  (vertical thrust has priority) and thrust-limited, with anti-windup;
- thrust direction + yaw -> attitude setpoint; attitude P on the quaternion error with
  PX4's reduced-attitude yaw weighting (roll/pitch before yaw) and yaw-rate feed-forward;
- body-rate P -> torques (with the gyroscopic term) -> X mixer that keeps roll/pitch
  authority first, then thrust, then yaw.

Setpoint fields follow MAVLink's type_mask: any may be absent (NaN). Per axis: position given
-> position control with the velocity as feed-forward; velocity only -> velocity control;
acceleration only -> open-loop acceleration; nothing -> hold the position the axis had when
the setpoint arrived. The position/velocity loop runs every ``gains.outer_period_s``, the
attitude and rate loops at every physics step. The controller sees the true state (a mock
autopilot with a perfect estimator).
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

from sitl_mock.guided import GuidedXY
from sitl_mock.params import GRAVITY_M_S2, GuidedParams, QuadParams
from sitl_mock.quadrotor import QuadrotorBody

if TYPE_CHECKING:
    from sitl_mock.estimate import StateEstimator

_NAN = math.nan
# Hold ("brake"): below this horizontal speed the position to hold is latched.
_BRAKE_LATCH_SPEED_M_S = 0.3
# On the ground, an upward velocity setpoint faster than this means "take off".
_TAKEOFF_SPEED_M_S = 0.1
# Deceleration the position loop plans with along z (well inside the thrust margin).
_BRAKE_Z_M_S2 = 3.0


def _quat_from_axes(x: tuple, y: tuple, z: tuple) -> tuple:
    """Quaternion of the rotation whose matrix has columns x, y, z (Shepperd's method)."""
    m00, m10, m20 = x
    m01, m11, m21 = y
    m02, m12, m22 = z
    tr = m00 + m11 + m22
    if tr > 0.0:
        s = 2.0 * math.sqrt(tr + 1.0)
        return (0.25 * s, (m21 - m12) / s, (m02 - m20) / s, (m10 - m01) / s)
    if m00 > m11 and m00 > m22:
        s = 2.0 * math.sqrt(1.0 + m00 - m11 - m22)
        return ((m21 - m12) / s, 0.25 * s, (m01 + m10) / s, (m02 + m20) / s)
    if m11 > m22:
        s = 2.0 * math.sqrt(1.0 + m11 - m00 - m22)
        return ((m02 - m20) / s, (m01 + m10) / s, 0.25 * s, (m12 + m21) / s)
    s = 2.0 * math.sqrt(1.0 + m22 - m00 - m11)
    return ((m10 - m01) / s, (m02 + m20) / s, (m12 + m21) / s, 0.25 * s)


def attitude_from_thrust_and_yaw(fx: float, fy: float, fz: float, yaw_rad: float) -> tuple:
    """Attitude quaternion (w, x, y, z) whose body -z points along the specific force ``f`` [NED].

    PX4's ``bodyzToAttitude``: body z = -f/|f|, body x in the plane of the yaw heading.
    """
    n = math.sqrt(fx * fx + fy * fy + fz * fz)
    zx, zy, zz = -fx / n, -fy / n, -fz / n
    cx, cy = -math.sin(yaw_rad), math.cos(yaw_rad)  # y axis of the yaw-only frame
    # x_B = y_C x z_B
    xx, xy, xz = cy * zz, -cx * zz, cx * zy - cy * zx
    xn = math.sqrt(xx * xx + xy * xy + xz * xz)
    if xn < 1e-9:
        # Thrust horizontal along y_C: any x perpendicular works; keep North-ish.
        xx, xy, xz, xn = 0.0, 0.0, 1.0, 1.0
    xx, xy, xz = xx / xn, xy / xn, xz / xn
    # y_B = z_B x x_B
    yx, yy, yz = zy * xz - zz * xy, zz * xx - zx * xz, zx * xy - zy * xx
    return _quat_from_axes((xx, xy, xz), (yx, yy, yz), (zx, zy, zz))


class CascadedController:
    """PX4-like position/velocity/attitude/rate cascade producing rotor thrust commands [N].

    Parameters
    ----------
    params : the nominal vehicle the controller is tuned for (mass, inertia, limits, gains).
    guided : ArduCopter GUIDED's horizontal controller parameters; given, North/East are flown
        by ``sitl_mock.guided.GuidedXY`` (shaped path, PID, lean-angle shaping) instead of the
        PX4-like position/velocity loops, and z by the cascade.
    """

    def __init__(self, params: QuadParams, guided: GuidedParams | None = None) -> None:
        self.params = params
        self._guided = GuidedXY(guided) if guided is not None else None
        # sitl_mock.estimate.StateEstimator the outer loops read, or None (the truth).
        self.estimator: StateEstimator | None = None
        self._cap_far = params.gains.cap_far_speed
        g = params.gains
        self._kp = (g.pos_p_xy_1_s, g.pos_p_xy_1_s, g.pos_p_z_1_s)
        self._kv = (g.vel_p_xy_1_s, g.vel_p_xy_1_s, g.vel_p_z_1_s)
        self._ki = (g.vel_i_xy_1_s2, g.vel_i_xy_1_s2, g.vel_i_z_1_s2)
        self._kd = (g.vel_d_xy, g.vel_d_xy, g.vel_d_z)
        self._i_lim = g.vel_i_limit_m_s2
        self._outer_period = g.outer_period_s
        self._k_att = g.att_p_rp_1_s
        self._yaw_w = min(max(g.att_p_yaw_1_s / g.att_p_rp_1_s, 0.0), 1.0)
        self._k_rate = (g.rate_p_rp_1_s, g.rate_p_rp_1_s, g.rate_p_yaw_1_s)
        self._m = params.mass_kg
        self._j = tuple(float(i) for i in params.inertia_kg_m2)
        self._d4 = 4.0 * params.arm_length_m / math.sqrt(2.0)
        self._km4 = 4.0 * params.yaw_moment_m
        self._f_max = params.max_thrust_n / 4.0
        self._acc_max = params.max_thrust_n / params.mass_kg
        self._acc_min = params.min_thrust_ratio * self._acc_max
        self._tan_tilt = math.tan(params.max_tilt_rad)
        # Half the deceleration the tilt limit allows: leaves margin for drag and altitude hold.
        self._brake_xy = 0.5 * GRAVITY_M_S2 * self._tan_tilt
        self._vmax_xy = params.max_vel_xy_m_s
        self._vmax_z = params.max_vel_z_m_s
        self._rmax = (params.max_rate_rp_rad_s, params.max_rate_rp_rad_s, params.max_rate_yaw_rad_s)
        self.f_cmd = [0.0, 0.0, 0.0, 0.0]
        self._pos_sp = [_NAN, _NAN, _NAN]
        self._vel_sp = [_NAN, _NAN, _NAN]
        self._vel_ff = [0.0, 0.0, 0.0]
        self._acc_ff = [0.0, 0.0, 0.0]
        self._yaw_sp = 0.0
        self._yaw_follows_track = False
        self._yaw_rate_ff = 0.0
        self._yaw_integrates = False
        self._braking = False
        self._holding = False
        self._axis_held = [False, False, False]
        self._integ = [0.0, 0.0, 0.0]
        self._since_outer = 0.0
        self._outer_due = True
        self._qd = (1.0, 0.0, 0.0, 0.0)
        self._thrust_n = 0.0

    def _here(self, body: QuadrotorBody) -> tuple:
        """(pn, pe, pd, vn, ve, vd) as the autopilot knows them: the estimate, or the truth."""
        if self.estimator is None:
            return body.px, body.py, body.pz, body.vx, body.vy, body.vz
        return self.estimator.p_v

    # ----------------------------------------------------------------- setpoints
    def hold(self, body: QuadrotorBody) -> None:
        """Brake to a stop, then hold the position where the vehicle stopped; hold altitude and yaw.

        Calling it again while already holding changes nothing (a stream of "hold" must not
        re-latch the position at every message).
        """
        if self._holding:
            return
        h = self._here(body)
        self.set_target(body, (_NAN, _NAN, h[2]), (0.0, 0.0, _NAN), (_NAN,) * 3, _NAN, _NAN)
        if self._guided is not None:
            # GUIDED timeout or a hold mode: velocity target zero, braked along the shaped path.
            self._guided.set_velocity(0.0, 0.0, 0.0, 0.0)
            self._holding = True
            return
        speed = math.hypot(h[3], h[4])
        self._braking = speed > _BRAKE_LATCH_SPEED_M_S
        if not self._braking:
            self._pos_sp[0], self._pos_sp[1] = h[0], h[1]
            self._vel_sp[0] = self._vel_sp[1] = _NAN
        self._holding = True

    def stop_target(self, body: QuadrotorBody) -> None:
        """ArduCopter's GUID_TIMEOUT: zero the velocity and acceleration targets, keep the position target.

        GUIDED stays in its sub-mode (ModeGuided::posvelaccel_control_run / velaccel_control_run):
        a position target that had been carried forward is flown back to; a velocity target
        becomes "stop". Without the GUIDED controller (the stiff cascade) this is :meth:`hold`.
        """
        if self._guided is None:
            self.hold(body)
            return
        self._guided.stop()
        self._vel_ff[2] = self._acc_ff[2] = 0.0
        if not math.isnan(self._vel_sp[2]):
            self._vel_sp[2] = 0.0

    def set_target(
        self,
        body: QuadrotorBody,
        pos: tuple,
        vel: tuple,
        acc: tuple,
        yaw_rad: float,
        yaw_rate_rad_s: float,
    ) -> None:
        """Take a setpoint: three 3-tuples [m, m/s, m/s^2 NED] and yaw [rad], yaw rate [rad/s]; NaN = absent."""
        p_now = self._here(body)[:3]
        self._braking = False
        self._holding = False
        axes = range(3)
        if self._guided is not None:
            axes = range(2, 3)
            self._guided_target(pos, vel, acc)
        for i in axes:
            p, v, a = pos[i], vel[i], acc[i]
            has_p, has_v, has_a = math.isfinite(p), math.isfinite(v), math.isfinite(a)
            self._acc_ff[i] = a if has_a else 0.0
            held = False
            if has_p:
                self._pos_sp[i], self._vel_sp[i], self._vel_ff[i] = p, _NAN, v if has_v else 0.0
            elif has_v:
                self._pos_sp[i], self._vel_sp[i], self._vel_ff[i] = _NAN, v, 0.0
            elif has_a:
                self._pos_sp[i], self._vel_sp[i], self._vel_ff[i] = _NAN, _NAN, 0.0
            else:
                # Nothing commanded on this axis: hold where it was when that started (PX4 would
                # reject such a setpoint; holding is the safe reading). Not re-latched per message.
                held = True
                if not self._axis_held[i]:
                    self._pos_sp[i] = p_now[i]
                self._vel_sp[i], self._vel_ff[i] = _NAN, 0.0
            self._axis_held[i] = held
        # Without a yaw the previous yaw setpoint stays: re-latching the measured yaw at every
        # setpoint would let the heading random-walk at the setpoint rate.
        if math.isfinite(yaw_rad):
            self._yaw_sp = yaw_rad
        self._yaw_integrates = not math.isfinite(yaw_rad) and math.isfinite(yaw_rate_rad_s)
        # ArduCopter GUIDED without a yaw or a yaw rate: WP_YAW_BEHAVIOR turns the nose along the track.
        self._yaw_follows_track = (self._guided is not None and self._guided.params.yaw_follows_track
                                   and not math.isfinite(yaw_rad) and not math.isfinite(yaw_rate_rad_s))
        self._yaw_rate_ff = yaw_rate_rad_s if math.isfinite(yaw_rate_rad_s) else 0.0
        # Run the outer loop at once so a new setpoint acts at the next step.
        self._outer_due = True

    def _guided_target(self, pos: tuple, vel: tuple, acc: tuple) -> None:
        """North/East of a setpoint to GUIDED: position (+vel, acc) / velocity (+acc) / hold."""
        gd = self._guided
        has = [all(math.isfinite(x[i]) for i in range(2)) for x in (pos, vel, acc)]
        v = vel[:2] if has[1] else (0.0, 0.0)
        a = acc[:2] if has[2] else (0.0, 0.0)
        if has[0]:
            gd.set_position(pos[0], pos[1], v[0], v[1], a[0], a[1])
        elif has[1]:
            gd.set_velocity(v[0], v[1], a[0], a[1])
        elif has[2]:
            gd.set_velocity(gd.vel_d[0], gd.vel_d[1], a[0], a[1])
        elif not self._axis_held[0]:
            gd.set_velocity(0.0, 0.0, 0.0, 0.0)
        self._axis_held[0] = self._axis_held[1] = not any(has)

    def set_limits(self, speed_xy_m_s: float | None = None, tilt_rad: float | None = None,
                   accel_xy_m_s2: float | None = None, jerk_xy_m_s3: float | None = None) -> None:
        """The autopilot's horizontal limits changed (a PARAM_SET, `sitl_mock.param_server`):
        speed and tilt for every controller, acceleration and jerk for GUIDED's shaper (None keeps one)."""
        if speed_xy_m_s is not None:
            self._vmax_xy = float(speed_xy_m_s)
        if tilt_rad is not None:
            self._tan_tilt = math.tan(float(tilt_rad))
            self._brake_xy = 0.5 * GRAVITY_M_S2 * self._tan_tilt
        if self._guided is not None:
            self._guided.set_limits(speed_xy_m_s, accel_xy_m_s2, jerk_xy_m_s3, tilt_rad)

    def reset(self, body: QuadrotorBody) -> None:
        """Forget integrators and hold the current position and yaw (no braking phase)."""
        h = self._here(body)
        if self._guided is not None:
            self._guided.reset(h[0], h[1], 0.0, 0.0)
        self._integ = [0.0, 0.0, 0.0]
        self._axis_held = [False, False, False]
        self.set_target(body, h[:3], (_NAN,) * 3, (_NAN,) * 3, body.yaw_rad(), _NAN)
        self._qd = (body.qw, body.qx, body.qy, body.qz)
        self._thrust_n = self.params.hover_thrust_n

    def rearm(self, body: QuadrotorBody) -> None:
        """Start the loops afresh at arming (integrators cleared) but keep the target.

        A setpoint streamed before arming (PX4 offboard needs that) is flown at once.
        """
        self._integ = [0.0, 0.0, 0.0]
        if self._guided is not None:
            h = self._here(body)
            self._guided.reset_desired(h[0], h[1], h[3], h[4])
        self._qd = (body.qw, body.qx, body.qy, body.qz)
        self._thrust_n = self._m * self._acc_min if body.on_ground else self.params.hover_thrust_n
        self._since_outer = 0.0
        self._outer_due = True

    @property
    def collective_thrust_n(self) -> float:
        """The collective thrust the outer loop asks for [N]."""
        return self._thrust_n

    # ----------------------------------------------------------------- loops
    def _outer(self, body: QuadrotorBody, dt: float) -> None:
        if self.estimator is None:
            p = (body.px, body.py, body.pz)
            v = (body.vx, body.vy, body.vz)
        else:
            # The loops fly on the autopilot's estimate (sitl_mock.estimate), not the truth.
            est = self.estimator.p_v
            p, v = est[:3], est[3:]
        a = (body.ax, body.ay, body.az)
        if self._braking and math.hypot(v[0], v[1]) < _BRAKE_LATCH_SPEED_M_S:
            self._braking = False
            self._pos_sp[0], self._pos_sp[1] = p[0], p[1]
            self._vel_sp[0] = self._vel_sp[1] = _NAN
        vsp = [_NAN, _NAN, _NAN]
        pv = [0.0, 0.0, 0.0]
        for i in range(3):
            ps = self._pos_sp[i]
            if not math.isnan(ps):
                pv[i] = self._kp[i] * (ps - p[i])
        # Far from the position setpoint the P velocity is capped at what can still be braked
        # from: v <= sqrt(2 a e). Linear P alone overshoots a 10 m step by metres; PX4 relies on
        # its trajectory generator for this, which the mock does not have.
        e_xy = math.hypot(pv[0], pv[1]) / self._kp[0]
        v_xy = math.hypot(pv[0], pv[1])
        v_cap = math.sqrt(2.0 * self._brake_xy * e_xy)
        if self._cap_far and v_xy > v_cap:
            pv[0] *= v_cap / v_xy
            pv[1] *= v_cap / v_xy
        v_cap_z = math.sqrt(2.0 * _BRAKE_Z_M_S2 * abs(pv[2]) / self._kp[2])
        if abs(pv[2]) > v_cap_z:
            pv[2] = math.copysign(v_cap_z, pv[2])
        for i in range(3):
            ps = self._pos_sp[i]
            if not math.isnan(ps):
                vsp[i] = pv[i] + self._vel_ff[i]
            else:
                vsp[i] = self._vel_sp[i]
        # Velocity limits (PX4 constrains the velocity setpoint, feed-forward included).
        vm = self._vmax_xy
        if not math.isnan(vsp[0]) and not math.isnan(vsp[1]):
            n = math.hypot(vsp[0], vsp[1])
            if n > vm:
                vsp[0] *= vm / n
                vsp[1] *= vm / n
        else:
            for i in range(2):
                if not math.isnan(vsp[i]):
                    vsp[i] = min(max(vsp[i], -vm), vm)
        if not math.isnan(vsp[2]):
            vsp[2] = min(max(vsp[2], -self._vmax_z), self._vmax_z)

        acc = [0.0, 0.0, 0.0]
        ev = [0.0, 0.0, 0.0]
        integ = self._integ
        if body.on_ground:
            integ[0] = integ[1] = integ[2] = 0.0
            climbing = vsp[2] < -_TAKEOFF_SPEED_M_S if not math.isnan(vsp[2]) else self._acc_ff[2] < 0.0
            if self._guided is not None:
                self._guided.reset_desired(p[0], p[1], 0.0, 0.0)
            if not climbing:
                # PX4's land detector: landed and not asked to climb -> idle thrust, level.
                self._qd = attitude_from_thrust_and_yaw(0.0, 0.0, -1.0, self._yaw_sp)
                self._thrust_n = self._m * self._acc_min
                return
        for i in range(3):
            if not math.isnan(vsp[i]):
                e = vsp[i] - v[i]
                ev[i] = e
                a_ref = self._acc_ff[i]
                acc[i] = a_ref + self._kv[i] * e + integ[i] + self._kd[i] * (a_ref - a[i])
            else:
                acc[i] = self._acc_ff[i]

        if self._guided is not None and not body.on_ground:
            if self._yaw_follows_track and (heading := self._guided.track_heading()) is not None:
                step = self._guided.params.yaw_slew_rad_s * dt
                turn = min(max(math.remainder(heading - self._yaw_sp, 2.0 * math.pi), -step), step)
                self._yaw_sp = math.remainder(self._yaw_sp + turn, 2.0 * math.pi)
            acc[0], acc[1] = self._guided.update(dt, p[0], p[1], v[0], v[1], self._yaw_sp)
            vsp[0] = vsp[1] = _NAN  # no PX4 xy integrator
        # Thrust vector per unit mass, NED; thrust acts upward so its z is negative.
        fx, fy = acc[0], acc[1]
        fu_raw = GRAVITY_M_S2 - acc[2]
        fu = min(max(fu_raw, self._acc_min), self._acc_max)
        sat_z = fu != fu_raw
        hn = math.hypot(fx, fy)
        h_lim = min(fu * self._tan_tilt, math.sqrt(max(self._acc_max * self._acc_max - fu * fu, 0.0)))
        sat_xy = hn > h_lim
        if sat_xy:
            fx *= h_lim / hn
            fy *= h_lim / hn
        # Anti-windup: integrate only while the output is not saturated (or the error unwinds it).
        lim = self._i_lim
        for i in range(2):
            if not math.isnan(vsp[i]) and (not sat_xy or ev[i] * integ[i] < 0.0):
                integ[i] = min(max(integ[i] + self._ki[i] * ev[i] * dt, -lim), lim)
        if not math.isnan(vsp[2]) and (not sat_z or (fu_raw < fu) == (ev[2] < 0.0)):
            integ[2] = min(max(integ[2] + self._ki[2] * ev[2] * dt, -lim), lim)

        if self._yaw_integrates:
            self._yaw_sp = math.remainder(self._yaw_sp + self._yaw_rate_ff * dt, 2.0 * math.pi)
        self._qd = attitude_from_thrust_and_yaw(fx, fy, -fu, self._yaw_sp)
        self._thrust_n = self._m * math.sqrt(fx * fx + fy * fy + fu * fu)

    def _inner(self, body: QuadrotorBody) -> None:
        # Scalar floats with the Hamilton products written out (a * b = (aw bw - ax bx - ay by - az bz,
        # aw bx + ax bw + ay bz - az by, aw by - ax bz + ay bw + az bx, aw bz + ax by - ay bx + az bw), term
        # for term as the helper they replace, so the same bits): this runs at every physics step (issue 10).
        qw, qx, qy, qz = body.qw, body.qx, body.qy, body.qz
        dw, dx, dy, dz = self._qd
        # PX4 AttitudeControl::update: reduced attitude first, yaw blended in with weight yaw_w.
        ezx, ezy, ezz = 2.0 * (qx * qz + qw * qy), 2.0 * (qy * qz - qw * qx), 1.0 - 2.0 * (qx * qx + qy * qy)
        edx, edy, edz = 2.0 * (dx * dz + dw * dy), 2.0 * (dy * dz - dw * dx), 1.0 - 2.0 * (dx * dx + dy * dy)
        dot = ezx * edx + ezy * edy + ezz * edz
        cx, cy, cz = ezy * edz - ezz * edy, ezz * edx - ezx * edz, ezx * edy - ezy * edx
        rw = 1.0 + dot
        rn = math.sqrt(rw * rw + cx * cx + cy * cy + cz * cz)
        red_ok = rn > 1e-6
        if red_ok:
            aw, ax, ay, az = rw / rn, cx / rn, cy / rn, cz / rn
            red_ok = abs(ax) <= 1.0 - 1e-5 and abs(ay) <= 1.0 - 1e-5
        if red_ok:
            # qd_red = r * q
            rw_ = aw * qw - ax * qx - ay * qy - az * qz
            rx_ = aw * qx + ax * qw + ay * qz - az * qy
            ry_ = aw * qy - ax * qz + ay * qw + az * qx
            rz_ = aw * qz + ax * qy - ay * qx + az * qw
            # m = conj(qd_red) * qd (only its w and z are used)
            nx_, ny_, nz_ = -rx_, -ry_, -rz_
            mw = rw_ * dw - nx_ * dx - ny_ * dy - nz_ * dz
            mz = rw_ * dz + nx_ * dy - ny_ * dx + nz_ * dw
            if mw < 0.0:
                mw, mz = -mw, -mz
            mw = min(max(mw, -1.0), 1.0)
            mz = min(max(mz, -1.0), 1.0)
            yw = self._yaw_w
            bw, bz = math.cos(yw * math.acos(mw)), math.sin(yw * math.asin(mz))
            # qd = qd_red * (bw, 0, 0, bz)
            dw = rw_ * bw - rx_ * 0.0 - ry_ * 0.0 - rz_ * bz
            dx = rw_ * 0.0 + rx_ * bw + ry_ * bz - rz_ * 0.0
            dy = rw_ * 0.0 - rx_ * bz + ry_ * bw + rz_ * 0.0
            dz = rw_ * bz + rx_ * 0.0 - ry_ * 0.0 + rz_ * bw
        # e = conj(q) * qd
        iw, ix, iy, iz = qw, -qx, -qy, -qz
        ew = iw * dw - ix * dx - iy * dy - iz * dz
        ex = iw * dx + ix * dw + iy * dz - iz * dy
        ey = iw * dy - ix * dz + iy * dw + iz * dx
        ez = iw * dz + ix * dy - iy * dx + iz * dw
        k = 2.0 * self._k_att if ew >= 0.0 else -2.0 * self._k_att
        yr = self._yaw_rate_ff
        # World-z yaw-rate feed-forward expressed in body axes (third row of R).
        rsx = k * ex + yr * 2.0 * (qx * qz - qw * qy)
        rsy = k * ey + yr * 2.0 * (qy * qz + qw * qx)
        rsz = k * ez + yr * (1.0 - 2.0 * (qx * qx + qy * qy))
        rmx, rmy, rmz = self._rmax
        rsx = rmx if rsx > rmx else (-rmx if rsx < -rmx else rsx)
        rsy = rmy if rsy > rmy else (-rmy if rsy < -rmy else rsy)
        rsz = rmz if rsz > rmz else (-rmz if rsz < -rmz else rsz)

        wx, wy, wz = body.wx, body.wy, body.wz
        jx, jy, jz = self._j
        kr = self._k_rate
        tx = jx * kr[0] * (rsx - wx) + (jz - jy) * wy * wz
        ty = jy * kr[1] * (rsy - wy) + (jx - jz) * wz * wx
        tz = jz * kr[2] * (rsz - wz) + (jy - jx) * wx * wy
        self._mix(self._thrust_n, tx, ty, tz)

    def _mix(self, thrust: float, tx: float, ty: float, tz: float) -> None:
        """X mixer with roll/pitch priority: thrust moves to fit, yaw is scaled down to fit.

        With the X layout's sign patterns (``ROLL_SIGNS``, ``PITCH_SIGNS``) the roll/pitch parts
        of motors 1 and 3 are the negatives of motors 0 and 2, so the spread is ``2 max|d|``.
        """
        f_max = self._f_max
        ax, ay = tx / self._d4, ty / self._d4
        d0, d2 = ay - ax, ax + ay
        m = abs(d0) if abs(d0) > abs(d2) else abs(d2)
        if 2.0 * m > f_max:
            s = 0.5 * f_max / m
            d0, d2, m = d0 * s, d2 * s, 0.5 * f_max
        base = 0.25 * thrust
        if base < m:
            base = m
        elif base > f_max - m:
            base = f_max - m
        f0, f1, f2, f3 = base + d0, base - d0, base + d2, base - d2
        y = tz / self._km4
        # Motors 0 and 1 add +y (CCW rotors), 2 and 3 add -y: scale y so all stay in [0, f_max].
        if y > 0.0:
            room = min(f_max - max(f0, f1), min(f2, f3))
            if y > room:
                y = room if room > 0.0 else 0.0
        elif y < 0.0:
            room = min(min(f0, f1), f_max - max(f2, f3))
            if -y > room:
                y = -room if room > 0.0 else 0.0
        f = self.f_cmd
        f[0], f[1], f[2], f[3] = f0 + y, f1 + y, f2 - y, f3 - y

    def update(self, body: QuadrotorBody, h: float, armed: bool) -> list[float]:
        """Controller step of ``h`` seconds; returns the rotor thrust commands [N] (all 0 if disarmed)."""
        f = self.f_cmd
        if not armed:
            f[0] = f[1] = f[2] = f[3] = 0.0
            self._integ = [0.0, 0.0, 0.0]
            return f
        self._since_outer += h
        if self._outer_due or self._since_outer >= self._outer_period - 1e-9:
            # The integrators see the time actually elapsed since the last outer run, also when
            # a new setpoint triggers the run early.
            dt = self._since_outer
            self._since_outer = 0.0
            self._outer_due = False
            self._outer(body, dt)
        self._inner(body)
        return f
