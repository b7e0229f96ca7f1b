"""Planar shapes by Fourier descriptors of a polar signature (pure maths, no I/O).

Public API::

    from encircle.shapes import Harmonics, Pose, Shape, slot_bearings, builtin
    shape = builtin("pear", pose=Pose(scale=20.0))       # 1000 samples, 250 harmonics
    d = shape.distance(beta)                              # (M,) m
    m_ned = shape.points_ned(slot_bearings(12))           # (12, 3) m, NED relative to C
"""

from __future__ import annotations

from encircle.shapes.fourier import (
    METHODS,
    Harmonics,
    analyze,
    lanczos,
    lowest,
    nyquist_limit,
    synthesize,
)
from encircle.shapes.shape import (
    PAPER_HARMONICS,
    PAPER_SAMPLES,
    PAPER_SCALE,
    Shape,
    builtin,
    from_samples,
    slot_bearings,
)
from encircle.shapes.signatures import BUILTIN_NAMES, canonical_name, resolve_params
from encircle.shapes.transforms import (
    Pose,
    altitude_angle,
    axis_angle_quaternion,
    quaternion_matrix,
    rotate_vectors,
)

__all__ = [
    "BUILTIN_NAMES",
    "METHODS",
    "PAPER_HARMONICS",
    "PAPER_SAMPLES",
    "PAPER_SCALE",
    "Harmonics",
    "Pose",
    "Shape",
    "altitude_angle",
    "analyze",
    "axis_angle_quaternion",
    "builtin",
    "canonical_name",
    "from_samples",
    "lanczos",
    "lowest",
    "nyquist_limit",
    "quaternion_matrix",
    "resolve_params",
    "rotate_vectors",
    "slot_bearings",
    "synthesize",
]
