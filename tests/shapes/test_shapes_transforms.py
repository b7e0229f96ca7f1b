"""Pose: scale/rotation without a new DFT, quaternion tilt (eq. 4-6), target points."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from encircle.errors import ShapeError
from encircle.shapes import Pose, Shape, builtin, rotate_vectors, slot_bearings
from encircle.shapes.signatures import evaluate
from encircle.shapes.transforms import (
    axis_angle_quaternion,
    bearing_directions,
    quaternion_matrix,
)

angles = st.floats(-2 * math.pi, 2 * math.pi, allow_nan=False)
scales = st.floats(0.05, 50.0, allow_nan=False)
axes = st.tuples(*(st.floats(-1, 1, allow_nan=False) for _ in range(3))).filter(
    lambda a: math.hypot(*a) > 1e-3
)

STAR = builtin("star")
BETA = np.linspace(0, 2 * math.pi, 97, endpoint=False)


@given(axis=axes, angle=angles)
def test_quaternion_rotation_matches_scipy(axis: tuple[float, float, float], angle: float) -> None:
    k = np.asarray(axis) / np.linalg.norm(axis)
    ref = Rotation.from_rotvec(k * angle)
    v = np.random.default_rng(0).normal(size=(20, 3))
    q = axis_angle_quaternion(axis, angle)
    np.testing.assert_allclose(rotate_vectors(q, v), ref.apply(v), atol=1e-12)
    np.testing.assert_allclose(quaternion_matrix(q), ref.as_matrix(), atol=1e-12)


def test_eq6_as_printed_is_not_a_rotation() -> None:
    # the printed grouping "... + a2^2 - (v2.v2) v1 ..." adds a scalar; the corrected
    # grouping (a2^2 - v2.v2) v1 is the rotation
    q = axis_angle_quaternion((0.0, 1.0, 0.0), 0.7)
    a2, v2 = q[0], q[1:]
    v1 = np.array([1.0, 0.0, 0.0])
    printed = 2 * (v1 @ v2) * v2 + a2**2 - (v2 @ v2) * v1 + 2 * a2 * np.cross(v2, v1)
    assert not np.isclose(np.linalg.norm(printed), 1.0)
    np.testing.assert_allclose(np.linalg.norm(rotate_vectors(q, v1)), 1.0)


@given(scale=scales, rot=angles)
def test_scale_and_rotation_act_on_the_harmonics(scale: float, rot: float) -> None:
    posed = STAR.with_pose(Pose(scale=scale, rotation_rad=rot))
    # d'(β) = s·d(β − θ), no new DFT
    np.testing.assert_allclose(
        posed.distance(BETA), scale * STAR.distance(BETA - rot), rtol=1e-9, atol=1e-12
    )
    h = posed.posed_harmonics
    np.testing.assert_allclose(h.magnitude, scale * STAR.harmonics.magnitude, rtol=1e-12)


@given(s1=scales, r1=angles, s2=scales, r2=angles)
def test_planar_poses_compose_and_invert(s1: float, r1: float, s2: float, r2: float) -> None:
    p1, p2 = Pose(s1, r1), Pose(s2, r2)
    composed = STAR.with_pose(p1.compose(p2)).distance(BETA)
    stepwise = s2 * STAR.with_pose(p1).distance(BETA - r2)
    np.testing.assert_allclose(composed, stepwise, rtol=1e-9)
    back = STAR.with_pose(p1.compose(p1.inverse())).distance(BETA)
    np.testing.assert_allclose(back, STAR.distance(BETA), rtol=1e-9)


@given(axis=axes, angle=angles, scale=scales, rot=angles)
def test_tilted_targets_lie_on_the_tilted_plane(
    axis: tuple[float, float, float], angle: float, scale: float, rot: float
) -> None:
    pose = Pose(scale, rot, axis, angle)
    shape = STAR.with_pose(pose)
    beta = slot_bearings(17)
    pts = shape.points_ned(beta)
    normal = Rotation.from_rotvec(np.asarray(axis) / np.linalg.norm(axis) * angle).apply(
        [0.0, 0.0, 1.0]
    )
    np.testing.assert_allclose(pose.normal_ned, normal, atol=1e-12)
    # on the plane through C whose normal is the tilted vertical, at |CM| = d(β)
    np.testing.assert_allclose(pts @ normal, 0.0, atol=1e-9 * scale)
    np.testing.assert_allclose(np.linalg.norm(pts, axis=1), shape.distance(beta), rtol=1e-12)
    # the inverse tilt brings them back to the planar points
    flat = rotate_vectors(pose.inverse().quaternion, pts)
    np.testing.assert_allclose(flat[:, 2], 0.0, atol=1e-9 * scale)
    np.testing.assert_allclose(
        flat, shape.distance(beta)[:, None] * bearing_directions(beta), atol=1e-9 * scale
    )


@given(a1=axes, t1=angles, a2=axes, t2=angles)
def test_tilts_compose_as_rotations(
    a1: tuple[float, float, float], t1: float, a2: tuple[float, float, float], t2: float
) -> None:
    p1, p2 = Pose(tilt_axis=a1, tilt_angle_rad=t1), Pose(tilt_axis=a2, tilt_angle_rad=t2)
    np.testing.assert_allclose(
        p1.compose(p2).tilt_matrix, p2.tilt_matrix @ p1.tilt_matrix, atol=1e-10
    )


def test_gamma_and_planar_targets() -> None:
    shape = builtin("circle", {"radius": 1.0}, pose=Pose(scale=10.0))
    pts = shape.points_ned(slot_bearings(4))
    np.testing.assert_allclose(pts, [[10, 0, 0], [0, 10, 0], [-10, 0, 0], [0, -10, 0]], atol=1e-9)
    tilted = shape.with_pose(Pose(10.0, 0.0, (0.0, 1.0, 0.0), math.radians(30)))
    # rotating about east lifts the north point: γ = +30°, the south one −30°
    g = np.degrees(tilted.gamma(slot_bearings(4)))
    np.testing.assert_allclose(g, [30, 0, -30, 0], atol=1e-9)


def test_bad_pose_values() -> None:
    with pytest.raises(ShapeError, match="non-zero"):
        Pose(tilt_axis=(0.0, 0.0, 0.0))
    with pytest.raises(ShapeError, match="scale"):
        Pose(scale=0.0)
    with pytest.raises(ShapeError, match="scale"):
        Pose(scale=float("nan"))
    with pytest.raises(ShapeError, match="finite"):
        Pose(rotation_rad=float("inf"))
    with pytest.raises(ShapeError, match="fleet size"):
        slot_bearings(0)
    with pytest.raises(ShapeError, match="method"):
        Shape(STAR.harmonics, method="nope")


def test_slot_bearings_are_even() -> None:
    b = slot_bearings(7)
    np.testing.assert_allclose(np.diff(b), 2 * math.pi / 7)
    assert b[0] == 0.0


def test_shape_distance_matches_signature_for_smooth_shapes() -> None:
    for name in ("peanut", "ellipse", "cardioid", "circle"):
        s = builtin(name)
        d = evaluate(name, BETA)
        assert np.max(np.abs(s.distance(BETA) - d) / d) < 1e-3, name
