"""The simulated vehicle others build on: quadrotor + cascaded controller + wind (DESIGN.md §6).

Local frame NED with the origin at home, like a real autopilot's LOCAL_POSITION_NED; the
ground is the plane ``z = 0`` (``z <= 0`` is at or above it). Time is an argument: the
vehicle integrates up to the time it is given at a fixed physics step and never reads a clock.

Taking off is a setpoint above the ground while armed; landing is a descending velocity
setpoint until ground contact (``VehicleTruth.on_ground``); a disarmed vehicle's rotors stop
(on the ground it rests, in the air it falls).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

import dataclasses

from sitl_mock.controller import CascadedController
from sitl_mock.estimate import EstimateError, EstimatePreset, StateEstimator, estimate_preset
from sitl_mock.params import (ARDUCOPTER_GUIDED, ARDUCOPTER_STOCK_GAINS, PX4_STOCK_GAINS, TUNINGS, GuidedParams,
                              QuadParams)
from sitl_mock.quadrotor import QuadrotorBody

_NAN3 = (math.nan, math.nan, math.nan)


GUIDED_STOP = "guided-stop"
"""Setpoint marker for :meth:`VehicleSim.set_setpoint`: ArduCopter's GUID_TIMEOUT (velocity and
acceleration targets zeroed, the position target kept; the stiff cascade brakes and holds)."""


class VehicleSimError(ValueError):
    """Bad input to the simulated vehicle (time going backwards, malformed setpoint, ...)."""


def _vec3_or_none(name: str, value) -> np.ndarray | None:
    if value is None:
        return None
    arr = np.array(value, dtype=float).reshape(-1)
    if arr.shape != (3,):
        raise VehicleSimError(f"LocalSetpoint.{name} must have 3 elements, got shape {np.shape(value)}")
    x, y, z = arr.tolist()  # three floats: math on them is cheaper than a numpy reduction per setpoint
    if math.isinf(x) or math.isinf(y) or math.isinf(z):
        raise VehicleSimError(f"LocalSetpoint.{name} must be finite (NaN marks an absent axis), got {arr}")
    arr.setflags(write=False)
    return arr


@dataclass(frozen=True)
class LocalSetpoint:
    """A SET_POSITION_TARGET_LOCAL_NED-like setpoint; ``None`` (or a NaN element) = not controlled.

    Attributes
    ----------
    position_ned_m : (3,) position [m NED]; velocity then acts as feed-forward.
    velocity_ned_m_s : (3,) velocity [m/s NED].
    accel_ned_m_s2 : (3,) acceleration feed-forward [m/s^2 NED].
    yaw_rad : heading [rad, NED: clockwise from North].
    yaw_rate_rad_s : yaw rate [rad/s]; feed-forward with a yaw, integrated without one.
    """

    position_ned_m: np.ndarray | None = None
    velocity_ned_m_s: np.ndarray | None = None
    accel_ned_m_s2: np.ndarray | None = None
    yaw_rad: float | None = None
    yaw_rate_rad_s: float | None = None

    def __post_init__(self) -> None:
        object.__setattr__(self, "position_ned_m", _vec3_or_none("position_ned_m", self.position_ned_m))
        object.__setattr__(self, "velocity_ned_m_s", _vec3_or_none("velocity_ned_m_s", self.velocity_ned_m_s))
        object.__setattr__(self, "accel_ned_m_s2", _vec3_or_none("accel_ned_m_s2", self.accel_ned_m_s2))
        for name in ("yaw_rad", "yaw_rate_rad_s"):
            value = getattr(self, name)
            if value is not None:
                value = float(value)
                if math.isinf(value):
                    raise VehicleSimError(f"LocalSetpoint.{name} must be finite or None, got {value}")
                object.__setattr__(self, name, value)


@dataclass(frozen=True)
class VehicleTruth:
    """The vehicle's true state at ``t_s`` (NED, body FRD), as a perfect LOCAL_POSITION_NED + ATTITUDE.

    Attributes
    ----------
    t_s : simulated time [s].
    p_ned_m, v_ned_m_s, a_ned_m_s2 : (3,) position [m], velocity [m/s], acceleration [m/s^2].
    q_wxyz : (4,) attitude quaternion, body FRD -> NED.
    roll_rad, pitch_rad, yaw_rad : ZYX Euler angles, as MAVLink ATTITUDE.
    rates_body_rad_s : (3,) body rates (p, q, r) FRD [rad/s].
    on_ground : resting on the ground plane.
    armed : motors armed.
    thrust_ratio : collective thrust over maximum thrust, in [0, 1].
    """

    t_s: float
    p_ned_m: np.ndarray
    v_ned_m_s: np.ndarray
    a_ned_m_s2: np.ndarray
    q_wxyz: np.ndarray
    roll_rad: float
    pitch_rad: float
    yaw_rad: float
    rates_body_rad_s: np.ndarray
    on_ground: bool
    armed: bool
    thrust_ratio: float


class VehicleSim:
    """Quadrotor under its PX4-like controller, integrated at a fixed step in simulated time.

    Parameters
    ----------
    params : vehicle (e.g. ``QUAD_PRESETS["px4"]``); the controller is tuned for the same one.
    seed : seeds the wind gusts.
    wind_ned_m_s : constant wind (3,) [m/s NED]; None = still air.
    physics_dt_s : fixed integration step [s].
    gust_std_m_s : standard deviation of Ornstein-Uhlenbeck gusts per axis [m/s]; 0 = none.
    gust_tau_s : correlation time of the gusts [s].
    controller_params : parameters the controller believes in (default: ``params``), to model a
        vehicle that differs from its tuning (e.g. a heavier payload).
    flavour : ``"px4"`` or ``"ardupilot"``: whose position controller flies the setpoints.
    tuning : ``"stock"`` (each flavour's controller at its upstream defaults: PX4 offboard's
        PositionControl at the MPC_* defaults, ArduCopter GUIDED's shaped controller) or
        ``"stiff"`` (the original stiff PX4-like cascade, for both flavours).
    guided : ArduCopter GUIDED parameters for ``ardupilot``/``stock`` (default: the stock ones).
    estimate : what the controller flies on and :meth:`reported` gives: ``"truth"`` or an
        EKF-like estimate (``sitl_mock.estimate.ESTIMATE_PRESETS`` name, or an ``EstimatePreset``).
    gust_std_z_m_s : vertical gust standard deviation [m/s] (None: ``gust_std_m_s``).
    """

    def __init__(
        self,
        params: QuadParams,
        seed: int = 0,
        wind_ned_m_s=None,
        physics_dt_s: float = 0.002,
        gust_std_m_s: float = 0.0,
        gust_tau_s: float = 2.0,
        controller_params: QuadParams | None = None,
        flavour: str = "px4",
        tuning: str = "stiff",
        guided: GuidedParams | None = None,
        estimate: str | EstimatePreset = "truth",
        gust_std_z_m_s: float | None = None,
    ) -> None:
        if not (math.isfinite(physics_dt_s) and 0.0 < physics_dt_s <= 0.02):
            raise VehicleSimError(f"physics_dt_s must be in (0, 0.02] s, got {physics_dt_s!r}")
        if not (math.isfinite(gust_std_m_s) and gust_std_m_s >= 0.0):
            raise VehicleSimError(f"gust_std_m_s must be >= 0, got {gust_std_m_s!r}")
        if not (math.isfinite(gust_tau_s) and gust_tau_s > 0.0):
            raise VehicleSimError(f"gust_tau_s must be positive, got {gust_tau_s!r}")
        wind = np.zeros(3) if wind_ned_m_s is None else np.asarray(wind_ned_m_s, dtype=float).reshape(-1)
        if wind.shape != (3,) or not np.all(np.isfinite(wind)):
            raise VehicleSimError(f"wind_ned_m_s must be 3 finite numbers, got {wind_ned_m_s!r}")
        if gust_std_z_m_s is not None and not (math.isfinite(gust_std_z_m_s) and gust_std_z_m_s >= 0.0):
            raise VehicleSimError(f"gust_std_z_m_s must be >= 0, got {gust_std_z_m_s!r}")
        try:
            est = estimate if isinstance(estimate, EstimatePreset) else estimate_preset(estimate)
        except EstimateError as exc:
            raise VehicleSimError(str(exc)) from None
        if flavour not in ("px4", "ardupilot"):
            raise VehicleSimError(f"flavour must be px4 or ardupilot, got {flavour!r}")
        if tuning not in TUNINGS:
            raise VehicleSimError(f"tuning must be one of {', '.join(TUNINGS)}, got {tuning!r}")
        self.params = params
        self.flavour = flavour
        self.tuning = tuning
        self._dt = float(physics_dt_s)
        self._wind = tuple(float(w) for w in wind)
        self._gust_std = float(gust_std_m_s)
        g_z = self._gust_std if gust_std_z_m_s is None else float(gust_std_z_m_s)
        self._gust_sigma = (self._gust_std, self._gust_std, g_z)
        self._gust_tau = float(gust_tau_s)
        self._rng = np.random.default_rng(seed)
        self._noise: list = []  # rows of standard normals, drawn in blocks
        self._noise_i = 0
        self._gust = [0.0, 0.0, 0.0]
        self._body = QuadrotorBody(params)
        ctrl_params = controller_params or params
        guided_params = None
        if tuning == "stock" and flavour == "px4":
            ctrl_params = dataclasses.replace(ctrl_params, gains=PX4_STOCK_GAINS)
        elif tuning == "stock":
            ctrl_params = dataclasses.replace(ctrl_params, gains=ARDUCOPTER_STOCK_GAINS)
            guided_params = guided or ARDUCOPTER_GUIDED
        self._ctrl = CascadedController(ctrl_params, guided=guided_params)
        self.estimate = est
        # Its own stream: the estimate's noise does not move the gusts' (and vice versa).
        self._est: StateEstimator | None = None
        if not est.is_truth:
            self._est = StateEstimator(est, seed=int(np.random.SeedSequence([seed, 11]).generate_state(1)[0]))
        self._ctrl.estimator = self._est
        self._armed = False
        self._t = 0.0
        self._steps = 0  # physics steps and resets so far: what `truth` is cached against
        self._truth: tuple[tuple, VehicleTruth] | None = None
        self._reported: tuple[VehicleTruth, VehicleTruth] | None = None  # (the truth it was made from, it)
        self._ctrl.reset(self._body)
        # A contact model (sitl_mock.docking.RoofContact) stepped after every physics step; its
        # ``attached`` counts as on the ground for the land detector.
        self.contact = None

    # ----------------------------------------------------------------- state changes
    def reset(self, t_s: float, p_ned_m, yaw_rad: float = 0.0, airborne: bool = False) -> None:
        """Place the vehicle at rest at ``t_s``: on the ground disarmed, or hovering armed (``airborne``).

        ``p_ned_m`` (3,) [m NED]; on the ground its z must be 0, airborne it must be above (< 0).
        """
        p = np.asarray(p_ned_m, dtype=float).reshape(-1)
        if p.shape != (3,) or not np.all(np.isfinite(p)):
            raise VehicleSimError(f"p_ned_m must be 3 finite numbers, got {p_ned_m!r}")
        if not (math.isfinite(t_s) and math.isfinite(yaw_rad)):
            raise VehicleSimError(f"t_s and yaw_rad must be finite, got {t_s!r}, {yaw_rad!r}")
        if airborne and p[2] >= 0.0:
            raise VehicleSimError(f"airborne reset needs a position above the ground (z < 0 NED), got z = {p[2]}")
        if not airborne and p[2] != 0.0:
            raise VehicleSimError(f"a reset on the ground needs z = 0 (NED), got z = {p[2]}; use airborne=True")
        rotor = self.params.hover_thrust_n / 4.0 if airborne else 0.0
        self._body.place(p[0], p[1], p[2], yaw_rad, rotor)
        self._steps += 1
        self._armed = bool(airborne)
        self._gust = [0.0, 0.0, 0.0]
        self._t = float(t_s)
        if self._est is not None:
            self._est.reset(self._t, p, (0.0, 0.0, 0.0))
        self._ctrl.reset(self._body)

    def set_limits(self, **limits: float) -> None:
        """The autopilot's horizontal limits (SI: ``speed_xy_m_s``, ``tilt_rad``, ``accel_xy_m_s2``,
        ``jerk_xy_m_s3``) for its controller (`sitl_mock.controller.CascadedController.set_limits`)."""
        self._ctrl.set_limits(**limits)

    def arm(self) -> None:
        """Arm the motors and fly the current setpoint (after a reset: hold; on the ground: idle)."""
        if not self._armed:
            self._armed = True
            self._ctrl.rearm(self._body)

    def disarm(self) -> None:
        """Stop the motors (a vehicle in the air falls)."""
        self._armed = False

    def set_setpoint(self, sp: LocalSetpoint | None) -> None:
        """Track ``sp`` from now on; ``None`` brakes to a stop and holds that position; ``GUIDED_STOP``
        zeroes the velocity and acceleration targets (GUID_TIMEOUT)."""
        body = self._body
        if sp is None:
            self._ctrl.hold(body)
            return
        if sp is GUIDED_STOP:
            self._ctrl.stop_target(body)
            return
        if not isinstance(sp, LocalSetpoint):
            raise VehicleSimError(f"set_setpoint takes a LocalSetpoint or None, got {type(sp).__name__}")
        pos = _NAN3 if sp.position_ned_m is None else tuple(sp.position_ned_m.tolist())
        vel = _NAN3 if sp.velocity_ned_m_s is None else tuple(sp.velocity_ned_m_s.tolist())
        acc = _NAN3 if sp.accel_ned_m_s2 is None else tuple(sp.accel_ned_m_s2.tolist())
        yaw = math.nan if sp.yaw_rad is None else sp.yaw_rad
        yaw_rate = math.nan if sp.yaw_rate_rad_s is None else sp.yaw_rate_rad_s
        self._ctrl.set_target(body, pos, vel, acc, yaw, yaw_rate)

    # ----------------------------------------------------------------- time
    @property
    def t_s(self) -> float:
        """Current simulated time [s]."""
        return self._t

    @property
    def armed(self) -> bool:
        return self._armed

    @property
    def on_ground(self) -> bool:
        return self._body.on_ground

    def advance(self, t_s: float) -> None:
        """Integrate from the current time up to ``t_s`` [s] at ``physics_dt_s`` (last step shortened)."""
        if not math.isfinite(t_s) or t_s < self._t - 1e-9:
            raise VehicleSimError(f"advance to t = {t_s!r} s: must be finite and not before now ({self._t} s)")
        dt = self._dt
        body, ctrl, armed = self._body, self._ctrl, self._armed
        wn, we, wd = self._wind
        gusts = self._gust_std > 0.0 or self._gust_sigma[2] > 0.0
        est = self._est
        t = self._t
        while True:
            rem = t_s - t
            if rem <= 1e-9:
                break
            h = dt if rem >= dt * (1.0 - 1e-6) else rem
            if gusts:
                gn, ge, gd = self._gust_step(h)
                f_cmd = ctrl.update(body, h, armed)
                body.step(h, f_cmd, wn + gn, we + ge, wd + gd)
            else:
                f_cmd = ctrl.update(body, h, armed)
                body.step(h, f_cmd, wn, we, wd)
            t += h
            self._steps += 1
            if self.contact is not None:
                # Before the estimate sees the step: resting on the roof, quadrotor.step puts the body
                # on the ground plane and the contact model puts it back (issue 12: the stock world's
                # estimate read ground level under a quad sitting on the roof, and it never disarmed).
                self.contact.step(t, body)
            if est is not None:
                est.update(h, (body.px, body.py, body.pz), (body.vx, body.vy, body.vz))
        self._t = max(t_s, self._t)

    def _gust_step(self, h: float) -> list[float]:
        if self._noise_i >= len(self._noise):
            # Draw noise in blocks: one generator call per 2048 steps, not per step.
            self._noise = self._rng.standard_normal((2048, 3)).tolist()  # floats: one conversion per block
            self._noise_i = 0
        n = self._noise[self._noise_i]
        self._noise_i += 1
        a = h / self._gust_tau
        k = math.sqrt(2.0 * a)
        g, sig = self._gust, self._gust_sigma
        for i in range(3):
            g[i] += -a * g[i] + sig[i] * k * n[i]
        return g

    # ----------------------------------------------------------------- output
    def reported(self) -> VehicleTruth:
        """What the autopilot believes and reports: :meth:`truth` with the estimate's position
        and velocity (the same object as ``truth()`` when the estimate is the truth)."""
        tr = self.truth()
        if self._est is None:
            return tr
        # Cached with the truth (the estimate moves only with the physics steps and resets).
        if self._reported is not None and self._reported[0] is tr:
            return self._reported[1]
        pv = np.array(self._est.p_v)
        pv.setflags(write=False)
        p, v = pv[:3], pv[3:]
        # The constructor, not dataclasses.replace (which re-reads every field by name): once per tick.
        rep = VehicleTruth(tr.t_s, p, v, tr.a_ned_m_s2, tr.q_wxyz, tr.roll_rad, tr.pitch_rad, tr.yaw_rad,
                           tr.rates_body_rad_s, tr.on_ground, tr.armed, tr.thrust_ratio)
        self._reported = (tr, rep)
        return rep

    def truth(self) -> VehicleTruth:
        """The true state now (read-only arrays).

        Kept until the next physics step or reset: the autopilot, the telemetry, the truth
        recorder and the companion's in-process port all ask at the same instant (3-4 calls a
        tick; building it was a tenth of the MAVLink lock-step's mock time).
        """
        key = (self._steps, self._t, self._armed, self.contact is not None and self.contact.attached)
        if self._truth is not None and self._truth[0] == key:
            return self._truth[1]
        tr = self._build_truth()
        self._truth = (key, tr)
        return tr

    def _build_truth(self) -> VehicleTruth:
        b = self._body
        qw, qx, qy, qz = b.qw, b.qx, b.qy, b.qz
        roll = math.atan2(2.0 * (qw * qx + qy * qz), 1.0 - 2.0 * (qx * qx + qy * qy))
        pitch = math.asin(min(max(2.0 * (qw * qy - qz * qx), -1.0), 1.0))
        yaw = math.atan2(2.0 * (qw * qz + qx * qy), 1.0 - 2.0 * (qy * qy + qz * qz))
        # One read-only array, the vectors are views of it (read-only too): built every tick.
        a = np.array([b.px, b.py, b.pz, b.vx, b.vy, b.vz, b.ax, b.ay, b.az, qw, qx, qy, qz, b.wx, b.wy, b.wz])
        a.setflags(write=False)
        return VehicleTruth(
            t_s=self._t,
            p_ned_m=a[0:3],
            v_ned_m_s=a[3:6],
            a_ned_m_s2=a[6:9],
            q_wxyz=a[9:13],
            roll_rad=roll,
            pitch_rad=pitch,
            yaw_rad=yaw,
            rates_body_rad_s=a[13:16],
            on_ground=b.on_ground or (self.contact is not None and self.contact.attached),
            armed=self._armed,
            thrust_ratio=b.thrust_n() / self.params.max_thrust_n,
        )
