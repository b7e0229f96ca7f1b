"""The scenario's ``[protocol]`` table: parsing, errors, writing back, sweeps, the world."""

from __future__ import annotations

import copy
import tomllib
from typing import Any

import pytest

from encircle.errors import ScenarioError
from encircle.protocol import GossipRankAgent
from encircle.protocol.messages import MAX_RELAYED
from encircle.sim.scenario import dump_scenario, parse_scenario, scenario_to_dict
from encircle.sim.world import World
from encircle.sweep.spec import set_dotted


def doc(**sections: Any) -> dict[str, Any]:
    base: dict[str, Any] = {
        "shape": {"kind": "circle", "harmonics": 8, "scale_m": 10.0},
        "fleet": {"drones": 4, "takeoff": "line", "spacing_m": 3.0, "ground_below_m": 8.0},
        "run": {"duration_s": 8.0, "dt_s": 0.05, "seed": 3, "log_rate_hz": 1.0},
    }
    for k, v in sections.items():
        base[k] = {**base.get(k, {}), **v} if isinstance(v, dict) else v
    return base


def test_the_table_is_parsed_typed_and_sorted() -> None:
    s = parse_scenario(doc(protocol={"relay_hops": 4, "beat_s": 1, "lease_periods": 2}))
    assert s.protocol_options == (("beat_s", 1.0), ("lease_periods", 2), ("relay_hops", 4))
    assert [type(v) for _, v in s.protocol_options] == [float, int, int]
    assert parse_scenario(doc()).protocol_options == ()


@pytest.mark.parametrize(
    ("extra", "key", "words"),
    [
        ({"protocol": {"nope_s": 1.0}}, "nope_s", "not a parameter of protocol 'gossip-rank'"),
        ({"protocol": {"relay_hops": 1}}, "relay_hops", f"integer in [2, {2 + MAX_RELAYED}]"),
        ({"protocol": {"relay_hops": 2 + MAX_RELAYED + 1}}, "relay_hops", "integer in [2,"),
        ({"protocol": {"relay_hops": 3.0}}, "relay_hops", "an integer"),
        ({"protocol": {"lease_periods": 1}}, "lease_periods", "integer >= 2"),
        ({"protocol": {"redundancy": 0}}, "redundancy", "integer >= 1"),
        ({"protocol": {"beat_s": 0.0}}, "beat_s", ">= 0.05"),
        ({"protocol": {"beat_s": 0.049}}, "beat_s", ">= 0.05, got 0.049"),
        ({"protocol": {"beat_s": float("inf")}}, "beat_s", "finite"),
        ({"protocol": {"beat_s": True}}, "beat_s", "got True"),
        ({"protocol": {"settle_s": -0.1}}, "settle_s", ">= 0"),
        ({"protocol": {"tombstone_ttl_s": "long"}}, "tombstone_ttl_s", "got 'long'"),
        # paper-static / paper-dynamic have their own parameters, not gossip-rank's
        (
            {"fleet": {"protocol": "paper-static"}, "protocol": {"relay_hops": 3}},
            "relay_hops",
            "not a parameter of protocol 'paper-static' (its parameters: loop_s,",
        ),
        (
            {"fleet": {"protocol": "paper-dynamic"}, "protocol": {"loop_s": 0.0}},
            "loop_s",
            "> 0",
        ),
        # [paper] chooses the protocol first: the table is checked against that one
        (
            {"paper": {"reproduction": True}, "protocol": {"beat_s": 1.0}},
            "beat_s",
            "not a parameter of protocol 'paper-static'",
        ),
    ],
)
def test_errors_name_the_key_on_one_line(extra: dict[str, Any], key: str, words: str) -> None:
    with pytest.raises(ScenarioError) as info:
        parse_scenario(doc(**extra), origin="s.toml")
    text = str(info.value)
    assert text.startswith(f"s.toml: [protocol] {key}: ")
    assert words in text and "\n" not in text


def test_the_table_must_be_a_table() -> None:
    with pytest.raises(ScenarioError, match=r"\[protocol\] must be a table"):
        parse_scenario({**doc(), "protocol": 3}, origin="s.toml")


def test_paper_protocols_take_their_own_parameters() -> None:
    s = parse_scenario(doc(fleet={"protocol": "paper-static"}, protocol={"loop_s": 0}))
    assert s.protocol_options == (("loop_s", 0.0),)
    s = parse_scenario(doc(paper={"reproduction": True}, protocol={"timeout_s": 0.5}))
    assert s.fleet.protocol == "paper-static" and s.protocol_options == (("timeout_s", 0.5),)


def test_round_trip_through_dump_scenario() -> None:
    s = parse_scenario(doc(protocol={"relay_hops": 5, "beat_s": 0.75}))
    assert scenario_to_dict(s)["protocol"] == {"beat_s": 0.75, "relay_hops": 5}
    back = parse_scenario(tomllib.loads(dump_scenario(s)))
    assert back.protocol_options == s.protocol_options
    assert back == s
    assert "protocol" not in scenario_to_dict(parse_scenario(doc()))


def test_a_sweep_addresses_the_table_by_dotted_keys() -> None:
    base = doc()
    for hops in (2, 6):
        cell = copy.deepcopy(base)
        set_dotted(cell, "protocol.relay_hops", hops)
        assert parse_scenario(cell).protocol_options == (("relay_hops", hops),)
    cell = copy.deepcopy(base)
    set_dotted(cell, "protocol.relay_hops", 1)
    with pytest.raises(ScenarioError, match=r"\[protocol\] relay_hops"):
        parse_scenario(cell, origin="sweep")


def _beats(world: World) -> int:
    agents = world.agents.values()
    assert agents and all(isinstance(a, GossipRankAgent) for a in agents)
    return sum(a.sent["beat"] for a in agents if isinstance(a, GossipRankAgent))


def test_the_options_reach_every_drones_agent() -> None:
    plain = World(parse_scenario(doc()), record=False)
    plain.run()
    tuned = World(parse_scenario(doc(protocol={"beat_s": 1.0, "relay_hops": 3})), record=False)
    tuned.run()
    assert tuned.core_config.protocol_options == (("beat_s", 1.0), ("relay_hops", 3))
    for core in tuned.cores.values():
        assert isinstance(core.agent, GossipRankAgent)
        assert core.agent._p_beat == 1.0 and core.agent._p_hops == 3
    for core in plain.cores.values():
        assert isinstance(core.agent, GossipRankAgent)
        assert core.agent._p_beat == 0.5 and core.agent._p_hops == 32
    # the same seeded run: a heartbeat period twice as long sends about half the BEATs
    base, slow = _beats(plain), _beats(tuned)
    assert base >= 40
    assert 0.35 < slow / base < 0.65
