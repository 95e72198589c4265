"""Geodesy for the mock: a flat-earth tangent plane around each vehicle's home.

Every vehicle's EKF origin is its own home (where it booted), so
``LOCAL_POSITION_NED`` is metres north, east and down of that point, and
altitudes are AMSL in ``GLOBAL_POSITION_INT.alt`` and relative to home in
``relative_alt``. Over the few kilometres a swarm flies, the equirectangular
approximation used here is accurate to centimetres, which is far below the GPS
noise a real vehicle reports.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

__all__ = ["EARTH_RADIUS_M", "GeoPoint", "geo_from_ned", "ned_from_geo"]

EARTH_RADIUS_M = 6_378_137.0
"""WGS-84 equatorial radius, used as the radius of the local sphere."""


@dataclass(frozen=True, slots=True)
class GeoPoint:
    """A WGS-84 position: degrees and metres above mean sea level."""

    lat_deg: float
    lon_deg: float
    alt_m: float

    def __post_init__(self) -> None:
        if not all(math.isfinite(v) for v in (self.lat_deg, self.lon_deg, self.alt_m)):
            raise ValueError(f"non-finite coordinate in {self}")
        if not (-90.0 <= self.lat_deg <= 90.0 and -180.0 <= self.lon_deg <= 180.0):
            raise ValueError(f"latitude/longitude out of range in {self}")


def ned_from_geo(
    origin: GeoPoint, lat_deg: float, lon_deg: float, alt_m: float
) -> tuple[float, float, float]:
    """Return (north, east, down) metres of a WGS-84 point relative to ``origin``."""
    north = math.radians(lat_deg - origin.lat_deg) * EARTH_RADIUS_M
    east = (
        math.radians(lon_deg - origin.lon_deg)
        * EARTH_RADIUS_M
        * math.cos(math.radians(origin.lat_deg))
    )
    return north, east, origin.alt_m - alt_m


def geo_from_ned(
    origin: GeoPoint, north_m: float, east_m: float, down_m: float
) -> tuple[float, float, float]:
    """Return (lat, lon, alt AMSL) of a point given in metres NED from ``origin``."""
    lat = origin.lat_deg + math.degrees(north_m / EARTH_RADIUS_M)
    lon = origin.lon_deg + math.degrees(
        east_m / (EARTH_RADIUS_M * math.cos(math.radians(origin.lat_deg)))
    )
    return lat, lon, origin.alt_m - down_m
