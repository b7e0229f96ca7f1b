"""End-to-end tests of `encircle design`, `encircle targets`, `encircle reproduce shapes`."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from encircle.cli import main
from encircle.mission import load_mission


def run(capsys: pytest.CaptureFixture[str], *args: str) -> tuple[int, str, str]:
    code = main(list(args))
    out, err = capsys.readouterr()
    return code, out, err


def test_design_then_targets(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    mission = tmp_path / "pear.toml"
    plot = tmp_path / "pear.png"
    code, out, err = run(
        capsys,
        "design",
        "--shape",
        "pear",
        "--scale",
        "20",
        "--reference",
        "49.44,1.09,60",
        "--threshold",
        "1e-3",
        "-o",
        str(mission),
        "--plot",
        str(plot),
    )
    assert code == 0, err
    assert "2 kept" in out and "mean relative error" in out
    assert plot.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    m = load_mission(mission)
    assert list(m.shape.harmonics.index) == [0, 3] and m.shape.pose.scale == 20.0
    assert m.source["kind"] == "builtin" and m.source["name"] == "pear"

    code, out, err = run(capsys, "targets", str(mission), "--drones", "6", "--json")
    assert code == 0, err
    targets = json.loads(out)["targets"]
    assert [t["slot"] for t in targets] == list(range(6))
    keys = {
        "slot",
        "beta_deg",
        "arc_m",
        "north_m",
        "east_m",
        "down_m",
        "distance_m",
        "gamma_deg",
        "lat",
        "lon",
        "alt_m",
    }
    assert all(set(t) == keys for t in targets)
    # pear at scale 20: d(0) = 20, d(60°) = 20·4/6
    assert math.isclose(targets[0]["distance_m"], 20.0, rel_tol=1e-9)
    assert math.isclose(targets[1]["distance_m"], 20 * 4 / 6, rel_tol=1e-9)
    assert math.isclose(targets[0]["north_m"], 20.0, rel_tol=1e-9)
    # NED is the tangent plane at C: 20 m away the ellipsoidal altitude is d²/2R higher
    assert targets[0]["lat"] > 49.44
    assert math.isclose(targets[0]["alt_m"], 60.0 + 400 / (2 * 6.371e6), abs_tol=1e-6)

    code, out, _ = run(capsys, "targets", str(mission), "--drones", "3")
    assert code == 0 and out.splitlines()[0].split()[:4] == ["slot", "beta_deg", "arc_m", "north_m"]


def test_design_json_and_tilt(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    mission = tmp_path / "star.toml"
    code, out, err = run(
        capsys,
        "design",
        "--shape",
        "star",
        "--param",
        "n=0.5",
        "--harmonics",
        "100",
        "--tilt-axis",
        "0,1,0",
        "--tilt-angle-deg",
        "10",
        "--rotation-deg",
        "30",
        "--json",
        "-o",
        str(mission),
    )
    assert code == 0, err
    doc = json.loads(out)
    assert doc["harmonics_kept"] == 100
    assert set(doc["error"]) == {"abs_mean", "abs_max", "abs_var", "rel_mean", "rel_max", "rel_var"}
    code, out, _ = run(capsys, "targets", str(mission), "--drones", "8", "--json")
    t = json.loads(out)["targets"]
    pts = np.array([[x["north_m"], x["east_m"], x["down_m"]] for x in t])
    normal = np.array([math.sin(math.radians(10)), 0.0, math.cos(math.radians(10))])
    np.testing.assert_allclose(pts @ normal, 0.0, atol=1e-9)
    np.testing.assert_allclose(np.linalg.norm(pts, axis=1), [x["distance_m"] for x in t])


def test_design_from_samples_and_polygon(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    csv = tmp_path / "plume.csv"
    beta = np.arange(0, 360, 15.0)
    csv.write_text(
        "beta_deg,distance_m\n"
        + "".join(f"{b},{100 + 20 * math.cos(math.radians(2 * b))}\n" for b in beta)
    )
    code, out, err = run(capsys, "design", "--samples", str(csv), "--json")
    assert code == 0, err
    doc = json.loads(out)
    assert doc["harmonics_kept"] == 12 and doc["error"]["rel_max"] < 1e-9

    gj = tmp_path / "site.geojson"
    ring = [[1.0, 49.0], [1.002, 49.0], [1.002, 49.002], [1.0, 49.002], [1.0, 49.0]]
    gj.write_text(json.dumps({"type": "Polygon", "coordinates": [ring]}))
    mission = tmp_path / "site.toml"
    code, out, err = run(
        capsys, "design", "--polygon", str(gj), "--harmonics", "64", "-o", str(mission)
    )
    assert code == 0, err
    m = load_mission(mission)
    assert abs(m.reference.lat_deg - 49.001) < 1e-5 and abs(m.reference.lon_deg - 1.001) < 1e-5
    assert m.source["kind"] == "polygon" and len(m.source["sha256"]) == 64


BAD_CSV = "beta_deg,distance_m\n0,1\n90,-1\n180,1\n"


@pytest.mark.parametrize(
    ("args", "match"),
    [
        (["--shape", "blob"], "unknown shape 'blob'"),
        (["--shape", "star", "--param", "q=1"], "unknown parameter 'q'"),
        (["--shape", "star", "--param", "n"], "NAME=VALUE"),
        (["--shape", "star", "--harmonics", "501"], "at most 500"),
        (["--shape", "star", "--tilt-axis", "0,0,0"], "tilt axis must be non-zero"),
        (["--shape", "star", "--tilt-axis", "1,0"], "--tilt-axis needs 3"),
        (["--shape", "star", "--scale", "0"], "scale must be"),
        (["--shape", "star", "--reference", "95,0,0"], "latitude"),
        (["--shape", "star", "--samples", "x.csv"], "exactly one source"),
        ([], "exactly one source"),
        (["--shape", "star", "--max-error", "1e-9", "--harmonics", "4"], "no harmonic subset"),
        (["--samples", "@BAD"], "must be > 0"),
        (["--samples", "@MISSING"], "cannot read samples file"),
        (["--polygon", "@LSHAPE", "--kind", "polar"], "not star-shaped"),
    ],
)
def test_design_bad_input_exits_2_and_writes_nothing(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], args: list[str], match: str
) -> None:
    bad = tmp_path / "bad.csv"
    bad.write_text(BAD_CSV)
    lshape = tmp_path / "l.json"
    lshape.write_text(
        json.dumps({"north_m": [-1, -1, 10, 10, 1, 1], "east_m": [-1, 10, 10, 9, 9, -1]})
    )
    subst = {"@BAD": str(bad), "@MISSING": str(tmp_path / "none.csv"), "@LSHAPE": str(lshape)}
    args = [subst.get(a, a) for a in args]
    out_dir = tmp_path / "out"
    code, out, err = run(
        capsys, "design", *args, "-o", str(out_dir / "m.toml"), "--plot", str(out_dir / "p.png")
    )
    assert code == 2
    assert out == ""
    assert err.count("\n") == 1 and err.startswith("encircle: error: ")
    assert match in err
    assert not out_dir.exists() or not any(out_dir.iterdir())


def test_targets_bad_mission(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    bad = tmp_path / "m.toml"
    bad.write_text('format = "encircle-mission"\nversion = 7\n')
    code, _, err = run(capsys, "targets", str(bad), "--drones", "3")
    assert code == 2 and "version" in err and str(bad) in err and err.count("\n") == 1
    code, _, err = run(capsys, "targets", str(tmp_path / "nope.toml"), "--drones", "3")
    assert code == 2 and "cannot read" in err
    good = tmp_path / "g.toml"
    assert run(capsys, "design", "--shape", "circle", "-o", str(good))[0] == 0
    code, _, err = run(capsys, "targets", str(good), "--drones", "0")
    assert code == 2 and "--drones" in err


def test_reproduce_shapes(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out_dir = tmp_path / "repro"
    code, out, err = run(capsys, "reproduce", "shapes", "--json", "--out", str(out_dir))
    assert code == 0, err
    doc = json.loads(out)
    assert {"table_A3", "table_1", "table_A1", "table_A2"} <= set(doc)
    a3 = doc["table_A3"]
    assert len(a3) == 45
    assert {"harmonics", "shape", "paper_percent", "paper_method_percent", "exact_percent"} <= set(
        a3[0]
    )
    # eq. (3) read literally lands near the published numbers (pear at 5 harmonics is a
    # misprint in the paper: 10.3 for 1.03)
    for r in a3:
        if (r["shape"], r["harmonics"]) == ("pear", 5):
            continue
        assert (
            abs(r["paper_method_percent"] - r["paper_percent"]) < 0.03 * r["paper_percent"] + 0.25
        )
    for r in doc["table_1"]:
        assert r["harmonics_kept"] == r["paper_harmonics_kept"]
    for r in doc["table_A1"] + doc["table_A2"]:
        assert abs(r["paper_method_percent"] - r["paper_percent"]) < 0.07 * r["paper_percent"]
    names = sorted(p.name for p in out_dir.iterdir())
    assert "shapes_tables.json" in names and sum(n.endswith(".png") for n in names) == 4
    code, out, _ = run(capsys, "reproduce", "shapes")
    assert code == 0 and "Table A3" in out and "Table 1" in out


def test_console_script_subprocess(tmp_path: Path) -> None:
    res = subprocess.run(
        [sys.executable, "-m", "encircle", "design", "--shape", "peanut", "--harmonics", "2000"],
        capture_output=True,
        text=True,
        timeout=60,
        check=False,
    )
    assert res.returncode == 2
    assert res.stderr.strip().startswith("encircle: error:") and "Traceback" not in res.stderr
