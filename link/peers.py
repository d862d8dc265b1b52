"""Who sends from where on a UDP link: a bounded sender table and per-system address pins.

MAVLink over UDP has no sessions: any address can send to our port. `PeerTable` remembers at
most `MAX_PEERS` sender addresses (least recently heard evicted first, the locked one never)
with what each sent, so a flood from 10 000 ports costs a counter, not memory or replies.

`SourcePins` ties a MAVLink system (sysid, compid) to the address it was first heard from once
a handler claims it (`MavlinkConnection.lock_peer` / `pin_source`). Frames claiming a pinned
system from any other address are dropped and counted, so a stranger cannot speak as the
autopilot or the car. Re-lock rule: when the pinned address has sent nothing valid for
`RELOCK_AFTER_S` (the autopilot rebooted, its port or IP changed), the next valid frame of
that system from a new address moves the pin (logged). With signing on, only a key holder
can do that; without, a stranger can take over only a link that is already silent.
"""

from __future__ import annotations

import logging
from collections import Counter, OrderedDict
from dataclasses import dataclass, field

_log = logging.getLogger("link")

MAX_PEERS = 8
RELOCK_AFTER_S = 3.0

Address = tuple[str, int]


@dataclass
class PeerStats:
    """What one sender address sent us."""

    datagrams: int = 0
    frames: int = 0
    first_heard_s: float = 0.0
    last_heard_s: float = 0.0


class PeerTable:
    """At most ``max_peers`` sender addresses, least recently heard evicted first."""

    def __init__(self, max_peers: int = MAX_PEERS) -> None:
        self.max_peers = max_peers
        self._peers: OrderedDict[Address, PeerStats] = OrderedDict()
        self.seen = 0  # distinct addresses ever added (an evicted one counts again when it returns)
        self.evicted = 0
        self.keep: set[Address] = set()  # never evicted (the locked peer)

    def touch(self, addr: Address, t_s: float) -> PeerStats:
        peer = self._peers.get(addr)
        if peer is None:
            if len(self._peers) >= self.max_peers:
                victim = next((a for a in self._peers if a not in self.keep), None)
                if victim is not None:
                    del self._peers[victim]
                    self.evicted += 1
            peer = self._peers[addr] = PeerStats(first_heard_s=t_s)
            self.seen += 1
        else:
            self._peers.move_to_end(addr)
        peer.datagrams += 1
        peer.last_heard_s = t_s
        return peer

    def get(self, addr: Address) -> PeerStats | None:
        return self._peers.get(addr)

    def __len__(self) -> int:
        return len(self._peers)

    def __contains__(self, addr: object) -> bool:
        return addr in self._peers


@dataclass
class Pin:
    addr: Address
    last_valid_s: float


@dataclass
class SourcePins:
    """(sysid, compid) -> the address it speaks from; foreign-address frames counted by system."""

    relock_after_s: float = RELOCK_AFTER_S
    pins: dict = field(default_factory=dict)
    foreign: Counter = field(default_factory=Counter)
    relocks: int = 0

    @property
    def addresses(self) -> set:
        """Every address a system is pinned to."""
        return self._addresses

    def __post_init__(self) -> None:
        self._addresses: set = set()

    def _refresh(self) -> None:
        self._addresses = {p.addr for p in self.pins.values()}

    def pin(self, src: tuple[int, int], addr: Address | None, t_s: float) -> None:
        if addr is not None and src not in self.pins:
            self.pins[src] = Pin(addr, t_s)
            self._refresh()

    def admit(self, src: tuple[int, int], addr: Address | None, t_s: float) -> bool:
        """Whether a valid frame of ``src`` from ``addr`` is let through (moves a stale pin)."""
        pin = self.pins.get(src)
        if pin is None or addr is None:
            return True
        if addr == pin.addr:
            pin.last_valid_s = t_s
            return True
        if t_s - pin.last_valid_s >= self.relock_after_s:
            _log.warning("MAVLink system %d/%d moved from %s:%d to %s:%d after %.1f s of silence: re-locked",
                         *src, *pin.addr, *addr, t_s - pin.last_valid_s)
            self.pins[src] = Pin(addr, t_s)
            self.relocks += 1
            self._refresh()
            return True
        if not self.foreign[src]:
            _log.warning("frames claiming MAVLink system %d/%d from %s:%d, not its address %s:%d: dropped "
                         "(further ones counted, not logged)", *src, *addr, *pin.addr)
        self.foreign[src] += 1
        return False

    def address(self, src: tuple[int, int]) -> Address | None:
        pin = self.pins.get(src)
        return pin.addr if pin is not None else None
