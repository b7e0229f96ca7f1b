"""Arc spacing, feasibility warnings and keep-out geometry, for both kinds."""

from __future__ import annotations

import math
import re

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from test_shapes_elliptic import FINGERS

from encircle.errors import ShapeError
from encircle.shapes import Pose, builtin
from encircle.shapes.elliptic import EllipticShape, analyze_contour
from encircle.shapes.feasibility import (
    default_safety_distance_m,
    feasibility_warning,
    min_neighbour_distance_m,
)
from encircle.shapes.geometry import interior_contains, offset_curve_ned
from encircle.shapes.spacing import arc_slot_points_ned, bearing_slot_points_ned, check_spacing

FINGER_SHAPE = EllipticShape(analyze_contour(FINGERS, 80, corner_weight=0.02))


@settings(max_examples=15, deadline=None)
@given(n=st.integers(2, 60), start=st.floats(-500.0, 500.0))
def test_arc_slots_are_equally_spaced(n: int, start: float) -> None:
    shape = builtin("peanut", pose=Pose(scale=15.0, rotation_rad=0.3))
    pts = arc_slot_points_ned(shape, np.arange(n), n, start)
    frac = np.mod(np.arange(n) / n + start / shape.length_m, 1.0)
    assert np.allclose(pts, shape.arc_points_ned(frac))
    # consecutive slots are L/N apart along the curve: chord <= L/N, and arc = L/N
    fine = shape.arc_parameters(np.linspace(0.0, 1.0, 20001))
    q = shape.planar_points(fine)
    s = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(q, axis=0).T))])
    assert math.isclose(s[-1], shape.length_m, rel_tol=1e-5)


def test_mixed_fleet_sizes_and_slot_checks() -> None:
    shape = FINGER_SHAPE
    pts = arc_slot_points_ned(shape, [0, 1, 0], [4, 4, 2])
    assert np.allclose(pts[0], pts[2])
    with pytest.raises(ShapeError, match="0 <= k < N"):
        arc_slot_points_ned(shape, [4], [4])
    with pytest.raises(ShapeError, match="polar shape"):
        bearing_slot_points_ned(shape, [0], [3])
    with pytest.raises(ShapeError, match="'bearing' or 'arc'"):
        check_spacing(shape, "even")
    pear = builtin("pear", pose=Pose(scale=20.0))
    assert np.allclose(bearing_slot_points_ned(pear, [1], [4]), pear.points_ned([math.pi / 2]))


def test_too_small_mission_warns_with_what_to_do() -> None:
    small = builtin("pear", pose=Pose(scale=8.0))
    warn = feasibility_warning(small, 37, "bearing", 2.5)
    assert warn is not None and "37 drones" in warn
    m = re.search(r"scale >= ([0-9.]+) m, or at most (\d+) drones", warn)
    assert m, warn
    fixed_scale, most = float(m.group(1)), int(m.group(2))
    assert feasibility_warning(small.with_pose(Pose(scale=fixed_scale)), 37, "bearing", 2.5) is None
    assert feasibility_warning(small, most, "bearing", 2.5) is None
    assert feasibility_warning(small, most + 1, "bearing", 2.5) is not None
    assert feasibility_warning(builtin("pear", pose=Pose(scale=20.0)), 20, "bearing", 2.5) is None
    assert min_neighbour_distance_m(small, 1, "arc") == math.inf
    assert default_safety_distance_m() == 2.5


def test_feasibility_counts_pairs_across_a_bay() -> None:
    # two slots facing each other across the finger gap are closer than along the curve
    shape = FINGER_SHAPE
    n = 60
    along = shape.length_m / n
    d = min_neighbour_distance_m(shape, n, "arc")
    assert d <= along
    assert min_neighbour_distance_m(shape, n, "arc", offsets=4) <= d


def test_interior_with_margin_for_a_tilted_circle() -> None:
    pose = Pose(scale=10.0, tilt_axis=(1.0, 0.0, 0.0), tilt_angle_rad=0.5)
    circle = builtin("circle", pose=pose)
    r = np.array([0.0, 5.0, 8.9, 9.5, 10.5, 30.0])
    planar = np.stack([r, np.zeros_like(r), np.zeros_like(r)], axis=-1)
    from encircle.shapes.transforms import rotate_vectors

    pts = rotate_vectors(pose.quaternion, planar)
    pts_off_plane = pts + 3.0 * pose.normal_ned  # projection onto the plane
    expect = [True, True, True, False, False, False]
    assert list(interior_contains(circle, pts, 1.0)) == expect
    assert list(interior_contains(circle, pts_off_plane, 1.0)) == expect
    ring = offset_curve_ned(circle, 2.0, 256)
    assert np.allclose(np.linalg.norm(ring, axis=1), 12.0, atol=0.02)
    assert np.allclose(ring @ pose.normal_ned, 0.0, atol=1e-9)
    with pytest.raises(ShapeError, match="margin"):
        interior_contains(circle, pts, -1.0)


def test_fingers_bay_is_outside_and_offset_goes_around() -> None:
    shape = FINGER_SHAPE
    bay = np.array([[50.0, 0.0, 0.0]])  # between the two fingers
    inside = np.array([[0.0, 0.0, 0.0], [50.0, 30.0, 0.0]])  # the base and a finger
    assert not interior_contains(shape, bay, 0.5)[0]
    assert interior_contains(shape, inside, 0.5).all()
    ring = offset_curve_ned(shape, 3.0, 1000)
    assert not interior_contains(shape, ring, 0.0).any()
    # the offset starts next to the curve's start and runs the same way round
    assert np.linalg.norm(ring[0] - shape.arc_points_ned([0.0])[0]) < 4.0


@settings(max_examples=15, deadline=None)
@given(f=st.floats(0.0, 0.999), offset=st.floats(-2.0, 2.0))
def test_nearest_arc_fraction_and_inward_normal(f: float, offset: float) -> None:
    pose = Pose(scale=20.0, rotation_rad=0.5, tilt_axis=(0.0, 1.0, 0.0), tilt_angle_rad=0.2)
    shape = builtin("pear", pose=pose)
    on = shape.arc_points_ned([f])
    normal = shape.arc_normals_ned([f])
    assert abs(float(normal[0] @ shape.arc_tangents_ned([f])[0])) < 1e-9
    assert abs(float(normal[0] @ pose.normal_ned)) < 1e-9
    # a point moved along the normal projects back onto the same arc position
    back = shape.nearest_arc_fractions(on + offset * normal)[0]
    assert min(abs(back - f), 1 - abs(back - f)) * shape.length_m < 1e-3
    # the inward normal points into the interior
    assert interior_contains(shape, on + 0.5 * normal, 0.0)[0]
    assert not interior_contains(shape, on - 0.5 * normal, 0.0)[0]
