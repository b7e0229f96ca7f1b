"""Sweep specifications (TOML): a base scenario, the parameters to vary, the metrics.

A spec names a base scenario (a flight scenario, or an allocation scenario) and the
parameters to vary, addressed by dotted keys into the base scenario's TOML document::

    kind = "flight"                 # or "allocation"
    base = "scenario.toml"          # path relative to the spec (or an inline [base] table)
    seeds = 5                       # runs per cell (seeds derived), or a list [1, 2, 3]
    metrics = ["collisions", "min_separation_m", "formation_error_m.rms"]
    [vary]                          # a grid: the Cartesian product of the lists
    "fleet.drones" = [10, 20]
    "network.loss" = [0.0, 0.3]
    [random]                        # optional: seeded random draws, each one more cell
    draws = 4
    "avoidance.threshold_m" = { uniform = [4.0, 8.0] }
    "fleet.protocol" = { choice = ["gossip-rank", "paper-static"] }

A *cell* is one combination of varied values; each cell is run once per seed.  The seed of
a run is derived from the spec's ``seed`` key (default 0), the cell's parameters and the
replicate index with a stable hash, never from the worker or the order of execution, so a
spec gives the same runs on one process or on a cluster.  Every run is identified by a
content hash of its fully expanded scenario document (:attr:`Task.key`), which is what
makes a sweep resumable.
"""

from __future__ import annotations

import copy
import hashlib
import itertools
import json
import math
import random
import tomllib
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from encircle._io import check_nesting, read_input_text
from encircle.errors import ScenarioError

KINDS = ("flight", "allocation")

#: Metrics collected when a spec lists none (flight: the ``simulate --json`` summary).
DEFAULT_METRICS: dict[str, tuple[str, ...]] = {
    "flight": (
        "collisions",
        "min_separation_m",
        "formation_error_m.rms",
        "formation_error_m.max",
        "spacing_error_deg.max",
        "time_to_formation_s",
        "drones_final",
        "messages",
        "slots_distinct",
    ),
    "allocation": (
        "success",
        "first_consensus_s",
        "broadcasts_per_drone",
        "broadcasts_to_settled_per_drone",
        "broadcasts_total",
        "non_heartbeat_total",
        "final_drones",
        "movement_violations",
    ),
}

#: Every metric a task of each kind can report (dotted names).
KNOWN_METRICS: dict[str, tuple[str, ...]] = {
    "flight": (
        *DEFAULT_METRICS["flight"],
        "realtime_factor",
        "reformed_after_s",
        "min_separation_time_s",
    ),
    "allocation": (
        *DEFAULT_METRICS["allocation"],
        "reason",
        "broadcasts_to_consensus",
        "broadcasts_to_settled",
        "bytes_to_consensus",
        "bytes_total",
        "end_s",
        "movement_checks",
    ),
}

SCALAR_TYPES = (bool, int, float, str)


def canonical_json(obj: Any) -> str:
    """Stable JSON text of ``obj`` (sorted keys, no spaces) for hashing."""
    return json.dumps(obj, sort_keys=True, separators=(",", ":"), allow_nan=True)


def stable_hash(*parts: Any) -> str:
    """Hex SHA-256 of the canonical JSON of ``parts``."""
    return hashlib.sha256(canonical_json(list(parts)).encode("utf-8")).hexdigest()


def derive_seed(*parts: Any) -> int:
    """A seed in [0, 2³¹) from a stable hash of ``parts`` (no process or worker state)."""
    return int(stable_hash(*parts)[:8], 16) & 0x7FFFFFFF


def set_dotted(doc: dict[str, Any], key: str, value: Any, origin: str = "spec") -> None:
    """Set ``doc[a][b][c] = value`` for ``key = "a.b.c"``, creating missing tables.

    ``"events.0.t_s"`` addresses the first event of an array of tables.
    """
    parts = key.split(".")
    if not all(parts):
        raise ScenarioError(f"{origin}: [vary] {key!r}: not a dotted key")
    node: Any = doc
    for k, part in enumerate(parts[:-1]):
        if isinstance(node, list):
            node = _list_item(node, part, key, origin)
            continue
        if not isinstance(node, dict):
            where = ".".join(parts[:k])
            raise ScenarioError(f"{origin}: [vary] {key!r}: {where} is not a table")
        if part not in node:
            node[part] = {}
        node = node[part]
    last = parts[-1]
    if isinstance(node, list):
        idx = int(last) if last.isdigit() else -1
        if not 0 <= idx < len(node):
            raise ScenarioError(f"{origin}: [vary] {key!r}: no item {last} in the array")
        node[idx] = value
    elif isinstance(node, dict):
        node[last] = value
    else:
        raise ScenarioError(f"{origin}: [vary] {key!r}: the parent is not a table")


def _list_item(node: list[Any], part: str, key: str, origin: str) -> Any:
    if not part.isdigit() or int(part) >= len(node):
        raise ScenarioError(f"{origin}: [vary] {key!r}: no item {part} in the array")
    return node[int(part)]


@dataclass(frozen=True)
class Task:
    """One run: the expanded scenario ``document`` of ``kind`` and its labels.

    ``params`` are the varied values (dotted key -> value) plus ``seed``; ``cell`` is the
    hash of the varied values without the seed; ``key`` the content hash of
    ``(kind, document)`` - two tasks with the same key run exactly the same simulation.
    ``base_dir`` resolves files named by the document (e.g. a shape's samples CSV).
    ``metrics`` are the dotted names of the metrics to keep.
    """

    kind: str
    document: Mapping[str, Any]
    params: Mapping[str, Any]
    metrics: tuple[str, ...]
    base_dir: str = "."
    index: int = 0
    cell: str = ""
    key: str = field(default="")

    @staticmethod
    def make(
        kind: str,
        document: Mapping[str, Any],
        params: Mapping[str, Any],
        metrics: Sequence[str],
        *,
        base_dir: str = ".",
        index: int = 0,
    ) -> Task:
        """A task with its ``cell`` and ``key`` hashes computed."""
        cell_params = {k: v for k, v in params.items() if k != "seed"}
        return Task(
            kind=kind,
            document=document,
            params=dict(params),
            metrics=tuple(metrics),
            base_dir=base_dir,
            index=index,
            cell=stable_hash(kind, cell_params)[:16],
            key=stable_hash(kind, document)[:32],
        )


@dataclass(frozen=True)
class SweepSpec:
    """A parsed spec: see the module docstring."""

    kind: str
    base: Mapping[str, Any]
    base_dir: Path
    grid: tuple[tuple[str, tuple[Any, ...]], ...]
    random_draws: int
    random_dists: tuple[tuple[str, str, tuple[Any, ...]], ...]
    seeds: tuple[int, ...] | int
    metrics: tuple[str, ...]
    seed: int = 0
    name: str = "sweep"

    @property
    def varied(self) -> tuple[str, ...]:
        """The varied dotted keys, grid first, in spec order."""
        keys = [k for k, _ in self.grid]
        keys += [k for k, _, _ in self.random_dists if k not in keys]
        return tuple(keys)

    def cells(self) -> list[dict[str, Any]]:
        """Every combination of varied values (grid × random draws), in a fixed order."""
        grid_keys = [k for k, _ in self.grid]
        combos = [
            dict(zip(grid_keys, values, strict=True))
            for values in itertools.product(*(v for _, v in self.grid))
        ]
        if not self.random_dists:
            return combos
        out = []
        for combo in combos:
            for draw in range(self.random_draws):
                rng = random.Random(derive_seed("draw", self.seed, combo, draw))
                cell = dict(combo)
                for key, dist, args in self.random_dists:
                    cell[key] = _draw(rng, dist, args)
                out.append(cell)
        return out

    def tasks(self) -> list[Task]:
        """Every run of the sweep (cells × seeds), each with its derived seed."""
        tasks: list[Task] = []
        for cell in self.cells():
            if isinstance(self.seeds, int):
                seeds = [derive_seed("run", self.seed, cell, r) for r in range(self.seeds)]
            else:
                seeds = list(self.seeds)
            for seed in seeds:
                doc = copy.deepcopy(dict(self.base))
                for key, value in cell.items():
                    set_dotted(doc, key, value, self.name)
                set_dotted(doc, "run.seed", seed, self.name)
                params = {**cell, "seed": seed}
                tasks.append(
                    Task.make(
                        self.kind,
                        doc,
                        params,
                        self.metrics,
                        base_dir=str(self.base_dir),
                        index=len(tasks),
                    )
                )
        return tasks


def _draw(rng: random.Random, dist: str, args: tuple[Any, ...]) -> Any:
    if dist == "uniform":
        return float(rng.uniform(float(args[0]), float(args[1])))
    if dist == "integers":
        return int(rng.randint(int(args[0]), int(args[1])))
    if dist == "loguniform":
        lo, hi = math.log(float(args[0])), math.log(float(args[1]))
        return float(math.exp(rng.uniform(lo, hi)))
    return args[rng.randrange(len(args))]  # choice


def _check_values(origin: str, key: str, values: Any) -> tuple[Any, ...]:
    if not isinstance(values, list) or not values:
        raise ScenarioError(f"{origin}: [vary] {key!r}: must be a non-empty list of values")
    for v in values:
        if not isinstance(v, (*SCALAR_TYPES, list)):
            raise ScenarioError(
                f"{origin}: [vary] {key!r}: values must be numbers, strings, "
                f"booleans or lists, got {v!r}"
            )
    return tuple(values)


def _parse_random(
    origin: str, table: Any
) -> tuple[int, tuple[tuple[str, str, tuple[Any, ...]], ...]]:
    if not isinstance(table, Mapping):
        raise ScenarioError(f"{origin}: [random] must be a table")
    draws = table.get("draws")
    if isinstance(draws, bool) or not isinstance(draws, int) or draws < 1:
        raise ScenarioError(f"{origin}: [random] draws: must be an integer >= 1, got {draws!r}")
    dists = []
    for key, spec in table.items():
        if key == "draws":
            continue
        if not isinstance(spec, Mapping) or len(spec) != 1:
            raise ScenarioError(
                f"{origin}: [random] {key!r}: must be one of {{ uniform = [lo, hi] }}, "
                "{ loguniform = [lo, hi] }, { integers = [lo, hi] }, { choice = [...] }"
            )
        ((dist, args),) = spec.items()
        if dist not in ("uniform", "loguniform", "integers", "choice"):
            raise ScenarioError(f"{origin}: [random] {key!r}: unknown distribution {dist!r}")
        if not isinstance(args, list) or not args:
            raise ScenarioError(f"{origin}: [random] {key!r}: {dist} needs a list")
        if dist != "choice":
            ok = len(args) == 2 and all(
                isinstance(a, (int, float)) and not isinstance(a, bool) for a in args
            )
            if not ok or args[1] < args[0]:
                raise ScenarioError(f"{origin}: [random] {key!r}: {dist} needs [lo, hi], lo <= hi")
            if dist == "integers" and not all(isinstance(a, int) for a in args):
                raise ScenarioError(f"{origin}: [random] {key!r}: integers needs integer bounds")
            if dist == "loguniform" and args[0] <= 0:
                raise ScenarioError(f"{origin}: [random] {key!r}: loguniform needs lo > 0")
        dists.append((str(key), str(dist), tuple(args)))
    if not dists:
        raise ScenarioError(f"{origin}: [random] names no parameter to draw")
    return int(draws), tuple(dists)


def parse_spec(
    doc: Mapping[str, Any], *, origin: str = "spec", base_dir: Path | None = None
) -> SweepSpec:
    """Validate a parsed spec document (see the module docstring)."""
    known = ("kind", "base", "seeds", "seed", "metrics", "vary", "random", "name")
    for key in doc:
        if key not in known:
            raise ScenarioError(f"{origin}: {key}: unknown key (known: {', '.join(known)})")
    here = base_dir if base_dir is not None else Path(".")
    kind = doc.get("kind", "flight")
    if kind not in KINDS:
        raise ScenarioError(f"{origin}: kind: must be one of {', '.join(KINDS)}, got {kind!r}")
    base_raw = doc.get("base", {})
    scenario_dir = here.absolute()
    if isinstance(base_raw, str):
        path = Path(base_raw)
        if not path.is_absolute():
            path = here / path
        text = read_input_text(path, f"the base scenario of {origin}", error=ScenarioError)
        check_nesting(text, "toml", f"{origin}: base: {path}", ScenarioError)
        try:
            base = tomllib.loads(text)
        except (tomllib.TOMLDecodeError, RecursionError) as exc:
            raise ScenarioError(f"{origin}: base: {path}: not valid TOML ({exc})") from None
        scenario_dir = path.parent.absolute()
    elif isinstance(base_raw, Mapping):
        base = dict(base_raw)
    else:
        raise ScenarioError(f"{origin}: base: must be a file name or a table")
    seeds_raw = doc.get("seeds", 1)
    seeds: tuple[int, ...] | int
    if isinstance(seeds_raw, bool):
        raise ScenarioError(f"{origin}: seeds: must be a count or a list of integers")
    if isinstance(seeds_raw, int):
        if seeds_raw < 1:
            raise ScenarioError(f"{origin}: seeds: must be >= 1, got {seeds_raw}")
        seeds = seeds_raw
    elif (
        isinstance(seeds_raw, list)
        and seeds_raw
        and all(isinstance(s, int) and not isinstance(s, bool) and s >= 0 for s in seeds_raw)
    ):
        if len(set(seeds_raw)) != len(seeds_raw):
            raise ScenarioError(f"{origin}: seeds: the list repeats a seed")
        seeds = tuple(seeds_raw)
    else:
        raise ScenarioError(f"{origin}: seeds: must be a count or a list of integers >= 0")
    seed = doc.get("seed", 0)
    if isinstance(seed, bool) or not isinstance(seed, int):
        raise ScenarioError(f"{origin}: seed: must be an integer, got {seed!r}")
    metrics_raw = doc.get("metrics", list(DEFAULT_METRICS[kind]))
    if (
        not isinstance(metrics_raw, list)
        or not metrics_raw
        or not all(isinstance(m, str) and m for m in metrics_raw)
    ):
        raise ScenarioError(f"{origin}: metrics: must be a non-empty list of names")
    for m in metrics_raw:
        if m not in KNOWN_METRICS[kind]:
            known_m = ", ".join(KNOWN_METRICS[kind])
            raise ScenarioError(
                f"{origin}: metrics: unknown {kind} metric {m!r} (known: {known_m})"
            )
    vary = doc.get("vary", {})
    if not isinstance(vary, Mapping):
        raise ScenarioError(f"{origin}: [vary] must be a table")
    grid = tuple((str(k), _check_values(origin, str(k), v)) for k, v in vary.items())
    draws, dists = (1, ()) if "random" not in doc else _parse_random(origin, doc["random"])
    for key in [k for k, _ in grid] + [k for k, _, _ in dists]:
        if key == "run.seed":
            raise ScenarioError(f"{origin}: [vary] 'run.seed': use seeds = [...] instead")
    overlap = {k for k, _ in grid} & {k for k, _, _ in dists}
    if overlap:
        raise ScenarioError(f"{origin}: {sorted(overlap)[0]!r} is both in [vary] and [random]")
    name = doc.get("name", Path(origin).stem if origin != "spec" else "sweep")
    return SweepSpec(
        kind=str(kind),
        base=base,
        base_dir=scenario_dir,
        grid=grid,
        random_draws=draws,
        random_dists=dists,
        seeds=seeds,
        metrics=tuple(metrics_raw),
        seed=int(seed),
        name=str(name),
    )


def load_spec(path: str | Path) -> SweepSpec:
    """Read and validate a spec file (errors name the file and the key)."""
    p = Path(path)
    text = read_input_text(p, "sweep spec", error=ScenarioError)  # size-capped
    check_nesting(text, "toml", str(p), ScenarioError)
    try:
        doc = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError(f"{p}: not valid TOML ({exc})") from None
    return parse_spec(doc, origin=str(p), base_dir=p.parent)
