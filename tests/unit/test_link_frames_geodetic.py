"""Frames round-trip and geodetic <-> local accuracy (DESIGN.md §2; issue 4 acceptance)."""

import math

import numpy as np
import pytest

from link.frames import enu_to_ned, ned_to_enu, yaw_enu_to_ned, yaw_ned_to_enu
from link.geodetic import (
    GeodeticError,
    GeodeticOrigin,
    enu_to_geodetic,
    geodetic_to_enu,
    geodetic_to_ned,
    ned_to_geodetic,
    origin_from_home,
)

WGS84_A = 6378137.0
WGS84_F = 1.0 / 298.257223563


def _ecef(lat_deg, lon_deg, h):
    """Independent WGS-84 geodetic -> ECEF (textbook formula), for checking pymap3d."""
    e2 = WGS84_F * (2 - WGS84_F)
    lat, lon = math.radians(lat_deg), math.radians(lon_deg)
    n = WGS84_A / math.sqrt(1 - e2 * math.sin(lat) ** 2)
    return np.array([(n + h) * math.cos(lat) * math.cos(lon), (n + h) * math.cos(lat) * math.sin(lon),
                     (n * (1 - e2) + h) * math.sin(lat)])


def _enu_reference(lat, lon, h, o: GeodeticOrigin):
    d = _ecef(lat, lon, h) - _ecef(o.lat_deg, o.lon_deg, o.alt_m)
    la, lo = math.radians(o.lat_deg), math.radians(o.lon_deg)
    r = np.array([[-math.sin(lo), math.cos(lo), 0.0],
                  [-math.sin(la) * math.cos(lo), -math.sin(la) * math.sin(lo), math.cos(la)],
                  [math.cos(la) * math.cos(lo), math.cos(la) * math.sin(lo), math.sin(la)]])
    return r @ d


def test_ned_enu_round_trip_is_exact_for_random_vectors():
    rng = np.random.default_rng(1)
    v = rng.normal(size=(100, 3)) * 50
    assert np.allclose(enu_to_ned(ned_to_enu(v)), v, atol=0, rtol=0)
    assert np.allclose(ned_to_enu([1.0, 2.0, 3.0]), [2.0, 1.0, -3.0])


def test_yaw_conversion_maps_north_to_plus_y_and_round_trips():
    assert yaw_ned_to_enu(0.0) == pytest.approx(math.pi / 2)  # facing North = +y in ENU
    assert yaw_ned_to_enu(math.pi / 2) == pytest.approx(0.0)  # facing East = +x
    rng = np.random.default_rng(2)
    for a in rng.uniform(-math.pi, math.pi, 50):
        back = yaw_enu_to_ned(yaw_ned_to_enu(a))
        assert math.isclose(math.cos(back - a), 1.0, abs_tol=1e-12)


@pytest.mark.parametrize("origin", [GeodeticOrigin(47.397742, 8.545594, 488.0), GeodeticOrigin(-33.9, 151.2, 5.0),
                                    GeodeticOrigin(69.5, -179.9, 100.0)])
def test_geodetic_to_local_is_within_one_centimetre_over_a_kilometre(origin):
    rng = np.random.default_rng(3)
    for _ in range(20):
        p = rng.uniform(-1000, 1000, 3) * np.array([1, 1, 0.05])
        lat, lon, alt = enu_to_geodetic(p, origin)
        lon = (lon + 180.0) % 360.0 - 180.0
        got = geodetic_to_enu(lat, lon, alt, origin)
        assert np.max(np.abs(got - p)) < 0.01
        assert np.max(np.abs(got - _enu_reference(lat, lon, alt, origin))) < 0.01


def test_ned_helpers_are_the_enu_ones_with_axes_swapped():
    o = GeodeticOrigin(47.0, 8.0, 400.0)
    lat, lon, alt = ned_to_geodetic([100.0, -50.0, -10.0], o)
    assert np.allclose(geodetic_to_ned(lat, lon, alt, o), [100.0, -50.0, -10.0], atol=1e-6)
    assert np.allclose(geodetic_to_enu(lat, lon, alt, o), [-50.0, 100.0, 10.0], atol=1e-6)


def test_origin_from_home_puts_home_at_its_reported_local_position():
    home = GeodeticOrigin(47.3977, 8.5456, 488.0)
    local = np.array([800.0, -600.0, 3.0])
    origin = origin_from_home(home, local)
    assert np.max(np.abs(geodetic_to_enu(home.lat_deg, home.lon_deg, home.alt_m, origin) - local)) < 1e-3


@pytest.mark.parametrize("lat,lon,alt", [(91.0, 0.0, 0.0), (0.0, 181.0, 0.0), (math.nan, 0.0, 0.0), (0.0, 0.0, math.inf)])
def test_bad_geodetic_input_is_a_clear_error(lat, lon, alt):
    with pytest.raises(GeodeticError):
        geodetic_to_enu(lat, lon, alt, GeodeticOrigin(0.0, 0.0, 0.0))
    with pytest.raises(GeodeticError):
        GeodeticOrigin(lat, lon, alt)
