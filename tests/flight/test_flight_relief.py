"""Battery relief by hand-over: the spare takes the tired drone's slot, nobody else moves."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from encircle.cli import main
from encircle.drone.core import RELIEF_ABOVE_M
from encircle.drone.phase import Phase
from encircle.reproduce.endurance import endurance_document
from encircle.sim.scenario import parse_scenario
from encircle.sim.world import World


def test_a_relief_takes_the_slot_over_and_no_other_drone_changes_slot() -> None:
    doc = endurance_document(slots=5, spares=3, duration_s=95.0, seed=2)
    # packs low enough that swaps start soon after the first formation
    doc["battery"].update(start_pct=37.0, start_spread_pct=4.0)
    w = World(parse_scenario(doc, origin="relief"), record=False)
    seen: dict[int, set[int]] = {}
    handed: set[int] = set()
    waiting_heights: list[float] = []
    while w.time < 95.0 - 1e-9:
        w.run(until_s=w.time + 0.2)
        if w.formation_time is None:
            continue
        for d, core in w.cores.items():
            # (a relief's own view may hold both keys for the few ms between its CLAIM and
            # the relieved drone's LEAVE: views of another size are not counted)
            flying = core.phase in (Phase.FORMING, Phase.FOLLOWING)
            if flying and core.slot is not None and core.fleet_size == 5:
                seen.setdefault(d, set()).add(core.slot)
        for s in w._reliefs:
            duty = w.cores[s].relief
            if w.cores[s].phase is Phase.HOLDING and duty is not None and duty.sender in w.cores:
                row = list(w.fleet.ids).index(s)
                waiting_heights.append(float(w.fleet.quad.position_ned[row, 2]))
        handed |= {int(e.split()[1]) for _, e in w.event_log if "takes over" in e}
    s = w.summary()
    assert w.hand_overs == 3 and s["swaps"] == 3  # (the spares run out at 106 s)
    assert s["collisions"] == 0 and s["min_separation_m"] > 2.0
    # every drone kept one slot the whole time it was in the formation: a hand-over
    # changes no other drone's slot (a join + leave would re-space everybody twice)
    assert all(len(slots) == 1 for slots in seen.values()), seen
    assert handed and all(len(seen.get(d, {0})) == 1 for d in handed)
    # reliefs climb to wait above the formation plane (z = 0), beyond the avoidance threshold
    assert waiting_heights and min(waiting_heights) < -0.9 * RELIEF_ABOVE_M
    assert s["slot_gap_s"] <= 12.0
    assert np.isfinite(s["formation_error_m"]["rms"])


def test_reproduce_endurance_cli_reports_and_plots(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "end"
    args = ["reproduce", "endurance", "--out", str(out), "--json"]
    assert main([*args, "--duration-s", "60", "--slots", "3", "--spares", "1"]) == 0
    report = json.loads(capsys.readouterr().out)
    for key in ("slot_gap_s", "collisions", "swaps", "hand_overs", "min_separation_m"):
        assert key in report
    assert report["collisions"] == 0 and report["simulated_s"] == pytest.approx(60.0)
    assert (out / "endurance.png").stat().st_size > 0
    assert json.loads((out / "endurance.json").read_text())["slots"] == 3
