"""Geodesy: WGS-84 latitude/longitude/altitude <-> a local planar frame about a fixed origin.

The local frame is the east-north-up (ENU) tangent plane at the origin; its
east and north axes are the guidance frame's x and y. The transformation goes
through Earth-centred Earth-fixed coordinates on the WGS-84 ellipsoid and is
exact (round trip below 1 mm anywhere within 100 km of the origin). What is
approximate is the use of the tangent plane as "the plane" of the planar
engagement: a point d metres away on the ground lies d^2 / (2 R) below the
plane (8 cm at 1 km, 2 m at 5 km) and its horizontal coordinates differ from
the along-ground distance by a relative d^2 / (6 R^2) (2e-9 at 1 km). For
engagements of a few kilometres the horizontal error is below a millimetre;
the vertical offset is ignored by the planar law.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

__all__ = ["GeodeticPoint", "LocalFrame", "WGS84_A", "WGS84_F"]

WGS84_A = 6378137.0
WGS84_F = 1.0 / 298.257223563
_E2 = WGS84_F * (2.0 - WGS84_F)


@dataclass(frozen=True, slots=True)
class GeodeticPoint:
    """Latitude and longitude in degrees, altitude in metres above the WGS-84 ellipsoid."""

    lat_deg: float
    lon_deg: float
    alt_m: float = 0.0


def _to_ecef(lat_deg: float, lon_deg: float, alt_m: float) -> tuple[float, float, float]:
    lat, lon = math.radians(lat_deg), math.radians(lon_deg)
    sl, cl = math.sin(lat), math.cos(lat)
    n = WGS84_A / math.sqrt(1.0 - _E2 * sl * sl)
    return (
        (n + alt_m) * cl * math.cos(lon),
        (n + alt_m) * cl * math.sin(lon),
        (n * (1.0 - _E2) + alt_m) * sl,
    )


def _from_ecef(x: float, y: float, z: float) -> tuple[float, float, float]:
    lon = math.atan2(y, x)
    p = math.hypot(x, y)
    lat = math.atan2(z, p * (1.0 - _E2))
    for _ in range(6):
        sl = math.sin(lat)
        n = WGS84_A / math.sqrt(1.0 - _E2 * sl * sl)
        alt = p / math.cos(lat) - n
        lat = math.atan2(z, p * (1.0 - _E2 * n / (n + alt)))
    sl = math.sin(lat)
    n = WGS84_A / math.sqrt(1.0 - _E2 * sl * sl)
    alt = p / math.cos(lat) - n
    return math.degrees(lat), math.degrees(lon), alt


class LocalFrame:
    """East-north-up tangent plane at ``origin``; east/north are the guidance x/y (m)."""

    __slots__ = ("origin", "_ecef0", "_sl", "_cl", "_so", "_co")

    def __init__(self, origin: GeodeticPoint) -> None:
        if not (-90.0 <= origin.lat_deg <= 90.0 and -180.0 <= origin.lon_deg <= 360.0):
            raise ValueError(f"origin out of range: {origin!r}")
        self.origin = origin
        self._ecef0 = _to_ecef(origin.lat_deg, origin.lon_deg, origin.alt_m)
        lat, lon = math.radians(origin.lat_deg), math.radians(origin.lon_deg)
        self._sl, self._cl, self._so, self._co = math.sin(lat), math.cos(lat), math.sin(lon), math.cos(lon)

    def to_local(self, lat_deg: float, lon_deg: float, alt_m: float) -> tuple[float, float, float]:
        """Geodetic -> (east, north, up) in metres about the origin."""
        x, y, z = _to_ecef(lat_deg, lon_deg, alt_m)
        dx, dy, dz = x - self._ecef0[0], y - self._ecef0[1], z - self._ecef0[2]
        sl, cl, so, co = self._sl, self._cl, self._so, self._co
        east = -so * dx + co * dy
        north = -sl * co * dx - sl * so * dy + cl * dz
        up = cl * co * dx + cl * so * dy + sl * dz
        return east, north, up

    def to_geodetic(self, east_m: float, north_m: float, up_m: float) -> GeodeticPoint:
        """(east, north, up) in metres about the origin -> geodetic."""
        sl, cl, so, co = self._sl, self._cl, self._so, self._co
        dx = -so * east_m - sl * co * north_m + cl * co * up_m
        dy = co * east_m - sl * so * north_m + cl * so * up_m
        dz = cl * north_m + sl * up_m
        lat, lon, alt = _from_ecef(self._ecef0[0] + dx, self._ecef0[1] + dy, self._ecef0[2] + dz)
        return GeodeticPoint(lat, lon, alt)
