"""Tables A1, A2, A3 and 1 of the paper regenerated with both synthesis methods.

Setup of §5.1: each signature sampled at 1000 bearings β_t = 2πt/N, 250 harmonics,
scale 20, no rotation, C = (0, 0).  Errors are measured at the sample angles.  Every row
puts the published number beside ``method="paper"`` (eq. 3 read literally) and the exact
real Fourier series (the library default); see docs/shapes.md for why they differ.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

from encircle._io import atomic_write_bytes
from encircle.reproduce.paper import paper_results
from encircle.shapes import PAPER_HARMONICS, PAPER_SAMPLES, PAPER_SCALE, Pose, Shape
from encircle.shapes.design import Design, design_shape
from encircle.shapes.metrics import retrieval_error
from encircle.shapes.samples import SampledSignature, from_builtin

#: The five shapes of Table A3 / Table 1, in the paper's column order (results.json names).
TABLE_SHAPES: tuple[str, ...] = ("square_signal", "peanut", "star", "shell", "pear")
TABLE_1_THRESHOLD = 1e-3
FIG_A3_COUNTS: tuple[int, ...] = (3, 5, 10, 50, 250)

_METRICS = ("abs_mean", "abs_max", "abs_var", "rel_mean", "rel_max", "rel_var")


def _design(sig: SampledSignature, method: str, **kw: Any) -> Design:
    """The paper's setup; no smoothing unless asked (columns compare the plain series)."""
    kw.setdefault("smooth", False)
    return design_shape(sig, method=method, pose=Pose(scale=PAPER_SCALE), **kw)


def _scaled_metrics(design: Design, prefix: str) -> dict[str, float]:
    """Metrics at the paper's scale 20 (absolute errors in m; var = population variance)."""
    sig = design.signature
    err = retrieval_error(PAPER_SCALE * sig.sample_distance, PAPER_SCALE * design.retrieved)
    out = {f"{prefix}_{k}": getattr(err, k) for k in _METRICS}
    out[f"{prefix}_abs_ms"] = err.abs_ms
    out[f"{prefix}_rel_ms"] = err.rel_ms
    out[f"{prefix}_percent"] = err.percent
    return out


def table_a3() -> list[dict[str, Any]]:
    """Mean relative error (%) against the number of harmonics, five shapes."""
    published = paper_results()["table_A3_percent_by_harmonics"]
    cols = published["columns"]
    sigs = {name: from_builtin(name, None, PAPER_SAMPLES) for name in TABLE_SHAPES}
    rows: list[dict[str, Any]] = []
    for prow in published["rows"]:
        h = int(prow[0])
        for name in TABLE_SHAPES:
            paper_m = _design(sigs[name], "paper", harmonics=h)
            exact = _design(sigs[name], "exact", harmonics=h)
            smooth = _design(sigs[name], "exact", harmonics=h, smooth=True)
            default = _design(sigs[name], "exact", harmonics=h, smooth="auto")
            rows.append(
                {
                    "harmonics": h,
                    "shape": name,
                    "paper_percent": float(prow[cols.index(name)]),
                    "paper_method_percent": paper_m.error.percent,
                    "exact_percent": exact.error.percent,
                    "exact_lanczos_percent": smooth.error.percent,
                    "default_percent": default.error.percent,
                    "default_lanczos": default.smoothed,
                }
            )
    return rows


def table_1() -> list[dict[str, Any]]:
    """Harmonics with cosine amplitude < 1e-3 (unit scale) dropped from the 250 lowest."""
    published = paper_results()["table_1_pruned_threshold_1e-3"]
    cols = published["columns"]
    rows: list[dict[str, Any]] = []
    for prow in published["rows"]:
        name = str(prow[0])
        sig = from_builtin(name, None, PAPER_SAMPLES)
        pm = _design(sig, "paper", harmonics=PAPER_HARMONICS, threshold=TABLE_1_THRESHOLD)
        ex = _design(sig, "exact", harmonics=PAPER_HARMONICS, threshold=TABLE_1_THRESHOLD)
        row: dict[str, Any] = {
            "shape": name,
            "paper_harmonics_kept": int(prow[cols.index("harmonics_kept")]),
            "harmonics_kept": len(pm.shape.harmonics),
            "paper_rel_mean": float(prow[cols.index("rel_mean")]),
            "paper_rel_max": float(prow[cols.index("rel_max")]),
            "paper_rel_var": float(prow[cols.index("rel_var")]),
            "paper_percent": float(prow[cols.index("percent")]),
        }
        m = _scaled_metrics(pm, "paper_method")
        for k in ("rel_mean", "rel_max", "rel_var"):
            row[f"paper_method_{k}"] = m[f"paper_method_{k}"]
        row["paper_method_rel_ms"] = m["paper_method_rel_ms"]
        row["paper_method_percent"] = m["paper_method_percent"]
        row["exact_percent"] = ex.error.percent
        row["exact_rel_max"] = ex.error.rel_max
        rows.append(row)
    return rows


def _sweep(table_key: str, shape: str) -> list[dict[str, Any]]:
    published = paper_results()[table_key]
    cols = published["columns"]
    rows: list[dict[str, Any]] = []
    for prow in published["rows"]:
        coeff = float(prow[0])
        sig = from_builtin(shape, {"n": coeff}, PAPER_SAMPLES)
        pm = _design(sig, "paper", harmonics=PAPER_HARMONICS)
        ex = _design(sig, "exact", harmonics=PAPER_HARMONICS)
        row: dict[str, Any] = {"coeff": coeff}
        for k in (*_METRICS, "percent"):
            row[f"paper_{k}"] = float(prow[cols.index(k)])
        row.update(_scaled_metrics(pm, "paper_method"))
        row["exact_percent"] = ex.error.percent
        row["exact_rel_max"] = ex.error.rel_max
        rows.append(row)
    return rows


def table_a1() -> list[dict[str, Any]]:
    """Peanut n + |cos β| for n = 0.1..0.8 (Table A1)."""
    return _sweep("table_A1_peanut_concavity", "peanut")


def table_a2() -> list[dict[str, Any]]:
    """Astroid (|cos|^n + |sin|^n)^(-1/n) for n = 0.15..0.8 (Table A2)."""
    return _sweep("table_A2_star_convexity", "astroid")


def reproduce_shapes() -> dict[str, Any]:
    """All four tables as one JSON-ready document."""
    return {
        "setup": {
            "samples": PAPER_SAMPLES,
            "harmonics": PAPER_HARMONICS,
            "scale": PAPER_SCALE,
            "grid": "beta_t = 2*pi*t/N, t = 0..N-1",
            "paper_method": "eq. (3): d = |a_0 + 2*sum_{n=1}^{H-1} a_n exp(i n beta)|",
            "threshold_rule": "drop n where w_n*|a_n| < 1e-3 on the unit-scale signature",
            "variance": "ours: population variance; the paper's 'Var.' matches the mean "
            "square (reported as *_ms)",
        },
        "table_A3": table_a3(),
        "table_1": table_1(),
        "table_A1": table_a1(),
        "table_A2": table_a2(),
    }


def write_figures(result: dict[str, Any], out_dir: Path) -> list[Path]:
    """Figs. 12, 13, A3 and 14 as PNG files in ``out_dir``; returns the paths written."""
    from encircle.viz.shapes import (
        figure_png,
        plot_error_vs_harmonics,
        plot_error_vs_parameter,
        plot_retrieval_grid,
        plot_transformation,
    )

    written: list[Path] = []

    def save(name: str, fig: Any) -> None:
        path = out_dir / name
        atomic_write_bytes(path, figure_png(fig))
        written.append(path)

    save(
        "fig12_error_vs_curve_factor.png",
        plot_error_vs_parameter({"peanut": result["table_A1"], "star": result["table_A2"]}),
    )
    save("fig13_error_vs_harmonics.png", plot_error_vs_harmonics(result["table_A3"], TABLE_SHAPES))
    grid: dict[str, Any] = {}
    for name in TABLE_SHAPES:
        sig = from_builtin(name, None, PAPER_SAMPLES)
        by_count: dict[int, Shape] = {
            h: _design(sig, "exact", harmonics=h).shape for h in FIG_A3_COUNTS
        }
        grid[name] = (sig.sample_beta, PAPER_SCALE * sig.sample_distance, by_count)
    save("figA3_retrieval_by_harmonics.png", plot_retrieval_grid(grid, FIG_A3_COUNTS))
    star = _design(from_builtin("astroid", None, PAPER_SAMPLES), "exact").shape
    moved = star.with_pose(Pose(scale=100.0, rotation_rad=math.pi / 3))
    save("fig14_astroid_transformation.png", plot_transformation(star, moved, (15.0, 5.0)))
    return written
