"""The protocols' parameter tables: they match the agents, and every host checks with them."""

from __future__ import annotations

import inspect
import math
import random

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from encircle.errors import ProtocolError, ScenarioError
from encircle.protocol import (
    PROTOCOLS,
    OptionError,
    Parameter,
    check_options,
    create_agent,
    parse_option,
)
from encircle.protocol.messages import MAX_RELAYED
from encircle.sim.allocation import (
    AllocationHost,
    AllocationScenario,
    allocation_document,
    allocation_scenario,
)
from encircle.sim.network import BroadcastMedium, NetworkConfig

HOST_ARGUMENTS = {"self", "rng", "fleet_size", "now"}


@pytest.mark.parametrize("name", sorted(PROTOCOLS))
def test_each_table_is_the_agents_keyword_parameters(name: str) -> None:
    info = PROTOCOLS[name]
    sig = inspect.signature(info.factory.__init__)  # type: ignore[misc]
    own = {k: p for k, p in sig.parameters.items() if k not in HOST_ARGUMENTS}
    assert set(own) == set(info.parameters)
    for key, p in info.parameters.items():
        assert own[key].default == p.default, key
        assert type(own[key].default) is (int if p.integer else float), key
        assert p.check(key, p.default) == p.default  # the default is accepted


def test_gossip_rank_bounds() -> None:
    t = PROTOCOLS["gossip-rank"].parameters
    assert (t["relay_hops"].low, t["relay_hops"].high) == (2, 2 + MAX_RELAYED)
    assert t["relay_hops"].integer and t["lease_periods"].integer and t["redundancy"].integer
    assert t["lease_periods"].low == 2 and t["redundancy"].low == 1
    assert t["tombstone_ttl_s"].low_open
    assert t["beat_s"].low == 0.05 and not t["beat_s"].low_open  # 20 Hz at most
    assert PROTOCOLS["paper-dynamic"].parameters["loop_s"].low_open
    assert PROTOCOLS["paper-static"].parameters["timeout_s"].low_open
    assert not PROTOCOLS["paper-static"].parameters["loop_s"].low_open  # 0: answer at once


def _in_bounds(p: Parameter) -> st.SearchStrategy[int | float]:
    if p.integer:
        return st.integers(int(p.low) + int(p.low_open), int(p.high) if p.high else 10**6)
    return st.floats(p.low, p.high or 1e6, exclude_min=p.low_open)


@st.composite
def _valid(draw: st.DrawFn) -> tuple[str, dict[str, int | float]]:
    name = draw(st.sampled_from(sorted(PROTOCOLS)))
    table = PROTOCOLS[name].parameters
    keys = draw(st.lists(st.sampled_from(sorted(table)), unique=True))
    return name, {k: draw(_in_bounds(table[k])) for k in keys}


@settings(max_examples=60, deadline=None)
@given(_valid())
def test_values_in_bounds_are_taken_typed_and_agents_take_them(
    case: tuple[str, dict[str, int | float]],
) -> None:
    name, options = case
    checked = check_options(name, options)
    assert [k for k, _ in checked] == sorted(options)
    table = PROTOCOLS[name].parameters
    for key, value in checked:
        assert type(value) is (int if table[key].integer else float)
        assert value == options[key]
        assert parse_option(name, f"{key}={value!r}") == (key, value)
    create_agent(name, rng=random.Random(0), fleet_size=3, **dict(checked))


@settings(max_examples=60, deadline=None)
@given(st.sampled_from(sorted(PROTOCOLS)), st.data())
def test_values_out_of_bounds_are_refused_naming_the_key(name: str, data: st.DataObject) -> None:
    table = PROTOCOLS[name].parameters
    key = data.draw(st.sampled_from(sorted(table)))
    p = table[key]
    below = p.low - (0 if p.low_open else (1 if p.integer else 1e-6))
    bad = data.draw(
        st.sampled_from(
            [below, math.nan, math.inf, True, "1", *([p.high + 1] if p.high is not None else [])]
            + ([float(p.low) + 1.0] if p.integer else [])
        )
    )
    with pytest.raises(OptionError) as info:
        check_options(name, {key: bad})
    assert info.value.key == key and str(info.value).startswith(f"{key}: must be ")


def test_unknown_keys_and_protocols() -> None:
    with pytest.raises(OptionError, match=r"^loop_s: not a parameter of protocol 'gossip-rank'"):
        check_options("gossip-rank", {"loop_s": 0.1})
    with pytest.raises(OptionError, match=r"^beat_s: not a parameter of protocol 'paper-dyn"):
        parse_option("paper-dynamic", "beat_s=1")
    with pytest.raises(OptionError, match="KEY=VALUE"):
        parse_option("gossip-rank", "relay_hops")
    with pytest.raises(OptionError, match="an integer"):
        parse_option("gossip-rank", "relay_hops=3.5")
    with pytest.raises(ProtocolError, match="unknown protocol"):
        check_options("nope", {})


def test_create_agent_refuses_what_the_agent_does_not_take() -> None:
    # before the table, an unknown keyword was a TypeError from deep inside the agent
    with pytest.raises(OptionError, match=r"^beat_hz: not a parameter"):
        create_agent("gossip-rank", rng=random.Random(0), beat_hz=2.0)
    with pytest.raises(OptionError, match=r"^lease_periods: must be an integer >= 2"):
        create_agent("gossip-rank", rng=random.Random(0), lease_periods=1)


def test_the_allocation_host_checks_its_options() -> None:
    medium = BroadcastMedium(NetworkConfig(), seed=0)
    with pytest.raises(ScenarioError, match=r"gossip-rank options beat_hz: not a parameter"):
        AllocationHost("gossip-rank", medium, agent_options={"beat_hz": 2.0})
    host = AllocationHost("gossip-rank", medium, agent_options={"relay_hops": 3})
    host.add_drone(0.0)
    assert host.agents[0]._p_hops == 3  # type: ignore[attr-defined]


def _allocation_doc(options: object) -> dict[str, object]:
    return {"allocation": {"protocol": "paper-static", "drones": 5, "options": options}}


def test_allocation_documents_check_options_with_the_same_table() -> None:
    scenario, _ = allocation_scenario(_allocation_doc({"loop_s": 0, "timeout_s": 0.5}))
    assert scenario.agent_options == (("loop_s", 0.0), ("timeout_s", 0.5))
    again, _ = allocation_scenario(allocation_document(scenario, 0))
    assert again == scenario
    cases = [
        ({"relay_hops": 3}, "[allocation] options relay_hops: not a parameter of protocol"),
        ({"timeout_s": 0}, "[allocation] options timeout_s: must be a finite number > 0"),
        ({"loop_s": "fast"}, "[allocation] options loop_s: must be"),
        (3, "[allocation] options: must be a table"),
    ]
    for options, words in cases:
        with pytest.raises(ScenarioError) as info:
            allocation_scenario(_allocation_doc(options), origin="a.toml")
        assert str(info.value).startswith("a.toml: ") and words in str(info.value)
    with pytest.raises(ScenarioError, match="options redundancy: must be an integer >= 1"):
        AllocationScenario("gossip-rank", 4, agent_options=(("redundancy", 0),)).validate()
