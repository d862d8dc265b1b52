"""Planner configuration: frozen dataclasses, defaults with units in one place.

`companion.config` loads YAML into these and validates them the one way every section is
validated (`companion.config.check_section`): each class's ``RANGES`` (an interval per numeric
field), ``Literal`` choice fields, and ``validate()`` for relations between fields. Nothing
here reads files.
"""

from __future__ import annotations

import dataclasses
import math
import typing
from dataclasses import dataclass, field
from typing import ClassVar, Literal, TypeGuard


Controller = Literal["mpc", "follow"]
CONTROLLERS: tuple[str, ...] = typing.get_args(Controller)


def is_controller(name: str) -> TypeGuard[Controller]:
    """``name`` is a flyable ``planner.controller`` value (narrows a ``str`` to `Controller`)."""
    return name in CONTROLLERS


# Simulation-only baselines (chase bench --part baselines, planner.controllers.make_baseline):
# never a config value, so never flown.
BENCH_ONLY_CONTROLLERS = ("px4-like", "ardupilot-like", "oracle")
Predictor = Literal["paper", "cv", "ctrv"]
ReferenceEnd = Literal["car", "paper"]
ReferencePath = Literal["min_jerk", "car_relative"]
X0Source = Literal["plan", "measured"]
X0Reset = Literal["leash", "restart"]
YawMode = Literal["hold", "car"]
OffsetFrame = Literal["car", "local"]
ModelPreset = Literal["auto", "none", "stiff"]
FlavourTuning = Literal["auto", "none"]
PREDICTORS: tuple[str, ...] = typing.get_args(Predictor)
REFERENCE_ENDS: tuple[str, ...] = typing.get_args(ReferenceEnd)
REFERENCE_PATHS: tuple[str, ...] = typing.get_args(ReferencePath)
X0_SOURCES: tuple[str, ...] = typing.get_args(X0Source)
YAW_MODES: tuple[str, ...] = typing.get_args(YawMode)
OFFSET_FRAMES: tuple[str, ...] = typing.get_args(OffsetFrame)
MODEL_PRESETS: tuple[str, ...] = typing.get_args(ModelPreset)
FLAVOUR_TUNINGS: tuple[str, ...] = typing.get_args(FlavourTuning)


@dataclass(frozen=True)
class AxisLoop:
    """Closed attitude loop of one tilt axis: ``dd_angle = -b0*angle - b1*d_angle + a*cmd``.

    Defaults: natural frequency 8 rad/s, damping 0.7, unit DC gain (``a = b0``).
    """

    a: float = 64.0
    b0: float = 64.0
    b1: float = 11.2

    RANGES: ClassVar[dict[str, str]] = {"a": "(0, 1e4]", "b0": "(0, 1e4]", "b1": "(0, 1e3]"}


@dataclass(frozen=True)
class QuadModelConfig:
    """The paper's 10-state LTI model (section III-A) with DESIGN.md §2 signs."""

    pitch: AxisLoop = field(default_factory=AxisLoop)  # theta: accelerates +x (East)
    roll: AxisLoop = field(default_factory=AxisLoop)  # phi: ddy = -g*phi
    mass_kg: float = 1.5
    g_m_s2: float = 9.81
    # Horizontal linear drag (issue 11, "a planner model identified from the autopilot it flies"):
    # ``ddx = g*theta - drag_1_s*vx``. The tilt the plan holds then carries the drag, so the
    # acceleration feed-forward streamed (g*tilt) makes up for it instead of the autopilot's slow
    # velocity integrator. 0 = the paper's model.
    drag_1_s: float = 0.0

    RANGES: ClassVar[dict[str, str]] = {"mass_kg": "(0, 100]", "g_m_s2": "[1, 30]", "drag_1_s": "[0, 10]"}


def identified_model(pitch_wn_rad_s: float, roll_wn_rad_s: float, drag_1_s: float) -> QuadModelConfig:
    """A critically damped attitude loop per axis (``a = b0 = wn^2``, ``b1 = 2 wn``) and a drag, as
    `chase identify` prints them from a first-order fit (companion/identify.py)."""
    def loop(wn: float) -> AxisLoop:
        return AxisLoop(a=round(wn * wn, 1), b0=round(wn * wn, 1), b1=round(2.0 * wn, 2))
    return QuadModelConfig(pitch=loop(pitch_wn_rad_s), roll=loop(roll_wn_rad_s), drag_1_s=drag_1_s)


# The model `chase identify` fitted to sitl_mock's stock world per autopilot flavour (issue 11;
# docs/RESULTS.md "An MPC that wins": random seed 0, 40 s, over MAVLink): commanded acceleration
# -> vehicle acceleration, first order T + delay (the mean lag 2/wn) and the velocity-proportional
# acceleration the vehicle lacks. PX4 offboard: T 0.070 s + 0.066 s (x), 0.074 + 0.064 s (y), drag
# 0.031 / 0.030 1/s. ArduCopter GUIDED (its jerk-limited shaper adds lag): T 0.057 + 0.154 s,
# 0.064 + 0.173 s; its drag fit (0.08-0.09 1/s) is not used: GUIDED's own velocity integrator
# (PSC_VELXY_I 1.0) already holds the drag, and 0.09 put the vehicle 4 cm ahead on the circle (p95
# 0.062 m against 0.017 with none). ``planner.model_preset: auto`` flies the flavour's.
# The ArduCopter fit (wn 9.5 / 8.4 rad/s) is not a preset: flown, it orbited 5 m behind a circling
# car with p95 0.58 m against 0.45 with planner.model (tests/integration/test_offset_camera.py), so
# ArduPilot keeps planner.model (the paper's 8 rad/s loop, no drag).
FLAVOUR_MODELS: dict[str, QuadModelConfig] = {
    "px4": identified_model(14.7, 14.5, 0.03),
}


# Models named by ``planner.model_preset`` whatever the flavour (issue 11): a vehicle's own fit kept
# under a name, as an operator puts their vehicle's `chase identify` fit in config.
# ``stiff``: sitl_mock's stiff world (its stiff cascade, the same for both flavours), `chase identify`
# on one stiff-world run not scored by the bench (random seed 10, 40 s, PX4, over MAVLink; docs/RESULTS.md
# "The stiff world with its own identified model"): 2nd order wn 15.8 / 15.7 rad/s, zeta 0.45, delay 0,
# drag 0.045 1/s (ArduPilot's run: wn 15.3 / 15.4, zeta 0.45 / 0.47, drag 0.017). As printed.
NAMED_MODELS: dict[str, QuadModelConfig] = {
    "stiff": QuadModelConfig(pitch=AxisLoop(a=249.70, b0=249.70, b1=14.19), roll=AxisLoop(a=246.41, b0=246.41, b1=14.28),
                             drag_1_s=0.045),
}


def _replace_dotted(obj: typing.Any, key: str, value: object) -> typing.Any:
    head, _, rest = key.partition(".")
    return dataclasses.replace(obj, **{head: _replace_dotted(getattr(obj, head), rest, value) if rest else value})


def _get_dotted(obj: typing.Any, key: str) -> object:
    for part in key.split("."):
        obj = getattr(obj, part)
    return obj


def _at_default(cfg: PlannerConfig, tuning: dict[str, object]) -> dict[str, object]:
    """The entries of ``tuning`` (dotted keys under planner) whose key ``cfg`` still has at its
    default: a tuning table never overrides a value the operator set."""
    default = PlannerConfig()
    return {key: value for key, value in tuning.items() if _get_dotted(cfg, key) == _get_dotted(default, key)}


def _with_changes(cfg: PlannerConfig, changes: dict[str, object]) -> PlannerConfig:
    for key, value in changes.items():
        cfg = _replace_dotted(cfg, key, value)
    return cfg


# Planner settings a named preset carries beside its model (issue 11, branch stiff2): tuned for that
# vehicle as its model was identified on it, applied like `FLAVOUR_TUNING` (each key the config still
# has at its default; dotted keys under planner). ``stiff``: the 15.8 rad/s loop tracks the plan to
# 1-3 cm, so the car_relative reference closes its offset to the car in 0.2 s instead of the whole
# 0.8 s horizon. docs/RESULTS.md "The stiff world, second pass".
NAMED_TUNING: dict[str, dict[str, object]] = {
    "stiff": {"reference_path": "car_relative", "reference_converge_s": 0.2},
}


def preset_tuning_changes(cfg: PlannerConfig) -> dict[str, object]:
    """The `NAMED_TUNING` values of ``cfg.model_preset`` that apply to ``cfg``: the keys it still has
    at their default; none when the result would not validate (e.g. ``reference_end: paper``, or a
    horizon shorter than the preset's convergence time), so an operator's own choice always wins."""
    changes = _at_default(cfg, NAMED_TUNING.get(cfg.model_preset, {}))
    try:
        _with_changes(cfg, changes).validate()
    except ValueError:
        return {}
    return changes


def preset_model(preset: str, flavour: str | None) -> QuadModelConfig | None:
    """The model ``planner.model_preset`` names: a `NAMED_MODELS` entry, ``auto``'s flavour preset
    (`FLAVOUR_MODELS`), or None (``none``, or ``auto`` with an unknown flavour: planner.model)."""
    if preset in NAMED_MODELS:
        return NAMED_MODELS[preset]
    return FLAVOUR_MODELS.get(flavour) if preset == "auto" and flavour is not None else None


def with_model_preset(cfg: PlannerConfig, flavour: str | None) -> PlannerConfig:
    """``cfg`` with ``planner.model`` replaced by the model ``model_preset`` names (`preset_model`):
    a named one, or with ``auto`` the flavour's identified model; ``cfg`` itself otherwise. A named
    preset's planner settings (`preset_tuning_changes`) come with its model."""
    model = preset_model(cfg.model_preset, flavour)
    if model is None:
        return cfg
    cfg = _with_changes(cfg, preset_tuning_changes(cfg))
    return dataclasses.replace(cfg, model=dataclasses.replace(model, mass_kg=cfg.model.mass_kg,
                                                              g_m_s2=cfg.model.g_m_s2))


# ``planner.flavour_tuning: auto`` (issue 9, branch pursuit; docs/RESULTS.md "The pursuit at the
# acceleration limit"): ArduCopter GUIDED limits the horizontal speed and acceleration as vectors,
# so its plans hold them as totals (`mpc.limits.disk_polygon_sides` 16: outdoor seed 0 RMS 4.16 ->
# 2.63 m); the car_relative reference, its offset's closing stretched up to 3.2 s in a turn near the
# limit, keeps the MPC out of the pursuit 1.2 m behind a car on a 2 m circle the total limits fell
# into. PX4 keeps the boxes (its rc-driver p95 0.417 m, 0.449 with these). Dotted keys under planner.
# A car-frame follow offset's orbit at 1.5 m/s^2 and 1.0 m/s^3 (issue 12, offset4): GUIDED does not
# follow the orbit's acceleration on top of a manoeuvring car's at 2.0 / 2.0 (random 4 m beside 0.862 m
# RMS, 13.7x overhead; now 0.099 m, 1.6x); 1.0 m/s^2 lets the heading slip round a car circling at
# 0.5 rad/s 5 m behind. docs/RESULTS.md "Offsets, fourth pass".
FLAVOUR_TUNING: dict[str, dict[str, object]] = {
    "ardupilot": {"mpc.limits.disk_polygon_sides": 16, "reference_path": "car_relative", "reference_stretch_max_s": 3.2,
                  "offset.orbit_accel_max_m_s2": 1.5, "offset.orbit_jerk_max_m_s3": 1.0},
}


def flavour_tuning_changes(cfg: PlannerConfig, flavour: str | None) -> dict[str, object]:
    """The `FLAVOUR_TUNING` values for ``flavour`` that apply to ``cfg``: the keys it still has at
    their default (``planner.flavour_tuning: auto``); none with ``none`` or an unknown flavour."""
    return _at_default(cfg, FLAVOUR_TUNING.get(flavour or "", {}) if cfg.flavour_tuning == "auto" else {})


def with_flavour_tuning(cfg: PlannerConfig, flavour: str | None) -> PlannerConfig:
    """``cfg`` with `flavour_tuning_changes` applied; ``cfg`` itself when there are none."""
    return _with_changes(cfg, flavour_tuning_changes(cfg, flavour))


@dataclass(frozen=True)
class BoundsConfig:
    """The paper's "Updating B_v": window, EMA weights and prior bounds."""

    window: int = 10  # L, samples
    beta_v: float = 0.8
    beta_lo: float = 0.8
    beta_hi: float = 0.8
    v_max_m_s: float = 2.5  # V-bar: the car's known top speed
    theta_lo_rad: float = -math.pi / 6  # Theta-lo: prior lower slip bound
    theta_hi_rad: float = math.pi / 6  # Theta-hi: prior upper slip bound
    min_speed_m_s: float = 0.05  # slower samples have no defined direction: skipped

    RANGES: ClassVar[dict[str, str]] = {
        "window": "[1, 10000]", "beta_v": "[0, 1]", "beta_lo": "[0, 1]", "beta_hi": "[0, 1]",
        "v_max_m_s": "(0, 100]", "theta_lo_rad": "[-3.14159266, 3.14159266]",
        "theta_hi_rad": "[-3.14159266, 3.14159266]", "min_speed_m_s": "[0, 10]",
    }

    def validate(self) -> None:
        if self.theta_lo_rad > self.theta_hi_rad:
            raise ValueError(f"theta_lo_rad: must be <= theta_hi_rad ({self.theta_hi_rad}), got {self.theta_lo_rad}")
        # The predicted set spans hi - lo counter-clockwise: more than a full turn means nothing.
        if self.theta_hi_rad - self.theta_lo_rad > 2.0 * math.pi:
            raise ValueError(f"theta_hi_rad: theta_hi_rad - theta_lo_rad must be <= 2 pi, "
                             f"got {self.theta_hi_rad - self.theta_lo_rad}")


@dataclass(frozen=True)
class LimitsConfig:
    """State and input boxes (the paper's X and U) and the terminal altitude band."""

    v_xy_max_m_s: float = 12.0
    v_z_max_m_s: float = 3.0
    # 0.5 rad (28.6 deg, inside PX4's MPC_TILTMAX_AIR 45 deg): was 0.35, which capped the plan at
    # 3.6 m/s^2 while an RC car turns and brakes at up to 5 (issue 11: rc-driver p95 0.54 -> 0.40 m).
    tilt_max_rad: float = 0.5
    tilt_rate_max_rad_s: float = 3.0
    tilt_cmd_max_rad: float = 0.5
    thrust_min_ratio: float = 0.5  # Tz bounds as multiples of m*g
    thrust_max_ratio: float = 1.6
    z_min_m: float = 0.5  # lowest allowed altitude above the car's ground
    z_max_m: float = 30.0  # H: the terminal set's top (the "captured" height)
    # Horizontal speed, tilt and tilt rate are total limits (ArduCopter WPNAV_SPEED / WPNAV_ACCEL /
    # PSC_JERK_XY / ANGLE_MAX and PX4 MPC_XY_VEL_MAX / MPC_TILTMAX_AIR bound the vector): each is the
    # regular polygon with this many sides INSCRIBED in its disk (never above the limit; 98.1 % of it
    # at worst with 16, 92.4 % with 8, with which a 10 m/s car at WPNAV_SPEED 10 out-ran the plan on
    # the straights). 0 (the default) = the per-axis boxes, whose corners ask sqrt 2 x the limit.
    # 16 gains 11-41 % RMS on ArduPilot rc-driver / outdoor, but is not the default yet: with less
    # acceleration to spare the MPC falls into a pursuit limit cycle once a car needs ~80 % of the
    # limit (ArduPilot, 2 m/s on a 2 m circle: 1.2 m behind for good; the boxes do the same at 2.42
    # of 2.5 m/s^2). docs/RESULTS.md "Total tilt and ArduPilot fast cars".
    disk_polygon_sides: int = 0

    RANGES: ClassVar[dict[str, str]] = {
        "disk_polygon_sides": "[0, 64]",
        "v_xy_max_m_s": "(0, 50]", "v_z_max_m_s": "(0, 20]", "tilt_max_rad": "(0, 1.2]",
        "tilt_rate_max_rad_s": "(0, 20]", "tilt_cmd_max_rad": "(0, 1.2]", "thrust_min_ratio": "[0, 1)",
        "thrust_max_ratio": "(1, 10]", "z_min_m": "[0, 500)", "z_max_m": "(0, 500]",
    }

    def validate(self) -> None:
        if self.disk_polygon_sides != 0 and (self.disk_polygon_sides < 4 or self.disk_polygon_sides % 2):
            raise ValueError(f"disk_polygon_sides: must be 0 (per-axis boxes) or an even number >= 4, "
                             f"got {self.disk_polygon_sides}")
        if self.z_min_m >= self.z_max_m:
            raise ValueError(f"z_min_m: need z_min_m < z_max_m, got {self.z_min_m} and {self.z_max_m}")


@dataclass(frozen=True)
class CostConfig:
    """Diagonal weights of the tracking cost (paper III-C), per state in the paper's order."""

    q_pos: float = 200.0
    q_vel: float = 20.0
    q_tilt: float = 1.0
    q_tilt_rate: float = 0.05
    q_z: float = 50.0
    q_vz: float = 5.0
    r_tilt_cmd: float = 1.0
    r_thrust: float = 0.01
    terminal_factor: float = 5.0  # terminal weight = factor * stage weight
    slack_l1: float = 1.0e5  # exact penalty: must exceed the constraints' multipliers
    slack_l2: float = 1.0e2  # small L2 keeps the QP strictly convex in the slacks

    RANGES: ClassVar[dict[str, str]] = {
        "q_pos": "[0, 1e9]", "q_vel": "[0, 1e9]", "q_tilt": "[0, 1e9]", "q_tilt_rate": "[0, 1e9]",
        "q_z": "[0, 1e9]", "q_vz": "[0, 1e9]", "r_tilt_cmd": "[0, 1e9]", "r_thrust": "[0, 1e9]",
        "terminal_factor": "[0, 1e9]", "slack_l1": "(0, 1e10]", "slack_l2": "[0, 1e10]",
    }


@dataclass(frozen=True)
class SolverConfig:
    """PIQP settings and the per-cycle time budget (held by the companion, not the planner)."""

    # PIQP's defaults leave ~1e-3 rad first-input errors near saturation; these keep the first
    # input within ~1e-6 rad of a 1e-10 solve at N = 20, 1e-4 at N = 10 (chase bench --part timing;
    # tests/unit/test_mpc.py checks against OSQP).
    eps_abs: float = 1.0e-7
    eps_rel: float = 1.0e-8
    eps_duality_gap_abs: float = 1.0e-8
    eps_duality_gap_rel: float = 1.0e-9
    max_iter: int = 60
    # PIQP's Ruiz equilibration passes. The QP is already well scaled (SI units, weights of
    # similar size); equilibrating it costs ~4 extra interior-point iterations per solve.
    preconditioner_iter: int = 0
    # A planning step slower than this on the run's clock is "late": the companion flies the
    # previous plan shifted instead (companion/plan_budget.py). 0 = no budget.
    time_budget_s: float = 0.05

    RANGES: ClassVar[dict[str, str]] = {
        "eps_abs": "(0, 1]", "eps_rel": "(0, 1]", "eps_duality_gap_abs": "(0, 1]", "eps_duality_gap_rel": "(0, 1]",
        "max_iter": "[1, 10000]", "preconditioner_iter": "[0, 100]", "time_budget_s": "[0, 1]",
    }


@dataclass(frozen=True)
class MpcConfig:
    horizon: int = 20  # N
    dt_s: float = 0.04  # Delta-T: N*dt = 0.8 s of horizon (docs/method.md explains the choice)
    terminal_polygon_sides: int = 16  # M-gon inscribed in B_f
    limits: LimitsConfig = field(default_factory=LimitsConfig)
    cost: CostConfig = field(default_factory=CostConfig)
    solver: SolverConfig = field(default_factory=SolverConfig)

    RANGES: ClassVar[dict[str, str]] = {"horizon": "[1, 200]", "dt_s": "[0.005, 1]",
                                        "terminal_polygon_sides": "[3, 64]"}


@dataclass(frozen=True)
class AutopilotLimitsConfig:
    """The autopilot's own horizontal limits: every plan stays inside them (issue 9).

    Defaults: PX4 offboard at stock parameters, which is also what the planner's own boxes
    already allowed: MPC_XY_VEL_MAX 12 m/s; no acceleration or jerk limit below the tilt
    (MPC_ACC_HOR and MPC_JERK_* shape only Auto/Manual, not offboard), so 5.36 m/s^2 =
    g tan(0.5 rad) (the planner's tilt box) and 29.43 m/s^3 = 3 rad/s g (its tilt-rate box);
    MPC_TILTMAX_AIR 45 deg. For ArduCopter set its parameters (stock: WPNAV_SPEED 1000 cm/s ->
    10.0, WPNAV_ACCEL 250 cm/s^2 -> 2.5, PSC_JERK_XY 5.0, ANGLE_MAX 3000 cdeg -> 0.5236):
    GUIDED shapes every setpoint to those, and a plan above them is flown with a lag.
    """

    speed_max_m_s: float = 12.0
    accel_max_m_s2: float = 5.36
    jerk_max_m_s3: float = 29.43
    tilt_max_rad: float = 0.7854  # 45 deg

    RANGES: ClassVar[dict[str, str]] = {"speed_max_m_s": "(0, 50]", "accel_max_m_s2": "(0, 30]",
                                        "jerk_max_m_s3": "(0, 1000]", "tilt_max_rad": "(0, 1.2]"}


ARDUCOPTER_STOCK_LIMITS = AutopilotLimitsConfig(speed_max_m_s=10.0, accel_max_m_s2=2.5, jerk_max_m_s3=5.0,
                                                tilt_max_rad=0.5236)
"""ArduCopter 4.7's stock GUIDED limits (WPNAV_SPEED, WPNAV_ACCEL, PSC_JERK_XY, ANGLE_MAX)."""


@dataclass(frozen=True)
class ApproachConfig:
    """The approach phase (planner/approach.py): beyond ``distance_m`` from the car the
    horizontal reference closes in at bounded relative speed, braking at ``accel_fraction`` of
    the autopilot's acceleration limit."""

    distance_m: float = 1.0
    speed_m_s: float = 5.0
    accel_fraction: float = 0.5

    RANGES: ClassVar[dict[str, str]] = {"distance_m": "(0, 1000]", "speed_m_s": "(0, 50]", "accel_fraction": "(0, 1]"}


@dataclass(frozen=True)
class OffsetConfig:
    """The follow offset (planner/offset.py, issue 12): where the quad sits relative to the car.

    ``frame: car``: ``behind_m`` / ``left_m`` along the car's heading (its velocity direction,
    held below ``heading_min_speed_m_s``, turning at most ``heading_rate_max_rad_s``);
    ``frame: local``: ``north_m`` / ``east_m``. ``up_m`` is the height above the car's ground in
    both; None (the default) means ``planner.follow_height_m``. ``chase offset`` changes the
    offset in flight, moving it at most ``speed_max_m_s`` / ``accel_max_m_s2``, inside
    ``horizontal_max_m`` and ``[up_min_m, up_max_m]``.
    """

    frame: OffsetFrame = "car"
    behind_m: float = 0.0
    left_m: float = 0.0
    north_m: float = 0.0
    east_m: float = 0.0
    up_m: float | None = None  # None: planner.follow_height_m
    heading_min_speed_m_s: float = 0.5
    heading_rate_max_rad_s: float = 1.5
    # Low-pass of the heading's noise around the predicted turn (0: none) and the time constant the
    # heading follows it with (+ turn feed-forward); 1.0 / 0.6 s (were 0 / 0.3): the offset point's
    # error 8 % lower on the circle and 6 % on random seeds 0-4, stock world (docs/RESULTS.md).
    heading_smoothing_s: float = 1.0
    heading_track_s: float = 0.6
    turn_smoothing_s: float = 0.0  # low-pass of the car's turn rate for the heading's feed-forward and prediction (0: none)
    orbit_speed_max_m_s: float = 4.0  # heading rate <= this / lever: the offset point's speed around the car
    orbit_accel_max_m_s2: float = 2.0  # heading rate^2 and its change <= this / lever
    # The change of the heading's change <= this / lever (0: no limit); 2.0 (was none): the offset point's
    # error 22 % lower on the circle and 16 % on random seed 0 5 m behind (PX4, in process), docs/RESULTS.md.
    orbit_jerk_max_m_s3: float = 2.0
    speed_max_m_s: float = 1.0
    accel_max_m_s2: float = 0.5
    horizontal_max_m: float = 20.0
    up_min_m: float = 1.0
    up_max_m: float = 30.0

    RANGES: ClassVar[dict[str, str]] = {
        "behind_m": "[-100, 100]", "left_m": "[-100, 100]", "north_m": "[-100, 100]", "east_m": "[-100, 100]",
        "heading_min_speed_m_s": "[0, 50]", "heading_rate_max_rad_s": "(0, 20]", "heading_smoothing_s": "[0, 10]",
        "heading_track_s": "(0, 10]", "turn_smoothing_s": "[0, 10]",
        "orbit_speed_max_m_s": "(0, 50]", "orbit_accel_max_m_s2": "(0, 50]",
        "orbit_jerk_max_m_s3": "[0, 500]",
        "speed_max_m_s": "(0, 20]", "accel_max_m_s2": "(0, 20]", "horizontal_max_m": "[0, 100]",
        "up_min_m": "[0, 500]", "up_max_m": "(0, 500]",
    }

    def validate(self) -> None:
        if self.up_min_m > self.up_max_m:
            raise ValueError(f"up_min_m: must be <= up_max_m ({self.up_max_m}), got {self.up_min_m}")
        up = self.up_m
        if up is not None and not (isinstance(up, (int, float)) and math.isfinite(up)
                                   and self.up_min_m <= up <= self.up_max_m):
            raise ValueError(f"up_m: must be in [up_min_m, up_max_m] = [{self.up_min_m:g}, {self.up_max_m:g}], got {up}")
        horizontal = math.hypot(self.behind_m, self.left_m) if self.frame == "car" else math.hypot(self.north_m,
                                                                                                   self.east_m)
        if horizontal > self.horizontal_max_m:
            raise ValueError(f"horizontal_max_m: the {self.frame} offset is {horizontal:g} m from the car, more than "
                             f"horizontal_max_m ({self.horizontal_max_m:g})")


@dataclass(frozen=True)
class PlannerConfig:
    # Who turns the car estimate into setpoints (planner/controllers.py): "mpc", the paper's
    # planner; "follow", the feed-forward follower (planner/follow.py), same filters, latency
    # lead, limits and setpoint gate. The bench's baselines (px4-like, ardupilot-like, oracle)
    # are not config values: they exist only in simulation (chase bench --part baselines).
    controller: Controller = "mpc"
    predictor: Predictor = "ctrv"
    reference_end: ReferenceEnd = "car"  # car: end at the car's predicted v and a; paper: zero v and a
    # The reference's path over the horizon (issue 11 "reference the predicted car trajectory at
    # every stage"): "min_jerk" = one quintic from the quad to the predicted end state;
    # "car_relative" = the predicted car state at every stage plus a quintic offset from the
    # quad's offset to zero at N (the follower's path once converged). Measured the same.
    reference_path: ReferencePath = "min_jerk"
    # Seconds over which the car_relative reference's offset closes the gap to the car (issue 11,
    # a deviation from the paper's one quintic over the horizon): the offset reaches zero at this
    # time and stays there, so the rest of the horizon references the predicted car itself.
    # None (the default) = the horizon, N * dt (today's plans, bit for bit). In (0, N * dt];
    # below N * dt it needs reference_path car_relative and reference_end car.
    reference_converge_s: float | None = None
    # At most this long, s, the car_relative offset may take to close when closing it in
    # reference_converge_s would ask more acceleration than the plan's tilt limit allows (issue 9,
    # branch pursuit: at the limit, a reference that cannot be flown kept the MPC in a pursuit
    # 1.2 m behind a car on a 2 m circle). Only while the car's own predicted acceleration is
    # within the limit (otherwise nothing is gained by a slower closing). 0 = never stretched.
    reference_stretch_max_s: float = 0.0
    # The autopilot's setpoint -> response delay (issue 11): the acceleration feed-forward of each
    # setpoint is sampled this much later in the plan (planner.setpoint.sample_plan), s. 0 = off.
    # 0.04 s (one planning step). With the identified model 0.08 measured ~10 % better in steady
    # state (random, rc-driver) but doubled the error left 2 s after a spoofed-telemetry safe hold
    # (tests/integration/test_hostile_telemetry.py: 0.19 m against 0.095); 0.10 and 0.136 (the whole
    # identified lag) overshoot the circle. docs/RESULTS.md "An MPC that wins".
    setpoint_accel_lead_s: float = 0.04
    follow_height_m: float = 2.0  # the offset's up_m unless planner.offset.up_m is set
    yaw_rate_smoothing_s: float = 1.0  # time constant of the turn-rate estimate (ctrv)
    # ctrv: the predicted turn rate decays as exp(-tau / yaw_rate_decay_s) over the horizon (a
    # car's turns end); 0 = constant over the horizon.
    yaw_rate_decay_s: float = 0.0
    # Where each solve starts (paper III-C: "obtain the next state X(t+dT) using dynamics (qmodel)
    # ... then solving (P) again"): "plan" = the previous plan's state at t, nudged toward the
    # measurement by x0_blend; "measured" = measured position and velocity with the plan's tilt
    # states. Beyond the reset thresholds both start as x0_reset says (below).
    # Setpoint yaw (DESIGN.md §3): "hold" the heading the chase started with (the paper's fixed
    # yaw) or point at the "car" (a camera on board), beyond yaw_min_distance_m; on top of the car
    # the direction to it is noise, so the last yaw is kept there.
    yaw_mode: YawMode = "hold"
    yaw_min_distance_m: float = 1.0
    yaw_rate_max_rad_s: float = 1.0  # yaw_mode car: the setpoint's yaw turns at most this fast
    x0_source: X0Source = "plan"
    x0_blend: float = 0.0  # 0..1: fraction of (measured - planned) fed back each cycle
    # Planned position / velocity this far from the measured one: reset (x0_reset).
    # Far beyond an autopilot's tracking lag of a plan inside its limits (ArduCopter GUIDED lags
    # a 2.5 m/s^2 approach by up to ~1 m): a reset inside that lag closes a loop through it, and
    # the chase diverges (issue 9; docs/method.md).
    x0_reset_m: float = 3.0
    x0_reset_m_s: float = 3.0
    # Beyond the reset thresholds: "leash" = the plan's state pulled to within them of the
    # measurement (the setpoint moves with the vehicle, never steps: planner.planner.leashed);
    # "restart" = the measurement itself (before issue 9's fix: on ArduCopter GUIDED, lagging a
    # fast car by 3 m, it stepped the setpoint back by 3 m, the gate refused it, and the mission
    # cycled chasing -> safe_hold: outdoor RMS 37 m over MAVLink).
    x0_reset: X0Reset = "leash"
    # Which attitude-loop model the MPC plans with (issue 11): "auto" = the one `chase identify`
    # fitted to the autopilot flavour met at connect (FLAVOUR_MODELS; planner.model before that, and
    # for an unknown flavour); "none" = planner.model as configured (e.g. your own vehicle's fit).
    model_preset: ModelPreset = "auto"
    # Planner settings per autopilot flavour (issue 9, branch pursuit): "auto" = FLAVOUR_TUNING's
    # values for the flavour met at connect, for each of its keys still at its default here (a key
    # you set to another value keeps yours); "none" = this config as it is.
    flavour_tuning: FlavourTuning = "auto"
    model: QuadModelConfig = field(default_factory=QuadModelConfig)
    bounds: BoundsConfig = field(default_factory=BoundsConfig)
    mpc: MpcConfig = field(default_factory=MpcConfig)
    autopilot: AutopilotLimitsConfig = field(default_factory=AutopilotLimitsConfig)
    approach: ApproachConfig = field(default_factory=ApproachConfig)
    offset: OffsetConfig = field(default_factory=OffsetConfig)

    RANGES: ClassVar[dict[str, str]] = {
        "follow_height_m": "(0, 500]", "yaw_rate_smoothing_s": "(0, 60]", "yaw_min_distance_m": "[0, 1000]",
        "yaw_rate_decay_s": "[0, 600]",
        "yaw_rate_max_rad_s": "(0, 20]",
        "x0_blend": "[0, 1]", "x0_reset_m": "(0, 1000]", "x0_reset_m_s": "(0, 100]",
        "setpoint_accel_lead_s": "[0, 1]", "reference_stretch_max_s": "[0, 10]",
    }

    def converge_s(self) -> float:
        """The reference's convergence time, s: ``reference_converge_s``, or the horizon N * dt."""
        c = self.reference_converge_s
        return self.mpc.horizon * self.mpc.dt_s if c is None else float(c)

    def validate(self) -> None:
        if self.reference_stretch_max_s > 0.0 and (self.reference_path != "car_relative" or self.reference_end != "car"):
            raise ValueError("reference_stretch_max_s: stretching the offset's closing needs reference_path car_relative "
                             f"and reference_end car, got {self.reference_path} / {self.reference_end}")
        c = self.reference_converge_s
        if c is None:
            return
        span = self.mpc.horizon * self.mpc.dt_s
        if isinstance(c, bool) or not isinstance(c, (int, float)) or not (math.isfinite(c) and 0.0 < c <= span * (1 + 1e-9)):
            raise ValueError(f"reference_converge_s: must be in (0, horizon * dt] = (0, {span:g}] s, got {c!r}")
        if c < span * (1 - 1e-9) and (self.reference_path != "car_relative" or self.reference_end != "car"):
            raise ValueError("reference_converge_s: closing before the horizon's end needs reference_path car_relative "
                             f"and reference_end car, got {self.reference_path} / {self.reference_end}")
