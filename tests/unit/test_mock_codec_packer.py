"""The mock's fast packer (`sitl_mock.codec._Packer`) lays out every frame exactly as pymavlink's
message objects do (issue 10: the mock packs without building the object)."""

from __future__ import annotations

import random
import struct

import pytest

from sitl_mock.codec import DIALECTS, Codec, CodecError, _Packer

_INT_RANGES = {"int8_t": (-128, 127), "uint8_t": (0, 255), "int16_t": (-32768, 32767), "uint16_t": (0, 65535),
               "int32_t": (-2**31, 2**31 - 1), "uint32_t": (0, 2**32 - 1), "int64_t": (-2**63, 2**63 - 1),
               "uint64_t": (0, 2**64 - 1)}


def _value(rng: random.Random, ftype: str, n: int, zero: bool):
    if ftype == "char":
        return b"" if zero else bytes(rng.randrange(32, 127) for _ in range(rng.randrange(0, n + 1)))
    if ftype in ("float", "double"):
        one = (lambda: 0.0) if zero else (lambda: rng.uniform(-1e4, 1e4))
    else:
        lo, hi = _INT_RANGES[ftype]
        one = (lambda: 0) if zero else (lambda: rng.randint(lo, hi))
    return [one() for _ in range(n)] if n else one()


def _fields(cls, rng: random.Random, zero: bool = False) -> dict:
    lengths = dict(zip(cls.ordered_fieldnames, cls.array_lengths))
    return {name: _value(rng, ftype, lengths[name], zero) for name, ftype in zip(cls.fieldnames, cls.fieldtypes)}


@pytest.mark.parametrize("dialect", sorted(DIALECTS))
def test_every_message_of_the_dialect_packs_to_pymavlinks_bytes(dialect):
    mod = DIALECTS[dialect]
    mav = mod.MAVLink(None, srcSystem=1, srcComponent=1)
    rng = random.Random(7)
    classes = sorted({c for c in mod.mavlink_map.values()}, key=lambda c: c.id)
    assert len(classes) > 150
    for cls in classes:
        packer = _Packer(mod, cls)
        slow_crc = _Packer(mod, cls)
        slow_crc.mcrf4xx = None  # pymavlink's x25crc object, as without fastcrc
        for zero in (False, True):  # random values; all zero (the payload truncates to one byte)
            fields = _fields(cls, rng, zero)
            mav.seq = rng.randrange(256)
            expected = bytes(cls(**fields).pack(mav))
            assert packer.pack(dict(fields), mav.seq, 1, 1) == expected, cls.msgname
            assert slow_crc.pack(dict(fields), mav.seq, 1, 1) == expected, cls.msgname


def test_the_codec_packs_as_before_and_fails_as_before():
    codec = Codec(1, 1, "common")
    mod = DIALECTS["common"]
    mav = mod.MAVLink(None, srcSystem=1, srcComponent=1)
    data = codec.encode("STATUSTEXT", severity=6, text="Takeoff complete")  # str -> bytes, extensions defaulted
    assert data == bytes(mod.MAVLink_statustext_message(6, b"Takeoff complete").pack(mav))
    with pytest.raises(CodecError):
        codec.encode("HEARTBEAT", type=2, autopilot=12, base_mode=1, custom_mode=0)  # a field missing
    with pytest.raises(CodecError):
        codec.encode("HEARTBEAT", type=2, autopilot=12, base_mode=1, custom_mode=0, system_status=3,
                     mavlink_version=3, bogus=1)
    with pytest.raises(CodecError):
        codec.encode("HEARTBEAT", type=300, autopilot=12, base_mode=1, custom_mode=0, system_status=3,
                     mavlink_version=3)  # out of range for uint8
    assert struct.unpack_from("<B", codec.encode("TIMESYNC", tc1=0, ts1=5), 4)[0] == 1  # seq counts frames sent
