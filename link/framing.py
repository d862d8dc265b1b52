"""Finding MAVLink frames in bytes: per datagram, or in a stream that resynchronises.

MAVLink over UDP puts whole frames in each datagram, so a datagram is parsed on its own with
a fresh state (`scan_datagram`): a partial frame at its end is a rejection, never glued onto
the next datagram, whoever sent it. A byte stream (TCP, serial) has no boundaries: `StreamScanner`
keeps the unparsed tail, and when a candidate frame fails (bad CRC, bad signature, ...) it
drops only the marker byte and looks again from the next byte, so a stray ``0xFD`` costs at
most the frame it overlaps. A candidate still waiting for bytes is given up as soon as a later
marker starts a complete valid frame, so a stray marker claiming 265 bytes does not delay the
valid frames behind it either.

(pymavlink's ``robust_parsing`` does neither: a failed candidate skips its whole claimed
length, swallowing the valid frames inside it, and its buffer carries a partial frame into
the next datagram. tests/unit/test_link_framing.py shows both.)

This module knows only the frame layout; checking and decoding a candidate is the
``decode(frame) -> (message, None) | (None, reason)`` callable `link.codec` passes in.
Rejections are counted once per run of bytes that did not form a valid frame, under the
reason of the first failure in the run (``bad_prefix``: bytes that are no frame start;
``truncated``: a datagram ended inside a frame; the codec's reasons otherwise). In a
datagram, a frame whose header names a source nobody listens to may be skipped unchecked
(`UNWANTED`): a flood of strangers' frames then costs a header read each, not a decode.
"""

from __future__ import annotations

from collections import Counter
from typing import Callable

MAGIC_V1 = 0xFE
MAGIC_V2 = 0xFD
HEADER_V1 = 6
HEADER_V2 = 10
CRC_LEN = 2
SIGNATURE_LEN = 13
IFLAG_SIGNED = 0x01
MAX_FRAME = HEADER_V2 + 255 + CRC_LEN + SIGNATURE_LEN  # 280 bytes

Decode = Callable[[bytes], tuple[object, str | None]]
UNWANTED = "unwanted"  # decode's answer for a frame whose source nobody wants (datagrams only)

_MARKERS = (MAGIC_V1, MAGIC_V2)


def frame_size(buf, i: int) -> int | None:
    """Total size of the candidate frame starting at ``buf[i]`` (a marker), None if <3 bytes."""
    if len(buf) - i < 3:
        return None
    if buf[i] == MAGIC_V2:
        return HEADER_V2 + buf[i + 1] + CRC_LEN + (SIGNATURE_LEN if buf[i + 2] & IFLAG_SIGNED else 0)
    return HEADER_V1 + buf[i + 1] + CRC_LEN


def _next_marker(buf, i: int) -> int:
    """Index of the next frame marker at or after ``i`` (len(buf) if none)."""
    a, b = buf.find(MAGIC_V2, i), buf.find(MAGIC_V1, i)
    if a < 0:
        return b if b >= 0 else len(buf)
    return a if b < 0 else min(a, b)


class _Runs:
    """Counts one rejection per run of bad bytes (the first failure's reason)."""

    def __init__(self, rejected: Counter, in_sync: bool = True) -> None:
        self.rejected = rejected
        self.in_sync = in_sync

    def bad(self, reason: str) -> None:
        if self.in_sync:
            self.rejected[reason] += 1
            self.in_sync = False

    def good(self) -> None:
        self.in_sync = True


def _scan(buf: bytes, decode: Decode, runs: _Runs, final: bool, skip_unknown: bool) -> tuple[list, int]:
    """Frames in ``buf``; returns (messages, bytes consumed). ``final``: no more bytes will come."""
    out: list = []
    i, n = 0, len(buf)
    while i < n:
        j = _next_marker(buf, i)
        if j > i:
            runs.bad("bad_prefix")
            i = j
            continue
        size = frame_size(buf, i)
        if size is None or n - i < size:
            if final:
                runs.bad("truncated")
                i += 1
                continue
            later = _later_valid_frame(buf, i + 1, decode)
            if later is None:
                break  # wait for the rest of this frame
            runs.bad("truncated")
            k, k_size, msg = later
            out.append(msg)  # decoded once: a second decode would look like a replay when signed
            runs.good()
            i = k + k_size
            continue
        msg, reason = decode(buf[i:i + size])
        if reason is None:
            out.append(msg)
            runs.good()
            i += size
        elif reason == UNWANTED:
            # A well-formed frame from a source nobody listens to: skipped by its length, not
            # checked further (cheap under a flood); the caller counted it.
            runs.good()
            i += size
        elif reason == "unknown_message" and skip_unknown:
            # A datagram's frames are whole: an id we have no definition for is skipped by its length.
            runs.rejected[reason] += 1
            i += size
        else:
            runs.bad(reason)
            i += 1
    return out, i


def _later_valid_frame(buf, start: int, decode: Decode) -> tuple[int, int, object] | None:
    """(offset, size, message) of the first complete frame after ``start`` that decodes."""
    k = start
    while (k := _next_marker(buf, k)) < len(buf):
        size = frame_size(buf, k)
        if size is not None and len(buf) - k >= size:
            msg, reason = decode(bytes(buf[k:k + size]))
            if reason is None:
                return k, size, msg
        k += 1
    return None


def scan_datagram(data: bytes, decode: Decode, rejected: Counter) -> list:
    """Every valid frame in one datagram, decoded; rejections counted into ``rejected``."""
    out, _ = _scan(bytes(data), decode, _Runs(rejected), final=True, skip_unknown=True)
    return out


class StreamScanner:
    """Frames from a byte stream (TCP, serial), resynchronising after any bad byte.

    The unparsed tail is kept between `feed` calls; it never grows beyond two frames (older
    bytes that cannot start a frame are counted and dropped).
    """

    def __init__(self, decode: Decode, rejected: Counter) -> None:
        self._decode = decode
        self._buf = bytearray()
        self._runs = _Runs(rejected)

    def feed(self, data: bytes) -> list:
        self._buf += data
        out, used = _scan(bytes(self._buf), self._decode, self._runs, final=False, skip_unknown=False)
        del self._buf[:used]
        if len(self._buf) > 2 * MAX_FRAME:  # cannot happen for a well-formed stream; bound it anyway
            self._runs.bad("truncated")
            del self._buf[: len(self._buf) - MAX_FRAME]
        return out

    @property
    def pending(self) -> int:
        """Bytes waiting for the rest of a frame."""
        return len(self._buf)
