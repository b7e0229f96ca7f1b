"""User data: CSV samples and polygons (local metres and GeoJSON), and their errors."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from encircle.errors import ShapeError
from encircle.geo import Reference, ned_to_geodetic
from encircle.shapes import design_shape, parse_polygon, parse_samples_csv, polygon_signature
from encircle.shapes.signatures import evaluate, resolve_params


def _csv(beta_deg: np.ndarray, d: np.ndarray, col: str = "beta_deg") -> str:
    rows = "".join(f"{float(b)!r},{float(x)!r}\n" for b, x in zip(beta_deg, d, strict=True))
    return f"{col},distance_m\n" + rows


@given(offset=st.floats(0, 359), n=st.integers(8, 90), seed=st.integers(0, 1000))
def test_uniform_csv_with_any_start_angle_is_exact(offset: float, n: int, seed: int) -> None:
    rng = np.random.default_rng(seed)
    beta = np.radians(offset) + 2 * math.pi * np.arange(n) / n
    perm = rng.permutation(n)  # any row order
    d = 3 + np.cos(beta) + 0.5 * np.sin(2 * beta)
    sig = parse_samples_csv(_csv(np.degrees(beta[perm]), d[perm]))
    assert not sig.resampled and sig.max_harmonics == n // 2
    des = design_shape(sig)
    assert des.error.rel_max < 1e-9
    probe = rng.uniform(0, 2 * math.pi, 50)
    expected = 3 + np.cos(probe) + 0.5 * np.sin(2 * probe)
    np.testing.assert_allclose(des.shape.distance(probe), expected, rtol=1e-9)


def test_non_uniform_csv_is_resampled_and_nyquist_uses_the_rows() -> None:
    beta = np.array([0, 5, 40, 90, 100, 170, 200, 260, 300, 330.0])
    d = 10 + np.cos(np.radians(beta))
    sig = parse_samples_csv(_csv(beta, d), count=720)
    assert sig.resampled and sig.sample_count == 720 and sig.max_harmonics == 5
    des = design_shape(sig)
    assert len(des.shape.harmonics) == 5
    assert des.error.rel_max < 0.01  # linear interpolation of a smooth signature
    with pytest.raises(ShapeError, match="10 samples allow at most 5"):
        design_shape(sig, harmonics=6)


def test_csv_in_radians() -> None:
    beta = 2 * math.pi * np.arange(12) / 12
    sig = parse_samples_csv(_csv(beta, np.full(12, 4.0), col="beta_rad"))
    np.testing.assert_allclose(sig.distance, 4.0)


@pytest.mark.parametrize(
    ("text", "match"),
    [
        ("angle,distance_m\n0,1\n", "exactly one of 'beta_deg' or 'beta_rad'"),
        ("beta_deg,beta_rad,distance_m\n0,0,1\n", "exactly one"),
        ("beta_deg,dist\n0,1\n", "no column 'distance_m'"),
        ("beta_deg,distance_m\n0,1\n90,abc\n180,1\n", "line 3, column 'distance_m': not a number"),
        ("beta_deg,distance_m\n0,1\nx,1\n180,1\n", "line 3, column 'beta_deg': not a number"),
        ("beta_deg,distance_m\n0,1\n90\n180,1\n", "line 3, column 'distance_m': missing"),
        ("beta_deg,distance_m\n0,1\n90,nan\n180,1\n", "not finite"),
        ("beta_deg,distance_m\n0,1\n90,0\n180,1\n", "must be > 0"),
        ("beta_deg,distance_m\n0,1\n90,-2\n180,1\n", "must be > 0"),
        ("beta_deg,distance_m\n0,1\n90,1\n", "at least 3 samples"),
        ("beta_deg,distance_m\n0,1\n90,1\n360,1\n", "duplicate angle 0 deg"),
        ("beta_deg,distance_m\n10,1\n90,1\n10,2\n", "duplicate angle 10 deg"),
        ("", "empty"),
    ],
)
def test_bad_csv(text: str, match: str) -> None:
    with pytest.raises(ShapeError, match=match) as info:
        parse_samples_csv(text, "plume.csv")
    assert "plume.csv" in str(info.value)


def test_convex_polygon_ray_casting_is_exact() -> None:
    # square of half-side 10 centred on C: d(β) = 10 / max(|cos β|, |sin β|)
    sig = polygon_signature([10, 10, -10, -10], [-10, 10, 10, -10], count=360)
    b = sig.sample_beta
    np.testing.assert_allclose(sig.distance, 10 / np.maximum(np.abs(np.cos(b)), np.abs(np.sin(b))))


def test_star_shaped_concave_polygon_is_accepted() -> None:
    # a 5-pointed star outline (concave) seen from its centre
    k = np.arange(10)
    r = np.where(k % 2 == 0, 10.0, 4.0)
    a = k * math.pi / 5
    sig = polygon_signature(r * np.cos(a), r * np.sin(a), count=500)
    assert sig.distance.min() >= 4.0 * math.cos(math.pi / 5) - 1e-9
    assert sig.distance.max() <= 10.0 + 1e-9


@pytest.mark.parametrize(
    ("north", "east", "match"),
    [
        # C outside the polygon
        ([20, 20, 10, 10], [-5, 5, 5, -5], "not star-shaped"),
        # an L shape whose inner corner hides part of the boundary from C
        ([-1, -1, 10, 10, 1, 1], [-1, 10, 10, 9, 9, -1], "not star-shaped"),
        # a pentagram drawn as a self-intersecting 5-gon
        (
            np.cos(np.arange(5) * 4 * math.pi / 5),
            np.sin(np.arange(5) * 4 * math.pi / 5),
            "winds 2 times",
        ),
        # C on a vertex
        ([0, 10, 10], [0, 0, 10], "not star-shaped"),
        ([1, 2], [1, 2], "at least 3 distinct vertices"),
        ([0, 1, 2], [0, 1, 2], "no area"),
    ],
)
def test_non_star_polygons_are_refused(north: list[float], east: list[float], match: str) -> None:
    with pytest.raises(ShapeError, match=match):
        polygon_signature(north, east, where="site.json")


def test_geojson_polygon_around_reference() -> None:
    ref = Reference(49.4556, 1.0711, 40.0)
    a = np.linspace(0, 2 * math.pi, 13)[:-1]
    ned = np.stack([300 * np.cos(a), 200 * np.sin(a), np.zeros_like(a)], axis=1)
    lat, lon, _ = ned_to_geodetic(ned, ref)
    ring = [[float(lo), float(la)] for la, lo in zip(lat, lon, strict=True)]
    ring.append(ring[0])
    doc = {"type": "Feature", "geometry": {"type": "Polygon", "coordinates": [ring]}}
    poly = parse_polygon(json.dumps(doc), "site.geojson", ref)
    np.testing.assert_allclose(poly.north_m[:-1], ned[:, 0], atol=1e-3)
    np.testing.assert_allclose(poly.east_m[:-1], ned[:, 1], atol=1e-3)
    # without a reference the area centroid (here C itself) is used
    auto = parse_polygon(json.dumps({"type": "FeatureCollection", "features": [doc]}), "s")
    assert auto.reference is not None
    assert abs(auto.reference.lat_deg - ref.lat_deg) < 1e-6
    # a reference point far from the polygon (e.g. a wrong [reference]) is named as such
    far = Reference(ref.lat_deg + 4.0, ref.lon_deg, 40.0)
    with pytest.raises(ShapeError, match=r"lies 44\d\.\d km from the reference point"):
        parse_polygon(json.dumps(doc), "site.geojson", far)
    assert abs(auto.reference.lon_deg - ref.lon_deg) < 1e-6


@pytest.mark.parametrize(
    ("doc", "match"),
    [
        ({"type": "Point", "coordinates": [0, 0]}, "need a GeoJSON Polygon"),
        ({"type": "Polygon", "coordinates": [[[0, 0], [1, 0], [0, 1]], [[0, 0]]]}, "holes"),
        ({"type": "Polygon", "coordinates": [[[0, 0], [1, "x"], [0, 1]]]}, "not a finite"),
        ({"type": "FeatureCollection", "features": []}, "exactly one feature"),
        ({"north_m": [0, 1, 2], "east_m": [0, 1]}, "differ in length"),
    ],
)
def test_bad_polygon_files(doc: object, match: str) -> None:
    with pytest.raises(ShapeError, match=match):
        parse_polygon(json.dumps(doc), "site.geojson")
    with pytest.raises(ShapeError, match="not valid JSON"):
        parse_polygon("{oops", "site.geojson")


def test_local_polygon_csv() -> None:
    poly = parse_polygon("north_m,east_m\n10,-10\n10,10\n-10,10\n-10,-10\n", "p.csv")
    assert poly.reference is None and poly.north_m.size == 4
    with pytest.raises(ShapeError, match="line 2, column 'east_m': not a number"):
        parse_polygon("north_m,east_m\n10,x\n", "p.csv")
    with pytest.raises(ShapeError, match="no column 'north_m'"):
        parse_polygon("x,y\n1,2\n", "p.csv")


def test_unknown_shapes_and_parameters() -> None:
    with pytest.raises(ShapeError, match="unknown shape 'blob'"):
        evaluate("blob", [0.0])
    with pytest.raises(ShapeError, match="unknown parameter 'm' for shape 'astroid'"):
        resolve_params("star", {"m": 1.0})
    with pytest.raises(ShapeError, match="n must be > 0"):
        resolve_params("peanut", {"n": -1.0})
    with pytest.raises(ShapeError, match="k must be in"):
        resolve_params("cardioid", {"k": 1.0})
    with pytest.raises(ShapeError, match="offset must exceed"):
        resolve_params("pear", {"offset": 0.5})
    with pytest.raises(ShapeError, match="finite"):
        resolve_params("circle", {"radius": float("inf")})
    # aliases resolve to the same signature
    b = np.linspace(0, 6, 7)
    np.testing.assert_array_equal(evaluate("star", b), evaluate("astroid", b))
    np.testing.assert_array_equal(evaluate("square_signal", b), evaluate("square", b))
