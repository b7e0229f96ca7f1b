"""Feature combinations under fuzz: random valid and near-valid invalid scenarios.

Run:  python benchmarks/fuzz_scenarios.py [--valid N] [--invalid N] [--cli-valid N]
                                          [--seed S] [--timeout-s T] [--keep DIR]
      python benchmarks/fuzz_scenarios.py --show valid|invalid SEED   (print one document)

A seeded generator writes scenario documents that mix the simulator's features: any
shape source (built-in signatures with parameters, a samples file, GeoJSON and local
polygons; polar or elliptic, bearing or arc spacing, keep-out), pose and tilt, take-off
patterns, the three protocols (gossip-rank with a ``[protocol]`` table) and ``[paper]
reproduction``, the lossy medium (loss,
delays, duplication, reordering, radio range, state on the medium or direct, step or
exact events), avoidance settings, wind and gusts (or Dryden's intensity and length),
degraded GPS (noise, bias, dropouts) and the barometer, batteries and spares with the
hand-over, and timed leaves, crashes, joins, obstacles, operator poses and border
following.  Runs are short (10-40 drones, 20-60 s simulated).

* **valid** documents are flown through :class:`encircle.sim.world.World` in this
  process (as ``encircle simulate`` does: load, warnings, the scenario's controller), a
  per-run alarm as the hang guard, and the first ``--cli-valid`` of them also through
  ``encircle simulate FILE --json --out DIR`` in a subprocess.  A valid run fails when it
  is refused, raises, times out, has a NaN or infinite metric, ends with duplicate slots
  although its geometry is feasible and its last membership change is 20 s before the
  end, or has a collision in calm air with lossless neighbour state.
* **invalid** documents are a valid one with ONE mutation: a wrong type, an out-of-range
  or non-finite value, an unknown key or table, or a contradictory combination.  Each is
  run through ``encircle simulate FILE --json --out DIR`` in a subprocess and must exit 2
  with exactly one line on stderr, no traceback, and no output directory.

* **edge** documents (``--edge``) are valid ones with 1-3 values pushed to the edge of
  their range (95 % loss, 1 mm radio range, 50 m GPS noise, 30 m/s wind, a 1 mWh
  battery, everything at t = 0, ...); they must not crash, hang or give a NaN metric.

Prints one JSON document: the command; ``runs`` (documents generated and flown, how many
valid runs the duplicate-slot check (``valid_settled``) and the calm-air collision check
(``valid_calm_lossless``) applied to, CLI runs, invalid documents by mutation family);
``failures`` by kind; ``notes`` (kinds that are not failures: metrics of the last 10 s
undefined because the fleet had not settled, an edge document refused with one line);
``details`` (each with its document index, its mutation and the first line of the
problem) and the wall time.  One process at a time; every document is deterministic in
its kind and index (``--show KIND INDEX`` prints it).
"""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import random
import shutil
import signal
import subprocess
import sys
import tempfile
import time
import traceback
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import tomli_w

ROOT = Path(__file__).resolve().parent.parent
SHAPES = ROOT / "examples" / "shapes"
PYTHON = sys.executable

Doc = dict[str, Any]

# --------------------------------------------------------------------- valid documents

BUILTIN_PARAMS: dict[str, Callable[[random.Random], dict[str, float]]] = {
    "pear": lambda r: {"offset": r.uniform(4.0, 6.0), "amplitude": r.uniform(0.0, 1.5)},
    "circle": lambda r: {},
    "ellipse": lambda r: {"a": 1.0, "b": r.uniform(0.4, 1.0)},
    "astroid": lambda r: {"n": r.uniform(0.6, 2.0)},
    "star": lambda r: {},
    "peanut": lambda r: {"n": r.uniform(0.4, 1.5)},
    "shell": lambda r: {"offset": r.uniform(2.0, 6.0)},
    "square": lambda r: {"low": 1.0, "high": r.uniform(1.2, 2.0)},
    "cardioid": lambda r: {"k": r.uniform(0.0, 0.7)},
}


def _shape(r: random.Random) -> tuple[Doc, Doc | None]:
    """A ``[shape]`` table and, for a local-metres polygon, the ``[reference]`` it needs."""
    source = r.choices(["builtin", "polygon", "samples"], weights=[6, 3, 1])[0]
    shape: Doc = {}
    reference: Doc | None = None
    if source == "builtin":
        kind = r.choice(sorted(BUILTIN_PARAMS))
        shape["kind"] = kind
        if r.random() < 0.5:
            params = BUILTIN_PARAMS[kind](r)
            if params:
                shape["params"] = params
        shape["scale_m"] = round(r.uniform(14.0, 35.0) / (3.0 if kind == "shell" else 1.0), 2)
        if r.random() < 0.25:
            shape["shape_kind"] = r.choice(["polar", "elliptic"])
    elif source == "polygon":
        name = r.choice(["fingers.geojson", "site.geojson", "star_polygon.json"])
        shape["polygon"] = str(SHAPES / name)
        if name == "star_polygon.json":
            reference = {"lat": round(r.uniform(-60, 60), 4), "lon": round(r.uniform(-170, 170), 4)}
            reference["alt_m"] = 100.0
            shape["scale_m"] = round(r.uniform(0.2, 0.35), 3)
        elif name == "site.geojson":
            shape["scale_m"] = round(r.uniform(0.08, 0.14), 3)
        elif r.random() < 0.5:
            shape["scale_m"] = round(r.uniform(0.4, 0.8), 3)
        if r.random() < 0.2 and name != "fingers.geojson":
            shape["shape_kind"] = r.choice(["polar", "elliptic"])
    else:
        shape["samples"] = str(SHAPES / "plume_samples.csv")
        shape["scale_m"] = round(r.uniform(0.004, 0.008), 4)
    if r.random() < 0.6:
        if r.random() < 0.7:
            few = source == "samples"  # 40 samples: at most 20 harmonics (Nyquist)
            shape["harmonics"] = r.choice([4, 8, 16] if few else [4, 8, 16, 40, 100, 250])
        else:
            shape["threshold"] = r.choice([1e-4, 1e-3, 1e-2])
    elliptic = shape.get("shape_kind") == "elliptic" or "fingers" in shape.get("polygon", "")
    if r.random() < 0.4:
        shape["spacing"] = "arc" if elliptic else r.choice(["bearing", "arc"])
    if r.random() < 0.3:
        shape["keep_out"] = r.random() < 0.6
    if r.random() < 0.2:
        shape["keep_out_margin_m"] = round(r.uniform(0.0, 5.0), 2)
    if r.random() < 0.4:
        shape["rotation_deg"] = round(r.uniform(-360, 360), 1)
    if r.random() < 0.3:
        axis = [round(r.uniform(-1, 1), 2) for _ in range(3)]
        if math.hypot(*axis) < 0.1:
            axis = [1.0, 0.0, 0.0]
        shape["tilt"] = {"axis": axis, "angle_deg": round(r.uniform(-12, 12), 1)}
    return shape, reference


def _events(
    r: random.Random, drones: int, duration: float, protocol: str | None, paper: bool
) -> list[Doc]:
    """Timed events that keep at least 2 drones flying; ``paper-dynamic``'s rules held."""
    dynamic = protocol == "paper-dynamic" or (paper and protocol is None)
    present = list(range(drones))
    next_id = drones
    out: list[Doc] = []
    times = sorted(round(r.uniform(0.0, duration * 0.75), 1) for _ in range(r.randint(0, 4)))
    last_leave = -10.0
    for t in times:
        kind = r.choices(["leave", "join", "obstacle", "pose", "follow"], [4, 3, 2, 2, 1])[0]
        if kind == "leave" and len(present) > 3:
            if dynamic and t - last_leave < 2.5:
                continue
            count = 1 if dynamic else r.randint(1, min(3, len(present) - 2))
            ev: Doc = {"t_s": t, "leave": count}
            if not dynamic and r.random() < 0.4:
                ev["silent"] = True
            if r.random() < 0.4:
                chosen = r.sample(present, count)
                ev["drones"] = chosen
                for d in chosen:
                    present.remove(d)
            else:
                del present[:count]  # the ids are not known here; a count is enough
            last_leave = t
            out.append(ev)
        elif kind == "join" and len(present) < 45:
            count = r.randint(1, 3)
            out.append({"t_s": t, "join": count})
            present.extend(range(next_id, next_id + count))
            next_id += count
        elif kind == "obstacle":
            pos = [round(r.uniform(-30, 30), 1), round(r.uniform(-30, 30), 1), 0.0]
            out.append({"t_s": t, "obstacle": {"position_m": pos, "radius_m": r.uniform(0.3, 3)}})
        elif kind == "pose":
            pose: Doc = {}
            if r.random() < 0.6:
                pose["rotation_deg"] = round(r.uniform(-180, 180), 1)
            if r.random() < 0.4:
                pose["scale_m"] = "SCALE"  # filled in by the caller (relative to the shape)
            if r.random() < 0.3:
                pose["reference"] = "NUDGE"
            if not pose:
                pose["rotation_deg"] = 45.0
            out.append({"t_s": t, "pose": pose})
        elif kind == "follow" and present:
            drone = r.choice([d for d in present if d < drones] or present[:1])
            out.append(
                {"t_s": t, "follow": {"drone": drone, "rate_deg_s": round(r.uniform(-5, 5), 2)}}
            )
    return out


def valid_document(seed: int) -> Doc:
    """A random valid scenario document (deterministic in ``seed``)."""
    r = random.Random(f"valid-{seed}")
    shape, reference = _shape(r)
    doc: Doc = {"shape": shape}
    if reference is not None:
        doc["reference"] = reference
    elif r.random() < 0.3 and "polygon" not in shape:  # a lon/lat polygon's C: its centroid
        doc["reference"] = {
            "lat": round(r.uniform(-80, 80), 4),
            "lon": round(r.uniform(-179, 179), 4),
            "alt_m": round(r.uniform(0, 2000), 1),
        }
    drones = r.randint(10, 40)
    duration = float(r.randint(20, 60))
    fleet: Doc = {"drones": drones, "ground_below_m": round(r.uniform(12.0, 25.0), 1)}
    takeoff = r.choice(["line", "grid", "random", "explicit"])
    fleet["takeoff"] = takeoff
    fleet["spacing_m"] = round(r.uniform(3.0, 6.0), 2)
    if takeoff == "explicit":
        side = math.ceil(math.sqrt(drones))
        cells = r.sample(range(side * side + side), drones)
        fleet["positions_m"] = [[(c // side) * 4.0 - 10.0, (c % side) * 4.0 - 10.0] for c in cells]
        if r.random() < 0.5:
            del fleet["drones"]
    if r.random() < 0.4:
        fleet["origin_m"] = [round(r.uniform(-60, 20), 1), round(r.uniform(-20, 20), 1)]
    paper = r.random() < 0.12
    protocol = r.choices([None, "gossip-rank", "paper-static", "paper-dynamic"], [6, 2, 1, 1])[0]
    if paper and protocol == "gossip-rank":
        protocol = None
    static = protocol == "paper-static"  # a fixed fleet size: no joins, no spares
    if paper and (shape.get("shape_kind") == "elliptic" or "fingers" in shape.get("polygon", "")):
        paper = False  # eq. (3) is a polar synthesis: refused with an elliptic shape
    if protocol is not None:
        fleet["protocol"] = protocol
    doc["fleet"] = fleet
    network: Doc = {}
    if r.random() < 0.7:
        network["loss"] = r.choice([0.0, 0.05, 0.1, 0.2, 0.3])
    if r.random() < 0.3:
        low = r.uniform(0, 30)
        network["delay_ms"] = [round(low, 1), round(low + r.uniform(0, 60), 1)]
    if r.random() < 0.3:
        network["duplicate"] = r.choice([0.0, 0.05, 0.2])
    if r.random() < 0.3:
        network["reorder"] = r.random() < 0.7
    if r.random() < 0.25:
        network["range_m"] = r.choice([40.0, 80.0, 150.0, 500.0])
    if r.random() < 0.5:
        network["state"] = r.choice(["medium", "direct"])
    if r.random() < 0.15 and drones <= 20:
        network["events"] = "exact"
    if protocol == "paper-dynamic" or paper:  # reliable links assumed (refused otherwise)
        network.pop("reorder", None)
        network.pop("range_m", None)  # every drone hears every change (refused otherwise)
        network["loss"] = 0.0
    if network:
        doc["network"] = network
    if r.random() < 0.2 and protocol in (None, "gossip-rank") and not paper:
        proto: Doc = {}
        if r.random() < 0.6:
            proto["beat_s"] = round(r.uniform(0.25, 1.0), 2)
        if r.random() < 0.5:
            proto["relay_hops"] = r.randint(2, 40)
        if r.random() < 0.4:
            proto["lease_periods"] = r.randint(4, 12)
        if r.random() < 0.3:
            proto["settle_s"] = round(r.uniform(0.5, 2.0), 2)
        doc["protocol"] = proto
    if r.random() < 0.5:
        thr = round(r.uniform(4.0, 8.0), 2)
        av: Doc = {"threshold_m": thr, "safety_radius_m": round(r.uniform(0.5, 1.5), 2)}
        if r.random() < 0.5:
            av["max_speed_ms"] = round(r.uniform(3.0, 10.0), 1)
        if not paper and r.random() < 0.5:
            av["swirl"] = round(r.uniform(0.0, 0.8), 2)
            av["target_aware"] = r.random() < 0.6
        if r.random() < 0.4:
            av["min_threshold_m"] = round(r.uniform(1.5, 3.0), 2)
        if r.random() < 0.4:
            av["extrapolate_max_s"] = r.choice([0.0, 0.1, 0.25, 0.5, 1.0])
        doc["avoidance"] = av
    if r.random() < 0.5:
        wind: Doc = {"mean_ms": [round(r.uniform(-6, 6), 1), round(r.uniform(-6, 6), 1)]}
        if r.random() < 0.5:
            wind["turbulence_intensity"] = round(r.uniform(0.0, 0.4), 2)
        else:
            wind["gust_std_ms"] = round(r.uniform(0.0, 2.0), 2)
        if r.random() < 0.3 and math.hypot(*wind["mean_ms"]) > 0:
            wind["scale_length_m"] = round(r.uniform(10, 500), 1)
        elif r.random() < 0.3:
            wind["gust_tau_s"] = round(r.uniform(0.5, 10), 1)
        if r.random() < 0.3:
            wind["vertical_fraction"] = round(r.uniform(0, 1), 2)
        doc["wind"] = wind
    if r.random() < 0.5:
        gps: Doc = {}
        for key, low, high in (
            ("rate_hz", 2.0, 20.0),
            ("noise_m", 0.0, 1.5),
            ("noise_vertical_m", 0.0, 2.0),
            ("bias_m", 0.0, 1.0),
            ("bias_tau_s", 5.0, 120.0),
            ("velocity_noise_ms", 0.0, 0.5),
            ("dropout_rate_hz", 0.0, 0.1),
            ("dropout_duration_s", 0.2, 5.0),
        ):
            if r.random() < 0.4:
                gps[key] = round(r.uniform(low, high), 3)
        doc["gps"] = gps
    if r.random() < 0.3:
        baro: Doc = {"height": r.choice(["baro", "gps"])}
        if r.random() < 0.5:
            baro.update(rate_hz=round(r.uniform(1, 50), 1), noise_m=round(r.uniform(0, 1), 2))
        if r.random() < 0.3:
            baro.update(drift_m=round(r.uniform(0, 3), 2), drift_tau_s=round(r.uniform(10, 3000)))
        doc["baro"] = baro
    if r.random() < 0.3 and not static:
        reserve = round(r.uniform(15, 40), 1)
        start = round(r.uniform(reserve + 30, 100), 1)
        battery: Doc = {
            "capacity_wh": round(r.uniform(3.0, 40.0), 1),
            "reserve_pct": reserve,
            "start_pct": start,
        }
        if r.random() < 0.6:
            battery["start_spread_pct"] = round(r.uniform(0, start - reserve - 1), 1)
        if r.random() < 0.3:
            battery["hover_power_w"] = round(r.uniform(50, 400), 1)
        doc["battery"] = battery
        if r.random() < 0.8:
            spares: Doc = {"count": r.randint(0, 5)}
            if r.random() < 0.5:
                spares["recharge_s"] = round(r.uniform(0, 60), 1)
            if r.random() < 0.6:
                spares["swap_pct"] = round(r.uniform(reserve, min(100.0, reserve + 30)), 1)
            doc["spares"] = spares
    events = _events(r, drones, duration, protocol, paper)
    if static:
        events = [ev for ev in events if "join" not in ev]
    scale = shape.get("scale_m", 20.0)
    for ev in events:
        pose = ev.get("pose")
        if pose is None:
            continue
        if pose.get("scale_m") == "SCALE":
            pose["scale_m"] = round(scale * r.uniform(0.8, 1.3), 4)
        if pose.get("reference") == "NUDGE":
            ref = doc.get("reference")
            if ref is None:
                del pose["reference"]  # a polygon's C is its centroid: not known here
            else:
                pose["reference"] = dict(ref, lat=ref["lat"] + r.uniform(-1e-4, 1e-4))
    if events:
        doc["events"] = events
    run: Doc = {"duration_s": duration, "seed": r.randint(0, 2**31)}
    if r.random() < 0.3:
        run["dt_s"] = r.choice([0.01, 0.02, 0.05, 0.1])
    if r.random() < 0.3:
        run["log_rate_hz"] = r.choice([1.0, 2.0, 5.0, 10.0, 25.0])
    if r.random() < 0.2:
        run["formation_tolerance_m"] = r.choice([0.5, 1.0, 2.0])
    doc["run"] = run
    if paper:
        doc["paper"] = {"reproduction": True}
    return doc


#: Valid values at (or near) the edge of their range: ``edge_document`` pushes 1-3.
EXTREMES: list[tuple[str, str, Any]] = [
    ("network", "loss", 0.95),
    ("network", "duplicate", 0.95),
    ("network", "delay_ms", [0.0, 0.0]),
    ("network", "delay_ms", [0.0, 800.0]),
    ("network", "range_m", 1.0),
    ("network", "range_m", 1e-3),
    ("protocol", "relay_hops", 2),
    ("protocol", "relay_hops", 257),
    ("protocol", "lease_periods", 2),
    ("protocol", "beat_s", 0.05),
    ("protocol", "beat_s", 5.0),
    ("protocol", "redundancy", 5),
    ("gps", "rate_hz", 100.0),
    ("gps", "rate_hz", 0.2),
    ("gps", "noise_m", 50.0),
    ("gps", "bias_m", 50.0),
    ("gps", "bias_tau_s", 1e-3),
    ("gps", "velocity_noise_ms", 10.0),
    ("gps", "dropout_rate_hz", 10.0),
    ("gps", "dropout_duration_s", 3600.0),
    ("baro", "noise_m", 50.0),
    ("baro", "drift_m", 100.0),
    ("baro", "drift_tau_s", 1e-3),
    ("baro", "rate_hz", 1000.0),
    ("wind", "gust_std_ms", 20.0),
    ("wind", "gust_tau_s", 1e-3),
    ("wind", "vertical_fraction", 1.0),
    ("wind", "mean_ms", [30.0, -30.0]),
    ("avoidance", "threshold_m", 100.0),
    ("avoidance", "threshold_m", 1e-3),
    ("avoidance", "max_speed_ms", 1e-3),
    ("avoidance", "max_speed_ms", 1e3),
    ("avoidance", "swirl", 2.0),
    ("avoidance", "extrapolate_max_s", 5.0),
    ("avoidance", "min_threshold_m", 1e-3),
    ("shape", "keep_out_margin_m", 100.0),
    ("shape", "keep_out", True),
    ("shape", "harmonics", 1),
    ("shape", "threshold", 0.9),
    ("fleet", "spacing_m", 1e-3),
    ("fleet", "ground_below_m", 1e3),
    ("fleet", "origin_m", [5000.0, 0.0]),
    ("run", "dt_s", 0.1),
    ("run", "dt_s", 0.001),
    ("run", "log_rate_hz", 100.0),
    ("run", "formation_tolerance_m", 1e-6),
    ("battery", "capacity_wh", 1e-3),
    ("battery", "hover_power_w", 1e6),
    ("battery", "reserve_pct", 99.0),
    ("battery", "cells", 24),
    ("spares", "count", 40),
    ("spares", "recharge_s", 0.0),
    ("events", "leave_all_but_one", None),
    ("events", "everything_at_zero", None),
    ("events", "at_the_end", None),
    ("events", "big_obstacle", None),
    ("events", "tiny_pose", None),
    ("events", "join_many", None),
]


def edge_document(seed: int) -> tuple[Doc, str]:
    """A valid document with 1-3 values pushed to the edge of their range."""
    r = random.Random(f"edge-{seed}")
    doc = valid_document(r.randint(0, 10**9))
    done = []
    for table, key, value in r.sample(EXTREMES, r.randint(1, 3)):
        if table in ("battery", "spares") and "battery" not in doc:
            doc["battery"] = {"capacity_wh": 10.0, "reserve_pct": 20.0}
        if table == "battery" and key == "reserve_pct":
            doc["battery"].update(start_pct=100.0, start_spread_pct=0.0)
            doc.get("spares", {}).pop("swap_pct", None)
        if table == "events":
            _edge_event(r, doc, key)
        elif table == "protocol" and (
            doc.get("fleet", {}).get("protocol", "gossip-rank") != "gossip-rank"
            or doc.get("paper", {}).get("reproduction")
        ):
            continue  # gossip-rank's parameters: a paper protocol refuses them (not an edge)
        else:
            target = doc.setdefault(table, {})
            if key == "harmonics":
                target.pop("threshold", None)
            if key == "threshold":
                target.pop("harmonics", None)
            if key == "gust_std_ms":
                target.pop("turbulence_intensity", None)
            if key == "gust_tau_s":
                target.pop("scale_length_m", None)
            if key == "threshold_m":
                av = doc["avoidance"]
                av["safety_radius_m"] = min(av.get("safety_radius_m", 1.0), value / 2)
                if "min_threshold_m" in av:
                    av["min_threshold_m"] = min(av["min_threshold_m"], value)
            if key == "dt_s" and value < 0.01:
                doc["run"]["duration_s"] = min(doc["run"]["duration_s"], 20.0)
            if key == "log_rate_hz":
                doc["run"]["duration_s"] = min(doc["run"]["duration_s"], 30.0)
            target[key] = value
        done.append(f"{table}.{key}={value!r}" if value is not None else f"{table}.{key}")
    return doc, "; ".join(done)


def _edge_event(r: random.Random, doc: Doc, how: str) -> None:
    fleet = doc["fleet"]
    drones = int(fleet.get("drones", len(fleet.get("positions_m", []))))
    duration = float(doc["run"]["duration_s"])
    events: list[Doc] = []
    if how == "join_many" and fleet.get("protocol") == "paper-static":
        fleet["protocol"] = "paper-dynamic"
    if how == "join_many" and fleet.get("protocol") == "paper-dynamic":
        doc.get("network", {}).pop("range_m", None)  # refused with changes
    if how == "leave_all_but_one":
        events.append({"t_s": round(r.uniform(0, duration), 1), "leave": drones - 1})
        fleet.pop("protocol", None)
        doc.pop("paper", None)
    elif how == "everything_at_zero":
        events += [
            {"t_s": 0.0, "leave": 1, "silent": True},
            {"t_s": 0.0, "join": 2},
            {"t_s": 0.0, "pose": {"rotation_deg": 90.0}},
            {"t_s": 0.0, "obstacle": {"position_m": [0.0, 0.0, 0.0], "radius_m": 1.0}},
            {"t_s": 0.0, "follow": {"drone": drones - 1, "rate_deg_s": 10.0}},
        ]
        fleet.pop("protocol", None)
        doc.pop("paper", None)
    elif how == "at_the_end":
        events += [{"t_s": duration, "join": 1}, {"t_s": duration, "leave": 2}]
        fleet.pop("protocol", None)
        doc.pop("paper", None)
    elif how == "big_obstacle":
        events.append({"t_s": 1.0, "obstacle": {"position_m": [0.0, 0.0, 0.0], "radius_m": 500.0}})
    elif how == "tiny_pose":
        events.append({"t_s": round(r.uniform(0, duration), 1), "pose": {"scale_m": 1e-3}})
    else:
        events.append({"t_s": round(r.uniform(0, duration), 1), "join": 30})
    doc["events"] = [
        ev
        for ev in doc.get("events", [])
        if not {"leave", "follow"} & set(ev) or how not in ("leave_all_but_one",)
    ] + events


# ------------------------------------------------------------------- invalid documents


def _tables(doc: Doc) -> Iterator[tuple[list[Any], Doc]]:
    """Every table of ``doc`` (path, table), nested ones and the events' included."""
    for name, table in doc.items():
        if isinstance(table, dict):
            yield [name], table
            for key, sub in table.items():
                if isinstance(sub, dict):
                    yield [name, key], sub
        elif isinstance(table, list):
            for k, ev in enumerate(table):
                if isinstance(ev, dict):
                    yield [name, k], ev
                    for key, sub in ev.items():
                        if isinstance(sub, dict):
                            yield [name, k, key], sub


def _wrong_type(r: random.Random, value: Any) -> Any:
    if isinstance(value, bool):
        return r.choice([1, "yes", 0.0])
    if isinstance(value, (int, float)):
        return r.choice([str(value), True, [value], {"v": value}])
    if isinstance(value, str):
        return r.choice([1, False, [value], 0.5])
    if isinstance(value, list):
        return r.choice(["[1, 2]", 3.0, {"a": 1}] + ([value[:-1]] if value else []))
    return "x"


#: Contradictory or out-of-range combinations: (name, edit of a valid document).
def _contradictions() -> list[tuple[str, Callable[[random.Random, Doc], None]]]:
    def fleet(d: Doc) -> Doc:
        table: Doc = d.setdefault("fleet", {})
        return table

    def events(d: Doc) -> list[Doc]:
        table: list[Doc] = d.setdefault("events", [])
        return table

    def drones(d: Doc) -> int:
        f = d.get("fleet", {})
        return int(f.get("drones", len(f.get("positions_m", [])) or 20))

    def battery(d: Doc) -> Doc:
        b: Doc = d.setdefault("battery", {"capacity_wh": 20.0})
        b.pop("start_spread_pct", None)
        b["start_pct"] = 100.0
        b["reserve_pct"] = 30.0
        return b

    def explicit(d: Doc) -> None:
        fleet(d).update(takeoff="explicit")
        fleet(d).pop("positions_m", None)

    def positions_not_explicit(d: Doc) -> None:
        fleet(d).update(takeoff="grid", positions_m=[[0.0, 0.0], [4.0, 0.0]])

    def explicit_count(d: Doc) -> None:
        fleet(d).update(takeoff="explicit", positions_m=[[0.0, 0.0], [4.0, 0.0]], drones=3)

    def too_many_leaves(d: Doc) -> None:
        d.pop("events", None)
        events(d).append({"t_s": 1.0, "leave": drones(d) + 1})

    def leave_unknown_id(d: Doc) -> None:
        d.pop("events", None)
        events(d).append({"t_s": 5.0, "leave": 1, "drones": [drones(d) + 5]})

    def leave_duplicate_id(d: Doc) -> None:
        events(d).append({"t_s": 5.0, "leave": 2, "drones": [1, 1]})

    def leave_twice(d: Doc) -> None:
        d.pop("events", None)
        events(d).append({"t_s": 5.0, "leave": 1, "drones": [1]})
        events(d).append({"t_s": 9.0, "leave": 1, "drones": [1]})

    def follow_unknown(d: Doc) -> None:
        d.pop("events", None)
        events(d).append({"t_s": 5.0, "follow": {"drone": drones(d) + 3}})

    def follow_left(d: Doc) -> None:
        d.pop("events", None)
        events(d).append({"t_s": 5.0, "leave": 1, "drones": [0]})
        events(d).append({"t_s": 8.0, "follow": {"drone": 0}})

    def two_kinds(d: Doc) -> None:
        events(d).append({"t_s": 5.0, "leave": 1, "join": 1})

    def no_time(d: Doc) -> None:
        events(d).append({"join": 1})

    def static_join(d: Doc) -> None:
        fleet(d)["protocol"] = "paper-static"
        d.pop("paper", None)
        events(d).append({"t_s": 3.0, "join": 1})

    def static_spares(d: Doc) -> None:
        fleet(d)["protocol"] = "paper-static"
        d.pop("paper", None)
        battery(d)
        d["spares"] = {"count": 2}

    def takeoff_too_close(d: Doc) -> None:
        fleet(d).pop("positions_m", None)
        fleet(d).update(takeoff="line", spacing_m=0.5)

    def paper_swirl(d: Doc) -> None:
        d["paper"] = {"reproduction": True}
        d.setdefault("avoidance", {})["swirl"] = 0.4

    def paper_aware(d: Doc) -> None:
        d["paper"] = {"reproduction": True}
        d.setdefault("avoidance", {}).update(target_aware=True)
        d["avoidance"].pop("swirl", None)

    def paper_gossip(d: Doc) -> None:
        d["paper"] = {"reproduction": True}
        d.setdefault("avoidance", {}).update(swirl=0.0, target_aware=False)
        fleet(d)["protocol"] = "gossip-rank"

    def dynamic_silent(d: Doc) -> None:
        fleet(d)["protocol"] = "paper-dynamic"
        d.pop("events", None)
        events(d).append({"t_s": 5.0, "leave": 1, "silent": True})

    def dynamic_many(d: Doc) -> None:
        fleet(d)["protocol"] = "paper-dynamic"
        d.pop("events", None)
        events(d).append({"t_s": 5.0, "leave": 2})

    def dynamic_close(d: Doc) -> None:
        fleet(d)["protocol"] = "paper-dynamic"
        d.pop("events", None)
        events(d).extend([{"t_s": 5.0, "leave": 1}, {"t_s": 6.0, "leave": 1}])

    def dynamic_lossy(d: Doc) -> None:
        fleet(d)["protocol"] = "paper-dynamic"
        d.pop("paper", None)
        d.setdefault("network", {})["loss"] = 0.2

    def dynamic_ranged(d: Doc) -> None:
        fleet(d)["protocol"] = "paper-dynamic"
        d.pop("paper", None)
        d.pop("events", None)
        d["network"] = {"loss": 0.0, "range_m": 60.0}
        events(d).append({"t_s": 5.0, "join": 1})

    def spares_alone(d: Doc) -> None:
        d.pop("battery", None)
        d["spares"] = {"count": 2}

    def swap_below_reserve(d: Doc) -> None:
        battery(d)
        d["spares"] = {"count": 1, "swap_pct": 20.0}

    def spread_to_reserve(d: Doc) -> None:
        battery(d)["start_spread_pct"] = 70.0

    def cells_crossed(d: Doc) -> None:
        battery(d).update(cell_full_v=3.5, cell_empty_v=3.9)

    def safety_above(d: Doc) -> None:
        d["avoidance"] = {"threshold_m": 3.0, "safety_radius_m": 3.0}

    def delay_crossed(d: Doc) -> None:
        d.setdefault("network", {})["delay_ms"] = [30.0, 5.0]

    def gust_both(d: Doc) -> None:
        d["wind"] = {"mean_ms": [3.0, 0.0], "gust_std_ms": 1.0, "turbulence_intensity": 0.2}

    def length_calm(d: Doc) -> None:
        d["wind"] = {"mean_ms": [0.0, 0.0], "scale_length_m": 100.0}

    def bearing_elliptic(d: Doc) -> None:
        d["shape"] = {"kind": "pear", "shape_kind": "elliptic", "spacing": "bearing"}

    def harmonics_threshold(d: Doc) -> None:
        d["shape"].pop("harmonics", None)
        d["shape"].update(harmonics=8, threshold=1e-3)

    def two_sources(d: Doc) -> None:
        d["shape"]["kind"] = "pear"
        d["shape"]["samples"] = str(SHAPES / "plume_samples.csv")

    def params_samples(d: Doc) -> None:
        d["shape"] = {"samples": str(SHAPES / "plume_samples.csv"), "params": {"n": 1.0}}

    def missing_file(d: Doc) -> None:
        d["shape"] = {"polygon": str(SHAPES / "no-such-perimeter.geojson")}

    def local_polygon(d: Doc) -> None:
        d.pop("reference", None)
        d["shape"] = {"polygon": str(SHAPES / "star_polygon.json"), "scale_m": 0.2}

    def polar_fingers(d: Doc) -> None:
        d["shape"] = {"polygon": str(SHAPES / "fingers.geojson"), "shape_kind": "polar"}

    def bad_param(d: Doc) -> None:
        d["shape"] = {"kind": "pear", "params": {"offset": 1.0, "amplitude": 2.0}}

    def unknown_param(d: Doc) -> None:
        d["shape"] = {"kind": "circle", "params": {"radius": 1.0, "sides": 5.0}}

    def zero_axis(d: Doc) -> None:
        d["shape"]["tilt"] = {"axis": [0.0, 0.0, 0.0], "angle_deg": 5.0}

    def underground(d: Doc) -> None:
        # a shape of its own: a random one can be small enough (a 0.0045 scale on a
        # sample file: 1.7 m across) that tilted by 80 degrees it stays above the ground
        d["shape"] = {
            "kind": "circle",
            "scale_m": 20.0,
            "tilt": {"axis": [1.0, 0.0, 0.0], "angle_deg": 80.0},
        }
        fleet(d)["ground_below_m"] = 5.0

    def pose_underground(d: Doc) -> None:
        # a 20 m circle, and its scale in the event itself: an earlier pose's scale is
        # carried forward
        d["shape"] = {"kind": "circle", "scale_m": 20.0}
        fleet(d)["ground_below_m"] = 5.0
        tilt = {"axis": [1, 0, 0], "angle_deg": 85.0}
        events(d).append({"t_s": 5.0, "pose": {"scale_m": 20.0, "tilt": tilt}})

    def too_many_steps(d: Doc) -> None:
        d.setdefault("run", {}).update(duration_s=3.0e6, dt_s=0.001)

    def log_zero(d: Doc) -> None:
        d.setdefault("run", {})["log_rate_hz"] = 0.0

    def seed_huge(d: Doc) -> None:
        d.setdefault("run", {})["seed"] = 2**63 - 1

    def too_many_drones(d: Doc) -> None:
        fleet(d).pop("positions_m", None)
        fleet(d).update(takeoff="grid", drones=10**6)

    def joins_too_many(d: Doc) -> None:
        events(d).append({"t_s": 5.0, "join": 10**6})

    def obstacle_negative(d: Doc) -> None:
        events(d).append({"t_s": 1.0, "obstacle": {"position_m": [1, 2], "radius_m": 1.0}})

    def unknown_protocol(d: Doc) -> None:
        fleet(d)["protocol"] = "raft"

    def paper_not_table(d: Doc) -> None:
        d["paper"] = True

    def events_table(d: Doc) -> None:
        d["events"] = {"t_s": 1.0, "join": 1}

    def range_zero(d: Doc) -> None:
        d.setdefault("network", {})["range_m"] = 0.0

    def loss_one(d: Doc) -> None:
        d.setdefault("network", {})["loss"] = 1.0

    def dt_big(d: Doc) -> None:
        d.setdefault("run", {})["dt_s"] = 0.5

    def reference_pole(d: Doc) -> None:
        d["reference"] = {"lat": 91.0, "lon": 0.0, "alt_m": 10.0}

    return [(f.__name__, lambda r, d, f=f: f(d)) for f in (  # type: ignore[misc]
        explicit, positions_not_explicit, explicit_count, too_many_leaves, leave_unknown_id,
        leave_duplicate_id, leave_twice, follow_unknown, follow_left, two_kinds, no_time,
        static_join, static_spares, takeoff_too_close, paper_swirl, paper_aware, paper_gossip,
        dynamic_silent, dynamic_many, dynamic_lossy, dynamic_ranged,
        dynamic_close, spares_alone, swap_below_reserve, spread_to_reserve, cells_crossed,
        safety_above, bearing_elliptic, delay_crossed, gust_both, length_calm,
        harmonics_threshold, two_sources, params_samples, missing_file, local_polygon,
        polar_fingers, bad_param, unknown_param,
        zero_axis, underground, pose_underground, too_many_steps, log_zero, seed_huge,
        too_many_drones, joins_too_many, obstacle_negative, unknown_protocol, paper_not_table,
        events_table, range_zero, loss_one, dt_big, reference_pole,
    )]  # fmt: skip


CONTRADICTIONS = _contradictions()
#: Out-of-range values per (table, key): each is refused by the loader.
OUT_OF_RANGE: dict[tuple[str, str], list[Any]] = {
    ("shape", "scale_m"): [0.0, -5.0, 1e12],
    ("shape", "harmonics"): [0, -3],
    ("shape", "threshold"): [0.0, -1e-3],
    ("shape", "keep_out_margin_m"): [-1.0, 500.0],
    ("shape", "rotation_deg"): [1e9],
    ("shape", "kind"): ["triangle", ""],
    ("shape", "spacing"): ["equal"],
    ("shape", "shape_kind"): ["fourier"],
    ("fleet", "drones"): [0, -1],
    ("fleet", "takeoff"): ["circle"],
    ("fleet", "spacing_m"): [0.0, -3.0],
    ("fleet", "ground_below_m"): [-1.0],
    ("network", "loss"): [-0.1, 0.99],
    ("network", "duplicate"): [1.5],
    ("network", "range_m"): [-10.0],
    ("protocol", "relay_hops"): [1, 300, 4.0],
    ("protocol", "beat_s"): [0.0, -1.0],
    ("protocol", "lease_periods"): [1, 2.5],
    ("protocol", "heartbeat_s"): [0.5],
    ("network", "state"): ["shared"],
    ("network", "events"): ["batch"],
    ("avoidance", "threshold_m"): [0.0, -6.0],
    ("avoidance", "max_speed_ms"): [0.0],
    ("avoidance", "swirl"): [-0.5, 3.0],
    ("avoidance", "extrapolate_max_s"): [-0.1, 10.0],
    ("avoidance", "min_threshold_m"): [0.0],
    ("wind", "gust_std_ms"): [-1.0, 50.0],
    ("wind", "gust_tau_s"): [0.0],
    ("wind", "vertical_fraction"): [1.5],
    ("wind", "turbulence_intensity"): [2.0],
    ("gps", "rate_hz"): [0.0, 1000.0],
    ("gps", "noise_m"): [-0.1, 100.0],
    ("gps", "dropout_rate_hz"): [-1.0, 50.0],
    ("gps", "dropout_duration_s"): [0.0],
    ("gps", "bias_tau_s"): [0.0],
    ("baro", "height"): ["radar"],
    ("baro", "rate_hz"): [0.0],
    ("baro", "drift_tau_s"): [-5.0],
    ("battery", "capacity_wh"): [0.0, -5.0],
    ("battery", "reserve_pct"): [-1.0, 100.0],
    ("battery", "start_pct"): [0.0, 120.0],
    ("battery", "cells"): [0, 100],
    ("spares", "count"): [-1],
    ("spares", "recharge_s"): [-1.0, 1e6],
    ("reference", "lat"): [-95.0],
    ("reference", "lon"): [200.0],
    ("reference", "alt_m"): [1e7],
    ("run", "duration_s"): [0.0, -10.0],
    ("run", "dt_s"): [0.0, 0.2],
    ("run", "seed"): [-1],
    ("run", "log_rate_hz"): [-1.0, 1000.0],
    ("run", "formation_tolerance_m"): [0.0],
}


def invalid_document(seed: int) -> tuple[Doc, str]:
    """A valid document with one mutation that makes it invalid, and the mutation's name."""
    r = random.Random(f"invalid-{seed}")
    doc = valid_document(r.randint(0, 10**9))
    how = r.choices(["type", "range", "nonfinite", "unknown", "combination"], [3, 3, 1, 2, 4])[0]
    if how == "combination":
        name, edit = r.choice(CONTRADICTIONS)
        edit(r, doc)
        return doc, f"combination:{name}"
    if how in ("range", "nonfinite"):
        table, key = r.choice(sorted(OUT_OF_RANGE))
        if table == "battery" and "battery" not in doc:
            doc["battery"] = {"capacity_wh": 10.0}
        if table == "spares":
            doc.setdefault("battery", {"capacity_wh": 10.0})
        value = r.choice(OUT_OF_RANGE[(table, key)])
        if how == "nonfinite":
            value = r.choice([math.nan, math.inf, -math.inf])
            if table in ("baro",) or key in ("kind", "spacing", "shape_kind", "takeoff"):
                key = "rate_hz" if table == "baro" else "scale_m"
                table = "baro" if table == "baro" else "shape"
        target = doc.setdefault(table, {})
        if key == "harmonics":
            target.pop("threshold", None)
        if key == "threshold":
            target.pop("harmonics", None)
        if key == "turbulence_intensity":
            target.pop("gust_std_ms", None)
        if key == "gust_tau_s":
            target.pop("scale_length_m", None)
        if key == "drones":
            target.pop("positions_m", None)
            target["takeoff"] = "line"
        target[key] = value
        return doc, f"{how}:{table}.{key}={value!r}"
    paths = list(_tables(doc))
    path, chosen = r.choice(paths)
    where = ".".join(map(str, path))
    if how == "unknown":
        if r.random() < 0.25:
            doc[r.choice(["weather", "Shape", "fleets", "gps_"])] = {"x": 1}
            return doc, "unknown:table"
        name = r.choice(["colour", "Scale_m", "drone", "seeds", "loss_"])
        chosen[name] = 1.0
        return doc, f"unknown:{where}.{name}"
    keys = [k for k, v in chosen.items() if not isinstance(v, dict)]
    if not keys:
        chosen["bogus"] = True
        return doc, f"unknown:{where}.bogus"
    key = r.choice(keys)
    chosen[key] = _wrong_type(r, chosen[key])
    return doc, f"type:{where}.{key}={chosen[key]!r}"


# ---------------------------------------------------------------------------- running


#: Kinds reported but not counted as failures (metrics undefined while re-forming).
NOTES = ("nonfinite_unsettled", "edge_refused")


class RunTimeout(Exception):
    """A run exceeded its time budget."""


@contextlib.contextmanager
def alarm(seconds: float) -> Iterator[None]:
    def ring(signum: int, frame: Any) -> None:
        raise RunTimeout(f"over {seconds:g} s")

    old = signal.signal(signal.SIGALRM, ring)
    signal.setitimer(signal.ITIMER_REAL, seconds)
    try:
        yield
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0.0)
        signal.signal(signal.SIGALRM, old)


def _nonfinite(summary: dict[str, Any]) -> list[str]:
    """The summary's NaN or infinite numbers (``time_to_formation_s`` None is 'never')."""
    bad = []
    for key in ("min_separation_m", "realtime_factor", "slot_gap_s", "energy_used_wh"):
        v = summary.get(key)
        if isinstance(v, float) and not math.isfinite(v):
            bad.append(f"{key}={v}")
    for key, sub in (("formation_error_m", "rms"), ("formation_error_m", "max")):
        v = summary[key][sub]
        if not math.isfinite(v):
            bad.append(f"{key}.{sub}={v}")
    v = summary["spacing_error_deg"]["max"]
    if not math.isfinite(v) and summary["drones_final"] > 1:
        bad.append(f"spacing_error_deg.max={v}")
    t = summary["time_to_formation_s"]
    if t is not None and not math.isfinite(t):
        bad.append(f"time_to_formation_s={t}")
    return bad


def _last_change_s(doc: Doc) -> float:
    """The time of the last leave, join or pose event (0 without), and +inf with spares
    (a battery swap may happen at any time) or when paper-static loses a drone (a static
    protocol never re-spaces: the others keep the initial fleet size, by design)."""
    if "battery" in doc:
        return math.inf
    static = doc.get("fleet", {}).get("protocol") == "paper-static"
    if static and any("leave" in ev for ev in doc.get("events", [])):
        return math.inf
    times = [ev["t_s"] for ev in doc.get("events", []) if not {"obstacle", "follow"} & set(ev)]
    return max(times, default=0.0)


def _calm_lossless(doc: Doc) -> bool:
    """Calm air, a plain GPS, lossless neighbour state, our avoidance: no collision allowed."""
    wind = doc.get("wind", {})
    calm = not any(wind.get("mean_ms", [0, 0])) and not wind.get("gust_std_ms", 0)
    calm = calm and not wind.get("turbulence_intensity", 0)
    net = doc.get("network", {})
    lossless = net.get("state") == "direct" or (
        net.get("loss", 0) == 0 and net.get("duplicate", 0) == 0 and "range_m" not in net
    )
    gps = doc.get("gps", {})
    plain = gps.get("noise_m", 0.15) <= 0.3 and gps.get("bias_m", 0.0) <= 0.2
    plain = plain and gps.get("dropout_rate_hz", 0.0) == 0.0
    paper = doc.get("paper", {}).get("reproduction", False)
    obstacles = any("obstacle" in ev for ev in doc.get("events", []))
    return calm and lossless and plain and not paper and not obstacles


def run_valid(doc: Doc, path: Path, timeout_s: float, *, edge: bool = False) -> dict[str, Any]:
    """Fly one valid document in this process; ``{"problems": [...], ...}``.

    ``edge``: a document with values at the edge of their range; a refusal is only noted
    (``edge_refused``), and the duplicate-slot and calm-air checks are off."""
    from encircle.errors import EncircleError
    from encircle.sim.scenario import controller_config, load_scenario, scenario_warnings
    from encircle.sim.world import World

    out: dict[str, Any] = {"problems": []}
    t0 = time.perf_counter()
    try:
        with alarm(timeout_s):
            scenario = load_scenario(path)
            warnings = scenario_warnings(scenario)
            world = World(scenario, controller=controller_config(scenario))
            summary = world.run().summary
    except RunTimeout as exc:
        out["problems"].append(("hang", str(exc)))
        return out
    except EncircleError as exc:
        kind = "edge_refused" if edge else "valid_refused"
        out["problems"].append((kind, str(exc).splitlines()[0]))
        return out
    except Exception as exc:  # a crash is what this looks for
        tb = traceback.extract_tb(exc.__traceback__)[-1]
        where = f"{Path(tb.filename).name}:{tb.lineno}"
        out["problems"].append(("crash", f"{type(exc).__name__}: {exc} at {where}"))
        return out
    out["wall_s"] = round(time.perf_counter() - t0, 2)
    out["warnings"] = warnings
    out["summary"] = {k: v for k, v in summary.items() if k != "extra"}
    duration = scenario.run.duration_s
    settled = _last_change_s(doc) <= duration - 20.0
    formed = summary["time_to_formation_s"] is not None
    bad = _nonfinite(summary)
    if bad:
        # the last-10-s metrics are undefined while the fleet re-forms: a failure only
        # once it has settled
        kind = "nonfinite_metric" if settled and formed else "nonfinite_unsettled"
        out["problems"].append((kind, ", ".join(bad)))
    out["checked"] = {
        "settled": settled and formed and not warnings,
        "calm_lossless": _calm_lossless(doc),
    }
    if edge:
        out["checked"] = {"settled": False, "calm_lossless": False}
        nan = [b for b in bad if "nan" in b]
        if nan and not (settled and formed):
            out["problems"].append(("nan_metric", ", ".join(nan)))
        return out
    if not summary["slots_distinct"] and not warnings and settled and formed:
        out["problems"].append(
            ("duplicate_slots", f"drones_final={summary['drones_final']} at {duration:g} s")
        )
    if summary["collisions"] and _calm_lossless(doc):
        out["problems"].append(
            ("calm_collision", f"{summary['collisions']} pairs, min {summary['min_separation_m']}")
        )
    return out


def run_cli(path: Path, out_dir: Path, timeout_s: float) -> tuple[int | None, str, str]:
    """``encircle simulate PATH --json --out OUT_DIR`` in a subprocess."""
    cmd = [PYTHON, "-m", "encircle", "simulate", str(path), "--json", "--out", str(out_dir)]
    try:
        proc = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout_s, check=False)
    except subprocess.TimeoutExpired:
        return None, "", ""
    return proc.returncode, proc.stdout, proc.stderr


#: Summary keys that a seeded run must reproduce exactly in the CLI (not the timings).
SAME_IN_CLI = ("drones_final", "collisions", "messages", "slots_distinct", "swaps")


def check_cli_valid(
    code: int | None, stdout: str, stderr: str, in_process: dict[str, Any] | None
) -> list[tuple[str, str]]:
    """Exit 0, a JSON summary with the contract's keys, and (when the in-process run
    finished) the same seeded outcome as it."""
    from encircle.cli.flight import SUMMARY_KEYS

    if code is None:
        return [("cli_hang", "timeout")]
    if in_process is None:  # refused or crashed in process: the CLI must refuse cleanly
        lines = stderr.strip().splitlines()
        if code == 2 and len(lines) == 1 and "Traceback" not in stderr:
            return []
        return [("cli_unclean_refusal", f"exit {code}: {lines[-1:]}")]
    if code != 0 or "Traceback" in stderr:
        return [("cli_valid_failed", f"exit {code}: {stderr.strip().splitlines()[-1:]}")]
    try:
        doc = json.loads(stdout)
    except json.JSONDecodeError as exc:
        return [("cli_bad_json", str(exc))]
    if [k for k in doc if k != "warnings"] != list(SUMMARY_KEYS):
        return [("cli_keys", ", ".join(doc))]
    differ = [k for k in SAME_IN_CLI if doc[k] != in_process[k]]
    if differ:
        what = ", ".join(f"{k}: {in_process[k]} / {doc[k]}" for k in differ)
        return [("cli_differs", what)]
    return []


def check_cli_invalid(code: int | None, stderr: str, out_dir: Path) -> list[tuple[str, str]]:
    lines = [ln for ln in stderr.splitlines() if ln.strip()]
    first = lines[0] if lines else ""
    if code is None:
        return [("invalid_hang", "timeout")]
    problems = []
    if "Traceback" in stderr:
        problems.append(("invalid_traceback", lines[-1] if lines else ""))
    elif code == 0:
        problems.append(("invalid_accepted", "exit 0"))
    elif code != 2:
        problems.append(("invalid_exit", f"exit {code}: {first}"))
    elif len(lines) != 1:
        problems.append(("invalid_lines", f"{len(lines)} lines: {' | '.join(lines)[:300]}"))
    if out_dir.exists():
        problems.append(("invalid_wrote_output", str(out_dir.name)))
    return problems


def main(argv: list[str]) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--valid", type=int, default=150)
    ap.add_argument("--invalid", type=int, default=150)
    ap.add_argument("--cli-valid", type=int, default=20)
    ap.add_argument("--edge", type=int, default=50, help="valid documents at range edges")
    ap.add_argument("--seed", type=int, default=0, help="first document index")
    ap.add_argument("--timeout-s", type=float, default=120.0)
    ap.add_argument("--keep", type=Path, default=None, help="copy failing documents here")
    ap.add_argument(
        "--show",
        nargs=2,
        metavar=("KIND", "INDEX"),
        default=None,
        help="print one document: KIND valid, edge or invalid",
    )
    args = ap.parse_args(argv)
    if args.show is not None:
        kind, index = args.show[0], int(args.show[1])
        make = {"valid": lambda i: (valid_document(i), ""), "edge": edge_document}
        doc, how = make.get(kind, invalid_document)(index)
        if how:
            sys.stdout.write(f"# {how}\n")
        sys.stdout.write(tomli_w.dumps(doc))
        return 0
    started = time.perf_counter()
    failures: dict[str, list[dict[str, Any]]] = {}
    counts: dict[str, Any] = {"valid": 0, "valid_flown": 0, "valid_settled": 0}
    counts.update(valid_calm_lossless=0, valid_cli=0, edge=0, edge_flown=0)
    counts.update(invalid_cli=0, invalid_kinds={})
    walls: list[float] = []

    def fail(kind: str, what: str, index: int, detail: str, path: Path) -> None:
        failures.setdefault(kind, []).append({"doc": what, "index": index, "detail": detail})
        if args.keep is not None:
            args.keep.mkdir(parents=True, exist_ok=True)
            shutil.copy(path, args.keep / f"{what}-{index}-{kind}.toml")
        print(f"  {what} {index}: {kind}: {detail}", file=sys.stderr)

    with tempfile.TemporaryDirectory(prefix="fuzz-scenarios-") as tmp:
        work = Path(tmp)
        for i in range(args.seed, args.seed + args.valid):
            path = work / f"valid-{i}.toml"
            doc = valid_document(i)
            path.write_text(tomli_w.dumps(doc))
            res = run_valid(doc, path, args.timeout_s)
            counts["valid"] += 1
            counts["valid_flown"] += int("summary" in res)
            if "wall_s" in res:
                walls.append(res["wall_s"])
            for name, on in res.get("checked", {}).items():
                counts[f"valid_{name}"] += int(on)
            for kind, detail in res["problems"]:
                fail(kind, "valid", i, detail, path)
            if i - args.seed < args.cli_valid:
                out_dir = work / f"out-valid-{i}"
                code, stdout, stderr = run_cli(path, out_dir, args.timeout_s * 2)
                counts["valid_cli"] += 1
                for kind, detail in check_cli_valid(code, stdout, stderr, res.get("summary")):
                    fail(kind, "valid", i, detail, path)
                shutil.rmtree(out_dir, ignore_errors=True)
            print(f"valid {i}: {res.get('wall_s')} s {len(res['problems'])}", file=sys.stderr)
        for i in range(args.seed, args.seed + args.edge):
            path = work / f"edge-{i}.toml"
            doc, how = edge_document(i)
            path.write_text(tomli_w.dumps(doc))
            res = run_valid(doc, path, args.timeout_s, edge=True)
            counts["edge"] += 1
            counts["edge_flown"] += int("summary" in res)
            for kind, detail in res["problems"]:
                fail(kind, "edge", i, f"{how}: {detail}", path)
            print(f"edge {i}: {res.get('wall_s')} s {len(res['problems'])}", file=sys.stderr)
        for i in range(args.seed, args.seed + args.invalid):
            path = work / f"invalid-{i}.toml"
            doc, how = invalid_document(i)
            path.write_text(tomli_w.dumps(doc))
            out_dir = work / f"out-invalid-{i}"
            code, _, stderr = run_cli(path, out_dir, args.timeout_s)
            counts["invalid_cli"] += 1
            family = how.split(":")[0]
            counts["invalid_kinds"][family] = counts["invalid_kinds"].get(family, 0) + 1
            for kind, detail in check_cli_invalid(code, stderr, out_dir):
                fail(kind, "invalid", i, f"{how}: {detail}", path)
            shutil.rmtree(out_dir, ignore_errors=True)
    report = {
        "command": " ".join(["python", "benchmarks/fuzz_scenarios.py", *argv]),
        "runs": counts,
        "failures": {k: len(v) for k, v in sorted(failures.items()) if k not in NOTES},
        "notes": {k: len(v) for k, v in sorted(failures.items()) if k in NOTES},
        "details": failures,
        "valid_wall_s": {
            "mean": round(sum(walls) / len(walls), 2) if walls else None,
            "max": max(walls, default=None),
        },
        "wall_s": round(time.perf_counter() - started, 1),
    }
    print(json.dumps(report, indent=2, default=str))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
