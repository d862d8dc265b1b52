"""Physical and controller parameters of the simulated quadrotors (DESIGN.md §6).

The simulator's model is deliberately *not* the planner's LTI model: a rigid body with four
lagged, saturating motors in an X layout, linear drag and a PX4-like cascaded controller.
Numbers are plausible values for the two classes of vehicle, not identified from a real one;
each preset's docstring says where its numbers come from.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field

GRAVITY_M_S2 = 9.80665


class QuadParamsError(ValueError):
    """A quadrotor parameter set that cannot describe a flyable vehicle."""


@dataclass(frozen=True)
class ControllerGains:
    """Gains of the PX4-like cascade (names follow PX4's MPC_* / MC_* parameters).

    Position P [1/s] -> velocity PID [1/s, 1/s^2, -] -> acceleration -> thrust vector and
    attitude -> attitude P [1/s] -> body-rate P [1/s]. The ``*_xy`` gains act on North and East,
    ``*_z`` on Down. The defaults are stiffer than PX4's stock gains (MPC_XY_P 0.95,
    MPC_XY_VEL_P_ACC 1.8): the brief asks for centimetre tracking of a feed-forward trajectory,
    which a well-tuned PX4 vehicle achieves.
    """

    pos_p_xy_1_s: float = 2.0
    pos_p_z_1_s: float = 2.0
    vel_p_xy_1_s: float = 5.0
    vel_i_xy_1_s2: float = 3.0
    vel_d_xy: float = 0.05
    vel_p_z_1_s: float = 6.0
    vel_i_z_1_s2: float = 3.0
    vel_d_z: float = 0.0
    vel_i_limit_m_s2: float = 3.0
    att_p_rp_1_s: float = 12.0
    att_p_yaw_1_s: float = 3.0
    rate_p_rp_1_s: float = 40.0
    rate_p_yaw_1_s: float = 15.0
    # Period of the position/velocity loop: PX4 runs it at the estimator rate (~100 Hz); the
    # attitude and rate loops run at every physics step.
    outer_period_s: float = 0.01
    # Cap the position loop's velocity at sqrt(2 a e) far from the setpoint (the stiff preset's
    # stand-in for a trajectory generator). PX4 offboard has none: ``stock`` turns it off.
    cap_far_speed: bool = True


PX4_STOCK_GAINS = ControllerGains(
    # PX4 v1.14-1.15 mc_pos_control / mc_att_control defaults (docs/sitl_mock.md cites them):
    # MPC_XY_P 0.95, MPC_Z_P 1.0, MPC_XY_VEL_P_ACC 1.8, MPC_XY_VEL_I_ACC 0.4, MPC_XY_VEL_D_ACC 0.2,
    # MPC_Z_VEL_P_ACC 4.0, MPC_Z_VEL_I_ACC 2.0, MPC_Z_VEL_D_ACC 0.0, MC_ROLL_P/MC_PITCH_P 6.5,
    # MC_YAW_P 2.8. The body-rate loop is the mock's own (PX4's MC_*RATE_* are normalised torques).
    pos_p_xy_1_s=0.95,
    pos_p_z_1_s=1.0,
    vel_p_xy_1_s=1.8,
    vel_i_xy_1_s2=0.4,
    vel_d_xy=0.2,
    vel_p_z_1_s=4.0,
    vel_i_z_1_s2=2.0,
    vel_d_z=0.0,
    att_p_rp_1_s=6.5,
    att_p_yaw_1_s=2.8,
    cap_far_speed=False,
)
"""PX4 offboard at stock tuning: setpoints go straight to PositionControl (no trajectory smoothing)."""


@dataclass(frozen=True)
class GuidedParams:
    """ArduCopter GUIDED's horizontal position controller at its stock parameters (SI units).

    Defaults are the values read back from ArduCopter SITL V4.7.0-dev (``reference/arducopter``):
    WPNAV_SPEED 1000 cm/s, WPNAV_ACCEL 250 cm/s^2, PSC_JERK_XY 5 m/s^3, PSC_POSXY_P 1.0,
    PSC_VELXY_P/I/D 2.0/1.0/0.25, PSC_VELXY_IMAX 1000 cm/s^2, PSC_VELXY_FLTE/FLTD 5/5 Hz,
    ANGLE_MAX 3000 cdeg, ATC_INPUT_TC 0.15 s, ATC_ACCEL_R/P_MAX 110000 cdeg/s^2.
    """

    wpnav_speed_m_s: float = 10.0
    wpnav_accel_m_s2: float = 2.5
    jerk_xy_m_s3: float = 5.0
    pos_p_1_s: float = 1.0
    vel_p_1_s: float = 2.0
    vel_i_1_s2: float = 1.0
    vel_d: float = 0.25
    vel_imax_m_s2: float = 10.0
    vel_err_filter_hz: float = 5.0
    vel_d_filter_hz: float = 5.0
    angle_max_rad: float = math.radians(30.0)
    input_tc_s: float = 0.15
    ang_accel_max_rad_s2: float = math.radians(1100.0)
    # ATC_RATE_FF_ENAB = 1: the shaped angular rate goes to the rate loop as a feed-forward. The
    # mock's attitude loop is a P loop of gain ``attitude_p_1_s`` (ARDUCOPTER_STOCK_GAINS), for
    # which a rate feed-forward is the same as leading the lean target by rate / P.
    rate_ff_enab: bool = True
    attitude_p_1_s: float = 20.0
    # The heading (sitl_mock.guided, item 4): with a message that ignores yaw and yaw rate,
    # WP_YAW_BEHAVIOR = 2 (stock) turns the nose along the desired velocity once it exceeds 5 % of
    # WPNAV_SPEED (AC_PosControl::calculate_yaw_and_rate_yaw), at most ATC_SLEW_YAW 6000 cdeg/s;
    # the shaped lean rate, a body-frame rate in AC_AttitudeControl, turns with the heading.
    yaw_follows_track: bool = True
    yaw_slew_rad_s: float = math.radians(60.0)
    # An EKF lag on what the loops see (sitl_mock.guided, item 0): the estimate trails the truth
    # during motion by ``ekf_lag_s`` times the velocity low-passed at ``ekf_lag_tau_s``. Off (0) by
    # default, where the world's estimate (sitl_mock.estimate) is what the loops fly on;
    # ARDUCOPTER_SITL_GUIDED sets ArduCopter SITL's. An extra pure delay: ``estimate_delay_s`` (0).
    ekf_lag_s: float = 0.0
    ekf_lag_tau_s: float = 1.0
    estimate_delay_s: float = 0.0
    # A constant error of that estimate, North/East (sitl_mock.guided, item 0): position [m] and
    # velocity [m/s] as read minus the truth. (0, 0) by default; the reference replay flies the one
    # ArduCopter SITL's EKF showed in the hovers of the recorded flight (tests/mock_reference.py).
    ekf_pos_bias_ne_m: tuple[float, float] = (0.0, 0.0)
    ekf_vel_bias_ne_m_s: tuple[float, float] = (0.0, 0.0)

    def __post_init__(self) -> None:
        for name in ("wpnav_speed_m_s", "wpnav_accel_m_s2", "jerk_xy_m_s3", "pos_p_1_s", "vel_p_1_s",
                     "vel_err_filter_hz", "vel_d_filter_hz", "input_tc_s", "ang_accel_max_rad_s2", "attitude_p_1_s",
                     "ekf_lag_tau_s", "yaw_slew_rad_s"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0.0):
                raise QuadParamsError(f"GuidedParams.{name} must be a positive number, got {value!r}")
        for name in ("vel_i_1_s2", "vel_d", "vel_imax_m_s2", "estimate_delay_s", "ekf_lag_s"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0.0):
                raise QuadParamsError(f"GuidedParams.{name} must be >= 0, got {value!r}")
        for name in ("ekf_pos_bias_ne_m", "ekf_vel_bias_ne_m_s"):
            value = getattr(self, name)
            if len(value) != 2 or not all(math.isfinite(x) for x in value):
                raise QuadParamsError(f"GuidedParams.{name} must be 2 finite numbers (North, East), got {value!r}")
        if not (0.0 < self.angle_max_rad < math.pi / 2.0):
            raise QuadParamsError(f"GuidedParams.angle_max_rad must be in (0, pi/2), got {self.angle_max_rad!r}")


ARDUCOPTER_GUIDED = GuidedParams()
"""ArduCopter 4.7 GUIDED at the stock copter parameters."""

ARDUCOPTER_SITL_GUIDED = dataclasses.replace(ARDUCOPTER_GUIDED, ekf_lag_s=0.034, ekf_lag_tau_s=1.0)
"""The same, flying on ArduCopter SITL's EKF output (the reference recordings' estimate, with the truth
as the vehicle's own estimate): LOCAL_POSITION_NED trails the truth by 0.034 s x the velocity
low-passed at 1.0 s, the least-squares fit of (EKF - truth) over the 16 reference cases (RMS 7 mm; the
best pure delay, 26 ms, fits 14 mm)."""

# The ArduCopter stock tuning flies z with the mock's cascade at PSC_POSZ_P 1.0, PSC_VELZ_P 5.0; its
# attitude P is the one GuidedParams.attitude_p_1_s leads the lean target for (rate feed-forward).
ARDUCOPTER_STOCK_GAINS = ControllerGains(pos_p_z_1_s=1.0, vel_p_z_1_s=5.0, vel_i_z_1_s2=2.0,
                                         att_p_rp_1_s=ARDUCOPTER_GUIDED.attitude_p_1_s, rate_p_rp_1_s=60.0)

TUNINGS = ("stock", "stiff")
"""``stock``: each flavour's position controller at its upstream defaults (PX4 offboard's
PositionControl; ArduCopter GUIDED's shaped controller). ``stiff``: the mock's original stiff
PX4-like cascade for both flavours (centimetre tracking of any feed-forward)."""


@dataclass(frozen=True)
class QuadParams:
    """A multirotor in an X layout (body FRD, motors at +-45 deg, arm length to each motor).

    Attributes
    ----------
    mass_kg : total mass.
    inertia_kg_m2 : diagonal of the inertia tensor (Ixx, Iyy, Izz) about the body FRD axes.
    arm_length_m : centre-to-motor distance.
    max_thrust_ratio : total maximum thrust over weight (thrust-to-weight ratio).
    min_thrust_ratio : the controller's lowest collective thrust in flight, as a fraction of
        the maximum (PX4 MPC_THR_MIN); motors themselves can go to zero when disarmed.
    yaw_moment_m : yaw torque per newton of rotor thrust (rotor drag-torque / thrust ratio).
    max_tilt_rad : tilt limit of the thrust vector (PX4 MPC_TILTMAX_AIR).
    motor_tau_s : first-order time constant of each rotor's thrust.
    drag_coeff_n_s_m : linear drag force per m/s of air-relative velocity (all axes).
    drag_quad_n_s2_m2 : quadratic drag force per (m/s)^2 of air-relative speed, along the
        air-relative velocity (0: linear drag only).
    max_vel_xy_m_s, max_vel_z_m_s : velocity-setpoint limits of the controller.
    max_rate_rp_rad_s, max_rate_yaw_rad_s : body-rate setpoint limits.
    gains : the cascaded controller's gains.
    """

    mass_kg: float
    inertia_kg_m2: tuple[float, float, float]
    arm_length_m: float
    max_thrust_ratio: float
    max_tilt_rad: float
    motor_tau_s: float
    drag_coeff_n_s_m: float
    max_vel_xy_m_s: float
    max_vel_z_m_s: float
    min_thrust_ratio: float = 0.08
    drag_quad_n_s2_m2: float = 0.0
    yaw_moment_m: float = 0.016
    max_rate_rp_rad_s: float = math.radians(220.0)
    max_rate_yaw_rad_s: float = math.radians(200.0)
    gains: ControllerGains = field(default_factory=ControllerGains)

    def __post_init__(self) -> None:
        positive = {
            "mass_kg": self.mass_kg,
            "arm_length_m": self.arm_length_m,
            "motor_tau_s": self.motor_tau_s,
            "max_vel_xy_m_s": self.max_vel_xy_m_s,
            "max_vel_z_m_s": self.max_vel_z_m_s,
            "yaw_moment_m": self.yaw_moment_m,
            "max_rate_rp_rad_s": self.max_rate_rp_rad_s,
            "max_rate_yaw_rad_s": self.max_rate_yaw_rad_s,
        }
        for name, value in positive.items():
            if not (math.isfinite(value) and value > 0.0):
                raise QuadParamsError(f"QuadParams.{name} must be a positive number, got {value!r}")
        if len(self.inertia_kg_m2) != 3 or not all(math.isfinite(i) and i > 0.0 for i in self.inertia_kg_m2):
            raise QuadParamsError(f"QuadParams.inertia_kg_m2 must be 3 positive numbers, got {self.inertia_kg_m2!r}")
        if not (math.isfinite(self.max_thrust_ratio) and self.max_thrust_ratio > 1.0):
            raise QuadParamsError(f"QuadParams.max_thrust_ratio must exceed 1 to hover, got {self.max_thrust_ratio!r}")
        if not (0.0 <= self.min_thrust_ratio < 1.0 / self.max_thrust_ratio):
            raise QuadParamsError(
                f"QuadParams.min_thrust_ratio must be in [0, 1/max_thrust_ratio), got {self.min_thrust_ratio!r}"
            )
        if not (0.0 < self.max_tilt_rad < math.pi / 2.0):
            raise QuadParamsError(f"QuadParams.max_tilt_rad must be in (0, pi/2), got {self.max_tilt_rad!r}")
        if not (math.isfinite(self.drag_coeff_n_s_m) and self.drag_coeff_n_s_m >= 0.0):
            raise QuadParamsError(f"QuadParams.drag_coeff_n_s_m must be >= 0, got {self.drag_coeff_n_s_m!r}")
        if not (math.isfinite(self.drag_quad_n_s2_m2) and self.drag_quad_n_s2_m2 >= 0.0):
            raise QuadParamsError(f"QuadParams.drag_quad_n_s2_m2 must be >= 0, got {self.drag_quad_n_s2_m2!r}")

    @property
    def hover_thrust_n(self) -> float:
        """Thrust that balances gravity [N]."""
        return self.mass_kg * GRAVITY_M_S2

    @property
    def max_thrust_n(self) -> float:
        """Total maximum thrust of the four rotors [N]."""
        return self.max_thrust_ratio * self.mass_kg * GRAVITY_M_S2


PX4_QUAD = QuadParams(
    mass_kg=1.5,
    # The 3DR Iris model of PX4's Gazebo SITL: 1.5 kg, Ixx = Iyy = 0.029125, Izz = 0.055225 kg m^2,
    # arm ~0.25 m. Thrust-to-weight 2 (PX4's default hover thrust MPC_THR_HOVER = 0.5).
    inertia_kg_m2=(0.029125, 0.029125, 0.055225),
    arm_length_m=0.25,
    max_thrust_ratio=2.0,
    # PX4 MPC_TILTMAX_AIR default 45 deg; velocity limits MPC_XY_VEL_MAX 12 m/s, MPC_Z_VEL_MAX_UP 3 m/s.
    max_tilt_rad=math.radians(45.0),
    # Brushless motors with 10-inch props spin up in a few tens of ms.
    motor_tau_s=0.02,
    # Assumed rotor-induced drag: 0.1 m/s^2 of deceleration per m/s of airspeed.
    drag_coeff_n_s_m=0.15,
    max_vel_xy_m_s=12.0,
    max_vel_z_m_s=3.0,
    yaw_moment_m=0.016,
)
"""A ~1.5 kg PX4-class quadrotor (Iris-like)."""

CRAZYFLIE_QUAD = QuadParams(
    mass_kg=0.030,
    # Crazyflie 2.x with a battery and a marker deck (~30 g); inertia from Förster's system
    # identification of the Crazyflie 2.0 (Ixx = Iyy = 1.66e-5, Izz = 2.93e-5 kg m^2), arm 46 mm.
    inertia_kg_m2=(1.66e-5, 1.66e-5, 2.93e-5),
    arm_length_m=0.046,
    # Four ~0.15 N rotors: thrust-to-weight ~2.
    max_thrust_ratio=2.0,
    max_tilt_rad=math.radians(35.0),
    # Small brushed motors and props react faster than the big brushless ones.
    motor_tau_s=0.015,
    # Rotor drag ~ 4 * 9.2e-7 kg/rad * 2100 rad/s (Förster's k_D at hover speed) ~ 0.008 N s/m;
    # rounded down to 0.006 (0.2 m/s^2 per m/s: small vehicles have relatively more drag).
    drag_coeff_n_s_m=0.006,
    max_vel_xy_m_s=3.0,
    max_vel_z_m_s=1.5,
    yaw_moment_m=0.006,
    max_rate_yaw_rad_s=math.radians(120.0),
    # Its faster motors carry stiffer outer loops; the larger integrator absorbs its
    # relatively larger drag (tested: the 1 m/s circle within 1 cm).
    gains=ControllerGains(pos_p_xy_1_s=2.5, vel_p_xy_1_s=7.0, vel_i_xy_1_s2=6.0),
)
"""A ~30 g Crazyflie-class quadrotor."""

ARDUCOPTER_SITL_QUAD = dataclasses.replace(
    PX4_QUAD,
    # ArduCopter SITL's default copter flies with more drag than the Iris preset: its cruise tilt in
    # the reference (reference/arducopter, cases 06, 09, 07) is 1.5 deg at 1 m/s, 3.5 deg at 2 m/s,
    # 6.0 deg at 3 m/s, i.e. a drag deceleration of 0.26 / 0.60 / 1.03 m/s^2, which a linear
    # plus quadratic law fits exactly: 0.214 v + 0.043 v^2 [m/s^2] (at 1.5 kg: 0.32 N s/m and
    # 0.065 N s^2/m^2). The quadratic part matters for the 10 m step (3.8 m/s peak).
    drag_coeff_n_s_m=0.32,
    drag_quad_n_s2_m2=0.065,
)
"""The Iris-like quad with ArduCopter SITL's drag (the reference tests fly it)."""

QUAD_PRESETS: dict[str, QuadParams] = {"px4": PX4_QUAD, "crazyflie": CRAZYFLIE_QUAD,
                                       "arducopter-sitl": ARDUCOPTER_SITL_QUAD}
