"""The MAVLink codec: the only module in `link/` that imports pymavlink (STYLE.md rule 2).

pymavlink is used for two things only: its generated MAVLink 2 dialect classes (``common``
for PX4, ``ardupilotmega`` for ArduPilot, chosen from HEARTBEAT.autopilot) to encode and
parse packets, and `mavutil`'s socket/serial classes as a byte transport (``read``/``write``).
Message handling, mode tables and state live in small modules of our own.
"""

from __future__ import annotations

import logging
import struct
from dataclasses import dataclass
from typing import Callable, Iterator

from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as _apm
from pymavlink.dialects.v20 import common as _common

from link.ports import Flavour, LinkError

_log = logging.getLogger("link")

_DIALECTS = {None: _common, Flavour.PX4: _common, Flavour.ARDUPILOT: _apm}

# MAV_AUTOPILOT values that select a dialect.
MAV_AUTOPILOT_ARDUPILOTMEGA = _common.MAV_AUTOPILOT_ARDUPILOTMEGA
MAV_AUTOPILOT_PX4 = _common.MAV_AUTOPILOT_PX4
MAV_AUTOPILOT_INVALID = _common.MAV_AUTOPILOT_INVALID

_TLOG_STAMP = struct.Struct(">Q")


def const(name: str) -> int:
    """A MAVLink enum value by name (``const("MAV_CMD_COMPONENT_ARM_DISARM")`` -> 400)."""
    try:
        return int(getattr(_apm, name))
    except AttributeError:
        raise LinkError(f"unknown MAVLink constant {name!r}") from None


def message_id(name: str) -> int:
    """A message id by name (``message_id("ATTITUDE")`` -> 30); LinkError when unknown."""
    value = getattr(_apm, f"MAVLINK_MSG_ID_{name.upper()}", None)
    if value is None:
        raise LinkError(f"unknown MAVLink message {name!r}")
    return int(value)


def flavour_from_autopilot(autopilot: int) -> Flavour | None:
    """HEARTBEAT.autopilot -> the dialect flavour (None for anything else)."""
    if autopilot == MAV_AUTOPILOT_ARDUPILOTMEGA:
        return Flavour.ARDUPILOT
    if autopilot == MAV_AUTOPILOT_PX4:
        return Flavour.PX4
    return None


@dataclass
class CodecStats:
    """What the parser dropped (counted, never passed on)."""

    packets_in: int = 0
    packets_out: int = 0
    bad_data: int = 0
    unknown_messages: int = 0
    signature_rejected: int = 0


class Codec:
    """Encode and parse MAVLink 2 packets with one dialect, optionally signed.

    Parameters
    ----------
    sysid, compid : int
        Our identity in the packets we send.
    flavour : Flavour or None
        Dialect to start with (``common`` until known).
    """

    def __init__(self, sysid: int, compid: int, flavour: Flavour | None = None) -> None:
        self.stats = CodecStats()
        self.flavour = flavour
        self._mav = self._new_mav(_DIALECTS[flavour], sysid, compid)

    @staticmethod
    def _new_mav(module, sysid: int, compid: int):
        mav = module.MAVLink(None, srcSystem=sysid, srcComponent=compid)
        mav.robust_parsing = True
        return mav

    @property
    def sysid(self) -> int:
        return self._mav.srcSystem

    @property
    def compid(self) -> int:
        return self._mav.srcComponent

    def set_source(self, sysid: int, compid: int) -> None:
        self._mav.srcSystem = sysid
        self._mav.srcComponent = compid

    def set_flavour(self, flavour: Flavour | None) -> None:
        """Switch dialect, keeping sequence number, signing state and any partial packet."""
        if flavour == self.flavour:
            return
        old = self._mav
        new = self._new_mav(_DIALECTS[flavour], old.srcSystem, old.srcComponent)
        new.seq = old.seq
        new.signing = old.signing
        new.buf, new.buf_index, new.expected_length = old.buf, old.buf_index, old.expected_length
        self._mav = new
        self.flavour = flavour
        _log.info("MAVLink dialect for %s: %s", flavour, _DIALECTS[flavour].__name__)

    # ------------------------------------------------------------------ signing
    def enable_signing(
        self,
        secret_key: bytes,
        link_id: int,
        initial_timestamp: int,
        allow_unsigned: Callable[[int], bool] | None = None,
    ) -> None:
        """Sign everything we send and reject unsigned or badly signed packets.

        ``initial_timestamp`` is in MAVLink signing units (10 us since 2015-01-01 UTC);
        ``allow_unsigned(msg_id)`` may let chosen unsigned messages through (default: none).
        """
        if len(secret_key) != 32:
            raise LinkError(f"signing key must be 32 bytes, got {len(secret_key)}")
        signing = self._mav.signing
        signing.secret_key = bytes(secret_key)
        signing.link_id = int(link_id) & 0xFF
        signing.timestamp = int(initial_timestamp)
        signing.sign_outgoing = True
        policy = allow_unsigned or (lambda _msg_id: False)
        signing.allow_unsigned_callback = lambda _mav, msg_id: bool(policy(msg_id))

    @property
    def signing_enabled(self) -> bool:
        return self._mav.signing.secret_key is not None

    # ------------------------------------------------------------------ encode / parse
    def encode(self, name: str, *args, **kwargs) -> bytes:
        """Pack one message (``encode("HEARTBEAT", type=..., ...)``) with our identity."""
        try:
            factory = getattr(self._mav, f"{name.lower()}_encode")
        except AttributeError:
            raise LinkError(f"cannot encode unknown message {name!r}") from None
        try:
            buf = bytes(factory(*args, **kwargs).pack(self._mav))
        except (struct.error, TypeError, ValueError) as exc:
            raise LinkError(f"cannot encode {name}: {exc}") from exc
        self._mav.seq = (self._mav.seq + 1) % 256
        self.stats.packets_out += 1
        return buf

    def parse(self, data: bytes) -> list:
        """Every complete, valid message in ``data`` (pymavlink message objects, in order).

        Bad CRC, bad framing and rejected signatures are counted in ``stats`` and dropped.
        """
        if not data:
            return []
        before_reject = self._mav.signing.reject_count
        out = []
        for msg in self._mav.parse_buffer(bytes(data)) or []:
            kind = msg.get_type()
            if kind == "BAD_DATA":
                if "signature" in str(getattr(msg, "reason", "")).lower():
                    continue  # counted from pymavlink's own signing counters below
                self.stats.bad_data += 1
            elif kind.startswith("UNKNOWN_"):
                self.stats.unknown_messages += 1
            else:
                self.stats.packets_in += 1
                out.append(msg)
        # pymavlink counts every refusal (unsigned, or badly signed and then refused) once.
        self.stats.signature_rejected += self._mav.signing.reject_count - before_reject
        return out


def raw_bytes(msg) -> bytes:
    """The packet a parsed message came from (for .tlog recording)."""
    return bytes(msg.get_msgbuf())


def iter_tlog(data: bytes) -> Iterator[tuple[int, object]]:
    """``(timestamp_us, message)`` for each record of a pymavlink .tlog (8-byte BE usec + packet).

    Truncated trailing records are ignored; corrupt packets are skipped.
    """
    mav = Codec._new_mav(_apm, 0, 0)
    off, n = 0, len(data)
    while off + 8 + 8 <= n:
        (t_us,) = _TLOG_STAMP.unpack_from(data, off)
        magic = data[off + 8]
        if magic == 0xFD:
            plen = data[off + 9]
            signed = data[off + 10] & 0x01
            size = 10 + plen + 2 + (13 if signed else 0)
        elif magic == 0xFE:
            size = 6 + data[off + 9] + 2
        else:
            _log.warning("tlog: bad packet marker at byte %d, stopping", off + 8)
            return
        if off + 8 + size > n:
            return
        for msg in mav.parse_buffer(data[off + 8 : off + 8 + size]) or []:
            if msg.get_type() != "BAD_DATA" and not msg.get_type().startswith("UNKNOWN_"):
                yield t_us, msg
        off += 8 + size


def tlog_record(t_us: int, packet: bytes) -> bytes:
    """One .tlog record: 8-byte big-endian microseconds, then the raw packet."""
    return _TLOG_STAMP.pack(max(0, int(t_us))) + packet


class MavutilTransport:
    """Bytes in and out through `mavutil`'s socket/serial classes, non-blocking.

    ``kind`` is ``udpin``, ``udpout``, ``tcp`` or ``serial``; ``address`` is ``host:port``
    or a device path.
    """

    def __init__(self, kind: str, address: str, baud: int = 57600) -> None:
        try:
            if kind == "serial":
                self._port = mavutil.mavserial(address, baud=baud)
            elif kind == "udpin":
                self._port = mavutil.mavudp(address, input=True)
            elif kind == "udpout":
                self._port = mavutil.mavudp(address, input=False)
            elif kind == "tcp":
                self._port = mavutil.mavtcp(address, retries=0)
            else:
                raise LinkError(f"unknown transport kind {kind!r}")
        except ImportError as exc:
            raise LinkError(f"cannot open {kind}:{address}: {exc} (pyserial is needed for serial ports)") from exc
        except OSError as exc:
            raise LinkError(f"cannot open {kind}:{address}: {exc}") from exc
        self.kind = kind
        self._udp = kind in ("udpin", "udpout")

    def read(self) -> bytes:
        """Whatever is available now (b"" when nothing); one datagram for UDP."""
        try:
            data = self._port.recv() if self._udp else self._port.recv(4096)
        except OSError as exc:
            raise LinkError(f"{self.kind} read failed: {exc}") from exc
        return bytes(data) if data else b""

    def write(self, data: bytes) -> None:
        self._port.write(data)

    def close(self) -> None:
        self._port.close()
