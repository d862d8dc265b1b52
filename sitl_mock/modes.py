"""Flight modes of the two autopilot flavours: names, custom_mode encodings, behaviours.

Encodings are the real stacks' (issue 3): PX4 packs ``main_mode << 16 | sub_mode << 24`` into
HEARTBEAT.custom_mode (px4_custom_mode.h); ArduCopter sends its mode number (STABILIZE 0,
GUIDED 4, LOITER 5, RTL 6, LAND 9, BRAKE 17, ...). The autopilot logic works on
:class:`Behaviour`, so the same takeoff/land/hold code serves both flavours.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass
from types import MappingProxyType
from typing import Mapping

from sitl_mock import codec


class ModeError(ValueError):
    """An unknown flavour, mode name or custom_mode value."""


class Behaviour(enum.Enum):
    """What the mock's autopilot does in a mode (several mode names share one behaviour)."""

    MANUAL = "manual"  # no position control: on the ground it idles; in the air it holds (no RC)
    HOLD = "hold"  # hold position (PX4 AUTO.LOITER/POSCTL, ArduPilot LOITER/POSHOLD)
    BRAKE = "brake"  # stop and hold (ArduPilot BRAKE)
    TAKEOFF = "takeoff"  # climb to the takeoff altitude
    LAND = "land"  # descend, disarm on touchdown
    RTL = "rtl"  # climb, fly home, land
    OFFBOARD = "offboard"  # follow external setpoints (PX4 OFFBOARD, ArduPilot GUIDED)


# PX4 main modes and AUTO sub modes (PX4-Autopilot src/modules/commander/px4_custom_mode.h).
PX4_MAIN_MANUAL = 1
PX4_MAIN_ALTCTL = 2
PX4_MAIN_POSCTL = 3
PX4_MAIN_AUTO = 4
PX4_MAIN_ACRO = 5
PX4_MAIN_OFFBOARD = 6
PX4_MAIN_STABILIZED = 7
PX4_SUB_AUTO_READY = 1
PX4_SUB_AUTO_TAKEOFF = 2
PX4_SUB_AUTO_LOITER = 3
PX4_SUB_AUTO_MISSION = 4
PX4_SUB_AUTO_RTL = 5
PX4_SUB_AUTO_LAND = 6


def px4_custom_mode(main_mode: int, sub_mode: int = 0) -> int:
    """PX4's HEARTBEAT.custom_mode: ``main << 16 | sub << 24`` (uint32)."""
    return ((int(main_mode) & 0xFF) << 16) | ((int(sub_mode) & 0xFF) << 24)


@dataclass(frozen=True)
class ModeSpec:
    """One flight mode of a flavour.

    Attributes
    ----------
    name : str
        The name ground stations show (``"OFFBOARD"``, ``"AUTO.LOITER"``, ``"GUIDED"``).
    custom_mode : int
        HEARTBEAT.custom_mode value.
    behaviour : Behaviour
        What the mock does in it.
    armable : bool
        Whether arming is allowed in this mode.
    """

    name: str
    custom_mode: int
    behaviour: Behaviour
    armable: bool = True


@dataclass(frozen=True)
class Flavour:
    """An autopilot flavour: HEARTBEAT identity, mode table and failsafe mode choices."""

    name: str
    mav_autopilot: int
    dialect: str
    modes: Mapping[str, ModeSpec]
    initial_mode: str
    hold_mode: str
    takeoff_mode: str
    land_mode: str
    rtl_mode: str
    offboard_mode: str

    def spec(self, name: str) -> ModeSpec:
        """The mode called ``name`` (case-insensitive); raises :class:`ModeError`."""
        try:
            return self.modes[name.upper()]
        except KeyError:
            raise ModeError(f"{self.name} has no mode {name!r}; known: {', '.join(self.modes)}") from None

    def from_custom_mode(self, custom_mode: int) -> ModeSpec:
        """The mode a HEARTBEAT/SET_MODE custom_mode value means; raises :class:`ModeError`."""
        value = int(custom_mode) & 0xFFFFFFFF
        for spec in self.modes.values():
            if spec.custom_mode == value:
                return spec
        raise ModeError(f"{self.name}: unknown custom_mode {value:#x}")

    def from_do_set_mode(self, param1: float, param2: float, param3: float) -> ModeSpec:
        """Decode MAV_CMD_DO_SET_MODE parameters into a mode; raises :class:`ModeError`.

        param1 is a base mode that must have MAV_MODE_FLAG_CUSTOM_MODE_ENABLED (clients send
        e.g. 129 = custom | armed, so only that bit is tested). PX4: param2 main, param3 sub
        mode; ArduPilot: param2 is the mode number.
        """
        if not _finite(param1) or not (int(param1) & codec.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED):
            raise ModeError(f"DO_SET_MODE base mode {param1} lacks MAV_MODE_FLAG_CUSTOM_MODE_ENABLED")
        if not _finite(param2):
            raise ModeError("DO_SET_MODE custom mode is not a number")
        if self.name == "px4":
            sub = int(param3) if _finite(param3) else 0
            main = int(param2)
            if main == PX4_MAIN_AUTO and sub == 0:
                sub = PX4_SUB_AUTO_LOITER
            return self.from_custom_mode(px4_custom_mode(main, sub))
        return self.from_custom_mode(int(param2))


def _finite(x: float) -> bool:
    return math.isfinite(x)


def _table(specs: list[ModeSpec]) -> Mapping[str, ModeSpec]:
    return MappingProxyType({s.name: s for s in specs})


PX4 = Flavour(
    name="px4",
    mav_autopilot=codec.MAV_AUTOPILOT_PX4,
    dialect="common",
    modes=_table([
        ModeSpec("MANUAL", px4_custom_mode(PX4_MAIN_MANUAL), Behaviour.MANUAL),
        ModeSpec("ALTCTL", px4_custom_mode(PX4_MAIN_ALTCTL), Behaviour.HOLD),
        ModeSpec("POSCTL", px4_custom_mode(PX4_MAIN_POSCTL), Behaviour.HOLD),
        ModeSpec("ACRO", px4_custom_mode(PX4_MAIN_ACRO), Behaviour.MANUAL),
        ModeSpec("STABILIZED", px4_custom_mode(PX4_MAIN_STABILIZED), Behaviour.MANUAL),
        ModeSpec("OFFBOARD", px4_custom_mode(PX4_MAIN_OFFBOARD), Behaviour.OFFBOARD),
        ModeSpec("AUTO.READY", px4_custom_mode(PX4_MAIN_AUTO, PX4_SUB_AUTO_READY), Behaviour.HOLD),
        ModeSpec("AUTO.TAKEOFF", px4_custom_mode(PX4_MAIN_AUTO, PX4_SUB_AUTO_TAKEOFF), Behaviour.TAKEOFF),
        ModeSpec("AUTO.LOITER", px4_custom_mode(PX4_MAIN_AUTO, PX4_SUB_AUTO_LOITER), Behaviour.HOLD),
        ModeSpec("AUTO.MISSION", px4_custom_mode(PX4_MAIN_AUTO, PX4_SUB_AUTO_MISSION), Behaviour.HOLD, armable=False),
        ModeSpec("AUTO.RTL", px4_custom_mode(PX4_MAIN_AUTO, PX4_SUB_AUTO_RTL), Behaviour.RTL, armable=False),
        ModeSpec("AUTO.LAND", px4_custom_mode(PX4_MAIN_AUTO, PX4_SUB_AUTO_LAND), Behaviour.LAND, armable=False),
    ]),
    initial_mode="AUTO.LOITER",
    hold_mode="AUTO.LOITER",
    takeoff_mode="AUTO.TAKEOFF",
    land_mode="AUTO.LAND",
    rtl_mode="AUTO.RTL",
    offboard_mode="OFFBOARD",
)

ARDUPILOT = Flavour(
    name="ardupilot",
    mav_autopilot=codec.MAV_AUTOPILOT_ARDUPILOTMEGA,
    dialect="ardupilotmega",
    modes=_table([
        ModeSpec("STABILIZE", 0, Behaviour.MANUAL),
        ModeSpec("ACRO", 1, Behaviour.MANUAL),
        ModeSpec("ALT_HOLD", 2, Behaviour.HOLD),
        ModeSpec("AUTO", 3, Behaviour.HOLD, armable=False),
        ModeSpec("GUIDED", 4, Behaviour.OFFBOARD),
        ModeSpec("LOITER", 5, Behaviour.HOLD),
        ModeSpec("RTL", 6, Behaviour.RTL, armable=False),
        ModeSpec("CIRCLE", 7, Behaviour.HOLD, armable=False),
        ModeSpec("LAND", 9, Behaviour.LAND, armable=False),
        ModeSpec("POSHOLD", 16, Behaviour.HOLD),
        ModeSpec("BRAKE", 17, Behaviour.BRAKE),
        ModeSpec("SMART_RTL", 21, Behaviour.RTL, armable=False),
    ]),
    initial_mode="STABILIZE",
    hold_mode="LOITER",
    # ArduCopter takes off inside GUIDED (NAV_TAKEOFF does not change the mode).
    takeoff_mode="GUIDED",
    land_mode="LAND",
    rtl_mode="RTL",
    offboard_mode="GUIDED",
)

FLAVOURS: Mapping[str, Flavour] = MappingProxyType({"px4": PX4, "ardupilot": ARDUPILOT})


def flavour(name: str) -> Flavour:
    """The flavour called ``name`` (``"px4"`` or ``"ardupilot"``); raises :class:`ModeError`."""
    try:
        return FLAVOURS[name.lower()]
    except KeyError:
        raise ModeError(f"unknown autopilot flavour {name!r}; expected px4 or ardupilot") from None
