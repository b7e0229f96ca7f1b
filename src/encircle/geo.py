"""WGS84 geodetic ↔ local NED around a reference point (pymap3d), and haversine.

Names say source-to-target.  Latitude/longitude in degrees (``_deg``), altitudes in metres
above the WGS84 ellipsoid, NED in metres (x north, y east, z down) relative to the
reference point.  Scalars or arrays in; arrays out.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pymap3d
from numpy.typing import ArrayLike, NDArray

from encircle.errors import MissionError

#: Mean Earth radius (m) used by :func:`haversine_m`.
EARTH_RADIUS_M = 6_371_008.8


@dataclass(frozen=True)
class Reference:
    """The mission's reference point C: latitude, longitude (deg, WGS84), altitude (m)."""

    lat_deg: float
    lon_deg: float
    alt_m: float

    def __post_init__(self) -> None:
        try:
            lat, lon, alt = float(self.lat_deg), float(self.lon_deg), float(self.alt_m)
        except (TypeError, ValueError):
            raise MissionError(
                "reference latitude, longitude and altitude must be numbers"
            ) from None
        if not all(math.isfinite(v) for v in (lat, lon, alt)):
            raise MissionError("reference latitude, longitude and altitude must be finite")
        if not -90.0 <= lat <= 90.0:
            raise MissionError(f"reference latitude must be in [-90, 90] degrees, got {lat}")
        if not -180.0 <= lon <= 180.0:
            raise MissionError(f"reference longitude must be in [-180, 180] degrees, got {lon}")
        object.__setattr__(self, "lat_deg", lat)
        object.__setattr__(self, "lon_deg", lon)
        object.__setattr__(self, "alt_m", alt)

    def offset(self, north_m: float, east_m: float, down_m: float = 0.0) -> Reference:
        """The reference point moved by a local NED offset (m): a translation of the shape."""
        lat, lon, alt = ned_to_geodetic(np.array([north_m, east_m, down_m]), self)
        return Reference(float(lat), float(lon), float(alt))


def geodetic_to_ned(
    lat_deg: ArrayLike, lon_deg: ArrayLike, alt_m: ArrayLike, ref: Reference
) -> NDArray[np.float64]:
    """Geodetic points → NED (m) relative to ``ref``; shape (..., 3) (broadcast inputs)."""
    lat, lon, alt = np.broadcast_arrays(
        np.asarray(lat_deg, dtype=np.float64),
        np.asarray(lon_deg, dtype=np.float64),
        np.asarray(alt_m, dtype=np.float64),
    )
    n, e, d = pymap3d.geodetic2ned(lat, lon, alt, ref.lat_deg, ref.lon_deg, ref.alt_m)
    return np.stack([np.asarray(n), np.asarray(e), np.asarray(d)], axis=-1).astype(np.float64)


#: WGS84 semi-major and semi-minor axes (m), as pymap3d's ``wgs84`` ellipsoid.
WGS84_A_M = 6378137.0
WGS84_B_M = 6356752.31424518


class NedFrame:
    """The local NED frame at a reference point, for one geodetic point at a time.

    :func:`geodetic_to_ned` of a scalar costs ~20 µs of NumPy overhead; a drone converts
    every GPS fix (10 Hz and more), so this class precomputes the reference's ECEF
    position and rotation and converts with the same formulas (pymap3d's
    ``geodetic2ecef`` and ``uvw2enu``, WGS84) in plain float arithmetic: the results
    agree with :func:`geodetic_to_ned` to rounding (well below a micrometre within 50 km).
    """

    __slots__ = ("_c", "_ecef0", "_s", "reference")

    def __init__(self, reference: Reference) -> None:
        self.reference = reference
        lat0 = math.radians(reference.lat_deg)
        lon0 = math.radians(reference.lon_deg)
        self._ecef0 = _ecef(lat0, lon0, reference.alt_m)
        self._s = (math.sin(lat0), math.sin(lon0))
        self._c = (math.cos(lat0), math.cos(lon0))

    def to_ned(self, lat_deg: float, lon_deg: float, alt_m: float) -> tuple[float, float, float]:
        """(north, east, down) m of one geodetic point (deg, deg, m above the ellipsoid)."""
        x, y, z = _ecef(math.radians(lat_deg), math.radians(lon_deg), alt_m)
        x0, y0, z0 = self._ecef0
        u, v, w = x - x0, y - y0, z - z0
        slat, slon = self._s
        clat, clon = self._c
        t = clon * u + slon * v
        east = -slon * u + clon * v
        up = clat * t + slat * w
        north = -slat * t + clat * w
        return north, east, -up


def _ecef(lat: float, lon: float, alt: float) -> tuple[float, float, float]:
    """WGS84 geodetic (rad, rad, m) -> ECEF (m), as pymap3d's ``geodetic2ecef``."""
    a, b = WGS84_A_M, WGS84_B_M
    clat, slat = math.cos(lat), math.sin(lat)
    n = a**2 / math.hypot(a * clat, b * slat)
    return (
        (n + alt) * clat * math.cos(lon),
        (n + alt) * clat * math.sin(lon),
        (n * (b / a) ** 2 + alt) * slat,
    )


def ned_to_geodetic(
    ned: ArrayLike, ref: Reference
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """NED points (..., 3) in metres relative to ``ref`` → (lat_deg, lon_deg, alt_m) arrays."""
    p = np.asarray(ned, dtype=np.float64)
    if p.shape[-1:] != (3,):
        raise ValueError(f"ned must have shape (..., 3), got {p.shape}")
    lat, lon, alt = pymap3d.ned2geodetic(
        p[..., 0], p[..., 1], p[..., 2], ref.lat_deg, ref.lon_deg, ref.alt_m
    )
    return (
        np.asarray(lat, dtype=np.float64),
        np.asarray(lon, dtype=np.float64),
        np.asarray(alt, dtype=np.float64),
    )


def haversine_m(
    lat1_deg: ArrayLike, lon1_deg: ArrayLike, lat2_deg: ArrayLike, lon2_deg: ArrayLike
) -> NDArray[np.float64]:
    """Great-circle distance (m) on the mean-radius sphere between two geodetic points."""
    p1, l1, p2, l2 = (
        np.radians(np.asarray(v, dtype=np.float64))
        for v in (lat1_deg, lon1_deg, lat2_deg, lon2_deg)
    )
    h = np.sin((p2 - p1) / 2) ** 2 + np.cos(p1) * np.cos(p2) * np.sin((l2 - l1) / 2) ** 2
    out: NDArray[np.float64] = 2.0 * EARTH_RADIUS_M * np.arcsin(np.sqrt(np.clip(h, 0.0, 1.0)))
    return out
