"""The ports of `chase sim --transport inproc`: sitl_mock behind `Autopilot` and `TargetSource`, no MAVLink.

`SimAutopilot` is the in-process adapter of `link.ports.Autopilot` (beside the pymavlink, MAVSDK
and fake ones): it drives the sitl_mock vehicle of a `sitl_mock.world.MockWorld` directly (its
physics and controller; no bytes, no codec) with the few autopilot behaviours a chase needs:
arming, a take-off ramp at the flavour's climb speed, offboard setpoints, hold, land and a
return that flies home and lands. `SensorTargetSource` is the scripted car: the world's own
car sensor (noise, latency, jitter and loss of the scenario, the same seeded draws the MAVLink
car publishes) delivered on the run's clock. Both run on the same `SimClock` as the companion:
the autopilot is the clock's ticker (``clock.add_ticker(autopilot.step_to)``), so each sleep of
the loop advances the vehicle.

Used only by the simulator entry points (`companion.sim`, `companion.bench`): the flight service
never imports this module (tests/unit/test_architecture.py).
"""

from __future__ import annotations

import math

import numpy as np

from link.params import ParamReadResult
from link.frames import enu_to_ned, ned_to_enu, paper_tilt_from_attitude, yaw_enu_to_ned, yaw_ned_to_enu
from link.modes import MODE_TABLES
from link.ports import (
    Clock,
    Flavour,
    LandedState,
    NotReady,
    SetpointEnu,
    Telemetry,
    TargetObservation,
    check_takeoff_alt_m,
    check_vector3,
)
from link.gimbal import PitchYaw, pitchyaw_args
from sitl_mock.car_sensor import CarSensor
from sitl_mock.codec import Incoming
from sitl_mock.vehicle import LocalSetpoint
from sitl_mock.world import MockWorld

# The flavours' own figures (PX4 MPC_TKO_SPEED / MPC_LAND_SPEED; ArduCopter WPNAV_SPEED_UP / LAND_SPEED),
# as sitl_mock's autopilot uses them.
TAKEOFF_SPEED_M_S = {Flavour.PX4: 1.5, Flavour.ARDUPILOT: 2.5}
LAND_SPEED_M_S = {Flavour.PX4: 0.7, Flavour.ARDUPILOT: 0.5}
TAKEOFF_DONE_M = 0.15  # the climb is done within this of its altitude, vertical speed below 0.3 m/s
TOUCHDOWN_S = 0.3  # ground contact this long: landed (and, landing, disarmed)


class SimAutopilot:
    """`link.ports.Autopilot` over ``world.vehicle`` (module docstring). Times from ``clock`` only.

    Parameters
    ----------
    clock : Clock
        The run's `SimClock`; register `step_to` as its ticker.
    world : MockWorld
        Built by sitl_mock's own API (vehicle preset, tuning, seed); only its vehicle, car and
        truth recorder are used, its MAVLink side never runs.
    flavour : Flavour
        Mode names and climb / descent speeds.
    truth_period_s : float
        How often the world's truth recorder samples (s; 0: every tick). The metrics need the
        setpoint rate, not the 5 ms tick: recording every tick was a sixth of the run's time.
    """

    def __init__(self, clock: Clock, world: MockWorld, flavour: Flavour = Flavour.PX4,
                 truth_period_s: float = 0.02) -> None:
        if world.vehicle is None or world.autopilot is None:  # both or neither: MockWorld makes them together
            raise NotReady("the simulated world has no vehicle (car-only)")
        self.clock = clock
        self.world = world
        self.vehicle = world.vehicle
        self._world_autopilot = world.autopilot  # the world's mode logic and gimbal manager (never replaced)
        self.flavour = flavour
        self._modes = MODE_TABLES[flavour]  # the mode names, one table (link.modes)
        self.mode = self._modes.hold if flavour is Flavour.PX4 else "STABILIZE"
        self.armed = False
        self.in_control = False
        self._takeoff: tuple[float, np.ndarray, float] | None = None  # (t0, start p NED, target z NED)
        self._ground_s = 0.0  # since when the vehicle rests on the ground
        self._home_ned = np.asarray(self.vehicle.truth().p_ned_m, dtype=float).copy()
        self._rtl_phase = ""
        self._t = clock.now()
        self._truth_period_s = float(truth_period_s)
        self._next_truth_s = self._t
        self.setpoints = 0
        self._gimbal_used = False

    # ------------------------------------------------------------------ simulated time
    def step_to(self, t_s: float) -> None:
        """The clock's ticker: the autopilot's mode logic at the start of the tick, then physics to ``t_s``."""
        self._update(self._t)
        self.vehicle.advance(t_s)
        self._t = t_s
        if self._gimbal_used:  # the world's gimbal (issue 12) moves with the vehicle under it; no messages in process
            self._world_autopilot.gimbal.update(t_s, float(self.vehicle.truth().yaw_rad))
        if self.world.truth is not None and t_s >= self._next_truth_s - 1e-9:
            self.world.truth.record(t_s)
            self._next_truth_s += self._truth_period_s
            if self._next_truth_s <= t_s:
                self._next_truth_s = t_s + self._truth_period_s

    def _update(self, t: float) -> None:
        if not self.vehicle.on_ground:
            self._ground_s = math.inf
        elif not math.isfinite(self._ground_s):
            self._ground_s = t
        if not self.armed:
            return
        if self._takeoff is not None:
            truth = self.vehicle.truth()
            t0, p0, z_target = self._takeoff
            speed = TAKEOFF_SPEED_M_S[self.flavour]
            z_sp = max(z_target, p0[2] - speed * (t - t0))
            vz = -speed if z_sp > z_target else 0.0
            self._set(np.array([p0[0], p0[1], z_sp]), np.array([math.nan, math.nan, vz]))
            if abs(truth.p_ned_m[2] - z_target) < TAKEOFF_DONE_M and abs(truth.v_ned_m_s[2]) < 0.3:
                self._takeoff = None
                if self.flavour is Flavour.PX4:
                    self.mode = self._modes.hold
                self._set(np.array([p0[0], p0[1], z_target]))
            return
        if self.mode == self._modes.rtl:
            self._rtl(self.vehicle.truth())
        if self.mode == self._modes.land and self._landed(t):
            self._disarm()

    def _landed(self, t: float) -> bool:
        return self.vehicle.on_ground and t - self._ground_s >= TOUCHDOWN_S

    def _rtl(self, truth) -> None:
        p = truth.p_ned_m
        if self._rtl_phase == "return":
            self._set(np.array([self._home_ned[0], self._home_ned[1], p[2]]))
            if math.hypot(p[0] - self._home_ned[0], p[1] - self._home_ned[1]) < 0.3:
                self._rtl_phase = "land"
                self._descend(self._home_ned[:2])
                self.mode = self._modes.land

    def _set(self, p_ned, v_ned=None, a_ned=None, yaw_ned: float | None = None) -> None:
        def vec(x):
            if x is None:
                return None
            a = np.asarray(x, dtype=float)
            return a if np.isfinite(a).any() else None

        self.vehicle.set_setpoint(LocalSetpoint(position_ned_m=vec(p_ned), velocity_ned_m_s=vec(v_ned),
                                                accel_ned_m_s2=vec(a_ned), yaw_rad=yaw_ned))

    def _descend(self, xy_ned) -> None:
        self._set(np.array([xy_ned[0], xy_ned[1], math.nan]), np.array([math.nan, math.nan, LAND_SPEED_M_S[self.flavour]]))

    def _hold_here(self) -> None:
        self.vehicle.set_setpoint(None)  # brakes to a stop and holds there

    def _disarm(self) -> None:
        self.armed = False
        self.in_control = False
        self._takeoff = None
        self.vehicle.disarm()
        self.vehicle.set_setpoint(None)
        if self.flavour is Flavour.PX4:
            self.mode = self._modes.hold

    # ------------------------------------------------------------------ the port
    def wait_ready(self, timeout_s: float) -> None:
        """Ready at once: the simulated estimator has its position from the start."""

    def poll(self) -> None:
        """Nothing to read: the clock's ticker keeps the vehicle current."""

    def arm(self) -> None:
        if self.flavour is Flavour.ARDUPILOT:
            self.mode = "GUIDED"
        self.armed = True
        self.vehicle.arm()
        self._hold_here()

    def disarm(self, force: bool = False) -> None:
        self._disarm()

    def takeoff(self, alt_m: float) -> None:
        alt_m = check_takeoff_alt_m(alt_m)
        if not self.armed:
            raise NotReady("takeoff needs an armed vehicle")
        p0 = np.asarray(self.vehicle.truth().p_ned_m, dtype=float).copy()
        self._takeoff = (self.clock.now(), p0, self._home_ned[2] - alt_m)
        self.mode = self._modes.takeoff

    def _set_mode(self, role: str) -> None:
        self.in_control = False
        self._takeoff = None
        self.mode = getattr(self._modes, role)

    def land(self) -> None:
        self._set_mode("land")
        self._descend(self.vehicle.truth().p_ned_m[:2])

    def hold(self) -> None:
        self._set_mode("hold")
        self._hold_here()

    def return_to_launch(self) -> None:
        self._set_mode("rtl")
        self._rtl_phase = "return"

    def start_offboard(self, hold_position_enu_m=None) -> None:
        hold = check_vector3("hold_position_enu_m", hold_position_enu_m)
        self._takeoff = None
        self.mode = self._modes.offboard
        self.in_control = True
        if hold is not None:
            self._set(enu_to_ned(hold))

    def stop_offboard(self) -> None:
        self.in_control = False

    def send_gimbal_pitchyaw(self, pitch_rad: float, yaw_enu_rad: float, gimbal_device_id: int = 0) -> None:
        """The gimbal command the pymavlink adapter sends (`link.gimbal`), handed to the world's
        gimbal manager as the decoded message (issue 12)."""
        args = pitchyaw_args(self._world_autopilot.sysid, self._world_autopilot.compid,
                             PitchYaw(float(pitch_rad), yaw_enu_to_ned(float(yaw_enu_rad)), gimbal_device_id))
        names = ("target_system", "target_component", "flags", "gimbal_device_id", "pitch", "yaw", "pitch_rate",
                 "yaw_rate")
        self._world_autopilot.gimbal.handle(Incoming("GIMBAL_MANAGER_SET_PITCHYAW", 287, 1, 191, dict(zip(names, args))),
                                           self.clock.now())
        self._gimbal_used = True

    def send_setpoint(self, setpoint: SetpointEnu) -> None:
        sp = setpoint.checked()
        p, v, a, yaw, rate = sp.position_m, sp.velocity_m_s, sp.accel_m_s2, sp.yaw_rad, sp.yaw_rate_rad_s
        self.setpoints += 1
        if self.mode != self._modes.offboard or not self.armed:
            return  # not in offboard: the autopilot ignores it, as PX4 and ArduPilot do
        self.vehicle.set_setpoint(LocalSetpoint(
            position_ned_m=None if p is None else enu_to_ned(p), velocity_ned_m_s=None if v is None else enu_to_ned(v),
            accel_ned_m_s2=None if a is None else enu_to_ned(a), yaw_rad=None if yaw is None else yaw_enu_to_ned(yaw),
            yaw_rate_rad_s=None if rate is None else -rate))

    def read_params(self, names, timeout_s: float = 3.0) -> ParamReadResult:
        """The world's autopilot parameters, read directly (no parameter protocol in process), so
        the limits in force are those a MAVLink run reads (issue 11: an in-process ArduPilot chase
        flew the config's accel limit instead of WPNAV_ACCEL)."""
        params = self._world_autopilot.params
        names = tuple(names)
        return ParamReadResult(values={n: float(params[n]) for n in names if n in params},
                               missing=tuple(n for n in names if n not in params))

    def telemetry(self) -> Telemetry:
        now = self.clock.now()
        tr = self.vehicle.reported()  # what the autopilot reports: its estimate (the world's, sitl_mock.worlds)
        rates = tr.rates_body_rad_s
        if tr.on_ground and (not self.armed or self._takeoff is None):
            landed = LandedState.ON_GROUND
        elif self._takeoff is not None:
            landed = LandedState.TAKEOFF
        elif self.mode == self._modes.land:
            landed = LandedState.LANDING
        else:
            landed = LandedState.IN_AIR
        return Telemetry(
            t_s=now, connected=True, flavour=self.flavour, armed=self.armed, mode=self.mode, landed_state=landed,
            in_control=self.in_control, operator_took_over=False, t_position_s=now,
            position_enu_m=ned_to_enu(tr.p_ned_m), velocity_enu_m_s=ned_to_enu(tr.v_ned_m_s), t_attitude_s=now,
            roll_rad=tr.roll_rad, pitch_rad=tr.pitch_rad, yaw_enu_rad=yaw_ned_to_enu(tr.yaw_rad),
            tilt=paper_tilt_from_attitude(tr.roll_rad, tr.pitch_rad, tr.yaw_rad, rates[0], rates[1], rates[2]),
            battery_voltage_v=16.0, battery_remaining_pct=100.0, home_enu_m=ned_to_enu(self._home_ned),
            link_latency_s=0.0, t_heartbeat_s=now, t_position_sender_s=now,
        )

    def close(self) -> None:
        return None


class SensorTargetSource:
    """`link.ports.TargetSource` over a sitl_mock `CarSensor`: each sample when it arrives on ``clock``.

    ``t_sender_s`` is the sample's own stamp (the car's clock is the simulation's), ``t_s`` and
    ``t_arrival_s`` the arrival, as a MAVLink car source reports them before clock mapping.
    """

    def __init__(self, sensor: CarSensor, clock: Clock, name: str = "sim") -> None:
        self.sensor = sensor
        self.clock = clock
        self.name = name
        self._latest: TargetObservation | None = None

    def drain(self) -> list[TargetObservation]:
        now = self.clock.now()
        out = []
        for s in self.sensor.poll(now):
            p = np.asarray(s.p_enu_m, dtype=float)
            v = np.asarray(s.v_enu_m_s, dtype=float)
            out.append(TargetObservation(t_s=now, t_arrival_s=now, t_sender_s=float(s.t_stamp_s),
                                         position_enu_m=np.array([p[0], p[1], 0.0]),
                                         velocity_enu_m_s=np.array([v[0], v[1], 0.0]),
                                         heading_rad=float(s.heading_rad), source=self.name))
        if out:
            self._latest = out[-1]
        return out

    def latest(self) -> TargetObservation | None:
        return self._latest

    def close(self) -> None:
        return None
