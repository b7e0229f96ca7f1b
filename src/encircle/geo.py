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
