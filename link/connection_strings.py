"""Connection strings (DESIGN.md §5): parsed without loading MAVLink, so a command that only
checks what the user typed (or talks to the service's socket) stays light.

Accepted strings, as MAVProxy and MAVSDK users type them:

- ``udpin:HOST:PORT`` / ``udp:HOST:PORT`` / ``udp://HOST:PORT`` / ``udpin://HOST:PORT``: listen
  (HOST may be empty: ``udp://:14540``); one process per port (a second one gets `PortInUse`,
  exit 2); we answer only the autopilot's address once its HEARTBEAT is heard;
- ``udpout:HOST:PORT`` / ``udpout://HOST:PORT``: send to a listener;
- ``tcp:HOST:PORT`` / ``tcp://HOST:PORT``: connect to a TCP server;
- ``/dev/ttyAMA0:921600``, ``/dev/ttyUSB0,57600``, ``serial:///dev/ttyUSB0:57600``: serial;
- ``pipe:NAME``: an in-process byte pipe registered with `register_pipe` (tests, lock-step).
"""

from __future__ import annotations

import re
from dataclasses import dataclass

from link.ports import ConnectionStringError

__all__ = ["ConnectionSpec", "parse_connection_string"]


@dataclass(frozen=True)
class ConnectionSpec:
    """A parsed connection string. ``kind``: udpin, udpout, tcp, serial or pipe."""

    kind: str
    host: str = ""
    port: int = 0
    device: str = ""
    baud: int = 0
    name: str = ""

    @property
    def address(self) -> str:
        if self.kind == "serial":
            return self.device
        if self.kind == "pipe":
            return self.name
        return f"{self.host}:{self.port}"

    def __str__(self) -> str:
        if self.kind == "serial":
            return f"{self.device}:{self.baud}"
        return f"{self.kind}:{self.address}"


_SCHEMES = {"udpin": "udpin", "udp": "udpin", "udpout": "udpout", "tcp": "tcp", "serial": "serial", "pipe": "pipe"}
_HOST_RE = re.compile(r"^[A-Za-z0-9_.\-]*$")


def _port(text: str, original: str) -> int:
    if not text.isdigit() or not 1 <= int(text) <= 65535:
        raise ConnectionStringError(f"connection {original!r}: port must be 1..65535, got {text!r}")
    return int(text)


def _serial(rest: str, original: str) -> ConnectionSpec:
    device, sep, baud = rest.rpartition(":") if ":" in rest else rest.rpartition(",")
    if not sep:
        device, baud = rest, "57600"
    if not device.startswith("/") and not device.upper().startswith("COM"):
        raise ConnectionStringError(f"connection {original!r}: serial device must be a path like /dev/ttyAMA0")
    if not baud.isdigit() or int(baud) <= 0:
        raise ConnectionStringError(f"connection {original!r}: baud rate must be a positive integer, got {baud!r}")
    return ConnectionSpec("serial", device=device, baud=int(baud))


def parse_connection_string(text: str) -> ConnectionSpec:
    """Parse a MAVProxy/MAVSDK-style connection string (forms in the module docstring).

    Raises
    ------
    ConnectionStringError
        Anything else, with a message naming the string and the accepted forms.
    """
    if not isinstance(text, str) or not text.strip():
        raise ConnectionStringError(f"connection string must be a non-empty string, got {text!r}")
    s = text.strip()
    if s.startswith("/"):
        return _serial(s, text)
    scheme, sep, rest = s.partition(":")
    if not sep or scheme.lower() not in _SCHEMES:
        raise ConnectionStringError(
            f"connection {text!r}: expected udpin:HOST:PORT, udpout:HOST:PORT, tcp:HOST:PORT, "
            f"/dev/DEVICE:BAUD or pipe:NAME"
        )
    kind = _SCHEMES[scheme.lower()]
    if rest.startswith("//"):
        rest = rest[2:]
    if kind == "serial":
        return _serial(rest, text)
    if kind == "pipe":
        if not rest or not re.fullmatch(r"[A-Za-z0-9_.\-]+", rest):
            raise ConnectionStringError(f"connection {text!r}: pipe name must be letters, digits, _ . -")
        return ConnectionSpec("pipe", name=rest)
    host, sep, port = rest.rpartition(":")
    if not sep:
        raise ConnectionStringError(f"connection {text!r}: expected {scheme}:HOST:PORT")
    if not _HOST_RE.match(host):
        raise ConnectionStringError(f"connection {text!r}: bad host {host!r}")
    if not host:
        if kind != "udpin":
            raise ConnectionStringError(f"connection {text!r}: {kind} needs a host")
        host = "0.0.0.0"
    return ConnectionSpec(kind, host=host, port=_port(port, text))
