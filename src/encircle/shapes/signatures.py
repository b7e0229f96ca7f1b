"""Polar shape signatures d(β): the paper's eq. (19) and a few classic extra shapes.

A signature is a positive, 2π-periodic function of the bearing β (rad, from north towards
east) giving the distance (unit-free here; the pose's scale turns it into metres) from the
reference point C to the shape's boundary.  Every built-in signature has named float
parameters with defaults; an unknown name or parameter raises :class:`ShapeError`.

Built-in names (aliases in brackets):

``astroid`` [``star``]
    (|cos β|^n + |sin β|^n)^(-1/n), n = 2/3 (paper, eq. 19).  The paper states the
    formula on ]-π/2, π/2[; with absolute values it is 2π-periodic as written.
``peanut``
    n + |cos β|, n = 1/2.
``shell``
    β + offset on [0, 2π[, offset = 2 (discontinuous at β = 0).
``pear``
    (offset + amplitude·cos 3β) / divisor with offset = 5, amplitude = 1, divisor = 6.
    The paper prints ``5 + cos(3x)/6``; its published errors (Tables A3 and 1) are
    reproduced only by ``(5 + cos 3x)/6`` (see docs/shapes.md).  The printed formula is
    ``offset=30, amplitude=1, divisor=6``.
``square`` [``square_signal``]
    low on [kπ/2, kπ/2 + π/4] (closed, as printed), high elsewhere; low = 1, high = 2.
``circle``
    radius, radius = 1.
``ellipse``
    about its centre, semi-axis ``a`` along north and ``b`` along east (a = 1, b = 0.5):
    a·b / sqrt((b cos β)² + (a sin β)²).
``cardioid``
    a·(1 + k cos β), a = 1, k = 0.9: the polar form of the cardioid family about its cusp
    (k = 1 is the true cardioid, which touches C and is refused since d must be > 0).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from encircle.errors import ShapeError

TWO_PI = 2.0 * math.pi

SignatureFunc = Callable[[NDArray[np.float64], Mapping[str, float]], NDArray[np.float64]]


@dataclass(frozen=True)
class SignatureSpec:
    """A built-in signature: its name, default parameters, formula and validation."""

    name: str
    defaults: Mapping[str, float]
    func: SignatureFunc
    check: Callable[[Mapping[str, float]], str | None]
    formula: str


def _astroid(b: NDArray[np.float64], p: Mapping[str, float]) -> NDArray[np.float64]:
    n = p["n"]
    out: NDArray[np.float64] = (np.abs(np.cos(b)) ** n + np.abs(np.sin(b)) ** n) ** (-1.0 / n)
    return out


def _peanut(b: NDArray[np.float64], p: Mapping[str, float]) -> NDArray[np.float64]:
    return p["n"] + np.abs(np.cos(b))


def _shell(b: NDArray[np.float64], p: Mapping[str, float]) -> NDArray[np.float64]:
    return np.mod(b, TWO_PI) + p["offset"]


def _pear(b: NDArray[np.float64], p: Mapping[str, float]) -> NDArray[np.float64]:
    out: NDArray[np.float64] = (p["offset"] + p["amplitude"] * np.cos(3.0 * b)) / p["divisor"]
    return out


def _square(b: NDArray[np.float64], p: Mapping[str, float]) -> NDArray[np.float64]:
    r = np.mod(b, 0.5 * math.pi)
    # closed low intervals as printed in eq. (19); a tiny tolerance keeps grid points that
    # are mathematically on a boundary (e.g. 2π·125/1000 = π/4) on the low side.
    low = r <= 0.25 * math.pi * (1.0 + 1e-12)
    return np.where(low, p["low"], p["high"])


def _circle(b: NDArray[np.float64], p: Mapping[str, float]) -> NDArray[np.float64]:
    return np.full(b.shape, p["radius"], dtype=np.float64)


def _ellipse(b: NDArray[np.float64], p: Mapping[str, float]) -> NDArray[np.float64]:
    a, bb = p["a"], p["b"]
    out: NDArray[np.float64] = (a * bb) / np.sqrt((bb * np.cos(b)) ** 2 + (a * np.sin(b)) ** 2)
    return out


def _cardioid(b: NDArray[np.float64], p: Mapping[str, float]) -> NDArray[np.float64]:
    return p["a"] * (1.0 + p["k"] * np.cos(b))


def _positive(*names: str) -> Callable[[Mapping[str, float]], str | None]:
    def check(p: Mapping[str, float]) -> str | None:
        for name in names:
            if not p[name] > 0.0:
                return f"parameter {name} must be > 0, got {p[name]!r}"
        return None

    return check


def _check_pear(p: Mapping[str, float]) -> str | None:
    if not p["divisor"] > 0.0:
        return f"parameter divisor must be > 0, got {p['divisor']!r}"
    if not p["offset"] > abs(p["amplitude"]):
        return "parameter offset must exceed |amplitude| so that the distance stays > 0"
    return None


def _check_square(p: Mapping[str, float]) -> str | None:
    return _positive("low", "high")(p)


def _check_cardioid(p: Mapping[str, float]) -> str | None:
    if not p["a"] > 0.0:
        return f"parameter a must be > 0, got {p['a']!r}"
    if not 0.0 <= p["k"] < 1.0:
        return f"parameter k must be in [0, 1) so that the distance stays > 0, got {p['k']!r}"
    return None


BUILTIN: dict[str, SignatureSpec] = {
    s.name: s
    for s in (
        SignatureSpec(
            "astroid", {"n": 2.0 / 3.0}, _astroid, _positive("n"), "(|cos b|^n+|sin b|^n)^(-1/n)"
        ),
        SignatureSpec("peanut", {"n": 0.5}, _peanut, _positive("n"), "n + |cos b|"),
        SignatureSpec("shell", {"offset": 2.0}, _shell, _positive("offset"), "b + offset"),
        SignatureSpec(
            "pear",
            {"offset": 5.0, "amplitude": 1.0, "divisor": 6.0},
            _pear,
            _check_pear,
            "(offset + amplitude cos 3b) / divisor",
        ),
        SignatureSpec(
            "square", {"low": 1.0, "high": 2.0}, _square, _check_square, "low/high every pi/4"
        ),
        SignatureSpec("circle", {"radius": 1.0}, _circle, _positive("radius"), "radius"),
        SignatureSpec(
            "ellipse",
            {"a": 1.0, "b": 0.5},
            _ellipse,
            _positive("a", "b"),
            "ab / sqrt((b cos b)^2 + (a sin b)^2)",
        ),
        SignatureSpec("cardioid", {"a": 1.0, "k": 0.9}, _cardioid, _check_cardioid, "a(1+k cos b)"),
    )
}

ALIASES: dict[str, str] = {"star": "astroid", "square_signal": "square"}

#: Every accepted built-in name (canonical names and aliases), sorted.
BUILTIN_NAMES: tuple[str, ...] = tuple(sorted([*BUILTIN, *ALIASES]))


def canonical_name(name: str) -> str:
    """Return the canonical built-in name for ``name`` (alias resolved) or raise ShapeError."""
    key = name.strip().lower()
    key = ALIASES.get(key, key)
    if key not in BUILTIN:
        raise ShapeError(f"unknown shape {name!r}; known shapes: {', '.join(BUILTIN_NAMES)}")
    return key


def resolve_params(name: str, params: Mapping[str, float] | None = None) -> dict[str, float]:
    """Merge ``params`` over the defaults of shape ``name``, validating names and values.

    Raises ShapeError for an unknown shape, an unknown parameter, a non-finite value or a
    value outside the parameter's domain.
    """
    spec = BUILTIN[canonical_name(name)]
    merged = dict(spec.defaults)
    for key, value in (params or {}).items():
        if key not in spec.defaults:
            known = ", ".join(spec.defaults)
            raise ShapeError(f"unknown parameter {key!r} for shape {spec.name!r}; known: {known}")
        try:
            v = float(value)
        except (TypeError, ValueError):
            raise ShapeError(
                f"parameter {key!r} of shape {spec.name!r} must be a number, got {value!r}"
            ) from None
        if not math.isfinite(v):
            raise ShapeError(f"parameter {key!r} of shape {spec.name!r} must be finite")
        merged[key] = v
    problem = spec.check(merged)
    if problem:
        raise ShapeError(f"shape {spec.name!r}: {problem}")
    return merged


def evaluate(
    name: str, beta: ArrayLike, params: Mapping[str, float] | None = None
) -> NDArray[np.float64]:
    """Evaluate built-in signature ``name`` at bearings ``beta`` (rad, any shape) -> same shape."""
    spec = BUILTIN[canonical_name(name)]
    p = resolve_params(name, params)
    b = np.asarray(beta, dtype=np.float64)
    return np.asarray(spec.func(b, p), dtype=np.float64)


def uniform_grid(count: int) -> NDArray[np.float64]:
    """The analysis grid β_t = 2πt/N, t = 0..N-1 (rad), shape (N,)."""
    if count < 3:
        raise ShapeError(f"at least 3 samples are needed, got {count}")
    return TWO_PI * np.arange(count, dtype=np.float64) / count


def sample(
    name: str, params: Mapping[str, float] | None = None, count: int = 1000
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Sample built-in signature ``name`` on the uniform grid of ``count`` points.

    Returns (beta (N,) rad, distance (N,) unit-scale).
    """
    beta = uniform_grid(count)
    return beta, evaluate(name, beta, params)
