"""What a simulator run produced: the sampled log (:class:`Trajectory`) and the result."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from encircle.geo import Reference, ned_to_geodetic
from encircle.shapes import AnyShape

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]


@dataclass
class Trajectory:
    """The sampled log: one row per drone per sample (arrays of equal length R).

    ``time_s`` (R,), ``drone`` (R,) int ids, ``slot`` (R,) int (-1 when unallocated),
    ``fleet_size`` (R,) int (-1 unknown), ``position_ned`` (R, 3) m true, ``velocity_ned``
    (R, 3) m/s true, ``yaw_rad`` (R,), ``target_ned`` (R, 3) m (NaN when unallocated),
    ``nearest_m`` (R,) distance to the nearest other drone (inf alone).
    """

    time_s: FloatArray
    drone: IntArray
    slot: IntArray
    fleet_size: IntArray
    position_ned: FloatArray
    velocity_ned: FloatArray
    yaw_rad: FloatArray
    target_ned: FloatArray
    nearest_m: FloatArray

    def geodetic(self, reference: Reference) -> tuple[FloatArray, FloatArray, FloatArray]:
        """lat_deg, lon_deg, alt_m (R,) of the logged positions."""
        if len(self.time_s) == 0:
            empty = np.zeros(0)
            return empty, empty, empty
        lat, lon, alt = ned_to_geodetic(self.position_ned, reference)
        return np.asarray(lat), np.asarray(lon), np.asarray(alt)


@dataclass
class SimResult:
    """What a run produced: the summary, the log, the shape(s) and the event times."""

    summary: dict[str, Any]
    trajectory: Trajectory
    shape: AnyShape
    final_shape: AnyShape
    reference: Reference
    events: list[tuple[float, str]]
    obstacles: list[tuple[tuple[float, float, float], float]]
    min_separation_series: tuple[FloatArray, FloatArray] = field(
        default_factory=lambda: (np.zeros(0), np.zeros(0))
    )
    #: Where the last pose's reference point is, NED m relative to the original C.
    final_offset_ned: FloatArray = field(default_factory=lambda: np.zeros(3))
