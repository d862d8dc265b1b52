"""The ports `link` offers the companion: `Autopilot`, `TargetSource`, `Clock` (DESIGN.md §5).

Adapters: `link.mavlink_autopilot` (pymavlink), `link.mavsdk_autopilot` (MAVSDK),
`link.fake_autopilot` (in-process, for unit tests); `link.target_sources` (MAVLink car,
scripted, recorded log). Everything that waits polls non-blocking and calls
``clock.sleep(small)``, so with a simulated clock the same code runs in lock-step.

The errors here are `link`'s own (it may not import `companion`); each carries an
``exit_code`` like `companion.errors.ChaseError` so the CLI can map them in one place.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass, field
from typing import Protocol, runtime_checkable

import numpy as np


# --------------------------------------------------------------------------------------- errors

POLL_S = 0.005  # how long an adapter's wait loop sleeps on the injected clock between polls

class LinkError(Exception):
    """A MAVLink link failure the operator reads as one line (exit code 1)."""

    exit_code = 1


class LinkConfigError(LinkError):
    """Bad link configuration or connection string, naming the key (exit code 2)."""

    exit_code = 2


class ConnectionStringError(LinkConfigError):
    """A connection string that is not one of the accepted forms."""


class NotReady(LinkError):
    """The autopilot is not (yet) in a state that allows the request."""


class CommandTimeout(LinkError):
    """No COMMAND_ACK arrived for a command after every retry."""

    def __init__(self, command: int, attempts: int, timeout_s: float) -> None:
        super().__init__(f"command {command}: no COMMAND_ACK after {attempts} attempt(s) of {timeout_s:g} s")
        self.command = command
        self.attempts = attempts


class CommandDenied(LinkError):
    """The autopilot answered a command with a MAV_RESULT other than ACCEPTED."""

    def __init__(self, command: int, result: int, text: str = "") -> None:
        detail = f" ({text})" if text else ""
        super().__init__(f"command {command} refused by the autopilot: MAV_RESULT {result}{detail}")
        self.command = command
        self.result = result


class CommandUnsupported(CommandDenied):
    """MAV_RESULT_UNSUPPORTED: the autopilot does not know the command."""


class CommandFailed(CommandDenied):
    """MAV_RESULT_FAILED: the command was valid but executing it failed."""


class ModeChangeFailed(LinkError):
    """The mode change was accepted but the autopilot never reported the new mode."""


class InvalidSetpoint(LinkError, ValueError):
    """A setpoint with no field, a wrong shape, or a non-finite value (nothing was sent)."""


class OperatorTookOver(LinkError):
    """The mode was changed by RC/GCS while we were in control: we stop commanding."""


# --------------------------------------------------------------------------------------- input checks
# The port's rules for arguments, one copy for every adapter: a failed check sends nothing.
def check_takeoff_alt_m(alt_m) -> float:
    """``alt_m`` as a float, or `InvalidSetpoint` unless it is a number in [0.5, 500] m."""
    if isinstance(alt_m, bool) or not isinstance(alt_m, (int, float)) or not (math.isfinite(alt_m) and 0.5 <= alt_m <= 500.0):
        raise InvalidSetpoint(f"takeoff altitude must be in [0.5, 500] m, got {alt_m!r}")
    return float(alt_m)


def check_vector3(name: str, value) -> np.ndarray | None:
    """A setpoint vector as a float (3,) copy (None stays None), or `InvalidSetpoint` naming it."""
    if value is None:
        return None
    v = np.array(value, dtype=float)
    if v.shape != (3,) or not np.all(np.isfinite(v)):
        raise InvalidSetpoint(f"{name} must be 3 finite numbers (ENU), got {value!r}")
    return v


def check_scalar(name: str, value) -> float | None:
    """A setpoint scalar as a float (None stays None), or `InvalidSetpoint` unless finite."""
    if value is None:
        return None
    if isinstance(value, bool) or not isinstance(value, (int, float, np.floating)) or not math.isfinite(value):
        raise InvalidSetpoint(f"{name} must be a finite number, got {value!r}")
    return float(value)


# --------------------------------------------------------------------------------------- values
class Flavour(str, enum.Enum):
    """Which autopilot dialect and mode table applies (from HEARTBEAT.autopilot)."""

    PX4 = "px4"
    ARDUPILOT = "ardupilot"


class LandedState(enum.IntEnum):
    """MAV_LANDED_STATE from EXTENDED_SYS_STATE."""

    UNDEFINED = 0
    ON_GROUND = 1
    IN_AIR = 2
    TAKEOFF = 3
    LANDING = 4


_NAN3 = np.full(3, math.nan)


def _nan3() -> np.ndarray:
    return _NAN3.copy()


@dataclass(frozen=True)
class Telemetry:
    """Latest vehicle state in the planner's frame (local ENU around the EKF origin, SI).

    ``tilt`` is the paper's ``(theta, dtheta, phi, dphi)`` (DESIGN.md §2) from ATTITUDE via
    `link.frames.paper_tilt_from_attitude`. NaN means "not received yet". ``t_*_s`` are
    arrival times on the injected clock; ``t_position_sender_s`` is when the autopilot says
    the position was valid, mapped to our clock by TIMESYNC (NaN until synced);
    ``t_heartbeat_s`` the last autopilot HEARTBEAT (link-loss detection);
    ``autopilot_failsafe`` is HEARTBEAT.system_status CRITICAL/EMERGENCY; ``takeover_cause``
    says why ``operator_took_over`` is set: ``operator`` (RC/GCS mode change),
    ``offboard_loss`` (the autopilot's offboard-loss failsafe), ``autopilot_failsafe`` (another
    failsafe it reported), "" when the adapter cannot tell (read as ``operator``);
    ``home_enu_m`` is HOME_POSITION in the local frame.
    """

    t_s: float
    connected: bool
    flavour: Flavour | None
    armed: bool
    mode: str
    landed_state: LandedState
    in_control: bool
    operator_took_over: bool
    t_position_s: float = math.nan
    position_enu_m: np.ndarray = field(default_factory=_nan3)
    velocity_enu_m_s: np.ndarray = field(default_factory=_nan3)
    t_attitude_s: float = math.nan
    roll_rad: float = math.nan
    pitch_rad: float = math.nan
    yaw_enu_rad: float = math.nan
    tilt: tuple[float, float, float, float] = (math.nan, math.nan, math.nan, math.nan)
    battery_voltage_v: float = math.nan
    battery_remaining_pct: float = math.nan
    home_enu_m: np.ndarray = field(default_factory=_nan3)
    origin_lat_deg: float = math.nan
    origin_lon_deg: float = math.nan
    origin_alt_m: float = math.nan
    link_latency_s: float = math.nan
    t_heartbeat_s: float = math.nan
    t_position_sender_s: float = math.nan
    autopilot_failsafe: bool = False
    takeover_cause: str = ""


@dataclass(frozen=True)
class TargetObservation:
    """One car state from a `TargetSource`, local ENU metres around the vehicle's origin.

    ``t_s`` is when the state was valid on our clock (arrival time, or the sender's time
    mapped to our clock when known); ``t_arrival_s`` the arrival on our clock; ``t_sender_s``
    the sender's own timestamp (NaN when the message has none). ``velocity_enu_m_s`` and
    ``heading_rad`` (ENU, from +x counter-clockwise) are NaN when the source does not send them.
    """

    t_s: float
    t_arrival_s: float
    t_sender_s: float
    position_enu_m: np.ndarray
    velocity_enu_m_s: np.ndarray
    heading_rad: float
    source: str


@dataclass(frozen=True)
class SetpointEnu:
    """One setpoint for the autopilot, local ENU (m, m/s, m/s^2, rad; MAVSDK's ``PositionNedYaw`` habit:
    the frame in the type's name, the unit in each field). None: not controlled.

    The value the loop builds, the setpoint gate checks and every `Autopilot` adapter sends
    (`Autopilot.send_setpoint`); ``t_s`` is when it was made (the run's clock).
    """

    t_s: float
    position_m: np.ndarray | None = None
    velocity_m_s: np.ndarray | None = None
    accel_m_s2: np.ndarray | None = None
    yaw_rad: float | None = None
    yaw_rate_rad_s: float | None = None

    def checked(self) -> "SetpointEnu":
        """A copy with float (3,) vectors and float scalars, or `InvalidSetpoint` naming the field
        (no field at all, a wrong shape, a non-finite value): the port's one rule, for every adapter."""
        sp = SetpointEnu(self.t_s, check_vector3("position_m", self.position_m),
                         check_vector3("velocity_m_s", self.velocity_m_s), check_vector3("accel_m_s2", self.accel_m_s2),
                         check_scalar("yaw_rad", self.yaw_rad), check_scalar("yaw_rate_rad_s", self.yaw_rate_rad_s))
        if all(x is None for x in (sp.position_m, sp.velocity_m_s, sp.accel_m_s2, sp.yaw_rad, sp.yaw_rate_rad_s)):
            raise InvalidSetpoint("a setpoint needs at least one field")
        return sp


# --------------------------------------------------------------------------------------- ports
@runtime_checkable
class Clock(Protocol):
    """The run's one clock (`companion.clock.RealClock` / `SimClock` satisfy it)."""

    def now(self) -> float: ...

    def sleep(self, duration_s: float) -> None: ...


@runtime_checkable
class Autopilot(Protocol):
    """A flight controller we command (DESIGN.md §5). Every method returns when done or raises."""

    def wait_ready(self, timeout_s: float) -> None:
        """Block (through the clock) until heartbeat and a valid local position; NotReady after."""

    def poll(self) -> None:
        """Read whatever arrived, send periodic traffic (heartbeat, TIMESYNC); never blocks."""

    def arm(self) -> None: ...

    def disarm(self, force: bool = False) -> None: ...

    def takeoff(self, alt_m: float) -> None: ...

    def land(self) -> None: ...

    def hold(self) -> None: ...

    def return_to_launch(self) -> None: ...

    def start_offboard(self, hold_position_enu_m=None) -> None:
        """PX4: pre-stream setpoints, then OFFBOARD; ArduPilot: GUIDED.

        ``hold_position_enu_m`` is what the pre-stream (or MAVSDK's first setpoint) holds: the
        companion's gated hold point (`companion.loop.ChaseLoop.offboard_hold_point`); None
        holds the last reported position."""

    def stop_offboard(self) -> None:
        """Stop commanding (we no longer claim control; no mode change)."""

    def send_setpoint(self, setpoint: SetpointEnu) -> None:
        """Stream one setpoint (`SetpointEnu.checked` first: `InvalidSetpoint` sends nothing);
        `OperatorTookOver` once the mode was changed under us."""

    def telemetry(self) -> Telemetry: ...

    def read_params(self, names, timeout_s: float = 3.0):
        """The autopilot's parameters by name, decoded (`link.params.ParamReadResult`: values,
        missing, refused), waiting at most ``timeout_s`` for all of them (issue 9)."""

    def close(self) -> None: ...


@runtime_checkable
class TargetSource(Protocol):
    """Where the car's state comes from (DESIGN.md §5)."""

    def drain(self) -> list[TargetObservation]:
        """Every observation that arrived since the last call, oldest first (never blocks)."""

    def latest(self) -> TargetObservation | None:
        """The newest observation seen so far (None before the first)."""

    def close(self) -> None: ...
