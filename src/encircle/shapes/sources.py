"""Shape sources shared by ``encircle design`` and the scenario loader: one reader each.

A source is a built-in signature, a CSV of polar samples, or a closed polygon (GeoJSON in
lat/lon, local-metre JSON or CSV).  Each reader takes the file's *text* (the caller reads
the file; nothing here opens one) and returns a :class:`ShapeSource`: the polar
signature where the source is star-shaped from C, the closed contour for the elliptic
kind, the provenance recorded in the mission file, and, for GeoJSON, the reference point.

:func:`design_source` then designs either kind from it.  :func:`default_kind` is the
rule of ``encircle design``: polar where the input is star-shaped from C, elliptic
otherwise.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np
from numpy.typing import NDArray

from encircle.errors import ShapeError
from encircle.geo import Reference
from encircle.shapes.curve import ShapeKind
from encircle.shapes.design import Design, design_shape
from encircle.shapes.elliptic import EllipticDesign, design_elliptic
from encircle.shapes.polygon import NotStarShapedError, parse_polygon, polygon_signature
from encircle.shapes.samples import SampledSignature, from_builtin, parse_samples_csv
from encircle.shapes.signatures import canonical_name, resolve_params
from encircle.shapes.transforms import Pose

SourceKind = Literal["builtin", "samples", "polygon"]


@dataclass(frozen=True, eq=False)
class ShapeSource:
    """A parsed shape source.

    origin : "builtin", "samples" or "polygon".
    describe : one human line ("polygon of 12 vertices from site.geojson").
    provenance : the mission file's ``[source]`` table (kind, name/params or file, ...).
    contour : (K, 2) closed contour (north, east) at unit scale (signature units for
        built-ins, m for samples and polygons), for the elliptic kind.
    signature : the polar signature, or None where the source is not star-shaped from C.
    star_problem : why there is no polar signature (None when there is one).
    reference : the reference point C a GeoJSON polygon implies (its centroid unless one
        was given), else None.
    truth : (J, 2) a finer closed polyline of the true curve where it is known (built-in
        signatures: 16 times the bearings), for the elliptic kind's error; else None.
    """

    origin: SourceKind
    describe: str
    provenance: dict[str, Any]
    contour: NDArray[np.float64]
    signature: SampledSignature | None
    star_problem: str | None = None
    reference: Reference | None = field(default=None)
    truth: NDArray[np.float64] | None = field(default=None)

    @property
    def star_shaped(self) -> bool:
        """Whether the source has a polar signature around C."""
        return self.signature is not None


def _polar_contour(beta: NDArray[np.float64], d: NDArray[np.float64]) -> NDArray[np.float64]:
    return np.stack([d * np.cos(beta), d * np.sin(beta)], axis=-1)


def builtin_source(
    name: str, params: Mapping[str, float] | None = None, count: int = 1000
) -> ShapeSource:
    """A built-in signature sampled on ``count`` bearings (always star-shaped)."""
    canon = canonical_name(name)
    merged = resolve_params(canon, dict(params or {}))
    signature = from_builtin(canon, merged, count)
    describe = (
        f"built-in shape {canon!r} (" + ", ".join(f"{k}={v:g}" for k, v in merged.items()) + ")"
    )
    fine = from_builtin(canon, merged, 16 * count)
    return ShapeSource(
        "builtin",
        describe,
        {"kind": "builtin", "name": canon, "params": merged},
        _polar_contour(signature.sample_beta, signature.sample_distance),
        signature,
        truth=_polar_contour(fine.sample_beta, fine.sample_distance),
    )


def samples_source(
    text: str, where: str = "samples.csv", count: int = 1000, digest: str | None = None
) -> ShapeSource:
    """A CSV of polar samples (see :mod:`encircle.shapes.samples`); ``digest`` its sha256."""
    signature = parse_samples_csv(text, where, count)
    prov: dict[str, Any] = {"kind": "samples", "file": where}
    if digest is not None:
        prov["sha256"] = digest
    prov.update({"rows": int(signature.sample_beta.size), "resampled": bool(signature.resampled)})
    describe = f"{signature.sample_beta.size} samples from {where}" + (
        " (resampled: non-uniform angles)" if signature.resampled else ""
    )
    return ShapeSource(
        "samples",
        describe,
        prov,
        _polar_contour(signature.sample_beta, signature.sample_distance),
        signature,
    )


def polygon_source(
    text: str,
    where: str = "polygon",
    count: int = 1000,
    reference: Reference | None = None,
    digest: str | None = None,
) -> ShapeSource:
    """A closed polygon (see :mod:`encircle.shapes.polygon`), star-shaped from C or not.

    The polar signature is ray cast on ``count`` bearings when the polygon is star-shaped
    from C; otherwise ``signature`` is None and ``star_problem`` says why.  Other problems
    (no area, too few vertices, bad coordinates) raise ShapeError.
    """
    poly = parse_polygon(text, where, reference)
    signature: SampledSignature | None
    problem: str | None = None
    try:
        signature = polygon_signature(poly.north_m, poly.east_m, count, where)
    except NotStarShapedError as exc:
        signature, problem = None, str(exc)
    vertices = int(poly.north_m.size)
    closed = (
        vertices > 1 and poly.north_m[0] == poly.north_m[-1] and poly.east_m[0] == poly.east_m[-1]
    )
    prov: dict[str, Any] = {"kind": "polygon", "file": where}
    if digest is not None:
        prov["sha256"] = digest
    prov.update({"vertices": vertices, "geodetic": poly.reference is not None})
    describe = f"polygon of {vertices - 1 if closed else vertices} vertices from {where}"
    contour = np.stack([poly.north_m, poly.east_m], axis=-1)
    return ShapeSource("polygon", describe, prov, contour, signature, problem, poly.reference)


def parse_kind(value: str | ShapeKind | None) -> ShapeKind | None:
    """``"polar"`` / ``"elliptic"`` / None (automatic) → ShapeKind or None."""
    if value is None or value == "auto":
        return None
    try:
        return ShapeKind(value)
    except ValueError:
        raise ShapeError(f"shape kind must be 'polar' or 'elliptic', got {value!r}") from None


def default_kind(source: ShapeSource) -> ShapeKind:
    """Polar where the source is star-shaped from C, elliptic otherwise."""
    return ShapeKind.POLAR if source.star_shaped else ShapeKind.ELLIPTIC


def design_source(
    source: ShapeSource,
    kind: str | ShapeKind | None = None,
    *,
    harmonics: int | None = None,
    threshold: float | None = None,
    max_error: float | None = None,
    method: str = "exact",
    smooth: bool | Literal["auto"] = "auto",
    criterion: str = "mean",
    pose: Pose | None = None,
) -> Design | EllipticDesign:
    """Design the shape of ``source`` as ``kind`` (None: :func:`default_kind`).

    The options mean the same for both kinds (see :func:`~encircle.shapes.design_shape`
    and :func:`~encircle.shapes.elliptic.design_elliptic`); ``method`` is the polar
    synthesis and "paper" is refused for the elliptic kind.  A polar design of a source
    that is not star-shaped raises ShapeError with the reason.
    """
    chosen = parse_kind(kind) or default_kind(source)
    if chosen is ShapeKind.POLAR:
        if source.signature is None:
            raise ShapeError(
                f"{source.star_problem}; use the elliptic kind (--kind elliptic) for any "
                "closed perimeter"
            )
        return design_shape(
            source.signature,
            harmonics=harmonics,
            threshold=threshold,
            max_error=max_error,
            method=method,
            smooth=smooth,
            pose=pose,
            criterion=criterion,
        )
    if method != "exact":
        raise ShapeError(f"method {method!r} is a polar synthesis; the elliptic kind has none")
    if harmonics is not None and harmonics < 1:
        raise ShapeError(f"the number of harmonics must be >= 1, got {harmonics}")
    return design_elliptic(
        source.contour,
        harmonics=harmonics,
        threshold=threshold,
        max_error=max_error,
        smooth=smooth,
        criterion=criterion,
        pose=pose,
        where=source.describe,
        truth=source.truth,
    )


__all__ = [
    "ShapeSource",
    "builtin_source",
    "default_kind",
    "design_source",
    "parse_kind",
    "polygon_source",
    "samples_source",
]
