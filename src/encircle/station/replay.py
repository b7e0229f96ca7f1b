"""Replay of a recorded run: a ``simulate`` output directory or a station recording.

A replay directory holds ``trajectory.csv`` (the columns of
:data:`encircle.sim.outputs.CSV_COLUMNS`: one row per drone per sample) and either
``scenario.toml`` (written by ``encircle simulate``: reference, shape and pose events) or
``mission.toml``, or ``missions.json`` (the mission timeline written by ``encircle station
--record DIR`` beside the mission it started with).  :class:`Replay` answers
the same document as the live ``GET /api/state`` for any time of the run.
"""

from __future__ import annotations

import bisect
import io
import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from encircle._io import check_nesting
from encircle.errors import EncircleError
from encircle.geo import geodetic_to_ned, ned_to_geodetic
from encircle.mission import Mission, load_mission, mission_from_dict
from encircle.shapes.targets import slot_targets
from encircle.sim.outputs import CSV_COLUMNS
from encircle.station.view import TRAIL_POINTS, slot_target_ned

FloatArray = NDArray[np.float64]

#: Largest trajectory file a replay reads (bytes).
MAX_TRAJECTORY_BYTES = 512 * 1024 * 1024


class ReplayError(EncircleError):
    """The directory is not a replayable run."""


@dataclass
class Replay:
    """A recorded run: samples (time, drone, slot, size, NED, velocity, lat/lon/alt)."""

    directory: Path
    missions: list[tuple[float, Mission]]  # (from time s, mission), sorted
    times: FloatArray  # (T,) distinct sample times, s
    rows: FloatArray  # (R, len(CSV_COLUMNS)), sorted by time
    starts: NDArray[np.int64]  # (T + 1,) row index where each sample time starts

    @property
    def duration_s(self) -> float:
        """Last sample time (s)."""
        return float(self.times[-1]) if len(self.times) else 0.0

    def mission_at(self, t: float) -> Mission:
        """The mission in force at time ``t`` (pose events applied)."""
        keys = [m[0] for m in self.missions]
        i = max(0, bisect.bisect_right(keys, t) - 1)
        return self.missions[i][1]

    def snapshot(self, t: float) -> dict[str, Any]:
        """The state document at time ``t`` (s from the start of the run)."""
        if not len(self.times):
            raise ReplayError("the trajectory has no samples")
        t = min(max(float(t), 0.0), self.duration_s)
        k = max(0, int(np.searchsorted(self.times, t, side="right")) - 1)
        cols = {c: i for i, c in enumerate(CSV_COLUMNS)}
        block = self.rows[self.starts[k] : self.starts[k + 1]]
        mission = self.mission_at(float(self.times[k]))
        ref = mission.reference
        # trail: the same drone's positions at one-second steps before t
        k0 = max(0, int(np.searchsorted(self.times, float(self.times[k]) - TRAIL_POINTS)))
        hist = self.rows[self.starts[k0] : self.starts[k + 1]]
        drones: list[dict[str, Any]] = []
        errors: list[float] = []
        positions = []
        for row in block:
            slot, size = int(row[cols["slot"]]), int(row[cols["fleet_size"]])
            lat, lon, alt = (float(row[cols[c]]) for c in ("lat_deg", "lon_deg", "alt_m"))
            ned = geodetic_to_ned(lat, lon, alt, ref).reshape(3)
            positions.append(ned)
            err = None
            target = None
            if size > 0 and 0 <= slot < size:
                tgt = slot_target_ned(mission, slot, size)
                err = float(np.linalg.norm(ned - tgt))
                errors.append(err)
                tl, tn, ta = ned_to_geodetic(tgt, ref)
                target = {"lat": float(tl), "lon": float(tn), "alt_m": float(ta)}
            drone = int(row[cols["drone"]])
            mine = hist[hist[:, cols["drone"]] == drone]
            tt = mine[:, cols["time_s"]]
            keep = np.concatenate([[True], np.diff(np.floor(tt)) > 0]) if len(tt) else tt > 0
            trail = mine[keep][:, [cols["lat_deg"], cols["lon_deg"]]].tolist()
            vn, ve, vd = (float(row[cols[c]]) for c in ("vn_ms", "ve_ms", "vd_ms"))
            drones.append(
                {
                    "id": str(drone),
                    "slot": slot if slot >= 0 else None,
                    "fleet_size": size if size > 0 else None,
                    "lat": lat,
                    "lon": lon,
                    "alt_m": alt,
                    "ned_m": [float(v) for v in ned],
                    "velocity_ned_ms": [vn, ve, vd],
                    "speed_ms": math.sqrt(vn * vn + ve * ve + vd * vd),
                    "yaw_deg": float(row[cols["yaw_deg"]]) % 360.0,
                    "course_deg": math.degrees(math.atan2(ve, vn)) % 360.0
                    if math.hypot(vn, ve) > 0.2
                    else None,
                    "target": target,
                    "error_m": err,
                    "epoch": 0,
                    "phase": "recorded",
                    "failsafe": None,
                    "battery_pct": None,
                    "age_s": t - float(self.times[k]),
                    "last_heard": None,
                    "health": "healthy",
                    "trail": trail[-TRAIL_POINTS:],
                }
            )
        min_sep = None
        if len(positions) >= 2:
            p = np.array(positions)
            dd = np.linalg.norm(p[:, None, :] - p[None, :, :], axis=2)
            dd[np.diag_indices(len(p))] = np.inf
            min_sep = float(dd.min())
        n = len(drones)
        targets: list[dict[str, Any]] = []
        if n:
            pts = slot_targets(mission.shape, range(n), [n] * n)
            tl, tn, ta = ned_to_geodetic(pts, ref)
            targets = [
                {"slot": i, "lat": float(a), "lon": float(b), "alt_m": float(c)}
                for i, (a, b, c) in enumerate(zip(tl, tn, ta, strict=True))
            ]
        curve_b = np.linspace(0.0, 2.0 * math.pi, 180, endpoint=False)
        cl, cn, ca = ned_to_geodetic(mission.shape.points_ned(curve_b), ref)
        pose = mission.shape.pose
        return {
            "time": None,  # a recording has run time, not wall time
            "mode": "replay",
            "replay": {"t_s": float(self.times[k]), "duration_s": self.duration_s},
            "epoch": 0,
            "command_epoch": 0,
            "last_command": None,
            "reference": {"lat": ref.lat_deg, "lon": ref.lon_deg, "alt_m": ref.alt_m},
            "pose": {
                "scale_m": pose.scale,
                "rotation_deg": math.degrees(pose.rotation_rad),
                "tilt": {
                    "axis": list(pose.tilt_axis),
                    "angle_deg": math.degrees(pose.tilt_angle_rad),
                },
            },
            "shape": {
                "source": {"kind": "replay", "directory": self.directory.name},
                "curve": np.column_stack([cl, cn, ca]).tolist(),
                "targets": targets,
            },
            "fleet": {
                "size": n,
                "reported_size": n,
                "formation_rms_m": math.sqrt(sum(e * e for e in errors) / len(errors))
                if errors
                else None,
                "formation_max_m": max(errors) if errors else None,
                "spacing_error_deg": None,
                "min_separation_m": min_sep,
                "messages_per_s": 0.0,
                "accepted": 0,
                "rejected": 0,
                "rejected_by_reason": {},
                "adopted": n,
            },
            "drones": drones,
            "alarms": [],
        }


def _load_missions_json(path: Path) -> list[tuple[float, Mission]]:
    """The station recording's mission timeline: [{"t_s": float, "mission": {...}}, ...]."""
    try:
        text = path.read_text(encoding="utf-8")
        check_nesting(text, "json", str(path), ReplayError)
        doc = json.loads(text)
        out = [
            (float(e["t_s"]), mission_from_dict(e["mission"], f"{path}[{i}]"))
            for i, e in enumerate(doc)
        ]
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise ReplayError(f"{path}: not a mission timeline ({exc})") from None
    if not out or any(not math.isfinite(t) for t, _ in out):
        raise ReplayError(f"{path}: empty or non-finite mission timeline")
    return sorted(out, key=lambda m: m[0])


def load_replay(directory: str | Path) -> Replay:
    """Read a replay directory (see the module docstring); raises ReplayError."""
    d = Path(directory)
    traj = d / "trajectory.csv"
    if not traj.is_file():
        raise ReplayError(f"{d}: no trajectory.csv (need a simulate output or a recording)")
    missions: list[tuple[float, Mission]]
    if (d / "missions.json").is_file():
        missions = _load_missions_json(d / "missions.json")
    elif (d / "mission.toml").is_file():
        missions = [(0.0, load_mission(d / "mission.toml"))]
    elif (d / "scenario.toml").is_file():
        from encircle.sim.scenario import load_scenario

        try:
            sc = load_scenario(d / "scenario.toml")
        except EncircleError as exc:
            raise ReplayError(f"{d}: {exc}") from None
        base = Mission(sc.reference, sc.shape, {"kind": "scenario", "name": sc.name})
        missions = [(0.0, base)]
        for ev in sorted(sc.events, key=lambda e: e.t_s):
            if ev.kind == "pose" and ev.pose is not None:
                last = missions[-1][1]
                ref = ev.reference if ev.reference is not None else last.reference
                missions.append((ev.t_s, Mission(ref, last.shape.with_pose(ev.pose), base.source)))
    else:
        raise ReplayError(f"{d}: no scenario.toml or mission.toml beside trajectory.csv")
    try:
        if traj.stat().st_size > MAX_TRAJECTORY_BYTES:
            raise ReplayError(f"{traj}: larger than {MAX_TRAJECTORY_BYTES} bytes")
        text = traj.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise ReplayError(f"{traj}: cannot read ({exc})") from None
    header, _, body = text.partition("\n")
    if tuple(h.strip() for h in header.split(",")) != CSV_COLUMNS:
        raise ReplayError(f"{traj}: header must be {','.join(CSV_COLUMNS)}")
    if not body.strip():
        raise ReplayError(f"{traj}: no samples")
    try:
        rows = np.loadtxt(io.StringIO(body), delimiter=",", ndmin=2, dtype=np.float64)
    except ValueError as exc:
        raise ReplayError(f"{traj}: not numeric CSV ({exc})") from None
    if rows.size == 0:
        raise ReplayError(f"{traj}: no samples")
    if rows.shape[1] != len(CSV_COLUMNS) or not np.all(np.isfinite(rows)):
        raise ReplayError(f"{traj}: every row needs {len(CSV_COLUMNS)} finite numbers")
    order = np.argsort(rows[:, 0], kind="stable")
    rows = rows[order]
    times, starts = np.unique(rows[:, 0], return_index=True)
    starts = np.append(starts, len(rows)).astype(np.int64)
    return Replay(d, missions, times, rows, starts)
