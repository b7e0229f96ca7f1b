"""encircle — decentralized drone fleets that surround any planar shape.

Implements and extends "Decentralized Coordination of a Multi-UAV System for Spatial
Planar Shape Formations" (Sensors 2023, 23, 9553): shapes as Fourier descriptors of a
polar signature around a reference point, anonymous allocation of evenly spaced bearing
angles by broadcast, a cascade position/velocity controller with collision avoidance, a
multi-drone simulator and a MAVLink runtime.

Conventions used throughout the package: SI units inside (metres, seconds, radians);
degrees only at the user edge, in names ending ``_deg``.  Local frames are named in
variables (``_ned``, ``_enu``); geodetic positions are ``lat``/``lon`` in degrees and
``alt`` in metres above the WGS84 ellipsoid.  Bearings ``beta`` are measured from north
towards east.
"""

from encircle.errors import EncircleError, MissionError, ProtocolError, ScenarioError, ShapeError

__version__ = "0.1.0"

__all__ = [
    "EncircleError",
    "MissionError",
    "ProtocolError",
    "ScenarioError",
    "ShapeError",
    "__version__",
]
