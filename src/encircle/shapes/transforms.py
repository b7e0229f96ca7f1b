"""Pose of a shape: scale, planar rotation and 3D tilt by a unit quaternion (eq. 4-6).

Frames: local NED around the reference point C (x north, y east, z down).  The planar
shape lies in the horizontal plane through C; the unit direction of bearing β is
u(β) = (cos β, sin β, 0) — eq. (4)'s pure quaternion v_1.  The tilt is the rotation of
angle α about the unit axis k (NED, right-hand rule), q = (cos α/2, sin α/2·k) (eq. 5),
applied by the sandwich q·v·q* which expands to

    v' = 2 (k_s·v) k_s + (a² − k_s·k_s) v + 2a (k_s × v),   a = cos α/2, k_s = sin α/2·k.

The paper's eq. (6) prints ``… + a_2² − (v_2·v_2) * v_1 …``, which as typeset adds the
scalar a_2² to a vector; the grouping (a_2² − v_2·v_2)·v_1 above is the correct rotation
(it is what the tests check against scipy's Rotation).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from encircle.errors import ShapeError


@dataclass(frozen=True)
class Pose:
    """Where and how large the shape is drawn around C.

    scale : float > 0 — multiplies the signature (unit-scale signature → metres).
    rotation_rad : float — planar rotation about C's vertical, from north towards east.
    tilt_axis : (3,) NED axis of the 3D tilt (normalised internally; must be non-zero).
    tilt_angle_rad : float — tilt angle about that axis (right-hand rule).
    """

    scale: float = 1.0
    rotation_rad: float = 0.0
    tilt_axis: tuple[float, float, float] = (1.0, 0.0, 0.0)
    tilt_angle_rad: float = 0.0

    def __post_init__(self) -> None:
        try:
            scale = float(self.scale)
            rot = float(self.rotation_rad)
            ang = float(self.tilt_angle_rad)
            axis = tuple(float(v) for v in self.tilt_axis)
        except (TypeError, ValueError):
            raise ShapeError("pose values must be numbers") from None
        if not (math.isfinite(scale) and scale > 0):
            raise ShapeError(f"scale must be a finite number > 0, got {self.scale!r}")
        if not (math.isfinite(rot) and math.isfinite(ang)):
            raise ShapeError("rotation and tilt angle must be finite")
        if len(axis) != 3 or not all(math.isfinite(v) for v in axis):
            raise ShapeError(f"tilt axis must be 3 finite numbers, got {self.tilt_axis!r}")
        if math.hypot(*axis) < 1e-12:
            raise ShapeError("tilt axis must be non-zero (it is normalised), got (0, 0, 0)")
        object.__setattr__(self, "scale", scale)
        object.__setattr__(self, "rotation_rad", rot)
        object.__setattr__(self, "tilt_axis", (axis[0], axis[1], axis[2]))
        object.__setattr__(self, "tilt_angle_rad", ang)

    @property
    def quaternion(self) -> NDArray[np.float64]:
        """Tilt quaternion (w, x, y, z) of eq. (5), unit norm, shape (4,)."""
        return axis_angle_quaternion(self.tilt_axis, self.tilt_angle_rad)

    @property
    def tilt_matrix(self) -> NDArray[np.float64]:
        """3×3 rotation matrix of the tilt (NED)."""
        return quaternion_matrix(self.quaternion)

    @property
    def normal_ned(self) -> NDArray[np.float64]:
        """Unit normal of the tilted shape plane: the tilted vertical R·(0, 0, 1), (3,)."""
        return self.tilt_matrix[:, 2].copy()

    def compose(self, other: Pose) -> Pose:
        """Pose equal to ``self`` followed by ``other``.

        Planar parts compose in the shape's plane (scales multiply, rotations add); tilts
        compose as rotations, R = R_other·R_self (quaternion product other·self, converted
        back to one axis-angle pair).
        """
        q = quaternion_multiply(other.quaternion, self.quaternion)
        axis, angle = quaternion_axis_angle(q)
        return Pose(
            scale=self.scale * other.scale,
            rotation_rad=self.rotation_rad + other.rotation_rad,
            tilt_axis=axis,
            tilt_angle_rad=angle,
        )

    def inverse(self) -> Pose:
        """The pose that undoes this one (1/scale, −rotation, −tilt about the same axis)."""
        return Pose(1.0 / self.scale, -self.rotation_rad, self.tilt_axis, -self.tilt_angle_rad)


def axis_angle_quaternion(axis: ArrayLike, angle_rad: float) -> NDArray[np.float64]:
    """Unit quaternion (w, x, y, z) for a rotation of ``angle_rad`` about ``axis`` (3,)."""
    k = np.asarray(axis, dtype=np.float64).reshape(3)
    norm = float(np.linalg.norm(k))
    if not norm > 1e-12 or not math.isfinite(norm):
        raise ShapeError("tilt axis must be non-zero and finite")
    k = k / norm
    h = 0.5 * float(angle_rad)
    return np.array([math.cos(h), *(math.sin(h) * k)], dtype=np.float64)


def quaternion_multiply(p: ArrayLike, q: ArrayLike) -> NDArray[np.float64]:
    """Hamilton product p·q of quaternions (w, x, y, z), shape (4,)."""
    a1, v1 = float(np.asarray(p)[0]), np.asarray(p, dtype=np.float64)[1:]
    a2, v2 = float(np.asarray(q)[0]), np.asarray(q, dtype=np.float64)[1:]
    w = a1 * a2 - float(v1 @ v2)
    v = a1 * v2 + a2 * v1 + np.cross(v1, v2)
    return np.array([w, *v], dtype=np.float64)


def quaternion_axis_angle(q: ArrayLike) -> tuple[tuple[float, float, float], float]:
    """Axis (unit, 3) and angle (rad, in [0, 2π)) of unit quaternion q; identity → x axis."""
    qa = np.asarray(q, dtype=np.float64).reshape(4)
    qa = qa / np.linalg.norm(qa)
    s = float(np.linalg.norm(qa[1:]))
    if s < 1e-15:
        return (1.0, 0.0, 0.0), 0.0
    angle = 2.0 * math.atan2(s, float(qa[0]))
    k = qa[1:] / s
    return (float(k[0]), float(k[1]), float(k[2])), angle


def rotate_vectors(q: ArrayLike, v: ArrayLike) -> NDArray[np.float64]:
    """Rotate vectors v (..., 3) by unit quaternion q (w, x, y, z): the sandwich q v q*.

    v' = 2 (k·v) k + (a² − k·k) v + 2a (k × v) — eq. (6) with its grouping corrected.
    """
    qa = np.asarray(q, dtype=np.float64).reshape(4)
    a, k = qa[0], qa[1:]
    vv = np.asarray(v, dtype=np.float64)
    kv = vv @ k
    out: NDArray[np.float64] = (
        2.0 * kv[..., None] * k + (a * a - k @ k) * vv + 2.0 * a * np.cross(k, vv)
    )
    return out


def quaternion_matrix(q: ArrayLike) -> NDArray[np.float64]:
    """3×3 rotation matrix of unit quaternion q (w, x, y, z); columns are rotated axes."""
    return rotate_vectors(q, np.eye(3)).T


def bearing_directions(beta: ArrayLike) -> NDArray[np.float64]:
    """Planar unit directions u(β) = (cos β, sin β, 0) in NED, shape (M, 3) for beta (M,)."""
    b = np.asarray(beta, dtype=np.float64).reshape(-1)
    return np.stack([np.cos(b), np.sin(b), np.zeros_like(b)], axis=-1)


def altitude_angle(points_ned: ArrayLike) -> NDArray[np.float64]:
    """Altitude angle γ (rad, positive above C's horizontal) of points (M, 3) NED → (M,)."""
    p = np.asarray(points_ned, dtype=np.float64).reshape(-1, 3)
    out: NDArray[np.float64] = np.arctan2(-p[:, 2], np.hypot(p[:, 0], p[:, 1]))
    return out
