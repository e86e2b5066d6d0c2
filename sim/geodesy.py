"""Local NED metres <-> latitude/longitude around a geodetic origin.

Uses the equirectangular approximation that ArduPilot itself uses for its local offsets
(``libraries/AP_Common/Location.cpp``: ``LOCATION_SCALING_FACTOR`` = 0.011131884502145034 m per
1e-7 degree of latitude, longitude scaled by cos(latitude)). Both directions use the origin's latitude
for the longitude scale, so they are exact inverses of each other; against a WGS-84 solution the error
is well below a millimetre over the few hundred metres of a scenario.

The simulator maps local north/east (0, 0) of its world to the origin; the companion imports this
module to turn GLOBAL_POSITION_INT and mission items back into the same local frame.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

LOCATION_SCALING_FACTOR_M = 0.011131884502145034
"""Metres per 1e-7 degree of latitude (ArduPilot, AP_Common/Location.h; 2π·6378100 m / 360 / 1e7)."""
METRES_PER_DEG_LAT = LOCATION_SCALING_FACTOR_M * 1.0e7


@dataclass(frozen=True)
class GeoOrigin:
    """Latitude/longitude (deg) and altitude AMSL (m) of local north/east (0, 0)."""

    lat_deg: float
    lon_deg: float
    alt_m: float = 0.0

    def __post_init__(self) -> None:
        if not (-90.0 < self.lat_deg < 90.0) or not (-180.0 <= self.lon_deg <= 180.0):
            raise ValueError(f"origin {self.lat_deg}, {self.lon_deg} is not a valid latitude/longitude")

    @property
    def longitude_scale(self) -> float:
        """cos(latitude) of the origin, floored like ArduPilot's ``longitude_scale`` (0.01)."""
        return max(math.cos(math.radians(self.lat_deg)), 0.01)

    def to_latlon(self, north_m, east_m):
        """Local (north, east) metres → (lat, lon) degrees. Scalars or numpy arrays."""
        lat = self.lat_deg + np.asarray(north_m, dtype=float) / METRES_PER_DEG_LAT
        lon = self.lon_deg + np.asarray(east_m, dtype=float) / (METRES_PER_DEG_LAT * self.longitude_scale)
        if np.ndim(lat) == 0:
            return float(lat), float(lon)
        return lat, lon

    def to_ne(self, lat_deg, lon_deg):
        """(lat, lon) degrees → local (north, east) metres. Scalars or numpy arrays."""
        north = (np.asarray(lat_deg, dtype=float) - self.lat_deg) * METRES_PER_DEG_LAT
        dlon = (np.asarray(lon_deg, dtype=float) - self.lon_deg + 180.0) % 360.0 - 180.0
        east = dlon * METRES_PER_DEG_LAT * self.longitude_scale
        if np.ndim(north) == 0:
            return float(north), float(east)
        return north, east

    def to_latlon_e7(self, north_m: float, east_m: float) -> tuple[int, int]:
        """Local (north, east) metres → MAVLink integer (lat, lon) in 1e-7 degrees (rounded)."""
        lat, lon = self.to_latlon(float(north_m), float(east_m))
        return int(round(lat * 1e7)), int(round(lon * 1e7))

    def from_latlon_e7(self, lat_e7: int, lon_e7: int) -> tuple[float, float]:
        """MAVLink integer (lat, lon) in 1e-7 degrees → local (north, east) metres."""
        return self.to_ne(lat_e7 * 1e-7, lon_e7 * 1e-7)


DEFAULT_ORIGIN = GeoOrigin(63.4445, 10.3760, 0.0)
"""Open water in the Trondheimsfjord harbour basin, south of Munkholmen (Norway), where NTNU's USV
work (and the Viknes 830 boat model, Loe 2008) comes from. A 150 m × 150 m scenario fits in water."""


def parse_origin(text: str) -> GeoOrigin:
    """``"LAT,LON[,ALT]"`` (degrees, metres; ArduPilot SITL's ``--home`` order) → GeoOrigin."""
    parts = [p.strip() for p in text.split(",") if p.strip()]
    if len(parts) not in (2, 3, 4):
        raise ValueError(f"expected LAT,LON[,ALT], got {text!r}")
    values = [float(p) for p in parts[:3]]
    return GeoOrigin(values[0], values[1], values[2] if len(values) > 2 else 0.0)
