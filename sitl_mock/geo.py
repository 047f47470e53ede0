"""Local NED <-> geodetic conversion around a fixed home (flat-earth, small-angle).

North and east are arc lengths along the WGS-84 meridian and parallel at the home latitude
(azimuthal-equidistant-like, as PX4's map projection). Against an exact tangent-plane NED
(pymap3d) the horizontal difference grows with distance squared: ~7 cm at 500 m, ~0.3 m at 1 km. Kept here, in
our own code, so that tests can check it against an independent implementation (pymap3d).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

WGS84_A_M = 6378137.0
WGS84_E2 = 6.69437999014e-3


@dataclass(frozen=True, slots=True)
class GeoPoint:
    """A WGS-84 position; altitude is above mean sea level (the mock treats it as ellipsoidal)."""

    lat_deg: float
    lon_deg: float
    alt_m: float


def _radii_m(lat_deg: float, alt_m: float) -> tuple[float, float]:
    """Meridian (north) and prime-vertical (east) radii of curvature, at an altitude."""
    s = math.sin(math.radians(lat_deg))
    w = math.sqrt(1.0 - WGS84_E2 * s * s)
    meridian = WGS84_A_M * (1.0 - WGS84_E2) / (w**3)
    prime_vertical = WGS84_A_M / w
    return meridian + alt_m, prime_vertical + alt_m


def ned_to_geodetic(home: GeoPoint, north_m: float, east_m: float, down_m: float) -> GeoPoint:
    """Geodetic position of a local NED offset from home."""
    r_n, r_e = _radii_m(home.lat_deg, home.alt_m)
    lat = home.lat_deg + math.degrees(north_m / r_n)
    lon = home.lon_deg + math.degrees(east_m / (r_e * math.cos(math.radians(home.lat_deg))))
    return GeoPoint(lat, lon, home.alt_m - down_m)


def geodetic_to_ned(home: GeoPoint, point: GeoPoint) -> tuple[float, float, float]:
    """Local NED offset (m) of a geodetic point from home."""
    r_n, r_e = _radii_m(home.lat_deg, home.alt_m)
    north = math.radians(point.lat_deg - home.lat_deg) * r_n
    east = math.radians(point.lon_deg - home.lon_deg) * r_e * math.cos(math.radians(home.lat_deg))
    return north, east, home.alt_m - point.alt_m
