"""Sweep specs: dotted keys, grids, seeded draws, derived seeds, errors."""

from __future__ import annotations

import copy
from pathlib import Path

import pytest
from hypothesis import given
from hypothesis import strategies as st

from encircle.errors import ScenarioError
from encircle.sweep import load_spec, parse_spec, set_dotted, validate_cells
from encircle.sweep.spec import derive_seed

BASE = {
    "shape": {"kind": "circle", "harmonics": 8, "scale_m": 10.0},
    "fleet": {"drones": 3, "spacing_m": 3.0, "ground_below_m": 5.0},
    "run": {"duration_s": 2.0, "dt_s": 0.05, "log_rate_hz": 0.0},
}


def spec_doc(**extra: object) -> dict[str, object]:
    doc: dict[str, object] = {
        "kind": "flight",
        "base": copy.deepcopy(BASE),
        "seeds": 2,
        "metrics": ["collisions", "min_separation_m"],
        "vary": {"fleet.drones": [3, 4], "network.loss": [0.0, 0.2]},
    }
    doc.update(extra)
    return doc


def test_grid_times_seeds_and_dotted_keys() -> None:
    spec = parse_spec(spec_doc())
    tasks = spec.tasks()
    assert len(tasks) == 2 * 2 * 2
    assert [t.params["fleet.drones"] for t in tasks] == [3, 3, 3, 3, 4, 4, 4, 4]
    t = tasks[-1]
    assert t.document["fleet"]["drones"] == 4
    assert t.document["network"]["loss"] == 0.2  # the table is created when missing
    assert t.document["run"]["seed"] == t.params["seed"]
    assert t.document["shape"] == BASE["shape"]
    assert len({t.key for t in tasks}) == len(tasks)
    assert len({t.cell for t in tasks}) == 4
    # two seeds per cell, derived and different
    assert tasks[0].params["seed"] != tasks[1].params["seed"]


def test_seeds_depend_on_the_cell_not_on_the_other_cells() -> None:
    a = parse_spec(spec_doc()).tasks()
    b = parse_spec(spec_doc(vary={"fleet.drones": [4], "network.loss": [0.2]})).tasks()
    assert [t.key for t in b] == [t.key for t in a[-2:]]
    c = parse_spec(spec_doc(seed=7)).tasks()
    assert {t.key for t in c}.isdisjoint({t.key for t in a})


def test_explicit_seed_list() -> None:
    tasks = parse_spec(spec_doc(seeds=[1, 2, 3], vary={})).tasks()
    assert [t.params["seed"] for t in tasks] == [1, 2, 3]
    assert [t.document["run"]["seed"] for t in tasks] == [1, 2, 3]


def test_random_draws_are_seeded() -> None:
    doc = spec_doc(
        vary={"fleet.drones": [3]},
        random={
            "draws": 5,
            "avoidance.threshold_m": {"uniform": [4.0, 8.0]},
            "fleet.protocol": {"choice": ["gossip-rank", "paper-static"]},
            "shape.scale_m": {"integers": [10, 12]},
        },
    )
    one = parse_spec(doc).cells()
    two = parse_spec(copy.deepcopy(doc)).cells()
    assert one == two and len(one) == 5
    for cell in one:
        assert 4.0 <= cell["avoidance.threshold_m"] <= 8.0
        assert cell["fleet.protocol"] in ("gossip-rank", "paper-static")
        assert cell["shape.scale_m"] in (10, 11, 12)
    assert len({c["avoidance.threshold_m"] for c in one}) == 5


@given(st.lists(st.integers(-(2**40), 2**40), min_size=1, max_size=4))
def test_derived_seed_is_stable_and_in_range(parts: list[int]) -> None:
    s = derive_seed("run", *parts)
    assert s == derive_seed("run", *parts)
    assert 0 <= s < 2**31


@given(
    st.lists(st.sampled_from(["a", "b", "c"]), min_size=1, max_size=3),
    st.integers(),
)
def test_set_dotted_creates_tables(path: list[str], value: int) -> None:
    doc: dict[str, object] = {}
    set_dotted(doc, ".".join(path), value)
    node: object = doc
    for p in path:
        assert isinstance(node, dict)
        node = node[p]
    assert node == value


def test_set_dotted_into_an_array_of_tables() -> None:
    doc: dict[str, object] = {"events": [{"t_s": 1.0, "leave": 2}]}
    set_dotted(doc, "events.0.leave", 3)
    assert doc["events"] == [{"t_s": 1.0, "leave": 3}]
    with pytest.raises(ScenarioError, match="no item 1"):
        set_dotted(doc, "events.1.leave", 3)


@pytest.mark.parametrize(
    ("extra", "message"),
    [
        ({"kind": "boat"}, "kind: must be one of"),
        ({"seeds": 0}, "seeds: must be >= 1"),
        ({"seeds": [1, 1]}, "repeats a seed"),
        ({"metrics": ["collisions", "speed"]}, "unknown flight metric 'speed'"),
        ({"vary": {"fleet.drones": []}}, "non-empty list"),
        ({"vary": {"run.seed": [1, 2]}}, "use seeds"),
        ({"random": {"draws": 2, "x.y": {"normal": [0, 1]}}}, "unknown distribution"),
        ({"random": {"draws": 0, "x.y": {"uniform": [0, 1]}}}, "draws"),
        ({"colour": "red"}, "colour: unknown key"),
    ],
)
def test_bad_specs_name_the_key(extra: dict[str, object], message: str) -> None:
    with pytest.raises(ScenarioError, match=message):
        parse_spec(spec_doc(**extra))


def test_validate_cells_names_the_cell() -> None:
    spec = parse_spec(spec_doc(vary={"fleet.drones": [3, 0]}))
    with pytest.raises(ScenarioError, match=r"fleet\.drones = 0.*drones: must be >= 1"):
        validate_cells(spec)
    typo = parse_spec(spec_doc(vary={"flet.drones": [3]}))
    with pytest.raises(ScenarioError, match=r"\[flet\]: unknown table"):
        validate_cells(typo)


def test_load_spec_reads_the_base_relative_to_the_spec(tmp_path: Path) -> None:
    (tmp_path / "sub").mkdir()
    (tmp_path / "sub" / "base.toml").write_text("[fleet]\ndrones = 3\n", encoding="utf-8")
    (tmp_path / "s.toml").write_text(
        'base = "sub/base.toml"\nseeds = 1\n[vary]\n"fleet.drones" = [2]\n', encoding="utf-8"
    )
    spec = load_spec(tmp_path / "s.toml")
    assert spec.base == {"fleet": {"drones": 3}}
    assert spec.base_dir == (tmp_path / "sub").absolute()
    assert spec.name == "s"
    (tmp_path / "bad.toml").write_text('base = "missing.toml"\n', encoding="utf-8")
    with pytest.raises(ScenarioError, match="cannot read"):
        load_spec(tmp_path / "bad.toml")
