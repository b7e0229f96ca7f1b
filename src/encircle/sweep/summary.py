"""Per-cell summaries (mean, 95 % confidence interval, min/max) and plots with bands.

A *cell* is one combination of the varied parameters; its runs differ by seed only.  For
every numeric metric the summary gives the number of finite values ``n``, the mean, the
sample standard deviation, the half-width of the 95 % Student-t confidence interval of
the mean (``ci95``: the mean is in ``[mean - ci95, mean + ci95]``), min and max.
Booleans count as 0/1 (so the mean of ``success`` is a success rate).  Failed runs count
in ``failed`` and nowhere else.
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from encircle._io import atomic_output_path, atomic_write_text
from encircle.sweep.table import csv_text


def _numeric(v: Any) -> float | None:
    if isinstance(v, bool):
        return float(v)
    if isinstance(v, (int, float)) and math.isfinite(float(v)):
        return float(v)
    return None


def describe(values: Sequence[float]) -> dict[str, float | int | None]:
    """n, mean, std, ci95 (half-width, Student t), min, max of finite ``values``."""
    a = np.asarray([v for v in values if math.isfinite(v)], dtype=float)
    n = int(a.size)
    if n == 0:
        return {"n": 0, "mean": None, "std": None, "ci95": None, "min": None, "max": None}
    mean = float(a.mean())
    std = float(a.std(ddof=1)) if n > 1 else 0.0
    if n > 1:
        from scipy.stats import t

        ci = float(t.ppf(0.975, n - 1) * std / math.sqrt(n))
    else:
        ci = math.inf
    return {
        "n": n,
        "mean": mean,
        "std": std,
        "ci95": ci,
        "min": float(a.min()),
        "max": float(a.max()),
    }


def summarize_cells(
    rows: Sequence[Mapping[str, Any]], varied: Sequence[str], metrics: Sequence[str]
) -> list[dict[str, Any]]:
    """One entry per cell (in order of first appearance): its varied values, ``runs``,
    ``failed`` and, per metric, :func:`describe` plus ``nonfinite`` (runs where the metric
    was infinite or missing although the run succeeded)."""
    cells: dict[str, dict[str, Any]] = {}
    values: dict[str, dict[str, list[float]]] = {}
    for row in rows:
        cell = str(row["cell"])
        if cell not in cells:
            cells[cell] = {"cell": cell, **{k: row.get(k) for k in varied}, "runs": 0, "failed": 0}
            values[cell] = {m: [] for m in metrics}
            for m in metrics:
                cells[cell][m] = {"nonfinite": 0}
        entry = cells[cell]
        entry["runs"] += 1
        if row.get("status") != "ok":
            entry["failed"] += 1
            continue
        for m in metrics:
            v = _numeric(row.get(m))
            if v is None:
                entry[m]["nonfinite"] += 1
            else:
                values[cell][m].append(v)
    for cell, entry in cells.items():
        for m in metrics:
            entry[m] = {**describe(values[cell][m]), "nonfinite": entry[m]["nonfinite"]}
    return list(cells.values())


def summary_rows(
    cells: Sequence[Mapping[str, Any]], metrics: Sequence[str]
) -> list[dict[str, Any]]:
    """Flat rows of the summary (``metric.mean``, ``metric.ci95``, ...) for a CSV."""
    out = []
    for c in cells:
        row = {k: v for k, v in c.items() if k not in metrics}
        for m in metrics:
            for stat, v in c[m].items():
                row[f"{m}.{stat}"] = v
        out.append(row)
    return out


def write_summary(
    out: Path, cells: Sequence[Mapping[str, Any]], metrics: Sequence[str]
) -> tuple[Path, Path]:
    """``summary.json`` and ``summary.csv`` (atomic)."""
    rows = summary_rows(cells, metrics)
    cols: list[str] = []
    for r in rows:
        cols.extend(k for k in r if k not in cols)
    from encircle._io import jsonable

    atomic_write_text(
        out / "summary.json", json.dumps(jsonable(list(cells)), indent=2, allow_nan=False) + "\n"
    )
    atomic_write_text(out / "summary.csv", csv_text(rows, cols))
    return out / "summary.json", out / "summary.csv"


def _label(v: Any) -> str:
    return f"{v:g}" if isinstance(v, float) else str(v)


def plot_metrics(
    out: Path,
    cells: Sequence[Mapping[str, Any]],
    varied: Sequence[str],
    metrics: Sequence[str],
    *,
    x: str | None = None,
    name: str = "",
) -> list[str]:
    """One PNG per metric: the cell means against ``x`` (default: the first numeric
    varied parameter), one line per combination of the other varied parameters, with
    the 95 % confidence band of the mean.  Returns the file names written."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    numeric = [
        k
        for k in varied
        if all(isinstance(c.get(k), (int, float)) and not isinstance(c.get(k), bool) for c in cells)
    ]
    xkey = x if x is not None else (numeric[0] if numeric else None)
    if xkey is None or not cells:
        return []
    others = [k for k in varied if k != xkey]
    names: list[str] = []
    for m in metrics:
        if not any(c[m]["mean"] is not None for c in cells):
            continue
        groups: dict[tuple[Any, ...], list[Mapping[str, Any]]] = {}
        for c in cells:
            groups.setdefault(tuple(c.get(k) for k in others), []).append(c)
        fig, ax = plt.subplots(figsize=(6.4, 4.2))
        for gkey, members in groups.items():
            pts = sorted(
                (float(c[xkey]), c[m]["mean"], c[m]["ci95"], c[m]["min"], c[m]["max"])
                for c in members
                if c[m]["mean"] is not None
            )
            if not pts:
                continue
            xs = np.array([p[0] for p in pts])
            mean = np.array([p[1] for p in pts])
            ci = np.array([p[2] if p[2] is not None and math.isfinite(p[2]) else 0.0 for p in pts])
            label = ", ".join(f"{k}={_label(v)}" for k, v in zip(others, gkey, strict=True))
            (line,) = ax.plot(xs, mean, marker="o", label=label or None)
            ax.fill_between(xs, mean - ci, mean + ci, color=line.get_color(), alpha=0.2)
        ax.set_xlabel(xkey)
        ax.set_ylabel(m)
        runs = sum(int(c["runs"]) for c in cells) // max(1, len(cells))
        head = f"{name}: " if name else ""
        ax.set_title(f"{head}{m}, mean of {runs} runs per point, 95 % band", fontsize=10)
        ax.grid(True, alpha=0.3)
        if others:
            ax.legend(fontsize=8)
        fig.tight_layout()
        fname = f"plot_{m.replace('.', '_')}.png"
        with atomic_output_path(out / fname) as tmp:
            fig.savefig(tmp, dpi=110)
        plt.close(fig)
        names.append(fname)
    return names
