"""WGS84 geodetic coordinates <-> a local East-North-Up frame about a GPS origin.

The conversion goes through Earth-centred, Earth-fixed (ECEF) coordinates on
the WGS84 ellipsoid (a = 6378137 m, f = 1/298.257223563), so it is exact at
any distance (no flat-Earth approximation):

- geodetic -> ECEF: ``N = a / sqrt(1 - e^2 sin^2(lat))``,
  ``X = (N + h) cos(lat) cos(lon)``, ``Y = (N + h) cos(lat) sin(lon)``,
  ``Z = (N (1 - e^2) + h) sin(lat)``;
- ECEF -> ENU: rotate the offset from the origin's ECEF point by the origin's
  ``R(lat0, lon0)`` whose rows are the east, north and up unit vectors;
- ECEF -> geodetic: Bowring's iteration (converges to < 1 mm in 3 steps for
  any point near the Earth's surface).

Angles are degrees at the interface, altitudes and ENU coordinates metres. An
origin's altitude is its ellipsoidal (or MSL, as the GPS reports it) height;
the ENU ``up`` of a point is then its height relative to the origin, which is
what MAVROS' local frame and QGroundControl's "relative altitude" use.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from pbrcli.errors import PbrmapError

FloatArray = NDArray[np.float64]

WGS84_A = 6378137.0
WGS84_F = 1.0 / 298.257223563
WGS84_E2 = WGS84_F * (2.0 - WGS84_F)
WGS84_B = WGS84_A * (1.0 - WGS84_F)
_EP2 = WGS84_E2 / (1.0 - WGS84_E2)


class GeoError(PbrmapError):
    """A GPS origin or coordinate outside valid latitude / longitude."""


@dataclass(frozen=True)
class GeoOrigin:
    """The GPS origin of a local ENU frame: latitude, longitude (deg WGS84), altitude (m)."""

    latitude: float
    longitude: float
    altitude: float = 0.0

    def __post_init__(self) -> None:
        lat, lon, alt = self.latitude, self.longitude, self.altitude
        if not all(math.isfinite(v) for v in (lat, lon, alt)):
            raise GeoError(f"GPS origin must be finite numbers, got {lat}, {lon}, {alt}")
        if not -90.0 <= lat <= 90.0:
            raise GeoError(f"GPS origin latitude {lat} is outside [-90, 90] degrees")
        if not -180.0 <= lon <= 180.0:
            raise GeoError(f"GPS origin longitude {lon} is outside [-180, 180] degrees")
        if not -12000.0 <= alt <= 100000.0:
            raise GeoError(f"GPS origin altitude {alt} m is outside [-12000, 100000] m")

    @classmethod
    def parse(cls, text: str) -> GeoOrigin:
        """Parse ``"LAT,LON[,ALT]"`` (degrees, metres); raise :class:`GeoError` on bad text."""
        parts = [p.strip() for p in text.split(",")]
        if len(parts) not in (2, 3):
            raise GeoError(f"origin '{text}' must look like LAT,LON,ALT")
        try:
            values = [float(p) for p in parts]
        except ValueError:
            raise GeoError(f"origin '{text}' must hold numbers LAT,LON,ALT") from None
        return cls(*values)

    @classmethod
    def from_dict(cls, data: object) -> GeoOrigin:
        """Build from ``{"latitude": .., "longitude": .., "altitude": ..}`` (run.json's gps_origin)."""
        if not isinstance(data, dict) or "latitude" not in data or "longitude" not in data:
            raise GeoError("GPS origin needs 'latitude' and 'longitude'")
        try:
            return cls(float(data["latitude"]), float(data["longitude"]), float(data.get("altitude", 0.0)))
        except (TypeError, ValueError):
            raise GeoError("GPS origin fields must be numbers") from None

    def to_dict(self) -> dict[str, float]:
        """``{"latitude", "longitude", "altitude"}`` as in run.json."""
        return {"latitude": self.latitude, "longitude": self.longitude, "altitude": self.altitude}


def geodetic_to_ecef(lat_deg: ArrayLike, lon_deg: ArrayLike, alt: ArrayLike) -> FloatArray:
    """WGS84 geodetic (deg, deg, m) to ECEF (..., 3) metres."""
    lat = np.radians(np.asarray(lat_deg, dtype=float))
    lon = np.radians(np.asarray(lon_deg, dtype=float))
    h = np.asarray(alt, dtype=float)
    sin_lat = np.sin(lat)
    n = WGS84_A / np.sqrt(1.0 - WGS84_E2 * sin_lat**2)
    x = (n + h) * np.cos(lat) * np.cos(lon)
    y = (n + h) * np.cos(lat) * np.sin(lon)
    z = (n * (1.0 - WGS84_E2) + h) * sin_lat
    return np.stack(np.broadcast_arrays(x, y, z), axis=-1)


def ecef_to_geodetic(ecef: ArrayLike) -> FloatArray:
    """ECEF (..., 3) metres to WGS84 geodetic (..., 3): latitude, longitude (deg), altitude (m).

    Bowring's method: start from the parametric latitude ``beta`` with
    ``tan(beta) = a Z / (b p)``, then iterate
    ``tan(lat) = (Z + e'^2 b sin^3 beta) / (p - e^2 a cos^3 beta)``,
    ``tan(beta) = (1 - f) tan(lat)``.
    """
    xyz = np.asarray(ecef, dtype=float)
    x, y, z = xyz[..., 0], xyz[..., 1], xyz[..., 2]
    p = np.hypot(x, y)
    lon = np.arctan2(y, x)
    beta = np.arctan2(WGS84_A * z, WGS84_B * p)
    lat = beta
    for _ in range(4):
        lat = np.arctan2(z + _EP2 * WGS84_B * np.sin(beta) ** 3, p - WGS84_E2 * WGS84_A * np.cos(beta) ** 3)
        beta = np.arctan2((1.0 - WGS84_F) * np.sin(lat), np.cos(lat))
    sin_lat = np.sin(lat)
    n = WGS84_A / np.sqrt(1.0 - WGS84_E2 * sin_lat**2)
    # Near the poles p/cos(lat) is ill-conditioned; the z form is exact there.
    cos_lat = np.cos(lat)
    polar = np.abs(cos_lat) < 1e-9
    h = np.where(polar, np.abs(z) - WGS84_B, p / np.where(polar, 1.0, cos_lat) - n)
    return np.stack([np.degrees(lat), np.degrees(lon), h], axis=-1)


def _enu_rotation(origin: GeoOrigin) -> FloatArray:
    """Rows: east, north, up unit vectors of the origin, in ECEF."""
    lat, lon = math.radians(origin.latitude), math.radians(origin.longitude)
    sl, cl, so, co = math.sin(lat), math.cos(lat), math.sin(lon), math.cos(lon)
    return np.array([[-so, co, 0.0], [-sl * co, -sl * so, cl], [cl * co, cl * so, sl]])


def geodetic_to_enu(lat_deg: ArrayLike, lon_deg: ArrayLike, alt: ArrayLike, origin: GeoOrigin) -> FloatArray:
    """WGS84 geodetic (deg, deg, m) to local ENU (..., 3) metres about ``origin``.

    Raises :class:`GeoError` when a latitude or longitude is out of range.
    """
    lat = np.asarray(lat_deg, dtype=float)
    lon = np.asarray(lon_deg, dtype=float)
    if np.any(~np.isfinite(lat)) or np.any(np.abs(lat) > 90.0) or np.any(~np.isfinite(lon)) or np.any(np.abs(lon) > 180.0):
        raise GeoError("a coordinate lies outside valid latitude [-90, 90] / longitude [-180, 180]")
    ecef = geodetic_to_ecef(lat, lon, alt)
    ecef0 = geodetic_to_ecef(origin.latitude, origin.longitude, origin.altitude)
    out: FloatArray = (ecef - ecef0) @ _enu_rotation(origin).T
    return out


def enu_to_geodetic(enu: ArrayLike, origin: GeoOrigin) -> FloatArray:
    """Local ENU (..., 3) metres about ``origin`` to WGS84 (..., 3): latitude, longitude (deg), altitude (m)."""
    e = np.asarray(enu, dtype=float)
    ecef0 = geodetic_to_ecef(origin.latitude, origin.longitude, origin.altitude)
    ecef = e @ _enu_rotation(origin) + ecef0
    return ecef_to_geodetic(ecef)
