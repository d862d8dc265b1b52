"""`TargetSource` adapters: MAVLink car, scripted path, recorded .tlog (DESIGN.md §5).

All of them return `link.ports.TargetObservation` in the vehicle's local ENU frame. Geodetic
messages (FOLLOW_TARGET, GLOBAL_POSITION_INT) need the vehicle's origin: the MAVLink car
source asks ``origin_fn()`` (typically ``lambda: autopilot.origin``) and drops, counting,
what arrives before it is known.
"""

from __future__ import annotations

import csv
import logging
import math
from collections import Counter
from pathlib import Path
from typing import Callable

import numpy as np

from link import codec as _codec
from link import messages as M
from link.config import LinkConfig
from link.connection import MavlinkConnection
from link.geodetic import GeodeticError, GeodeticOrigin, geodetic_to_enu, origin_from_home
from link.ports import Clock, LinkConfigError, LinkError, TargetObservation
from link.signing import load_signing_key

_log = logging.getLogger("link")

CAR_MESSAGE_TYPES = ("FOLLOW_TARGET", "GLOBAL_POSITION_INT", "ODOMETRY")


class _Buffer:
    """New observations since the last drain, plus the latest one."""

    def __init__(self) -> None:
        self._new: list[TargetObservation] = []
        self._latest: TargetObservation | None = None

    def push(self, obs: TargetObservation) -> None:
        self._new.append(obs)
        self._latest = obs

    def drain(self) -> list[TargetObservation]:
        out, self._new = self._new, []
        return out

    @property
    def latest(self) -> TargetObservation | None:
        return self._latest


def observation_from_message(d, origin: GeodeticOrigin | None, source: str) -> TargetObservation | None:
    """A decoded car message -> observation (None when a geodetic one has no origin yet)."""
    if isinstance(d, M.Odometry):
        return TargetObservation(d.t_arrival_s, d.t_arrival_s, d.t_sender_s, d.position_enu_m, d.velocity_enu_m_s,
                                 d.heading_enu_rad, source)
    if origin is None:
        return None
    if isinstance(d, (M.FollowTarget, M.GlobalPosition)):
        p = geodetic_to_enu(d.lat_deg, d.lon_deg, d.alt_msl_m, origin)
        return TargetObservation(d.t_arrival_s, d.t_arrival_s, d.t_sender_s, p, d.velocity_enu_m_s, d.heading_enu_rad, source)
    return None


class MavlinkCarSource:
    """The car as a MAVLink system (sysid/compid configured): FOLLOW_TARGET, GLOBAL_POSITION_INT, ODOMETRY.

    Parameters
    ----------
    connection : MavlinkConnection
        The autopilot's connection (car on the same link) or its own.
    sysid, compid : int
        The car's identity; nothing else is taken.
    origin_fn : callable
        Returns the vehicle's local-frame origin or None.
    owns_connection : bool
        Poll (and close) the connection here; False when the autopilot adapter already polls it.
    """

    def __init__(self, connection: MavlinkConnection, sysid: int, compid: int,
                 origin_fn: Callable[[], GeodeticOrigin | None], owns_connection: bool = False) -> None:
        self.conn = connection
        self.sysid, self.compid = sysid, compid
        self._origin_fn = origin_fn
        self._owns = owns_connection
        self._buf = _Buffer()
        self.dropped_no_origin = 0
        self.received = Counter()
        self.conn.add_handler(self)

    def wants(self, sysid: int, compid: int, msg_type: str) -> bool:
        return (sysid, compid) == (self.sysid, self.compid)

    def handle(self, d, msg_type: str, sysid: int, compid: int) -> None:
        # The car's address is the one it was first heard from (its own link: also where our
        # heartbeat goes); a stranger claiming its sysid from elsewhere is dropped (link.peers).
        if self._owns:
            self.conn.lock_peer(sysid, compid)
        else:
            self.conn.pin_source(sysid, compid)
        if msg_type not in CAR_MESSAGE_TYPES:
            return
        self.received[msg_type] += 1
        try:
            obs = observation_from_message(d, self._origin_fn(), f"mavlink:{sysid}/{compid}")
        except GeodeticError as exc:
            _log.warning("car position unusable: %s", exc)
            obs = None
        if obs is None:
            self.dropped_no_origin += 1
            return
        self._buf.push(obs)

    def drain(self) -> list[TargetObservation]:
        if self._owns:
            self.conn.poll()
        return self._buf.drain()

    def latest(self) -> TargetObservation | None:
        if self._owns:
            self.conn.poll()
        return self._buf.latest

    def close(self) -> None:
        self.conn.remove_handler(self)
        if self._owns:
            self.conn.close()


def open_mavlink_car(config: LinkConfig, clock: Clock, origin_fn: Callable[[], GeodeticOrigin | None],
                     autopilot_connection: MavlinkConnection | None = None,
                     unix_time_s: float = 0.0) -> MavlinkCarSource:
    """The MAVLink car as configured: on the autopilot's connection when ``config.target`` is
    empty (or equal to ``connect``) and one is given, else on its own connection (same identity
    as the autopilot link; signed with ``target_signing_key_file``, else the autopilot's key, so
    with keys set no unsigned car frame is taken; it sends our heartbeat so udpout peers learn us).
    """
    if config.car_on_autopilot_link and autopilot_connection is not None:
        return MavlinkCarSource(autopilot_connection, config.target_sysid, config.target_compid, origin_fn)
    key_name = "link.target_signing_key_file" if config.target_signing_key_file else "link.signing_key_file"
    key = load_signing_key(config.target_key_file, key=key_name) if config.target_key_file else None
    conn = MavlinkConnection(config.target_connect, clock, sysid=config.own_sysid or 1, compid=config.own_compid,
                             signing_key=key, heartbeat_rate_hz=config.heartbeat_rate_hz, unix_time_s=unix_time_s)
    return MavlinkCarSource(conn, config.target_sysid, config.target_compid, origin_fn, owns_connection=True)


def _load_path_csv(path: str | Path) -> tuple[np.ndarray, np.ndarray]:
    """CSV with header ``t_s,x_m,y_m[,z_m]`` -> (times, positions (n, 3))."""
    try:
        with open(path, newline="") as f:
            rows = list(csv.DictReader(f))
    except OSError as exc:
        raise LinkConfigError(f"scripted target path {path}: {exc.strerror}") from exc
    if len(rows) < 2:
        raise LinkConfigError(f"scripted target path {path}: need at least 2 rows with t_s,x_m,y_m")
    try:
        t = np.array([float(r["t_s"]) for r in rows])
        p = np.array([[float(r["x_m"]), float(r["y_m"]), float(r.get("z_m") or 0.0)] for r in rows])
    except (KeyError, ValueError, TypeError) as exc:
        raise LinkConfigError(f"scripted target path {path}: bad row ({exc}); header must be t_s,x_m,y_m[,z_m]") from exc
    if not np.all(np.isfinite(t)) or not np.all(np.isfinite(p)) or np.any(np.diff(t) <= 0):
        raise LinkConfigError(f"scripted target path {path}: times must increase and all values be finite")
    return t, p


class ScriptedTargetSource:
    """A car that follows a function of time or a CSV path, sampled at ``rate_hz`` on the clock.

    ``path`` is either ``f(t_s) -> (position_enu_m (3,), velocity_enu_m_s (3,))`` or a CSV file
    (``t_s,x_m,y_m[,z_m]``, linear interpolation, the segment's velocity; held still outside).
    """

    def __init__(self, path, clock: Clock, rate_hz: float = 10.0, name: str = "scripted") -> None:
        if not (isinstance(rate_hz, (int, float)) and math.isfinite(rate_hz) and rate_hz > 0):
            raise LinkConfigError(f"scripted target rate must be > 0 Hz, got {rate_hz!r}")
        if callable(path):
            self._fn = path
        else:
            t, p = _load_path_csv(path)
            slopes = np.diff(p, axis=0) / np.diff(t)[:, None]

            def fn(ts: float, t=t, p=p, slopes=slopes):
                # Linear interpolation, and the velocity of the segment we are on (zero outside).
                pos = np.array([np.interp(ts, t, p[:, i]) for i in range(3)])
                if not t[0] <= ts <= t[-1]:
                    return pos, np.zeros(3)
                k = min(int(np.searchsorted(t, ts, side="right")) - 1, len(slopes) - 1)
                return pos, slopes[k].copy()

            self._fn = fn
        self.clock = clock
        self.period_s = 1.0 / rate_hz
        self.name = name
        self._next_s = clock.now()
        self._buf = _Buffer()

    def _sample(self) -> None:
        now = self.clock.now()
        while self._next_s <= now:
            t = self._next_s
            pos, vel = self._fn(t)
            pos, vel = np.asarray(pos, dtype=float).reshape(3), np.asarray(vel, dtype=float).reshape(3)
            if np.all(np.isfinite(pos)):
                speed = math.hypot(vel[0], vel[1])
                heading = math.atan2(vel[1], vel[0]) if speed > 1e-3 else math.nan
                self._buf.push(TargetObservation(t, t, t, pos, vel, heading, self.name))
            self._next_s += self.period_s

    def drain(self) -> list[TargetObservation]:
        self._sample()
        return self._buf.drain()

    def latest(self) -> TargetObservation | None:
        self._sample()
        return self._buf.latest

    def close(self) -> None:
        return None


class TlogTargetSource:
    """Replay the car's messages from a recorded .tlog, in clock time.

    The first car record plays at the clock time the source was created; later ones at their
    recorded offsets. Geodetic messages use ``origin`` (or the first GPS_GLOBAL_ORIGIN /
    HOME_POSITION found in the log from any other system).
    """

    def __init__(self, path: str | Path, clock: Clock, sysid: int, compid: int,
                 origin: GeodeticOrigin | None = None) -> None:
        try:
            data = Path(path).read_bytes()
        except OSError as exc:
            raise LinkError(f"cannot read tlog {path}: {exc.strerror}") from exc
        decoder = M.Decoder()
        self._records: list[tuple[float, object]] = []
        t_first = None
        for t_us, msg in _codec.iter_tlog(data):
            kind = msg.get_type()
            from_other = (msg.get_srcSystem(), msg.get_srcComponent()) != (sysid, compid)
            if origin is None and kind in ("GPS_GLOBAL_ORIGIN", "HOME_POSITION") and from_other:
                d = decoder.decode(msg, 0.0)
                if isinstance(d, M.GpsGlobalOrigin):
                    origin = GeodeticOrigin(d.lat_deg, d.lon_deg, d.alt_msl_m)
                elif isinstance(d, M.HomePosition):
                    origin = origin_from_home(GeodeticOrigin(d.lat_deg, d.lon_deg, d.alt_msl_m), d.position_enu_m)
            if (msg.get_srcSystem(), msg.get_srcComponent()) != (sysid, compid) or kind not in CAR_MESSAGE_TYPES:
                continue
            t_first = t_us if t_first is None else t_first
            self._records.append(((t_us - t_first) * 1e-6, msg))
        if not self._records:
            raise LinkError(f"tlog {path} has no car messages from {sysid}/{compid}")
        self.origin = origin
        self.clock = clock
        self._t0 = clock.now()
        self._i = 0
        self._decoder = decoder
        self._buf = _Buffer()
        self.dropped_no_origin = 0

    def _advance(self) -> None:
        elapsed = self.clock.now() - self._t0
        while self._i < len(self._records) and self._records[self._i][0] <= elapsed:
            offset, msg = self._records[self._i]
            self._i += 1
            d = self._decoder.decode(msg, self._t0 + offset)
            obs = observation_from_message(d, self.origin, "tlog") if d is not None else None
            if obs is None:
                self.dropped_no_origin += d is not None
                continue
            self._buf.push(obs)

    @property
    def finished(self) -> bool:
        return self._i >= len(self._records)

    def drain(self) -> list[TargetObservation]:
        self._advance()
        return self._buf.drain()

    def latest(self) -> TargetObservation | None:
        self._advance()
        return self._buf.latest

    def close(self) -> None:
        return None
