"""Connection strings, byte transports and the live MAVLink connection (DESIGN.md §5).

Connection strings: `link.connection_strings` (re-exported here).

`MavlinkConnection` owns one transport and one `link.codec.Codec`; it sends our HEARTBEAT,
records a .tlog, and hands every decoded message to the handlers that claim its source.
Packets nobody claims are ignored and counted per (sysid, compid), logged once per source.

Hostile input (issue 8): a UDP datagram is parsed on its own (`link.framing`), so no sender's
bytes can join another's frame; senders are tracked in a bounded table (`link.peers`); the
autopilot adapter locks the link onto the autopilot's address (`lock_peer`): replies go only
there, and frames claiming a locked system from another address are dropped (re-lock rules in
`link.peers`); once locked, datagrams from unknown addresses get `STRANGER_BUDGET` parses per
poll, the rest are dropped unread; frames from sources no handler wants are skipped from their
header, undecoded. A HEARTBEAT with our own sysid/compid (another companion with our identity) is
warned about once and counted. Everything is counted in `ConnectionStats` (``conn.stats``).
"""

from __future__ import annotations

import dataclasses
import logging
import math
from collections import Counter, deque
from dataclasses import dataclass, field
from pathlib import Path
from typing import Protocol

from link import codec as _codec
from link.messages import Decoder
from link.peers import RELOCK_AFTER_S, PeerTable, SourcePins
from link.ports import Clock, LinkError
from link.signing import signing_timestamp
from link.tlog import TlogWriter
from link.connection_strings import ConnectionSpec, parse_connection_string
from link.transports import PortInUse, TcpTransport, UdpTransport

__all__ = ["ConnectionSpec", "ConnectionStats", "MavlinkConnection", "PortInUse", "open_transport",
           "parse_connection_string", "pipe_pair", "register_pipe", "unregister_pipe"]

_log = logging.getLogger("link")

# Once the link is locked: datagrams from addresses no system is pinned to, parsed per poll.
STRANGER_BUDGET = 32

MAV_TYPE_ONBOARD_CONTROLLER = _codec.const("MAV_TYPE_ONBOARD_CONTROLLER")
MAV_AUTOPILOT_INVALID = _codec.const("MAV_AUTOPILOT_INVALID")
MAV_STATE_ACTIVE = _codec.const("MAV_STATE_ACTIVE")


# ------------------------------------------------------------------------ transports
class Transport(Protocol):
    """Bytes in and out, never blocking.

    ``read()`` returns one datagram (or b"") unless the transport says ``datagram = False``
    (a byte stream: TCP, serial). Datagram transports that know senders also offer
    ``read_datagram() -> (bytes, address) | None`` and a ``reply_to`` address (UDP).
    """

    def read(self) -> bytes: ...

    def write(self, data: bytes) -> None: ...

    def close(self) -> None: ...


class PipeEnd:
    """One end of an in-process byte pipe: what one end writes, the other reads."""

    def __init__(self, inbox: deque, outbox: deque) -> None:
        self._inbox, self._outbox = inbox, outbox
        self.closed = False

    def read(self) -> bytes:
        return self._inbox.popleft() if self._inbox else b""

    def write(self, data: bytes) -> None:
        if not self.closed:
            self._outbox.append(bytes(data))

    def close(self) -> None:
        self.closed = True


def pipe_pair() -> tuple[PipeEnd, PipeEnd]:
    """Two connected pipe ends (packet boundaries are kept, like UDP)."""
    a_to_b: deque = deque()
    b_to_a: deque = deque()
    return PipeEnd(b_to_a, a_to_b), PipeEnd(a_to_b, b_to_a)


_PIPES: dict[str, Transport] = {}


def register_pipe(name: str, transport: Transport) -> None:
    """Make ``pipe:NAME`` open ``transport`` (an object with read/write/close)."""
    _PIPES[name] = transport


def unregister_pipe(name: str) -> None:
    _PIPES.pop(name, None)


def open_transport(spec: ConnectionSpec | str) -> Transport:
    """Open the transport a connection string names (`link.transports`, serial, in-process pipes).

    Raises `PortInUse` (exit 2) when another process listens on a ``udpin`` port.
    """
    if isinstance(spec, str):
        spec = parse_connection_string(spec)
    if spec.kind == "pipe":
        try:
            return _PIPES[spec.name]
        except KeyError:
            raise LinkError(f"no pipe named {spec.name!r} is registered") from None
    if spec.kind in ("udpin", "udpout"):
        return UdpTransport(spec.kind, spec.host, spec.port)
    if spec.kind == "tcp":
        return TcpTransport(spec.host, spec.port)
    return _codec.SerialTransport(spec.device, baud=spec.baud or 57600)


# ------------------------------------------------------------------------ the connection
class Handler(Protocol):
    """Something that consumes decoded messages from chosen sources."""

    def wants(self, sysid: int, compid: int, msg_type: str) -> bool: ...

    def handle(self, decoded, msg_type: str, sysid: int, compid: int) -> None: ...


@dataclass
class ConnectionStats:
    """What a connection let through and refused (frame-level rejections: ``codec.stats``).

    Attributes
    ----------
    datagrams_in : int
        Datagrams (or stream reads) received.
    peers_seen, peers_evicted : int
        Distinct sender addresses added to the bounded table, and how many were evicted.
    foreign_source : Counter
        Valid frames claiming a locked (sysid, compid) from another address, dropped.
    relocks : int
        Times a locked system moved to a new address after `RELOCK_AFTER_S` of silence.
    identity_clashes : int
        HEARTBEATs carrying our own sysid/compid (another companion with our identity).
    strangers_dropped : int
        Datagrams from unknown addresses beyond `STRANGER_BUDGET` per poll, dropped unread.
    locked_peer : str
        ``host:port`` replies go to once locked ("" before, or on a stream/pipe link).
    """

    datagrams_in: int = 0
    peers_seen: int = 0
    peers_evicted: int = 0
    foreign_source: Counter = field(default_factory=Counter)
    relocks: int = 0
    identity_clashes: int = 0
    strangers_dropped: int = 0
    locked_peer: str = ""


class MavlinkConnection:
    """One MAVLink link: transport + codec + our heartbeat + dispatch to handlers.

    Parameters
    ----------
    transport : Transport or str
        An open transport or a connection string.
    clock : Clock
        Arrival timestamps and the heartbeat schedule.
    sysid, compid : int
        Our identity (sysid may be changed later with `set_sysid`, e.g. to the vehicle's).
    signing_key : bytes or None
        32-byte MAVLink 2 signing key; when set, unsigned packets are rejected and counted.
    tlog_path : str or None
        Record all raw traffic there.
    heartbeat_rate_hz : float
        Our HEARTBEAT rate (0 disables it).
    unix_time_s : float
        Wall-clock time now, for the signing timestamp and .tlog stamps (the caller reads the
        wall clock; tests pass a constant).
    relock_after_s : float
        Silence of a locked system's address after which it may move (`link.peers`).
    """

    def __init__(
        self,
        transport: Transport | str,
        clock: Clock,
        sysid: int = 1,
        compid: int = 191,
        signing_key: bytes | None = None,
        tlog_path: str | Path | None = None,
        heartbeat_rate_hz: float = 1.0,
        unix_time_s: float = 0.0,
        relock_after_s: float = RELOCK_AFTER_S,
    ) -> None:
        self.clock = clock
        self.transport = open_transport(transport) if isinstance(transport, str) else transport
        self.codec = _codec.Codec(sysid, compid)
        self.decoder = Decoder()
        if signing_key is not None:
            self.codec.enable_signing(signing_key, link_id=0, initial_timestamp=signing_timestamp(unix_time_s))
        self._tlog = TlogWriter(tlog_path, clock, epoch_s=unix_time_s) if tlog_path else None
        self.tlog = self._tlog  # the recorder (link.tlog): the run folder caps it, status shows its errors
        self._handlers: list[Handler] = []
        self.ignored_sources: Counter = Counter()
        self._hb_period_s = 1.0 / heartbeat_rate_hz if heartbeat_rate_hz > 0 else math.inf
        self._next_hb_s = -math.inf
        self.closed = False
        self._datagrams = getattr(self.transport, "datagram", True)
        self._read_from = getattr(self.transport, "read_datagram", None)
        self._stream_feed = None if self._datagrams else self.codec.stream_parser()
        self.peers = PeerTable()
        self.pins = SourcePins(relock_after_s=relock_after_s)
        self._locked_src: tuple[int, int] | None = None
        self._current_addr = None
        self._stats = ConnectionStats()

    # -- identity / dialect
    def set_sysid(self, sysid: int) -> None:
        self.codec.set_source(sysid, self.codec.compid)

    def set_flavour(self, flavour) -> None:
        self.codec.set_flavour(flavour)

    def add_handler(self, handler: Handler) -> None:
        if handler not in self._handlers:
            self._handlers.append(handler)

    def remove_handler(self, handler: Handler) -> None:
        if handler in self._handlers:
            self._handlers.remove(handler)

    # -- I/O
    def send(self, name: str, *args, **kwargs) -> None:
        """Encode and send one message now (and record it)."""
        if self.closed:
            raise LinkError("connection is closed")
        packet = self.codec.encode(name, *args, **kwargs)
        self.transport.write(packet)
        if self._tlog is not None:
            self._tlog.write(packet)

    def send_heartbeat(self) -> None:
        self.send("HEARTBEAT", MAV_TYPE_ONBOARD_CONTROLLER, MAV_AUTOPILOT_INVALID, 0, 0, MAV_STATE_ACTIVE)

    def poll(self, max_reads: int = 1000) -> int:
        """Send the heartbeat when due, read everything available, dispatch. Returns #messages."""
        if self.closed:
            return 0
        now = self.clock.now()
        if now >= self._next_hb_s:
            self._next_hb_s = now + self._hb_period_s
            self.send_heartbeat()
        n = 0
        strangers = STRANGER_BUDGET
        for _ in range(max_reads):
            if self._read_from is not None:
                got = self._read_from()
                if got is None:
                    break
                data, addr = got
                if self._locked_src is not None and addr not in self.pins.addresses:
                    # Once locked, senders we do not know get a small share of each poll: a
                    # flood then costs a recvfrom per datagram, not a parse (counted).
                    if strangers <= 0:
                        self._stats.strangers_dropped += 1
                        continue
                    strangers -= 1
            else:
                data, addr = self.transport.read(), None
                if not data:
                    break
            n += self._receive(data, addr)
        return n

    def _receive(self, data: bytes, addr) -> int:
        """One datagram (or stream chunk) from ``addr`` (None: a pipe or a stream)."""
        t = self.clock.now()
        self._stats.datagrams_in += 1
        self._current_addr = addr
        try:
            msgs = self.codec.parse(data, self._wanted) if self._stream_feed is None else self._stream_feed(data)
            peer = self.peers.touch(addr, t) if addr is not None else None
            if peer is not None:
                peer.frames += len(msgs)
            n = 0
            for msg in msgs:
                src = (msg.get_srcSystem(), msg.get_srcComponent())
                if not self.pins.admit(src, addr, t):
                    continue
                if self._locked_src == src and addr is not None and addr != self.transport.reply_to:
                    self.peers.keep = {addr}  # the locked system moved (re-lock rule in link.peers)
                    self._reply_to(addr)
                if self._locked_src is None and addr is not None:
                    self._reply_to(addr)  # not locked yet: answer the last sender of a valid frame
                if src == (self.codec.sysid, self.codec.compid) and msg.get_type() == "HEARTBEAT":
                    self._identity_clash(addr)
                if self._tlog is not None:
                    self._tlog.write(_codec.raw_bytes(msg))
                n += self._dispatch(msg, t)
        finally:
            self._current_addr = None
        return n

    def _wanted(self, sysid: int, compid: int, msg_type: str) -> bool:
        """From a frame's header: does anyone take it? (No: counted here, never decoded.)"""
        src = (sysid, compid)
        if src == (self.codec.sysid, self.codec.compid) or any(h.wants(sysid, compid, msg_type) for h in self._handlers):
            return True
        if self._tlog is not None and (self._current_addr is None or self._current_addr in self.pins.addresses):
            return True  # the vehicle's own link is recorded whole (checked, then ignored and counted)
        self._ignore(src)
        return False

    def _ignore(self, src: tuple[int, int]) -> None:
        if src not in self.ignored_sources:
            _log.info("ignoring MAVLink from unconfigured system %d/%d (counted)", *src)
        self.ignored_sources[src] += 1

    def _reply_to(self, addr) -> None:
        if hasattr(self.transport, "reply_to") and getattr(self.transport, "kind", "") == "udpin":
            self.transport.reply_to = addr

    def _identity_clash(self, addr) -> None:
        if not self._stats.identity_clashes:
            where = f" from {addr[0]}:{addr[1]}" if addr else ""
            _log.warning("another HEARTBEAT as %d/%d (our own identity)%s: is a second companion on this link? "
                         "(counted in the connection's stats)", self.codec.sysid, self.codec.compid, where)
        self._stats.identity_clashes += 1

    # -- locking onto the systems we talk to
    def lock_peer(self, sysid: int, compid: int) -> None:
        """The link belongs to this system (the autopilot): pin it to the address its frame
        came from and reply only there. Called by a handler while it handles that frame."""
        src = (sysid, compid)
        self.pins.pin(src, self._current_addr, self.clock.now())
        if self._locked_src is None:
            self._locked_src = src
            addr = self.pins.address(src)
            if addr is not None:
                self.peers.keep.add(addr)
                self._reply_to(addr)
                _log.info("link locked onto %d/%d at %s:%d", sysid, compid, *addr)

    def pin_source(self, sysid: int, compid: int) -> None:
        """Accept this system (e.g. the car) only from the address its current frame came from."""
        self.pins.pin((sysid, compid), self._current_addr, self.clock.now())

    def _dispatch(self, msg, t_arrival_s: float) -> int:
        kind = msg.get_type()
        src = (msg.get_srcSystem(), msg.get_srcComponent())
        takers = [h for h in self._handlers if h.wants(src[0], src[1], kind)]
        if not takers:
            self._ignore(src)
            return 0
        decoded = self.decoder.decode(msg, t_arrival_s)
        if decoded is None:
            return 0
        for h in takers:
            h.handle(decoded, kind, src[0], src[1])
        return 1

    @property
    def stats(self) -> ConnectionStats:
        """A snapshot of the counters (see `ConnectionStats`)."""
        s = self._stats
        s.peers_seen, s.peers_evicted = self.peers.seen, self.peers.evicted
        s.foreign_source, s.relocks = Counter(self.pins.foreign), self.pins.relocks
        addr = self.pins.address(self._locked_src) if self._locked_src is not None else None
        s.locked_peer = f"{addr[0]}:{addr[1]}" if addr else ""
        return dataclasses.replace(s)

    @property
    def ignored_count(self) -> int:
        return sum(self.ignored_sources.values())

    def close(self) -> None:
        if self.closed:
            return
        self.closed = True
        self.transport.close()
        if self._tlog is not None:
            self._tlog.close()
