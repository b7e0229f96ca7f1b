"""Signatures from data: built-in formulas, user CSV samples (parsed from text).

Everything here is pure: parsers take the file's *text* and a name for error messages
(the caller reads the file).  The common result is a :class:`SampledSignature`.

CSV samples.  A header row names ``distance_m`` and exactly one of ``beta_deg`` or
``beta_rad`` (other columns are ignored; blank lines and lines starting with ``#`` are
skipped).  Angles may be in any order and any range (taken modulo 360°/2π).  If the
sorted angles are uniformly spaced (2π/M apart, any start angle β₀) the samples are used
as they are and the start angle is folded into the phases (a_n ← a_n·e^{−inβ₀}).  Otherwise
they are resampled onto the uniform analysis grid of ``count`` points by periodic linear
interpolation (``numpy.interp`` with period 2π); the Nyquist limit then stays the one of
the user's M samples (⌊M/2⌋ harmonics), since interpolation adds no information.
"""

from __future__ import annotations

import csv
import io
import math
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from encircle.errors import ShapeError
from encircle.shapes import signatures
from encircle.shapes.fourier import Harmonics, analyze

TWO_PI = 2.0 * math.pi
_UNIFORM_TOL = 1e-9  # rad
_DUPLICATE_TOL = 1e-12  # rad


@dataclass(frozen=True, eq=False)
class SampledSignature:
    """A signature sampled on a uniform grid, plus the true samples to measure errors on.

    distance : (N,) unit-scale distances at β_t = offset_rad + 2πt/N.
    offset_rad : start angle of the grid (0 for built-ins and resampled data).
    sample_beta : (M,) rad — the angles where the truth is known (errors are measured here).
    sample_distance : (M,) — the true distances there.
    resampled : whether ``distance`` was interpolated from non-uniform samples.
    max_harmonics : Nyquist limit ⌊M/2⌋ of the information available.
    """

    distance: NDArray[np.float64]
    offset_rad: float
    sample_beta: NDArray[np.float64]
    sample_distance: NDArray[np.float64]
    resampled: bool
    max_harmonics: int

    @property
    def sample_count(self) -> int:
        """N, the number of points of the analysis grid."""
        return int(self.distance.size)

    @property
    def grid(self) -> NDArray[np.float64]:
        """The analysis grid β_t = offset + 2πt/N (rad), (N,)."""
        return self.offset_rad + TWO_PI * np.arange(self.sample_count) / self.sample_count

    def harmonics(self) -> Harmonics:
        """All harmonics n = 0..⌊N/2⌋ of the grid samples, start angle folded into phases."""
        h = analyze(self.distance)
        return h.rotated(self.offset_rad) if self.offset_rad else h


def from_builtin(
    name: str, params: Mapping[str, float] | None = None, count: int = 1000
) -> SampledSignature:
    """Built-in signature sampled on ``count`` uniform bearings (errors measured there)."""
    beta, d = signatures.sample(name, params, count)
    return SampledSignature(d, 0.0, beta, d, False, count // 2)


def from_points(
    beta_rad: ArrayLike, distance: ArrayLike, count: int = 1000, where: str = "samples"
) -> SampledSignature:
    """Signature from samples (β rad, d) in any order; ``where`` names the source in errors.

    Raises ShapeError for fewer than 3 samples, non-finite values, distances <= 0 or
    duplicate angles.
    """
    b = np.asarray(beta_rad, dtype=np.float64).reshape(-1)
    d = np.asarray(distance, dtype=np.float64).reshape(-1)
    if b.shape != d.shape:
        raise ShapeError(f"{where}: angles and distances differ in length")
    if b.size < 3:
        raise ShapeError(f"{where}: at least 3 samples are needed, got {b.size}")
    if not np.all(np.isfinite(b)):
        raise ShapeError(f"{where}: angles must be finite numbers")
    bad = np.nonzero(~np.isfinite(d) | ~(d > 0))[0]
    if bad.size:
        raise ShapeError(
            f"{where}: distance_m must be a finite number > 0 (sample {int(bad[0]) + 1}: "
            f"{d[bad[0]]!r})"
        )
    if count < 3:
        raise ShapeError(f"{where}: the analysis grid needs at least 3 points, got {count}")
    bm = np.mod(b, TWO_PI)
    order = np.argsort(bm, kind="stable")
    bs, ds = bm[order], d[order]
    gaps = np.diff(np.concatenate([bs, [bs[0] + TWO_PI]]))
    dup = np.nonzero(gaps < _DUPLICATE_TOL)[0]
    if dup.size:
        i = int(dup[0])
        j = (i + 1) % bs.size
        raise ShapeError(
            f"{where}: duplicate angle {math.degrees(bs[i]):.9g} deg "
            f"(samples {int(order[i]) + 1} and {int(order[j]) + 1})"
        )
    m = bs.size
    if np.max(np.abs(gaps - TWO_PI / m)) < _UNIFORM_TOL:
        return SampledSignature(ds, float(bs[0]), bs, ds, False, m // 2)
    grid = TWO_PI * np.arange(count) / count
    resampled = np.interp(grid, bs, ds, period=TWO_PI)
    return SampledSignature(resampled, 0.0, bs, ds, True, m // 2)


def parse_samples_csv(text: str, where: str = "samples.csv", count: int = 1000) -> SampledSignature:
    """Parse a CSV of samples (see module docstring); errors name ``where``, line, column."""
    rows = [
        (lineno, line)
        for lineno, line in enumerate(text.splitlines(), start=1)
        if line.strip() and not line.lstrip().startswith("#")
    ]
    if not rows:
        raise ShapeError(f"{where}: empty file (need a header row and samples)")
    header_no, header_line = rows[0]
    header = [h.strip() for h in next(csv.reader(io.StringIO(header_line)))]
    if "distance_m" not in header:
        raise ShapeError(
            f"{where}: line {header_no}: header has no column 'distance_m' "
            f"(found: {', '.join(header) or 'nothing'})"
        )
    has_deg, has_rad = "beta_deg" in header, "beta_rad" in header
    if has_deg == has_rad:
        what = "both" if has_deg else "neither"
        raise ShapeError(
            f"{where}: line {header_no}: header must name exactly one of 'beta_deg' or "
            f"'beta_rad' (found {what})"
        )
    angle_col = "beta_deg" if has_deg else "beta_rad"
    ia, idist = header.index(angle_col), header.index("distance_m")
    angles: list[float] = []
    dists: list[float] = []
    for lineno, line in rows[1:]:
        fields = next(csv.reader(io.StringIO(line)))
        if len(fields) > len(header):
            raise ShapeError(
                f"{where}: line {lineno}: {len(fields)} columns, the header has {len(header)}"
            )
        values = []
        for col, idx in ((angle_col, ia), ("distance_m", idist)):
            if idx >= len(fields) or not fields[idx].strip():
                raise ShapeError(f"{where}: line {lineno}, column {col!r}: missing value")
            raw = fields[idx].strip()
            try:
                v = float(raw)
            except ValueError:
                raise ShapeError(
                    f"{where}: line {lineno}, column {col!r}: not a number: {raw!r}"
                ) from None
            if not math.isfinite(v):
                raise ShapeError(f"{where}: line {lineno}, column {col!r}: not finite: {raw!r}")
            limit = 720.0 if col == "beta_deg" else 4.0 * math.pi
            if col != "distance_m" and abs(v) > limit:
                raise ShapeError(
                    f"{where}: line {lineno}, column {col!r}: a bearing within ±{limit:g}, "
                    f"got {raw!r}"
                )
            if col == "distance_m" and not v > 0:
                raise ShapeError(
                    f"{where}: line {lineno}, column 'distance_m': must be > 0, got {raw!r}"
                )
            values.append(v)
        angles.append(values[0])
        dists.append(values[1])
    if len(angles) < 3:
        raise ShapeError(f"{where}: at least 3 samples are needed, got {len(angles)}")
    beta = np.radians(angles) if has_deg else np.asarray(angles, dtype=np.float64)
    return from_points(beta, np.asarray(dists), count=count, where=where)
