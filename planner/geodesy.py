"""WGS-84 geodetic position <-> local NED on a tangent plane about an origin: the one conversion.

The vehicle (JSBSim's latitude/longitude -> ``TruthState.p_ned_m``) and the
MAVLink adapter (NED -> HIL_GPS, HIL_STATE_QUATERNION, GLOBAL_POSITION_INT
and back) both use :class:`GeoOrigin`, so a position survives the round trip
through MAVLink to the centimetre resolution of degE7. The projection scales
latitude by the WGS-84 meridian radius and longitude by the prime-vertical
radius at the origin: exact to a few centimetres over the few kilometres of a
flown turn (a sphere of radius ``a`` instead is 0.34 % long in north at 35 deg).
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass
from typing import Any

import numpy as np

WGS84_A_M = 6378137.0
WGS84_E2 = 6.69437999014e-3


@dataclass(frozen=True)
class GeoOrigin:
    """Geodetic origin of the run's NED frame (the air-start point on the ground)."""

    lat_deg: float = 37.6188
    lon_deg: float = -122.3756
    alt_msl_m: float = 0.0

    @classmethod
    def from_truth(cls, truth: Any) -> "GeoOrigin":
        """The origin that puts ``truth``'s NED position at its own lat/lon/alt."""
        r_m, r_n = _radii_m(truth.lat_deg)
        lat0 = truth.lat_deg - math.degrees(truth.p_ned_m[0] / r_m)
        lon0 = truth.lon_deg - math.degrees(truth.p_ned_m[1] / (r_n * math.cos(math.radians(lat0))))
        return cls(lat_deg=lat0, lon_deg=lon0, alt_msl_m=truth.alt_msl_m + float(truth.p_ned_m[2]))

    def ned_to_geodetic(self, p_ned_m: np.ndarray) -> tuple[float, float, float]:
        """Flat-earth (lat_deg, lon_deg, alt_msl_m) of a NED position [m] about this origin."""
        r_m, r_n = _radii_m(self.lat_deg)
        lat = self.lat_deg + math.degrees(float(p_ned_m[0]) / r_m)
        lon = self.lon_deg + math.degrees(float(p_ned_m[1]) / (r_n * math.cos(math.radians(self.lat_deg))))
        return lat, lon, self.alt_msl_m - float(p_ned_m[2])

    def geodetic_to_ned(self, lat_deg: float, lon_deg: float, alt_msl_m: float) -> np.ndarray:
        """Inverse of :meth:`ned_to_geodetic`; (3,) NED [m]."""
        n, e = self.geodetic_to_ne(lat_deg, lon_deg)
        return np.array([n, e, self.alt_msl_m - alt_msl_m])

    def geodetic_to_ne(self, lat_deg: float, lon_deg: float) -> tuple[float, float]:
        """North and east [m] of a latitude/longitude about this origin, as Python floats (the vehicle's
        per-step call)."""
        r_m, r_n_cos = self._scale
        return math.radians(lat_deg - self.lat_deg) * r_m, math.radians(lon_deg - self.lon_deg) * r_n_cos

    def geodetic_to_ne_arrays(self, lat_deg: np.ndarray, lon_deg: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """North and east [m] of arrays of latitude/longitude (a flight log's fixes); a longitude
        difference is taken across the antimeridian the short way."""
        r_m, r_n_cos = self._scale
        dlon = (np.radians(np.asarray(lon_deg, dtype=float) - self.lon_deg) + math.pi) % (2 * math.pi) - math.pi
        return np.radians(np.asarray(lat_deg, dtype=float) - self.lat_deg) * r_m, dlon * r_n_cos

    @functools.cached_property
    def _scale(self) -> tuple[float, float]:
        """(meridian radius, prime-vertical radius x cos(lat0)) [m] at the origin."""
        r_m, r_n = _radii_m(self.lat_deg)
        return r_m, r_n * math.cos(math.radians(self.lat_deg))


def _radii_m(lat_deg: float) -> tuple[float, float]:
    """WGS-84 meridian and prime-vertical radii of curvature [m] at ``lat_deg``."""
    s2 = math.sin(math.radians(lat_deg)) ** 2
    w = 1.0 - WGS84_E2 * s2
    return WGS84_A_M * (1.0 - WGS84_E2) / w**1.5, WGS84_A_M / math.sqrt(w)


