"""The companion's fast decoder (`link.codec._Unpacker`) returns what pymavlink's ``MAVLink.decode``
returns, and refuses what it refuses for the same reason (issue 10: the receive path without
pymavlink's per-frame slicing and loops).

Every message type the companion reads, in both dialects, as MAVLink 2 (random values, all zero
so the payload is truncated to one byte, signed) and MAVLink 1 where the id fits; then hostile
bytes: every single-byte corruption and truncation of those frames through the whole `Codec`,
compared with the same `Codec` decoding through pymavlink only.
"""

from __future__ import annotations

import math
import random

import pytest
from pymavlink.dialects.v20 import ardupilotmega as apm
from pymavlink.dialects.v20 import common

from link import codec as codec_mod
from link.codec import FAST_DECODED_TYPES, Codec, _Unpacker, _unpackers
from link.messages import DECODED_TYPES
from link.ports import Flavour
from link.target_sources import CAR_MESSAGE_TYPES

_INT_RANGES = {"int8_t": (-128, 127), "uint8_t": (0, 255), "int16_t": (-32768, 32767), "uint16_t": (0, 65535),
               "int32_t": (-2**31, 2**31 - 1), "uint32_t": (0, 2**32 - 1), "int64_t": (-2**63, 2**63 - 1),
               "uint64_t": (0, 2**64 - 1)}
_DIALECTS = {"common": (common, Flavour.PX4), "ardupilotmega": (apm, Flavour.ARDUPILOT)}
_KEY = bytes(range(32))


def _value(rng: random.Random, ftype: str, n: int, zero: bool):
    if ftype == "char":
        return b"" if zero else bytes(rng.randrange(32, 127) for _ in range(rng.randrange(0, n + 1)))
    if ftype in ("float", "double"):
        one = (lambda: 0.0) if zero else (lambda: rng.choice([rng.uniform(-1e4, 1e4), math.inf, -0.0]))
    else:
        lo, hi = _INT_RANGES[ftype]
        one = (lambda: 0) if zero else (lambda: rng.choice([rng.randint(lo, hi), lo, hi]))
    return [one() for _ in range(n)] if n else one()


def _fields(cls, rng: random.Random, zero: bool) -> dict:
    lengths = dict(zip(cls.ordered_fieldnames, cls.array_lengths))
    return {name: _value(rng, ftype, lengths[name], zero) for name, ftype in zip(cls.fieldnames, cls.fieldtypes)}


def _frames(mod, rng: random.Random) -> list[bytes]:
    """Frames of every fast-decoded type: v2 random, v2 all zero, v2 signed, v1 (ids < 256)."""
    plain = mod.MAVLink(None, srcSystem=1, srcComponent=1)
    signed = mod.MAVLink(None, srcSystem=7, srcComponent=3)
    signed.signing.secret_key, signed.signing.link_id, signed.signing.sign_outgoing = _KEY, 2, True
    signed.signing.timestamp = 1000
    out = []
    for cls in sorted(mod.mavlink_map.values(), key=lambda c: c.id):
        if cls.msgname not in FAST_DECODED_TYPES:
            continue
        for zero in (False, True):
            plain.seq = rng.randrange(256)
            out.append(bytes(cls(**_fields(cls, rng, zero)).pack(plain)))
        out.append(bytes(cls(**_fields(cls, rng, False)).pack(signed)))
        if cls.id < 256:
            out.append(bytes(cls(**_fields(cls, rng, False)).pack(plain, force_mavlink1=True)))
    return out


def _same(a, b) -> bool:
    """Equal message objects: type and every attribute (the header's too), NaN equal to NaN."""
    if type(a) is not type(b):
        return False
    da, db = dict(vars(a)), dict(vars(b))
    ha, hb = da.pop("_header"), db.pop("_header")
    return vars(ha) == vars(hb) and repr(sorted(da.items())) == repr(sorted(db.items()))


def test_the_fast_types_are_the_ones_the_companion_reads():
    assert FAST_DECODED_TYPES == set(DECODED_TYPES) | set(CAR_MESSAGE_TYPES)
    for mod, _ in _DIALECTS.values():
        assert {cls.msgname for cls in mod.mavlink_map.values()} >= FAST_DECODED_TYPES
        assert {u.cls.msgname for u in _unpackers(mod).values()} == FAST_DECODED_TYPES


@pytest.mark.parametrize("dialect", sorted(_DIALECTS))
@pytest.mark.parametrize("fastcrc", [True, False])
def test_every_message_the_companion_reads_decodes_to_pymavlinks_object(dialect, fastcrc):
    mod, _ = _DIALECTS[dialect]
    rx = mod.MAVLink(None, srcSystem=0, srcComponent=0)
    frames = _frames(mod, random.Random(11))
    kinds = set()
    for frame in frames:
        v2 = frame[0] == 0xFD
        msg_id = (frame[7] | frame[8] << 8 | frame[9] << 16) if v2 else frame[5]
        unpacker = _Unpacker(mod, mod.mavlink_map[msg_id])
        if not fastcrc:
            unpacker.mcrf4xx = None  # pymavlink's x25crc object, as without fastcrc
        msg, reason = unpacker.decode(frame, v2, 13 if v2 and frame[2] & 1 else 0)
        expected = rx.decode(bytearray(frame))
        assert reason is None and _same(msg, expected), (expected.get_type(), frame.hex())
        assert bytes(msg.get_msgbuf()) == frame
        kinds.add((expected.get_type(), v2, len(frame)))
    assert {k for k, _, _ in kinds} == FAST_DECODED_TYPES
    assert any(not v2 for _, v2, _ in kinds) and any(n < 20 for _, _, n in kinds)  # MAVLink 1; truncated payloads


def _hostile(frames: list[bytes], rng: random.Random) -> list[bytes]:
    """Every frame with one byte changed (each position, random values), cut short, or grown."""
    out = []
    for frame in frames:
        for i in range(len(frame)):
            bad = bytearray(frame)
            bad[i] = (bad[i] + rng.randrange(1, 256)) % 256
            out.append(bytes(bad))
        out.append(frame[:rng.randrange(1, len(frame))])
        out.append(frame + bytes([rng.randrange(256)]))
        grown = bytearray(frame)  # a length byte that claims more, with the bytes present: CRC must fail
        grown[1] = min(255, grown[1] + 1)
        out.append(bytes(grown) + b"\x00")
    return out


@pytest.mark.parametrize("dialect", sorted(_DIALECTS))
@pytest.mark.parametrize("signing", [False, True])
def test_hostile_bytes_are_refused_for_the_same_reasons_as_through_pymavlink(dialect, signing):
    mod, flavour = _DIALECTS[dialect]
    rng = random.Random(5)
    datagrams = _hostile(_frames(mod, rng), rng)
    datagrams += [bytes(rng.randrange(256) for _ in range(rng.randrange(1, 300))) for _ in range(300)]
    fast, slow = Codec(255, 190, flavour), Codec(255, 190, flavour)
    slow._fast = {}  # every frame through pymavlink's decode, as before the fast path
    if signing:
        for c in (fast, slow):
            c.enable_signing(_KEY, link_id=0, initial_timestamp=0, allow_unsigned=lambda msg_id: msg_id == 0)
    accepted = 0
    for data in datagrams:
        got, expected = fast.parse(data), slow.parse(data)
        assert len(got) == len(expected) and all(map(_same, got, expected)), data.hex()
        accepted += len(got)
    assert fast.stats.rejected == slow.stats.rejected
    assert fast.stats.packets_in == slow.stats.packets_in == accepted
    assert {"bad_crc", "truncated"} <= set(fast.stats.rejected)  # the hostile bytes reached the checks
    assert accepted > 0


def test_a_crc_failure_is_reported_unless_pymavlink_is_told_to_ignore_crcs(monkeypatch):
    frame = bytearray(common.MAVLink_attitude_message(1, 0.1, 0.2, 0.3, 0.0, 0.0, 0.0)
                      .pack(common.MAVLink(None, srcSystem=1, srcComponent=1)))
    frame[-1] ^= 0xFF
    assert _Unpacker(common, common.MAVLink_attitude_message).decode(bytes(frame), True, 0) == (None, "bad_crc")
    monkeypatch.setattr(common, "MAVLINK_IGNORE_CRC", "1")
    msg, reason = _Unpacker(common, common.MAVLink_attitude_message).decode(bytes(frame), True, 0)
    assert reason is None and msg.yaw == pytest.approx(0.3)
    assert codec_mod.FAST_DECODED_TYPES  # the module's table is what the codec uses


@pytest.mark.parametrize("dialect", sorted(_DIALECTS))
def test_a_length_byte_that_disagrees_with_the_frame_is_refused_like_pymavlink(dialect):
    # Unreachable through `Codec` (link.framing sizes a frame by its length byte), but the unpacker
    # keeps pymavlink's check of its own.
    mod, _ = _DIALECTS[dialect]
    rx = mod.MAVLink(None, srcSystem=0, srcComponent=0)
    for frame in _frames(mod, random.Random(3)):
        v2 = frame[0] == 0xFD
        msg_id = (frame[7] | frame[8] << 8 | frame[9] << 16) if v2 else frame[5]
        for delta in (-1, 1):
            bad = bytearray(frame)
            bad[1] = (bad[1] + delta) % 256
            with pytest.raises(mod.MAVError, match="length"):
                rx.decode(bytearray(bad))
            got = _Unpacker(mod, mod.mavlink_map[msg_id]).decode(bytes(bad), v2, 13 if v2 and frame[2] & 1 else 0)
            assert got == (None, "bad_payload")
