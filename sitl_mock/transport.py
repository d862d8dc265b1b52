"""Datagram endpoints for the mock: UDP (``udpout:``/``udpin:``) and an in-memory pipe.

Every endpoint has the same small interface: ``send(datagram)``, ``receive() -> list[bytes]``
(non-blocking: whatever has arrived), ``close()``, plus ``fileno()`` for real sockets so a
real-time loop can wait on them. Connection strings follow MAVProxy habits:

``udpout:HOST:PORT``
    The mock sends to HOST:PORT from an ephemeral socket and receives replies on it (PX4
    SITL's 14540 offboard link: the client listens, e.g. MAVSDK ``udpin://0.0.0.0:14540``).
``udpin:HOST:PORT``
    The mock binds HOST:PORT and replies to the last address it heard from (before that,
    sends are dropped and counted, as a real autopilot has nobody to talk to).
``pipe:NAME``
    An in-memory pipe for lock-step tests in one process; the other end is
    ``open_pipe_peer(NAME)``, with the same interface. Delivery is immediate and in order.
"""

from __future__ import annotations

import collections
import errno
import logging
import socket
import threading
from typing import Protocol

_log = logging.getLogger("sitl_mock")

MAX_DATAGRAM = 65535


class TransportError(ValueError):
    """A bad connection string or an endpoint that cannot be opened."""


class Endpoint(Protocol):
    def send(self, datagram: bytes) -> None: ...
    def receive(self) -> list[bytes]: ...
    def close(self) -> None: ...


def _host_port(spec: str, rest: str) -> tuple[str, int]:
    host, sep, port_s = rest.rpartition(":")
    if not sep or not host:
        raise TransportError(f"bad connection {spec!r}: expected HOST:PORT after the scheme")
    try:
        port = int(port_s)
    except ValueError:
        raise TransportError(f"bad connection {spec!r}: port {port_s!r} is not a number") from None
    if not 0 <= port <= 65535:
        raise TransportError(f"bad connection {spec!r}: port {port} out of range")
    return host, port


class UdpEndpoint:
    """A non-blocking UDP socket; ``udpout`` sends to a fixed peer, ``udpin`` to the last sender."""

    def __init__(self, spec: str, *, bind: tuple[str, int] | None, peer: tuple[str, int] | None) -> None:
        self.spec = spec
        self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            if bind is not None:
                self._sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
                self._sock.bind(bind)
            else:
                # Loopback peers get a loopback socket; anything else needs every interface.
                self._sock.bind(("127.0.0.1" if peer and peer[0].startswith("127.") else "0.0.0.0", 0))
        except OSError as exc:
            self._sock.close()
            raise TransportError(f"cannot open {spec}: {exc.strerror or exc}") from exc
        self._sock.setblocking(False)
        self._fixed_peer = peer
        self._peer = peer
        self.dropped_no_peer = 0
        self.send_errors = 0

    @property
    def local_address(self) -> tuple[str, int]:
        return self._sock.getsockname()

    @property
    def peer(self) -> tuple[str, int] | None:
        return self._peer

    def fileno(self) -> int:
        return self._sock.fileno()

    def send(self, datagram: bytes) -> None:
        if self._peer is None:
            self.dropped_no_peer += 1
            return
        try:
            self._sock.sendto(datagram, self._peer)
        except OSError as exc:
            # ECONNREFUSED after an ICMP port-unreachable, ENOBUFS under load: a real link
            # drops the packet and carries on.
            self.send_errors += 1
            if exc.errno not in (errno.ECONNREFUSED, errno.ENOBUFS, errno.EAGAIN, errno.EHOSTUNREACH,
                                 errno.ENETUNREACH, errno.EPERM):
                _log.warning("send on %s failed: %s", self.spec, exc)

    def receive(self) -> list[bytes]:
        out = []
        while True:
            try:
                data, addr = self._sock.recvfrom(MAX_DATAGRAM)
            except (BlockingIOError, InterruptedError):
                break
            except ConnectionRefusedError:
                continue  # the ICMP error of an earlier send; the socket keeps working
            except OSError as exc:
                _log.debug("recv on %s: %s", self.spec, exc)
                break
            if self._fixed_peer is None:
                self._peer = addr
            out.append(data)
        return out

    def close(self) -> None:
        self._sock.close()


class PipeEnd:
    """One end of an in-memory datagram pipe (thread-safe, unbounded, in order)."""

    def __init__(self, name: str, inbox: collections.deque, outbox: collections.deque, lock: threading.Lock) -> None:
        self.spec = f"pipe:{name}"
        self.name = name
        self._inbox = inbox
        self._outbox = outbox
        self._lock = lock
        self.closed = False

    def send(self, datagram: bytes) -> None:
        if self.closed:
            raise TransportError(f"{self.spec} is closed")
        with self._lock:
            self._outbox.append(bytes(datagram))

    def receive(self) -> list[bytes]:
        with self._lock:
            out = list(self._inbox)
            self._inbox.clear()
        return out

    def close(self) -> None:
        self.closed = True


_PIPES: dict[str, tuple[PipeEnd, PipeEnd]] = {}
_PIPES_LOCK = threading.Lock()


def _pipe_pair(name: str) -> tuple[PipeEnd, PipeEnd]:
    with _PIPES_LOCK:
        pair = _PIPES.get(name)
        if pair is None or (pair[0].closed and pair[1].closed):
            a_to_b: collections.deque = collections.deque()
            b_to_a: collections.deque = collections.deque()
            lock = threading.Lock()
            pair = (PipeEnd(name, b_to_a, a_to_b, lock), PipeEnd(name, a_to_b, b_to_a, lock))
            _PIPES[name] = pair
        return pair


def open_pipe_peer(name: str) -> PipeEnd:
    """The client's end of ``pipe:NAME`` (created if the mock has not opened it yet)."""
    if not name:
        raise TransportError("pipe name must not be empty")
    return _pipe_pair(name)[1]


def close_pipe(name: str) -> None:
    """Forget a pipe (both ends), so the name can be reused by a fresh world."""
    with _PIPES_LOCK:
        pair = _PIPES.pop(name, None)
    if pair is not None:
        pair[0].close()
        pair[1].close()


def open_endpoint(spec: str) -> UdpEndpoint | PipeEnd:
    """Open the mock's side of a connection string (see the module docstring)."""
    scheme, sep, rest = spec.partition(":")
    if not sep:
        raise TransportError(f"bad connection {spec!r}: expected udpout:HOST:PORT, udpin:HOST:PORT or pipe:NAME")
    scheme = scheme.lower()
    if scheme == "udpout":
        host, port = _host_port(spec, rest)
        if port == 0:
            raise TransportError(f"bad connection {spec!r}: udpout needs a real port")
        try:
            addr = socket.gethostbyname(host)
        except OSError as exc:
            raise TransportError(f"bad connection {spec!r}: cannot resolve {host!r}") from exc
        return UdpEndpoint(spec, bind=None, peer=(addr, port))
    if scheme == "udpin":
        host, port = _host_port(spec, rest)
        return UdpEndpoint(spec, bind=(host, port), peer=None)
    if scheme == "pipe":
        if not rest:
            raise TransportError(f"bad connection {spec!r}: pipe needs a name")
        return _pipe_pair(rest)[0]
    raise TransportError(f"bad connection {spec!r}: unknown scheme {scheme!r} (udpout, udpin, pipe)")
