"""``encircle sweep`` end to end (in process): output files, --json keys, bad input."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from encircle.cli import main

SPEC = """
kind = "flight"
seeds = 2
metrics = ["collisions", "min_separation_m"]
[base.shape]
kind = "circle"
harmonics = 8
scale_m = 10.0
[base.fleet]
drones = 2
spacing_m = 3.0
ground_below_m = 5.0
[base.run]
duration_s = 1.0
dt_s = 0.05
log_rate_hz = 0.0
[vary]
"fleet.drones" = [2, 3]
"""


def test_sweep_local_json(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    spec = tmp_path / "s.toml"
    spec.write_text(SPEC, encoding="utf-8")
    out = tmp_path / "out"
    assert main(["sweep", str(spec), "--local", "--out", str(out), "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert {"runs", "failed", "table", "csv"} <= set(doc)
    assert (doc["runs"], doc["ran"], doc["failed"]) == (4, 4, 0)
    assert Path(doc["table"]) == out / "table.parquet" and Path(doc["csv"]).exists()
    for name in ("summary.json", "summary.csv", "runs.jsonl", "plot_min_separation_m.png"):
        assert (out / name).exists()
    assert main(["sweep", str(spec), "--local", "--out", str(out)]) == 0
    text = capsys.readouterr().out
    assert "0 run now, 4 already done" in text


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--local", "--scheduler", "tcp://127.0.0.1:1"], "exclude each other"),
        (["--scheduler", "127.0.0.1:8786"], "expected tcp://HOST:PORT"),
        (["--workers", "0"], "--workers"),
    ],
)
def test_sweep_bad_options(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], args: list[str], message: str
) -> None:
    spec = tmp_path / "s.toml"
    spec.write_text(SPEC, encoding="utf-8")
    assert main(["sweep", str(spec), *args]) == 2
    err = capsys.readouterr().err
    assert err.startswith("encircle: error: ") and err.count("\n") == 1 and message in err


def test_sweep_bad_spec_writes_nothing(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    spec = tmp_path / "s.toml"
    spec.write_text(SPEC.replace('"fleet.drones"', '"fleet.drone"'), encoding="utf-8")
    out = tmp_path / "out"
    assert main(["sweep", str(spec), "--local", "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "drone: unknown key" in err
    assert not out.exists()
    assert main(["sweep", str(tmp_path / "missing.toml")]) == 2
    assert "cannot read sweep spec" in capsys.readouterr().err
