"""``summary.json`` of ``chase run`` (issue 8): the run's counters, every minute and at stop.

The summary is assembled from *providers*: zero-argument callables that return a dataclass (a
``stats()`` snapshot such as `companion.loop.LoopStats`, `link.codec.CodecStats`) or a plain
mapping; each becomes one top-level key. Adding counters to a component means adding fields to
its dataclass (they appear at once) or one line to `app_providers`. A provider that fails is
written as ``{"error": "..."}`` and never stops the run. Keys: docs/deploy.md "summary.json".

The file is written atomically (`companion.runlog.RunLog.write_summary`: tmp + rename), with
NaN and infinities as null, so a reader never sees half a file or invalid JSON.
"""

from __future__ import annotations

import dataclasses
import logging
import math
from pathlib import Path
from typing import Any, Callable, Mapping

from companion.errors import ChaseError
from companion.runlog import RunLog, RunLogError, prune_runs
from link.ports import LinkError

_log = logging.getLogger("companion")

SUMMARY_PERIOD_S = 60.0  # summary.json is rewritten this often while the run goes on (run clock, s)
SCHEMA = 1  # bumped when a key changes meaning; new keys do not bump it

Provider = Callable[[], Any]
# What a provider of another engineer's code may raise: recorded in the summary, never raised.
_PROVIDER_ERRORS = (AttributeError, TypeError, ValueError, KeyError, ArithmeticError, ChaseError, LinkError)


def stats_of(obj: Any) -> Any:
    """``obj.stats()`` or ``obj.stats`` (a snapshot), None when ``obj`` has none."""
    s = getattr(obj, "stats", None)
    return s() if callable(s) else s


def connection_stats(conn: Any) -> dict:
    """A `link.connection.MavlinkConnection`'s drop counters: codec, decoder, ignored sources."""
    out: dict[str, Any] = {}
    codec = getattr(conn, "codec", None)
    if codec is not None:
        out["codec"] = stats_of(codec)
    decoder = getattr(conn, "decoder", None)
    if decoder is not None:
        out["decoder_dropped"] = dict(getattr(decoder, "dropped", {}))
        out["decoder_ignored"] = dict(getattr(decoder, "ignored", {}))
    sources = getattr(conn, "ignored_sources", None)
    if sources is not None:
        out["ignored_sources"] = dict(sources)
        out["ignored_total"] = sum(sources.values())
    own = stats_of(conn)  # a connection's own stats() (peer table, locking, ...) when it has one
    if own is not None:
        out["connection"] = own
    return out


def target_stats(target: Any) -> dict:
    """A `TargetSource`'s counters (MAVLink car: messages received by type, drops without origin)."""
    out: dict[str, Any] = {}
    if hasattr(target, "received"):
        out["received"] = dict(target.received)
    if hasattr(target, "dropped_no_origin"):
        out["dropped_no_origin"] = int(target.dropped_no_origin)
    own = stats_of(target)
    if own is not None:
        out["source"] = own
    return out


def app_providers(app: Any) -> dict[str, Provider]:
    """The providers of one `companion.app.App` (keys of summary.json, docs/deploy.md)."""
    loop = app.loop
    conn = getattr(app.autopilot, "conn", None)
    car_conn = getattr(app.target, "conn", None)

    def run() -> dict:
        now = app.clock.now()
        started = app.chase_started_s
        return {"folder": str(app.runlog.path) if app.runlog is not None else None, "t_s": now,
                "mission": app.mission.state.value, "ready": bool(app.ready), "stopped": bool(app.stopped),
                "chase_started_s": started, "chase_duration_s": now - started if math.isfinite(started) else None}

    providers: dict[str, Provider] = {
        "run": run,
        "loop": lambda: loop.stats,
        "vehicle_filter": lambda: loop.vehicle.counters,
        "car_filter": lambda: {**dataclasses.asdict(loop.car.filter.counters), "invalid_observations": loop.car.invalid},
        "target": lambda: target_stats(app.target),
        "logs": lambda: app.runlog.stats() if app.runlog is not None else None,
    }
    if conn is not None:
        providers["link"] = lambda: connection_stats(conn)
    if car_conn is not None and car_conn is not conn:
        providers["target_link"] = lambda: connection_stats(car_conn)
    # The setpoint gate's and the filters' rejections, and what ended a flight in failsafe (issue 8)
    # or in the last step on the companion's own decision (safe_hold_repeated): the run's latest
    # cause, kept after the state moved on (a failsafe ends disarmed, where failsafe_cause is None).
    providers["autopilot_limits"] = lambda: app.autopilot_limits.as_dict() if app.autopilot_limits is not None else None
    providers["safety"] = lambda: {**loop.safety_status(), "failsafe_cause": app.mission.last_cause}
    return providers


def collect(providers: Mapping[str, Provider], final: bool) -> dict:
    """One summary: ``schema``, ``final`` and one key per provider."""
    out: dict[str, Any] = {"schema": SCHEMA, "final": bool(final)}
    for name, provider in providers.items():
        try:
            out[name] = provider()
        except _PROVIDER_ERRORS as exc:
            out[name] = {"error": f"{type(exc).__name__}: {exc}"}
    return out


class SummaryWriter:
    """Writes ``summary.json`` into a `RunLog`'s folder: at the first `tick`, every ``period_s``
    of the run's clock after it, and at `write` (``final=True`` at stop). Never raises."""

    def __init__(self, runlog: RunLog, providers: Mapping[str, Provider], now_s: Callable[[], float],
                 period_s: float = SUMMARY_PERIOD_S) -> None:
        self.runlog = runlog
        self.providers = dict(providers)
        self._now_s = now_s
        self.period_s = period_s
        self._last_s = -math.inf
        self.writes = 0
        self._bad_said = False

    def tick(self) -> None:
        """Write when ``period_s`` have passed since the last summary (a loop's ``on_cycle`` hook)."""
        if self._now_s() - self._last_s >= self.period_s:
            self.write(final=False)

    def write(self, final: bool = False) -> Path | None:
        self._last_s = self._now_s()
        try:
            path = self.runlog.write_summary(collect(self.providers, final))
        except RunLogError as exc:  # a value that is not JSON: a provider's bug, said once
            if not self._bad_said:
                self._bad_said = True
                _log.error("summary.json not written: %s", exc)
            return None
        if path is not None:
            self.writes += 1
        return path


def runlog_on_ready(runlog: RunLog, keep_runs: int) -> None:
    """The vehicle is ready: the run counts, so the oldest runs beyond ``keep_runs`` go (0: none)."""
    if keep_runs > 0:
        prune_runs(runlog.path.parent, keep_runs, current=runlog.path)


def finish_runlog(runlog: RunLog, summary: SummaryWriter | None, reached_vehicle: bool) -> bool:
    """At exit (after `App.close`): the final summary.json, or, for a start that never reached
    a ready vehicle and logged no cycle, no run folder at all (issue 13). True if kept."""
    if not reached_vehicle and runlog.rows == 0:
        if runlog.discard():
            _log.info("no vehicle reached: run folder %s removed", runlog.path)
            return False
        return True
    if summary is not None:
        summary.write(final=True)
    return True
