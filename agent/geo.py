"""Local ENU metres <-> WGS84 degrees around the swarm's origin.

A local tangent plane with the WGS84 radii of curvature at the origin: over
the few kilometres a swarm covers, the error is centimetres, far below GPS.
"""

from __future__ import annotations

import math

from agent.config import Origin

__all__ = ["to_geo", "to_local"]

_A = 6378137.0
_E2 = 6.69437999014e-3


def _radii(lat_deg: float) -> tuple[float, float]:
    s = math.sin(math.radians(lat_deg))
    w = math.sqrt(1 - _E2 * s * s)
    meridional = _A * (1 - _E2) / w**3
    normal = _A / w
    return meridional, normal * math.cos(math.radians(lat_deg))


def to_geo(origin: Origin, x: float, y: float) -> tuple[float, float]:
    """Latitude and longitude (degrees) of the local point ``(x, y)``.

    Examples
    --------
    >>> o = Origin(47.0, 8.0, 500.0)
    >>> lat, lon = to_geo(o, 100.0, 200.0)
    >>> [round(v, 6) for v in to_local(o, lat, lon)]
    [100.0, 200.0]
    """
    m, n = _radii(origin.lat)
    return origin.lat + math.degrees(y / m), origin.lon + math.degrees(x / n)


def to_local(origin: Origin, lat: float, lon: float) -> tuple[float, float]:
    """Local ``(x, y)`` metres of a latitude and longitude in degrees."""
    m, n = _radii(origin.lat)
    return math.radians(lon - origin.lon) * n, math.radians(lat - origin.lat) * m
