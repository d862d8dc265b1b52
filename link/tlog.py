"""The .tlog recorder: raw MAVLink traffic in pymavlink format, never a reason to stop flying.

Each record is 8-byte big-endian microseconds then the packet (`link.codec.tlog_record`; the
reading side is `link.codec.iter_tlog`). The stamp is ``epoch_s + clock.now()``, so a
lock-step run writes simulated time.

Faults (issue 8): any ``OSError`` on open, write, flush or close (ENOSPC, EIO, EROFS, a deleted
folder, a file-size limit) stops the recording: the first error is logged once
(``logging.error``: it reaches the journal), kept in `TlogWriter.log_error`, and every later
record is counted in ``records_dropped`` instead of written. Nothing here raises ``OSError``
to the caller. A size limit (``budget``, set by the run folder, `companion.runlog.RunLog`)
stops it the same way, logged as a warning, with ``log_error`` left empty.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Callable

from link import codec as _codec
from link.ports import Clock

_log = logging.getLogger("link")

FLUSH_INTERVAL_S = 0.5  # longest time (run clock) between flushes: a crash loses less, a full disk shows sooner


@dataclass(frozen=True)
class TlogStats:
    """What the recorder did so far (a snapshot). ``stopped``: "" while recording, else why."""

    path: str
    bytes_written: int
    records: int
    records_dropped: int
    stopped: str
    log_error: str


class TlogWriter:
    """Appends records to ``path``; survives every ``OSError`` (module docstring).

    Parameters
    ----------
    path : path
    clock : Clock
        Stamps (s, with ``epoch_s``) and the flush schedule.
    epoch_s : float
        Unix time of the clock's zero (s).
    budget : callable, optional
        ``budget(n_bytes) -> bool``, asked before each record: False stops the recording
        (a size cap). Can be set later (attribute).
    opener : callable
        ``opener(path, mode) -> binary file``; `open` unless a test injects a failing one.
    """

    def __init__(self, path: str | Path, clock: Clock, epoch_s: float = 0.0, *,
                 budget: Callable[[int], bool] | None = None, opener: Callable[..., IO[bytes]] = open) -> None:
        self.path = Path(path)
        self._clock, self._epoch_s = clock, epoch_s
        self.budget = budget
        self.bytes_written = 0
        self.records = 0
        self.records_dropped = 0
        self.stopped = ""
        self.log_error = ""
        self._last_flush_s = -math.inf
        self._f: IO[bytes] | None = None
        try:
            self._f = opener(self.path, "ab")
        except OSError as exc:
            self._fail("open", exc)

    @property
    def recording(self) -> bool:
        return not self.stopped

    def stats(self) -> TlogStats:
        return TlogStats(str(self.path), self.bytes_written, self.records, self.records_dropped, self.stopped,
                         self.log_error)

    def write(self, packet: bytes) -> None:
        """Record one packet (dropped, counted, when the recording has stopped)."""
        if self.stopped:
            self.records_dropped += 1
            return
        now = self._clock.now()
        record = _codec.tlog_record(int((self._epoch_s + now) * 1e6), packet)
        if self.budget is not None and not self.budget(len(record)):
            self.stop("size cap reached")
            self.records_dropped += 1
            return
        try:
            self._f.write(record)
            if now - self._last_flush_s >= FLUSH_INTERVAL_S:
                self._last_flush_s = now
                self._f.flush()
        except OSError as exc:
            self.records_dropped += 1
            self._fail("write", exc)
            return
        # Counted once accepted by the file object (a buffered write may fail at the next flush:
        # then this count is ahead of the disk by less than one buffer).
        self.bytes_written += len(record)
        self.records += 1

    def flush(self) -> None:
        if self.stopped:
            return
        try:
            self._f.flush()
        except OSError as exc:
            self._fail("flush", exc)

    def stop(self, reason: str) -> None:
        """Stop recording (a size cap): said once as a warning, the file closed."""
        if self.stopped:
            return
        _log.warning("tlog %s: recording stopped (%s) after %d bytes; the flight goes on", self.path, reason,
                     self.bytes_written)
        self.stopped = reason
        self._close_file()

    def close(self) -> None:
        """Flush and close; never raises (a failing close is logged as a write error)."""
        if self.stopped:
            return
        self.stopped = "closed"
        self._close_file()

    def _fail(self, what: str, exc: OSError) -> None:
        text = f"{what} {self.path}: {exc.strerror or exc}"
        if not self.log_error:
            self.log_error = text
            _log.error("tlog recording stopped: %s (the flight goes on without it)", text)
        self.stopped = "error"
        self._close_file()

    def _close_file(self) -> None:
        f, self._f = self._f, None
        if f is None:
            return
        try:
            f.close()  # a buffered file still closes its descriptor when the final flush fails
        except OSError as exc:
            if not self.log_error:
                self.log_error = f"close {self.path}: {exc.strerror or exc}"
                _log.error("tlog: %s (the end of the recording is lost)", self.log_error)
            if self.stopped == "closed":
                self.stopped = "error"
