"""End-to-end tests of simulate, demo, bench sim and the reproduce-flight pieces."""

from __future__ import annotations

import csv
import json
import subprocess
import sys
from pathlib import Path

import pytest

from encircle.cli import main
from encircle.cli.flight import SUMMARY_KEYS

SMALL = """
[shape]
kind = "circle"
harmonics = 8
scale_m = 10.0
[fleet]
drones = 4
spacing_m = 3.0
ground_below_m = 5.0
[run]
duration_s = 14.0
seed = 3
"""


def scenario(tmp_path: Path, text: str = SMALL, name: str = "small.toml") -> Path:
    p = tmp_path / name
    p.write_text(text)
    return p


def test_simulate_json_and_outputs(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "out"
    assert main(["simulate", str(scenario(tmp_path)), "--out", str(out), "--json"]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert tuple(summary) == SUMMARY_KEYS
    assert summary["drones_final"] == 4 and summary["slots_distinct"] is True
    assert set(summary["formation_error_m"]) == {"rms", "max"}
    assert set(summary["spacing_error_deg"]) == {"max"}
    for name in (
        "trajectory.csv",
        "summary.json",
        "scenario.toml",
        "paths.png",
        "min_distance.png",
        "formation.png",
    ):
        assert (out / name).stat().st_size > 0, name
    with (out / "trajectory.csv").open() as fh:
        rows = list(csv.DictReader(fh))
    assert set(rows[0]) >= {
        "time_s",
        "drone",
        "slot",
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
    }
    times = sorted({float(r["time_s"]) for r in rows})
    assert times[1] - times[0] == pytest.approx(0.1)
    assert len(rows) == 4 * len(times)
    assert abs(float(rows[-1]["lat_deg"]) - 49.443) < 0.01


def test_simulate_human_with_gif(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    text = SMALL.replace("duration_s = 14.0", "duration_s = 4.0")
    out = tmp_path / "g"
    assert main(["simulate", str(scenario(tmp_path, text)), "--out", str(out), "--gif"]) == 0
    printed = capsys.readouterr().out
    assert "formation error" in printed and "min separation" in printed
    assert (out / "flight.gif").read_bytes()[:6] in (b"GIF89a", b"GIF87a")


@pytest.mark.parametrize(
    ("text", "needle"),
    [
        (SMALL.replace("duration_s = 14.0", "duration_s = -1.0"), "duration_s"),
        (SMALL + "\n[extra]\nfoo = 1\n", "extra"),
        (SMALL + "\n[[events]]\nt_s = 1.0\nleave = 9\n", "leave"),
        (SMALL.replace('kind = "circle"', 'samples = "nothere.csv"'), "nothere.csv"),
        (SMALL + "\n[reference]\nlat = nan\n", "lat"),
        (SMALL.replace("seed = 3", "seed = 3\nlog_rate_hz = 0.0"), "log_rate_hz"),
    ],
)
def test_bad_scenarios_exit_2_without_outputs(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], text: str, needle: str
) -> None:
    out = tmp_path / "never"
    assert main(["simulate", str(scenario(tmp_path, text, "bad.toml")), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.startswith("encircle: error: ") and err.count("\n") == 1
    assert needle in err and "bad.toml" in err
    assert not out.exists()
    assert not any(p.name.startswith(".never") for p in tmp_path.iterdir())


def test_missing_scenario_file(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["simulate", str(tmp_path / "nope.toml")]) == 2
    assert "nope.toml" in capsys.readouterr().err


def test_bench_sim_json(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["bench", "sim", "--drones", "30", "--duration-s", "1", "--json"]) == 0
    r = json.loads(capsys.readouterr().out)
    assert {"drones", "steps", "realtime_factor"} <= set(r)
    assert r["drones"] == 30 and r["steps"] == 50 and r["realtime_factor"] > 0
    assert r["allocation"] == "protocol" and r["loss"] == 0.2 and r["state"] == "medium"
    assert r["messages"] > 0
    args = ["bench", "sim", "--drones", "200", "--duration-s", "0.2", "--json"]
    assert main([*args, "--allocation", "direct", "--state", "direct"]) == 0
    r = json.loads(capsys.readouterr().out)
    assert r["allocation"] == "direct" and r["what"] == "physics and control only"
    assert r["messages"] == 0 and r["loss"] is None


def test_demo_without_gif(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "demo"
    assert main(["demo", "--out", str(out), "--no-gif", "--json"]) == 0
    s = json.loads(capsys.readouterr().out)
    assert s["drones_final"] == 16 and s["slots_distinct"]
    assert s["collisions"] == 0 and s["min_separation_m"] >= 1.0
    assert s["formation_error_m"]["rms"] < 0.5
    assert (out / "paths.png").exists() and not (out / "flight.gif").exists()


def test_reproduce_pieces(tmp_path: Path) -> None:
    from encircle.reproduce.flight import figure_20, figures_17_19

    f20 = figure_20(tmp_path)
    assert f20["paper_min_m"] == 4.22 and f20["collisions"] == 0
    assert f20["min_separation_m"] >= 1.0
    rows = figures_17_19(tmp_path, rate_deg_s=5.0, turn_deg=60.0)
    assert [r["figure"] for r in rows] == ["fig17", "fig18", "fig19"]
    for r in rows:
        assert r["deviation_max_pct"] < 10.0  # the paper's bound
        assert r["turn_deg"] > 20.0
    for name in ("fig17.png", "fig18.png", "fig19.png", "fig20.png"):
        assert (tmp_path / name).stat().st_size > 10_000


def test_subprocess_bad_input(tmp_path: Path) -> None:
    bad = scenario(tmp_path, SMALL + "\n[run]\n", "dup.toml")
    proc = subprocess.run(
        [sys.executable, "-m", "encircle", "simulate", str(bad)],
        capture_output=True,
        text=True,
        timeout=60,
        cwd=tmp_path,
    )
    assert proc.returncode == 2
    assert proc.stderr.count("\n") == 1 and "dup.toml" in proc.stderr
    assert "Traceback" not in proc.stderr
