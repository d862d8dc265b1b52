"""MAVLink 2 signing: the key file and the timestamp base (DESIGN.md §5, MAVLink signing spec).

When a key is configured every packet we send is signed and every unsigned or badly signed
packet is refused by the codec and counted (`link.codec.CodecStats.signature_rejected`, by
reason in ``rejected``: ``unsigned``, ``bad_signature``, ``replayed``). The autopilot's link
uses ``link.signing_key_file``; the car's own link ``link.target_signing_key_file`` or, when
that is empty, the same key.
"""

from __future__ import annotations

import hashlib
import string
from pathlib import Path

from link.ports import LinkConfigError

# Signing timestamps count 10 us units since 2015-01-01 00:00:00 UTC.
SIGNING_EPOCH_UNIX_S = 1420070400.0
SIGNING_UNITS_PER_S = 100_000


def key_from_passphrase(passphrase: str) -> bytes:
    """The 32-byte key MAVProxy's ``signing setup PASSPHRASE`` derives (SHA-256)."""
    if not passphrase:
        raise LinkConfigError("signing passphrase must not be empty")
    return hashlib.sha256(passphrase.encode("utf-8")).digest()


def load_signing_key(path: str | Path, key: str = "link.signing_key_file") -> bytes:
    """Read a signing key file: 32 raw bytes, 64 hex characters, or a one-line passphrase.

    Raises
    ------
    LinkConfigError
        Missing or empty file (the message names the file).
    """
    p = Path(path)
    try:
        raw = p.read_bytes()
    except OSError as exc:
        raise LinkConfigError(f"{key}: cannot read {p}: {exc.strerror}") from exc
    if len(raw) == 32 and not all(chr(b) in string.printable for b in raw):
        return raw
    try:
        text = raw.decode("utf-8").strip()
    except UnicodeDecodeError:
        raise LinkConfigError(
            f"{key}: {p} is neither 32 raw bytes, 64 hex characters nor a text passphrase"
        ) from None
    if not text:
        raise LinkConfigError(f"{key}: {p} is empty")
    if len(text) == 64 and all(c in string.hexdigits for c in text):
        return bytes.fromhex(text)
    return key_from_passphrase(text)


def signing_timestamp(unix_time_s: float) -> int:
    """Unix seconds -> MAVLink signing timestamp (10 us units since 2015-01-01 UTC)."""
    return max(0, int((unix_time_s - SIGNING_EPOCH_UNIX_S) * SIGNING_UNITS_PER_S))
