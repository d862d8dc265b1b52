"""Fuzz the companion's MAVLink receive path with random and mutated frames (issue 8).

Every case goes through the code that flies: a real UDP socket on loopback into the ``udpin``
transport, `link.codec` (per-datagram framing, CRC, signature), `link.messages.Decoder`
(validation), the `MavlinkAutopilot` telemetry reducer and the `MavlinkCarSource`, and the
same bytes as one TCP-like stream through the resynchronising stream parser. Cases: valid
frames of every message type the companion reads with random field values (NaN, inf,
float32/int extremes), bit flips, truncations, concatenations, 0xFD/0xFE floods, wrong length
bytes, bad CRCs, unknown flags, random bytes, MAVLink 1 frames; unsigned or signed (right key,
wrong key, replayed, future timestamps) with a key on the companion.

A crash is any exception out of ``poll``/``telemetry``/``drain``, or a value that breaks the
adapters' contract (a non-finite or implausible position passed on). Rejections are counted
by reason at each layer.

Run: ``python benchmarks/fuzz_link.py --frames 100000 --seed 0`` (add ``--signed`` for a keyed
link). tests/unit/test_fuzz_link.py runs a short seeded version in CI.
"""

from __future__ import annotations

import argparse
import logging
import math
import random
import select
import socket
import struct
import sys
import time
import traceback
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np  # noqa: E402

from companion.clock import SimClock  # noqa: E402
from link.codec import Codec, message_fields  # noqa: E402
from link.config import LinkConfig  # noqa: E402
from link.connection import MavlinkConnection  # noqa: E402
from link.mavlink_autopilot import MavlinkAutopilot  # noqa: E402
from link.messages import DECODED_TYPES, MAX_LOCAL_M  # noqa: E402
from link.signing import key_from_passphrase, signing_timestamp  # noqa: E402
from link.target_sources import MavlinkCarSource  # noqa: E402

UNIX_S = 1.8e9
KEY = key_from_passphrase("fuzz key")
WRONG_KEY = key_from_passphrase("not the key")
BATCH = 64  # datagrams in flight before the companion polls (well inside the socket buffer)

_FLOAT_SPECIALS = (math.nan, math.inf, -math.inf, 0.0, -0.0, 3.4028235e38, -3.4028235e38, 1e-45, 1.0, -1.0)
_INT_RANGES = {
    "int8_t": (-128, 127), "uint8_t": (0, 255), "int16_t": (-32768, 32767), "uint16_t": (0, 65535),
    "int32_t": (-2**31, 2**31 - 1), "uint32_t": (0, 2**32 - 1), "int64_t": (-2**63, 2**63 - 1),
    "uint64_t": (0, 2**64 - 1), "uint8_t_mavlink_version": (0, 255),
}
_FIELDS = {name: message_fields(name) for name in DECODED_TYPES}
MUTATIONS = ("valid", "bitflip", "truncate", "concat", "marker_flood", "wrong_length", "bad_crc", "flags",
             "garbage", "mavlink1")


@dataclass
class FuzzReport:
    frames: int = 0
    datagrams: int = 0
    accepted: int = 0
    mutations: Counter = field(default_factory=Counter)
    framing: Counter = field(default_factory=Counter)  # link.codec rejections by reason
    stream_framing: Counter = field(default_factory=Counter)
    validation: Counter = field(default_factory=Counter)  # link.messages.Decoder by reason
    routing: Counter = field(default_factory=Counter)  # ignored systems, foreign addresses, clashes
    car_dropped_no_origin: int = 0
    crashes: int = 0
    crash_samples: list = field(default_factory=list)
    wall_s: float = 0.0

    def lines(self) -> list[str]:
        out = [f"frames fuzzed: {self.frames} in {self.datagrams} datagrams ({self.wall_s:.1f} s); "
               f"accepted as valid frames: {self.accepted}; crashes: {self.crashes}",
               "mutations: " + _fmt(self.mutations),
               "rejected by the codec (datagrams): " + _fmt(self.framing),
               "rejected by the codec (same bytes as a stream): " + _fmt(self.stream_framing),
               "rejected by validation: " + _fmt(self.validation),
               "not routed: " + _fmt(self.routing) + f", car before origin: {self.car_dropped_no_origin}"]
        out += [f"crash: {c}" for c in self.crash_samples]
        return out


def _fmt(c: Counter) -> str:
    return ", ".join(f"{k} {v}" for k, v in sorted(c.items(), key=lambda kv: -kv[1])) or "none"


def _value(rng: random.Random, ctype: str):
    if ctype in ("float", "double"):
        r = rng.random()
        if r < 0.3:
            return rng.choice(_FLOAT_SPECIALS)
        return rng.gauss(0.0, 10.0 ** rng.randint(-3, 8))
    if ctype == "char":
        return bytes(rng.randrange(256) for _ in range(rng.randint(0, 50)))
    lo, hi = _INT_RANGES[ctype]
    r = rng.random()
    if r < 0.3:
        return rng.choice((lo, hi, 0, 1))
    return rng.randint(lo, hi)


def random_message(rng: random.Random, name: str) -> list:
    """Random argument values for ``Codec.encode(name, *args)``."""
    args = []
    for _fname, ctype, n in _FIELDS[name]:
        if ctype == "char":
            args.append(_value(rng, "char")[: n or 50])
        elif n:
            args.append([_value(rng, ctype) for _ in range(n)])
        else:
            args.append(_value(rng, ctype))
    return args


class Generator:
    """Seeded frames, mutated as `MUTATIONS` says."""

    def __init__(self, seed: int, signed: bool) -> None:
        self.rng = random.Random(seed)
        self.signed = signed
        self.codecs = {}
        self.report_mutations = Counter()

    def _codec(self, sysid: int, compid: int, key: bytes | None, future: bool) -> Codec:
        k = (sysid, compid, key, future)
        c = self.codecs.get(k)
        if c is None:
            c = self.codecs[k] = Codec(sysid, compid)
            if key is not None:
                c.enable_signing(key, 0, signing_timestamp(UNIX_S) + (2**44 if future else 1000))
        return c

    def frame(self) -> bytes:
        rng = self.rng
        sysid, compid = rng.choice(((1, 1), (1, 1), (1, 1), (2, 1), (2, 1), (1, 191), (7, 1), (1, 190)))
        key = None
        future = False
        if self.signed:
            key = rng.choice((KEY, KEY, KEY, WRONG_KEY, None))
            # forgeries with a far-future timestamp: must not lock the real sender out
            future = key is WRONG_KEY and rng.random() < 0.5
        codec = self._codec(sysid, compid, key, future)
        name = rng.choice(DECODED_TYPES)
        for _ in range(20):
            try:
                return codec.encode(name, *random_message(rng, name))
            except Exception:  # noqa: BLE001 - a value pymavlink cannot pack: draw another
                continue
        return codec.encode("HEARTBEAT", 2, 12, 0, 0, 3)

    def datagram(self) -> tuple[bytes, int, str]:
        """(bytes, frames it was made of, mutation)."""
        rng = self.rng
        kind = rng.choice(MUTATIONS)
        f = bytearray(self.frame())
        n = 1
        if kind == "bitflip":
            for _ in range(rng.randint(1, 8)):
                f[rng.randrange(len(f))] ^= 1 << rng.randrange(8)
        elif kind == "truncate":
            f = f[: rng.randrange(len(f))]
        elif kind == "concat":
            parts = [f] + [bytearray(self.frame()) for _ in range(rng.randint(1, 3))]
            for p in parts:
                if rng.random() < 0.3:
                    p[rng.randrange(len(p))] ^= 0xFF
            n = len(parts)
            f = bytearray().join(parts)
        elif kind == "marker_flood":
            f = bytearray(rng.choice((b"\xfd", b"\xfe", b"\xfd\xfe")) * rng.randint(1, 150))
            n = 1
        elif kind == "wrong_length":
            f[1] = rng.randrange(256)
        elif kind == "bad_crc":
            crc_at = len(f) - 2 - (13 if f[2] & 1 else 0)
            f[crc_at] ^= rng.randint(1, 255)
        elif kind == "flags":
            f[2] = rng.randrange(256)
        elif kind == "garbage":
            f = bytearray(rng.randrange(256) for _ in range(rng.randint(1, 300)))
        elif kind == "mavlink1":
            payload = bytes(rng.randrange(256) for _ in range(rng.randint(0, 40)))
            f = bytearray(struct.pack("<BBBBBB", 0xFE, len(payload), 0, *rng.choice(((1, 1), (2, 1))),
                                      rng.choice((0, 30, 32, 33, 77, 111, 242)))) + payload + b"\x00\x00"
        return bytes(f), n, kind


class _Stream:
    """A byte-stream transport (like TCP) the fuzz bytes are pushed into."""

    datagram = False

    def __init__(self) -> None:
        self.chunks: list[bytes] = []

    def read(self) -> bytes:
        return self.chunks.pop(0) if self.chunks else b""

    def write(self, data: bytes) -> None:
        return None

    def close(self) -> None:
        return None


def _free_port() -> int:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    return port


class Rig:
    """The companion's receive path on a real udpin socket, plus a stream twin."""

    def __init__(self, signed: bool) -> None:
        self.clock = SimClock(tick_s=0.001)
        port = _free_port()
        key = KEY if signed else None
        cfg = LinkConfig(connect=f"udpin:127.0.0.1:{port}", command_timeout_s=0.1, command_retries=0)
        self.conn = MavlinkConnection(cfg.connect, self.clock, sysid=1, compid=191, signing_key=key,
                                      heartbeat_rate_hz=1.0, unix_time_s=UNIX_S)
        self.ap = MavlinkAutopilot(cfg, self.clock, connection=self.conn)
        self.car = MavlinkCarSource(self.conn, 2, 1, origin_fn=lambda: self.ap.origin)
        self.stream = _Stream()
        self.sconn = MavlinkConnection(self.stream, self.clock, sysid=1, compid=191, signing_key=key,
                                       heartbeat_rate_hz=0, unix_time_s=UNIX_S)
        self.sap = MavlinkAutopilot(cfg, self.clock, connection=self.sconn)
        self.scar = MavlinkCarSource(self.sconn, 2, 1, origin_fn=lambda: self.sap.origin)
        self.autopilot = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.autopilot.bind(("127.0.0.1", 0))
        self.autopilot.setblocking(False)
        self.stranger = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.stranger.bind(("127.0.0.1", 0))
        self.dest = ("127.0.0.1", port)
        self.sent = 0
        # A real autopilot first (so the link locks and the telemetry reducer is reached), with
        # a home position (so the car's geodetic messages are converted too).
        real = Codec(1, 1)
        if signed:
            real.enable_signing(KEY, 0, signing_timestamp(UNIX_S) + 10)
        hello = [real.encode("HEARTBEAT", 2, 12, 0, 0, 3),
                 real.encode("HOME_POSITION", 473977420, 85455940, 488000, 0.0, 0.0, 0.0, [1, 0, 0, 0], 0, 0, 0)]
        for d in hello:
            self.send(d, stranger=False)
        self.flush()

    def send(self, data: bytes, stranger: bool) -> None:
        (self.stranger if stranger else self.autopilot).sendto(data, self.dest)
        self.stream.chunks.append(data)
        self.sent += 1

    def flush(self) -> None:
        """Poll until every datagram sent so far was read (loopback: no loss below the buffer size)."""
        for _ in range(1000):
            self.ap.poll()
            st = self.conn.stats
            if st.datagrams_in + st.strangers_dropped >= self.sent:
                break
            select.select([self.conn.transport], [], [], 0.05)
        else:
            raise RuntimeError(f"only {self.conn.stats.datagrams_in} of {self.sent} datagrams arrived")
        self.sap.poll()
        try:
            while self.autopilot.recv(65535):
                pass  # our replies (heartbeat, TIMESYNC, stream requests), not needed here
        except BlockingIOError:
            pass

    def check(self) -> None:
        """The adapters' contract: what they pass on is finite and plausible, or NaN."""
        for ap, car in ((self.ap, self.car), (self.sap, self.scar)):
            tel = ap.telemetry()
            p = tel.position_enu_m
            if not (np.all(np.isnan(p)) or (np.all(np.isfinite(p)) and np.all(np.abs(p) <= MAX_LOCAL_M))):
                raise AssertionError(f"telemetry position {p}")
            for obs in car.drain():
                if not np.all(np.isfinite(obs.position_enu_m)):
                    raise AssertionError(f"car observation {obs.position_enu_m}")

    def close(self) -> None:
        self.conn.close()
        self.sconn.close()
        self.autopilot.close()
        self.stranger.close()


def run(frames: int, seed: int = 0, signed: bool = False, max_crash_samples: int = 5) -> FuzzReport:
    """Fuzz ``frames`` frames (seeded); returns the counts."""
    t0 = time.perf_counter()
    gen = Generator(seed, signed)
    rig = Rig(signed)
    report = FuzzReport()
    base_in = rig.conn.codec.stats.packets_in
    try:
        while report.frames < frames:
            for _ in range(BATCH):
                data, n, kind = gen.datagram()
                rig.send(data, stranger=gen.rng.random() < 0.1)
                report.frames += n
                report.datagrams += 1
                report.mutations[kind] += 1
            rig.clock.sleep(0.01)
            try:
                rig.flush()
                rig.check()
            except (RuntimeError, OSError):
                raise
            except Exception as exc:  # noqa: BLE001 - the point: count anything that escapes
                report.crashes += 1
                if len(report.crash_samples) < max_crash_samples:
                    report.crash_samples.append("".join(traceback.format_exception_only(exc)).strip()
                                                + " | " + traceback.format_exc().splitlines()[-3].strip())
        report.accepted = rig.conn.codec.stats.packets_in - base_in
        report.framing = Counter(rig.conn.codec.stats.rejected)
        report.stream_framing = Counter(rig.sconn.codec.stats.rejected)
        report.validation = rig.conn.decoder.rejected_by_reason
        st = rig.conn.stats
        report.routing = Counter({"unconfigured_system": rig.conn.ignored_count,
                                  "foreign_address": st.foreign_source.total(),
                                  "identity_clash": st.identity_clashes,
                                  "stranger_over_budget": st.strangers_dropped})
        report.car_dropped_no_origin = rig.car.dropped_no_origin
    finally:
        rig.close()
    report.wall_s = time.perf_counter() - t0
    return report


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--frames", type=int, default=100_000, help="frames to fuzz (default 100000)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--signed", action="store_true", help="a signing key on the companion's link")
    args = p.parse_args(argv)
    logging.basicConfig(level=logging.ERROR)  # the link warns once per kind of drop: not the point here
    if args.frames <= 0:
        p.error("--frames must be positive")
    report = run(args.frames, args.seed, args.signed)
    print(f"fuzz_link: seed {args.seed}, {'signed' if args.signed else 'unsigned'} link")
    for line in report.lines():
        print(line)
    return 1 if report.crashes else 0


if __name__ == "__main__":
    sys.exit(main())
