"""Geodetic <-> local ENU/NED around the EKF origin or HOME_POSITION (DESIGN.md §1, §2).

pymap3d (imported only here) does the WGS-84 work exactly (ECEF and back, no flat-earth
approximation), so a car 1 km away lands within millimetres of where the autopilot's local
frame puts it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pymap3d

from link.frames import enu_to_ned, ned_to_enu
from link.ports import LinkError


class GeodeticError(LinkError, ValueError):
    """A latitude/longitude/altitude outside its valid range, or not finite."""


def _check(lat_deg: float, lon_deg: float, alt_m: float) -> None:
    if not all(math.isfinite(v) for v in (lat_deg, lon_deg, alt_m)):
        raise GeodeticError(f"geodetic position must be finite, got ({lat_deg}, {lon_deg}, {alt_m})")
    if not -90.0 <= lat_deg <= 90.0:
        raise GeodeticError(f"latitude {lat_deg} deg outside [-90, 90]")
    if not -180.0 <= lon_deg <= 180.0:
        raise GeodeticError(f"longitude {lon_deg} deg outside [-180, 180]")
    if not -1000.0 <= alt_m <= 100_000.0:
        raise GeodeticError(f"altitude {alt_m} m outside [-1000, 100000]")


@dataclass(frozen=True)
class GeodeticOrigin:
    """The local frame's origin: WGS-84 latitude/longitude (deg) and altitude AMSL (m)."""

    lat_deg: float
    lon_deg: float
    alt_m: float

    def __post_init__(self) -> None:
        _check(self.lat_deg, self.lon_deg, self.alt_m)


def geodetic_to_enu(lat_deg: float, lon_deg: float, alt_m: float, origin: GeodeticOrigin) -> np.ndarray:
    """WGS-84 point -> (east, north, up) metres from ``origin``."""
    _check(lat_deg, lon_deg, alt_m)
    e, n, u = pymap3d.geodetic2enu(lat_deg, lon_deg, alt_m, origin.lat_deg, origin.lon_deg, origin.alt_m)
    return np.array([float(e), float(n), float(u)])


def enu_to_geodetic(position_enu_m, origin: GeodeticOrigin) -> tuple[float, float, float]:
    """(east, north, up) metres from ``origin`` -> (lat_deg, lon_deg, alt_m)."""
    p = np.asarray(position_enu_m, dtype=float)
    if p.shape != (3,) or not np.all(np.isfinite(p)):
        raise GeodeticError(f"local position must be 3 finite numbers, got {position_enu_m!r}")
    lat, lon, alt = pymap3d.enu2geodetic(p[0], p[1], p[2], origin.lat_deg, origin.lon_deg, origin.alt_m)
    return float(lat), float(lon), float(alt)


def geodetic_to_ned(lat_deg: float, lon_deg: float, alt_m: float, origin: GeodeticOrigin) -> np.ndarray:
    """WGS-84 point -> (north, east, down) metres from ``origin`` (MAVLink local frame)."""
    return enu_to_ned(geodetic_to_enu(lat_deg, lon_deg, alt_m, origin))


def ned_to_geodetic(position_ned_m, origin: GeodeticOrigin) -> tuple[float, float, float]:
    """(north, east, down) metres from ``origin`` -> (lat_deg, lon_deg, alt_m)."""
    return enu_to_geodetic(ned_to_enu(position_ned_m), origin)


def origin_from_home(home: GeodeticOrigin, home_local_enu_m) -> GeodeticOrigin:
    """The EKF origin, given HOME_POSITION's geodetic point and its local (x, y, z) in ENU.

    HOME_POSITION carries both. The origin is ``-home_local`` from home, but expressed in the
    origin's tangent plane, not home's; a few fixed-point steps remove the tilt between the two
    planes (0.16 m at 1 km otherwise), so the result is exact to well below a millimetre.
    """
    h = np.asarray(home_local_enu_m, dtype=float)
    origin = GeodeticOrigin(*enu_to_geodetic(-h, home))
    for _ in range(4):
        residual = geodetic_to_enu(home.lat_deg, home.lon_deg, home.alt_m, origin) - h
        if float(np.max(np.abs(residual))) < 1e-6:
            break
        origin = GeodeticOrigin(*enu_to_geodetic(residual, origin))
    return origin
