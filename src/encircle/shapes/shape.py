"""The posed shape: harmonics + pose + synthesis method → d(β), target points M(β)."""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from functools import cached_property

import numpy as np
from numpy.typing import ArrayLike, NDArray

from encircle.errors import ShapeError
from encircle.shapes import signatures
from encircle.shapes.curve import PosedCurve, ShapeKind
from encircle.shapes.fourier import METHODS, Harmonics, analyze, lanczos, lowest, synthesize
from encircle.shapes.transforms import (
    Pose,
    altitude_angle,
    bearing_directions,
    rotate_vectors,
)

#: The paper's setup (§5.1): 1000 samples, 250 harmonics, scale 20.
PAPER_SAMPLES = 1000
PAPER_HARMONICS = 250
PAPER_SCALE = 20.0


@dataclass(frozen=True)
class Shape(PosedCurve):
    """A planar shape around the reference point C, posed in 3D (the polar kind).

    harmonics : unit-scale harmonics of the signature (as analysed; pose not applied).
    pose : scale, planar rotation, tilt.
    method : "exact" (real Fourier series, default) or "paper" (eq. 3 literally).

    Besides the bearing interface (``distance``, ``points_ned``) it offers the posed-curve
    interface shared with the elliptic kind (:class:`encircle.shapes.curve.PosedCurve`:
    ``length_m``, ``arc_points_ned``, ``curve_points_ned``), with curve parameter τ the
    unit-scale bearing: p(τ) = d₀(τ)·(cos τ, sin τ).
    """

    harmonics: Harmonics
    pose: Pose = field(default_factory=Pose)
    method: str = "exact"

    def __post_init__(self) -> None:
        if not isinstance(self.harmonics, Harmonics):
            raise ShapeError("Shape.harmonics must be a Harmonics instance")
        if not isinstance(self.pose, Pose):
            raise ShapeError("Shape.pose must be a Pose instance")
        if self.method not in METHODS:
            raise ShapeError(f"unknown method {self.method!r}; use one of {', '.join(METHODS)}")

    @cached_property
    def posed_harmonics(self) -> Harmonics:
        """Harmonics with scale and planar rotation applied (|a_n|·s, φ_n − n·θ).

        Computed once per Shape (Shape is immutable), so repeated ``points_ned`` calls in a
        control loop cost only the synthesis.
        """
        return self.harmonics.scaled(self.pose.scale).rotated(self.pose.rotation_rad)

    def distance(self, beta: ArrayLike) -> NDArray[np.float64]:
        """Planar distance d(β) in metres at bearings beta (M,) rad → (M,).

        Scale and planar rotation applied: d(β) = s·d₀(β − θ).  After the tilt it is still
        |CM| (the tilt is a rotation about C).
        """
        return synthesize(self.posed_harmonics, beta, self.method)

    def points_ned(self, beta: ArrayLike) -> NDArray[np.float64]:
        """Target points M(β) (M, 3) in metres, NED, relative to C, after the 3D tilt.

        M(β) = d(β) · R_tilt · (cos β, sin β, 0).
        """
        b = np.asarray(beta, dtype=np.float64).reshape(-1)
        d = self.distance(b)
        u = bearing_directions(b)
        if self.pose.tilt_angle_rad != 0.0:
            u = rotate_vectors(self.pose.quaternion, u)
        out: NDArray[np.float64] = d[:, None] * u
        return out

    def gamma(self, beta: ArrayLike) -> NDArray[np.float64]:
        """Altitude angle γ(β) (rad, positive up) of M(β) seen from C, (M,)."""
        return altitude_angle(self.points_ned(beta))

    @property
    def kind(self) -> ShapeKind:
        """Always :attr:`ShapeKind.POLAR`."""
        return ShapeKind.POLAR

    @property
    def max_harmonic(self) -> int:
        """Highest kept harmonic number."""
        return int(self.harmonics.index.max())

    def unit_points(self, tau: ArrayLike) -> NDArray[np.float64]:
        """Unit-scale planar curve d₀(τ)·(cos τ, sin τ) (M, 2), τ (M,) the unit bearing."""
        t = np.asarray(tau, dtype=np.float64).reshape(-1)
        d = synthesize(self.harmonics, t, self.method)
        out: NDArray[np.float64] = np.stack([d * np.cos(t), d * np.sin(t)], axis=-1)
        return out

    def _start_parameter(self) -> float:
        # the posed curve at τ has bearing τ + θ: bearing 0 is τ = -θ (one crossing)
        return float(np.mod(-self.pose.rotation_rad, 2.0 * math.pi))

    def with_pose(self, pose: Pose) -> Shape:
        """The same harmonics and method under another pose (no new DFT)."""
        return Shape(self.harmonics, pose, self.method)

    def with_method(self, method: str) -> Shape:
        """The same shape synthesised with another method."""
        return Shape(self.harmonics, self.pose, method)


def slot_bearings(fleet_size: int) -> NDArray[np.float64]:
    """Evenly spaced bearings β_k = 2πk/N (rad), k = 0..N-1, shape (N,)."""
    n = int(fleet_size)
    if n < 1:
        raise ShapeError(f"fleet size must be >= 1, got {fleet_size!r}")
    return 2.0 * math.pi * np.arange(n, dtype=np.float64) / n


def from_samples(
    distance: ArrayLike,
    *,
    harmonics: int | None = None,
    pose: Pose | None = None,
    method: str = "exact",
    smooth: bool = False,
) -> Shape:
    """Shape from N uniform samples d(2πt/N) (unit scale), keeping the lowest harmonics.

    ``harmonics`` defaults to min(250, N/2); more than N/2 raises ShapeError (eq. 2).
    ``smooth`` applies Lanczos σ factors.
    """
    full = analyze(distance)
    n_samples = full.sample_count
    count = min(PAPER_HARMONICS, n_samples // 2) if harmonics is None else int(harmonics)
    h = lowest(full, count)
    if smooth:
        h = lanczos(h)
    return Shape(h, pose or Pose(), method)


def builtin(
    name: str,
    params: Mapping[str, float] | None = None,
    *,
    samples: int = PAPER_SAMPLES,
    harmonics: int | None = None,
    pose: Pose | None = None,
    method: str = "exact",
    smooth: bool = False,
) -> Shape:
    """A built-in signature (see :mod:`encircle.shapes.signatures`) as a Shape.

    Samples the unit-scale signature on ``samples`` uniform bearings and keeps the
    ``harmonics`` lowest harmonics (default min(250, samples/2)).  Example:
    ``builtin("pear", pose=Pose(scale=20.0))``.
    """
    _, d = signatures.sample(name, params, samples)
    return from_samples(d, harmonics=harmonics, pose=pose, method=method, smooth=smooth)
