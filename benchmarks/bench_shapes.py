"""Shape benchmarks: retrieval error vs the paper, band-limited exactness, d(β) speed.

Run: ``python benchmarks/bench_shapes.py`` — prints one JSON document.  Targets:

* at 250 harmonics (1000 samples), the default method's mean relative error is at most
  1/10 of the published one (Table A3), per shape; ``method="paper"`` and the Lanczos
  variant are reported beside it;
* band-limited signatures (pear, cardioid, random finite sums) retrieved with mean
  relative error <= 1e-9;
* d(β) for 10^6 angles and 250 harmonics in < 1 s on one core.
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import json  # noqa: E402
import math  # noqa: E402
import time  # noqa: E402
from typing import Any  # noqa: E402

import numpy as np  # noqa: E402

from encircle.reproduce.paper import paper_results  # noqa: E402
from encircle.shapes import analyze, lowest, synthesize  # noqa: E402
from encircle.shapes.design import design_shape  # noqa: E402
from encircle.shapes.samples import from_builtin  # noqa: E402
from encircle.shapes.signatures import uniform_grid  # noqa: E402

SHAPES = ("square_signal", "peanut", "star", "shell", "pear")


def retrieval_vs_paper() -> dict[str, Any]:
    table = paper_results()["table_A3_percent_by_harmonics"]
    cols = table["columns"]
    row250 = next(r for r in table["rows"] if r[0] == 250)
    out: dict[str, Any] = {}
    for name in SHAPES:
        published = float(row250[cols.index(name)]) / 100.0
        sig = from_builtin(name, None, 1000)
        default = design_shape(sig, harmonics=250)  # exact series, smoothing "auto"
        exact = design_shape(sig, harmonics=250, smooth=False).error
        paper = design_shape(sig, harmonics=250, method="paper", smooth=False).error
        smooth = design_shape(sig, harmonics=250, smooth=True).error
        out[name] = {
            "published_rel_mean": published,
            "target_rel_mean": published / 10.0,
            "default_rel_mean": default.error.rel_mean,
            "default_applied_lanczos": default.smoothed,
            "exact_no_smoothing_rel_mean": exact.rel_mean,
            "paper_method_rel_mean": paper.rel_mean,
            "paper_method_vs_published": paper.rel_mean / published,
            "exact_lanczos_rel_mean": smooth.rel_mean,
            "pass": default.error.rel_mean <= published / 10.0,
            "lanczos_pass": smooth.rel_mean <= published / 10.0,
        }
    return out


def band_limited() -> dict[str, Any]:
    worst: dict[str, float] = {}
    for name in ("pear", "cardioid"):
        worst[name] = design_shape(from_builtin(name, None, 1000), harmonics=250).error.rel_mean
    rng = np.random.default_rng(20231129)
    sums = []
    for _ in range(50):
        kmax = int(rng.integers(1, 120))
        n = int(rng.integers(2 * kmax + 2, 2000))
        amp = rng.uniform(0, 1, kmax)
        ph = rng.uniform(-math.pi, math.pi, kmax)
        k = np.arange(1, kmax + 1)

        def f(b: np.ndarray, amp: np.ndarray = amp, ph: np.ndarray = ph, k: np.ndarray = k):
            return 1.0 + amp.sum() + np.cos(np.multiply.outer(b, k) + ph) @ amp

        h = lowest(analyze(f(uniform_grid(n))), kmax + 1)
        probe = rng.uniform(0, 2 * math.pi, 4000)
        for b in (uniform_grid(n), probe):
            sums.append(float(np.mean(np.abs(synthesize(h, b) - f(b)) / f(b))))
    worst["random_finite_sums_worst_of_50"] = max(sums)
    return {"rel_mean": worst, "target": 1e-9, "pass": max(worst.values()) <= 1e-9}


def timing() -> dict[str, Any]:
    rng = np.random.default_rng(1)
    h = lowest(from_builtin("star", None, 1000).harmonics(), 250)
    beta = rng.uniform(0, 2 * math.pi, 1_000_000)
    out: dict[str, Any] = {"angles": beta.size, "harmonics": len(h)}
    for method in ("exact", "paper"):
        runs = []
        for _ in range(5):
            t0 = time.perf_counter()
            synthesize(h, beta, method)
            runs.append(time.perf_counter() - t0)
        out[f"{method}_s_best"] = min(runs)
        out[f"{method}_s_median"] = float(np.median(runs))
    out["target_s"] = 1.0
    out["pass"] = out["exact_s_median"] < 1.0 and out["paper_s_median"] < 1.0
    return out


def main() -> None:
    doc = {
        "retrieval_250_harmonics": retrieval_vs_paper(),
        "band_limited_exactness": band_limited(),
        "distance_timing_1e6x250": timing(),
    }
    print(json.dumps(doc, indent=2))


if __name__ == "__main__":
    main()
