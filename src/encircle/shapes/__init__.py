"""Planar shapes by Fourier descriptors (pure maths, no I/O): two kinds, one curve.

Public API::

    from encircle.shapes import Harmonics, Pose, Shape, slot_bearings, builtin
    shape = builtin("pear", pose=Pose(scale=20.0))       # 1000 samples, 250 harmonics
    d = shape.distance(beta)                              # (M,) m
    m_ned = shape.points_ned(slot_bearings(12))           # (12, 3) m, NED relative to C
    arc = shape.arc_points_ned(np.arange(12) / 12)        # (12, 3) m, equal arc spacing

Polar shapes (:class:`Shape`, a signature d(β)) and elliptic ones
(:class:`~encircle.shapes.elliptic.EllipticShape`, any closed contour) share the pose and
the posed-curve interface of :mod:`encircle.shapes.curve`; :data:`AnyShape` is either.
"""

from __future__ import annotations

from encircle.shapes.curve import PosedCurve, ShapeKind, Spacing
from encircle.shapes.design import Design, design_shape
from encircle.shapes.elliptic import EllipticDesign, EllipticHarmonics, EllipticShape
from encircle.shapes.fourier import (
    METHODS,
    Harmonics,
    analyze,
    lanczos,
    lowest,
    nyquist_limit,
    synthesize,
)
from encircle.shapes.metrics import RetrievalError, retrieval_error
from encircle.shapes.polygon import LocalPolygon, parse_polygon, polygon_signature
from encircle.shapes.pruning import prune_count, prune_error, prune_threshold
from encircle.shapes.samples import SampledSignature, from_builtin, from_points, parse_samples_csv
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

#: A shape of either kind.
AnyShape = Shape | EllipticShape

__all__ = [
    "BUILTIN_NAMES",
    "METHODS",
    "PAPER_HARMONICS",
    "PAPER_SAMPLES",
    "PAPER_SCALE",
    "AnyShape",
    "Design",
    "EllipticDesign",
    "EllipticHarmonics",
    "EllipticShape",
    "Harmonics",
    "LocalPolygon",
    "Pose",
    "PosedCurve",
    "RetrievalError",
    "SampledSignature",
    "Shape",
    "ShapeKind",
    "Spacing",
    "altitude_angle",
    "analyze",
    "axis_angle_quaternion",
    "builtin",
    "canonical_name",
    "design_shape",
    "from_builtin",
    "from_points",
    "from_samples",
    "lanczos",
    "lowest",
    "nyquist_limit",
    "parse_polygon",
    "parse_samples_csv",
    "polygon_signature",
    "prune_count",
    "prune_error",
    "prune_threshold",
    "quaternion_matrix",
    "resolve_params",
    "retrieval_error",
    "rotate_vectors",
    "slot_bearings",
    "synthesize",
]
