"""MAVLink 2 encode/decode for the mock: the only module in ``sitl_mock`` that imports pymavlink.

pymavlink is used for what it is good at, its generated dialect classes (``common`` for the PX4
flavour, ``ardupilotmega`` for ArduPilot): every byte the mock sends is laid out by them (field
order, struct format, CRC extra, CRC), so a mistake cannot hide in hand-written packing
(DESIGN.md §6). `Codec.encode` packs with each class's own ``unpacker`` struct and CRC without
building the message object (`_Packer`; pymavlink's object path cost ~30 us a message, issue 10);
tests/unit/test_mock_codec_packer.py checks it against ``cls(...).pack`` byte for byte. Decoded
messages are handed to the rest of the mock as :class:`Incoming` values, so no other module
sees a pymavlink object. The MAVLink constants the mock needs are re-exported here by name.
"""

from __future__ import annotations

import logging
import struct
from dataclasses import dataclass, field
from types import MappingProxyType
from typing import Any, Mapping

from pymavlink.dialects.v20 import ardupilotmega as _apm
from pymavlink.dialects.v20 import common as _common

_log = logging.getLogger("sitl_mock")

DIALECTS = {"common": _common, "ardupilotmega": _apm}


class CodecError(ValueError):
    """A message could not be encoded (unknown name or bad field values)."""


# --- constants the mock uses (values from the generated common dialect) -------------------------
MAV_AUTOPILOT_PX4 = _common.MAV_AUTOPILOT_PX4
MAV_AUTOPILOT_ARDUPILOTMEGA = _common.MAV_AUTOPILOT_ARDUPILOTMEGA
MAV_AUTOPILOT_INVALID = _common.MAV_AUTOPILOT_INVALID
MAV_TYPE_QUADROTOR = _common.MAV_TYPE_QUADROTOR
MAV_TYPE_GROUND_ROVER = _common.MAV_TYPE_GROUND_ROVER
MAV_MODE_FLAG_SAFETY_ARMED = _common.MAV_MODE_FLAG_SAFETY_ARMED
MAV_MODE_FLAG_CUSTOM_MODE_ENABLED = _common.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
MAV_MODE_FLAG_STABILIZE_ENABLED = _common.MAV_MODE_FLAG_STABILIZE_ENABLED
MAV_MODE_FLAG_GUIDED_ENABLED = _common.MAV_MODE_FLAG_GUIDED_ENABLED
MAV_STATE_STANDBY = _common.MAV_STATE_STANDBY
MAV_STATE_ACTIVE = _common.MAV_STATE_ACTIVE
MAV_STATE_CRITICAL = _common.MAV_STATE_CRITICAL

MAV_RESULT_ACCEPTED = _common.MAV_RESULT_ACCEPTED
MAV_RESULT_TEMPORARILY_REJECTED = _common.MAV_RESULT_TEMPORARILY_REJECTED
MAV_RESULT_DENIED = _common.MAV_RESULT_DENIED
MAV_RESULT_UNSUPPORTED = _common.MAV_RESULT_UNSUPPORTED
MAV_RESULT_FAILED = _common.MAV_RESULT_FAILED

MAV_CMD_COMPONENT_ARM_DISARM = _common.MAV_CMD_COMPONENT_ARM_DISARM
MAV_CMD_NAV_TAKEOFF = _common.MAV_CMD_NAV_TAKEOFF
MAV_CMD_NAV_LAND = _common.MAV_CMD_NAV_LAND
MAV_CMD_NAV_RETURN_TO_LAUNCH = _common.MAV_CMD_NAV_RETURN_TO_LAUNCH
MAV_CMD_DO_SET_MODE = _common.MAV_CMD_DO_SET_MODE
MAV_CMD_SET_MESSAGE_INTERVAL = _common.MAV_CMD_SET_MESSAGE_INTERVAL
MAV_CMD_REQUEST_MESSAGE = _common.MAV_CMD_REQUEST_MESSAGE
MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES = _common.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES
MAV_CMD_NAV_LOITER_UNLIM = _common.MAV_CMD_NAV_LOITER_UNLIM

MAV_FRAME_LOCAL_NED = _common.MAV_FRAME_LOCAL_NED
MAV_FRAME_LOCAL_OFFSET_NED = _common.MAV_FRAME_LOCAL_OFFSET_NED
MAV_FRAME_BODY_NED = _common.MAV_FRAME_BODY_NED
MAV_FRAME_GLOBAL_INT = _common.MAV_FRAME_GLOBAL_INT
MAV_FRAME_GLOBAL_RELATIVE_ALT_INT = _common.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT
MAV_FRAME_GLOBAL_TERRAIN_ALT_INT = _common.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT

MAV_LANDED_STATE_ON_GROUND = _common.MAV_LANDED_STATE_ON_GROUND
MAV_LANDED_STATE_IN_AIR = _common.MAV_LANDED_STATE_IN_AIR
MAV_LANDED_STATE_TAKEOFF = _common.MAV_LANDED_STATE_TAKEOFF
MAV_LANDED_STATE_LANDING = _common.MAV_LANDED_STATE_LANDING
MAV_VTOL_STATE_UNDEFINED = _common.MAV_VTOL_STATE_UNDEFINED

MAV_SYS_STATUS_SENSOR_3D_GYRO = _common.MAV_SYS_STATUS_SENSOR_3D_GYRO
MAV_SYS_STATUS_SENSOR_3D_ACCEL = _common.MAV_SYS_STATUS_SENSOR_3D_ACCEL
MAV_SYS_STATUS_SENSOR_3D_MAG = _common.MAV_SYS_STATUS_SENSOR_3D_MAG
MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE = _common.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
MAV_SYS_STATUS_SENSOR_GPS = _common.MAV_SYS_STATUS_SENSOR_GPS
MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS = _common.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS
MAV_SYS_STATUS_SENSOR_BATTERY = _common.MAV_SYS_STATUS_SENSOR_BATTERY
MAV_SYS_STATUS_AHRS = _common.MAV_SYS_STATUS_AHRS
MAV_SYS_STATUS_PREARM_CHECK = _common.MAV_SYS_STATUS_PREARM_CHECK

MAV_PROTOCOL_CAPABILITY_MAVLINK2 = _common.MAV_PROTOCOL_CAPABILITY_MAVLINK2
MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED = _common.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_GLOBAL_INT = _common.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_GLOBAL_INT
MAV_PROTOCOL_CAPABILITY_COMMAND_INT = _common.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT = _common.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT

MAV_PARAM_TYPE_REAL32 = _common.MAV_PARAM_TYPE_REAL32
MAV_SEVERITY_INFO = _common.MAV_SEVERITY_INFO
MAV_SEVERITY_WARNING = _common.MAV_SEVERITY_WARNING
MAV_SEVERITY_CRITICAL = _common.MAV_SEVERITY_CRITICAL
MAV_BATTERY_FUNCTION_ALL = _common.MAV_BATTERY_FUNCTION_ALL
MAV_BATTERY_TYPE_LIPO = _common.MAV_BATTERY_TYPE_LIPO
GPS_FIX_TYPE_3D_FIX = _common.GPS_FIX_TYPE_3D_FIX
MAV_ESTIMATOR_TYPE_VIO = _common.MAV_ESTIMATOR_TYPE_VIO
MAV_ESTIMATOR_TYPE_GPS = _common.MAV_ESTIMATOR_TYPE_GPS

# SET_POSITION_TARGET_* type_mask bits (a set bit means "ignore this field").
POSITION_TARGET_TYPEMASK_X_IGNORE = _common.POSITION_TARGET_TYPEMASK_X_IGNORE
POSITION_TARGET_TYPEMASK_Y_IGNORE = _common.POSITION_TARGET_TYPEMASK_Y_IGNORE
POSITION_TARGET_TYPEMASK_Z_IGNORE = _common.POSITION_TARGET_TYPEMASK_Z_IGNORE
POSITION_TARGET_TYPEMASK_VX_IGNORE = _common.POSITION_TARGET_TYPEMASK_VX_IGNORE
POSITION_TARGET_TYPEMASK_VY_IGNORE = _common.POSITION_TARGET_TYPEMASK_VY_IGNORE
POSITION_TARGET_TYPEMASK_VZ_IGNORE = _common.POSITION_TARGET_TYPEMASK_VZ_IGNORE
POSITION_TARGET_TYPEMASK_AX_IGNORE = _common.POSITION_TARGET_TYPEMASK_AX_IGNORE
POSITION_TARGET_TYPEMASK_AY_IGNORE = _common.POSITION_TARGET_TYPEMASK_AY_IGNORE
POSITION_TARGET_TYPEMASK_AZ_IGNORE = _common.POSITION_TARGET_TYPEMASK_AZ_IGNORE
POSITION_TARGET_TYPEMASK_FORCE_SET = _common.POSITION_TARGET_TYPEMASK_FORCE_SET
POSITION_TARGET_TYPEMASK_YAW_IGNORE = _common.POSITION_TARGET_TYPEMASK_YAW_IGNORE
POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE = _common.POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE


@dataclass(frozen=True)
class Incoming:
    """One decoded message as the mock's logic sees it.

    Attributes
    ----------
    name : str
        MAVLink message name, e.g. ``"COMMAND_LONG"``.
    msg_id : int
        Numeric message id.
    src_sysid, src_compid : int
        Sender's system and component id from the MAVLink 2 header.
    fields : Mapping[str, Any]
        Field values by name (read-only); strings are ``str``.
    """

    name: str
    msg_id: int
    src_sysid: int
    src_compid: int
    fields: Mapping[str, Any] = field(default_factory=dict)

    def __getitem__(self, key: str) -> Any:
        return self.fields[key]


@dataclass(frozen=True)
class DecodeResult:
    """What one datagram contained: good messages plus counts of what was dropped."""

    messages: tuple[Incoming, ...]
    malformed: int
    unknown: int


def message_id(name: str, dialect: str = "ardupilotmega") -> int:
    """Numeric id of a message name; raises :class:`CodecError` for an unknown name."""
    mod = _dialect_module(dialect)
    msg_id = getattr(mod, f"MAVLINK_MSG_ID_{name.upper()}", None)
    if msg_id is None:
        raise CodecError(f"unknown MAVLink message {name!r}")
    return int(msg_id)


def message_name(msg_id: int, dialect: str = "ardupilotmega") -> str | None:
    """Message name of a numeric id, or None when the dialect does not define it."""
    cls = _dialect_module(dialect).mavlink_map.get(int(msg_id))
    return None if cls is None else cls.msgname


def _dialect_module(dialect: str):
    try:
        return DIALECTS[dialect]
    except KeyError:
        raise CodecError(f"unknown dialect {dialect!r}; expected one of {sorted(DIALECTS)}") from None


class _Packer:
    """One message class's MAVLink 2 frame, packed from a dict of its fields without the object:
    the class's wire order (``ordered_fieldnames``, arrays expanded by ``array_lengths``, char arrays
    as one bytes value), its ``unpacker`` struct, CRC extra and the dialect's ``x25crc``, header and
    trailing-zero truncation as ``MAVLink_message._pack`` does them (unsigned frames only)."""

    def __init__(self, mod, cls) -> None:
        self.x25crc = mod.x25crc
        self.mcrf4xx = getattr(mod, "mcrf4xx", None)  # fastcrc's function when pymavlink found it: no object
        self.msgid = int(cls.id)
        self.crc_extra = bytes([cls.crc_extra])
        self.struct = cls.unpacker
        char = {n for n, t in zip(cls.fieldnames, cls.fieldtypes) if t == "char"}
        self.char_fields = tuple(sorted(char))
        self.layout = tuple((name, 0 if name in char else int(n)) for name, n in zip(cls.ordered_fieldnames,
                                                                                   cls.array_lengths))
        # No arrays (most messages): the values straight from the dict in wire order.
        self.plain = all(n == 0 for _, n in self.layout)
        self.order = tuple(cls.ordered_fieldnames)
        init = cls.__init__  # the generated constructor's defaults (MAVLink 2 extension fields)
        args = init.__code__.co_varnames[1:init.__code__.co_argcount]
        defaults = init.__defaults__ or ()
        self.defaults = dict(zip(args[len(args) - len(defaults):], defaults))
        self.names = frozenset(cls.ordered_fieldnames)

    def pack(self, fields: dict, seq: int, sysid: int, compid: int) -> bytes | None:
        """The frame, or None when the fields are not exactly the class's (the object path then
        raises what it raises)."""
        if not self.names.issuperset(fields):
            return None
        if self.plain and len(fields) == len(self.layout):  # every field given (a subset of the names)
            return self._frame(self.struct.pack(*map(fields.__getitem__, self.order)), seq, sysid, compid)
        values: list = []
        for name, n in self.layout:
            v = fields[name] if name in fields else self.defaults.get(name, _MISSING)
            if v is _MISSING:
                return None
            if n:
                if len(v) != n:
                    return None
                values.extend(v)
            else:
                values.append(v)
        return self._frame(self.struct.pack(*values), seq, sysid, compid)

    def _frame(self, payload: bytes, seq: int, sysid: int, compid: int) -> bytes:
        payload = payload.rstrip(b"\x00") or payload[:1]  # MAVLink 2 drops trailing zeros, keeps one byte
        msgid = self.msgid
        frame = struct.pack("<BBBBBBBHB", 253, len(payload), 0, 0, seq, sysid, compid, msgid & 0xFFFF, msgid >> 16)
        frame += payload
        if self.mcrf4xx is not None:
            crc = self.mcrf4xx(frame[1:] + self.crc_extra, 0xFFFF)
        else:
            x25 = self.x25crc(frame[1:])
            x25.accumulate(self.crc_extra)
            crc = x25.crc
        return frame + struct.pack("<H", crc)


_MISSING = object()


class Codec:
    """Packs messages as one (sysid, compid) and parses datagrams, MAVLink 2 only.

    Parameters
    ----------
    sysid, compid : int
        Identity written into every outgoing header.
    dialect : str
        ``"common"`` (PX4 flavour) or ``"ardupilotmega"`` (ArduPilot flavour and the car).
    """

    def __init__(self, sysid: int, compid: int, dialect: str = "common") -> None:
        self._mod = _dialect_module(dialect)
        self.dialect = dialect
        self._mav = self._mod.MAVLink(None, srcSystem=int(sysid), srcComponent=int(compid))
        # Robust parsing turns garbage and CRC failures into BAD_DATA instead of exceptions.
        self._mav.robust_parsing = True
        self._classes: dict[str, type] = {}  # message name -> pymavlink class (a lookup per encode was measurable)
        self._packers: dict[str, _Packer] = {}
        self.sysid = int(sysid)
        self.compid = int(compid)

    def encode(self, name: str, **fields: Any) -> bytes:
        """Pack one message (name as in the XML, e.g. ``"HEARTBEAT"``) into MAVLink 2 bytes."""
        packer = self._packers.get(name)
        if packer is None:
            cls = getattr(self._mod, f"MAVLink_{name.lower()}_message", None)
            if cls is None:
                raise CodecError(f"unknown MAVLink message {name!r}")
            self._classes[name] = cls
            packer = self._packers[name] = _Packer(self._mod, cls)
        cls = self._classes[name]
        for key in packer.char_fields:  # text fields go out as ASCII bytes
            value = fields.get(key)
            if isinstance(value, str):
                fields[key] = value.encode("ascii", errors="replace")
        mav = self._mav
        try:
            data = None if mav.signing.sign_outgoing else packer.pack(fields, mav.seq, mav.srcSystem, mav.srcComponent)
            if data is None:
                data = bytes(cls(**fields).pack(mav))
        except (TypeError, ValueError, OverflowError, struct.error) as exc:
            raise CodecError(f"cannot encode {name}: {exc}") from exc
        self._mav.seq = (self._mav.seq + 1) % 256
        return data

    def decode(self, datagram: bytes) -> DecodeResult:
        """Parse one datagram. Never raises: bad bytes are counted as malformed."""
        messages: list[Incoming] = []
        malformed = 0
        unknown = 0
        try:
            parsed = self._mav.parse_buffer(bytes(datagram)) or []
        except Exception as exc:  # noqa: BLE001 - a parser bug must not kill the vehicle
            _log.debug("parser raised on a datagram: %s", exc)
            parsed = []
            malformed += 1
        for m in parsed:
            kind = m.get_type()
            if kind == "BAD_DATA":
                malformed += 1
            elif kind.startswith("UNKNOWN_"):
                unknown += 1
            else:
                fields = {}
                for fname in m.get_fieldnames():
                    value = getattr(m, fname)
                    if isinstance(value, (bytes, bytearray)):
                        value = value.decode("ascii", errors="replace")
                    fields[fname] = value
                messages.append(Incoming(kind, int(m.get_msgId()), int(m.get_srcSystem()),
                                         int(m.get_srcComponent()), MappingProxyType(fields)))
        # A datagram carries whole messages: a truncated tail must not glue onto the next one.
        if self._mav.buf_len() > 0:
            malformed += 1
        self._mav.buf = bytearray()
        self._mav.buf_index = 0
        self._mav.expected_length = self._mod.HEADER_LEN_V1 + 2
        return DecodeResult(tuple(messages), malformed, unknown)


@dataclass(frozen=True)
class Outgoing:
    """A message the mock's logic wants sent: name plus field values (packed by :class:`Codec`)."""

    name: str
    fields: Mapping[str, Any] = field(default_factory=dict)
