"""Autopilot mode names <-> HEARTBEAT.custom_mode and MAV_CMD_DO_SET_MODE (PX4 and ArduCopter).

PX4 packs a main and a sub mode into ``custom_mode`` (px4_custom_mode.h); ArduCopter numbers
its modes. `ModeTable` also names the mode each role uses (offboard, hold, land, rtl, takeoff)
so the pymavlink adapter never spells a flavour's mode itself.
"""

from __future__ import annotations

from dataclasses import dataclass

from link import codec as _codec
from link.ports import Flavour, LinkError

MAV_MODE_FLAG_CUSTOM_MODE_ENABLED = _codec.const("MAV_MODE_FLAG_CUSTOM_MODE_ENABLED")


def px4_custom_mode(main_mode: int, sub_mode: int = 0) -> int:
    """PX4 HEARTBEAT.custom_mode: ``main << 16 | sub << 24`` (px4_custom_mode.h)."""
    return ((main_mode & 0xFF) << 16) | ((sub_mode & 0xFF) << 24)


_PX4_MODES = {
    "MANUAL": (1, 0), "ALTCTL": (2, 0), "POSCTL": (3, 0), "ACRO": (5, 0), "OFFBOARD": (6, 0),
    "STABILIZED": (7, 0), "RATTITUDE": (8, 0), "AUTO.READY": (4, 1), "AUTO.TAKEOFF": (4, 2),
    "AUTO.LOITER": (4, 3), "AUTO.MISSION": (4, 4), "AUTO.RTL": (4, 5), "AUTO.LAND": (4, 6),
    "AUTO.RTGS": (4, 7), "AUTO.FOLLOW_TARGET": (4, 8), "AUTO.PRECLAND": (4, 9),
}
_APM_COPTER_MODES = {
    "STABILIZE": 0, "ACRO": 1, "ALT_HOLD": 2, "AUTO": 3, "GUIDED": 4, "LOITER": 5, "RTL": 6,
    "CIRCLE": 7, "LAND": 9, "DRIFT": 11, "SPORT": 13, "FLIP": 14, "AUTOTUNE": 15, "POSHOLD": 16,
    "BRAKE": 17, "THROW": 18, "AVOID_ADSB": 19, "GUIDED_NOGPS": 20, "SMART_RTL": 21,
}


@dataclass(frozen=True)
class ModeTable:
    """Mode names <-> HEARTBEAT.custom_mode and DO_SET_MODE parameters, and role names."""

    flavour: Flavour
    offboard: str
    hold: str
    land: str
    rtl: str
    takeoff: str

    def name(self, custom_mode: int) -> str:
        if self.flavour is Flavour.PX4:
            main, sub = (custom_mode >> 16) & 0xFF, (custom_mode >> 24) & 0xFF
            for name, (m, s) in _PX4_MODES.items():
                if m == main and (s == sub or m != 4):
                    return name
            return f"PX4({main}.{sub})"
        for name, number in _APM_COPTER_MODES.items():
            if number == custom_mode:
                return name
        return f"ARDUPILOT({custom_mode})"

    def do_set_mode_params(self, name: str) -> tuple[float, float, float]:
        """(param1 base mode, param2, param3) of MAV_CMD_DO_SET_MODE for mode ``name``."""
        key = name.upper()
        if self.flavour is Flavour.PX4:
            if key not in _PX4_MODES:
                raise LinkError(f"PX4 has no mode {name!r}; known: {', '.join(_PX4_MODES)}")
            main, sub = _PX4_MODES[key]
            return float(MAV_MODE_FLAG_CUSTOM_MODE_ENABLED), float(main), float(sub)
        if key not in _APM_COPTER_MODES:
            raise LinkError(f"ArduCopter has no mode {name!r}; known: {', '.join(_APM_COPTER_MODES)}")
        return float(MAV_MODE_FLAG_CUSTOM_MODE_ENABLED), float(_APM_COPTER_MODES[key]), 0.0


MODE_TABLES = {
    Flavour.PX4: ModeTable(Flavour.PX4, "OFFBOARD", "AUTO.LOITER", "AUTO.LAND", "AUTO.RTL", "AUTO.TAKEOFF"),
    Flavour.ARDUPILOT: ModeTable(Flavour.ARDUPILOT, "GUIDED", "LOITER", "LAND", "RTL", "GUIDED"),
}
