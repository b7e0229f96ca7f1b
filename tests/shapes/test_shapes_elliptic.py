"""Elliptic Fourier descriptors: exactness, invariances, robustness, pruning, posed curve."""

from __future__ import annotations

import math
import re

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from encircle.errors import ShapeError
from encircle.shapes import Pose, builtin
from encircle.shapes.elliptic import (
    EllipticHarmonics,
    EllipticShape,
    analyze_contour,
    design_elliptic,
    prepare_contour,
)
from encircle.shapes.geometry import distance_to_polyline, mean_radius

FINGERS = np.array(
    [
        (-40, -45),
        (-42, -15),
        (-41, 15),
        (-38, 45),
        (-10, 48),
        (20, 47),
        (45, 46),
        (68, 40),
        (72, 28),
        (66, 17),
        (45, 14),
        (25, 10),
        (18, 0),
        (25, -10),
        (45, -13),
        (66, -17),
        (72, -28),
        (66, -40),
        (45, -46),
        (20, -48),
        (-10, -48),
    ],
    dtype=float,
)


def random_polygon(seed: int, count: int) -> np.ndarray:
    """A simple polygon: random radii at sorted random bearings (star-shaped from 0)."""
    rng = np.random.default_rng(seed)
    beta = np.sort(rng.uniform(0.0, 2 * math.pi, count))
    r = rng.uniform(0.5, 2.0, count)
    return np.stack([r * np.cos(beta), r * np.sin(beta)], axis=-1)


def test_coefficients_are_the_fourier_series_of_the_polyline() -> None:
    # independent check: FFT of the arc-length parameterised polyline sampled densely
    p = prepare_contour(random_polygon(3, 9))
    h = analyze_contour(p, 6)
    q = np.vstack([p, p[:1]])
    s = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(q, axis=0).T))])
    m = 1 << 18
    u = s[-1] * np.arange(m) / m
    z = np.fft.fft(np.interp(u, s, q[:, 0])) / m
    w = np.fft.fft(np.interp(u, s, q[:, 1])) / m
    for n in range(1, 6):
        # x(τ) = a cos nτ + b sin nτ  <=>  FFT_n = (a - i b) / 2
        assert abs(2 * z[n].real - h.coefficients[n, 0]) < 1e-6
        assert abs(-2 * z[n].imag - h.coefficients[n, 1]) < 1e-6
        assert abs(2 * w[n].real - h.coefficients[n, 2]) < 1e-6
        assert abs(-2 * w[n].imag - h.coefficients[n, 3]) < 1e-6
    assert abs(z[0].real - h.coefficients[0, 0]) < 1e-9
    assert abs(w[0].real - h.coefficients[0, 2]) < 1e-9


def test_same_coefficients_as_pyefd() -> None:
    pyefd = pytest.importorskip("pyefd")
    pts = prepare_contour(random_polygon(5, 40))
    h = analyze_contour(pts, 21)
    theirs = pyefd.elliptic_fourier_descriptors(pts, order=20)
    a0, c0 = pyefd.calculate_dc_coefficients(pts)
    assert np.allclose(h.coefficients[1:], theirs, atol=1e-12)
    assert np.allclose(h.coefficients[0], [a0, 0.0, c0, 0.0], atol=1e-12)


@settings(max_examples=25, deadline=None)
@given(
    seed=st.integers(0, 10_000),
    count=st.integers(4, 40),
    shift=st.integers(0, 1000),
    reverse=st.booleans(),
    weight=st.sampled_from([0.0, 0.1, 0.8]),
)
def test_start_point_and_orientation_do_not_matter(
    seed: int, count: int, shift: int, reverse: bool, weight: float
) -> None:
    p = random_polygon(seed, count)
    q = np.roll(p, shift % count, axis=0)
    if reverse:
        q = q[::-1]
    a = analyze_contour(p, 12, corner_weight=weight)
    b = analyze_contour(q, 12, corner_weight=weight)
    scale = float(np.abs(a.coefficients).max())
    assert np.allclose(a.coefficients, b.coefficients, rtol=0.0, atol=1e-12 * scale)


@settings(max_examples=20, deadline=None)
@given(shift=st.integers(0, 20), reverse=st.booleans())
def test_non_star_shaped_invariances(shift: int, reverse: bool) -> None:
    q = np.roll(FINGERS, shift, axis=0)
    if reverse:
        q = q[::-1]
    a = analyze_contour(FINGERS, 30, corner_weight=0.2)
    b = analyze_contour(q, 30, corner_weight=0.2)
    assert np.allclose(a.coefficients, b.coefficients, rtol=0.0, atol=1e-9)


@settings(max_examples=25, deadline=None)
@given(
    seed=st.integers(0, 10_000),
    repeats=st.lists(st.integers(0, 11), min_size=1, max_size=8),
    close=st.booleans(),
)
def test_repeated_points_give_no_nan(seed: int, repeats: list[int], close: bool) -> None:
    p = random_polygon(seed, 12)
    idx = np.sort(np.concatenate([np.arange(12), np.asarray(repeats)]))
    q = p[idx]
    if close:
        q = np.vstack([q, q[:1], q[:1]])
    a = analyze_contour(p, 10, corner_weight=0.1)
    b = analyze_contour(q, 10, corner_weight=0.1)
    assert np.all(np.isfinite(b.coefficients))
    assert np.allclose(a.coefficients, b.coefficients, rtol=0.0, atol=1e-12)


@settings(max_examples=15, deadline=None)
@given(seed=st.integers(0, 10_000), order=st.integers(2, 9), count=st.integers(40, 400))
def test_band_limited_contour_is_exact(seed: int, order: int, count: int) -> None:
    # x(t), y(t) trigonometric polynomials of degree < order, sampled at uniform t: the
    # "samples" parameter reproduces the curve exactly, at and between the samples
    rng = np.random.default_rng(seed)
    coef = np.zeros((order, 4))
    coef[0] = rng.uniform(-1.0, 1.0, 4) * (1.0, 0.0, 1.0, 0.0)
    coef[1] = (1.0, 0.0, 0.0, 1.0)  # a unit circle, positively oriented
    coef[2:] = rng.uniform(-0.05, 0.05, (order - 2, 4))
    truth = EllipticHarmonics(np.arange(order), coef)
    pts = truth.points(2 * math.pi * np.arange(count) / count)
    h = analyze_contour(pts[::-1], order + 3, parameter="samples")  # reversed input
    k = int(np.argmin(np.linalg.norm(pts - h.points([0.0]), axis=1)))
    tau = 2 * math.pi * (np.arange(5 * count) / (5 * count))
    assert np.allclose(h.points(tau), truth.points(tau + 2 * math.pi * k / count), atol=1e-12)
    assert np.allclose(h.coefficients[order:], 0.0, atol=1e-12)


def test_auto_picks_the_exact_parameter_for_uniform_samples() -> None:
    beta = 2 * math.pi * np.arange(400) / 400
    d = (5 + np.cos(3 * beta)) / 6  # the band-limited pear
    pts = np.stack([d * np.cos(beta), d * np.sin(beta)], axis=-1)
    fine = 2 * math.pi * np.arange(6400) / 6400
    df = (5 + np.cos(3 * fine)) / 6
    truth = np.stack([df * np.cos(fine), df * np.sin(fine)], axis=-1)
    design = design_elliptic(pts, harmonics=20, smooth=False, truth=truth)
    assert design.shape.harmonics.parameter == "samples"
    assert design.error.rel_mean < 1e-6  # the chord error of the 6400-point truth
    exact = EllipticShape(design.shape.harmonics)
    back = exact.planar_points(2 * math.pi * np.arange(400) / 400)
    assert distance_to_polyline(back, pts).max() < 1e-12


def test_errors_are_clear() -> None:
    with pytest.raises(ShapeError, match="at least 3 distinct"):
        analyze_contour([[0, 0], [1, 1], [1, 1], [0, 0]], 5)
    with pytest.raises(ShapeError, match="no area"):
        analyze_contour([[0, 0], [1, 1], [2, 2]], 5)
    with pytest.raises(ShapeError, match="finite"):
        analyze_contour([[0, 0], [1, np.nan], [2, 0]], 5)
    with pytest.raises(ShapeError, match="harmonics"):
        analyze_contour(FINGERS, 0)
    with pytest.raises(ShapeError, match="DC row"):
        EllipticHarmonics(np.array([0]), np.array([[1.0, 1.0, 0.0, 0.0]]))


def test_design_prunes_by_count_threshold_and_budget() -> None:
    full = design_elliptic(FINGERS, harmonics=60, corner_weight=0.2, smooth=False)
    assert len(full.shape.harmonics) == 60 and full.error.rel_mean < 0.01
    thr = design_elliptic(FINGERS, harmonics=60, threshold=0.5, corner_weight=0.2, smooth=False)
    assert 1 < len(thr.shape.harmonics) < 60
    assert np.all(thr.shape.harmonics.amplitude[thr.shape.harmonics.index > 0] >= 0.5)
    budget = design_elliptic(FINGERS, harmonics=60, max_error=0.01, corner_weight=0.2, smooth=False)
    assert len(budget.shape.harmonics) < 60
    # the budget bounds the mean pointwise error at the vertices; the boundary error is lower
    assert budget.error.rel_mean <= 0.01
    with pytest.raises(ShapeError, match="no harmonic subset"):
        design_elliptic(FINGERS, harmonics=3, max_error=1e-9, corner_weight=0.0, smooth=False)


def test_auto_choices_never_raise_the_error() -> None:
    auto = design_elliptic(FINGERS, harmonics=20)
    plain = design_elliptic(FINGERS, harmonics=20, corner_weight=0.0, smooth=False)
    assert auto.error.rel_mean <= plain.error.rel_mean
    worst = design_elliptic(FINGERS, harmonics=20, criterion="max")
    assert worst.error.rel_max <= plain.error.rel_max


def test_posed_elliptic_curve() -> None:
    h = analyze_contour(FINGERS, 80, corner_weight=0.02)
    flat = EllipticShape(h)
    pose = Pose(scale=2.0, rotation_rad=0.7, tilt_axis=(0.0, 1.0, 0.0), tilt_angle_rad=0.3)
    posed = flat.with_pose(pose)
    assert math.isclose(posed.length_m, 2.0 * flat.length_m, rel_tol=1e-6)
    # the start is on the ray from C towards north, in the shape's plane
    start = posed.flatten_ned(posed.arc_points_ned([0.0]))[0]
    assert start[0] > 0 and abs(start[1]) < 1e-9
    # targets lie in the tilted plane, on the reconstructed curve
    pts = posed.arc_points_ned(np.arange(17) / 17)
    assert np.allclose(pts @ pose.normal_ned, 0.0, atol=1e-9)
    dense = posed.planar_polyline(20000)
    assert distance_to_polyline(posed.flatten_ned(pts), dense).max() < 1e-3
    # equal arc spacing (measured on a dense independent sampling)
    frac = np.arange(17) / 17
    fine = posed.arc_parameters(np.linspace(0, 1, 170001))
    q = posed.planar_points(fine)
    s = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(q, axis=0).T))])
    at = s[np.round(frac * 170000).astype(int)]
    gaps = np.diff(np.concatenate([at, [s[-1]]]))
    assert np.ptp(gaps) / gaps.mean() < 1e-3  # the issue asks for 1 %
    # points_ned reads β as the arc phase 2π·f
    assert np.allclose(posed.points_ned(2 * math.pi * frac), pts)


def test_polar_shape_offers_the_same_curve_interface() -> None:
    circle = builtin("circle", pose=Pose(scale=10.0, rotation_rad=1.0))
    assert math.isclose(circle.length_m, 2 * math.pi * 10.0, rel_tol=1e-6)
    pear = builtin("pear", pose=Pose(scale=20.0, rotation_rad=0.4, tilt_angle_rad=0.2))
    # the curve starts at bearing 0 (slot 0 of the bearing spacing)
    assert np.allclose(pear.arc_points_ned([0.0]), pear.points_ned([0.0]), atol=1e-9)
    assert pear.curve_points_ned(64).shape == (64, 3)
    assert math.isclose(pear.length_m, pear.with_pose(Pose(scale=20.0)).length_m, rel_tol=1e-9)
    tangents = pear.arc_tangents_ned(np.arange(8) / 8)
    assert np.allclose(np.linalg.norm(tangents, axis=1), 1.0)


def test_mean_radius_of_a_circle() -> None:
    beta = 2 * math.pi * np.arange(2000) / 2000
    circle = np.stack([3 + 2 * np.cos(beta), -1 + 2 * np.sin(beta)], axis=-1)
    assert math.isclose(mean_radius(circle), 2.0, rel_tol=1e-5)


def test_elliptic_mission_round_trips_and_names_bad_fields() -> None:
    from encircle.errors import MissionError
    from encircle.geo import Reference
    from encircle.mission import Mission, dumps_mission, loads_mission

    shape = EllipticShape(
        analyze_contour(FINGERS, 12, corner_weight=0.1),
        Pose(scale=1.5, rotation_rad=0.2, tilt_axis=(0.0, 1.0, 0.0), tilt_angle_rad=0.1),
    )
    m = Mission(Reference(49.0, 1.0, 50.0), shape, {"kind": "polygon"})
    text = dumps_mission(m)
    back = loads_mission(text, "m.toml")
    assert back == m and dumps_mission(back) == text
    assert np.allclose(back.shape.arc_points_ned([0.3]), shape.arc_points_ned([0.3]))
    for old, new, field in (
        ('kind = "elliptic"', 'kind = "round"', "shape.kind"),
        ('kind = "elliptic"\n', "", "shape.kind"),
        (
            '[shape]\nkind = "elliptic"',
            '[shape]\nkind = "elliptic"\nmethod = "exact"',
            "shape.method",
        ),
        ('parameter = "arc"', 'parameter = "bearing"', "elliptic.parameter"),
        ("corner_weight = 0.1", "corner_weight = -1.0", "elliptic"),
    ):
        bad = text.replace(old, new, 1)
        assert bad != text
        with pytest.raises(MissionError, match=f"m.toml: field '{re.escape(field)}"):
            loads_mission(bad, "m.toml")
    with pytest.raises(MissionError, match="'elliptic'"):
        loads_mission(text.replace('kind = "elliptic"', 'kind = "polar"', 1), "m.toml")
