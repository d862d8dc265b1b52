"""Framing under hostile bytes: per-datagram parsing, stream resynchronisation, signing (issue 8)."""

from collections import Counter

import pytest
from pymavlink.dialects.v20 import common

from link.codec import Codec
from link.framing import frame_size, scan_datagram
from link.signing import key_from_passphrase, signing_timestamp

KEY = key_from_passphrase("chase")
TS = signing_timestamp(1.8e9)


def _peer(sysid=1, compid=1, key=None, ts=TS + 100):
    mav = common.MAVLink(None, srcSystem=sysid, srcComponent=compid)
    if key is not None:
        mav.signing.secret_key, mav.signing.sign_outgoing, mav.signing.timestamp = key, True, ts
    return mav


def _pack(mav, msg):
    buf = bytes(msg.pack(mav))
    mav.seq = (mav.seq + 1) % 256
    return buf


def _heartbeat(mav):
    return _pack(mav, mav.heartbeat_encode(2, 12, 0, 0, 3))


def _position(mav, t_ms=1000, x=1.0):
    return _pack(mav, mav.local_position_ned_encode(t_ms, x, 2.0, -3.0, 0.1, 0.2, 0.3))


def test_pymavlink_robust_parsing_lets_a_stray_marker_eat_the_next_datagrams():
    # The failure of issue 8, blocker 2, on pymavlink's own parser: why we frame ourselves.
    mav = _peer()
    rx = common.MAVLink(None)
    rx.robust_parsing = True
    got = []
    for datagram in [b"\xfd"] + [_position(mav, t) for t in range(10)]:
        got += [m for m in rx.parse_buffer(datagram) or [] if m.get_type() == "LOCAL_POSITION_NED"]
    assert len(got) < 10  # frames lost to the stranger's one byte


def test_a_lone_marker_or_a_truncated_frame_in_one_datagram_cannot_touch_the_next():
    mav, codec = _peer(), Codec(1, 191)
    frames = [_position(mav, t) for t in range(20)]
    got = []
    for i, frame in enumerate(frames):
        codec.parse(b"\xfd")  # the attack: datagrams of one 0xFD ...
        codec.parse(frame[: 3 + i % 20])  # ... and truncated MAVLink 2 frames, between every valid one
        codec.parse(b"\xfd\xff\x01")  # a header claiming a 280-byte signed frame
        got += codec.parse(frame)
    assert [m.time_boot_ms for m in got] == list(range(20))
    assert codec.stats.rejected["truncated"] == 60 and codec.stats.bad_data == 60


def test_garbage_and_broken_frames_inside_a_datagram_do_not_hide_the_valid_frames_after_them():
    mav = _peer()
    good = [_position(mav, t) for t in range(3)]
    broken = bytearray(good[1])
    broken[12] ^= 0x40
    datagram = b"junk" + good[0] + b"\xfd\xfd\xfe" + bytes(broken) + good[2] + _heartbeat(mav)
    rejected = Counter()
    got = scan_datagram(datagram, Codec(1, 191)._decode_frame, rejected)
    assert [m.get_type() for m in got] == ["LOCAL_POSITION_NED", "LOCAL_POSITION_NED", "HEARTBEAT"]
    assert [m.time_boot_ms for m in got[:2]] == [0, 2]
    # one rejection per run of bad bytes: the prefix; then the markers (the first claims 265 bytes,
    # more than the datagram holds) and the broken frame together
    assert rejected == Counter({"bad_prefix": 1, "truncated": 1})


def test_stream_parser_resynchronises_one_byte_after_a_stray_marker():
    mav, codec = _peer(), Codec(1, 191)
    feed = codec.stream_parser()
    frames = [_position(mav, t) for t in range(30)]
    stream = b""
    for i, f in enumerate(frames):
        stream += (b"\xfd" if i % 3 == 0 else b"") + f  # a stray 0xFD before every third frame
    got = []
    for k in range(0, len(stream), 7):  # arbitrary read sizes
        got += feed(stream[k:k + 7])
    assert [m.time_boot_ms for m in got] == list(range(30))  # none swallowed
    assert codec.stats.rejected.total() == 10


def test_pymavlink_robust_parsing_on_a_stream_swallows_frames_that_ours_keeps():
    mav = _peer()
    stream = b"".join((b"\xfd" if i % 3 == 0 else b"") + _position(mav, i) for i in range(30))
    rx = common.MAVLink(None)
    rx.robust_parsing = True
    theirs = [m for m in rx.parse_buffer(stream) or [] if m.get_type() == "LOCAL_POSITION_NED"]
    ours = Codec(1, 191).stream_parser()(stream)
    assert len(theirs) < 30 == len(ours)


def test_a_stray_marker_at_the_end_of_a_stream_read_does_not_delay_the_next_frames():
    mav, codec = _peer(), Codec(1, 191)
    feed = codec.stream_parser()
    assert feed(b"\xfd\xf0\x00") == []  # claims a 252-byte payload: wait for more ...
    got = feed(_position(mav, 7))  # ... but a complete valid frame behind it wins at once
    assert [m.time_boot_ms for m in got] == [7]


def test_a_stream_frame_split_across_reads_is_reassembled():
    frame = _position(_peer(), 42)
    feed = Codec(1, 191).stream_parser()
    assert feed(frame[:5]) == [] and feed(frame[5:20]) == []
    (msg,) = feed(frame[20:])
    assert msg.time_boot_ms == 42


def test_frame_size_reads_v1_v2_and_signed_headers():
    assert frame_size(b"\xfd\x1c\x00", 0) == 10 + 28 + 2
    assert frame_size(b"\xfd\x1c\x01", 0) == 10 + 28 + 2 + 13
    assert frame_size(b"\xfe\x09\x00", 0) == 6 + 9 + 2
    assert frame_size(b"\xfd\x1c", 0) is None


def test_unknown_incompat_flags_are_rejected_as_bad_flags():
    frame = bytearray(_heartbeat(_peer()))
    frame[2] |= 0x02
    codec = Codec(1, 191)
    assert codec.parse(bytes(frame)) == [] and codec.stats.rejected["bad_flags"] == 1


def _signed_codec():
    codec = Codec(1, 191)
    codec.enable_signing(KEY, 0, TS)
    return codec


def test_a_forged_signature_with_a_future_timestamp_does_not_lock_out_the_real_sender():
    # pymavlink records the stream's timestamp before checking the signature; we do not.
    codec = _signed_codec()
    forger = _peer(key=key_from_passphrase("not the key"), ts=2**47)
    assert codec.parse(_heartbeat(forger)) == [] and codec.stats.rejected["bad_signature"] == 1
    real = _peer(key=KEY)
    assert [m.get_type() for m in codec.parse(_heartbeat(real))] == ["HEARTBEAT"]

    theirs = common.MAVLink(None)
    theirs.signing.secret_key = KEY
    theirs.signing.timestamp = TS
    theirs.signing.allow_unsigned_callback = lambda *_: False
    theirs.robust_parsing = True
    theirs.parse_buffer(_heartbeat(_peer(key=key_from_passphrase("not the key"), ts=2**47)))
    assert not [m for m in theirs.parse_buffer(_heartbeat(_peer(key=KEY, ts=TS + 200))) or []
                if m.get_type() == "HEARTBEAT"]  # pymavlink's check locks the real sender out


def test_signed_frames_replayed_or_unsigned_are_rejected_by_reason():
    codec = _signed_codec()
    real = _peer(key=KEY)
    first = _heartbeat(real)
    assert len(codec.parse(first)) == 1
    assert codec.parse(first) == [] and codec.stats.rejected["replayed"] == 1
    assert codec.parse(_heartbeat(_peer())) == [] and codec.stats.rejected["unsigned"] == 1
    stale = _peer(sysid=9, key=KEY, ts=TS - 10_000_000)  # a new stream 100 s in our past
    assert codec.parse(_heartbeat(stale)) == [] and codec.stats.rejected["replayed"] == 2
    assert codec.stats.signature_rejected == 3 and codec.stats.bad_data == 0


@pytest.mark.parametrize("signed", [False, True])
def test_every_truncation_of_a_valid_frame_is_rejected_and_the_next_frame_still_parses(signed):
    codec = _signed_codec() if signed else Codec(1, 191)
    mav = _peer(key=KEY if signed else None)
    frame = _position(mav, 5)
    for cut in range(len(frame)):
        assert codec.parse(frame[:cut]) == []
    assert [m.time_boot_ms for m in codec.parse(frame)] == [5]


def test_a_signed_frame_found_behind_a_stray_marker_is_taken_once_not_refused_as_a_replay():
    codec = _signed_codec()
    feed = codec.stream_parser()
    mav = _peer(key=KEY)
    assert feed(b"\xfd\xf0\x01") == []  # claims a long signed frame
    first, second = _position(mav, 1), _position(mav, 2)
    got = feed(first) + feed(second)
    assert [m.time_boot_ms for m in got] == [1, 2] and codec.stats.rejected["replayed"] == 0
