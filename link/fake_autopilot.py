"""An in-process `Autopilot` for unit tests of the companion (no MAVLink, no sockets).

A kinematic vehicle: in offboard it moves toward the setpoint (velocity feed-forward plus a
proportional position term, speed-limited); takeoff climbs (landed state TAKEOFF until the altitude), land descends and disarms on
touchdown, hold stops. Tests can script refusals (`deny`), an operator's mode change
(`operator_set_mode`) or a lost position (`position_valid = False`), and read back every
command and setpoint it received. Time comes only from the injected clock.
"""

from __future__ import annotations

import math

import numpy as np

from link.frames import paper_tilt_from_attitude
from link.params import ParamReadResult
from link.gimbal import PitchYaw, pitchyaw_args
from link.modes import MODE_TABLES
from link.ports import (
    Clock,
    CommandDenied,
    Flavour,
    LandedState,
    NotReady,
    OperatorTookOver,
    SetpointEnu,
    Telemetry,
    check_takeoff_alt_m,
    check_vector3,
)



class FakeAutopilot:
    """Satisfies `link.ports.Autopilot`. ``commands`` and ``setpoints`` record what it was told."""

    def __init__(self, clock: Clock, flavour: Flavour = Flavour.PX4, max_speed_m_s: float = 5.0,
                 climb_rate_m_s: float = 1.5, position_gain_1_s: float = 2.0) -> None:
        self.clock = clock
        self.flavour = flavour
        self._modes = MODE_TABLES[flavour]  # the mode names, one table (link.modes)
        self.mode = self._modes.hold if flavour is Flavour.PX4 else "STABILIZE"
        self.armed = False
        self.in_control = False
        self.offboard_hold_enu_m: np.ndarray | None = None  # what start_offboard was asked to hold
        self.operator_took_over = False
        self.position_valid = True
        self.heard = True
        self.p = np.zeros(3)
        self.v = np.zeros(3)
        self.max_speed_m_s = max_speed_m_s
        self.climb_rate_m_s = climb_rate_m_s
        self.k = position_gain_1_s
        self._takeoff_alt_m = 0.0
        self._sp: SetpointEnu | None = None
        self._t = clock.now()
        self._denials: dict[str, Exception] = {}
        self.commands: list[tuple[float, str]] = []
        self.setpoints: list[tuple[float, SetpointEnu]] = []
        self.gimbal_commands: list[tuple[float, float, float]] = []  # (t, pitch rad, yaw ENU rad)
        self.battery_remaining_pct = 100.0
        self.params: dict[str, float] = {}  # what read_params answers (decoded values); none by default
        self.param_reads: list[tuple[str, ...]] = []  # the names of each read_params call

    def read_params(self, names, timeout_s: float = 3.0) -> ParamReadResult:
        """The values of ``params`` among ``names``; the others are missing (no time passes)."""
        names = tuple(names)
        self.param_reads.append(names)
        return ParamReadResult(values={n: float(self.params[n]) for n in names if n in self.params},
                               missing=tuple(n for n in names if n not in self.params), requests=len(names))

    # -- scripting
    def deny(self, command: str, error: Exception | None = None) -> None:
        """Make the next ``command`` (method name, e.g. "arm") raise ``error`` (CommandDenied)."""
        self._denials[command] = error or CommandDenied(0, 2, f"scripted refusal of {command}")

    def operator_set_mode(self, mode: str) -> None:
        """The pilot flips a switch: a mode change we did not ask for."""
        self.poll()
        self.mode = mode
        if self.in_control:
            self.in_control = False
            self.operator_took_over = True

    def _cmd(self, name: str) -> None:
        self.poll()
        self.commands.append((self.clock.now(), name))
        err = self._denials.pop(name, None)
        if err is not None:
            raise err

    # -- dynamics
    def poll(self) -> None:
        """Integrate from the last poll to ``clock.now()`` in steps of at most 10 ms."""
        now = self.clock.now()
        while self._t < now:
            dt = min(0.01, now - self._t)
            self._t += dt
            self._step(dt)

    def _step(self, dt: float) -> None:
        if not self.armed:
            self.v = np.zeros(3)
            return
        v = np.zeros(3)
        follows_setpoints = self.in_control or self.flavour is Flavour.ARDUPILOT
        if self.mode == self._modes.offboard and self._sp is not None and follows_setpoints:
            sp = self._sp
            v = sp.velocity_m_s.copy() if sp.velocity_m_s is not None else np.zeros(3)
            if sp.position_m is not None:
                v += self.k * (sp.position_m - self.p)
        if self._takeoff_alt_m > 0.0 and not self.in_control:
            v = np.array([0.0, 0.0, min(self.climb_rate_m_s, (self._takeoff_alt_m - self.p[2]) / dt)])
            if self.p[2] >= self._takeoff_alt_m - 1e-6:
                self._takeoff_alt_m = 0.0
                if self.flavour is Flavour.PX4:
                    self.mode = self._modes.hold
        if self.mode == self._modes.land:
            v = np.array([0.0, 0.0, -0.7])
        speed = float(np.linalg.norm(v))
        if speed > self.max_speed_m_s:
            v *= self.max_speed_m_s / speed
        self.v = v
        self.p = self.p + v * dt
        if self.p[2] <= 0.0:
            self.p[2] = 0.0
            self.v[2] = max(self.v[2], 0.0)
            if self.mode == self._modes.land:
                self.armed = False

    # -- the port
    def wait_ready(self, timeout_s: float) -> None:
        deadline = self.clock.now() + timeout_s
        while not (self.heard and self.position_valid):
            if self.clock.now() >= deadline:
                raise NotReady(f"fake autopilot not ready after {timeout_s:g} s")
            self.clock.sleep(0.01)

    def arm(self) -> None:
        self._cmd("arm")
        if self.flavour is Flavour.ARDUPILOT:
            self.mode = "GUIDED"
        self.armed = True

    def disarm(self, force: bool = False) -> None:
        self._cmd("disarm")
        self.armed = False
        self.in_control = False

    def takeoff(self, alt_m: float) -> None:
        alt_m = check_takeoff_alt_m(alt_m)
        if not self.armed:
            raise NotReady("takeoff needs an armed vehicle")
        self._cmd("takeoff")
        self._takeoff_alt_m = alt_m
        self.mode = self._modes.takeoff

    def _set_mode(self, role: str) -> None:
        self._cmd(role)
        self.in_control = False
        self._takeoff_alt_m = 0.0
        self.mode = getattr(self._modes, role)

    def land(self) -> None:
        self._set_mode("land")

    def hold(self) -> None:
        self._set_mode("hold")

    def return_to_launch(self) -> None:
        self._set_mode("rtl")

    def start_offboard(self, hold_position_enu_m=None) -> None:
        if not self.position_valid:
            raise NotReady("offboard needs a valid local position")
        self.offboard_hold_enu_m = check_vector3("hold_position_enu_m", hold_position_enu_m)
        self._cmd("start_offboard")
        self._takeoff_alt_m = 0.0
        self.operator_took_over = False
        self.mode = self._modes.offboard
        self.in_control = True

    def stop_offboard(self) -> None:
        self.in_control = False

    def send_setpoint(self, setpoint: SetpointEnu) -> None:
        sp = setpoint.checked()
        if self.operator_took_over:
            raise OperatorTookOver(f"mode is {self.mode}: the operator took over")
        self.poll()
        self._sp = sp
        self.setpoints.append((self.clock.now(), sp))

    def send_gimbal_pitchyaw(self, pitch_rad: float, yaw_enu_rad: float, gimbal_device_id: int = 0) -> None:
        """Record a gimbal command (`link.gimbal`'s checks: finite, pitch within +-90 deg)."""
        pitchyaw_args(0, 0, PitchYaw(float(pitch_rad), float(yaw_enu_rad), gimbal_device_id))
        self.gimbal_commands.append((self.clock.now(), float(pitch_rad), float(yaw_enu_rad)))

    def telemetry(self) -> Telemetry:
        self.poll()
        airborne = self.armed and self.p[2] > 0.05
        landed = LandedState.IN_AIR if airborne else LandedState.ON_GROUND
        if self.armed and self._takeoff_alt_m > 0.0:
            landed = LandedState.TAKEOFF  # as PX4, ArduCopter and sitl_mock report the climb
        nan3 = np.full(3, math.nan)
        return Telemetry(
            t_s=self.clock.now(), connected=self.heard, flavour=self.flavour, armed=self.armed, mode=self.mode,
            landed_state=landed, in_control=self.in_control, operator_took_over=self.operator_took_over,
            t_position_s=self.clock.now() if self.position_valid else math.nan,
            position_enu_m=self.p.copy() if self.position_valid else nan3,
            velocity_enu_m_s=self.v.copy() if self.position_valid else nan3,
            t_attitude_s=self.clock.now(), roll_rad=0.0, pitch_rad=0.0, yaw_enu_rad=math.pi / 2,
            tilt=paper_tilt_from_attitude(0.0, 0.0, 0.0), battery_voltage_v=16.0,
            battery_remaining_pct=self.battery_remaining_pct, home_enu_m=np.zeros(3),
            link_latency_s=0.0, t_heartbeat_s=self.clock.now() if self.heard else math.nan,
            t_position_sender_s=self.clock.now() if self.position_valid else math.nan,
        )

    def close(self) -> None:
        return None
