"""Fourier analysis/synthesis: exactness, Nyquist, the paper's eq. (3), Lanczos, pruning."""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from encircle.errors import ShapeError
from encircle.shapes import (
    Harmonics,
    analyze,
    builtin,
    from_builtin,
    lanczos,
    lowest,
    prune_error,
    prune_threshold,
    synthesize,
)
from encircle.shapes.design import design_shape
from encircle.shapes.signatures import sample, uniform_grid


def _finite_sum(
    rng: np.random.Generator, kmax: int
) -> tuple[np.ndarray, np.ndarray, Callable[[np.ndarray], np.ndarray]]:
    """A random positive band-limited signature with harmonics up to kmax."""
    amp = rng.uniform(0.0, 1.0, kmax) / np.arange(1, kmax + 1)
    ph = rng.uniform(-math.pi, math.pi, kmax)
    dc = 1.0 + amp.sum()

    def f(b: np.ndarray) -> np.ndarray:
        n = np.arange(1, kmax + 1)
        return dc + np.cos(np.multiply.outer(b, n) + ph) @ amp

    return amp, ph, f


@given(seed=st.integers(0, 2**32 - 1), kmax=st.integers(1, 40), n=st.integers(100, 400))
def test_band_limited_signature_is_retrieved_exactly(seed: int, kmax: int, n: int) -> None:
    rng = np.random.default_rng(seed)
    _, _, f = _finite_sum(rng, kmax)
    beta = uniform_grid(n)
    h = lowest(analyze(f(beta)), kmax + 1)
    # exact at the samples and anywhere in between (band-limited)
    probe = rng.uniform(0, 2 * math.pi, 257)
    for b in (beta, probe):
        rel = np.abs(synthesize(h, b) - f(b)) / f(b)
        assert rel.mean() <= 1e-9


def test_full_spectrum_reproduces_samples_even_and_odd_n() -> None:
    rng = np.random.default_rng(3)
    for n in (10, 11, 64, 1000):
        d = rng.uniform(1.0, 2.0, n)
        h = analyze(d)
        assert h.index[-1] == n // 2
        np.testing.assert_allclose(synthesize(h, uniform_grid(n)), d, rtol=1e-12)


def test_nyquist_bin_has_weight_one() -> None:
    n = 8
    d = 2.0 + np.cos(4 * uniform_grid(n))  # pure Nyquist content
    h = analyze(d)
    assert h.weights[-1] == 1.0 and h.index[-1] == 4
    np.testing.assert_allclose(synthesize(h, uniform_grid(n)), d, atol=1e-14)


def test_more_harmonics_than_nyquist_is_an_error() -> None:
    h = analyze(np.ones(1000))
    assert len(lowest(h, 500)) == 500
    with pytest.raises(ShapeError, match="at most 500"):
        lowest(h, 501)
    with pytest.raises(ShapeError, match="Nyquist"):
        builtin("pear", samples=100, harmonics=51)


def test_paper_method_is_eq3_literally() -> None:
    rng = np.random.default_rng(5)
    h = Harmonics(np.arange(6), rng.uniform(0.1, 1, 6), rng.uniform(-3, 3, 6), 0)
    beta = rng.uniform(0, 2 * math.pi, 50)
    eps = np.where(h.index == 0, 1.0, 2.0)
    arg = np.multiply.outer(beta, h.index) + h.phase
    x = (eps * h.magnitude * np.cos(arg)).sum(axis=1)
    y = (eps * h.magnitude * np.sin(arg)).sum(axis=1)
    np.testing.assert_allclose(synthesize(h, beta, "paper"), np.hypot(x, y), rtol=1e-12)
    np.testing.assert_allclose(synthesize(h, beta, "exact"), x, rtol=1e-12)


def test_paper_method_bias_on_pear_matches_the_analysis() -> None:
    # d = (5 + cos 3β)/6: eq. (3) gives sqrt((5 + cos)^2 + sin^2)/6 exactly.
    beta = uniform_grid(1000)
    s = builtin("pear", method="paper")
    expected = np.sqrt((5 + np.cos(3 * beta)) ** 2 + np.sin(3 * beta) ** 2) / 6
    np.testing.assert_allclose(s.distance(beta), expected, rtol=1e-12)


def test_dense_and_sparse_evaluation_agree() -> None:
    rng = np.random.default_rng(9)
    beta = rng.uniform(-10, 10, 20000)
    dense = Harmonics(np.arange(300), rng.uniform(0, 1, 300), rng.uniform(-3, 3, 300))
    sparse = dense.select(np.isin(dense.index, [0, 7, 250]))
    for h in (dense, sparse):
        direct = h.weights * h.magnitude * np.cos(np.multiply.outer(beta, h.index) + h.phase)
        np.testing.assert_allclose(synthesize(h, beta), direct.sum(axis=1), atol=1e-10)
    assert synthesize(dense, np.zeros((2, 3))).shape == (2, 3)


def test_lanczos_reduces_the_square_error_and_keeps_dc() -> None:
    sig = from_builtin("square")
    plain = design_shape(sig, smooth=False)
    smooth = design_shape(sig, smooth=True)
    assert smooth.error.rel_mean < plain.error.rel_mean
    auto = design_shape(sig)  # default "auto" picks the smaller error: Lanczos here
    assert auto.smoothed
    assert auto.error.rel_mean == smooth.error.rel_mean
    h = lanczos(plain.shape.harmonics)
    assert h.magnitude[0] == plain.shape.harmonics.magnitude[0]
    assert np.all(h.magnitude[1:] <= plain.shape.harmonics.magnitude[1:])


def test_auto_smoothing_keeps_band_limited_shapes_exact() -> None:
    for name in ("pear", "cardioid"):
        auto = design_shape(from_builtin(name))
        assert not auto.smoothed
        assert auto.error.rel_mean <= 1e-9


def test_threshold_counts_of_table_1() -> None:
    # the paper's 1e-3 on the unit-scale cosine amplitudes within 250 harmonics
    expected = {"square": 63, "peanut": 18, "star": 32, "shell": 250, "pear": 2}
    for name, count in expected.items():
        h = lowest(from_builtin(name).harmonics(), 250)
        assert len(prune_threshold(h, 1e-3)) == count, name


def test_error_budget_pruning_is_minimal() -> None:
    sig = from_builtin("star")
    h = lowest(sig.harmonics(), 250)
    kept = prune_error(h, sig.sample_beta, sig.sample_distance, 0.005)
    err = np.abs(synthesize(kept, sig.sample_beta) - sig.sample_distance) / sig.sample_distance
    assert err.mean() <= 0.005
    # dropping the smallest kept harmonic breaks the budget (greedy order is by amplitude)
    smallest = kept.index[1:][np.argmin(kept.amplitude[1:])]
    fewer = kept.select(kept.index != smallest)
    err2 = np.abs(synthesize(fewer, sig.sample_beta) - sig.sample_distance)
    assert (err2 / sig.sample_distance).mean() > 0.005
    with pytest.raises(ShapeError, match="no harmonic subset"):
        prune_error(lowest(h, 3), sig.sample_beta, sig.sample_distance, 1e-6)


def test_harmonics_validation() -> None:
    with pytest.raises(ShapeError, match="unique"):
        Harmonics(np.array([1, 1]), np.ones(2), np.zeros(2))
    with pytest.raises(ShapeError, match="length"):
        Harmonics(np.array([0, 1]), np.ones(3), np.zeros(2))
    with pytest.raises(ShapeError, match=">= 0"):
        Harmonics(np.array([0]), -np.ones(1), np.zeros(1))
    with pytest.raises(ShapeError, match="finite"):
        Harmonics(np.array([0]), np.array([np.nan]), np.zeros(1))
    with pytest.raises(ShapeError, match="Nyquist"):
        Harmonics(np.array([0, 6]), np.ones(2), np.zeros(2), sample_count=10)
    with pytest.raises(ShapeError, match="unknown method"):
        synthesize(Harmonics(np.array([0]), np.ones(1), np.zeros(1)), [0.0], "fast")
    h = Harmonics(np.array([3, 0]), np.array([1.0, 2.0]), np.array([0.5, 0.0]))
    assert list(h.index) == [0, 3] and list(h.magnitude) == [2.0, 1.0]
    assert not h.index.flags.writeable


def test_at_least_three_samples() -> None:
    with pytest.raises(ShapeError, match="at least 3"):
        analyze([1.0, 2.0])
    with pytest.raises(ShapeError, match="at least 3"):
        sample("pear", None, 2)
