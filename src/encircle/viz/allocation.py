"""Plots of the allocation reproduction (paper Figures 3-6); files only (Agg, no pyplot)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from matplotlib.axes import Axes
from matplotlib.figure import Figure

from encircle._io import atomic_output_path

_STYLE = {
    "paper-static": {"color": "tab:blue", "marker": "o"},
    "paper-dynamic": {"color": "tab:orange", "marker": "s"},
    "gossip-rank": {"color": "tab:green", "marker": "^"},
}
_LOSS_ALPHA = {0.1: 0.35, 0.2: 0.5, 0.3: 0.65, 0.4: 0.8, 0.5: 1.0}


def _save(fig: Figure, path: Path) -> None:
    with atomic_output_path(path) as tmp:
        fig.savefig(tmp, dpi=120, format="png")


def _curve(ax: Axes, points: dict[str, Any], label: str, key: str = "mean", **kw: Any) -> None:
    xs = [float(x) for x in points]
    ys = [points[x][key] for x in points]
    errs = [points[x].get("std") or 0.0 for x in points] if key == "mean" else None
    ax.errorbar(xs, ys, yerr=errs, capsize=2, label=label, **kw)


def plot_figure3(doc: dict[str, Any], path: Path) -> None:
    """Broadcasts per drone to consensus without loss vs N, with the paper's 2.5."""
    fig = Figure(figsize=(7, 4.5))
    ax = fig.add_subplot()
    for proto, pts in doc["figures"]["figure_3"].items():
        _curve(ax, pts, proto, **_STYLE[proto])
    for proto, pts in doc.get("timing_models", {}).get("figure_3_threaded", {}).items():
        _curve(ax, pts, f"{proto}, threaded timing", ls="--", mfc="none", **_STYLE[proto])
    ax.axhline(2.5, color="k", ls="--", lw=1, label="paper (Fig. 3): ≈ 2.5 per drone")
    ax.axhline(1.0, color="grey", ls=":", lw=1, label="floor: 1 per drone")
    ax.set_xlabel("number of drones N")
    ax.set_ylabel("broadcasts per drone to consensus")
    ax.set_title(f"Figure 3 - no loss ({doc['runs_per_point']} runs per point, mean ± sd)")
    ax.set_ylim(bottom=0)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    _save(fig, path)


def plot_figure4(doc: dict[str, Any], path: Path) -> None:
    """Broadcasts per drone to consensus at 10-50 % loss vs N, one panel per protocol."""
    data = doc["figures"]["figure_4"]
    fig = Figure(figsize=(11, 4.5))
    axes = fig.subplots(1, len(data), sharey=True)
    for ax, (proto, by_loss) in zip(axes, data.items(), strict=True):
        for loss, pts in by_loss.items():
            _curve(
                ax,
                pts,
                f"{float(loss) * 100:.0f} % loss",
                alpha=_LOSS_ALPHA.get(float(loss), 1.0),
                **_STYLE[proto],
            )
        ax.axhline(7.0, color="k", ls="--", lw=1, label="paper at 50 %: ≈ 2.5 + 4.5")
        ax.axhline(3.0, color="tab:red", ls=":", lw=1, label="target: 3.0 at 50 %")
        ax.set_title(proto)
        ax.set_xlabel("number of drones N")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
    axes[0].set_ylabel("broadcasts per drone to consensus")
    axes[0].set_ylim(bottom=0)
    fig.suptitle(f"Figure 4 - lossy links ({doc['runs_per_point']} runs per point)")
    fig.tight_layout()
    _save(fig, path)


def plot_figure5(doc: dict[str, Any], path: Path) -> None:
    """Total broadcasts of a run with 0 / 5 / 10 changes vs N."""
    data = doc["figures"]["figure_5"]
    fig = Figure(figsize=(7, 4.5))
    ax = fig.add_subplot()
    dashes = {"0": "-", "5": "--", "10": ":"}
    for proto, by_c in data.items():
        for c, pts in by_c.items():
            style = dict(_STYLE[proto])
            _curve(ax, pts, f"{proto}, {c} changes", ls=dashes.get(c, "-"), **style)
    ax.set_xlabel("initial number of drones N")
    ax.set_ylabel("broadcasts per run (heartbeats excluded)")
    ax.set_title("Figure 5 - joins and leaves (half each)")
    ax.text(
        0.02,
        0.97,
        "paper: grows linearly with the number of changes",
        transform=ax.transAxes,
        va="top",
        fontsize=8,
    )
    ax.set_yscale("log")
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=7, loc="lower right")
    fig.tight_layout()
    _save(fig, path)


def plot_figure6(doc: dict[str, Any], path: Path) -> None:
    """Increase of broadcasts per run with the number of joins, and of leaves."""
    data = doc["figures"]["figure_6"]
    n = doc["points"]["fig6_n"]
    fig = Figure(figsize=(7, 4.5))
    ax = fig.add_subplot()
    for proto, by_kind in data.items():
        for kind, pts in by_kind.items():
            style = dict(_STYLE[proto])
            ls = "-" if kind == "joins" else "--"
            _curve(ax, pts, f"{proto}, {kind}", key="increase", ls=ls, **style)
    ax.set_xlabel("number of changes")
    ax.set_ylabel("extra broadcasts per run (heartbeats excluded)")
    ax.set_title(f"Figure 6 - increase by joins vs leaves (N = {n})")
    ax.text(
        0.02,
        0.97,
        "paper: the increase is mainly due to joins",
        transform=ax.transAxes,
        va="top",
        fontsize=8,
    )
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    _save(fig, path)
