"""The ``[wind]``, ``[gps]``, ``[baro]`` and ``[battery]`` tables of a scenario, for every host.

One reader for the air a vehicle flies in and the pack it carries, so that
``encircle simulate`` (the scenario loader) and ``encircle vehicle-sim`` (the simulated
MAVLink copter) take the same settings::

    [wind]
    mean_ms = [6.0, 2.0]          # north, east (m/s), the velocity of the air
    gust_std_ms = 2.0             # Ornstein–Uhlenbeck gusts per axis ...
    gust_tau_s = 2.0              # ... and their time constant; or, Dryden's form:
    # turbulence_intensity = 0.3  #   gust std = intensity × |mean| (not with gust_std_ms)
    # scale_length_m = 100.0      #   time constant = L / |mean| (not with gust_tau_s)
    vertical_fraction = 0.3       # vertical gust std / horizontal
    [gps]
    rate_hz = 10.0
    noise_m = 0.5                 # white, horizontal (noise_vertical_m: vertical)
    bias_m = 0.3                  # Gauss–Markov bias std, time constant bias_tau_s
    bias_tau_s = 60.0
    velocity_noise_ms = 0.05
    dropout_rate_hz = 0.01        # fix lost on average once per 100 s ...
    dropout_duration_s = 3.0      # ... for 3 s
    glitch_rate_hz = 0.0          # fix jumps (multipath) per second (0: none) ...
    glitch_m = 50.0               # ... by this far (m, a random horizontal direction) ...
    glitch_duration_s = 5.0       # ... for this long (s)
    [baro]
    height = "baro"               # the estimate's height: "baro" (default) or "gps"
    rate_hz = 10.0                # baro readings per second (on through GPS dropouts)
    noise_m = 0.1                 # white noise of a baro height reading
    drift_m = 0.1                 # Gauss–Markov drift std since zeroed at arming ...
    drift_tau_s = 1800.0          # ... and its time constant
    [battery]
    capacity_wh = 74.0
    hover_power_w = 180.0
    speed_power_w_per_ms2 = 0.75
    avionics_power_w = 5.0
    cells = 4
    cell_full_v = 4.2
    cell_empty_v = 3.5

Every key is optional (the defaults are those of :class:`WindConfig`, :class:`GpsConfig`,
:class:`BaroConfig` and :class:`BatteryConfig`).  ``[baro]`` becomes ``GpsConfig.baro``
(the position estimate's height source); ``height = "gps"`` flies on the fix's down
component as before the baro was modelled.  Unknown keys and bad values raise
:class:`ScenarioError` naming the origin, the table and the key.  Keys a caller handles
itself (e.g. a mission's battery reserve) are passed as ``ignore`` and left alone.
"""

from __future__ import annotations

import math
import tomllib
from collections.abc import Collection, Mapping
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

from encircle._io import check_nesting
from encircle.errors import ScenarioError
from encircle.vehicle.model import (
    BaroConfig,
    BatteryConfig,
    GpsConfig,
    HeightSource,
    QuadrotorParams,
    WindConfig,
)

__all__ = [
    "AIR_TABLES",
    "MISSION_BATTERY_KEYS",
    "AirConfig",
    "load_air",
    "parse_air",
    "parse_baro",
    "parse_battery",
    "parse_gps",
    "parse_wind",
]

#: The tables this module reads.
AIR_TABLES: tuple[str, ...] = ("wind", "gps", "baro", "battery")
#: Keys of a scenario's ``[battery]`` that are the mission's, not the pack's (the drone
#: core's reserve, the charges at take-off): left to the scenario loader.
MISSION_BATTERY_KEYS: tuple[str, ...] = ("reserve_pct", "start_pct", "start_spread_pct")


@dataclass(frozen=True)
class AirConfig:
    """The wind, the GPS (with its baro, ``gps.baro``) and the battery of a vehicle (see
    the module docstring)."""

    wind: WindConfig = field(default_factory=WindConfig)
    gps: GpsConfig = field(default_factory=GpsConfig)
    battery: BatteryConfig = field(default_factory=BatteryConfig)

    def params(self, base: QuadrotorParams | None = None) -> QuadrotorParams:
        """``base`` (default: the default airframe) flying in this air with this pack."""
        prm = base if base is not None else QuadrotorParams()
        return replace(prm, wind=self.wind, gps=self.gps, battery=self.battery)


class _Table:
    """Typed access to one table; errors name the origin, the table and the key."""

    def __init__(self, table: Any, name: str, origin: str, ignore: Collection[str]) -> None:
        if not isinstance(table, Mapping):
            raise ScenarioError(f"{origin}: [{name}] must be a table")
        self.table = table
        self.name = name
        self.origin = origin
        self.used: set[str] = set(ignore)

    def fail(self, key: str, what: str) -> ScenarioError:
        return ScenarioError(f"{self.origin}: [{self.name}] {key}: {what}")

    def number(
        self,
        key: str,
        default: float,
        *,
        low: float = 0.0,
        high: float = math.inf,
        strict_low: bool = False,
    ) -> float:
        if key not in self.table:
            return default
        self.used.add(key)
        value = self.table[key]
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise self.fail(key, f"must be a number, got {value!r}")
        v = float(value)
        if not math.isfinite(v):
            raise self.fail(key, f"must be finite, got {value!r}")
        if v < low or (strict_low and v <= low):
            raise self.fail(key, f"must be {'>' if strict_low else '>='} {low:g}, got {value!r}")
        if v > high:
            raise self.fail(key, f"must be <= {high:g}, got {value!r}")
        return v

    def integer(self, key: str, default: int, *, low: int, high: int) -> int:
        if key not in self.table:
            return default
        self.used.add(key)
        value = self.table[key]
        if isinstance(value, bool) or not isinstance(value, int) or not low <= value <= high:
            raise self.fail(key, f"must be an integer in {low}..{high}, got {value!r}")
        return int(value)

    def pair(self, key: str, default: tuple[float, float]) -> tuple[float, float]:
        if key not in self.table:
            return default
        self.used.add(key)
        value = self.table[key]
        ok = isinstance(value, list) and len(value) == 2
        ok = ok and all(
            not isinstance(v, bool) and isinstance(v, (int, float)) and math.isfinite(v)
            for v in value
        )
        if not ok:
            raise self.fail(key, f"must be a list of 2 finite numbers, got {value!r}")
        return float(value[0]), float(value[1])

    def choice(self, key: str, default: str, options: tuple[str, ...]) -> str:
        if key not in self.table:
            return default
        self.used.add(key)
        value = self.table[key]
        if not isinstance(value, str) or value not in options:
            raise self.fail(key, f"must be one of {', '.join(map(repr, options))}, got {value!r}")
        return value

    def finish(self) -> None:
        unknown = sorted(set(self.table) - self.used)
        if unknown:
            raise self.fail(unknown[0], "unknown key")


def parse_wind(
    table: Mapping[str, Any], origin: str = "<wind>", ignore: Collection[str] = ()
) -> WindConfig:
    """The :class:`WindConfig` of a ``[wind]`` table (see the module docstring)."""
    t = _Table(table, "wind", origin, ignore)
    d = WindConfig()
    north, east = t.pair("mean_ms", (0.0, 0.0))
    speed = math.hypot(north, east)
    vertical = t.number("vertical_fraction", d.vertical_fraction, high=1.0)
    for a, b in (("turbulence_intensity", "gust_std_ms"), ("scale_length_m", "gust_tau_s")):
        if a in table and b in table:
            raise t.fail(a, f"give {a} or {b}, not both")
    if "turbulence_intensity" in table:
        gust = speed * t.number("turbulence_intensity", 0.0, high=1.0)
    else:
        gust = t.number("gust_std_ms", d.gust_std_ms, high=20.0)
    if "scale_length_m" in table:
        length = t.number("scale_length_m", 1.0, strict_low=True)
        if speed <= 0.0:
            raise t.fail("scale_length_m", "Dryden's time constant L/V needs a mean wind > 0")
        tau = length / speed
    else:
        tau = t.number("gust_tau_s", d.gust_tau_s, strict_low=True)
    t.finish()
    return WindConfig((north, east, 0.0), gust, tau, vertical)


def parse_gps(
    table: Mapping[str, Any], origin: str = "<gps>", ignore: Collection[str] = ()
) -> GpsConfig:
    """The :class:`GpsConfig` of a ``[gps]`` table (see the module docstring)."""
    t = _Table(table, "gps", origin, ignore)
    d = GpsConfig()
    cfg = GpsConfig(
        rate_hz=t.number("rate_hz", d.rate_hz, strict_low=True, high=100.0),
        noise_horizontal_m=t.number("noise_m", d.noise_horizontal_m, high=50.0),
        noise_vertical_m=t.number("noise_vertical_m", d.noise_vertical_m, high=50.0),
        bias_std_m=t.number("bias_m", d.bias_std_m, high=50.0),
        bias_tau_s=t.number("bias_tau_s", d.bias_tau_s, strict_low=True),
        velocity_noise_ms=t.number("velocity_noise_ms", d.velocity_noise_ms, high=10.0),
        dropout_rate_hz=t.number("dropout_rate_hz", d.dropout_rate_hz, high=10.0),
        dropout_duration_s=t.number(
            "dropout_duration_s", d.dropout_duration_s, strict_low=True, high=3600.0
        ),
        glitch_rate_hz=t.number("glitch_rate_hz", d.glitch_rate_hz, high=1.0),
        glitch_m=t.number("glitch_m", d.glitch_m, strict_low=True, high=1000.0),
        glitch_duration_s=t.number(
            "glitch_duration_s", d.glitch_duration_s, strict_low=True, high=600.0
        ),
    )
    t.finish()
    return cfg


def parse_baro(
    table: Mapping[str, Any], origin: str = "<baro>", ignore: Collection[str] = ()
) -> BaroConfig:
    """The :class:`BaroConfig` of a ``[baro]`` table (see the module docstring)."""
    t = _Table(table, "baro", origin, ignore)
    d = BaroConfig()
    options = tuple(h.value for h in HeightSource)
    cfg = BaroConfig(
        height=HeightSource(t.choice("height", d.height.value, options)),
        rate_hz=t.number("rate_hz", d.rate_hz, strict_low=True, high=1000.0),
        noise_m=t.number("noise_m", d.noise_m, high=50.0),
        drift_std_m=t.number("drift_m", d.drift_std_m, high=100.0),
        drift_tau_s=t.number("drift_tau_s", d.drift_tau_s, strict_low=True),
    )
    t.finish()
    return cfg


def parse_battery(
    table: Mapping[str, Any], origin: str = "<battery>", ignore: Collection[str] = ()
) -> BatteryConfig:
    """The :class:`BatteryConfig` of a ``[battery]`` table (see the module docstring)."""
    t = _Table(table, "battery", origin, ignore)
    d = BatteryConfig()
    full = t.number("cell_full_v", d.cell_full_v, strict_low=True, high=10.0)
    empty = t.number("cell_empty_v", d.cell_empty_v, strict_low=True, high=10.0)
    if empty >= full:
        raise t.fail("cell_empty_v", f"must be below cell_full_v ({full:g}), got {empty:g}")
    cfg = BatteryConfig(
        capacity_wh=t.number("capacity_wh", d.capacity_wh, strict_low=True, high=1e5),
        hover_power_w=t.number("hover_power_w", d.hover_power_w, strict_low=True, high=1e6),
        speed_power_w_per_ms2=t.number("speed_power_w_per_ms2", d.speed_power_w_per_ms2, high=1e4),
        avionics_power_w=t.number("avionics_power_w", d.avionics_power_w, high=1e4),
        cells=t.integer("cells", d.cells, low=1, high=24),
        cell_full_v=full,
        cell_empty_v=empty,
    )
    t.finish()
    return cfg


def parse_air(
    doc: Mapping[str, Any],
    origin: str = "<air>",
    ignore: Mapping[str, Collection[str]] | None = None,
) -> AirConfig:
    """The :class:`AirConfig` of a parsed TOML document's ``[wind]``, ``[gps]``,
    ``[baro]`` and ``[battery]`` tables (absent tables: defaults; other tables are not
    looked at).

    ``ignore`` maps a table name to keys the caller reads itself.
    """
    skip = ignore or {}
    gps = parse_gps(doc.get("gps", {}), origin, skip.get("gps", ()))
    baro = parse_baro(doc.get("baro", {}), origin, skip.get("baro", ()))
    return AirConfig(
        parse_wind(doc.get("wind", {}), origin, skip.get("wind", ())),
        replace(gps, baro=baro),
        parse_battery(doc.get("battery", {}), origin, skip.get("battery", ())),
    )


def load_air(path: str | Path) -> AirConfig:
    """:func:`parse_air` of a TOML file, e.g. a scenario (its other tables are ignored)."""
    p = Path(path)
    try:
        text = p.read_bytes().decode("utf-8")
        check_nesting(text, "toml", str(p), ScenarioError)
        doc = tomllib.loads(text)
    except OSError as exc:
        raise ScenarioError(f"{p}: cannot read ({exc.strerror})") from None
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise ScenarioError(f"{p}: not valid TOML ({exc})") from None
    return parse_air(doc, str(p), ignore={"battery": MISSION_BATTERY_KEYS})
