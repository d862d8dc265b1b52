"""The `Autopilot` port over MAVSDK 4.1 (PX4 actions and offboard; DESIGN.md §5).

mavsdk is imported only here, and its asyncio stays inside: a private event loop runs on a
daemon thread; each port method submits a coroutine and waits for it by polling through the
injected clock (``clock.sleep(POLL_S)``), like the pymavlink adapter. Telemetry arrives by
``subscribe_*`` tasks on that loop that store the latest values.

MAVSDK streams the last offboard setpoint itself at 20 Hz, so stopping "just the stream" is
not possible: `stop_offboard` calls ``offboard.stop()``, which puts PX4 in Hold. MAVSDK's NED
setpoints carry an absolute yaw (degrees) and no yaw rate: without ``yaw_rad`` the current
heading is held, and ``yaw_rate_rad_s`` raises `InvalidSetpoint`. PX4 only: MAVSDK's
actions do not cover ArduPilot's GUIDED flow (use the pymavlink adapter there).

MAVSDK owns its connection (it binds the UDP port), so the car needs a link of its own
(``link.target``, checked by `LinkConfig`). The local frame's geodetic ``origin`` (which the car's
FOLLOW_TARGET needs) is PX4's GPS_GLOBAL_ORIGIN, asked for with ``get_gps_global_origin`` until
it answers; ``home_enu_m`` is MAVSDK's home converted with it. ``takeover_cause`` follows the
pymavlink adapter's rule: a mode change under us within `FAILSAFE_TEXT_WINDOW_S` of a STATUSTEXT
about a failsafe is the autopilot's failsafe (``offboard_loss`` when the text names offboard or
our setpoints had stopped), otherwise the ``operator``. The gimbal (`send_gimbal_pitchyaw`, issue
12) goes through MAVSDK's gimbal plugin with the pymavlink adapter's contract (`link.gimbal`).
"""

from __future__ import annotations

import asyncio
import logging
import math
import threading

from mavsdk.asyncio import ComponentType, Configuration, Mavsdk, MavsdkError
from mavsdk.asyncio.plugins.action import ActionAsync, ActionError, ActionResult
from mavsdk.asyncio.plugins.gimbal import ControlMode, GimbalAsync, GimbalError, GimbalMode, SendMode
from mavsdk.asyncio.plugins.offboard import (
    AccelerationNed,
    OffboardAsync,
    OffboardError,
    OffboardResult,
    PositionNedYaw,
    VelocityNedYaw,
)
from mavsdk.asyncio.plugins.param import ParamAsync, ParamError, ParamResult
from mavsdk.asyncio.plugins.telemetry import FlightMode, TelemetryAsync, TelemetryError

from link.config import LinkConfig
from link.connection_strings import parse_connection_string
from link.geodetic import GeodeticError, GeodeticOrigin, geodetic_to_enu
from link.gimbal import PitchYaw, pitchyaw_args
from link.offboard_session import FAILSAFE_TEXT_WINDOW_S, OFFBOARD_QUIET_S  # the same takeover rule
from link.params import ParamReadResult, check_param_id
from link.frames import enu_to_ned, ned_to_enu, paper_tilt_from_attitude, yaw_enu_to_ned, yaw_ned_to_enu
from link.ports import (
    Clock,
    CommandDenied,
    CommandFailed,
    CommandTimeout,
    CommandUnsupported,
    Flavour,
    POLL_S,
    InvalidSetpoint,
    LandedState,
    LinkConfigError,
    LinkError,
    NotReady,
    OperatorTookOver,
    Telemetry,
    SetpointEnu,
    check_takeoff_alt_m,
    check_vector3,
)

_log = logging.getLogger("link")

ORIGIN_RETRY_S = 2.0  # GPS_GLOBAL_ORIGIN asked for again this often until PX4 answers
# After offboard.start() the mode stream may still report the previous mode for a heartbeat or
# two; a mode other than OFFBOARD counts as a takeover once OFFBOARD was seen, or after this long.
MODE_STREAM_LAG_S = 2.0


# MAVSDK's FlightMode -> the PX4 mode names the pymavlink adapter reports.
_MODE_NAMES = {
    FlightMode.READY: "AUTO.READY", FlightMode.TAKEOFF: "AUTO.TAKEOFF", FlightMode.HOLD: "AUTO.LOITER",
    FlightMode.MISSION: "AUTO.MISSION", FlightMode.RETURN_TO_LAUNCH: "AUTO.RTL", FlightMode.LAND: "AUTO.LAND",
    FlightMode.OFFBOARD: "OFFBOARD", FlightMode.FOLLOW_ME: "AUTO.FOLLOW_TARGET", FlightMode.MANUAL: "MANUAL",
    FlightMode.ALTCTL: "ALTCTL", FlightMode.POSCTL: "POSCTL", FlightMode.ACRO: "ACRO",
    FlightMode.STABILIZED: "STABILIZED", FlightMode.RATTITUDE: "RATTITUDE",
}


def mavsdk_url(connect: str) -> str:
    """Our connection string -> MAVSDK's URL (``udpin:0.0.0.0:14540`` -> ``udpin://0.0.0.0:14540``)."""
    spec = parse_connection_string(connect)
    if spec.kind in ("udpin", "udpout"):
        return f"{spec.kind}://{spec.host}:{spec.port}"
    if spec.kind == "tcp":
        return f"tcpout://{spec.host}:{spec.port}"
    if spec.kind == "serial":
        return f"serial://{spec.device}:{spec.baud}"
    raise LinkConfigError(f"link.connect: MAVSDK cannot open {connect!r} (udpin, udpout, tcp or serial)")


def _map_error(exc: Exception, what: str) -> LinkError:
    """MAVSDK's ActionError/OffboardError -> our typed errors (the MAVSDK result in the text)."""
    result = getattr(exc, "result", None)
    name = getattr(result, "name", str(result))
    code = int(result) if result is not None else -1
    if result in (ActionResult.TIMEOUT, OffboardResult.TIMEOUT) and isinstance(exc, (ActionError, OffboardError)):
        return CommandTimeout(0, 1, 0.0)
    if isinstance(exc, ActionError):
        if result == ActionResult.UNSUPPORTED:
            return CommandUnsupported(0, code, f"{what}: {name}")
        if result == ActionResult.FAILED:
            return CommandFailed(0, code, f"{what}: {name}")
        if result in (ActionResult.NO_SYSTEM, ActionResult.CONNECTION_ERROR):
            return NotReady(f"{what}: {name}")
        return CommandDenied(0, code, f"{what}: {name}")
    if isinstance(exc, OffboardError):
        if result in (OffboardResult.NO_SYSTEM, OffboardResult.CONNECTION_ERROR, OffboardResult.NO_SETPOINT_SET):
            return NotReady(f"{what}: {name}")
        if result == OffboardResult.FAILED:
            return CommandFailed(0, code, f"{what}: {name}")
        return CommandDenied(0, code, f"{what}: {name}")
    return LinkError(f"{what}: {exc}")


class MavsdkAutopilot:
    """`link.ports.Autopilot` over MAVSDK (PX4).

    Parameters
    ----------
    config : LinkConfig
        ``connect`` is converted to a MAVSDK URL; ``own_compid`` is our component id.
    clock : Clock
        Every wait polls through it (a real clock in practice: MAVSDK runs in real time).
    """

    def __init__(self, config: LinkConfig, clock: Clock) -> None:
        if config.autopilot == "ardupilot":
            raise LinkConfigError("link.autopilot: the MAVSDK adapter drives PX4 only; use the pymavlink adapter")
        self.config = config
        self.clock = clock
        self._url = mavsdk_url(config.connect)
        self._loop = asyncio.new_event_loop()
        self._thread = threading.Thread(target=self._loop.run_forever, name="mavsdk-loop", daemon=True)
        self._thread.start()
        self._mavsdk = None
        self._system = None
        self._action = self._offboard = self._telemetry = None
        self._param = None
        self._gimbal = None
        self._gimbal_pending = None  # the last set_angles submitted
        self._gimbal_controlled: set[int] = set()  # gimbal ids we took primary control of
        self._tasks: list = []
        self._latest: dict = {}
        self.in_control = False
        self.operator_took_over = False
        self._pending = None
        self._closed = False
        self._origin: GeodeticOrigin | None = None
        self.takeover_cause = ""  # "", operator, offboard_loss, autopilot_failsafe
        self._offboard_seen = False  # OFFBOARD reported since start_offboard (the mode stream lags)
        self._t_offboard_start_s = -math.inf
        self._failsafe_text: tuple[float, str] | None = None
        self._t_takeover_s = -math.inf
        self._t_setpoint_s = -math.inf

    # ------------------------------------------------------------------ loop plumbing
    def _submit(self, coro):
        if self._closed:
            coro.close()
            raise LinkError("MAVSDK adapter is closed")
        return asyncio.run_coroutine_threadsafe(coro, self._loop)

    def _call(self, coro, timeout_s: float, what: str):
        fut = self._submit(coro)
        deadline = self.clock.now() + timeout_s
        while not fut.done():
            if self.clock.now() >= deadline:
                fut.cancel()
                raise CommandTimeout(0, 1, timeout_s)
            self.clock.sleep(POLL_S)
        try:
            return fut.result()
        except (ActionError, OffboardError) as exc:
            raise _map_error(exc, what) from exc
        except MavsdkError as exc:
            raise LinkError(f"{what}: {exc}") from exc

    @property
    def _timeout_s(self) -> float:
        return self.config.command_timeout_s * (self.config.command_retries + 1)

    # ------------------------------------------------------------------ connection and telemetry
    async def _autopilot_system(self, timeout_s: float):
        """The first autopilot MAVSDK discovers that is not the configured car (``link.target_sysid``).

        MAVSDK's own ``first_autopilot`` takes whichever system with a component 1 speaks first:
        a car beacon on the same link (sysid 2, compid 1) can be it, and the vehicle is never flown.
        """
        loop = asyncio.get_running_loop()
        end = loop.time() + timeout_s
        while loop.time() < end:
            for system in await self._mavsdk.get_systems():
                if await system.has_autopilot() and await system.get_system_id() != self.config.target_sysid:
                    return system
            await asyncio.sleep(0.05)
        return None

    async def _connect(self, timeout_s: float):
        cfg = Configuration.create_with_component_type(ComponentType.COMPANION_COMPUTER)
        cfg.component_id = self.config.own_compid
        if self.config.own_sysid:
            cfg.system_id = self.config.own_sysid
        self._mavsdk = Mavsdk(cfg)
        await self._mavsdk.add_any_connection(self._url)
        system = await self._autopilot_system(timeout_s)
        if system is None:
            return False
        self._system = system
        self._action = ActionAsync(system)
        self._offboard = OffboardAsync(system)
        self._telemetry = TelemetryAsync(system)
        self._param = ParamAsync(system)
        self._gimbal = GimbalAsync(system)
        t = self._telemetry
        for name, gen in (("pv", t.subscribe_position_velocity_ned()), ("att", t.subscribe_attitude_euler()),
                          ("rates", t.subscribe_attitude_angular_velocity_body()), ("armed", t.subscribe_armed()),
                          ("mode", t.subscribe_flight_mode()), ("landed", t.subscribe_landed_state()),
                          ("battery", t.subscribe_battery()), ("health", t.subscribe_health()),
                          ("home", t.subscribe_home()), ("text", t.subscribe_status_text())):
            self._tasks.append(asyncio.ensure_future(self._pump(name, gen)))
        self._tasks.append(asyncio.ensure_future(self._ask_origin()))
        return True

    async def _ask_origin(self) -> None:
        while self._origin is None:
            try:
                o = await self._telemetry.get_gps_global_origin()
                origin = GeodeticOrigin(float(o.latitude_deg), float(o.longitude_deg), float(o.altitude_m))
            except (TelemetryError, GeodeticError, TypeError, ValueError) as exc:
                _log.debug("GPS_GLOBAL_ORIGIN not yet: %s", exc)
                await asyncio.sleep(ORIGIN_RETRY_S)
                continue
            self._origin = origin
            _log.info("local origin %.7f, %.7f, %.1f m (GPS_GLOBAL_ORIGIN)", origin.lat_deg, origin.lon_deg,
                      origin.alt_m)

    async def _pump(self, name: str, gen) -> None:
        async for value in gen:
            t = self.clock.now()
            self._latest[name] = (t, value)
            if name == "mode":
                self._on_mode(value, t)
            elif name == "text":
                self._on_text(str(value.text), t)

    def _on_mode(self, mode, t: float) -> None:
        if not self.in_control:
            return
        if mode == FlightMode.OFFBOARD:
            self._offboard_seen = True
            return
        if not self._offboard_seen and t - self._t_offboard_start_s < MODE_STREAM_LAG_S:
            return  # the mode stream has not caught up with offboard.start() yet
        self.in_control = False
        self.operator_took_over = True
        self._t_takeover_s = t
        text = self._failsafe_text
        if text is not None and t - text[0] <= FAILSAFE_TEXT_WINDOW_S:
            self.takeover_cause = self._failsafe_cause(t)
            _log.warning("autopilot failsafe (%s): mode %s while we were in control: stopping", self.takeover_cause,
                         _MODE_NAMES.get(mode, mode))
        else:
            self.takeover_cause = "operator"
            _log.warning("mode changed to %s by the operator (RC/GCS) while we were in control: stopping",
                         _MODE_NAMES.get(mode, mode))

    def _on_text(self, text: str, t: float) -> None:
        _log.info("autopilot: %s", text)
        if "failsafe" not in text.lower():
            return
        self._failsafe_text = (t, text.lower())
        # The text may follow the mode change: correct the cause then.
        if self.takeover_cause == "operator" and t - self._t_takeover_s <= FAILSAFE_TEXT_WINDOW_S:
            self.takeover_cause = self._failsafe_cause(t)
            _log.warning("the takeover was the autopilot's failsafe (%s)", self.takeover_cause)

    def _failsafe_cause(self, now_s: float) -> str:
        text = self._failsafe_text[1] if self._failsafe_text is not None else ""
        if "offboard" in text or now_s - self._t_setpoint_s > OFFBOARD_QUIET_S:
            return "offboard_loss"
        return "autopilot_failsafe"

    @property
    def origin(self) -> GeodeticOrigin | None:
        """The local frame's geodetic origin (PX4's GPS_GLOBAL_ORIGIN), None until known."""
        return self._origin

    def _value(self, name: str):
        item = self._latest.get(name)
        return item[1] if item is not None else None

    def poll(self) -> None:
        """Nothing to do: MAVSDK's own threads receive; telemetry is pumped on the private loop."""
        return None

    def wait_ready(self, timeout_s: float) -> None:
        """Connect (first call), then wait for position and MAVSDK's health ``is_armable``."""
        deadline = self.clock.now() + timeout_s
        if self._system is None:
            if not self._call(self._connect(timeout_s), timeout_s + 1.0, "connect"):
                raise NotReady(f"not ready after {timeout_s:g} s: no autopilot on {self._url}")
        while True:
            health = self._value("health")
            ok = self._value("pv") is not None and health is not None and health.is_local_position_ok
            if ok and (health.is_armable or bool(self._value("armed"))):
                return
            if self.clock.now() >= deadline:
                raise NotReady(f"not ready after {timeout_s:g} s: no valid local position / not armable")
            self.clock.sleep(POLL_S * 4)

    def _require(self) -> None:
        if self._system is None:
            raise NotReady("no autopilot yet (call wait_ready first)")

    # ------------------------------------------------------------------ actions
    def _wait_armed(self, armed: bool, what: str) -> None:
        """Until the armed telemetry says ``armed`` (MAVSDK's action returns on the ACK, before
        the next HEARTBEAT): like the pymavlink adapter, an action returns once it shows."""
        deadline = self.clock.now() + self._timeout_s
        while bool(self._value("armed")) is not armed:
            if self.clock.now() >= deadline:
                raise NotReady(f"{what}: accepted, but the vehicle still reports {'dis' if armed else ''}armed "
                               f"after {self._timeout_s:g} s")
            self.clock.sleep(POLL_S)

    def arm(self) -> None:
        self._require()
        self._call(self._action.arm(), self._timeout_s, "arm")
        self._wait_armed(True, "arm")

    def disarm(self, force: bool = False) -> None:
        self._require()
        self.in_control = False
        self._call(self._action.kill() if force else self._action.disarm(), self._timeout_s, "disarm")
        self._wait_armed(False, "disarm")

    def takeoff(self, alt_m: float) -> None:
        alt_m = check_takeoff_alt_m(alt_m)
        self._require()
        if not self._value("armed"):
            raise NotReady("takeoff needs an armed vehicle")
        self._call(self._action.set_takeoff_altitude(alt_m), self._timeout_s, "set_takeoff_altitude")
        self._call(self._action.takeoff(), self._timeout_s, "takeoff")

    def _leave(self, coro, what: str) -> None:
        self.in_control = False
        self._call(coro, self._timeout_s, what)

    def land(self) -> None:
        self._require()
        self._leave(self._action.land(), "land")

    def hold(self) -> None:
        self._require()
        self._leave(self._action.hold(), "hold")

    def return_to_launch(self) -> None:
        self._require()
        self._leave(self._action.return_to_launch(), "return_to_launch")

    def start_offboard(self, hold_position_enu_m=None) -> None:
        """Set a first setpoint (``hold_position_enu_m``, the companion's gated hold point, else
        here; current heading), then ``offboard.start()``."""
        self._require()
        pv = self._value("pv")
        if pv is None:
            raise NotReady("offboard needs a valid local position")
        hold = check_vector3("hold_position_enu_m", hold_position_enu_m)
        self.operator_took_over = False
        self.takeover_cause = ""
        self._offboard_seen = self._value("mode") == FlightMode.OFFBOARD
        self._t_offboard_start_s = self.clock.now()
        if hold is not None:
            n, e, d = enu_to_ned(hold)
            here = PositionNedYaw(float(n), float(e), float(d), self._yaw_ned_deg())
        else:
            here = PositionNedYaw(pv.position.north_m, pv.position.east_m, pv.position.down_m, self._yaw_ned_deg())
        self._call(self._offboard.set_position_ned(here), self._timeout_s, "offboard setpoint")
        self._call(self._offboard.start(), self._timeout_s, "offboard start")
        self.in_control = True

    def stop_offboard(self) -> None:
        """``offboard.stop()``: MAVSDK would otherwise keep re-sending the last setpoint."""
        if self._system is None or not self.in_control:
            self.in_control = False
            return
        self.in_control = False
        self._call(self._offboard.stop(), self._timeout_s, "offboard stop")

    def _yaw_ned_deg(self) -> float:
        att = self._value("att")
        return float(att.yaw_deg) if att is not None and math.isfinite(att.yaw_deg) else 0.0

    def send_setpoint(self, setpoint: SetpointEnu) -> None:
        """Offboard setpoint through MAVSDK's NED setters (submitted without waiting).

        An error of the previous submission is raised on the next call.
        """
        sp = setpoint.checked()
        vecs = {name: enu_to_ned(v) for name, v in (("position_enu_m", sp.position_m),
                                                     ("velocity_enu_m_s", sp.velocity_m_s),
                                                     ("accel_enu_m_s2", sp.accel_m_s2)) if v is not None}
        if sp.yaw_rate_rad_s is not None:
            raise InvalidSetpoint("MAVSDK NED offboard setpoints take an absolute yaw, not a yaw rate")
        yaw_rad = sp.yaw_rad
        if not vecs:
            raise InvalidSetpoint("a MAVSDK setpoint needs a position, velocity or acceleration")
        if self.operator_took_over:
            raise OperatorTookOver("the operator took over, not sending setpoints")
        self._require()
        if self._pending is not None and self._pending.done():
            exc = self._pending.exception()
            self._pending = None
            if exc is not None:
                raise _map_error(exc, "offboard setpoint")
        yaw_deg = math.degrees(yaw_enu_to_ned(yaw_rad)) if yaw_rad is not None else self._yaw_ned_deg()
        p, v, a = vecs.get("position_enu_m"), vecs.get("velocity_enu_m_s"), vecs.get("accel_enu_m_s2")
        ob = self._offboard
        pos = PositionNedYaw(*map(float, p), yaw_deg) if p is not None else None
        vel = VelocityNedYaw(*map(float, v), yaw_deg) if v is not None else None
        acc = AccelerationNed(*map(float, a)) if a is not None else None
        if pos is not None and vel is not None and acc is not None:
            coro = ob.set_position_velocity_acceleration_ned(pos, vel, acc)
        elif pos is not None and vel is not None:
            coro = ob.set_position_velocity_ned(pos, vel)
        elif pos is not None and acc is None:
            coro = ob.set_position_ned(pos)
        elif vel is not None and pos is None and acc is None:
            coro = ob.set_velocity_ned(vel)
        elif acc is not None and pos is None and vel is None:
            coro = ob.set_acceleration_ned(acc)
        else:
            raise InvalidSetpoint("MAVSDK has no setter for this field combination (position+acceleration, "
                                  "velocity+acceleration)")
        self._pending = self._submit(coro)
        self._t_setpoint_s = self.clock.now()

    # ------------------------------------------------------------------ gimbal
    def send_gimbal_pitchyaw(self, pitch_rad: float, yaw_enu_rad: float, gimbal_device_id: int = 0) -> None:
        """Point the gimbal: the pymavlink adapter's contract (`link.gimbal`: pitch from the horizon,
        positive up; yaw an earth-frame ENU angle; InvalidGimbalCommand, nothing sent, when not
        finite or out of range; NotReady before the autopilot is found), through MAVSDK's gimbal plugin.

        The first command to a gimbal takes primary control of it (``take_control``, i.e.
        MAV_CMD_DO_GIMBAL_MANAGER_CONFIGURE: PX4's manager follows only the client in control;
        a refusal is logged once and the angles are sent anyway), then ``set_angles`` in
        ``GimbalMode.YAW_LOCK`` (earth-frame yaw) and ``SendMode.STREAM`` (GIMBAL_MANAGER_SET_ATTITUDE,
        no ACK: a high-rate aim, like the pymavlink adapter's GIMBAL_MANAGER_SET_PITCHYAW).
        ``gimbal_device_id`` is MAVSDK's gimbal id (0: the first/all, as MAVLink's 0). Submitted
        without waiting; a command still in flight makes this one dropped (the next aim follows
        within a cycle), and the previous one's error is raised here as a LinkError.
        """
        yaw_ned = yaw_enu_to_ned(float(yaw_enu_rad)) if math.isfinite(yaw_enu_rad) else math.nan
        fields = pitchyaw_args(0, 0, PitchYaw(float(pitch_rad), yaw_ned, gimbal_device_id))  # validates
        gimbal_id, pitch, yaw = fields[3], fields[4], fields[5]
        self._require()
        pending = self._gimbal_pending
        if pending is not None:
            if not pending.done():
                return
            self._gimbal_pending = None
            exc = pending.exception()
            if exc is not None:
                raise LinkError(f"gimbal command: {exc}") from exc
        self._gimbal_pending = self._submit(self._aim_gimbal(gimbal_id, math.degrees(pitch), math.degrees(yaw)))

    async def _aim_gimbal(self, gimbal_id: int, pitch_deg: float, yaw_deg: float) -> None:
        g = self._gimbal
        if gimbal_id not in self._gimbal_controlled:
            self._gimbal_controlled.add(gimbal_id)
            try:
                await g.take_control(gimbal_id, ControlMode.PRIMARY)
            except GimbalError as exc:
                _log.warning("gimbal %d: taking control refused (%s); sending the angles anyway", gimbal_id, exc)
        await g.set_angles(gimbal_id, 0.0, pitch_deg, yaw_deg, GimbalMode.YAW_LOCK, SendMode.STREAM)

    # ------------------------------------------------------------------ state
    @property
    def mode(self) -> str:
        m = self._value("mode")
        return _MODE_NAMES.get(m, "") if m is not None else ""

    @property
    def armed(self) -> bool:
        return bool(self._value("armed"))

    async def _read_params(self, names: tuple[str, ...], out: ParamReadResult) -> None:
        for name in names:
            out.requests += 1
            try:
                out.values[name] = float(await self._param.get_param_float(name))
                continue
            except ParamError as exc:
                if exc.result not in (ParamResult.WRONG_TYPE, ParamResult.TYPE_MISMATCH):
                    continue  # not found, timeout, ...: missing
            try:
                out.values[name] = float(await self._param.get_param_int(name))
            except ParamError:
                continue

    def read_params(self, names, timeout_s: float = 3.0) -> ParamReadResult:
        """Read parameters through MAVSDK's param plugin (float, else int), at most ``timeout_s``
        for all of them; the names not read are ``missing``."""
        self._require()
        names = tuple(check_param_id(n) for n in names)
        out = ParamReadResult()
        try:
            self._call(self._read_params(names, out), timeout_s, "read parameters")
        except CommandTimeout:
            _log.info("MAVSDK parameter read: %d of %d answered within %g s", len(out.values), len(names), timeout_s)
        out.missing = tuple(n for n in names if n not in out.values)
        return out

    def telemetry(self) -> Telemetry:
        kw = {}
        item = self._latest.get("pv")
        if item is not None:
            t, pv = item
            kw.update(t_position_s=t,
                      position_enu_m=ned_to_enu([pv.position.north_m, pv.position.east_m, pv.position.down_m]),
                      velocity_enu_m_s=ned_to_enu([pv.velocity.north_m_s, pv.velocity.east_m_s, pv.velocity.down_m_s]))
        item = self._latest.get("att")
        if item is not None:
            t, att = item
            roll, pitch, yaw = (math.radians(x) for x in (att.roll_deg, att.pitch_deg, att.yaw_deg))
            rates = self._value("rates")
            p, q, r = (rates.roll_rad_s, rates.pitch_rad_s, rates.yaw_rad_s) if rates is not None else (0.0, 0.0, 0.0)
            rates_ok = all(math.isfinite(x) for x in (p, q, r))
            kw.update(t_attitude_s=t, roll_rad=roll, pitch_rad=pitch, yaw_enu_rad=yaw_ned_to_enu(yaw),
                      tilt=paper_tilt_from_attitude(roll, pitch, yaw, *((p, q, r) if rates_ok else (0.0, 0.0, 0.0))))
        battery = self._value("battery")
        if battery is not None:
            kw.update(battery_voltage_v=float(battery.voltage_v), battery_remaining_pct=float(battery.remaining_percent))
        landed = self._value("landed")
        origin = self._origin
        if origin is not None:
            kw.update(origin_lat_deg=origin.lat_deg, origin_lon_deg=origin.lon_deg, origin_alt_m=origin.alt_m)
            home = self._value("home")
            if home is not None:
                try:
                    kw["home_enu_m"] = geodetic_to_enu(float(home.latitude_deg), float(home.longitude_deg),
                                                       float(home.absolute_altitude_m), origin)
                except GeodeticError:
                    pass  # no home yet (NaN): the local origin stands in, as with the pymavlink adapter
        if self._latest:
            # MAVSDK hides HEARTBEAT; the newest telemetry of any kind stands in for link liveness.
            kw["t_heartbeat_s"] = max(t for t, _ in self._latest.values())
        return Telemetry(
            t_s=self.clock.now(), connected=self._system is not None, flavour=Flavour.PX4, armed=self.armed,
            mode=self.mode, landed_state=LandedState(int(landed)) if landed is not None else LandedState.UNDEFINED,
            in_control=self.in_control, operator_took_over=self.operator_took_over,
            takeover_cause=self.takeover_cause, **kw,
        )

    def close(self) -> None:
        if self._closed:
            return

        async def _shutdown():
            for task in self._tasks:
                task.cancel()
            await asyncio.gather(*self._tasks, return_exceptions=True)
            if self._mavsdk is not None:
                self._mavsdk.destroy()

        try:
            asyncio.run_coroutine_threadsafe(_shutdown(), self._loop).result(timeout=5.0)
        except (TimeoutError, MavsdkError, RuntimeError) as exc:
            _log.warning("MAVSDK shutdown: %s", exc)
        self._closed = True
        self._loop.call_soon_threadsafe(self._loop.stop)
        self._thread.join(timeout=5.0)
