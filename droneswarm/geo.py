"""Geodetic <-> local NED conversion around a fixed origin (flat-earth, WGS-84 radii).

The swarm's world frame is NED (x north, y east, z down, metres) at a geodetic origin
given by the scenario or by the first GPS fix. Over a survey field (a few km) the
flat-earth error is centimetres, well below GPS noise.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

_A_M = 6378137.0  # WGS-84 semi-major axis
_E2 = 6.69437999014e-3  # WGS-84 first eccentricity squared


@dataclass(frozen=True)
class GeoOrigin:
    """The geodetic point at the world frame's origin."""

    lat_deg: float
    lon_deg: float
    alt_m: float = 0.0  # AMSL

    def _radii_m(self) -> tuple[float, float]:
        lat = math.radians(self.lat_deg)
        s = 1.0 - _E2 * math.sin(lat) ** 2
        r_north = _A_M * (1.0 - _E2) / s**1.5
        r_east = _A_M / math.sqrt(s) * math.cos(lat)
        return r_north, r_east

    def to_ned(self, lat_deg: float, lon_deg: float, alt_m: float) -> np.ndarray:
        """Geodetic (deg, deg, m AMSL) -> NED position (3,) in metres."""
        r_n, r_e = self._radii_m()
        north = math.radians(lat_deg - self.lat_deg) * r_n
        east = math.radians(lon_deg - self.lon_deg) * r_e
        return np.array([north, east, self.alt_m - alt_m])

    def to_geodetic(self, ned_m: np.ndarray) -> tuple[float, float, float]:
        """NED position (3,) in metres -> (lat_deg, lon_deg, alt_m AMSL)."""
        r_n, r_e = self._radii_m()
        lat = self.lat_deg + math.degrees(float(ned_m[0]) / r_n)
        lon = self.lon_deg + math.degrees(float(ned_m[1]) / r_e)
        return lat, lon, self.alt_m - float(ned_m[2])
