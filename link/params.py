"""The MAVLink parameter protocol, read side: PARAM_REQUEST_READ by name, PARAM_VALUE decoded.

Protocol (mavlink.io "Parameter Protocol"): a PARAM_REQUEST_READ with ``param_index = -1``
names one parameter (``param_id``, at most 16 characters, NUL-padded); the autopilot answers
with a PARAM_VALUE (broadcast), or with nothing for a name it does not know. Requests and
answers can be lost, so a read is re-sent after ``retry_s`` up to ``retries`` times and then
given up (the whole read never waits beyond its ``timeout_s``).

Values travel in PARAM_VALUE's one float field, typed by ``param_type`` (MAV_PARAM_TYPE).
Two encodings exist for integer types (MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_*):
``C_CAST`` (ArduPilot: the integer converted to a float, 3000 -> 3000.0) and ``BYTEWISE``
(PX4: the integer's bytes copied into the float's 4 bytes, little-endian, so an INT32 of 3
reads as the float 4.2e-45). `decode_value` undoes either; 64-bit types cannot travel in
PARAM_VALUE and are refused.

Pure: `ParamReader` takes the time as an argument and returns what to send; the adapters
(`link.mavlink_autopilot`) own the link. This module never imports pymavlink.
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass, field

# MAV_PARAM_TYPE values (common.xml).
MAV_PARAM_TYPE_UINT8 = 1
MAV_PARAM_TYPE_INT8 = 2
MAV_PARAM_TYPE_UINT16 = 3
MAV_PARAM_TYPE_INT16 = 4
MAV_PARAM_TYPE_UINT32 = 5
MAV_PARAM_TYPE_INT32 = 6
MAV_PARAM_TYPE_UINT64 = 7
MAV_PARAM_TYPE_INT64 = 8
MAV_PARAM_TYPE_REAL32 = 9
MAV_PARAM_TYPE_REAL64 = 10

PARAM_ID_LEN = 16
# Integer types in the float's bytes (BYTEWISE): struct format of the leading bytes.
_BYTEWISE = {
    MAV_PARAM_TYPE_UINT8: "<B", MAV_PARAM_TYPE_INT8: "<b", MAV_PARAM_TYPE_UINT16: "<H",
    MAV_PARAM_TYPE_INT16: "<h", MAV_PARAM_TYPE_UINT32: "<I", MAV_PARAM_TYPE_INT32: "<i",
}
_INT_RANGE = {
    MAV_PARAM_TYPE_UINT8: (0, 255), MAV_PARAM_TYPE_INT8: (-128, 127), MAV_PARAM_TYPE_UINT16: (0, 65535),
    MAV_PARAM_TYPE_INT16: (-32768, 32767), MAV_PARAM_TYPE_UINT32: (0, 2**32 - 1),
    MAV_PARAM_TYPE_INT32: (-(2**31), 2**31 - 1),
}


class ParamError(ValueError):
    """A parameter name or value that cannot be sent or decoded (the message says which)."""


def check_param_id(name: str) -> str:
    """``name`` as it goes on the wire (printable ASCII, 1..16 characters), or `ParamError`."""
    if not isinstance(name, str) or not 1 <= len(name) <= PARAM_ID_LEN or not name.isascii() or not name.isprintable():
        raise ParamError(f"parameter name must be 1..{PARAM_ID_LEN} printable ASCII characters, got {name!r}")
    return name


def param_id_text(raw) -> str:
    """A received ``param_id`` (str or bytes, NUL-padded or exactly 16 long) as text."""
    if isinstance(raw, (bytes, bytearray)):
        raw = bytes(raw).split(b"\x00", 1)[0].decode("ascii", "replace")
    return str(raw).split("\x00", 1)[0]


def decode_value(value: float, param_type: int, bytewise: bool) -> float:
    """The parameter's value from PARAM_VALUE's ``param_value`` float and ``param_type``.

    ``bytewise``: the sender packs integers bytewise (PX4) rather than C-casting them
    (ArduPilot). Raises `ParamError` for a type PARAM_VALUE cannot carry, a non-finite float
    or a C-cast integer that is not an integer in its type's range.
    """
    value = float(value)
    if param_type == MAV_PARAM_TYPE_REAL32:
        if not math.isfinite(value):
            raise ParamError(f"REAL32 value {value!r} is not finite")
        return value
    if param_type not in _BYTEWISE:
        raise ParamError(f"param_type {param_type} cannot travel in PARAM_VALUE (64-bit or unknown)")
    if bytewise:
        # Any bit pattern is an integer (a NaN's too): read the float's bytes back.
        return float(struct.unpack_from(_BYTEWISE[param_type], struct.pack("<f", value))[0])
    lo, hi = _INT_RANGE[param_type]
    if not math.isfinite(value) or value != math.floor(value) or not lo <= value <= hi:
        raise ParamError(f"value {value!r} is not an integer of param_type {param_type}")
    return value


def encode_value(value: float, param_type: int, bytewise: bool) -> float:
    """The float that carries ``value`` of ``param_type`` (the sender's side; the mock uses it)."""
    if param_type == MAV_PARAM_TYPE_REAL32:
        return float(struct.unpack("<f", struct.pack("<f", float(value)))[0])
    if param_type not in _BYTEWISE:
        raise ParamError(f"param_type {param_type} cannot travel in PARAM_VALUE")
    lo, hi = _INT_RANGE[param_type]
    n = int(round(float(value)))
    if not lo <= n <= hi:
        raise ParamError(f"{value!r} out of range for param_type {param_type}")
    if not bytewise:
        return float(n)
    raw = struct.pack(_BYTEWISE[param_type], n).ljust(4, b"\x00")
    return float(struct.unpack("<f", raw)[0])


@dataclass(frozen=True)
class ParamValue:
    """One decoded PARAM_VALUE: ``value_raw`` as sent, ``param_type``, index/count as sent."""

    t_arrival_s: float
    name: str
    value_raw: float
    param_type: int
    param_index: int
    param_count: int


def param_value_from_message(m, t_arrival_s: float) -> ParamValue:
    """A parsed PARAM_VALUE (attributes only, `link.messages` registers it) -> `ParamValue`."""
    return ParamValue(float(t_arrival_s), param_id_text(m.param_id), float(m.param_value), int(m.param_type),
                      int(m.param_index), int(m.param_count))


@dataclass
class ParamReadResult:
    """What a read found: ``values`` by name (decoded), ``missing`` (never answered),
    ``refused`` (answered with something undecodable: name -> reason), ``requests`` sent."""

    values: dict[str, float] = field(default_factory=dict)
    missing: tuple[str, ...] = ()
    refused: dict[str, str] = field(default_factory=dict)
    requests: int = 0


class ParamReader:
    """PARAM_REQUEST_READ by name with retries and a bounded wait. Pure (time is an argument).

    ``due(now_s)`` names the requests to send now (the first ones, then each re-send after
    ``retry_s`` without an answer, at most ``retries`` re-sends); ``handle(value)`` takes a
    PARAM_VALUE; ``finished(now_s)`` is True once every name is answered or given up, or
    ``timeout_s`` after `start`.

    Parameters
    ----------
    names : iterable of str
        The parameters to read.
    bytewise : bool
        How the autopilot encodes integers (`decode_value`).
    """

    def __init__(self, names, bytewise: bool, retry_s: float = 0.5, retries: int = 3, timeout_s: float = 3.0) -> None:
        if not (retry_s > 0.0 and timeout_s > 0.0 and retries >= 0):
            raise ParamError("retry_s and timeout_s must be > 0 and retries >= 0")
        self.names = tuple(dict.fromkeys(check_param_id(n) for n in names))
        self.bytewise = bool(bytewise)
        self.retry_s, self.retries, self.timeout_s = float(retry_s), int(retries), float(timeout_s)
        self.result = ParamReadResult()
        self._sent: dict[str, tuple[float, int]] = {}  # name -> (last send, sends)
        self._t0: float | None = None

    def start(self, now_s: float) -> None:
        self._t0 = float(now_s)

    def _open(self, name: str) -> bool:
        return name not in self.result.values and name not in self.result.refused

    def due(self, now_s: float) -> list[str]:
        """Names whose PARAM_REQUEST_READ should go out now (marks them sent)."""
        if self._t0 is None:
            self.start(now_s)
        out = []
        for name in self.names:
            if not self._open(name):
                continue
            last, sends = self._sent.get(name, (-math.inf, 0))
            if sends == 0 or (now_s - last >= self.retry_s and sends <= self.retries):
                self._sent[name] = (now_s, sends + 1)
                self.result.requests += 1
                out.append(name)
        return out

    def handle(self, pv: ParamValue) -> bool:
        """Take one PARAM_VALUE; True when it answered one of our names."""
        name = pv.name
        if name not in self.names or not self._open(name):
            return False
        try:
            self.result.values[name] = decode_value(pv.value_raw, pv.param_type, self.bytewise)
        except ParamError as exc:
            self.result.refused[name] = str(exc)
        return True

    def finished(self, now_s: float) -> bool:
        open_names = [n for n in self.names if self._open(n)]
        if not open_names:
            return True
        if self._t0 is not None and now_s - self._t0 >= self.timeout_s:
            return True
        # Every open name had all its sends and the last one's answer time has passed.
        return all(self._sent.get(n, (0.0, 0))[1] > self.retries and now_s - self._sent[n][0] >= self.retry_s
                   for n in open_names)

    def finish(self) -> ParamReadResult:
        """The result, with every name never answered listed as ``missing``."""
        self.result.missing = tuple(n for n in self.names if self._open(n))
        return self.result
