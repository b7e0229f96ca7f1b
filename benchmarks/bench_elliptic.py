"""Elliptic Fourier descriptors: encircle vs pyefd at equal order, and pyefd's faults.

Run: ``python benchmarks/bench_elliptic.py`` — prints one JSON document (≈10 s).

The metric (issue 11).  Each of the paper's five shapes (square signal, peanut, star,
shell, pear) is sampled at 1000 uniform bearings; these 1000 points are the input of
both libraries.  pyefd's order 50 (harmonics n = 1..50 plus its DC locus) is compared
with encircle's 51 harmonics n = 0..50.  The error is the symmetric mean nearest-point
distance between a dense reconstruction (20 000 points) and the true curve (the closed
polyline through 10⁵ uniform bearings, so the signature's jumps are radial segments),
both directions averaged, each over 20 000 points evenly spaced in arc length, and
divided by the true curve's mean radius (the mean of d(β) over those 10⁵ bearings).
Target: encircle at most the issue's pyefd figures (0.29 / 0.039 / 0.064 / 0.12 / 0.001
%) and at most pyefd as measured here, on every shape, with a reconstruction that does not
cross itself.

Faults checked on both (issue 11): NaN or failure with repeated consecutive points, and
a reconstruction that depends on the start point or on the orientation of the input (the
Hausdorff distance between the reconstructions of the original input and of the rolled
or reversed one, relative to the mean radius).
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import json  # noqa: E402
import time  # noqa: E402
from typing import Any  # noqa: E402

import numpy as np  # noqa: E402
import pyefd  # noqa: E402
import shapely  # noqa: E402
from numpy.typing import NDArray  # noqa: E402

from encircle.shapes import signatures  # noqa: E402
from encircle.shapes.elliptic import (  # noqa: E402
    design_elliptic,
    is_simple,
    reconstruct_polyline,
)
from encircle.shapes.geometry import boundary_error  # noqa: E402

SHAPES = ("square_signal", "peanut", "star", "shell", "pear")
#: pyefd at order 50 as measured in issue 11, percent.
ISSUE_PYEFD_PERCENT = {
    "square_signal": 0.29,
    "peanut": 0.039,
    "star": 0.064,
    "shell": 0.12,
    "pear": 0.001,
}
ORDER = 50
INPUT_POINTS = 1000
TRUE_POINTS = 100_000
DENSE = 20_000

Array = NDArray[np.float64]


def polar_points(name: str, count: int) -> tuple[Array, Array]:
    """(count, 2) points (north, east) of a built-in signature at uniform bearings, and d."""
    beta, d = signatures.sample(name, None, count)
    return np.stack([d * np.cos(beta), d * np.sin(beta)], axis=-1), d


def pyefd_curve(points: Array) -> Array:
    coeffs = pyefd.elliptic_fourier_descriptors(points, order=ORDER)
    locus = pyefd.calculate_dc_coefficients(points)
    rec: Array = pyefd.reconstruct_contour(coeffs, locus, DENSE + 1)[:-1]
    return rec


def encircle_curve(points: Array) -> tuple[Array, dict[str, Any]]:
    design = design_elliptic(points, harmonics=ORDER + 1)
    h = design.shape.harmonics
    info = {
        "corner_weight": design.corner_weight,
        "parameter": h.parameter,
        "lanczos": design.smoothed,
        "simple": is_simple(h),
    }
    return reconstruct_polyline(design.shape.harmonics, DENSE), info


def hausdorff_rel(a: Array, b: Array, radius: float) -> float:
    return boundary_error(a, b, radius, count=DENSE).rel_max


def compare() -> dict[str, Any]:
    out: dict[str, Any] = {}
    for name in SHAPES:
        pts, _ = polar_points(name, INPUT_POINTS)
        truth, d_true = polar_points(name, TRUE_POINTS)
        radius = float(d_true.mean())
        t0 = time.perf_counter()
        theirs = pyefd_curve(pts)
        t1 = time.perf_counter()
        ours, info = encircle_curve(pts)
        t2 = time.perf_counter()
        e_theirs = boundary_error(theirs, truth, radius, count=DENSE).rel_mean * 100.0
        e_ours = boundary_error(ours, truth, radius, count=DENSE).rel_mean * 100.0
        issue = ISSUE_PYEFD_PERCENT[name]
        out[name] = {
            "pyefd_percent": e_theirs,
            "encircle_percent": e_ours,
            "issue_pyefd_percent": issue,
            "encircle_vs_pyefd": e_ours / e_theirs,
            "encircle_choice": info,
            "pyefd_simple": bool(shapely.LinearRing(theirs).is_simple),
            "pyefd_s": t1 - t0,
            "encircle_s": t2 - t1,
            "pass": bool(e_ours <= issue and e_ours <= e_theirs and info["simple"]),
        }
    return out


def faults() -> dict[str, Any]:
    """Repeated points, start point and orientation, on the star (the most sensitive)."""
    pts, d = polar_points("star", INPUT_POINTS)
    radius = float(d.mean())
    repeated = np.repeat(pts, 2, axis=0)  # every point twice in a row
    rolled = np.roll(pts, 137, axis=0)
    reversed_ = pts[::-1].copy()
    result: dict[str, Any] = {}
    for lib, curve in (("pyefd", pyefd_curve), ("encircle", lambda p: encircle_curve(p)[0])):
        base = curve(pts)
        entry: dict[str, Any] = {}
        try:
            rep = curve(repeated)
            entry["repeated_points_nan"] = bool(not np.all(np.isfinite(rep)))
            entry["repeated_points_hausdorff_rel"] = (
                hausdorff_rel(base, rep, radius) if np.all(np.isfinite(rep)) else None
            )
        except (ValueError, FloatingPointError, ZeroDivisionError) as exc:
            entry["repeated_points_nan"] = True
            entry["repeated_points_error"] = str(exc)
        entry["start_point_hausdorff_rel"] = hausdorff_rel(base, curve(rolled), radius)
        entry["orientation_hausdorff_rel"] = hausdorff_rel(base, curve(reversed_), radius)
        result[lib] = entry
    ours = result["encircle"]
    result["pass"] = bool(
        not ours["repeated_points_nan"]
        and ours["repeated_points_hausdorff_rel"] is not None
        and ours["repeated_points_hausdorff_rel"] < 1e-9
        and ours["start_point_hausdorff_rel"] < 1e-9
        and ours["orientation_hausdorff_rel"] < 1e-9
    )
    return result


def main() -> None:
    started = time.perf_counter()
    doc = {
        "metric": (
            "symmetric mean nearest-point distance between a dense reconstruction and the "
            "true curve, divided by the true curve's mean radius; input: 1000 uniform "
            "bearings; pyefd order 50 vs encircle --harmonics 51"
        ),
        "shapes": compare(),
        "faults": faults(),
    }
    doc["wall_s"] = time.perf_counter() - started
    doc["pass"] = bool(all(v["pass"] for v in doc["shapes"].values()) and doc["faults"]["pass"])
    print(json.dumps(doc, indent=2))


if __name__ == "__main__":
    main()
