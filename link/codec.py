"""The MAVLink codec: the only module in `link/` that imports pymavlink (STYLE.md rule 2).

pymavlink is used for two things only: its generated MAVLink 2 dialect classes (``common``
for PX4, ``ardupilotmega`` for ArduPilot, chosen from HEARTBEAT.autopilot) to encode and
parse packets, and `mavutil`'s serial class as a byte transport (sockets: `link.transports`).
Message handling, mode tables and state live in small modules of our own.
"""

from __future__ import annotations

import hashlib
import hmac
import logging
import struct
from collections import Counter
from dataclasses import dataclass, field
from typing import Callable, Iterator

from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as _apm
from pymavlink.dialects.v20 import common as _common

from link import framing as _framing
from link.ports import Flavour, LinkError

_log = logging.getLogger("link")

_DIALECTS = {None: _common, Flavour.PX4: _common, Flavour.ARDUPILOT: _apm}

# MAV_AUTOPILOT values that select a dialect.
MAV_AUTOPILOT_ARDUPILOTMEGA = _common.MAV_AUTOPILOT_ARDUPILOTMEGA
MAV_AUTOPILOT_PX4 = _common.MAV_AUTOPILOT_PX4
MAV_AUTOPILOT_INVALID = _common.MAV_AUTOPILOT_INVALID

_TLOG_STAMP = struct.Struct(">Q")
# Each generated dialect defines its own MAVError class.
_MAV_ERRORS = (_common.MAVError, _apm.MAVError)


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
    """What the parser dropped (counted, never passed on).

    ``rejected`` counts by reason: ``bad_prefix``, ``truncated``, ``bad_crc``, ``bad_flags``
    (unknown incompatibility flags), ``bad_payload``, ``unknown_message``, ``unsigned``,
    ``bad_signature``, ``replayed`` (signing timestamp not newer than the stream's last).
    ``bad_data`` and ``signature_rejected`` are the framing and the signing totals.
    """

    packets_in: int = 0
    packets_out: int = 0
    rejected: Counter = field(default_factory=Counter)

    @property
    def signature_rejected(self) -> int:
        return sum(self.rejected[k] for k in _SIGNING_REASONS)

    @property
    def unknown_messages(self) -> int:
        return self.rejected["unknown_message"]

    @property
    def bad_data(self) -> int:
        return self.rejected.total() - self.signature_rejected - self.unknown_messages


# The message types the companion reads (link.messages.DECODED_TYPES and the car's types, a unit test
# keeps them equal): unpacked by `_Unpacker`; every other id goes through pymavlink's decode.
FAST_DECODED_TYPES = frozenset(("HEARTBEAT", "LOCAL_POSITION_NED", "ATTITUDE", "GLOBAL_POSITION_INT", "FOLLOW_TARGET",
                                "ODOMETRY", "EXTENDED_SYS_STATE", "SYS_STATUS", "COMMAND_ACK", "HOME_POSITION",
                                "GPS_GLOBAL_ORIGIN", "TIMESYNC", "STATUSTEXT", "PARAM_VALUE"))


class _Unpacker:
    """One message class's frame -> the message object pymavlink's ``MAVLink.decode`` would return.

    The same checks (length against the header, CRC with the class's CRC extra, the payload
    zero-padded when MAVLink 2 truncated it and cut to the struct's size) and the same object
    (the class's own constructor on the same field list, then ``_msgbuf``, ``_payload``, ``_crc``,
    ``_header``, ``_signed``), from precomputed offsets instead of per-frame slicing and loops
    (issue 10: ~2.5x faster a message). Unsigned as far as pymavlink knows: like the decoder it
    replaces (no key on the receiving object), the signature is `Codec`'s to check.
    tests/unit/test_link_codec_unpacker.py compares it with pymavlink for every message of
    both dialects, good and hostile.
    """

    def __init__(self, mod, cls) -> None:
        self.mod = mod
        self.cls = cls
        self.crc_extra = bytes([cls.crc_extra])
        self.mcrf4xx = getattr(mod, "mcrf4xx", None)
        self.struct = cls.unpacker
        self.size = cls.unpacker.size
        self.header = mod.MAVLink_header
        lengths, orders = cls.lengths, cls.orders
        # pymavlink's decode: plain messages reorder the tuple; with arrays, field i of the
        # constructor is t[tip] (a scalar or a string) or the list t[tip:tip + L].
        self.plain = sum(lengths) == len(lengths)
        picks = []
        for order in orders:
            tip = sum(lengths[:order])
            picks.append((tip, lengths[order]))
        self.picks = tuple(picks)
        self.order = tuple(orders)
        self.strings = "char" in cls.fieldtypes
        self.ignore_crc = bool(mod.MAVLINK_IGNORE_CRC)  # pymavlink reads MAV_IGNORE_CRC once at import

    def decode(self, frame: bytes, v2: bool, signature_len: int):
        """(message, None) or (None, reason), the reasons `Codec` gives pymavlink's errors."""
        headerlen = 10 if v2 else 6
        end = len(frame) - 2 - signature_len
        if frame[1] != end - headerlen:
            return None, "bad_payload"  # pymavlink: invalid MAVLink message length
        crc = frame[end] | frame[end + 1] << 8
        if self.mcrf4xx is not None:
            crc2 = self.mcrf4xx(frame[1:end] + self.crc_extra, 0xFFFF)
        else:
            x25 = self.mod.x25crc(frame[1:end])
            x25.accumulate(self.crc_extra)
            crc2 = x25.crc
        if crc != crc2 and not self.ignore_crc:
            return None, "bad_crc"
        payload = frame[headerlen:end]
        size = self.size
        if len(payload) < size:
            payload += bytes(size - len(payload))  # MAVLink 2 dropped trailing zeros
        try:
            t = self.struct.unpack(payload[:size])
        except struct.error:
            return None, "bad_payload"
        if self.plain:
            values = [t[i] for i in self.order]
        else:
            values = []
            for tip, n in self.picks:
                value = t[tip]
                values.append(value if n == 1 or isinstance(value, bytes) else list(t[tip:tip + n]))
        if self.strings:
            values = [v.rstrip(b"\x00") if isinstance(v, bytes) else v for v in values]
        try:
            m = self.cls(*values)
        except Exception:  # noqa: BLE001 - pymavlink turns any constructor failure into a MAVError
            return None, "bad_payload"
        msgbuf = bytearray(frame)
        m._signed = False
        m._msgbuf = msgbuf
        m._payload = msgbuf[6:end]  # sic: pymavlink's offset, for MAVLink 2 too
        m._crc = crc
        if v2:
            m._header = self.header(frame[7] | frame[8] << 8 | frame[9] << 16, frame[2], frame[3], frame[1], frame[4],
                                    frame[5], frame[6])
        else:
            m._header = self.header(frame[5], 0, 0, frame[1], frame[2], frame[3], frame[4])
        return m, None


def _unpackers(mod) -> dict[int, _Unpacker]:
    """The fast unpackers of one dialect by message id (built once per dialect)."""
    table = _UNPACKERS.get(mod)
    if table is None:
        table = _UNPACKERS[mod] = {cls.id: _Unpacker(mod, cls) for cls in mod.mavlink_map.values()
                                   if cls.msgname in FAST_DECODED_TYPES}
    return table


_UNPACKERS: dict = {}

_SIGNING_REASONS = frozenset(("unsigned", "bad_signature", "replayed"))
# A new signed stream may start at most this far (signing units, 10 us) behind our timestamp.
_SIGNING_NEW_STREAM_SLACK = 6_000_000


class Codec:
    """Encode and parse MAVLink 2 packets with one dialect, optionally signed.

    Parsing checks every candidate frame itself (`link.framing`): CRC and payload with
    pymavlink's generated ``decode``, then the signature and its timestamp here. (pymavlink's
    own check records a stream's timestamp before it verifies the signature, so one forged
    frame with a far-future timestamp would make it refuse the real sender from then on.)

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
        self._rx = self._new_mav(_DIALECTS[flavour], 0, 0)
        self._fast = _unpackers(_DIALECTS[flavour])
        self._key: bytes | None = None
        self._allow_unsigned: Callable[[int], bool] = lambda _msg_id: False
        self._stream_ts: dict[tuple[int, int, int], int] = {}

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
        """Switch dialect, keeping sequence number and signing state."""
        if flavour == self.flavour:
            return
        old = self._mav
        new = self._new_mav(_DIALECTS[flavour], old.srcSystem, old.srcComponent)
        new.seq = old.seq
        new.signing = old.signing
        self._mav = new
        self._rx = self._new_mav(_DIALECTS[flavour], 0, 0)
        self._fast = _unpackers(_DIALECTS[flavour])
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
        self._key = bytes(secret_key)
        self._allow_unsigned = allow_unsigned or (lambda _msg_id: False)

    @property
    def signing_enabled(self) -> bool:
        return self._key is not None

    # ------------------------------------------------------------------ encode / parse
    def encode(self, name: str, *args, **kwargs) -> bytes:
        """Pack one message (``encode("HEARTBEAT", type=..., ...)``) with our identity."""
        try:
            factory = getattr(self._mav, f"{name.lower()}_encode")
        except AttributeError:
            raise LinkError(f"cannot encode unknown message {name!r}") from None
        try:
            buf = bytes(factory(*args, **kwargs).pack(self._mav))
        except (struct.error, TypeError, ValueError, OverflowError) as exc:
            raise LinkError(f"cannot encode {name}: {exc}") from exc
        self._mav.seq = (self._mav.seq + 1) % 256
        self.stats.packets_out += 1
        return buf

    def parse(self, data: bytes, wanted: Callable[[int, int, str], bool] | None = None) -> list:
        """Every valid message in one datagram (pymavlink message objects, in order).

        A datagram holds whole frames: nothing is kept for the next call. Bad framing, CRC,
        payload and signatures are counted in ``stats`` by reason and dropped. ``wanted(sysid,
        compid, msg_type)``, when given, is asked from the header first: a frame it refuses is
        skipped without CRC or signature checks (the caller counts it).
        """
        if not data:
            return []
        if wanted is None:
            decode = self._decode_frame
        else:
            def decode(frame):
                return self._decode_frame(frame, wanted)
        return self._collect(_framing.scan_datagram(data, decode, self.stats.rejected))

    def stream_parser(self) -> Callable[[bytes], list]:
        """A parser for a byte stream (TCP, serial): ``feed(bytes) -> messages``, resynchronising."""
        scanner = _framing.StreamScanner(self._decode_frame, self.stats.rejected)
        return lambda data: self._collect(scanner.feed(bytes(data)))

    def _collect(self, msgs: list) -> list:
        self.stats.packets_in += len(msgs)
        return msgs

    def _decode_frame(self, frame: bytes, wanted: Callable[[int, int, str], bool] | None = None):
        """One candidate frame -> (message, None) or (None, reason); never raises."""
        v2 = frame[0] == _framing.MAGIC_V2
        signed = v2 and bool(frame[2] & _framing.IFLAG_SIGNED)
        if v2 and frame[2] & ~_framing.IFLAG_SIGNED:
            return None, "bad_flags"
        msg_id = (frame[7] | frame[8] << 8 | frame[9] << 16) if v2 else frame[5]
        known = _DIALECTS[self.flavour].mavlink_map
        if msg_id not in known:
            return None, "unknown_message"
        if wanted is not None:
            sysid, compid = (frame[5], frame[6]) if v2 else (frame[3], frame[4])
            if not wanted(sysid, compid, known[msg_id].msgname):
                return None, _framing.UNWANTED
        fast = self._fast.get(msg_id)
        if fast is not None:
            msg, reason = fast.decode(frame, v2, _framing.SIGNATURE_LEN if signed else 0)
            if reason is not None:
                return None, reason
        else:
            try:
                msg = self._rx.decode(bytearray(frame))
            except _MAV_ERRORS as exc:
                return None, "bad_crc" if "CRC" in str(exc) else "bad_payload"
            except (struct.error, ValueError, TypeError, IndexError, OverflowError, UnicodeDecodeError):
                return None, "bad_payload"
        if self._key is not None:
            reason = self._check_signature(frame, signed, msg_id)
            if reason is not None:
                return None, reason
        return msg, None

    def _check_signature(self, frame: bytes, signed: bool, msg_id: int) -> str | None:
        if not signed:
            return None if self._allow_unsigned(msg_id) else "unsigned"
        digest = hashlib.sha256(self._key + frame[:-6]).digest()[:6]
        if not hmac.compare_digest(digest, frame[-6:]):
            return "bad_signature"
        # Only a verified signature may move a stream's timestamp (replay protection).
        link_id, ts = frame[-13], int.from_bytes(frame[-12:-6], "little")
        stream = (link_id, frame[5], frame[6])
        last = self._stream_ts.get(stream)
        signing = self._mav.signing
        if last is not None and ts <= last:
            return "replayed"
        if last is None and ts + _SIGNING_NEW_STREAM_SLACK < signing.timestamp:
            return "replayed"
        self._stream_ts[stream] = ts
        signing.timestamp = max(signing.timestamp, ts)
        return None


def message_fields(name: str) -> tuple[tuple[str, str, int], ...]:
    """``(field, C type, array length or 0)`` of a message in `Codec.encode` argument order.

    For generating frames (fuzzing, tests) without importing pymavlink elsewhere.
    """
    cls = getattr(_apm, f"MAVLink_{name.lower()}_message", None)
    if cls is None:
        raise LinkError(f"unknown MAVLink message {name!r}")
    lengths = dict(zip(cls.ordered_fieldnames, cls.array_lengths))
    return tuple((f, t, lengths[f]) for f, t in zip(cls.fieldnames, cls.fieldtypes))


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


class SerialTransport:
    """A serial port through `mavutil.mavserial` (pyserial), non-blocking: a byte stream."""

    datagram = False

    def __init__(self, device: str, baud: int = 57600) -> None:
        try:
            self._port = mavutil.mavserial(device, baud=baud)
        except ImportError as exc:
            raise LinkError(f"cannot open {device}: {exc} (pyserial is needed for serial ports)") from exc
        except OSError as exc:
            raise LinkError(f"cannot open {device}: {exc}") from exc
        self.kind = "serial"

    def read(self) -> bytes:
        """Whatever bytes are available now (b"" when nothing)."""
        try:
            data = self._port.recv(4096)
        except OSError as exc:
            raise LinkError(f"serial read failed: {exc}") from exc
        return bytes(data) if data else b""

    def write(self, data: bytes) -> None:
        self._port.write(data)

    def close(self) -> None:
        self._port.close()
