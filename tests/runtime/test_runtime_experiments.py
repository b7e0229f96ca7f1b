"""``reproduce experiments`` (Figs. 22-23): scenarios, figures and plots, without processes.

The flights themselves take about 5 minutes of real processes (docs/runtime.md); here
the scenarios are checked and the figure code is run on synthetic samples whose answer
is known.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from encircle.cli import main
from encircle.reproduce import experiments as ex
from encircle.runtime.fleet_scenario import Sample, ScenarioRun, check_runnable
from encircle.shapes.targets import slot_targets
from encircle.sim.scenario import parse_scenario


def _run(samples: list[Sample], shape: object = None) -> ScenarioRun:
    summary = {"collisions": 0}
    return ScenarioRun(summary, samples, [], None, shape)  # type: ignore[arg-type]


def _sample(t: float, pos: np.ndarray) -> Sample:
    ids = np.arange(len(pos), dtype=np.int64)
    z = np.zeros(len(pos), dtype=np.int64)
    return Sample(t, ids, pos, z, z + len(pos), np.zeros(len(pos)), ids, pos)


def test_scenarios_parse_and_can_run_on_processes() -> None:
    for doc in (ex.fig22_document(), ex.fig23_document()):
        check_runnable(parse_scenario(doc, origin="fig"))
    s22 = parse_scenario(ex.fig22_document(), origin="fig22")
    assert s22.shape.pose.scale == 50.0
    assert s22.shape.pose.tilt_angle_rad == pytest.approx(math.radians(10.0))
    (follow,) = s22.events
    assert follow.kind == "follow" and follow.rate_deg_s == 2.0
    assert s22.run.duration_s >= ex.FIG22_FOLLOW_AT_S + 180.0  # a full turn at 2°/s


def test_fig23_pose_events_swap_a_and_b() -> None:
    s = parse_scenario(ex.fig23_document(), origin="fig23")
    poses = [e for e in s.events if e.kind == "pose"]
    assert [e.t_s for e in poses] == list(ex.FIG23_SWAPS_S)
    a, b = ex.FIG23_HALF_M, -ex.FIG23_HALF_M
    before = slot_targets(s.shape, [0, 1], [2, 2])
    np.testing.assert_allclose(before[:, 0], [a, b], atol=1e-6)
    for k, ev in enumerate(poses):
        assert ev.pose is not None
        t = slot_targets(s.shape.with_pose(ev.pose), [0, 1], [2, 2])
        expect = [b, a] if k % 2 == 0 else [a, b]
        np.testing.assert_allclose(t[:, 0], expect, atol=1e-6)
        np.testing.assert_allclose(t[:, 1:], 0.0, atol=1e-6)  # on AB, at C's altitude
    (pole,) = [e for e in s.events if e.kind == "obstacle"]
    assert pole.t_s == 0.0 and pole.radius_m == ex.FIG23_POLE_M


def test_fig22_figures_on_a_path_on_the_shape(tmp_path: Path) -> None:
    s = parse_scenario(ex.fig22_document(), origin="fig22")
    t = np.arange(40.0, 130.0, 0.2)
    beta = np.radians(2.0 * (t - 40.0))  # 2°/s, half a turn
    on = s.shape.points_ned(beta)
    off = on * 1.02  # 2 % outside along the ray from C
    run = _run([_sample(float(tt), p.reshape(1, 3)) for tt, p in zip(t, off, strict=True)])
    f = ex.fig22_figures(run, s)
    assert f["deviation_mean_pct"] == pytest.approx(2.0, abs=0.05)
    assert f["turn_deg"] == pytest.approx(180.0, abs=1.0)
    assert f["rate_measured_deg_s"] == pytest.approx(2.0, abs=0.05)
    ex.plot_fig22(run, s, f, tmp_path / "fig22.png")
    assert (tmp_path / "fig22.png").read_bytes()[:4] == b"\x89PNG"


def test_fig23_figures_on_two_known_paths(tmp_path: Path) -> None:
    samples = []
    for k, t in enumerate(np.arange(0.0, 90.0, 0.2)):
        y = 10.0 - 20.0 * min(1.0, max(0.0, (t - 30.0) / 10.0))  # 0 goes A -> B
        side = 3.0 if 34.0 < t < 36.0 else 0.0  # drone 1 steps 3 m east near C
        p = np.array([[y, 0.0, 0.0], [-y, side, 0.0]])
        samples.append(_sample(float(t), p))
        del k
    f = ex.fig23_figures(_run(samples))
    assert f["min_drone_distance_m"] == pytest.approx(3.0, abs=0.05)  # passing at C
    assert f["max_off_ab_m"] == pytest.approx(3.0)
    assert f["min_pole_clearance_m"] == pytest.approx(-ex.FIG23_POLE_M, abs=0.05)
    ex.plot_fig23(_run(samples), f, tmp_path / "fig23.png")
    assert (tmp_path / "fig23.png").read_bytes()[:4] == b"\x89PNG"


def test_report_lines_print_ours_beside_the_papers() -> None:
    report = {
        "figure_22": {"deviation_mean_pct": 1.0, "paper": ex.PAPER_FIG22},
        "figure_23": {"min_drone_distance_m": 2.0, "collisions": 0, "paper": ex.PAPER_FIG23},
    }
    lines = ex.report_lines(report)
    assert any("1.00 %" in line for line in lines) and any("paper:" in line for line in lines)


def test_command_is_registered(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["reproduce", "experiments", "--help"]) == 0
    out = capsys.readouterr().out
    assert "Figs. 22-23" in out and "--out" in out and "--json" in out
