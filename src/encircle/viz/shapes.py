"""Plots of shapes: design summary, and the paper's Figs. 12, 13, A3 and 14.

All functions build a :class:`matplotlib.figure.Figure` (no pyplot, no global state) and
return it; :func:`figure_png` renders one to PNG bytes for an atomic write.
"""

from __future__ import annotations

import io
import math
from collections.abc import Mapping, Sequence

import numpy as np
from matplotlib.axes import Axes
from matplotlib.figure import Figure
from numpy.typing import NDArray

from encircle.shapes import Design, Pose, Shape
from encircle.shapes.elliptic import EllipticDesign
from encircle.shapes.fourier import Harmonics

_DENSE = 2000


def figure_png(fig: Figure, dpi: int = 110) -> bytes:
    """Render ``fig`` to PNG bytes."""
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=dpi, bbox_inches="tight")
    return buf.getvalue()


def _closed(beta: NDArray[np.float64], d: NDArray[np.float64]) -> tuple[NDArray[np.float64], ...]:
    """East/north coordinates of a closed planar curve for plotting (x east, y north)."""
    order = np.argsort(np.mod(beta, 2 * math.pi))
    b = np.concatenate([beta[order], beta[order][:1]])
    r = np.concatenate([d[order], d[order][:1]])
    return r * np.sin(b), r * np.cos(b)


def plot_design(design: Design, title: str = "") -> Figure:
    """Signature vs retrieved d(β), the retrieved shape in the plane, and the spectrum.

    Distances in metres (the pose's scale applied); the shape panel is the planar
    (untilted) shape, east to the right and north up, C at the origin.
    """
    shape = design.shape
    scale = shape.pose.scale
    sig = design.signature
    fig = Figure(figsize=(15, 4.6), layout="constrained")
    ax1, ax2, ax3 = fig.subplots(1, 3, width_ratios=[1.4, 1.0, 1.2])
    dense = np.linspace(0.0, 2 * math.pi, _DENSE, endpoint=False)
    planar = shape.with_pose(Pose(scale=scale, rotation_rad=0.0))
    ax1.plot(
        np.degrees(sig.sample_beta), scale * sig.sample_distance, ".", ms=2.5, label="signature"
    )
    ax1.plot(np.degrees(dense), planar.distance(dense), "-", lw=1.1, label="retrieved")
    ax1.set_xlabel("bearing β (deg, from north towards east)")
    ax1.set_ylabel("distance d(β) (m)")
    ax1.set_xlim(0, 360)
    how = shape.method + (" + Lanczos" if design.smoothed else "")
    ax1.set_title(f"signature and retrieval ({how}), mean rel. error {design.error.percent:.3g} %")
    ax1.legend(loc="best")
    ax1.grid(alpha=0.3)
    e0, n0 = _closed(sig.sample_beta, scale * sig.sample_distance)
    posed = shape.with_pose(Pose(scale=scale, rotation_rad=shape.pose.rotation_rad))
    e1, n1 = _closed(dense, posed.distance(dense))
    ax2.plot(e0, n0, "-", lw=2.5, alpha=0.35, label="signature")
    ax2.plot(
        e1, n1, "-", lw=1.1, label="retrieved (rotated)" if shape.pose.rotation_rad else "retrieved"
    )
    ax2.plot([0], [0], "k+", ms=10, label="reference C")
    ax2.set_aspect("equal")
    ax2.set_xlabel("east (m)")
    ax2.set_ylabel("north (m)")
    ax2.set_title("planar shape around C")
    ax2.legend(loc="upper center", bbox_to_anchor=(0.5, -0.14), ncol=3, fontsize=8)
    ax2.grid(alpha=0.3)
    _spectrum(ax3, design.spectrum, shape.harmonics, scale)
    if title:
        fig.suptitle(title)
    return fig


def plot_elliptic_design(design: EllipticDesign, title: str = "", drones: int = 0) -> Figure:
    """Input contour vs elliptic reconstruction in the plane, and the descriptor sizes.

    Metres (the pose's scale applied), east to the right and north up, C at the origin;
    the curve's start is marked, and with ``drones`` > 0 the arc-spaced slots too.
    """
    shape = design.shape
    scale = shape.pose.scale
    flat = shape.with_pose(Pose(scale=scale, rotation_rad=shape.pose.rotation_rad))
    fig = Figure(figsize=(11, 4.8), layout="constrained")
    ax1, ax2 = fig.subplots(1, 2, width_ratios=[1.2, 1.0])
    c, s_ = math.cos(shape.pose.rotation_rad), math.sin(shape.pose.rotation_rad)
    rot = np.array([[c, -s_], [s_, c]])
    contour = scale * np.vstack([design.contour, design.contour[:1]]) @ rot.T
    curve = flat.planar_polyline(_DENSE)
    curve = np.vstack([curve, curve[:1]])
    ax1.plot(contour[:, 1], contour[:, 0], "-", lw=2.5, alpha=0.35, label="input contour")
    ax1.plot(
        curve[:, 1], curve[:, 0], "-", lw=1.1, label=f"reconstruction ({len(shape.harmonics)})"
    )
    ax1.plot([curve[0, 1]], [curve[0, 0]], "o", ms=5, color="C3", label="curve start")
    if drones > 0:
        slots = flat.planar_points(flat.arc_parameters(np.arange(drones) / drones))
        ax1.plot(slots[:, 1], slots[:, 0], "^", ms=5, color="C2", label=f"{drones} arc slots")
    ax1.plot([0], [0], "k+", ms=10, label="reference C")
    ax1.set_aspect("equal")
    ax1.set_xlabel("east (m)")
    ax1.set_ylabel("north (m)")
    ax1.set_title(
        f"elliptic descriptors, boundary error mean {100 * design.error.rel_mean:.3g} %, "
        f"max {100 * design.error.rel_max:.3g} %"
    )
    ax1.legend(loc="upper center", bbox_to_anchor=(0.5, -0.12), ncol=3, fontsize=8)
    ax1.grid(alpha=0.3)
    amp = design.spectrum.amplitude * scale
    kept_amp = shape.harmonics.amplitude * scale
    keep = np.isin(design.spectrum.index, shape.harmonics.index)
    both = np.concatenate([amp, kept_amp])
    floor = max(float(both[both > 0].min()) if np.any(both > 0) else 1e-16, 1e-16)
    ax2.semilogy(
        design.spectrum.index[~keep],
        np.maximum(amp[~keep], floor),
        ".",
        ms=2.5,
        color="0.6",
        label="dropped",
    )
    ax2.semilogy(
        shape.harmonics.index,
        np.maximum(kept_amp, floor),
        ".",
        ms=3.5,
        color="C3",
        label=f"kept ({len(shape.harmonics)})",
    )
    ax2.set_xlabel("harmonic n")
    ax2.set_ylabel("ellipse semi-major axis (m)")
    ax2.set_title(f"descriptor sizes (corner weight μ = {design.corner_weight:g})")
    ax2.legend(loc="best")
    ax2.grid(alpha=0.3, which="both")
    if title:
        fig.suptitle(title)
    return fig


def _spectrum(ax: Axes, spectrum: Harmonics, kept: Harmonics, scale: float) -> None:
    """Cosine amplitudes (m) of every analysed harmonic, the kept ones highlighted."""
    amp = spectrum.amplitude * scale
    floor = max(float(amp[amp > 0].min()) if np.any(amp > 0) else 1e-16, 1e-16)
    keep = np.isin(spectrum.index, kept.index)
    ax.semilogy(
        spectrum.index[~keep],
        np.maximum(amp[~keep], floor),
        ".",
        ms=2.5,
        color="0.6",
        label="dropped",
    )
    ax.semilogy(
        spectrum.index[keep],
        np.maximum(kept.amplitude * scale, floor),
        ".",
        ms=3.5,
        color="C3",
        label=f"kept ({len(kept)})",
    )
    ax.set_xlabel("harmonic n")
    ax.set_ylabel("cosine amplitude w·|aₙ| (m)")
    ax.set_title("spectrum")
    ax.legend(loc="best")
    ax.grid(alpha=0.3, which="both")


def plot_error_vs_parameter(
    rows: Mapping[str, Sequence[Mapping[str, float]]], title: str = ""
) -> Figure:
    """Fig. 12: mean relative error (%) against the curve factor n, paper vs this code.

    rows: {"peanut": [{"coeff", "paper_percent", "paper_method_percent",
    "exact_percent"}, ...], "star": [...]}.
    """
    fig = Figure(figsize=(11, 4.3), layout="constrained")
    axes = fig.subplots(1, len(rows))
    for ax, (name, data) in zip(np.atleast_1d(axes), rows.items(), strict=True):
        x = [r["coeff"] for r in data]
        ax.plot(
            x, [r["paper_percent"] for r in data], "ko", mfc="none", ms=8, label="published (paper)"
        )
        ax.plot(
            x,
            [r["paper_method_percent"] for r in data],
            "C1s-",
            ms=4,
            label="eq. (3) literally (method=paper)",
        )
        ax.plot(x, [r["exact_percent"] for r in data], "C0^-", ms=4, label="exact real series")
        ax.set_yscale("log")
        ax.set_xlabel("curve factor n")
        ax.set_ylabel("mean relative error (%)")
        ax.set_title(f"{name}: 1000 samples, 250 harmonics")
        ax.grid(alpha=0.3, which="both")
        ax.legend(loc="best", fontsize=8)
    fig.suptitle(title or "Fig. 12 — retrieval error against the curve factor (Tables A1, A2)")
    return fig


def plot_error_vs_harmonics(
    rows: Sequence[Mapping[str, object]], shapes: Sequence[str], title: str = ""
) -> Figure:
    """Fig. 13: mean relative error (%) against the number of harmonics, per shape."""
    fig = Figure(figsize=(15, 4.2), layout="constrained")
    axes = fig.subplots(1, len(shapes), sharey=False)
    for ax, name in zip(np.atleast_1d(axes), shapes, strict=True):
        data = [r for r in rows if r["shape"] == name]
        x = [float(str(r["harmonics"])) for r in data]
        for key, style, label in (
            ("paper_percent", "ko", "published"),
            ("paper_method_percent", "C1s-", "method=paper"),
            ("exact_percent", "C0^-", "exact, no smoothing"),
            ("default_percent", "C2v--", "default (exact, smoothing auto)"),
        ):
            y = [max(float(str(r[key])), 1e-12) for r in data]
            if key == "paper_percent":
                ax.plot(x, y, style, mfc="none", ms=7, label=label)
            else:
                ax.plot(x, y, style, ms=4, label=label)
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.set_xlabel("number of harmonics")
        ax.set_title(name)
        ax.grid(alpha=0.3, which="both")
    np.atleast_1d(axes)[0].set_ylabel("mean relative error (%)")
    np.atleast_1d(axes)[0].legend(loc="lower left", fontsize=8)
    fig.suptitle(title or "Fig. 13 / Table A3 — retrieval error against the number of harmonics")
    return fig


def plot_retrieval_grid(
    shapes: Mapping[str, tuple[NDArray[np.float64], NDArray[np.float64], Mapping[int, Shape]]],
    counts: Sequence[int],
    title: str = "",
) -> Figure:
    """Fig. A3: each shape (columns) retrieved with each number of harmonics (rows).

    shapes: name -> (sample_beta, sample_distance (m), {harmonics: Shape}).
    """
    ncols = len(shapes)
    fig = Figure(figsize=(2.7 * ncols, 2.6 * len(counts)), layout="constrained")
    axes = fig.subplots(len(counts), ncols, squeeze=False)
    dense = np.linspace(0.0, 2 * math.pi, _DENSE, endpoint=False)
    for j, (name, (beta, dist, by_count)) in enumerate(shapes.items()):
        e0, n0 = _closed(beta, dist)
        for i, h in enumerate(counts):
            ax = axes[i][j]
            ax.plot(e0, n0, "-", lw=2.2, color="C0", alpha=0.35)
            for method, color in (("paper", "C1"), ("exact", "C3")):
                e1, n1 = _closed(dense, by_count[h].with_method(method).distance(dense))
                ax.plot(e1, n1, "-", lw=0.9, color=color)
            ax.set_aspect("equal")
            ax.set_xticks([])
            ax.set_yticks([])
            if i == 0:
                ax.set_title(name)
            if j == 0:
                ax.set_ylabel(f"{h} harmonics")
    axes[0][0].plot([], [], "-", color="C0", alpha=0.35, lw=2.2, label="signature")
    axes[0][0].plot([], [], "-", color="C1", label="method=paper")
    axes[0][0].plot([], [], "-", color="C3", label="exact")
    axes[0][0].legend(loc="lower left", fontsize=7)
    fig.suptitle(title or "Fig. A3 — shapes retrieved with 3, 5, 10, 50 and 250 harmonics")
    return fig


def plot_transformation(
    before: Shape, after: Shape, offset_ne: tuple[float, float], title: str = ""
) -> Figure:
    """Fig. 14: a shape before and after a pose change and a translation of C (m)."""
    fig = Figure(figsize=(6.5, 6.2), layout="constrained")
    ax = fig.subplots()
    dense = np.linspace(0.0, 2 * math.pi, _DENSE, endpoint=False)
    e0, n0 = _closed(dense, before.distance(dense))
    e1, n1 = _closed(dense, after.distance(dense))
    ax.plot(
        e0,
        n0,
        "-",
        label=f"scale {before.pose.scale:g}, rotation "
        f"{math.degrees(before.pose.rotation_rad):g}°, C = (0, 0)",
    )
    ax.plot(
        e1 + offset_ne[1],
        n1 + offset_ne[0],
        "-",
        label=f"scale {after.pose.scale:g}, rotation "
        f"{math.degrees(after.pose.rotation_rad):g}°, C = ({offset_ne[0]:g}, {offset_ne[1]:g})",
    )
    ax.plot([0, offset_ne[1]], [0, offset_ne[0]], "k+", ms=10)
    ax.set_aspect("equal")
    ax.set_xlabel("east (m)")
    ax.set_ylabel("north (m)")
    ax.grid(alpha=0.3)
    ax.legend(loc="upper left", fontsize=8)
    ax.set_title(title or "Fig. 14 — astroid moved without a new DFT (phases and magnitudes)")
    return fig
