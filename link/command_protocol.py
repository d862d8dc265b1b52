"""The MAVLink command protocol (COMMAND_LONG / COMMAND_ACK) and bounded waits (part of `MavlinkAutopilot`).

Every wait polls the connection and calls ``clock.sleep(POLL_S)``; with a
`companion.clock.SimClock` that steps the simulated world, so lock-step runs use this code.
"""

from __future__ import annotations

import logging
from typing import Any, Callable

from link import codec as _codec
from link import messages as M
from link.config import LinkConfig
from link.ports import (
    POLL_S,
    Clock,
    CommandDenied,
    CommandFailed,
    CommandTimeout,
    CommandUnsupported,
    NotReady,
)
from link.telemetry_reducer import TelemetryReducer

_log = logging.getLogger("link")

C = _codec.const
MAV_RESULT_ACCEPTED = C("MAV_RESULT_ACCEPTED")
MAV_RESULT_IN_PROGRESS = C("MAV_RESULT_IN_PROGRESS")
MAV_RESULT_UNSUPPORTED = C("MAV_RESULT_UNSUPPORTED")
MAV_RESULT_FAILED = C("MAV_RESULT_FAILED")
# A state change (armed, mode) confirmed by the heartbeat gets at least this long.
STATE_TIMEOUT_MIN_S = 2.5


def check_ack(ack: M.CommandAck) -> M.CommandAck:
    """``ack`` when ACCEPTED, else the matching `CommandDenied` subclass raised."""
    if ack.result == MAV_RESULT_ACCEPTED:
        return ack
    if ack.result == MAV_RESULT_UNSUPPORTED:
        raise CommandUnsupported(ack.command, ack.result)
    if ack.result == MAV_RESULT_FAILED:
        raise CommandFailed(ack.command, ack.result)
    raise CommandDenied(ack.command, ack.result)


class CommandProtocol:
    """COMMAND_LONG to the locked autopilot, ACKs from the `TelemetryReducer`, retries, waits.

    ``target()`` is the autopilot's (sysid, compid) or None before its heartbeat; ``poll()``
    reads the connection (and sends periodic traffic) while waiting.
    """

    def __init__(self, config: LinkConfig, clock: Clock, conn: Any, state: TelemetryReducer,
                 target: Callable[[], tuple[int, int] | None], poll: Callable[[], None]) -> None:
        self.config = config
        self.clock = clock
        self.conn = conn
        self.state = state
        self._target = target
        self._poll = poll

    @property
    def state_timeout_s(self) -> float:
        return max(STATE_TIMEOUT_MIN_S, self.config.command_timeout_s * (self.config.command_retries + 1))

    def require_autopilot(self) -> tuple[int, int]:
        target = self._target()
        if target is None:
            raise NotReady("no autopilot heartbeat yet (call wait_ready first)")
        return target

    def send(self, command: int, *params: float, confirmation: int = 0) -> None:
        """One COMMAND_LONG, no wait (fire and forget: stream requests)."""
        p = list(params) + [0.0] * (7 - len(params))
        sysid, compid = self.require_autopilot()
        self.conn.send("COMMAND_LONG", sysid, compid, command, confirmation, *p)

    def command(self, command: int, *params: float) -> M.CommandAck:
        """COMMAND_LONG and wait for its ACK; retry with confirmation+1 on timeout.

        Raises CommandTimeout, CommandDenied (TEMPORARILY_REJECTED/DENIED/CANCELLED),
        CommandUnsupported, CommandFailed.
        """
        self.require_autopilot()
        attempts = self.config.command_retries + 1
        timeout = self.config.command_timeout_s
        for attempt in range(attempts):
            self.state.forget_acks(command)
            self.send(command, *params, confirmation=attempt)
            deadline = self.clock.now() + timeout
            while self.clock.now() < deadline:
                self.sleep_poll()
                ack = self.state.take_ack(command)
                if ack is None:
                    continue
                if ack.result == MAV_RESULT_IN_PROGRESS:
                    deadline = self.clock.now() + timeout
                    continue
                return check_ack(ack)
            _log.info("command %d: no ACK within %.2f s (attempt %d/%d)", command, timeout, attempt + 1, attempts)
        raise CommandTimeout(command, attempts, timeout)

    def sleep_poll(self) -> None:
        self.clock.sleep(POLL_S)
        self._poll()

    def wait_for(self, predicate: Callable[[], bool], timeout_s: float, what: str,
                 error: type[Exception] = NotReady) -> None:
        """Poll until ``predicate()``; ``error("timed out ... waiting for <what>")`` after ``timeout_s``."""
        deadline = self.clock.now() + timeout_s
        while not predicate():
            if self.clock.now() >= deadline:
                raise error(f"timed out after {timeout_s:g} s waiting for {what}")
            self.sleep_poll()
