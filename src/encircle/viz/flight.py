"""Plots and animations of simulated flights (matplotlib ``Figure`` objects, no pyplot).

* :func:`plot_paths` — the paths of every drone over the shape, seen from above (north up,
  east right), like the paper's Figs. 15–19;
* :func:`plot_min_distance` — each drone's distance to its nearest neighbour over time,
  with the avoidance threshold and the safety radius, like Fig. 20;
* :func:`plot_formation` — formation error and fleet size over time, events marked;
* :func:`save_gif` — an animated top view (PillowWriter).

Every writer goes through :func:`encircle._io.atomic_output_path`.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from pathlib import Path

import matplotlib

matplotlib.use("Agg")

import numpy as np
from matplotlib.animation import FuncAnimation, PillowWriter
from matplotlib.artist import Artist
from matplotlib.axes import Axes
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.patches import Circle
from numpy.typing import NDArray

from encircle._io import atomic_output_path
from encircle.shapes import AnyShape, Shape
from encircle.sim.world import SimResult

FloatArray = NDArray[np.float64]


def _save(fig: Figure, path: str | Path, dpi: int = 120) -> None:
    FigureCanvasAgg(fig)
    with atomic_output_path(path) as tmp:
        fig.savefig(tmp, dpi=dpi, format=Path(path).suffix.lstrip(".") or "png")


def shape_outline(shape: AnyShape, samples: int = 720) -> FloatArray:
    """The posed shape's closed outline (samples + 1, 3) m NED relative to C."""
    beta = np.linspace(0.0, 2.0 * math.pi, samples + 1)
    return np.asarray(shape.points_ned(beta))


def draw_shape(
    ax: Axes,
    shape: AnyShape,
    *,
    label: str = "shape (Fourier)",
    color: str = "tab:red",
    offset: FloatArray | None = None,
    style: str = "-",
) -> None:
    """Draw the top view of ``shape`` (east on x, north on y) and the point C."""
    pts = shape_outline(shape)
    if offset is not None:
        pts = pts + offset
    ax.plot(pts[:, 1], pts[:, 0], style, color=color, lw=1.6, label=label, zorder=2)


def _drone_tracks(result: SimResult) -> dict[int, NDArray[np.int64]]:
    tr = result.trajectory
    order = np.argsort(tr.drone, kind="stable")
    ids, starts = np.unique(tr.drone[order], return_index=True)
    groups = np.split(order, starts[1:])
    return {int(d): g for d, g in zip(ids, groups, strict=True)}


def plot_paths(
    result: SimResult,
    path: str | Path,
    *,
    title: str | None = None,
    t_from: float | None = None,
    t_to: float | None = None,
    show_signature: Shape | None = None,
) -> None:
    """Top view of every drone's path over the shape (Figs. 15–19 style) to ``path`` (PNG).

    ``t_from``/``t_to`` restrict the time window; ``show_signature`` also draws the
    exact signature (before Fourier truncation) in blue, as the paper's figures do.
    """
    fig = Figure(figsize=(7.5, 7.0))
    ax = fig.add_subplot(1, 1, 1)
    tr = result.trajectory
    if show_signature is not None:
        draw_shape(ax, show_signature, label="signature", color="tab:blue", style="--")
    draw_shape(ax, result.shape, label="approximated shape (start)")
    moved = bool(np.any(result.final_offset_ned != 0.0))
    if result.final_shape.pose != result.shape.pose or moved:
        draw_shape(
            ax,
            result.final_shape,
            label="approximated shape (new pose)",
            color="tab:pink",
            offset=result.final_offset_ned,
        )
        if moved:
            ax.plot(
                [result.final_offset_ned[1]],
                [result.final_offset_ned[0]],
                "+",
                color="tab:pink",
                ms=12,
                mew=2,
                label="new reference point",
            )
    cmap = matplotlib.colormaps["viridis"]
    tracks = _drone_tracks(result)
    for k, (_drone, idx) in enumerate(sorted(tracks.items())):
        t = tr.time_s[idx]
        sel = np.ones(len(idx), dtype=bool)
        if t_from is not None:
            sel &= t >= t_from
        if t_to is not None:
            sel &= t <= t_to
        if not np.any(sel):
            continue
        p = tr.position_ned[idx][sel]
        color = cmap(k / max(1, len(tracks) - 1))
        ax.plot(p[:, 1], p[:, 0], "-", color=color, lw=0.7, alpha=0.8, zorder=3)
        ax.plot(p[0, 1], p[0, 0], "s", color=color, ms=3, zorder=4)
        ax.plot(p[-1, 1], p[-1, 0], "o", color="black", ms=4.5, zorder=5)
    for pos, radius in result.obstacles:
        ax.add_patch(Circle((pos[1], pos[0]), radius, color="tab:gray", alpha=0.5, zorder=1))
    ax.plot([0], [0], "+", color="black", ms=12, mew=2, label="reference point C")
    ax.plot([], [], "k-", lw=0.7, label="drone paths")
    ax.plot([], [], "s", color="tab:green", ms=3, label="takeoff / window start")
    ax.plot([], [], "o", color="black", ms=4.5, label="final positions")
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("east (m)")
    ax.set_ylabel("north (m)")
    ax.grid(True, alpha=0.3)
    ax.legend(loc="upper right", fontsize=8, framealpha=0.85)
    s = result.summary
    ax.set_title(
        title
        or (
            f"{s['drones_final']} drones at the end; formation error RMS "
            f"{_fmt(s['formation_error_m']['rms'])} m"
        )
    )
    _save(fig, path)


def _fmt(v: float | None) -> str:
    if v is None or not math.isfinite(v):
        return "n/a"
    return f"{v:.2f}"


def plot_min_distance(
    result: SimResult,
    path: str | Path,
    *,
    threshold_m: float,
    safety_radius_m: float,
    paper_min_m: float | None = None,
    title: str | None = None,
    max_drones: int = 12,
) -> None:
    """Nearest-neighbour distance of each drone over time (Fig. 20 style) to ``path``.

    Up to ``max_drones`` individual curves, plus the fleet minimum; the threshold D̄ and
    the safety radius as horizontal lines; ``paper_min_m`` marks the paper's figure.
    """
    fig = Figure(figsize=(8.0, 4.8))
    ax = fig.add_subplot(1, 1, 1)
    tr = result.trajectory
    tracks = _drone_tracks(result)
    for drone, idx in sorted(tracks.items())[:max_drones]:
        d = tr.nearest_m[idx]
        ax.plot(tr.time_s[idx], np.where(np.isfinite(d), d, np.nan), lw=0.9, label=f"drone {drone}")
    t, v = result.min_separation_series
    if len(t):
        ax.plot(
            t,
            np.where(np.isfinite(v), v, np.nan),
            color="0.35",
            lw=4.0,
            alpha=0.35,
            zorder=1,
            label="fleet minimum",
        )
    ax.axhline(
        threshold_m, color="tab:orange", ls="--", label=f"avoidance threshold {threshold_m:g} m"
    )
    ax.axhline(
        safety_radius_m, color="tab:red", ls=":", label=f"safety radius {safety_radius_m:g} m"
    )
    ours = result.summary["min_separation_m"]
    if paper_min_m is not None:
        ax.axhline(
            paper_min_m,
            color="tab:purple",
            ls="-.",
            lw=1.0,
            label=f"paper's minimum {paper_min_m:g} m",
        )
    ax.set_xlabel("time (s)")
    ax.set_ylabel("distance to the nearest other drone (m)")
    finite = v[np.isfinite(v)] if len(v) else np.zeros(0)
    top = max(threshold_m * 2.5, float(np.percentile(finite, 95)) if len(finite) else 10.0)
    ax.set_ylim(0, top)
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=7, ncol=2, loc="upper right", framealpha=0.85)
    ax.set_title(title or f"Minimum inter-drone distance (ours: {_fmt(ours)} m)")
    _save(fig, path)


def plot_formation(result: SimResult, path: str | Path, *, title: str | None = None) -> None:
    """Formation error (max, median over drones) and fleet size over time, events marked."""
    tr = result.trajectory
    fig = Figure(figsize=(8.0, 4.8))
    ax = fig.add_subplot(1, 1, 1)
    if len(tr.time_s):
        times, inverse = np.unique(tr.time_s, return_inverse=True)
        err = np.linalg.norm(tr.position_ned - tr.target_ned, axis=1)
        err = np.where(np.isfinite(err), err, np.nan)
        mx = np.full(len(times), np.nan)
        med = np.full(len(times), np.nan)
        count = np.bincount(inverse, minlength=len(times))
        order = np.argsort(inverse, kind="stable")
        splits = np.split(err[order], np.cumsum(count)[:-1])
        for k, e in enumerate(splits):
            if np.any(np.isfinite(e)):
                mx[k] = np.nanmax(e)
                med[k] = np.nanmedian(e)
        ax.semilogy(times, mx, color="tab:red", lw=1.2, label="max over drones")
        ax.semilogy(times, med, color="tab:blue", lw=1.2, label="median over drones")
        ax2 = ax.twinx()
        ax2.step(times, count, where="post", color="tab:gray", lw=1.0)
        ax.plot([], [], color="tab:gray", lw=1.0, label="drones flying (right axis)")
        ax2.set_ylabel("drones flying")
        ax2.set_ylim(0, max(count.max() * 1.3, 1))
    for t, what in result.events:
        ax.axvline(t, color="black", ls=":", lw=0.8)
        ax.text(
            t,
            1.02,
            what,
            rotation=0,
            fontsize=7,
            transform=ax.get_xaxis_transform(),
            ha="left",
            va="bottom",
        )
    ax.axhline(0.5, color="tab:green", ls="--", lw=0.8, label="0.5 m")
    ax.set_xlabel("time (s)")
    ax.set_ylabel("distance to own target (m)")
    ax.grid(True, alpha=0.3, which="both")
    ax.legend(fontsize=8, loc="upper right")
    ax.set_title(title or "Formation error over time", pad=18)
    _save(fig, path)


def save_gif(
    result: SimResult,
    path: str | Path,
    *,
    fps: int = 10,
    frame_dt_s: float = 0.5,
    max_frames: int = 160,
    trail_s: float = 6.0,
) -> int:
    """Animated top view (GIF via PillowWriter); returns the number of frames written."""
    tr = result.trajectory
    if len(tr.time_s) == 0:
        raise ValueError("nothing was logged; cannot animate")
    times = np.unique(tr.time_s)
    step = max(frame_dt_s, (times[-1] - times[0]) / max_frames)
    frames = np.arange(times[0], times[-1] + 1e-9, step)
    frame_times = times[np.searchsorted(times, frames).clip(0, len(times) - 1)]
    fig = Figure(figsize=(5.5, 5.5))
    FigureCanvasAgg(fig)
    ax = fig.add_subplot(1, 1, 1)
    draw_shape(ax, result.shape, label="shape")
    if result.final_shape.pose != result.shape.pose or np.any(result.final_offset_ned != 0.0):
        draw_shape(
            ax,
            result.final_shape,
            label="new pose",
            color="tab:pink",
            offset=result.final_offset_ned,
        )
    for pos, radius in result.obstacles:
        ax.add_patch(Circle((pos[1], pos[0]), radius, color="tab:gray", alpha=0.5))
    ax.plot([0], [0], "k+", ms=10, mew=2)
    all_p = tr.position_ned
    pad = 5.0
    ax.set_xlim(all_p[:, 1].min() - pad, all_p[:, 1].max() + pad)
    ax.set_ylim(all_p[:, 0].min() - pad, all_p[:, 0].max() + pad)
    ax.set_aspect("equal")
    ax.set_xlabel("east (m)")
    ax.set_ylabel("north (m)")
    ax.grid(True, alpha=0.3)
    trails = ax.scatter([], [], s=4.0, c="tab:blue", alpha=0.25, linewidths=0)
    dots = ax.scatter([], [], s=22, c="black", zorder=5)
    label = ax.set_title("")

    def draw(k: int) -> Iterable[Artist]:
        t = frame_times[k]
        now = tr.time_s == t
        recent = (tr.time_s <= t) & (tr.time_s > t - trail_s)
        dots.set_offsets(np.stack([tr.position_ned[now, 1], tr.position_ned[now, 0]], axis=1))
        trails.set_offsets(
            np.stack([tr.position_ned[recent, 1], tr.position_ned[recent, 0]], axis=1)
        )
        label.set_text(f"t = {t:5.1f} s   drones: {int(np.count_nonzero(now))}")
        return dots, trails, label

    anim = FuncAnimation(fig, draw, frames=len(frame_times), blit=False)
    with atomic_output_path(path) as tmp:
        anim.save(str(tmp), writer=PillowWriter(fps=fps), dpi=80)
    return len(frame_times)


def signature_points(kind: str, shape: AnyShape, samples: int = 720) -> FloatArray:
    """The exact built-in signature ``kind`` under ``shape``'s pose, (samples + 1, 3) m NED."""
    from encircle.shapes.signatures import evaluate
    from encircle.shapes.transforms import bearing_directions, rotate_vectors

    beta = np.linspace(0.0, 2.0 * math.pi, samples + 1)
    pose = shape.pose
    d = pose.scale * evaluate(kind, np.mod(beta - pose.rotation_rad, 2.0 * math.pi))
    u = bearing_directions(beta)
    if pose.tilt_angle_rad != 0.0:
        u = rotate_vectors(pose.quaternion, u)
    return np.asarray(d[:, None] * u)


def plot_formation_panels(
    runs: Sequence[tuple[str, SimResult, float]], path: str | Path, *, title: str
) -> None:
    """Figs. 15–16: one column per shape; top: up to the removal time, bottom: after it."""
    fig = Figure(figsize=(4.2 * len(runs), 8.4))
    tr_axes = []
    for col, (kind, result, t_split) in enumerate(runs):
        for row in range(2):
            ax = fig.add_subplot(2, len(runs), row * len(runs) + col + 1)
            tr_axes.append(ax)
            draw_shape(ax, result.shape, label="approximated shape")
            tr = result.trajectory
            tracks = _drone_tracks(result)
            last_t = t_split if row == 0 else float(tr.time_s.max())
            for idx in tracks.values():
                t = tr.time_s[idx]
                sel = (t <= t_split) if row == 0 else (t >= t_split)
                if not np.any(sel):
                    continue
                p = tr.position_ned[idx][sel]
                ax.plot(p[:, 1], p[:, 0], "-", color="tab:blue", lw=0.5, alpha=0.6)
                if abs(t[sel][-1] - last_t) < 0.2:
                    ax.plot(p[-1, 1], p[-1, 0], "o", color="black", ms=4)
            at = tr.time_s == tr.time_s[np.argmin(np.abs(tr.time_s - last_t))]
            count = int(np.count_nonzero(at))
            ax.plot([0], [0], "k+", ms=9, mew=1.5)
            ax.set_aspect("equal", adjustable="datalim")
            ax.grid(True, alpha=0.3)
            ax.set_xlabel("east (m)")
            ax.set_ylabel("north (m)")
            phase = f"t ≤ {t_split:g} s" if row == 0 else f"after removal (t ≥ {t_split:g} s)"
            ax.set_title(f"{kind}: {count} drones, {phase}", fontsize=9)
    fig.suptitle(title)
    fig.tight_layout()
    _save(fig, path)


def plot_border(
    result: SimResult, kind: str, path: str | Path, *, title: str, t_from: float
) -> None:
    """Figs. 17–19: signature (blue), approximated shape (red/pink), drone path (black)."""
    fig = Figure(figsize=(6.5, 6.5))
    ax = fig.add_subplot(1, 1, 1)
    sig = signature_points(kind, result.shape)
    ax.plot(sig[:, 1], sig[:, 0], "-", color="tab:blue", lw=1.2, label="signature shape")
    rotated = result.shape.pose.rotation_rad != 0.0 or result.shape.pose.tilt_angle_rad != 0.0
    draw_shape(
        ax,
        result.shape,
        color="tab:pink" if rotated else "tab:red",
        label="rotated approximated shape" if rotated else "approximated shape",
        style="--",
    )
    tr = result.trajectory
    sel = tr.time_s >= t_from
    ax.plot(
        tr.position_ned[sel, 1],
        tr.position_ned[sel, 0],
        "-",
        color="black",
        lw=0.9,
        label="drone path",
    )
    ax.plot([0], [0], "k+", ms=10, mew=2, label="reference point C")
    ax.set_aspect("equal", adjustable="datalim")
    ax.grid(True, alpha=0.3)
    ax.set_xlabel("east (m)")
    ax.set_ylabel("north (m)")
    ax.legend(fontsize=8, loc="upper right")
    ax.set_title(title, fontsize=10)
    _save(fig, path)
