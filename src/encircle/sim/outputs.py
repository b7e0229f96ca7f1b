"""Writing a simulation's outputs: trajectory CSV, summary JSON, PNG plots, optional GIF.

Everything is written into a directory that the caller got from
:func:`encircle._io.staged_output_dir`, so a failing run leaves nothing half-written.
"""

from __future__ import annotations

import io
import json
from pathlib import Path

import numpy as np

from encircle._io import atomic_write_text, jsonable
from encircle.sim.scenario import Scenario, dump_scenario
from encircle.sim.world import SimResult

CSV_COLUMNS = (
    "time_s",
    "drone",
    "slot",
    "fleet_size",
    "north_m",
    "east_m",
    "down_m",
    "vn_ms",
    "ve_ms",
    "vd_ms",
    "yaw_deg",
    "lat_deg",
    "lon_deg",
    "alt_m",
)


def trajectory_csv(result: SimResult) -> str:
    """The log as CSV text: one row per drone per sample, columns :data:`CSV_COLUMNS`.

    Positions are NED metres relative to the reference point C, velocities m/s NED, yaw in
    degrees (from north towards east), lat/lon in degrees WGS84 and alt in metres.  A slot
    or fleet size of -1 means "not yet allocated".
    """
    tr = result.trajectory
    lat, lon, alt = tr.geodetic(result.reference)
    buf = io.StringIO()
    buf.write(",".join(CSV_COLUMNS) + "\n")
    if len(tr.time_s):
        cols = np.column_stack(
            [
                tr.time_s,
                tr.drone,
                tr.slot,
                tr.fleet_size,
                tr.position_ned,
                tr.velocity_ned,
                np.degrees(tr.yaw_rad),
                lat,
                lon,
                alt,
            ]
        )
        fmt = [
            "%.2f",
            "%d",
            "%d",
            "%d",
            "%.3f",
            "%.3f",
            "%.3f",
            "%.3f",
            "%.3f",
            "%.3f",
            "%.2f",
            "%.8f",
            "%.8f",
            "%.3f",
        ]
        np.savetxt(buf, cols, fmt=fmt, delimiter=",")
    return buf.getvalue()


def write_outputs(
    result: SimResult,
    scenario: Scenario,
    out: Path,
    *,
    gif: bool = False,
    title: str | None = None,
    paper_min_m: float | None = None,
) -> list[str]:
    """Write trajectory.csv, summary.json, scenario.toml, paths.png, min_distance.png,
    formation.png (and flight.gif) into ``out``; returns the file names written."""
    from encircle.viz.flight import plot_formation, plot_min_distance, plot_paths, save_gif

    out.mkdir(parents=True, exist_ok=True)
    names = []
    atomic_write_text(out / "trajectory.csv", trajectory_csv(result))
    names.append("trajectory.csv")
    atomic_write_text(
        out / "summary.json",
        json.dumps(jsonable(result.summary), indent=2, allow_nan=False) + "\n",
    )
    names.append("summary.json")
    atomic_write_text(out / "scenario.toml", dump_scenario(scenario))
    names.append("scenario.toml")
    plot_paths(result, out / "paths.png", title=title)
    names.append("paths.png")
    plot_min_distance(
        result,
        out / "min_distance.png",
        threshold_m=scenario.avoidance.threshold_m,
        safety_radius_m=scenario.avoidance.safety_radius_m,
        paper_min_m=paper_min_m,
    )
    names.append("min_distance.png")
    plot_formation(result, out / "formation.png")
    names.append("formation.png")
    if gif:
        save_gif(result, out / "flight.gif")
        names.append("flight.gif")
    return names
