"""The mock autopilot's parameter protocol: PARAM_REQUEST_READ / _LIST, PARAM_SET (issue 9).

As the real stacks serve it (mavlink.io "Parameter Protocol"): a read by name
(``param_index = -1``) or by index answers one PARAM_VALUE, an unknown name or index answers
nothing; a list answers every parameter in index order (sorted names); a set of a known name
changes it (when the value is acceptable) and echoes the value in force either way, an unknown
name gets no answer. Each flavour encodes integer types its own way: ArduPilot C-casts
(ANGLE_MAX 3000 travels as 3000.0, type INT16), PX4 packs the integer's bytes into the float
(MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE). The codec here is the mock's own, not
`link.params`: a mock sharing the companion's decoder could not catch its mistakes.

``on_change(name, value)`` is called after every accepted change (PARAM_SET, `set`), so the
controller flies with the limits it serves (`controller_limits`).
"""

from __future__ import annotations

import math
import struct
from typing import Callable, Mapping

from sitl_mock.codec import Incoming, Outgoing

MAV_PARAM_TYPE_INT16 = 4
MAV_PARAM_TYPE_INT32 = 6
MAV_PARAM_TYPE_REAL32 = 9
_INT_FORMATS = {1: "<B", 2: "<b", 3: "<H", 4: "<h", 5: "<I", 6: "<i"}
_INT_RANGES = {1: (0, 255), 2: (-128, 127), 3: (0, 65535), 4: (-32768, 32767), 5: (0, 2**32 - 1),
               6: (-(2**31), 2**31 - 1)}

# The horizontal limits each flavour's controller flies with, the parameter that sets each and
# its factor to SI (docs/sitl.md). PX4 offboard is limited only in speed and tilt
# (mc_pos_control's PositionControl); MPC_ACC_HOR / MPC_JERK_* shape Auto and Manual modes.
LIMIT_PARAMS = {
    "ardupilot": {"speed_xy_m_s": ("WPNAV_SPEED", 0.01), "accel_xy_m_s2": ("WPNAV_ACCEL", 0.01),
                  "jerk_xy_m_s3": ("PSC_JERK_XY", 1.0), "tilt_rad": ("ANGLE_MAX", math.radians(0.01))},
    "px4": {"speed_xy_m_s": ("MPC_XY_VEL_MAX", 1.0), "tilt_rad": ("MPC_TILTMAX_AIR", math.radians(1.0))},
}
# What a PARAM_SET of a limit may change it to (SI, the upstream parameter ranges, widened a little).
_LIMIT_RANGES = {"speed_xy_m_s": (0.1, 30.0), "accel_xy_m_s2": (0.1, 20.0), "jerk_xy_m_s3": (0.1, 100.0),
                 "tilt_rad": (math.radians(5.0), math.radians(80.0))}


def controller_limits(flavour: str, values: Mapping[str, float]) -> dict[str, float]:
    """The controller's limits (SI, keys of `LIMIT_PARAMS`) from the parameters in ``values``."""
    return {limit: values[name] * scale for limit, (name, scale) in LIMIT_PARAMS[flavour].items() if name in values}


def _acceptable(flavour: str, name: str, value: float) -> bool:
    for limit, (pname, scale) in LIMIT_PARAMS[flavour].items():
        if pname == name:
            lo, hi = _LIMIT_RANGES[limit]
            return lo <= value * scale <= hi
    if name.endswith("_T") or name in ("GUID_TIMEOUT", "DISARM_DELAY"):
        return value >= 0.0
    return True


def wire_value(value: float, param_type: int, bytewise: bool) -> float:
    """The float that carries ``value`` of ``param_type`` in PARAM_VALUE / PARAM_SET."""
    if param_type == MAV_PARAM_TYPE_REAL32:
        return float(value)
    n = int(round(value))
    if not bytewise:
        return float(n)
    raw = struct.pack(_INT_FORMATS[param_type], n).ljust(4, b"\x00")
    return float(struct.unpack("<f", raw)[0])


def value_from_wire(raw: float, param_type: int, bytewise: bool) -> float:
    """The value a PARAM_SET means (``ValueError`` for a type or value it cannot carry)."""
    if param_type == MAV_PARAM_TYPE_REAL32:
        return float(raw)
    if param_type not in _INT_FORMATS:
        raise ValueError(f"param_type {param_type}")
    if bytewise:
        return float(struct.unpack_from(_INT_FORMATS[param_type], struct.pack("<f", float(raw)))[0])
    lo, hi = _INT_RANGES[param_type]
    if not (math.isfinite(raw) and raw == math.floor(raw) and lo <= raw <= hi):
        raise ValueError(f"{raw!r} is not an integer of type {param_type}")
    return float(raw)


class ParamServer:
    """One autopilot's parameters and the protocol around them.

    Parameters
    ----------
    flavour : str
        ``"px4"`` or ``"ardupilot"`` (encoding and which names are limits).
    values : dict
        Name -> value; kept (not copied): the autopilot reads its settings from it.
    types : mapping, optional
        Name -> MAV_PARAM_TYPE for the integer ones (default REAL32).
    on_change : callable, optional
        ``on_change(name, value)`` after each accepted change.
    """

    def __init__(self, flavour: str, values: dict[str, float], types: Mapping[str, int] | None = None,
                 on_change: Callable[[str, float], None] | None = None) -> None:
        if flavour not in LIMIT_PARAMS:
            raise ValueError(f"flavour must be px4 or ardupilot, got {flavour!r}")
        self.flavour = flavour
        self.values = values
        self.types = dict(types or {})
        self.bytewise = flavour == "px4"
        self.on_change = on_change
        self.silent: set[str] = set()  # names that are never answered (a test's lost parameter)

    @classmethod
    def stock(cls, flavour: str, table: Mapping[str, float], quad=None,
              on_change: Callable[[str, float], None] | None = None, tuning: str = "stock") -> "ParamServer":
        """The flavour's stock ``table`` (copied), with what the vehicle really flies where it differs.

        PX4's MPC_XY_VEL_MAX / MPC_TILTMAX_AIR come from the airframe (``quad``:
        `sitl_mock.params.QuadParams`), as a PX4 airframe file sets them. ArduPilot at ``stiff``
        tuning is not GUIDED's shaper but the stiff cascade: it serves that cascade's limits
        (the airframe's speed and tilt, the acceleration its tilt allows, the jerk its body-rate
        limit allows), not ArduCopter's stock ones, which it would not fly.
        """
        values = dict(table)
        if quad is not None and hasattr(quad, "max_vel_xy_m_s"):
            if flavour == "px4":
                values["MPC_XY_VEL_MAX"] = float(quad.max_vel_xy_m_s)
                values["MPC_TILTMAX_AIR"] = round(math.degrees(quad.max_tilt_rad), 6)
            elif tuning != "stock":
                g = 9.80665
                values["WPNAV_SPEED"] = round(100.0 * quad.max_vel_xy_m_s, 3)
                values["ANGLE_MAX"] = float(round(100.0 * math.degrees(quad.max_tilt_rad)))
                values["WPNAV_ACCEL"] = round(100.0 * g * math.tan(quad.max_tilt_rad), 3)
                values["PSC_JERK_XY"] = round(g * quad.max_rate_rp_rad_s, 3)
        types = {"ANGLE_MAX": MAV_PARAM_TYPE_INT16} if flavour == "ardupilot" else {}
        return cls(flavour, values, types, on_change)

    def on_message(self, msg: Incoming) -> list[Outgoing]:
        """Answer PARAM_REQUEST_LIST / PARAM_REQUEST_READ / PARAM_SET (anything else: nothing)."""
        handler = {"PARAM_REQUEST_LIST": self.on_request_list, "PARAM_REQUEST_READ": self.on_request_read,
                   "PARAM_SET": self.on_set}.get(msg.name)
        return handler(msg) if handler is not None else []

    def _names(self) -> list[str]:
        return sorted(self.values)

    def value_message(self, name: str) -> Outgoing:
        names = self._names()
        ptype = self.types.get(name, MAV_PARAM_TYPE_REAL32)
        return Outgoing("PARAM_VALUE", {"param_id": name, "param_value": wire_value(self.values[name], ptype, self.bytewise),
                                        "param_type": ptype, "param_count": len(names),
                                        "param_index": names.index(name)})

    def set(self, name: str, value: float) -> bool:
        """Change ``name`` to ``value`` if known and acceptable (finite, inside a limit's range)."""
        value = float(value)
        if name not in self.values or not math.isfinite(value) or not _acceptable(self.flavour, name, value):
            return False
        self.values[name] = value
        if self.on_change is not None:
            self.on_change(name, value)
        return True

    # ------------------------------------------------------------------ messages
    def on_request_list(self, msg: Incoming) -> list[Outgoing]:
        return [self.value_message(n) for n in self._names() if n not in self.silent]

    def on_request_read(self, msg: Incoming) -> list[Outgoing]:
        name = str(msg["param_id"]).rstrip("\x00")
        idx = int(msg["param_index"])
        names = self._names()
        if idx >= 0:
            if idx >= len(names):
                return []
            name = names[idx]
        if name not in self.values or name in self.silent:
            return []
        return [self.value_message(name)]

    def on_set(self, msg: Incoming) -> list[Outgoing]:
        name = str(msg["param_id"]).rstrip("\x00")
        if name not in self.values:
            return []
        try:
            value = value_from_wire(float(msg["param_value"]), int(msg["param_type"]), self.bytewise)
        except ValueError:
            return [self.value_message(name)]  # not a value of a known type: unchanged, echo what is in force
        self.set(name, value)
        return [self.value_message(name)]
