"""The paper's configuration as data, paper-dynamic's one change at a time, Fig. 3 timing."""

from __future__ import annotations

import math
import tomllib
from pathlib import Path

import pytest

from encircle.cli import main
from encircle.errors import ScenarioError
from encircle.sim.allocation import (
    AllocationHost,
    AllocationScenario,
    allocation_document,
    allocation_scenario,
    run_allocation,
)
from encircle.sim.network import BroadcastMedium, NetworkConfig
from encircle.sim.scenario import (
    PAPER_AVOIDANCE,
    controller_config,
    dump_scenario,
    load_scenario,
    parse_scenario,
)

SMALL = {
    "shape": {"kind": "pear", "harmonics": 32, "scale_m": 10.0},
    "fleet": {"drones": 3, "spacing_m": 3.0, "ground_below_m": 5.0},
    "run": {"duration_s": 3.0, "dt_s": 0.05, "log_rate_hz": 0.0},
}


def test_paper_section_selects_the_paper_configuration() -> None:
    ours = parse_scenario(SMALL)
    paper = parse_scenario({**SMALL, "paper": {"reproduction": True}})
    assert ours.shape.method == "exact" and paper.shape.method == "paper"
    assert paper.fleet.protocol == "paper-static"  # no joins or leaves
    for name, value in PAPER_AVOIDANCE.items():
        assert getattr(paper.avoidance, name) == value
        assert getattr(ours.avoidance, name) != value
    assert paper.avoidance.threshold_m == ours.avoidance.threshold_m
    pos = controller_config(paper).position
    assert math.isinf(pos.max_speed_ms) and math.isinf(pos.max_avoid_vz_ms)
    assert controller_config(ours).position.max_speed_ms == 8.0
    with_leave = parse_scenario(
        {**SMALL, "paper": {"reproduction": True}, "events": [{"t_s": 1.0, "leave": 1}]}
    )
    assert with_leave.fleet.protocol == "paper-dynamic"
    # spares take off as joiners: the dynamic protocol (paper-static refuses them)
    spares = {"battery": {"capacity_wh": 20.0}, "spares": {"count": 1}}
    with_spares = parse_scenario({**SMALL, "paper": {"reproduction": True}, **spares})
    assert with_spares.fleet.protocol == "paper-dynamic"
    again = parse_scenario(tomllib.loads(dump_scenario(paper)))
    assert again.paper.reproduction and again.avoidance == paper.avoidance


@pytest.mark.parametrize(
    ("extra", "message"),
    [
        ({"avoidance": {"swirl": 0.3}}, "swirl"),
        ({"avoidance": {"target_aware": True}}, "target_aware"),
        ({"avoidance": {"approach_decel_ms2": 3.0}}, "approach_decel_ms2"),
        ({"fleet": {**SMALL["fleet"], "protocol": "gossip-rank"}}, "not one of the paper"),
        ({"paper": {"reproduction": True, "year": 2023}}, "year: unknown key"),
    ],
)
def test_paper_conflicts_are_refused(extra: dict[str, object], message: str) -> None:
    doc = {**SMALL, "paper": {"reproduction": True}, **extra}
    with pytest.raises(ScenarioError, match=message):
        parse_scenario(doc)


@pytest.mark.parametrize(
    ("events", "message"),
    [
        ([{"t_s": 5.0, "leave": 2}], "2 simultaneous leaves never re-form"),
        ([{"t_s": 5.0, "leave": 1}, {"t_s": 6.0, "leave": 1}], "needs >= 2 s between"),
        ([{"t_s": 5.0, "leave": 1, "silent": True}], "no crash detection"),
    ],
)
def test_paper_dynamic_flight_refuses_what_it_cannot_survive(
    events: list[dict[str, object]], message: str
) -> None:
    doc = {**SMALL, "fleet": {**SMALL["fleet"], "protocol": "paper-dynamic"}, "events": events}
    with pytest.raises(ScenarioError, match=message) as info:
        parse_scenario(doc)
    assert "\n" not in str(info.value)
    ok = {**doc, "events": [{"t_s": 5.0, "leave": 1}, {"t_s": 7.0, "leave": 1}]}
    assert parse_scenario(ok).fleet.protocol == "paper-dynamic"
    # other protocols take simultaneous leaves
    parse_scenario({**doc, "fleet": SMALL["fleet"]})


@pytest.mark.parametrize(
    ("network", "message"),
    [({"loss": 0.1}, "no loss repair"), ({"reorder": True}, "one delivery order")],
)
def test_paper_dynamic_flight_refuses_a_lossy_or_reordering_medium(
    network: dict[str, object], message: str
) -> None:
    # with 10 % loss, 29 drones all kept N = 30 after one announced leave (a lasting hole)
    fleet = {**SMALL["fleet"], "protocol": "paper-dynamic"}
    doc = {**SMALL, "fleet": fleet, "events": [{"t_s": 1.0, "leave": 1}], "network": network}
    with pytest.raises(ScenarioError, match=message) as info:
        parse_scenario(doc)
    assert "[network]" in str(info.value) and "\n" not in str(info.value)
    parse_scenario({**doc, "network": {"duplicate": 0.1}})  # still taken
    parse_scenario({**doc, "fleet": SMALL["fleet"]})  # gossip-rank takes any medium


def test_paper_dynamic_flight_refuses_a_radio_range_with_changes() -> None:
    # 16 drones on a 40 m circle, range 60 m: a leave and a join left two drones on one slot
    fleet = {**SMALL["fleet"], "protocol": "paper-dynamic"}
    ranged = {**SMALL, "fleet": fleet, "network": {"range_m": 60.0}}
    for extra, what in (
        ({"events": [{"t_s": 1.0, "leave": 1}]}, "misses the leave at t_s = 1 for good"),
        ({"events": [{"t_s": 2.0, "join": 1}]}, "misses the join at t_s = 2 for good"),
        ({"battery": {}, "spares": {"count": 1}}, "misses a spare's join for good"),
    ):
        with pytest.raises(ScenarioError, match=what) as info:
            parse_scenario({**ranged, **extra})
        assert "[network] range_m" in str(info.value) and "\n" not in str(info.value)
        parse_scenario({**ranged, **extra, "fleet": SMALL["fleet"]})  # gossip-rank relays
    # no change after take-off: the allocation happens on the compact grid, and holds
    assert parse_scenario(ranged).network.range_m == 60.0


def test_simulate_paper_option(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    f = tmp_path / "s.toml"
    f.write_text(
        '[shape]\nkind = "circle"\nharmonics = 8\nscale_m = 10.0\n'
        "[fleet]\ndrones = 2\nground_below_m = 5.0\n"
        "[run]\nduration_s = 2.0\ndt_s = 0.05\n",
        encoding="utf-8",
    )
    assert load_scenario(f, paper=True).paper.reproduction
    assert not load_scenario(f).paper.reproduction
    out = tmp_path / "o"
    assert main(["simulate", str(f), "--paper", "--out", str(out), "--json"]) == 0
    capsys.readouterr()
    written = tomllib.loads((out / "scenario.toml").read_text(encoding="utf-8"))
    assert written["paper"] == {"reproduction": True}
    assert written["fleet"]["protocol"] == "paper-static"


def _formed(host: AllocationHost) -> bool:
    return host.in_consensus and host.all_settled


def _twelve(seed: int, serial: bool) -> AllocationHost:
    medium = BroadcastMedium(NetworkConfig(total_order=True), seed=seed)
    host = AllocationHost("paper-dynamic", medium, seed=seed, serial_leaves=serial)
    host.add_drone(0.0)
    for _ in range(11):
        assert host.run_until(lambda: _formed(host), host.now + 60.0)
        host.add_drone(host.now + 0.1)
    assert host.run_until(lambda: _formed(host), host.now + 60.0)
    return host


@pytest.mark.parametrize("leaves", [2, 8])
def test_simultaneous_leaves_paper_dynamic(leaves: int) -> None:
    """Unserialised, simultaneous LEAVEs never re-form (the issue: 0 of 5); serialised
    as joins are, every run does."""
    for seed in range(2):
        for serial in (False, True):
            host = _twelve(seed, serial)
            t = host.now + 0.1
            for node in sorted(host.live)[:leaves]:
                host.leave(node, t)
            ok = host.run_until(lambda h=host: _formed(h), t + 20.0)  # type: ignore[misc]
            assert ok is serial
            if serial:
                assert len(host.live) == 12 - leaves and host.pending_leaves == 0
                assert sorted(host.slots().values()) == list(range(12 - leaves))


def test_run_allocation_simultaneous_leaves() -> None:
    for seed in range(3):
        r = run_allocation(
            AllocationScenario("paper-dynamic", 12, leaves=8, simultaneous_leaves=True), seed
        )
        assert r.success and r.final_drones == 4
        assert len({t for t, kind in r.events if kind == "leave"}) == 1
        g = run_allocation(
            AllocationScenario("gossip-rank", 12, leaves=8, simultaneous_leaves=True), seed
        )
        assert g.success and g.final_drones == 4


def test_threaded_timing_model() -> None:
    sc = AllocationScenario("paper-static", 10, timing="threaded")
    a = run_allocation(sc, 3)
    b = run_allocation(sc, 3)
    assert a == b and a.success
    assert a.first_consensus_s is not None and a.broadcasts_to_settled is not None
    assert 10 <= a.broadcasts_to_consensus <= a.broadcasts_to_settled
    assert run_allocation(AllocationScenario("gossip-rank", 10, timing="threaded"), 3).success
    with pytest.raises(ScenarioError, match="initial allocation only"):
        run_allocation(AllocationScenario("paper-static", 10, timing="threaded", joins=1), 3)


def test_allocation_documents_round_trip() -> None:
    sc = AllocationScenario("paper-dynamic", 7, loss=0.1, leaves=2, simultaneous_leaves=True)
    doc = allocation_document(sc, 5)
    back, seed = allocation_scenario(doc)
    assert (back, seed) == (sc, 5)
    with pytest.raises(ScenarioError, match=r"\[allocation\] drones: is required"):
        allocation_scenario({"allocation": {"protocol": "paper-static"}})
    with pytest.raises(ScenarioError, match=r"\[network\] los: unknown key"):
        allocation_scenario({"allocation": {"protocol": "x", "drones": 2}, "network": {"los": 0}})
    with pytest.raises(ScenarioError, match="unknown protocol"):
        allocation_scenario({"allocation": {"protocol": "x", "drones": 2}})


def test_uncapped_position_loop_adds_the_repulsion() -> None:
    import numpy as np

    from encircle.control.cascade import PositionLoopState, position_step

    p = np.array([[0.0, 5.0, -10.0]])
    target = np.array([[30.0, 0.0, -10.0]])
    rep = np.array([[0.0, 12.0, 0.0]])
    for doc, capped in ((SMALL, True), ({**SMALL, "paper": {"reproduction": True}}, False)):
        cfg = controller_config(parse_scenario(doc))
        state = PositionLoopState.start(p)
        with_rep, _ = position_step(state, p, target, 0.02, cfg, repulsion_ned=rep)
        alone, _ = position_step(state, p, target, 0.02, cfg)
        speed = float(np.hypot(*with_rep.velocity_ned[0, :2]))
        if capped:
            assert speed <= cfg.position.max_speed_ms + 1e-9
        else:
            assert np.allclose(with_rep.velocity_ned, alone.velocity_ned + rep)
            assert speed > 8.0
