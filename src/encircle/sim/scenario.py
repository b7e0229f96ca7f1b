"""Scenario files (TOML) for the multi-drone world: parse, validate, write back.

A scenario names a shape (a built-in signature with parameters, or a samples file
relative to the scenario file), its pose, the reference point C, the fleet and how it
takes off, the network, avoidance, weather and GPS, timed events and the run settings.
Every key is checked: an unknown key or a bad value raises :class:`ScenarioError` naming
the file, the table and the key.  ``docs/flight.md`` lists every key with its default.

Frames: positions in a scenario are metres NED relative to C (``[north, east]`` or
``[north, east, down]``); angles are degrees at this edge only (names ending ``_deg``).
"""

from __future__ import annotations

import math
import tomllib
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import tomli_w
from numpy.typing import NDArray

from encircle._io import check_nesting, read_input_bytes, read_input_text
from encircle.control.config import AvoidanceConfig, ControllerConfig, PositionLoopConfig
from encircle.errors import EncircleError, ScenarioError
from encircle.geo import Reference
from encircle.limits import (
    DEFAULT_CONTROL_HZ,
    MAX_ALT_M,
    MAX_ANGLE_DEG,
    MAX_CONTROL_HZ,
    MAX_DURATION_S,
    MAX_SCALE_M,
    MAX_SEED,
    MAX_SIM_DRONES,
    MAX_SIM_STEPS,
    MAX_TRAJECTORY_ROWS,
    MIN_ALT_M,
    MIN_CONTROL_HZ,
    MIN_DT_S,
)
from encircle.shapes import AnyShape, Pose
from encircle.shapes.shape import PAPER_SAMPLES
from encircle.vehicle.air import parse_baro, parse_battery, parse_gps, parse_wind
from encircle.vehicle.model import BatteryConfig, GpsConfig, WindConfig

if TYPE_CHECKING:
    from encircle.protocol.parameters import Options

TAKEOFF_PATTERNS = ("line", "grid", "random", "explicit")
EVENT_KINDS = ("leave", "join", "obstacle", "pose", "follow")


@dataclass(frozen=True)
class ShapeSpec:
    """Where the shape comes from: ``kind`` (built-in) + ``params``, or ``samples`` (a file).

    ``harmonics`` keeps the lowest harmonics; ``threshold`` instead drops harmonics whose
    magnitude (unit scale) is below it (Table 1 of the paper uses 1e-3).  ``samples`` is
    resolved relative to the scenario file and stored as given.
    """

    kind: str | None = "pear"
    params: Mapping[str, float] = field(default_factory=dict)
    samples: str | None = None
    harmonics: int | None = None
    threshold: float | None = None
    scale_m: float = 20.0
    rotation_deg: float = 0.0
    tilt_axis: tuple[float, float, float] = (1.0, 0.0, 0.0)
    tilt_angle_deg: float = 0.0
    polygon: str | None = None
    shape_kind: str | None = None
    spacing: str = "bearing"
    keep_out: bool = False
    keep_out_margin_m: float = 2.0

    @property
    def pose(self) -> Pose:
        """The pose (scale, rotation, tilt) in SI units."""
        return Pose(
            scale=self.scale_m,
            rotation_rad=math.radians(self.rotation_deg),
            tilt_axis=self.tilt_axis,
            tilt_angle_rad=math.radians(self.tilt_angle_deg),
        )


@dataclass(frozen=True)
class FleetSpec:
    """The initial fleet: ``drones`` taking off in a ``takeoff`` pattern.

    ``spacing_m``: distance between neighbours on the ground; ``origin_m``: centre of the
    pattern (north, east) relative to C; ``ground_below_m``: the ground is this far below C
    (the formation flies at C's altitude); ``positions_m``: (north, east) per drone for
    ``takeoff = "explicit"``; ``protocol``: the allocation protocol (None: the default).
    """

    drones: int = 20
    takeoff: str = "line"
    spacing_m: float = 3.0
    origin_m: tuple[float, float] = (0.0, 0.0)
    ground_below_m: float = 20.0
    positions_m: tuple[tuple[float, float], ...] = ()
    protocol: str | None = None

    def ground_positions(self, count: int, start: int, seed: int) -> NDArray[np.float64]:
        """(count, 2) north/east ground positions (m, relative to C) of drones
        ``start .. start + count - 1`` in this take-off layout
        (:func:`encircle.sim.takeoff.takeoff_positions`; ``seed``: the run's, for the
        ``random`` jitter) - where both hosts put them."""
        from encircle.sim.takeoff import takeoff_positions

        return takeoff_positions(
            self.takeoff,
            count,
            self.spacing_m,
            start=start,
            origin_m=self.origin_m,
            explicit=self.positions_m,
            seed=seed,
        )


#: How avoidance gets neighbour state (``[network] state``).
STATE_MODES = ("medium", "direct")
#: When the simulator's drone cores see protocol events (``[network] events``).
EVENT_MODES = ("step", "exact")


@dataclass(frozen=True)
class NetworkSpec:
    """The broadcast medium: loss probability, delay range (ms), duplication, reordering,
    radio range ``range_m`` (m, None: unlimited) and how avoidance gets neighbour state:
    ``state = "medium"`` (each drone's state datagrams travel the medium, avoidance acts on
    what each drone received) or ``"direct"`` (every drone sees its neighbours' latest
    fix, lossless).

    ``events``: ``"step"`` (default) - each core handles, at every physics step, the
    datagrams that arrived since the last step and then the deadlines that fell due,
    stamped with the step's time, as an agent polling its socket at the control rate
    does; ``"exact"`` - every arrival and every deadline at its own instant, in time order
    (the reference; much slower for large fleets, see docs/flight.md)."""

    loss: float = 0.0
    delay_ms: tuple[float, float] = (1.0, 20.0)
    duplicate: float = 0.0
    reorder: bool = False
    range_m: float | None = None
    state: str = "medium"
    events: str = "step"


@dataclass(frozen=True)
class Event:
    """A timed event at ``t_s`` seconds.

    ``kind`` is one of ``leave`` (``count`` drones, ``silent`` for a crash without LEAVE,
    optional explicit ``drones`` ids), ``join`` (``count`` new drones from the ground),
    ``obstacle`` (a vertical pole: ``position_m`` (3,) NED, the down component unused,
    and ``radius_m``), ``pose`` (new absolute values, as an operator sends them, of any of
    ``reference = {lat, lon, alt_m}``, ``scale_m``, ``rotation_deg`` and
    ``tilt = {axis, angle_deg}``; a key not given keeps the value in force at ``t_s``;
    ``pose`` and ``reference`` hold the complete result, ``reference`` None while C has
    never moved) or ``follow`` (drone ``drone`` advances its bearing at ``rate_deg_s``,
    Figs. 17–19).
    """

    t_s: float
    kind: str
    count: int = 0
    silent: bool = False
    drones: tuple[int, ...] = ()
    position_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    radius_m: float = 0.0
    pose: Pose | None = None
    reference: Reference | None = None
    drone: int = 0
    rate_deg_s: float = 0.0


@dataclass(frozen=True)
class RunSpec:
    """Run settings: duration and step (s), seed, log rate (Hz), formation tolerance (m),
    and the drones' control rate (Hz): their control step runs every
    :attr:`control_every` steps, as the runtime's runs at its ``control_hz``."""

    duration_s: float = 180.0
    dt_s: float = 0.02
    seed: int = 1
    log_rate_hz: float = 10.0
    formation_tolerance_m: float = 1.0
    control_hz: float = DEFAULT_CONTROL_HZ

    @property
    def control_every(self) -> int:
        """Steps per control step: ``round(1 / (control_hz · dt_s))``, at least 1."""
        return max(1, round(1.0 / (self.control_hz * self.dt_s)))


@dataclass(frozen=True)
class PaperSpec:
    """``[paper] reproduction = true``: the paper's own configuration instead of ours.

    * shapes: eq. (3) read literally (``method = "paper"``), no Lanczos smoothing;
    * avoidance: the plain eq. (16–18): no look-ahead, no approach cap, no nearest guard,
      no target-aware threshold, no swirl (:data:`PAPER_AVOIDANCE`), and no speed cap or
      avoidance priority in the position loop (:func:`controller_config`);
    * protocols: ``paper-dynamic`` (A2/A3) when the scenario has joins or leaves (or
      spares, which take off as joiners), ``paper-static`` (A1 + timeout) otherwise.
    """

    reproduction: bool = False


#: AvoidanceConfig fields that ``[paper] reproduction = true`` sets (the plain law).
PAPER_AVOIDANCE: Mapping[str, Any] = {
    "swirl": 0.0,
    "target_aware": False,
    "lookahead_s": 0.0,
    "guard_radius_m": 0.0,
    "approach_decel_ms2": 0.0,
    "extrapolate_max_s": 0.0,
}

#: Minimum time (s) between two leaves under ``paper-dynamic`` in the flight simulator
#: (§3.2: "enough time between two events"; one leave re-forms in well under a second
#: on the totally ordered medium).
PAPER_DYNAMIC_LEAVE_GAP_S = 2.0


@dataclass(frozen=True)
class Scenario:
    """A validated scenario; ``shape`` is built from ``shape_spec`` at load time."""

    shape_spec: ShapeSpec
    shape: AnyShape
    reference: Reference
    fleet: FleetSpec
    network: NetworkSpec
    avoidance: AvoidanceConfig
    wind: WindConfig
    gps: GpsConfig
    events: tuple[Event, ...]
    run: RunSpec
    base_dir: Path = field(default=Path("."), compare=False)
    name: str = field(default="scenario", compare=False)
    energy: EnergySpec | None = None
    paper: PaperSpec = field(default_factory=PaperSpec)
    #: ``[protocol]``: the chosen protocol's parameters, ``((name, value), ...)`` sorted
    #: by name (checked against :attr:`encircle.protocol.ProtocolInfo.parameters`)
    protocol_options: Options = ()


def controller_config(scenario: Scenario) -> ControllerConfig:
    """The controller a host should fly ``scenario`` with (avoidance from the scenario).

    Ours by default; with ``[paper] reproduction = true`` the position loop adds the
    repulsion to the attraction as eq. (16) does, with no speed cap and no avoidance
    priority (``max_speed_ms`` and ``max_avoid_vz_ms`` infinite).
    """
    base = ControllerConfig(avoidance=scenario.avoidance)
    if not scenario.paper.reproduction:
        return base
    position = PositionLoopConfig(max_speed_ms=math.inf, max_avoid_vz_ms=math.inf)
    return ControllerConfig(
        velocity=base.velocity,
        position=position,
        smoothing=base.smoothing,
        avoidance=scenario.avoidance,
        gravity_ms2=base.gravity_ms2,
    )


@dataclass(frozen=True)
class EnergySpec:
    """Batteries and spares (present only when the scenario has a ``[battery]`` table).

    ``battery``: the pack and its drain model; ``reserve_pct``: at or below this state of
    charge a drone announces its LEAVE, flies back to its staging point and lands;
    ``start_pct``: charge at take-off, less a seeded uniform draw in [0,
    ``start_spread_pct``] per drone of the first take-off (so the fleet does not reach its
    reserve all at once); ``spares``: charged drones waiting at the staging
    area, one of which takes off when a slot is vacated or a drone reaches its reserve;
    ``recharge_s``: a drone that landed is a charged spare again after this long;
    ``swap_pct``: at or below this charge (above the reserve) a spare already takes off as
    the drone's relief, which takes the slot over when the drone hands it over
    (:meth:`encircle.drone.DroneCore.relieve`; None: spares only fill vacated slots).
    """

    battery: BatteryConfig
    reserve_pct: float = 25.0
    start_pct: float = 100.0
    start_spread_pct: float = 0.0
    spares: int = 0
    recharge_s: float = 600.0
    swap_pct: float | None = None


# --------------------------------------------------------------------------- parsing


class _Reader:
    """Typed access to one TOML table with error messages naming file, table and key."""

    def __init__(self, table: Mapping[str, Any], where: str, origin: str) -> None:
        if not isinstance(table, Mapping):
            raise ScenarioError(f"{origin}: [{where}] must be a table")
        self.table = table
        self.where = where
        self.origin = origin
        self.used: set[str] = set()

    def fail(self, key: str, what: str) -> ScenarioError:
        return ScenarioError(f"{self.origin}: [{self.where}] {key}: {what}")

    def has(self, key: str) -> bool:
        return key in self.table

    def raw(self, key: str) -> Any:
        self.used.add(key)
        return self.table[key]

    def number(
        self,
        key: str,
        default: float,
        *,
        low: float | None = None,
        high: float | None = None,
        strict_low: bool = False,
    ) -> float:
        if key not in self.table:
            return default
        value = self.raw(key)
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise self.fail(key, f"must be a number, got {value!r}")
        v = float(value)
        if not math.isfinite(v):
            raise self.fail(key, f"must be finite, got {value!r}")
        if low is not None and (v < low or (strict_low and v <= low)):
            sign = ">" if strict_low else ">="
            raise self.fail(key, f"must be {sign} {low:g}, got {value!r}")
        if high is not None and v > high:
            raise self.fail(key, f"must be <= {high:g}, got {value!r}")
        return v

    def integer(
        self, key: str, default: int, *, low: int | None = None, high: int | None = None
    ) -> int:
        if key not in self.table:
            return default
        value = self.raw(key)
        if isinstance(value, bool) or not isinstance(value, int):
            raise self.fail(key, f"must be an integer, got {value!r}")
        if low is not None and value < low:
            raise self.fail(key, f"must be >= {low}, got {value!r}")
        if high is not None and value > high:
            raise self.fail(key, f"must be <= {high}, got {value!r}")
        return int(value)

    def boolean(self, key: str, default: bool) -> bool:
        if key not in self.table:
            return default
        value = self.raw(key)
        if not isinstance(value, bool):
            raise self.fail(key, f"must be true or false, got {value!r}")
        return value

    def string(
        self, key: str, default: str | None, choices: Sequence[str] | None = None
    ) -> str | None:
        if key not in self.table:
            return default
        value = self.raw(key)
        if not isinstance(value, str) or not value:
            raise self.fail(key, f"must be a non-empty string, got {value!r}")
        if choices is not None and value not in choices:
            raise self.fail(key, f"must be one of {', '.join(choices)}, got {value!r}")
        return value

    def vector(self, key: str, default: tuple[float, ...], length: int) -> tuple[float, ...]:
        if key not in self.table:
            return default
        value = self.raw(key)
        if not isinstance(value, list) or len(value) != length:
            raise self.fail(key, f"must be a list of {length} numbers, got {value!r}")
        out = []
        for v in value:
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                raise self.fail(key, f"must be a list of {length} finite numbers, got {value!r}")
            out.append(float(v))
        return tuple(out)

    def table_of(self, key: str) -> _Reader:
        return _Reader(self.raw(key), f"{self.where}.{key}", self.origin)

    def finish(self) -> None:
        unknown = sorted(set(self.table) - self.used)
        if unknown:
            raise self.fail(unknown[0], "unknown key")


def _section(doc: Mapping[str, Any], name: str, origin: str) -> _Reader:
    table = doc.get(name, {})
    return _Reader(table, name, origin)


def _parse_shape(r: _Reader) -> ShapeSpec:
    kind = r.string("kind", None)
    samples = r.string("samples", None)
    polygon = r.string("polygon", None)
    if sum(v is not None for v in (kind, samples, polygon)) > 1:
        raise r.fail("samples", "give one of kind, samples or polygon")
    if kind is None and samples is None and polygon is None:
        kind = "pear"
    shape_kind = r.string("shape_kind", None, ("polar", "elliptic"))
    spacing = r.string("spacing", None, ("bearing", "arc"))
    if spacing is None:
        spacing = "arc" if shape_kind == "elliptic" or polygon is not None else "bearing"
    # a perimeter from a polygon is a real place: its interior is kept clear by default
    keep_out = r.boolean("keep_out", polygon is not None)
    margin = r.number("keep_out_margin_m", 2.0, low=0.0, high=100.0)
    params: dict[str, float] = {}
    if r.has("params"):
        pr = r.table_of("params")
        for key in list(pr.table):
            params[key] = pr.number(key, 0.0)
        pr.finish()
        if samples is not None:
            raise r.fail("params", "only applies to a built-in kind")
    harmonics = r.integer("harmonics", 0, low=1) if r.has("harmonics") else None
    threshold = r.number("threshold", 0.0, low=0.0, strict_low=True) if r.has("threshold") else None
    if harmonics is not None and threshold is not None:
        raise r.fail("threshold", "give either harmonics or threshold, not both")
    # a polygon is in metres already: scale 1 unless the file says otherwise
    scale = r.number(
        "scale_m",
        1.0 if polygon is not None else 20.0,
        low=0.0,
        strict_low=True,
        high=MAX_SCALE_M,
    )
    rotation = r.number("rotation_deg", 0.0, low=-MAX_ANGLE_DEG, high=MAX_ANGLE_DEG)
    axis: tuple[float, float, float] = (1.0, 0.0, 0.0)
    angle = 0.0
    if r.has("tilt"):
        tr = r.table_of("tilt")
        ax = tr.vector("axis", (1.0, 0.0, 0.0), 3)
        axis = (ax[0], ax[1], ax[2])
        if math.hypot(*axis) < 1e-12:
            raise tr.fail("axis", "must not be the zero vector")
        angle = tr.number("angle_deg", 0.0, low=-MAX_ANGLE_DEG, high=MAX_ANGLE_DEG)
        tr.finish()
    r.finish()
    return ShapeSpec(
        kind,
        params,
        samples,
        harmonics,
        threshold,
        scale,
        rotation,
        axis,
        angle,
        polygon,
        shape_kind,
        spacing,
        keep_out,
        margin,
    )


def build_shape(
    spec: ShapeSpec,
    base_dir: Path,
    origin: str,
    reference: Reference | None = None,
    *,
    paper: bool = False,
) -> AnyShape:
    """Build the shape of a spec with the shapes design pipeline (``encircle design``'s).

    One reader for every source (:mod:`encircle.shapes.sources`): a built-in signature, a
    samples CSV (``beta_deg``/``beta_rad`` and ``distance_m`` columns) or a GeoJSON /
    CSV polygon (``polygon``, lat/lon around ``reference`` or local metres), resolved
    relative to ``base_dir``; designed as ``shape_kind`` (default: polar where the source
    is star-shaped from C, elliptic otherwise), pruned (``harmonics`` lowest, or
    ``threshold``) and smoothed where that lowers the retrieval error.  ``paper``:
    eq. (3) literally and no smoothing.
    """
    from encircle.shapes.sources import (
        builtin_source,
        design_source,
        polygon_source,
        samples_source,
    )

    try:
        if spec.samples is not None or spec.polygon is not None:
            name = spec.samples if spec.samples is not None else spec.polygon
            assert name is not None
            path = Path(name)
            if not path.is_absolute():
                path = base_dir / path
            key = "samples" if spec.samples is not None else "polygon"
            text = read_input_text(path, f"the [shape] {key} file of {origin}", error=ScenarioError)
            if spec.samples is not None:
                source = samples_source(text, str(path), PAPER_SAMPLES)
            else:
                source = polygon_source(text, str(path), PAPER_SAMPLES, reference)
        else:
            assert spec.kind is not None
            source = builtin_source(spec.kind, dict(spec.params) or None, PAPER_SAMPLES)
        design = design_source(
            source,
            spec.shape_kind,
            harmonics=spec.harmonics,
            threshold=spec.threshold,
            pose=spec.pose,
            method="paper" if paper else "exact",
            smooth=False if paper else "auto",
        )
    except ScenarioError:
        raise
    except EncircleError as exc:
        # under [paper] the shape is designed by eq. (3) (polar only): say so
        where = "[shape] under [paper] reproduction (eq. 3)" if paper else "[shape]"
        raise ScenarioError(f"{origin}: {where}: {exc}") from None
    return design.shape


def _polygon_reference(spec: ShapeSpec, base_dir: Path, origin: str) -> Reference:
    """The reference point of a lat/lon polygon without a [reference] table: its centroid
    (as ``encircle design --polygon`` takes it)."""
    from encircle.shapes.polygon import parse_polygon

    assert spec.polygon is not None
    path = Path(spec.polygon) if Path(spec.polygon).is_absolute() else base_dir / spec.polygon
    text = read_input_text(path, f"the [shape] polygon file of {origin}", error=ScenarioError)
    try:
        poly = parse_polygon(text, str(path), None)
    except EncircleError as exc:
        raise ScenarioError(f"{origin}: [shape]: {exc}") from None
    if poly.reference is None:
        raise ScenarioError(
            f"{origin}: [shape] polygon: {path} is in local metres: give a [reference] table"
        )
    return poly.reference


def _parse_fleet(r: _Reader) -> FleetSpec:
    drones = r.integer("drones", 20, low=1)
    if drones > MAX_SIM_DRONES:
        raise r.fail("drones", f"must be <= {MAX_SIM_DRONES}, got {drones}")
    takeoff = r.string("takeoff", "line", TAKEOFF_PATTERNS)
    assert takeoff is not None
    spacing = r.number("spacing_m", 3.0, low=0.0, strict_low=True)
    origin = r.vector("origin_m", (0.0, 0.0), 2)
    ground = r.number("ground_below_m", 20.0, low=0.0)
    positions: tuple[tuple[float, float], ...] = ()
    if r.has("positions_m"):
        raw = r.raw("positions_m")
        if not isinstance(raw, list) or not all(
            isinstance(p, list)
            and len(p) == 2
            and all(
                isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)
                for v in p
            )
            for p in raw
        ):
            raise r.fail("positions_m", "must be a list of [north, east] pairs of numbers")
        positions = tuple((float(p[0]), float(p[1])) for p in raw)
    if takeoff == "explicit":
        if not positions:
            raise r.fail("positions_m", 'is required with takeoff = "explicit"')
        if r.has("drones") and drones != len(positions):
            raise r.fail("drones", f"is {drones} but positions_m lists {len(positions)} drones")
        drones = len(positions)
    elif positions:
        raise r.fail("positions_m", 'only applies to takeoff = "explicit"')
    protocol = r.string("protocol", None)
    if protocol is not None:
        from encircle.protocol import PROTOCOLS

        if protocol not in PROTOCOLS:
            raise r.fail(
                "protocol",
                f"unknown protocol {protocol!r}; use one of {', '.join(sorted(PROTOCOLS))}",
            )
    r.finish()
    return FleetSpec(drones, takeoff, spacing, (origin[0], origin[1]), ground, positions, protocol)


def _parse_network(r: _Reader) -> NetworkSpec:
    loss = r.number("loss", 0.0, low=0.0, high=0.95)
    delay = r.vector("delay_ms", (1.0, 20.0), 2)
    if delay[0] < 0.0 or delay[1] < delay[0]:
        raise r.fail("delay_ms", f"must be [low, high] with 0 <= low <= high, got {list(delay)}")
    dup = r.number("duplicate", 0.0, low=0.0, high=0.95)
    reorder = r.boolean("reorder", False)
    rng: float | None = None
    if r.has("range_m"):
        rng = r.number("range_m", 0.0, low=0.0, strict_low=True)
    state = r.string("state", NetworkSpec.state, STATE_MODES)
    assert state is not None
    events = r.string("events", NetworkSpec.events, EVENT_MODES)
    assert events is not None
    r.finish()
    return NetworkSpec(loss, (delay[0], delay[1]), dup, reorder, rng, state, events)


def _parse_avoidance(r: _Reader) -> AvoidanceConfig:
    d = AvoidanceConfig()
    thr = r.number("threshold_m", d.threshold_m, low=0.0, strict_low=True)
    safety = r.number("safety_radius_m", d.safety_radius_m, low=0.0)
    if safety >= thr:
        raise r.fail("safety_radius_m", f"must be below threshold_m ({thr:g}), got {safety:g}")
    vmax = r.number("max_speed_ms", d.max_repulsion_ms, low=0.0, strict_low=True)
    swirl = r.number("swirl", d.swirl, low=0.0, high=2.0)
    aware = r.boolean("target_aware", d.target_aware)
    min_thr = r.number("min_threshold_m", min(d.min_threshold_m, thr), low=0.0, strict_low=True)
    extrapolate = r.number("extrapolate_max_s", d.extrapolate_max_s, low=0.0, high=5.0)
    approach = r.number("approach_decel_ms2", d.approach_decel_ms2, low=0.0, high=20.0)
    r.finish()
    return AvoidanceConfig(
        threshold_m=thr,
        safety_radius_m=safety,
        max_repulsion_ms=vmax,
        swirl=swirl,
        target_aware=aware,
        min_threshold_m=min(min_thr, thr),
        extrapolate_max_s=extrapolate,
        approach_decel_ms2=approach,
    )


def _parse_protocol(r: _Reader, fleet: FleetSpec) -> Options:
    """``[protocol]``: parameters of the fleet's protocol (``[fleet] protocol``, the
    default one, or the one ``[paper]`` chose), each key checked against that protocol's
    table (:func:`encircle.protocol.check_options`): an unknown key for it, a value of
    the wrong type or out of bounds raises naming ``[protocol] KEY``."""
    from encircle.protocol import DEFAULT_PROTOCOL, OptionError, check_options

    name = fleet.protocol or DEFAULT_PROTOCOL
    try:
        options = check_options(name, r.table)
    except OptionError as exc:
        raise r.fail(exc.key, exc.what) from None
    r.used.update(r.table)
    return options


def _parse_paper(r: _Reader) -> PaperSpec:
    on = r.boolean("reproduction", False)
    r.finish()
    return PaperSpec(reproduction=on)


def _apply_paper(
    doc: Mapping[str, Any],
    origin: str,
    avoidance: AvoidanceConfig,
    fleet: FleetSpec,
    events: Sequence[Event],
    energy: EnergySpec | None = None,
) -> tuple[AvoidanceConfig, FleetSpec]:
    """The avoidance and fleet specs of ``[paper] reproduction = true`` (``paper-dynamic``
    when drones join or leave: join or leave events, or spares, which take off as
    joiners)."""
    given = doc.get("avoidance", {})
    if given.get("swirl", 0.0) != 0.0:
        raise ScenarioError(f"{origin}: [avoidance] swirl: the paper's law has none ([paper])")
    if given.get("approach_decel_ms2", 0.0) != 0.0:
        raise ScenarioError(
            f"{origin}: [avoidance] approach_decel_ms2: the paper's law has no approach cap "
            "([paper])"
        )
    if given.get("target_aware", False):
        raise ScenarioError(
            f"{origin}: [avoidance] target_aware: the paper's law has no target-aware "
            "threshold ([paper])"
        )
    plain = replace(avoidance, **PAPER_AVOIDANCE)
    spares = energy is not None and energy.spares > 0
    changes = spares or any(ev.kind in ("join", "leave") for ev in events)
    protocol = "paper-dynamic" if changes else "paper-static"
    if fleet.protocol is not None and fleet.protocol not in ("paper-static", "paper-dynamic"):
        raise ScenarioError(
            f"{origin}: [fleet] protocol: {fleet.protocol!r} is not one of the paper's "
            "protocols ([paper] reproduction = true selects them)"
        )
    chosen = fleet.protocol or protocol
    return plain, replace(fleet, protocol=chosen)


def _check_paper_dynamic(
    origin: str,
    fleet: FleetSpec,
    events: Sequence[Event],
    network: NetworkSpec,
    energy: EnergySpec | None = None,
) -> None:
    """``paper-dynamic`` in the flight simulator: refuse what it cannot survive.

    The protocol assumes one change at a time on a reliable, totally ordered medium
    (§3.2).  The flight simulator gives it a totally ordered medium and serialises joins
    for it, not leaves: several drones leaving at once (or within
    :data:`PAPER_DYNAMIC_LEAVE_GAP_S`) or a silent crash never re-form, and neither does
    a lost LEAVE or UPDATE (it has no loss repair) or reordered delivery (``reorder``
    turns the total order off), so such a scenario is refused here.  So is a radio range
    with joins, leaves or spares: the first allocation happens on the compact take-off
    grid, but once the formation has spread, a drone out of range of a change misses it
    for good (16 drones on a 40 m circle with ``range_m = 60``: a leave and a join left
    two drones on one slot).
    """
    if fleet.protocol != "paper-dynamic":
        return
    if network.loss > 0.0:
        raise ScenarioError(
            f"{origin}: [network] loss: paper-dynamic assumes reliable links (§3.2) and has "
            f"no loss repair, a lost LEAVE or UPDATE never re-forms; use loss = 0 or "
            "gossip-rank"
        )
    if network.reorder:
        raise ScenarioError(
            f"{origin}: [network] reorder: paper-dynamic assumes one delivery order for "
            "every drone (§3.2); use reorder = false or gossip-rank"
        )
    changes = [ev for ev in events if ev.kind in ("leave", "join")]
    if network.range_m is not None and (changes or (energy is not None and energy.spares)):
        what = f"the {changes[0].kind} at t_s = {changes[0].t_s:g}" if changes else "a spare's join"
        raise ScenarioError(
            f"{origin}: [network] range_m: paper-dynamic assumes every drone hears every "
            f"change (§3.2), and with a radio range a drone out of range misses {what} "
            "for good; drop range_m or use gossip-rank"
        )
    last: float | None = None
    for ev in events:
        if ev.kind != "leave":
            continue
        if ev.silent:
            raise ScenarioError(
                f"{origin}: [events] leave at t_s = {ev.t_s:g}: paper-dynamic has no crash "
                "detection, a silent leave never re-forms; use gossip-rank"
            )
        if ev.count > 1:
            raise ScenarioError(
                f"{origin}: [events] leave at t_s = {ev.t_s:g}: {ev.count} simultaneous "
                "leaves never re-form under paper-dynamic (it assumes one change at a "
                f"time); leave one drone per event, >= {PAPER_DYNAMIC_LEAVE_GAP_S:g} s apart, "
                "or use gossip-rank"
            )
        if last is not None and ev.t_s - last < PAPER_DYNAMIC_LEAVE_GAP_S:
            raise ScenarioError(
                f"{origin}: [events] leaves at t_s = {last:g} and {ev.t_s:g}: paper-dynamic "
                f"needs >= {PAPER_DYNAMIC_LEAVE_GAP_S:g} s between two leaves (one change "
                "at a time); space them or use gossip-rank"
            )
        last = ev.t_s


def _check_static_joiners(
    origin: str, fleet: FleetSpec, events: Sequence[Event], energy: EnergySpec | None
) -> None:
    """A static protocol (``paper-static``: every agent is given the initial fleet size)
    has no room for a drone launched later: a joiner takes a slot another drone holds
    (two drones fly to one target).  Refuse join events and spares with it."""
    from encircle.protocol import DEFAULT_PROTOCOL, PROTOCOLS

    name = fleet.protocol or DEFAULT_PROTOCOL
    if not PROTOCOLS[name].needs_fleet_size:
        return
    fix = "use gossip-rank or paper-dynamic"
    for ev in events:
        if ev.kind == "join":
            raise ScenarioError(
                f"{origin}: [events] join at t_s = {ev.t_s:g}: {name} has a fixed fleet size "
                f"({fleet.drones}), a joiner would take a slot another drone holds; {fix}"
            )
    if energy is not None and energy.spares > 0:
        raise ScenarioError(
            f"{origin}: [spares] count: a spare takes off as a joiner, and {name} has a "
            f"fixed fleet size ({fleet.drones}); {fix}"
        )


def _parse_energy(doc: Mapping[str, Any], origin: str) -> EnergySpec | None:
    """``[battery]`` (the pack, via :func:`encircle.vehicle.air.parse_battery`, plus
    ``reserve_pct`` and ``start_pct``) and ``[spares]`` (``count``, ``recharge_s``)."""
    if "battery" not in doc:
        if "spares" in doc:
            raise ScenarioError(f"{origin}: [spares]: needs a [battery] table")
        return None
    table = doc["battery"]
    if not isinstance(table, Mapping):
        raise ScenarioError(f"{origin}: [battery] must be a table")
    from encircle.vehicle.air import MISSION_BATTERY_KEYS as mine

    battery = parse_battery(table, origin, ignore=mine)
    r = _Reader({k: table[k] for k in mine if k in table}, "battery", origin)
    reserve = r.number("reserve_pct", 25.0, low=0.0, high=99.0)
    start = r.number("start_pct", 100.0, low=1.0, high=100.0)
    spread = r.number("start_spread_pct", 0.0, low=0.0, high=99.0)
    if start - spread <= reserve:
        raise r.fail(
            "start_pct",
            f"less start_spread_pct must be above reserve_pct ({reserve:g}), "
            f"got {start - spread:g}",
        )
    r.finish()
    sp = _section(doc, "spares", origin)
    spares = sp.integer("count", 0, low=0)
    recharge = sp.number("recharge_s", 600.0, low=0.0, high=86400.0)
    swap: float | None = None
    if sp.has("swap_pct"):
        swap = sp.number("swap_pct", reserve, low=reserve, high=100.0)
    sp.finish()
    return EnergySpec(battery, reserve, start, spread, spares, recharge, swap)


def _parse_reference(r: _Reader) -> Reference:
    lat = r.number("lat", 49.443, low=-90.0, high=90.0)
    lon = r.number("lon", 1.099, low=-180.0, high=180.0)
    alt = r.number("alt_m", 60.0, low=MIN_ALT_M, high=MAX_ALT_M)
    r.finish()
    return Reference(lat, lon, alt)


def _parse_pose_table(r: _Reader, base: ShapeSpec) -> ShapeSpec:
    """The pose keys of a ``pose`` event: absolute values, a missing key keeps ``base``'s."""
    scale = r.number("scale_m", base.scale_m, low=0.0, strict_low=True, high=MAX_SCALE_M)
    rot = r.number("rotation_deg", base.rotation_deg, low=-MAX_ANGLE_DEG, high=MAX_ANGLE_DEG)
    axis = base.tilt_axis
    angle = base.tilt_angle_deg
    if r.has("tilt"):
        tr = r.table_of("tilt")
        ax = tr.vector("axis", axis, 3)
        axis = (ax[0], ax[1], ax[2])
        if math.hypot(*axis) < 1e-12:
            raise tr.fail("axis", "must not be the zero vector")
        angle = tr.number("angle_deg", angle, low=-MAX_ANGLE_DEG, high=MAX_ANGLE_DEG)
        tr.finish()
    r.finish()
    return replace(base, scale_m=scale, rotation_deg=rot, tilt_axis=axis, tilt_angle_deg=angle)


def _parse_event(r: _Reader, base: ShapeSpec, duration: float) -> Event:
    if not r.has("t_s"):
        raise r.fail("t_s", "is required")
    t = r.number("t_s", 0.0, low=0.0)
    kinds = [k for k in EVENT_KINDS if r.has(k)]
    if len(kinds) != 1:
        raise r.fail("t_s", f"an event needs exactly one of {', '.join(EVENT_KINDS)}")
    kind = kinds[0]
    if kind == "leave":
        count = r.integer("leave", 0, low=1)
        silent = r.boolean("silent", False)
        drones: tuple[int, ...] = ()
        if r.has("drones"):
            raw = r.raw("drones")
            if (
                not isinstance(raw, list)
                or not all(isinstance(v, int) and not isinstance(v, bool) and v >= 0 for v in raw)
                or len(set(raw)) != len(raw)
                or len(raw) != count
            ):
                raise r.fail("drones", f"must list {count} distinct drone ids >= 0")
            drones = tuple(raw)
        r.finish()
        return Event(t, "leave", count=count, silent=silent, drones=drones)
    if kind == "join":
        count = r.integer("join", 0, low=1)
        r.finish()
        return Event(t, "join", count=count)
    if kind == "obstacle":
        ob = r.table_of("obstacle")
        pos = ob.vector("position_m", (0.0, 0.0, 0.0), 3)
        radius = ob.number("radius_m", 1.0, low=0.0)
        ob.finish()
        r.finish()
        return Event(t, "obstacle", position_m=(pos[0], pos[1], pos[2]), radius_m=radius)
    if kind == "pose":
        pr = r.table_of("pose")
        ref: Reference | None = None
        if pr.has("reference"):
            ref = _parse_reference(pr.table_of("reference"))
        pose = _parse_pose_table(pr, base).pose
        r.finish()
        return Event(t, "pose", pose=pose, reference=ref)
    fr = r.table_of("follow")
    drone = fr.integer("drone", 0, low=0)
    rate = fr.number("rate_deg_s", 0.5)
    fr.finish()
    r.finish()
    return Event(t, "follow", drone=drone, rate_deg_s=rate)


def parse_scenario(
    doc: Mapping[str, Any], *, origin: str = "scenario", base_dir: Path | None = None
) -> Scenario:
    """Validate a parsed TOML document into a :class:`Scenario`.

    ``origin`` names the file in error messages; ``base_dir`` resolves a samples file.
    Raises :class:`ScenarioError` naming the table and key of the first problem.
    """
    if not isinstance(doc, Mapping):
        raise ScenarioError(f"{origin}: a scenario must be a TOML table")
    known = (
        "shape",
        "reference",
        "fleet",
        "network",
        "avoidance",
        "wind",
        "gps",
        "baro",
        "battery",
        "spares",
        "events",
        "run",
        "paper",
        "protocol",
    )
    for key in doc:
        if key not in known:
            raise ScenarioError(f"{origin}: [{key}]: unknown table (known: {', '.join(known)})")
    base = base_dir if base_dir is not None else Path(".")
    shape_spec = _parse_shape(_section(doc, "shape", origin))
    reference = _parse_reference(_section(doc, "reference", origin))
    fleet = _parse_fleet(_section(doc, "fleet", origin))
    network = _parse_network(_section(doc, "network", origin))
    avoidance = _parse_avoidance(_section(doc, "avoidance", origin))
    wind = parse_wind(_section(doc, "wind", origin).table, origin)
    gps = parse_gps(_section(doc, "gps", origin).table, origin)
    gps = replace(gps, baro=parse_baro(_section(doc, "baro", origin).table, origin))
    energy = _parse_energy(doc, origin)
    rr = _section(doc, "run", origin)
    duration = rr.number("duration_s", 180.0, low=0.0, strict_low=True, high=MAX_DURATION_S)
    dt = rr.number("dt_s", 0.02, low=MIN_DT_S, high=0.1)
    seed = rr.integer("seed", 1, low=0, high=MAX_SEED)  # as every --seed option
    log_rate = rr.number("log_rate_hz", 10.0, low=0.0, high=100.0)
    if duration / dt > MAX_SIM_STEPS:
        raise rr.fail(
            "dt_s", f"duration_s / dt_s = {duration / dt:.3g} steps; at most {MAX_SIM_STEPS:g}"
        )
    tol = rr.number("formation_tolerance_m", 1.0, low=0.0, strict_low=True)
    control_hz = rr.number(
        "control_hz", DEFAULT_CONTROL_HZ, low=MIN_CONTROL_HZ, high=MAX_CONTROL_HZ
    )
    rr.finish()
    run = RunSpec(duration, dt, seed, log_rate, tol, control_hz)

    raw_events = doc.get("events", [])
    if not isinstance(raw_events, list):
        raise ScenarioError(f"{origin}: [[events]] must be an array of tables")
    parsed = []
    for k, table in enumerate(raw_events):
        where = f"events #{k + 1}"
        parsed.append((_parse_event(_Reader(table, where, origin), shape_spec, duration), k))
    parsed.sort(key=lambda item: item[0].t_s)  # stable: equal times keep the file's order
    events = _carry_pose_forward(parsed, raw_events, shape_spec, origin)
    most = fleet.drones + sum(e.count for e in events if e.kind == "join")
    if most > MAX_SIM_DRONES:
        raise ScenarioError(
            f"{origin}: [fleet] drones + joins = {most}; at most {MAX_SIM_DRONES} drones"
        )
    if most * duration * log_rate > MAX_TRAJECTORY_ROWS:
        raise ScenarioError(
            f"{origin}: [run] drones x duration_s x log_rate_hz = "
            f"{most * duration * log_rate:.3g} trajectory rows; at most {MAX_TRAJECTORY_ROWS:g} "
            "(lower log_rate_hz or duration_s)"
        )
    # fleet-size bookkeeping: more leaves than drones is an error, and so is naming a
    # drone (leave.drones, follow.drone) that has not taken off yet or has already left
    # by name (the world would silently skip it)
    present = fleet.drones
    launched = fleet.drones  # drones 0 .. launched - 1 have taken off (joiners numbered on)
    named_gone: set[int] = set()
    for ev in events:
        if ev.kind == "leave":
            if ev.count > present:
                raise ScenarioError(
                    f"{origin}: [events] leave: {ev.count} drones leave at t_s = {ev.t_s:g} "
                    f"but only {present} are flying"
                )
            for d in ev.drones:
                if d >= launched or d in named_gone:
                    why = "has already left" if d in named_gone else "has not taken off"
                    raise ScenarioError(
                        f"{origin}: [events] leave.drones: drone {d} {why} at t_s = {ev.t_s:g}"
                    )
            named_gone.update(ev.drones)
            present -= ev.count
        elif ev.kind == "join":
            present += ev.count
            launched += ev.count
        elif ev.kind == "follow" and (ev.drone >= launched or ev.drone in named_gone):
            raise ScenarioError(f"{origin}: [events] follow.drone: no drone {ev.drone}")
    _check_takeoff_clearance(fleet, events, avoidance.safety_radius_m, seed, origin)
    paper = _parse_paper(_section(doc, "paper", origin))
    if paper.reproduction:
        avoidance, fleet = _apply_paper(doc, origin, avoidance, fleet, events, energy)
    protocol_options = _parse_protocol(_section(doc, "protocol", origin), fleet)
    _check_paper_dynamic(origin, fleet, events, network, energy)
    _check_static_joiners(origin, fleet, events, energy)
    if shape_spec.polygon is not None and "reference" not in doc:
        reference = _polygon_reference(shape_spec, base, origin)
    shape = build_shape(shape_spec, base, origin, reference, paper=paper.reproduction)
    _check_spacing(shape, shape_spec.spacing, origin)
    _check_above_ground(shape, fleet.ground_below_m, origin, "[shape] tilt")
    for k, ev in enumerate(events):
        if ev.kind == "pose" and ev.pose is not None:
            _check_above_ground(
                shape.with_pose(ev.pose), fleet.ground_below_m, origin, f"[events #{k + 1}] pose"
            )
    name = Path(origin).stem if origin != "scenario" else "scenario"
    return Scenario(
        shape_spec,
        shape,
        reference,
        fleet,
        network,
        avoidance,
        wind,
        gps,
        tuple(events),
        run,
        base,
        name,
        energy,
        paper,
        protocol_options,
    )


def _carry_pose_forward(
    parsed: list[tuple[Event, int]],
    raw_events: list[Any],
    shape_spec: ShapeSpec,
    origin: str,
) -> list[Event]:
    """The events in time order, each ``pose`` event completed from the one before it.

    A ``pose`` event gives new *absolute* values (as an operator sends them); a key it
    does not give keeps the value in force at that time (the previous pose event's, or
    the ``[shape]``/``[reference]`` values), so two pose events compose as expected.
    """
    out: list[Event] = []
    base = shape_spec
    reference: Reference | None = None
    for ev, k in parsed:
        if ev.kind != "pose":
            out.append(ev)
            continue
        r = _Reader(raw_events[k], f"events #{k + 1}", origin)
        r.number("t_s", 0.0)
        pr = r.table_of("pose")
        if pr.has("reference"):
            reference = _parse_reference(pr.table_of("reference"))
        base = _parse_pose_table(pr, base)
        out.append(replace(ev, pose=base.pose, reference=reference))
    return out


def _takeoff_batches(
    fleet: FleetSpec, events: Sequence[Event], seed: int
) -> list[NDArray[np.float64]]:
    """The ground positions (count, 2) of each take-off batch - the initial fleet, then
    each join event's drones - laid out as both hosts lay them out (one
    :meth:`FleetSpec.ground_positions` call per batch, numbered on from the drones
    launched before it)."""
    out: list[NDArray[np.float64]] = []
    start = 0
    for count in [fleet.drones] + [ev.count for ev in events if ev.kind == "join"]:
        out.append(fleet.ground_positions(count, start, seed))
        start += count
    return out


def _takeoff_clearances(fleet: FleetSpec, events: Sequence[Event], seed: int) -> list[float]:
    """The distance (m) between the closest two drones of each take-off batch
    (:func:`_takeoff_batches`; inf for a batch of one)."""
    from encircle.sim.metrics import nearest_distances

    return [
        float(np.min(nearest_distances(ground), initial=math.inf))
        for ground in _takeoff_batches(fleet, events, seed)
    ]


def _check_takeoff_clearance(
    fleet: FleetSpec, events: Sequence[Event], safety_radius_m: float, seed: int, origin: str
) -> None:
    """No two drones of one take-off batch (the initial fleet, each join event) may stand
    closer than the safety radius on the ground: the metrics would count a collision
    before anything flew.  The batches are laid out as both hosts lay them out (the
    ``random`` jitter drawn from the run's seed)."""
    for k, closest in enumerate(_takeoff_clearances(fleet, events, seed)):
        if closest < safety_radius_m:
            key = "positions_m" if fleet.takeoff == "explicit" else "spacing_m"
            who = "the initial fleet" if k == 0 else f"the joiners of join event #{k}"
            raise ScenarioError(
                f"{origin}: [fleet] {key}: two drones of {who} start {closest:.2f} m apart on "
                f"the ground, closer than [avoidance] safety_radius_m ({safety_radius_m:g} m): "
                "a collision before take-off"
            )


def _check_spacing(shape: AnyShape, spacing: str, origin: str) -> None:
    """The ``[shape] spacing`` must suit the shape built (bearing spacing needs a polar
    one); refused here rather than when the first slot target is computed mid-flight."""
    from encircle.shapes.spacing import check_spacing

    try:
        check_spacing(shape, spacing)
    except EncircleError as exc:
        raise ScenarioError(f"{origin}: [shape] spacing: {exc}") from None


def _check_above_ground(shape: AnyShape, ground_below_m: float, origin: str, where: str) -> None:
    """Every target must be at least 1 m above the ground (targets are NED from C)."""
    beta = np.linspace(0.0, 2.0 * math.pi, 720, endpoint=False)
    lowest = float(np.max(shape.points_ned(beta)[:, 2]))
    if lowest > ground_below_m - 1.0:
        raise ScenarioError(
            f"{origin}: {where}: the shape reaches {lowest:.1f} m below C, within 1 m of the "
            f"ground ([fleet] ground_below_m = {ground_below_m:g})"
        )


def load_scenario(path: str | Path, *, paper: bool = False) -> Scenario:
    """Read and validate a scenario TOML file (errors name the file and the key).

    ``paper`` forces ``[paper] reproduction = true`` (``encircle simulate --paper``).
    """
    p = Path(path)
    data = read_input_bytes(p, "scenario", error=ScenarioError)
    try:
        text = data.decode("utf-8")
        check_nesting(text, "toml", str(p), ScenarioError)
        doc = tomllib.loads(text)
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise ScenarioError(f"{p}: not valid TOML ({exc})") from None
    if paper:
        table = doc.setdefault("paper", {})
        if not isinstance(table, dict):
            raise ScenarioError(f"{p}: [paper] must be a table")
        table["reproduction"] = True
    return parse_scenario(doc, origin=str(p), base_dir=p.parent)


# --------------------------------------------------------------------------- writing


def _pose_table(pose: Pose) -> dict[str, Any]:
    return {
        "scale_m": pose.scale,
        "rotation_deg": math.degrees(pose.rotation_rad),
        "tilt": {"axis": list(pose.tilt_axis), "angle_deg": math.degrees(pose.tilt_angle_rad)},
    }


def scenario_to_dict(s: Scenario) -> dict[str, Any]:
    """The TOML document of a scenario (every key explicit); ``parse_scenario`` inverts it."""
    sp = s.shape_spec
    shape: dict[str, Any] = {}
    if sp.samples is not None:
        shape["samples"] = sp.samples
    elif sp.polygon is not None:
        shape["polygon"] = sp.polygon
    else:
        assert sp.kind is not None
        shape["kind"] = sp.kind
        if sp.params:
            shape["params"] = dict(sp.params)
    if sp.shape_kind is not None:
        shape["shape_kind"] = sp.shape_kind
    shape["spacing"] = sp.spacing
    shape["keep_out"] = sp.keep_out
    shape["keep_out_margin_m"] = sp.keep_out_margin_m
    if sp.harmonics is not None:
        shape["harmonics"] = sp.harmonics
    if sp.threshold is not None:
        shape["threshold"] = sp.threshold
    shape.update(
        scale_m=sp.scale_m,
        rotation_deg=sp.rotation_deg,
        tilt={"axis": list(sp.tilt_axis), "angle_deg": sp.tilt_angle_deg},
    )
    fleet: dict[str, Any] = {
        "drones": s.fleet.drones,
        "takeoff": s.fleet.takeoff,
        "spacing_m": s.fleet.spacing_m,
        "origin_m": list(s.fleet.origin_m),
        "ground_below_m": s.fleet.ground_below_m,
    }
    if s.fleet.positions_m:
        fleet["positions_m"] = [list(p) for p in s.fleet.positions_m]
    if s.fleet.protocol is not None:
        fleet["protocol"] = s.fleet.protocol
    events: list[dict[str, Any]] = []
    for ev in s.events:
        e: dict[str, Any] = {"t_s": ev.t_s}
        if ev.kind == "leave":
            e["leave"] = ev.count
            e["silent"] = ev.silent
            if ev.drones:
                e["drones"] = list(ev.drones)
        elif ev.kind == "join":
            e["join"] = ev.count
        elif ev.kind == "obstacle":
            e["obstacle"] = {"position_m": list(ev.position_m), "radius_m": ev.radius_m}
        elif ev.kind == "pose":
            assert ev.pose is not None
            pt = _pose_table(ev.pose)
            if ev.reference is not None:
                pt["reference"] = {
                    "lat": ev.reference.lat_deg,
                    "lon": ev.reference.lon_deg,
                    "alt_m": ev.reference.alt_m,
                }
            e["pose"] = pt
        else:
            e["follow"] = {"drone": ev.drone, "rate_deg_s": ev.rate_deg_s}
        events.append(e)
    a = s.avoidance
    doc: dict[str, Any] = {
        "shape": shape,
        "reference": {
            "lat": s.reference.lat_deg,
            "lon": s.reference.lon_deg,
            "alt_m": s.reference.alt_m,
        },
        "fleet": fleet,
        "network": {
            "loss": s.network.loss,
            "delay_ms": list(s.network.delay_ms),
            "duplicate": s.network.duplicate,
            "reorder": s.network.reorder,
            "state": s.network.state,
            "events": s.network.events,
            **({"range_m": s.network.range_m} if s.network.range_m is not None else {}),
        },
        "avoidance": {
            "threshold_m": a.threshold_m,
            "safety_radius_m": a.safety_radius_m,
            "max_speed_ms": a.max_repulsion_ms,
            "swirl": a.swirl,
            "target_aware": a.target_aware,
            "min_threshold_m": a.min_threshold_m,
            "extrapolate_max_s": a.extrapolate_max_s,
            "approach_decel_ms2": a.approach_decel_ms2,
        },
        "wind": {
            "mean_ms": list(s.wind.mean_ned[:2]),
            "gust_std_ms": s.wind.gust_std_ms,
            "gust_tau_s": s.wind.gust_tau_s,
            "vertical_fraction": s.wind.vertical_fraction,
        },
        "gps": {
            "rate_hz": s.gps.rate_hz,
            "noise_m": s.gps.noise_horizontal_m,
            "noise_vertical_m": s.gps.noise_vertical_m,
            "bias_m": s.gps.bias_std_m,
            "bias_tau_s": s.gps.bias_tau_s,
            "velocity_noise_ms": s.gps.velocity_noise_ms,
            "dropout_rate_hz": s.gps.dropout_rate_hz,
            "dropout_duration_s": s.gps.dropout_duration_s,
            "glitch_rate_hz": s.gps.glitch_rate_hz,
            "glitch_m": s.gps.glitch_m,
            "glitch_duration_s": s.gps.glitch_duration_s,
        },
        "baro": {
            "height": s.gps.baro.height.value,
            "rate_hz": s.gps.baro.rate_hz,
            "noise_m": s.gps.baro.noise_m,
            "drift_m": s.gps.baro.drift_std_m,
            "drift_tau_s": s.gps.baro.drift_tau_s,
        },
        "run": {
            "duration_s": s.run.duration_s,
            "dt_s": s.run.dt_s,
            "seed": s.run.seed,
            "log_rate_hz": s.run.log_rate_hz,
            "formation_tolerance_m": s.run.formation_tolerance_m,
            "control_hz": s.run.control_hz,
        },
    }
    if s.energy is not None:
        b = s.energy.battery
        doc["battery"] = {
            "capacity_wh": b.capacity_wh,
            "hover_power_w": b.hover_power_w,
            "speed_power_w_per_ms2": b.speed_power_w_per_ms2,
            "avionics_power_w": b.avionics_power_w,
            "cells": b.cells,
            "cell_full_v": b.cell_full_v,
            "cell_empty_v": b.cell_empty_v,
            "reserve_pct": s.energy.reserve_pct,
            "start_pct": s.energy.start_pct,
            "start_spread_pct": s.energy.start_spread_pct,
        }
        doc["spares"] = {"count": s.energy.spares, "recharge_s": s.energy.recharge_s}
        if s.energy.swap_pct is not None:
            doc["spares"]["swap_pct"] = s.energy.swap_pct
    if events:
        doc["events"] = events
    if s.paper.reproduction:
        doc["paper"] = {"reproduction": True}
    if s.protocol_options:
        doc["protocol"] = dict(s.protocol_options)
    return doc


def dump_scenario(s: Scenario) -> str:
    """The scenario as TOML text."""
    return tomli_w.dumps(scenario_to_dict(s))


def _takeoff_inside_warning(scenario: Scenario, events: Sequence[Event]) -> str | None:
    """The keep-out warning of :func:`scenario_warnings` (None: every take-off point is
    outside the shape's curve)."""
    from encircle.shapes.geometry import interior_contains

    fleet = scenario.fleet
    # batch by batch, as the hosts place them (a grid is laid out for its own batch)
    ground = np.concatenate(_takeoff_batches(fleet, events, scenario.run.seed))
    total = len(ground)
    points = np.column_stack([ground, np.full(total, fleet.ground_below_m)])
    try:
        inside = int(np.count_nonzero(interior_contains(scenario.shape, points)))
    except EncircleError:
        return None
    if not inside:
        return None
    return (
        f"{inside} of {total} drones take off inside the shape's curve ([shape] keep_out): "
        "they climb in the interior and fly out across it; put the take-off area outside "
        "([fleet] origin_m, or positions_m)"
    )


#: The drift toward each other of two drones holding their own GPS positions that the
#: take-off warning allows for, in standard deviations of their relative error per axis
#: (the 99th percentile of a 2D relative offset is 3.03 of them)
TAKEOFF_DRIFT_SIGMAS = 3.0
#: The drift toward each other (m) of two drones climbing side by side per m/s of gust
#: standard deviation (``[wind] gust_std_ms``), s: measured with perfect GPS, 20 drones in
#: a 4 m grid over seeds 0-5, the neighbouring pairs while both climbed: at most 0.17 m
#: at 1 m/s, 0.33 m at 2 m/s, 0.38 m at 2 m/s in a 6 m/s mean wind, 0.51 m at 3 m/s
TAKEOFF_GUST_DRIFT_S = 0.25


def takeoff_drift_m(gps: GpsConfig, wind: WindConfig | None = None) -> float:
    """How far (m) two drones climbing side by side on their autopilots can drift toward
    each other: each holds its own estimated position, whose error per horizontal axis is
    σ_e = √(σ_b² + σ²·K/(2 − K)) (the bias, and the white noise as the estimate filters
    it with its steady gain K; unfiltered with ``fuse = False``), so their relative error
    per axis is √2·σ_e, of which :data:`TAKEOFF_DRIFT_SIGMAS` are allowed; and with
    ``wind``, the gusts push each its own way, :data:`TAKEOFF_GUST_DRIFT_S` × the gust
    standard deviation, added in quadrature (independent of the GPS errors; measured
    with σ 0.5 m + 0.3 m bias, 2 m/s gusts in a 6 m/s mean wind: at most 1.05 m against
    1.40 m allowed, and 1.02 m in calm air against 1.31 m)."""
    sigma = gps.noise_horizontal_m
    if gps.fuse and sigma > 0.0:
        k = gps.steady_gain(sigma)
        white = sigma * sigma * k / (2.0 - k)
    else:
        white = sigma * sigma
    drift = TAKEOFF_DRIFT_SIGMAS * math.sqrt(2.0 * (gps.bias_std_m**2 + white))
    if wind is None:
        return drift
    return math.hypot(drift, TAKEOFF_GUST_DRIFT_S * wind.gust_std_ms)


def _takeoff_spacing_warning(scenario: Scenario, events: Sequence[Event]) -> str | None:
    """The take-off warning of :func:`scenario_warnings` (None: every batch is spaced
    for the declared GPS error and gusts)."""
    fleet = scenario.fleet
    safety = scenario.avoidance.safety_radius_m
    need = safety + takeoff_drift_m(scenario.gps, scenario.wind)
    clearances = _takeoff_clearances(fleet, events, scenario.run.seed)
    k = int(np.argmin(clearances))
    closest = clearances[k]
    if closest >= need:
        return None
    who = "two drones of the initial fleet" if k == 0 else f"two joiners of join event #{k}"
    if fleet.takeoff == "explicit":
        advice = f"put them at least {need:.1f} m apart ([fleet] positions_m)"
    else:
        # the random layout keeps 0.6 of its spacing, the others all of it
        factor = 0.6 if fleet.takeoff == "random" else 1.0
        advice = f"space them at least {need / factor:.1f} m ([fleet] spacing_m)"
    return (
        f"{who} take off {closest:.2f} m apart: they climb side by side on "
        f"their autopilots (no avoidance before the climb is done), each holding its own "
        f"GPS position, and the declared GPS error ([gps] noise_m, bias_m) and gusts "
        f"([wind] gust_std_ms) let them drift "
        f"{need - safety:.1f} m toward each other, within [avoidance] safety_radius_m "
        f"({safety:g} m); {advice}"
    )


def runs_event(scenario: Scenario, event: Event) -> bool:
    """Whether ``event`` happens in the run: at or before its last physics step
    (``t_s <= duration_s - dt_s``; the simulator's last step starts there, and the
    fleet on real processes runs the same events)."""
    return event.t_s <= scenario.run.duration_s - scenario.run.dt_s + 1e-9


def most_drones(scenario: Scenario, *, spares: bool = False) -> int:
    """The largest number of drones the scenario flies at once (the initial fleet and the
    events that run, :func:`runs_event`), plus its spares with ``spares`` (an upper bound
    of the group's size: a spare may fly in while the drone it relieves is still in it)."""
    n = most = scenario.fleet.drones
    for ev in scenario.events:
        if runs_event(scenario, ev):
            n += ev.count if ev.kind == "join" else -ev.count if ev.kind == "leave" else 0
            most = max(most, n)
    if spares and scenario.energy is not None:
        most += scenario.energy.spares
    return most


def check_protocol_fleet(scenario: Scenario, protocol: str) -> None:
    """Refuse a fleet too large for ``protocol``'s messages: one that could not fly on
    real radios (every message must fit one datagram, see
    :attr:`encircle.protocol.ProtocolInfo.max_fleet`)."""
    from encircle.protocol import MAX_PAYLOAD, PROTOCOLS

    limit = PROTOCOLS[protocol].max_fleet
    peak = most_drones(scenario, spares=True)
    if peak > limit:
        raise ScenarioError(
            f"{scenario.name}: up to {peak} drones in one group ([fleet] drones, joins "
            f"and [spares] count), but {protocol}'s messages describe at most {limit} in one "
            f"{MAX_PAYLOAD}-byte datagram; fly fewer (or simulate the flight alone: "
            "allocation direct)"
        )


def _relay_warning(scenario: Scenario, drones: int) -> str | None:
    """With a radio range, gossip-rank relays liveness over at most ``relay_hops`` hops,
    and over no more than its BEATs carry (:func:`encircle.protocol.messages.beat_levels_fit`
    levels + 2 hops): on a ring of ``drones`` evenly spaced over the shape's length, each
    hearing ``k = floor(range_m / spacing)`` neighbours per side, two drones half a ring
    apart are ``ceil(drones / 2 / k)`` hops apart.  Farther than the relay reaches, they
    expire each other and the views split (None: the ring is within reach)."""
    from encircle.protocol import DEFAULT_PROTOCOL, PROTOCOLS
    from encircle.protocol.messages import beat_levels_fit

    rng_m = scenario.network.range_m
    name = scenario.fleet.protocol or DEFAULT_PROTOCOL
    if rng_m is None or name != "gossip-rank" or drones < 3:
        return None
    options = dict(scenario.protocol_options)
    hops = int(options.get("relay_hops", PROTOCOLS[name].parameters["relay_hops"].default))
    reach = min(hops, beat_levels_fit(drones) + 2)
    spacing = scenario.shape.length_m / drones
    per_side = math.floor(rng_m / spacing) if spacing > 0 else drones
    if per_side < 1:
        return (
            f"[network] range_m = {rng_m:g}: the {drones} slots are {spacing:.0f} m apart "
            "along the shape, farther than the radio reaches: no drone hears its neighbours "
            "in formation, the views split (a larger range_m, or more drones)"
        )
    across = math.ceil(drones / 2 / per_side)
    if across <= reach:
        return None
    why = f"relay_hops = {hops}" if reach == hops else f"what one BEAT of {drones} carries"
    return (
        f"[network] range_m = {rng_m:g}: the formed ring is about {across} hops across "
        f"({per_side} neighbours heard per side), beyond the {reach} hops liveness is "
        f"relayed over ({why}): drones farther apart expire each other and the views "
        "split (a larger range_m or [protocol] relay_hops, or fewer drones)"
    )


def scenario_warnings(scenario: Scenario) -> list[str]:
    """One-line warnings about a scenario that will not fly well (empty when none).

    Feasibility: the smallest distance between neighbouring slot targets of the fleet (its
    largest size over the events) is compared with the avoidance's guard radius, on the
    shape as posed by ``[shape]`` and as posed by each ``pose`` event (one warning each,
    the latter naming the event's time); the warning says what to do (a larger scale, or
    fewer drones).

    Events after the last physics step (``t_s > duration_s - dt_s``) never happen in
    either host: one warning names them, and they do not count in the fleet's size.

    With a radio range (``[network] range_m``), gossip-rank's formed ring must be within
    the hops its liveness is relayed over: one warning when it is not (or when the slots
    are farther apart than the range).

    Take-off: two drones of one batch (the initial fleet, each join) standing closer than
    the safety radius plus :func:`takeoff_drift_m` of the scenario's GPS and gusts climb
    into each other's safety radius on those alone: one warning names the closest pair's
    distance and the spacing to use.

    With a keep-out (``[shape] keep_out``), drones whose take-off point (initial fleet and
    joiners, laid out as both hosts lay them out) lies inside the shape's curve climb in
    the interior and fly out across it: one warning counts them (the take-off area
    defaults to C, inside a fire's perimeter; ``[fleet] origin_m`` moves it).
    """
    from encircle.shapes.feasibility import feasibility_warning

    events = [ev for ev in scenario.events if runs_event(scenario, ev)]
    late = [ev for ev in scenario.events if not runs_event(scenario, ev)]
    out: list[str] = []
    if late:
        listed = ", ".join(f"{ev.kind} at t_s = {ev.t_s:g}" for ev in late[:3])
        more = f" and {len(late) - 3} more" if len(late) > 3 else ""
        out.append(
            f"the run ends at [run] duration_s = {scenario.run.duration_s:g} s: "
            f"{listed}{more} will not happen (lengthen the run or drop "
            f"{'it' if len(late) == 1 else 'them'})"
        )
    most = most_drones(scenario)
    relay = _relay_warning(scenario, most)
    if relay:
        out.append(relay)
    if scenario.shape_spec.keep_out:
        text = _takeoff_inside_warning(scenario, events)
        if text:
            out.append(text)
    text = _takeoff_spacing_warning(scenario, events)
    if text:
        out.append(text)
    safety = scenario.avoidance.guard_radius_m or scenario.avoidance.min_threshold_m
    posed: list[tuple[str, AnyShape]] = [("", scenario.shape)]
    posed += [
        (f"after the pose at t_s = {ev.t_s:g}: ", scenario.shape.with_pose(ev.pose))
        for ev in events
        if ev.kind == "pose" and ev.pose is not None
    ]
    for prefix, shape in posed:
        try:
            text = feasibility_warning(shape, most, scenario.shape_spec.spacing, safety)
        except EncircleError:
            continue
        if text:
            out.append(prefix + text)
    return out
