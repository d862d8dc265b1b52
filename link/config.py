"""`LinkConfig`: how to reach the autopilot and the car, and how to talk to them (DESIGN.md §5).

Defaults live here and nowhere else. `companion.config` checks it the one way every section is
checked (``RANGES``, ``Literal`` choices, ``validate()``), so a bad value fails with the key's
name before anything opens a socket.
"""

from __future__ import annotations

import math
import typing
from dataclasses import dataclass
from typing import ClassVar, Literal

AutopilotChoice = Literal["auto", "px4", "ardupilot"]
Api = Literal["pymavlink", "mavsdk"]  # the Autopilot adapter: link.mavlink_autopilot, link.mavsdk_autopilot
AUTOPILOT_CHOICES: tuple[str, ...] = typing.get_args(AutopilotChoice)
API_CHOICES: tuple[str, ...] = typing.get_args(Api)
MAX_SETPOINT_RATE_HZ = 200.0  # PX4 and ArduCopter run their position loops at <= 400 Hz; more is noise
MAX_STREAM_RATE_HZ = 500.0  # a telemetry rate no autopilot sustains on a companion link


def _check_connection(name: str, text: str) -> None:
    # Imported here: the parser lives with the transports, which load pymavlink's codec.
    from link.connection_strings import parse_connection_string
    from link.ports import ConnectionStringError

    try:
        parse_connection_string(text)
    except ConnectionStringError as exc:
        raise ValueError(f"{name}: {exc}") from None

# What the companion needs, and at what rate (Hz), by MAVLink message name; 0 Hz asks the autopilot
# to stop a stream (SET_MESSAGE_INTERVAL -1): those it streams by default that the companion never
# reads (its telemetry reducer folds none of them), bandwidth a telemetry radio can use (issue 10).
# GLOBAL_POSITION_INT: the car's is read (link.target_sources, another system), the autopilot's
# never (the origin comes from GPS_GLOBAL_ORIGIN / HOME_POSITION): stopped too (issue 9).
DEFAULT_STREAM_RATES_HZ = (
    ("LOCAL_POSITION_NED", 50.0),
    ("ATTITUDE", 50.0),
    ("GLOBAL_POSITION_INT", 0.0),
    ("EXTENDED_SYS_STATE", 2.0),
    ("SYS_STATUS", 1.0),
    ("HOME_POSITION", 0.5),
    ("ATTITUDE_QUATERNION", 0.0),
    ("ODOMETRY", 0.0),
    ("GPS_RAW_INT", 0.0),
    ("VFR_HUD", 0.0),
    ("BATTERY_STATUS", 0.0),
    ("SYSTEM_TIME", 0.0),
)


@dataclass(frozen=True)
class LinkConfig:
    """Link settings.

    Attributes
    ----------
    connect : str
        Autopilot connection string (``udpin:0.0.0.0:14540``, ``udpout:host:port``,
        ``tcp:host:port``, ``/dev/ttyAMA0:921600``, ``pipe:NAME``).
    target : str
        Car connection string; ``""`` means the same link as the autopilot.
    autopilot : str
        ``auto`` (from HEARTBEAT.autopilot), ``px4`` or ``ardupilot``.
    api : str
        The `Autopilot` adapter: ``pymavlink`` (PX4 and ArduPilot) or ``mavsdk`` (PX4 only;
        MAVSDK owns the autopilot's connection, so ``target`` must name the car's own link).
    own_sysid : int
        Our system id; 0 means "the vehicle's" (learned from its heartbeat).
    own_compid : int
        Our component id (191 = MAV_COMP_ID_ONBOARD_COMPUTER).
    target_sysid, target_compid : int
        The car's MAVLink identity.
    stream_rates_hz : tuple of (message name, Hz)
        Requested with SET_MESSAGE_INTERVAL once the autopilot is seen (0 Hz: stop the stream).
    command_timeout_s : float
        How long to wait for each COMMAND_ACK.
    command_retries : int
        Resends after the first attempt (confirmation incremented each time).
    signing_key_file : str
        MAVLink 2 signing key (32 raw bytes, 64 hex characters, or a passphrase hashed with
        SHA-256 like MAVProxy's ``signing setup``); ``""`` means unsigned.
    target_signing_key_file : str
        Signing key of the car's own link (``target``); ``""`` means the same key as the
        autopilot's. Every car frame must then be signed with it (unsigned ones are counted and
        dropped). Must be empty when the car is on the autopilot's link (one link, one key).
    setpoint_rate_hz : float
        SET_POSITION_TARGET_LOCAL_NED rate, at least 20 Hz.
    tlog_path : str
        Record raw traffic here (pymavlink .tlog); ``""`` means no recording.
    heartbeat_rate_hz : float
        Our HEARTBEAT rate (1 Hz by MAVLink convention).
    offboard_prestream_s : float
        PX4: how long setpoints stream before the switch to OFFBOARD.
    """

    connect: str = "udpin:0.0.0.0:14540"
    target: str = ""
    autopilot: AutopilotChoice = "auto"
    api: Api = "pymavlink"
    own_sysid: int = 0
    own_compid: int = 191
    target_sysid: int = 2
    target_compid: int = 1
    stream_rates_hz: tuple = DEFAULT_STREAM_RATES_HZ
    command_timeout_s: float = 1.0
    command_retries: int = 3
    signing_key_file: str = ""
    target_signing_key_file: str = ""
    setpoint_rate_hz: float = 50.0
    tlog_path: str = ""
    heartbeat_rate_hz: float = 1.0
    offboard_prestream_s: float = 1.0

    # Physical ranges (issue 8): beyond them the loop would spin (a rate of 1e9 Hz), a command
    # wait would hang for hours, or the autopilot would be flooded.
    RANGES: ClassVar[dict[str, str]] = {
        "own_sysid": "[0, 255]", "own_compid": "[1, 255]", "target_sysid": "[1, 255]", "target_compid": "[0, 255]",
        "command_timeout_s": "[0.05, 30]", "command_retries": "[0, 20]",
        "setpoint_rate_hz": f"[20, {MAX_SETPOINT_RATE_HZ:g}]", "heartbeat_rate_hz": "[0.2, 50]",
        "offboard_prestream_s": "[0, 10]",
    }

    def validate(self) -> None:
        if not self.connect:
            raise ValueError("connect: must not be empty")
        for name in ("connect", "target"):
            if getattr(self, name):
                _check_connection(name, getattr(self, name))
        if self.api == "mavsdk" and self.autopilot == "ardupilot":
            raise ValueError("api: mavsdk drives PX4 only; use link.api: pymavlink for ArduPilot")
        if self.api == "mavsdk" and self.car_on_autopilot_link:
            raise ValueError("api: mavsdk owns the autopilot's connection; set link.target to the car's "
                             "own link (different from link.connect)")
        if self.target_signing_key_file and self.car_on_autopilot_link:
            raise ValueError("target_signing_key_file: the car is on the autopilot's link, which is "
                             "signed with link.signing_key_file (set link.target to give the car its own link)")
        for i, item in enumerate(self.stream_rates_hz):
            ok = (
                isinstance(item, tuple) and len(item) == 2 and isinstance(item[0], str)
                and isinstance(item[1], (int, float)) and not isinstance(item[1], bool)
                and math.isfinite(item[1]) and 0.0 <= item[1] <= MAX_STREAM_RATE_HZ
            )
            if not ok:
                raise ValueError(
                    f"stream_rates_hz[{i}]: expected (message name, 0..{MAX_STREAM_RATE_HZ:g} Hz), got {item!r}")

    @property
    def target_connect(self) -> str:
        """The car's connection string (the autopilot's when ``target`` is empty)."""
        return self.target or self.connect

    @property
    def car_on_autopilot_link(self) -> bool:
        return not self.target or self.target == self.connect

    @property
    def target_key_file(self) -> str:
        """The car link's signing key file ("" when unsigned)."""
        return self.target_signing_key_file or self.signing_key_file
