"""End to end: a non-star-shaped GeoJSON perimeter → mission → arc-spaced targets; warnings."""

from __future__ import annotations

import importlib.resources
import json
import math
from pathlib import Path

import numpy as np
import pytest

from encircle.cli import main
from encircle.geo import geodetic_to_ned
from encircle.mission import dumps_mission, load_mission
from encircle.shapes.geometry import distance_to_polyline
from encircle.shapes.polygon import parse_polygon

FINGERS = importlib.resources.files("encircle.data") / "example_fingers.geojson"


def run(capsys: pytest.CaptureFixture[str], *args: str) -> tuple[int, str, str]:
    code = main(list(args))
    out, err = capsys.readouterr()
    return code, out, err


def test_non_star_polygon_gives_an_elliptic_mission(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    mission = tmp_path / "fingers.toml"
    code, out, err = run(
        capsys,
        "design",
        "--polygon",
        str(FINGERS),
        "--harmonics",
        "120",
        "-o",
        str(mission),
        "--drones",
        "24",
        "--json",
    )
    assert code == 0, err
    doc = json.loads(out)
    assert doc["kind"] == "elliptic" and doc["warnings"] == [] and err == ""
    assert doc["feasibility"]["min_neighbour_distance_m"] > 2.5
    m = load_mission(mission)
    assert m.shape.kind == "elliptic" and m.source["shape_kind"] == "elliptic"
    # the curve lies within the reported boundary error of the polygon
    text = Path(str(FINGERS)).read_text(encoding="utf-8")
    poly = parse_polygon(text, "fingers", m.reference)
    vertices = np.stack([poly.north_m, poly.east_m], axis=-1)[:-1]
    curve = m.shape.planar_polyline(20000)
    assert distance_to_polyline(curve, vertices).max() <= doc["error"]["abs_max"] * 1.001

    code, out, err = run(capsys, "targets", str(mission), "--drones", "24", "--json")
    assert code == 0, err
    t = json.loads(out)
    assert t["spacing"] == "arc" and t["warnings"] == []
    targets = t["targets"]
    assert len(targets) == 24
    # each target within 1 mm of the mission's reconstruction, from its lat/lon/alt too
    ned = np.array([[p["north_m"], p["east_m"], p["down_m"]] for p in targets])
    geo = geodetic_to_ned(
        np.array([p["lat"] for p in targets]),
        np.array([p["lon"] for p in targets]),
        np.array([p["alt_m"] for p in targets]),
        m.reference,
    )
    assert np.abs(geo - ned).max() < 1e-3
    dense = m.shape.planar_polyline(200_000)
    assert distance_to_polyline(m.shape.flatten_ned(ned), dense).max() < 1e-3
    # equal arc spacing within 1 %, measured along a dense sampling of the curve
    tau = np.linspace(0.0, 2 * math.pi, 400_001)
    fine = m.shape.planar_points(tau)
    s = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(fine, axis=0).T))])
    along = np.array([s[int(np.argmin(np.hypot(*(fine - q).T)))] for q in ned[:, :2]])
    gaps = np.diff(np.concatenate([along, [along[0] + s[-1]]]))
    gaps = np.mod(gaps, s[-1])
    assert np.all(np.abs(gaps / (s[-1] / 24) - 1.0) < 0.01), gaps
    assert math.isclose(t["length_m"], s[-1], rel_tol=1e-4)
    # bearing spacing is refused on an elliptic mission, with one line
    code, out, err = run(capsys, "targets", str(mission), "--drones", "4", "--spacing", "bearing")
    assert code == 2 and "polar shape" in err and err.count("\n") == 1


def test_polar_kind_on_a_non_star_polygon_is_refused(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out_file = tmp_path / "x.toml"
    code, _, err = run(
        capsys, "design", "--polygon", str(FINGERS), "--kind", "polar", "-o", str(out_file)
    )
    assert code == 2 and "not star-shaped" in err and "--kind elliptic" in err
    assert err.count("\n") == 1 and not out_file.exists()


def test_too_small_mission_warns_in_text_and_json(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    mission = tmp_path / "pear.toml"
    code, out, err = run(
        capsys,
        "design",
        "--shape",
        "pear",
        "--scale",
        "8",
        "--drones",
        "37",
        "-o",
        str(mission),
        "--json",
    )
    assert code == 0
    doc = json.loads(out)
    assert len(doc["warnings"]) == 1 and "scale >= " in doc["warnings"][0]
    assert "at most" in doc["warnings"][0]
    assert err.startswith("encircle: warning: 37 drones") and err.count("\n") == 1
    code, out, err = run(capsys, "targets", str(mission), "--drones", "37")
    assert code == 0 and "encircle: warning:" in err and "slot" in out
    code, out, err = run(
        capsys, "targets", str(mission), "--drones", "37", "--spacing", "arc", "--json"
    )
    doc = json.loads(out)
    assert doc["spacing"] == "arc" and len(doc["warnings"]) == 1
    assert doc["min_neighbour_distance_m"] < doc["safety_distance_m"] == 2.5
    code, out, err = run(capsys, "targets", str(mission), "--drones", "12", "--json")
    assert json.loads(out)["warnings"] == [] and err == ""


def test_version_1_missions_still_load(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    mission = tmp_path / "pear.toml"
    assert main(["design", "--shape", "pear", "--scale", "20", "-o", str(mission)]) == 0
    capsys.readouterr()
    text = mission.read_text(encoding="utf-8")
    old = text.replace("version = 2", "version = 1").replace(
        '[shape]\nkind = "polar"\n', "[shape]\n"
    )
    assert old != text and "kind" not in old.split("[source]")[0]
    legacy = tmp_path / "legacy.toml"
    legacy.write_text(old, encoding="utf-8")
    m = load_mission(legacy)
    assert m.shape.kind == "polar"
    assert dumps_mission(m) == text
    code, out, _ = run(capsys, "targets", str(legacy), "--drones", "6", "--json")
    assert code == 0 and json.loads(out)["spacing"] == "bearing"


def test_smoothing_criterion_max_keeps_the_worst_case_low(
    capsys: pytest.CaptureFixture[str],
) -> None:
    _, out, _ = run(capsys, "design", "--shape", "astroid", "--json")
    mean = json.loads(out)
    _, out, _ = run(
        capsys, "design", "--shape", "astroid", "--smoothing-criterion", "max", "--json"
    )
    worst = json.loads(out)
    assert mean["lanczos"] is True and worst["lanczos"] is False
    assert worst["error"]["rel_max"] < mean["error"]["rel_max"]
    assert math.isclose(worst["error"]["rel_max"], 0.0196, abs_tol=5e-5)
    assert math.isclose(mean["error"]["rel_max"], 0.0406, abs_tol=5e-5)
