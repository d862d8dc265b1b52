"""Socket transports: UDP as datagrams with their sender's address, TCP as a byte stream.

Our own small non-blocking sockets instead of `mavutil`'s (which binds ``udpin`` with
SO_REUSEADDR, so a second process shares the port and steals half the traffic, and answers
every address that ever sent it a byte, forever):

- ``udpin`` binds without SO_REUSEADDR/SO_REUSEPORT: a second process on the same port fails
  with `PortInUse` (exit 2) before it sends anything. It replies only to ``reply_to``, which
  `link.connection.MavlinkConnection` sets (the autopilot's address once locked; before that,
  the last address a valid frame came from). It remembers no senders itself.
- ``udpout`` sends to the configured address and receives replies on its ephemeral port.
- ``tcp`` connects to a server; reads return whatever bytes are there (``datagram = False``).

Serial ports stay with pymavlink's `mavutil.mavserial` (`link.codec.SerialTransport`).
"""

from __future__ import annotations

import errno
import logging
import socket

from link.ports import LinkError

_log = logging.getLogger("link")

MAX_DATAGRAM = 65535
RECV_BUFFER_BYTES = 1 << 20
Address = tuple[str, int]

# Send errors a lossy link shrugs off (ICMP port unreachable, full buffers, no route yet).
_TRANSIENT_SEND = frozenset((errno.ECONNREFUSED, errno.ENOBUFS, errno.EAGAIN, errno.EHOSTUNREACH,
                             errno.ENETUNREACH, errno.EPERM, errno.EHOSTDOWN))


class PortInUse(LinkError):
    """Another process already listens on the ``udpin`` port (one service per port; exit 2)."""

    exit_code = 2


class UdpTransport:
    """A non-blocking UDP socket. ``kind``: ``udpin`` (bind HOST:PORT) or ``udpout`` (send to it)."""

    datagram = True

    def __init__(self, kind: str, host: str, port: int) -> None:
        if kind not in ("udpin", "udpout"):
            raise LinkError(f"unknown UDP transport kind {kind!r}")
        self.kind = kind
        self.send_errors = 0
        self.dropped_no_peer = 0
        self.datagrams_out = 0
        self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            # Room for bursts (a flood must not push the autopilot's datagrams out of the queue
            # between two polls); the kernel caps it at net.core.rmem_max.
            self._sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, RECV_BUFFER_BYTES)
            if kind == "udpin":
                self._bind(host, port)
                self.reply_to: Address | None = None
            else:
                self.reply_to = (socket.gethostbyname(host), port)
            self._sock.setblocking(False)
        except OSError as exc:
            self._sock.close()
            raise LinkError(f"cannot open {kind}:{host}:{port}: {exc.strerror or exc}") from exc
        except LinkError:
            self._sock.close()
            raise

    def _bind(self, host: str, port: int) -> None:
        # No SO_REUSEADDR / SO_REUSEPORT, on purpose: one listener per port.
        try:
            self._sock.bind((host, port))
        except OSError as exc:
            if exc.errno == errno.EADDRINUSE:
                raise PortInUse(f"udpin:{host}:{port} is already in use by another process "
                                f"(is another chase service running on it?)") from None
            raise

    @property
    def local_address(self) -> Address:
        return self._sock.getsockname()

    def fileno(self) -> int:
        return self._sock.fileno()

    def read_datagram(self) -> tuple[bytes, Address] | None:
        """One datagram and its sender, or None when nothing is waiting."""
        while True:
            try:
                data, addr = self._sock.recvfrom(MAX_DATAGRAM)
            except (BlockingIOError, InterruptedError):
                return None
            except ConnectionRefusedError:
                continue  # the ICMP error of an earlier send; the socket keeps working
            except OSError as exc:
                raise LinkError(f"{self.kind} read failed: {exc.strerror or exc}") from exc
            return data, addr

    def read(self) -> bytes:
        got = self.read_datagram()
        return got[0] if got else b""

    def write(self, data: bytes) -> None:
        """Send one datagram to ``reply_to`` (dropped and counted while there is nobody)."""
        if self.reply_to is None:
            self.dropped_no_peer += 1
            return
        try:
            self._sock.sendto(data, self.reply_to)
            self.datagrams_out += 1
        except OSError as exc:
            self.send_errors += 1
            if exc.errno not in _TRANSIENT_SEND:
                raise LinkError(f"{self.kind} send to {self.reply_to[0]}:{self.reply_to[1]} failed: "
                                f"{exc.strerror or exc}") from exc

    def close(self) -> None:
        self._sock.close()


class TcpTransport:
    """A non-blocking TCP client: bytes in and out (a stream: frames are found by `link.framing`)."""

    datagram = False

    def __init__(self, host: str, port: int, connect_timeout_s: float = 5.0) -> None:
        self.kind = "tcp"
        try:
            self._sock = socket.create_connection((host, port), timeout=connect_timeout_s)
        except OSError as exc:
            raise LinkError(f"cannot open tcp:{host}:{port}: {exc.strerror or exc}") from exc
        self._sock.setblocking(False)
        self._sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        self._where = f"tcp:{host}:{port}"
        self.peer_closed = False

    def fileno(self) -> int:
        return self._sock.fileno()

    def read(self) -> bytes:
        try:
            data = self._sock.recv(4096)
        except (BlockingIOError, InterruptedError):
            return b""
        except OSError as exc:
            raise LinkError(f"{self._where} read failed: {exc.strerror or exc}") from exc
        if not data and not self.peer_closed:
            # The link is lost; the missing heartbeats say so to the mission (no exception here).
            self.peer_closed = True
            _log.warning("%s: the server closed the connection", self._where)
        return data

    def write(self, data: bytes) -> None:
        try:
            self._sock.sendall(data)
        except BlockingIOError:
            pass  # a full send buffer drops this packet, like a congested radio
        except OSError as exc:
            raise LinkError(f"{self._where} send failed: {exc.strerror or exc}") from exc

    def close(self) -> None:
        self._sock.close()
