"""ArduCopter GUIDED's horizontal position controller, for the mock's ``ardupilot`` flavour (issue 9).

What ArduCopter 4.7 does with a SET_POSITION_TARGET_LOCAL_NED in GUIDED (ModeGuided.cpp,
AC_PosControl.cpp, AP_Math/control.cpp, AC_AttitudeControl.cpp), rewritten from the description
of the algorithm, in SI units and for North/East only:

0. **What the loops see**: the vehicle's estimate, optionally through an EKF lag: it trails the
   truth during motion by ``ekf_lag_s`` times the velocity low-passed at ``ekf_lag_tau_s``
   (``ARDUCOPTER_SITL_GUIDED``: ArduCopter SITL's, fitted to the reference's LOCAL_POSITION_NED
   against its truth): position ``p - k lp(v)``, velocity ``v - k (v - lp(v)) / tau`` (the
   derivative of that position). It reads the vehicle behind while it accelerates and catches up
   after it stops, so the vehicle runs past a step by more than on a perfect estimate. Plus a
   constant error (``ekf_pos_bias_ne_m``, ``ekf_vel_bias_ne_m_s``): with a velocity reading ``b``
   off, the loops hold the position ``b / PSC_POSXY_P`` off the target, as ArduCopter SITL's
   hovers rest 1.5-4 cm off their setpoint and run 1.5 cm ahead of a moving one.
1. **The guided target** (position, velocity, acceleration of the last message) is moved forward
   every loop (``pos += v dt + a dt^2/2``, ``v += a dt``): between messages, and in a gap shorter
   than GUID_TIMEOUT, a moving point keeps moving. After GUID_TIMEOUT without a message the
   velocity and acceleration targets are zeroed (the autopilot calls :meth:`GuidedXY.stop`).
2. **Input shaping.** A kinematic *desired* state (position, velocity, acceleration) is
   integrated every loop and steered to the target by ``shape_pos_vel_accel_xy``: a
   square-root controller on the position error (gain ``0.5 jerk/accel``, acceleration
   ``0.5 WPNAV_ACCEL``), limited to WPNAV_SPEED, plus the target's velocity; then a square-root
   controller on the velocity error (gain ``jerk/accel``), limited to WPNAV_ACCEL, plus the
   target's acceleration; the desired acceleration moves toward that at most PSC_JERK_XY. A
   velocity-only target uses the same velocity stage (``shape_vel_accel_xy``). So a step of the
   target never reaches the vehicle as a step: what the vehicle flies is the shaped path.
3. **Position and velocity loops** on the desired state: position P (PSC_POSXY_P, square-root
   limited at WPNAV_ACCEL) plus the desired velocity, then the velocity PID (PSC_VELXY_P/I/D
   with its error and derivative filters FLTE/FLTD and IMAX), plus the desired acceleration,
   limited by the lean angle ANGLE_MAX.
4. **Attitude input shaping** (ATC_INPUT_TC with ATC_ACCEL_R/P_MAX): the lean-angle target moves
   toward the command at the rate of a square-root controller with gain ``1/ATC_INPUT_TC``, its
   angular rate changing at most by the angular acceleration limit. With ATC_RATE_FF_ENAB = 1
   (stock) that shaped rate is fed forward to the rate loop, so the vehicle flies the shaped
   attitude instead of lagging it by the attitude loop: the mock's attitude loop is a P loop
   (``GuidedParams.attitude_p_1_s``), for which the feed-forward is the lean target led by
   ``rate / P`` (``P (target + rate/P - angle) = rate + P (target - angle)``). ArduCopter keeps
   the lean as the attitude target's thrust vector and its shaped rate about the target's body
   axes (``_attitude_target *= from_axis_angle(_ang_vel_target dt)``): a turn of the heading
   (about the thrust axis) leaves the lean where it is and turns the shaped lean rate with the body
   (``update``'s ``yaw_rad``). With a yaw-ignored message WP_YAW_BEHAVIOR = 2 turns the nose along
   the track (:meth:`GuidedXY.track_heading`), so on a circle the lean still trails the turning
   command by ~(ATC_INPUT_TC - 1/P) x the turn rate, as shaping North and East apart does.

What is left out: the "limit vector" that stops the desired state from running away while the
vehicle is saturated (it needs a vehicle far slower than its limits), terrain following,
position/velocity offsets, EKF resets, and the vertical axis (the mock's z loop flies it).
All state lives in plain floats; time is the ``dt`` argument.
"""

from __future__ import annotations

import dataclasses
import math
from collections import deque

from sitl_mock.params import GRAVITY_M_S2, GuidedParams

_CORNER_RATIO = 1.0 / math.sqrt(2.0)


def sqrt_controller(error: float, p: float, second_ord_lim: float, dt: float) -> float:
    """ArduPilot's piecewise linear / square-root controller (a rate that stops on the error with
    at most ``second_ord_lim`` of deceleration, linear with gain ``p`` near zero)."""
    if second_ord_lim <= 0.0:
        rate = error * p
    elif p == 0.0:
        rate = math.copysign(math.sqrt(2.0 * second_ord_lim * abs(error)), error)
    else:
        linear = second_ord_lim / (p * p)
        if abs(error) > linear:
            rate = math.copysign(math.sqrt(2.0 * second_ord_lim * (abs(error) - 0.5 * linear)), error)
        else:
            rate = error * p
    if dt > 0.0:
        lim = abs(error) / dt
        rate = min(max(rate, -lim), lim)
    return rate


def _sqrt_vec(ex: float, ey: float, p: float, lim: float, dt: float) -> tuple[float, float]:
    n = math.hypot(ex, ey)
    if n <= 0.0:
        return 0.0, 0.0
    k = sqrt_controller(n, p, lim, dt) / n
    return ex * k, ey * k


def _limit(x: float, y: float, m: float) -> tuple[float, float]:
    n = math.hypot(x, y)
    if m > 0.0 and n > m:
        return x * m / n, y * m / n
    return x, y


def _limit_accel_corner(vx: float, vy: float, ax: float, ay: float, a_max: float) -> tuple[float, float]:
    """Limit |a| to ``a_max``; when the along-track part dominates, keep 1/sqrt(2) of it for cross-track."""
    if math.hypot(ax, ay) <= a_max:
        return ax, ay
    vn = math.hypot(vx, vy)
    if vn <= 0.0:
        return _limit(ax, ay, a_max)
    ux, uy = vx / vn, vy / vn
    along = ax * ux + ay * uy
    cx, cy = ax - along * ux, ay - along * uy
    if along * along <= cx * cx + cy * cy:
        return _limit(ax, ay, a_max)
    cx, cy = _limit(cx, cy, a_max * _CORNER_RATIO)
    room = math.sqrt(max(a_max * a_max - (cx * cx + cy * cy), 0.0))
    along = min(max(along, -room), room)
    return cx + along * ux, cy + along * uy


class GuidedXY:
    """ArduCopter GUIDED North/East position controller: target -> shaped path -> PID -> lean.

    ``update(dt, p, v)`` returns the horizontal acceleration [m/s^2 N, E] the attitude should
    produce (through the lean angle); the caller turns it into a thrust direction.
    """

    def __init__(self, params: GuidedParams) -> None:
        self.params = params
        self._kpv = 0.5 * params.jerk_xy_m_s3 / params.wpnav_accel_m_s2
        self._kpa = params.jerk_xy_m_s3 / params.wpnav_accel_m_s2
        self._lean_acc_max = GRAVITY_M_S2 * math.tan(params.angle_max_rad)
        self.mode = "pos"  # "pos" (position [+velocity, acceleration]) or "vel" (velocity [+acceleration])
        self.reset(0.0, 0.0, 0.0, 0.0)

    def set_limits(self, speed_m_s: float | None = None, accel_m_s2: float | None = None,
                   jerk_m_s3: float | None = None, angle_max_rad: float | None = None) -> None:
        """New WPNAV_SPEED / WPNAV_ACCEL / PSC_JERK_XY / ANGLE_MAX (SI; None keeps one): a
        PARAM_SET takes effect at once, as in ArduCopter (`sitl_mock.param_server`)."""
        p = self.params
        p = dataclasses.replace(
            p, wpnav_speed_m_s=p.wpnav_speed_m_s if speed_m_s is None else float(speed_m_s),
            wpnav_accel_m_s2=p.wpnav_accel_m_s2 if accel_m_s2 is None else float(accel_m_s2),
            jerk_xy_m_s3=p.jerk_xy_m_s3 if jerk_m_s3 is None else float(jerk_m_s3),
            angle_max_rad=p.angle_max_rad if angle_max_rad is None else float(angle_max_rad))
        self.params = p
        self._kpv = 0.5 * p.jerk_xy_m_s3 / p.wpnav_accel_m_s2
        self._kpa = p.jerk_xy_m_s3 / p.wpnav_accel_m_s2
        self._lean_acc_max = GRAVITY_M_S2 * math.tan(p.angle_max_rad)

    # ------------------------------------------------------------------ targets
    def reset(self, pn: float, pe: float, vn: float, ve: float) -> None:
        """Start from the vehicle's state: desired = measured, target = hold here, loops cleared."""
        self.mode = "pos"
        self.pos_t = [pn, pe]
        self.vel_t = [0.0, 0.0]
        self.acc_t = [0.0, 0.0]
        self.pos_d = [pn, pe]
        self.vel_d = [vn, ve]
        self.acc_d = [0.0, 0.0]
        self._integ = [0.0, 0.0]
        self._err_f = [0.0, 0.0]
        self._derr_f = [0.0, 0.0]
        self._err_prev: list[float] | None = None
        self._ang = [0.0, 0.0]
        self._ang_rate = [0.0, 0.0]
        self._clock = 0.0
        self._history: deque = deque()
        self._v_lp = [vn, ve]  # the EKF-lag model's low-passed velocity
        self._yaw: float | None = None  # the heading the shaped lean was last expressed at

    def reset_desired(self, pn: float, pe: float, vn: float, ve: float) -> None:
        """Restart the shaped path and the loops from the vehicle's state; keep the target."""
        mode, pos_t, vel_t, acc_t = self.mode, list(self.pos_t), list(self.vel_t), list(self.acc_t)
        self.reset(pn, pe, vn, ve)
        self.mode, self.pos_t, self.vel_t, self.acc_t = mode, pos_t, vel_t, acc_t

    def set_position(self, pn: float, pe: float, vn: float, ve: float, an: float, ae: float) -> None:
        """A position target with velocity and acceleration feed-forward (0 when the message omits them)."""
        self.mode = "pos"
        self.pos_t = [pn, pe]
        self.vel_t = [vn, ve]
        self.acc_t = [an, ae]

    def set_velocity(self, vn: float, ve: float, an: float, ae: float) -> None:
        """A velocity target (with acceleration feed-forward)."""
        self.mode = "vel"
        self.vel_t = [vn, ve]
        self.acc_t = [an, ae]

    def stop(self) -> None:
        """GUID_TIMEOUT (or a hold): zero the velocity and acceleration targets.

        A position target stays where it had been carried to; a velocity target becomes "stop".
        """
        self.vel_t = [0.0, 0.0]
        self.acc_t = [0.0, 0.0]

    def track_heading(self) -> float | None:
        """WP_YAW_BEHAVIOR = 2's heading [rad]: along the desired velocity once it exceeds 5 % of
        WPNAV_SPEED (AC_PosControl::calculate_yaw_and_rate_yaw), None below (hold the heading)."""
        vx, vy = self.vel_d
        if math.hypot(vx, vy) <= 0.05 * self.params.wpnav_speed_m_s:
            return None
        return math.atan2(vy, vx)

    def _turn_with_heading(self, yaw_rad: float) -> None:
        """The heading moved: the shaped lean rate, a body-frame rate, turns with it; the lean (the
        thrust vector) does not (module docstring, 4)."""
        if self._yaw is not None:
            d = math.remainder(yaw_rad - self._yaw, 2.0 * math.pi)
            if d != 0.0:
                c, s = math.cos(d), math.sin(d)
                r = self._ang_rate
                self._ang_rate = [c * r[0] - s * r[1], s * r[0] + c * r[1]]
        self._yaw = yaw_rad

    # ------------------------------------------------------------------ loop
    def _shape(self, dt: float) -> None:
        p = self.params
        vmax, amax, jmax = p.wpnav_speed_m_s, p.wpnav_accel_m_s2, p.jerk_xy_m_s3
        vdx, vdy = self.vel_d
        if self.mode == "pos":
            ex, ey = self.pos_t[0] - self.pos_d[0], self.pos_t[1] - self.pos_d[1]
            vx, vy = _sqrt_vec(ex, ey, self._kpv, 0.5 * amax, dt)
            vx, vy = _limit(vx, vy, vmax)
            vx, vy = _limit(vx + self.vel_t[0], vy + self.vel_t[1], vmax)
        else:
            vx, vy = self.vel_t
        # shape_vel_accel_xy: square-root controller on the velocity error, then jerk-limited.
        ax, ay = _sqrt_vec(vx - vdx, vy - vdy, self._kpa, jmax, dt)
        ax, ay = _limit_accel_corner(vx, vy, ax, ay, amax)
        ax, ay = ax + self.acc_t[0], ay + self.acc_t[1]
        if self.mode == "pos":
            ax, ay = _limit(ax, ay, amax)
        dx, dy = _limit(ax - self.acc_d[0], ay - self.acc_d[1], jmax * dt)
        self.acc_d[0] += dx
        self.acc_d[1] += dy

    def update(self, dt: float, pn: float, pe: float, vn: float, ve: float,
               yaw_rad: float | None = None) -> tuple[float, float]:
        """One controller step of ``dt`` [s] from the measured position [m] and velocity [m/s] N, E
        and the attitude target's heading [rad] (None: shaped North and East, as without a heading)."""
        if dt <= 0.0:
            return self._lean_acc()
        if yaw_rad is not None:
            self._turn_with_heading(yaw_rad)
        p = self.params
        h2 = 0.5 * dt * dt
        # The estimate the loops see: the state ``estimate_delay_s`` ago.
        self._clock += dt
        hist = self._history
        hist.append((self._clock, pn, pe, vn, ve))
        while len(hist) > 1 and hist[1][0] <= self._clock - p.estimate_delay_s + 1e-9:
            hist.popleft()
        _, pn, pe, vn, ve = hist[0]
        # 0. The EKF's lag behind the motion (module docstring).
        k = p.ekf_lag_s
        if k > 0.0:
            lp = self._v_lp
            a = min(dt / p.ekf_lag_tau_s, 1.0)
            lp[0] += (vn - lp[0]) * a
            lp[1] += (ve - lp[1]) * a
            kt = k / p.ekf_lag_tau_s
            pn, pe = pn - k * lp[0], pe - k * lp[1]
            vn, ve = vn - kt * (vn - lp[0]), ve - kt * (ve - lp[1])
        bp, bv = p.ekf_pos_bias_ne_m, p.ekf_vel_bias_ne_m_s
        pn, pe, vn, ve = pn + bp[0], pe + bp[1], vn + bv[0], ve + bv[1]
        # 1. The guided target moves on (ModeGuided passes it by reference to the controller).
        if self.mode == "pos":
            for i in range(2):
                self.pos_t[i] += self.vel_t[i] * dt + self.acc_t[i] * h2
        for i in range(2):
            self.vel_t[i] += self.acc_t[i] * dt
        # 2. The desired state moves on, then its acceleration is shaped toward the target.
        for i in range(2):
            self.pos_d[i] += self.vel_d[i] * dt + self.acc_d[i] * h2
            self.vel_d[i] += self.acc_d[i] * dt
        self._shape(dt)
        # 3. Position P (square-root limited) + desired velocity -> velocity PID + desired acceleration.
        cx, cy = _sqrt_vec(self.pos_d[0] - pn, self.pos_d[1] - pe, p.pos_p_1_s, p.wpnav_accel_m_s2, dt)
        vt = (cx + self.vel_d[0], cy + self.vel_d[1])
        a_e = 1.0 - math.exp(-2.0 * math.pi * p.vel_err_filter_hz * dt)
        a_d = 1.0 - math.exp(-2.0 * math.pi * p.vel_d_filter_hz * dt)
        err = (vt[0] - vn, vt[1] - ve)
        if self._err_prev is None:
            self._err_f = list(err)
        prev = list(self._err_f)
        out = [0.0, 0.0]
        for i in range(2):
            self._err_f[i] += a_e * (err[i] - self._err_f[i])
            deriv = (self._err_f[i] - prev[i]) / dt if self._err_prev is not None else 0.0
            self._derr_f[i] += a_d * (deriv - self._derr_f[i])
        self._err_prev = prev
        ix = self._integ[0] + p.vel_i_1_s2 * self._err_f[0] * dt
        iy = self._integ[1] + p.vel_i_1_s2 * self._err_f[1] * dt
        ix, iy = _limit(ix, iy, p.vel_imax_m_s2)
        for i in range(2):
            out[i] = p.vel_p_1_s * self._err_f[i] + p.vel_d * self._derr_f[i] + self.acc_d[i]
        ox, oy = out[0] + ix, out[1] + iy
        # Lean-angle limit; the integrator does not wind up while limited.
        if math.hypot(ox, oy) > self._lean_acc_max:
            ox, oy = _limit(ox, oy, self._lean_acc_max)
        else:
            self._integ = [ix, iy]
        # 4. Attitude input shaping of the lean angles (per axis; the rate is fed forward in _lean_acc).
        tc = max(p.input_tc_s, 0.01)
        acc_lim = p.ang_accel_max_rad_s2
        for i, a in enumerate((ox, oy)):
            target = math.atan(a / GRAVITY_M_S2)
            want = sqrt_controller(target - self._ang[i], 1.0 / tc, acc_lim, dt)
            step = acc_lim * dt
            self._ang_rate[i] += min(max(want - self._ang_rate[i], -step), step)
            self._ang[i] += self._ang_rate[i] * dt
        return self._lean_acc()

    def _lean_acc(self) -> tuple[float, float]:
        ang, rate = self._ang, self._ang_rate
        lead = 1.0 / self.params.attitude_p_1_s if self.params.rate_ff_enab else 0.0
        return GRAVITY_M_S2 * math.tan(ang[0] + lead * rate[0]), GRAVITY_M_S2 * math.tan(ang[1] + lead * rate[1])
