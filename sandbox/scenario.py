"""Scenario files: one TOML per case in worlds/, loaded into frozen dataclasses.

This is the only module that reads raw configuration. `load_scenario(name_or_path)` returns a
`Scenario` or raises `ScenarioError` with a message that names the file, the key and the fix;
nothing is half-loaded.
"""

from __future__ import annotations

import dataclasses
import math
import tomllib
import xml.etree.ElementTree as ET
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from sandbox.geometry import Footprint, footprints_at, spans_altitude, z_extent_m
from sandbox.model.heat import POIGains
from sandbox.options import did_you_mean
from sandbox.params import InvalidParameter, Params, paper
from sandbox.params import keys as param_keys
from sandbox.params import override as params_override
from sandbox.resources import worlds_dir
from sandbox.sim import disturbances as dist
from sandbox.sim.disturbances import DisturbanceSettings

#: Folder holding the URDFs and the scenario TOML files: the clone's worlds/ or the installed
#: package's sandbox/worlds/ (sandbox/resources.py).
WORLDS_DIR = worlds_dir()


class ScenarioError(ValueError):
    """A scenario file is malformed; the message names the file, the key and the fix."""


@dataclass(frozen=True)
class POI:
    """One point of interest: position on the map and the gains of equations (6)-(7)."""

    name: str
    xy_m: tuple[float, float]
    k_inc: float = 1.0
    k_dec: float = 3.0
    k_sigma: float = 1.0
    l_max_m: float = 10.0
    xi0: float = 0.0  # initial heat


@dataclass(frozen=True)
class Box:
    """A collision box as the loader reads it from a URDF: centre and size in m, yaw about z in
    rad, in world coordinates. Its planar geometry is `sandbox.geometry.Footprint` (open set:
    the boundary is outside; growth by a margin has square corners)."""

    center_m: tuple[float, float, float]
    size_m: tuple[float, float, float]
    yaw_rad: float = 0.0

    def footprint(self) -> Footprint:
        """The box's planar footprint (a rotated rectangle)."""
        return Footprint.of_box(self)

    def z_extent_m(self) -> tuple[float, float]:
        """(bottom, top) of the box, m."""
        return z_extent_m(self)

    def corners_xy(self) -> np.ndarray:
        """The four planar corners (4, 2) of the box in the world frame."""
        return self.footprint().corners()

    def contains_xy(self, xy, margin_m: float = 0.0) -> bool:
        """True when planar point xy lies strictly inside the footprint grown by margin_m."""
        return bool(self.footprint().contains(np.asarray(xy, dtype=float)[:2], margin_m))


@dataclass(frozen=True)
class Obstacle:
    """A static URDF placed in the world; `boxes` are its collision boxes in world coordinates."""

    urdf: Path
    position_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    yaw_rad: float = 0.0
    boxes: tuple[Box, ...] = ()


@dataclass(frozen=True)
class Scenario:
    """Everything one run needs: the map, the POIs, the start, the world and the settings."""

    name: str
    description: str
    source: Path  # the TOML file it came from
    map_size_m: tuple[float, float]
    pois: tuple[POI, ...]
    start_xyz_m: tuple[float, float, float]
    start_yaw_rad: float
    floor_urdf: Path | None
    obstacles: tuple[Obstacle, ...]
    params: Params  # the preset with the scenario's [params] overrides and map bounds applied
    duration_s: float = 120.0
    # The [controller] table: "name" (the controller a run uses unless told otherwise, default
    # "baseline") and one free-form settings dict per controller name, e.g. controller["nmpc"].
    controller: dict[str, Any] = field(default_factory=dict)
    # What the world check (`check_world`) found worth saying without refusing the world: a POI
    # no path reaches, a passage narrower than the comfortable clearance, a start or POI closer
    # to an obstacle than bounds.d_min_m. One line each, key path first; the CLI prints them.
    warnings: tuple[str, ...] = ()
    # The [disturbances] table (sandbox/sim/disturbances.py): wind, model mismatch, actuators,
    # estimation noise, latency; all off by default. Only the plant sees them.
    disturbances: DisturbanceSettings = field(default_factory=DisturbanceSettings)

    def footprints(self, altitude_m: float | None = None, band_m: float | None = None) -> list[Footprint]:
        """Footprints of the obstacle boxes that span altitude_m +- band_m (defaults: the start
        altitude, the drone's collision radius), as `sandbox.geometry.Footprint`."""
        z = self.start_xyz_m[2] if altitude_m is None else altitude_m
        band = collision_radius_m(self.params) if band_m is None else band_m
        return footprints_at((box for obstacle in self.obstacles for box in obstacle.boxes), z, band)

    def poi_gains(self) -> POIGains:
        """The POIs as arrays, the form the heat law broadcasts over."""
        return POIGains(
            xy_m=np.array([p.xy_m for p in self.pois], dtype=float).reshape(-1, 2),
            k_inc=np.array([p.k_inc for p in self.pois], dtype=float),
            k_dec=np.array([p.k_dec for p in self.pois], dtype=float),
            k_sigma=np.array([p.k_sigma for p in self.pois], dtype=float),
            l_max_m=np.array([p.l_max_m for p in self.pois], dtype=float),
        )

    def poi_waypoints_m(self) -> np.ndarray:
        """The POIs as 3-D waypoints (N, 3) at the start altitude, in file order."""
        z = self.start_xyz_m[2]
        return np.array([[p.xy_m[0], p.xy_m[1], z] for p in self.pois], dtype=float).reshape(-1, 3)

    def xi0(self) -> np.ndarray:
        """The POIs' initial heats (N,), in file order."""
        return np.array([p.xi0 for p in self.pois], dtype=float)


# ---------------------------------------------------------------------------------------------
# The loader. Format reference: worlds/README.md.
#
# Each section has one small builder. Builders raise `_Invalid(path, problem)` for the first
# problem they meet; `load_scenario` adds the file name and re-raises it as ScenarioError, so
# nothing is returned half-built.
# ---------------------------------------------------------------------------------------------

TOP_KEYS = (
    "name",
    "description",
    "duration_s",
    "map",
    "start",
    "pois",
    "defaults",
    "obstacles",
    "params",
    "controller",
    "disturbances",
)
MAP_KEYS = ("size_m", "floor")
START_KEYS = ("xyz_m", "yaw_rad")
OBSTACLE_KEYS = ("urdf", "position_m", "yaw_rad")
POI_GAIN_KEYS = ("k_inc", "k_dec", "k_sigma", "l_max_m", "xi0")
POI_KEYS = ("name", "xy_m", *POI_GAIN_KEYS)
#: Gains a POI gets when neither it nor [defaults.poi] sets them: the POI dataclass defaults.
POI_DEFAULT_GAINS = {f.name: f.default for f in dataclasses.fields(POI) if f.name in POI_GAIN_KEYS}
DEFAULT_CONTROLLER = "baseline"

Kind = Callable[[Any, str], Any]  # (raw TOML value, dotted path) -> checked value


class _Invalid(Exception):
    """One problem at one dotted key path; the loader turns it into a ScenarioError."""

    def __init__(self, path: str, problem: str):
        super().__init__(f"{path}: {problem}" if path else problem)


# --- public API ------------------------------------------------------------------------------


def load_scenario(name_or_path: str | Path, overrides: dict[str, Any] | None = None) -> Scenario:
    """Load a scenario by bare name ("wall" -> WORLDS_DIR/wall.toml) or by path to a TOML file.

    Parameters
    ----------
    name_or_path : str or Path
        A scenario's bare name (one of `list_scenarios()`) or a path to a TOML file
        (worlds/README.md has the format).
    overrides : dict, optional
        'section.field' parameter changes (the CLI's --set), e.g. ``{"heat.rate_factor": 0.05}``,
        applied after the file's [params].

    Returns
    -------
    Scenario
        The frozen scenario, with the world check's warnings in ``scenario.warnings``.

    Raises
    ------
    ScenarioError
        Naming the file, the key and the fix: an unknown name, a malformed file, a bad
        override, a start or POI the drone cannot occupy.
    """
    source = _resolve(name_or_path)
    raw = _read_toml(source)
    try:
        scenario = _build(raw, source, dict(overrides or {}))
        return dataclasses.replace(scenario, warnings=_check_world(scenario))
    except _Invalid as err:
        raise ScenarioError(f"{source}: {err}") from None


def check_world(scenario: Scenario) -> tuple[str, ...]:
    """The world check `load_scenario` runs, for a Scenario built in code (a generated world, a
    `dataclasses.replace` of a loaded one): raises ScenarioError for a start or POI the drone
    cannot occupy, returns the warnings (see "World check" in worlds/README.md)."""
    try:
        return _check_world(scenario)
    except _Invalid as err:
        raise ScenarioError(f"{scenario.source}: {err}") from None


def list_scenarios() -> list[tuple[str, str]]:
    """(name, one-line description) of every scenario TOML in WORLDS_DIR, sorted by name."""
    found = []
    for path in sorted(WORLDS_DIR.glob("*.toml")):
        description = _read_toml(path).get("description", "")
        found.append((path.stem, description if isinstance(description, str) else ""))
    return found


def farthest_corner_m(xy_m: tuple[float, float], map_size_m: tuple[float, float]) -> float:
    """Distance from xy_m to the farthest map corner: l_max_m = "auto" (docs/paper.md#d13-l_max).

    Parameters
    ----------
    xy_m : (float, float)
        The POI's planar position, m.
    map_size_m : (float, float)
        The map's size (Nx, Ny), m; its corners are (0, 0), (Nx, 0), (0, Ny), (Nx, Ny).

    Returns
    -------
    float
        The largest of the four corner distances, m.
    """
    corners = [(cx, cy) for cx in (0.0, map_size_m[0]) for cy in (0.0, map_size_m[1])]
    return max(math.hypot(cx - xy_m[0], cy - xy_m[1]) for cx, cy in corners)


# --- files -----------------------------------------------------------------------------------


def _resolve(name_or_path: str | Path) -> Path:
    text = str(name_or_path)
    is_path = isinstance(name_or_path, Path) or text.endswith(".toml") or "/" in text or "\\" in text
    if is_path:
        path = Path(name_or_path).expanduser().resolve()
        if path.is_dir():
            raise ScenarioError(f"{path}: is a folder; give a scenario .toml file (or a name from `recon list`)")
        if not path.is_file():
            raise ScenarioError(f"{path}: scenario file not found")
        return path
    path = WORLDS_DIR / f"{text}.toml"
    if not path.is_file():
        names = sorted(p.stem for p in WORLDS_DIR.glob("*.toml"))
        raise ScenarioError(
            f"unknown scenario '{text}' (no file {path}){_did_you_mean(text, names)}; "
            f"available: {', '.join(names) or 'none'}; or pass a path to a .toml file"
        )
    return path


def _read_toml(path: Path) -> dict[str, Any]:
    try:
        with path.open("rb") as f:
            return tomllib.load(f)
    except tomllib.TOMLDecodeError as err:
        raise ScenarioError(f"{path}: TOML syntax error: {err}") from None
    except UnicodeDecodeError as err:  # a binary file: TOML is UTF-8 text
        raise ScenarioError(
            f"{path}: not a TOML text file (byte 0x{err.object[err.start]:02x} at offset {err.start} is not UTF-8)"
        ) from None
    except OSError as err:
        raise ScenarioError(f"{path}: cannot read the file: {err.strerror}") from None


# --- value kinds -----------------------------------------------------------------------------


def _describe(value: Any) -> str:
    if isinstance(value, bool):
        return f"boolean {str(value).lower()}"
    if isinstance(value, str):
        return f"string {value!r}"
    if isinstance(value, (int, float)):
        return f"{'integer' if isinstance(value, int) else 'number'} {value}"
    if isinstance(value, list):
        return f"an array of {len(value)}"
    if isinstance(value, dict):
        return "a table"
    return f"{type(value).__name__} {value}"


def _did_you_mean(word: str, options) -> str:
    return did_you_mean(word, options)


def _number(value: Any, path: str) -> float:
    """A finite int or float; a TOML boolean is not a number."""
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise _Invalid(path, f"expected a number, got {_describe(value)}")
    if not math.isfinite(value):
        raise _Invalid(path, f"must be a finite number, got {value}")
    return float(value)


def _positive(value: Any, path: str) -> float:
    number = _number(value, path)
    if number <= 0:
        raise _Invalid(path, f"must be positive, got {number:g}")
    return number


#: The world check covers the map with GRID_CELL_M cells: its time and memory grow with the
#: area (docs/cli.md has the figures; a 1e5 m side asked for 931 GiB).
MAX_MAP_SIDE_M = 200.0


def _map_side(value: Any, path: str) -> float:
    side = _positive(value, path)
    if side > MAX_MAP_SIDE_M:
        raise _Invalid(
            path,
            f"must be at most {MAX_MAP_SIDE_M:g} m, got {side:g} (the world check covers the map with "
            f"{GRID_CELL_M:g} m cells)",
        )
    return side


def _string(value: Any, path: str) -> str:
    if not isinstance(value, str):
        raise _Invalid(path, f"expected a string, got {_describe(value)}")
    return value


def _name(value: Any, path: str) -> str:
    text = _string(value, path)
    if not text.strip():
        raise _Invalid(path, "must not be empty")
    return text


def _controller_name(value: Any, path: str) -> str:
    """[controller] name: a registered controller (sandbox/control/registry.py, with its safe- and
    comp- prefixes) or a user's module:Class / path.py:Class."""
    text = _name(value, path)
    from sandbox.control.registry import is_registered, unknown_controller

    if ":" not in text and not is_registered(text):
        raise _Invalid(path, unknown_controller(text, own=True))
    return text


def _one_line(value: Any, path: str) -> str:
    text = _string(value, path)
    if "\n" in text.strip():
        raise _Invalid(path, "must be a single line")
    return text.strip()


def _vector(n: int, hint: str, item: Kind = _number) -> Kind:
    """An array of exactly n items, e.g. _vector(2, "[x, y]")."""

    def check(value: Any, path: str) -> tuple:
        if not isinstance(value, list) or len(value) != n:
            raise _Invalid(path, f"expected an array of {n} numbers {hint}, got {_describe(value)}")
        return tuple(item(v, f"{path}[{i}]") for i, v in enumerate(value))

    return check


def _l_max(value: Any, path: str) -> float | str:
    if value == "auto":
        return "auto"
    if isinstance(value, str):
        raise _Invalid(path, f'expected a positive number or "auto", got {_describe(value)}')
    return _positive(value, path)


def _heat_in(lo: float, hi: float) -> Kind:
    def check(value: Any, path: str) -> float:
        number = _number(value, path)
        if not lo <= number <= hi:
            raise _Invalid(path, f"must lie in [{lo:g}, {hi:g}] (0 to heat.xi_max), got {number:g}")
        return number

    return check


# --- tables ----------------------------------------------------------------------------------


@dataclass(frozen=True)
class _Table:
    """A TOML table with its dotted path ("pois[2]") and its label for messages ("[[pois]]")."""

    data: dict[str, Any]
    path: str
    label: str

    def key_path(self, key: str) -> str:
        return f"{self.path}.{key}" if self.path else key

    def missing(self, key: str, what: str) -> _Invalid:
        """The error for a required key that is absent, spotting it misplaced in a sub-table."""
        hosts = [name for name, value in self.data.items() if isinstance(value, dict) and key in value]
        hint = (
            f"; found '{key}' inside [{self.key_path(hosts[0])}]: move it above the first [table] header"
            if hosts
            else ""
        )
        return _Invalid(self.key_path(key), f"missing required {what}{hint}")

    def require(self, key: str, kind: Kind) -> Any:
        if key not in self.data:
            raise self.missing(key, f"key '{key}' in {self.label}")
        return kind(self.data[key], self.key_path(key))

    def get(self, key: str, kind: Kind, default: Any) -> Any:
        return kind(self.data[key], self.key_path(key)) if key in self.data else default

    def only(self, allowed) -> None:
        """Reject keys outside `allowed`, suggesting the closest allowed one."""
        for key in self.data:
            if key in allowed:
                continue
            hint = _did_you_mean(key, allowed) or f" (allowed: {', '.join(allowed)})"
            if self.path and key in TOP_KEYS and key != "name":  # "name" is also a POI key
                hint += "; top-level keys must come before the first [table] header"
            raise _Invalid(self.key_path(key), f"unknown key '{key}' in {self.label}{hint}")

    def table(self, key: str, required: bool = False) -> _Table:
        path, label = self.key_path(key), f"[{self.key_path(key)}]"
        if key not in self.data:
            if required:
                raise self.missing(key, f"table {label}")
            return _Table({}, path, label)
        if not isinstance(self.data[key], dict):
            raise _Invalid(path, f"expected a table {label}, got {_describe(self.data[key])}")
        return _Table(self.data[key], path, label)

    def tables(self, key: str, required: bool = False) -> list[_Table]:
        """An array of tables [[key]] (absent: empty unless required)."""
        path, label = self.key_path(key), f"[[{self.key_path(key)}]]"
        if key not in self.data:
            if required:
                raise self.missing(key, f"{label} entries")
            return []
        value = self.data[key]
        if not isinstance(value, list) or not all(isinstance(v, dict) for v in value):
            raise _Invalid(path, f"expected an array of tables {label}, got {_describe(value)}")
        return [_Table(v, f"{path}[{i}]", label) for i, v in enumerate(value)]


# --- sections --------------------------------------------------------------------------------


def _build(raw: dict[str, Any], source: Path, overrides: dict[str, Any]) -> Scenario:
    top = _Table(raw, "", "the top level")
    top.only(TOP_KEYS)
    folder = source.parent
    size, floor = _map(top, folder)
    prefix = f"{DISTURBANCES}."
    disturbance_overrides = {k[len(prefix) :]: v for k, v in overrides.items() if k.startswith(prefix)}
    overrides = {k: v for k, v in overrides.items() if not k.startswith(prefix)}
    controller_overrides = {k: v for k, v in overrides.items() if k.startswith(f"{CONTROLLER}.")}
    overrides = {k: v for k, v in overrides.items() if k not in controller_overrides}
    params = _params(top, size, overrides)
    disturbances = _disturbances(top, disturbance_overrides)
    pois = _pois(top, size, params)
    obstacles = _obstacles(top, folder)
    start_xyz, start_yaw = _start(top, size, params)
    controller = _controller(top, controller_overrides)
    return Scenario(
        name=top.get("name", _name, source.stem),
        description=top.get("description", _one_line, ""),
        source=source,
        map_size_m=size,
        pois=pois,
        start_xyz_m=start_xyz,
        start_yaw_rad=start_yaw,
        floor_urdf=floor,
        obstacles=obstacles,
        params=params,
        duration_s=top.get("duration_s", _positive, 120.0),
        controller=controller,
        disturbances=disturbances,
    )


DISTURBANCES = "disturbances"


def _disturbances(top: _Table, overrides: dict[str, Any]) -> DisturbanceSettings:
    """[disturbances.<kind>] tables (kinds of sandbox.sim.disturbances), then the caller's
    'disturbances.<kind>.<field>' overrides; every key and value checked, unknown ones refused
    with the closest known one."""
    section = top.table(DISTURBANCES)
    section.only(dist.KINDS)
    entries: dict[str, tuple[Any, str]] = {}
    for kind in dist.KINDS:
        table = section.table(kind)
        table.only(tuple(k.partition(".")[2] for k in dist.keys() if k.startswith(f"{kind}.")))
        entries.update({f"{kind}.{name}": (value, table.key_path(name)) for name, value in table.data.items()})
    valid = dist.keys()
    for key, value in overrides.items():
        where = f"override '{DISTURBANCES}.{key}'"
        if key not in valid:
            kind = key.partition(".")[0]
            same = [f"{DISTURBANCES}.{k}" for k in valid if k.startswith(f"{kind}.")]
            listing = f"keys of '{kind}': {', '.join(same)}" if same else f"kinds: {', '.join(dist.KINDS)}"
            full = [f"{DISTURBANCES}.{k}" for k in valid]
            raise _Invalid(
                where,
                f"unknown disturbance '{DISTURBANCES}.{key}'{_did_you_mean(f'{DISTURBANCES}.{key}', full)}; {listing}",
            )
        entries[key] = (value, where)
    settings = DisturbanceSettings()
    for key, (value, where) in entries.items():  # one at a time, so a message names its key path
        try:
            settings = dist.override(settings, {key: value})
        except (TypeError, ValueError) as err:
            raise _Invalid(where, str(err)) from None
    return settings


def _map(top: _Table, folder: Path) -> tuple[tuple[float, float], Path | None]:
    section = top.table("map", required=True)
    section.only(MAP_KEYS)
    size = section.require("size_m", _vector(2, "[size_x, size_y]", _map_side))
    floor = _urdf_file(section, "floor", folder) if "floor" in section.data else None
    return size, floor


def _params(top: _Table, size: tuple[float, float], overrides: dict[str, Any]) -> Params:
    """The paper preset, then the map's x/y bounds, then [params], then the caller's overrides."""
    base = paper()
    changes: dict[str, Any] = {"bounds.x_m": (0.0, size[0]), "bounds.y_m": (0.0, size[1])}
    from_file = _param_entries(top.table("params"))
    from_caller = {key: (value, f"override '{key}'") for key, value in overrides.items()}
    for entries in (from_file, from_caller):
        for key, (value, where) in entries.items():
            _check_param(base, key, value, where)
            changes[key] = value
    try:
        return params_override(base, changes)
    except (TypeError, ValueError) as err:
        raise _Invalid("params" + (" with overrides" if overrides else ""), str(err)) from None


def _param_entries(section: _Table) -> dict[str, tuple[Any, str]]:
    """Flatten [params]: nested tables ([params.heat] rate_factor = ...) and dotted string keys
    ("heat.rate_factor" = ...) both give 'heat.rate_factor' -> (value, path for messages)."""
    entries: dict[str, tuple[Any, str]] = {}
    for key, value in section.data.items():
        if isinstance(value, dict):
            items = [(f"{key}.{name}", v) for name, v in value.items()]
        elif "." in key:
            items = [(key, value)]
        else:
            raise _Invalid(
                section.key_path(key),
                "expected a section table such as [params.heat] "
                'or a quoted dotted key such as "heat.rate_factor" = 0.05',
            )
        for full, v in items:
            if full in entries:
                raise _Invalid(f"params.{full}", "set twice in [params]")
            entries[full] = (v, f"params.{full}")
    return entries


def _check_param(base: Params, key: Any, value: Any, where: str) -> None:
    """Key known and value of the right type; bounds across keys are checked once all apply."""
    valid = param_keys(base)
    if key not in valid:
        section = str(key).partition(".")[0]
        same = [k for k in valid if k.startswith(f"{section}.")]
        listing = (
            f"keys of '{section}': {', '.join(same)}"
            if same
            else f"sections: {', '.join(dict.fromkeys(k.partition('.')[0] for k in valid))}"
        )
        raise _Invalid(where, f"unknown parameter '{key}'{_did_you_mean(str(key), valid)}; {listing}")
    try:
        params_override(base, {key: value})
    except (TypeError, InvalidParameter) as err:  # this value alone is wrong (type, NaN, fraction)
        raise _Invalid(where, str(err)) from None
    except ValueError:
        pass  # may hold once the other changes apply (sigma_min vs sigma_max): checked after


def _pois(top: _Table, size: tuple[float, float], params: Params) -> tuple[POI, ...]:
    kinds = {
        "k_inc": _positive,
        "k_dec": _positive,
        "k_sigma": _positive,
        "l_max_m": _l_max,
        "xi0": _heat_in(0.0, params.heat.xi_max),
    }
    defaults = top.table("defaults")
    defaults.only(("poi",))
    shared_table = defaults.table("poi")
    shared_table.only(POI_GAIN_KEYS)
    shared = _gains(shared_table, kinds)
    entries = top.tables("pois", required=True)
    if not entries:
        raise _Invalid("pois", "needs at least one [[pois]] entry")
    pois = tuple(_poi(entry, {**POI_DEFAULT_GAINS, **shared}, kinds, size) for entry in entries)
    _check_unique_names(pois)
    return pois


def _gains(section: _Table, kinds: dict[str, Kind]) -> dict[str, Any]:
    """The gains a table sets (only those it sets)."""
    return {key: section.get(key, kind, None) for key, kind in kinds.items() if key in section.data}


def _poi(entry: _Table, inherited: dict[str, Any], kinds: dict[str, Kind], size: tuple[float, float]) -> POI:
    entry.only(POI_KEYS)
    name = entry.require("name", _name)
    xy = entry.require("xy_m", _vector(2, "[x, y]"))
    _check_on_map(xy, size, entry.key_path("xy_m"), f"POI '{name}'")
    gains = {**inherited, **_gains(entry, kinds)}
    if gains["l_max_m"] == "auto":
        gains["l_max_m"] = farthest_corner_m(xy, size)
    return POI(name=name, xy_m=xy, **gains)


def _check_unique_names(pois: tuple[POI, ...]) -> None:
    first: dict[str, int] = {}
    for i, poi in enumerate(pois):
        if poi.name in first:
            raise _Invalid(
                f"pois[{i}].name",
                f"duplicate POI name '{poi.name}' (also pois[{first[poi.name]}]); names must be unique",
            )
        first[poi.name] = i


def _check_on_map(xy: tuple[float, ...], size: tuple[float, float], path: str, what: str) -> None:
    if not (0.0 <= xy[0] <= size[0] and 0.0 <= xy[1] <= size[1]):
        raise _Invalid(
            path,
            f"{what} at ({xy[0]:g}, {xy[1]:g}) lies outside the map "
            f"[0, {size[0]:g}] x [0, {size[1]:g}] m; move it inside or enlarge map.size_m",
        )


def _obstacles(top: _Table, folder: Path) -> tuple[Obstacle, ...]:
    return tuple(_obstacle(entry, folder) for entry in top.tables("obstacles"))


def _obstacle(entry: _Table, folder: Path) -> Obstacle:
    entry.only(OBSTACLE_KEYS)
    urdf = _urdf_file(entry, "urdf", folder)
    position = entry.get("position_m", _vector(3, "[x, y, z]"), (0.0, 0.0, 0.0))
    yaw = entry.get("yaw_rad", _number, 0.0)
    placement = (*position, yaw)
    boxes = []
    for xyz, box_yaw, size in _urdf_boxes(urdf, entry.key_path("urdf")):
        world = _compose(placement, xyz, box_yaw)
        boxes.append(Box(center_m=world[:3], size_m=size, yaw_rad=math.remainder(world[3], 2 * math.pi)))
    return Obstacle(urdf=urdf, position_m=position, yaw_rad=yaw, boxes=tuple(boxes))


def _start(top: _Table, size: tuple[float, float], params: Params) -> tuple[tuple[float, float, float], float]:
    section = top.table("start", required=True)
    section.only(START_KEYS)
    xyz = section.require("xyz_m", _vector(3, "[x, y, z]"))
    yaw = section.get("yaw_rad", _number, 0.0)
    path = section.key_path("xyz_m")
    _check_on_map(xyz, size, path, "the start")
    b = params.bounds
    for axis, value, (lo, hi) in zip("xyz", xyz, (b.x_m, b.y_m, b.z_m), strict=True):
        if not lo <= value <= hi:
            raise _Invalid(path, f"start {axis} = {value:g} m is outside bounds.{axis}_m [{lo:g}, {hi:g}]")
    if abs(yaw) > b.psi_rad:
        raise _Invalid(section.key_path("yaw_rad"), f"must lie in [-{b.psi_rad:g}, {b.psi_rad:g}] (bounds.psi_rad)")
    return xyz, yaw


CONTROLLER = "controller"


def _controller(top: _Table, overrides: dict[str, Any] | None = None) -> dict[str, Any]:
    """[controller] name = "..." plus free-form settings tables [controller.<name>], kept as dicts
    (each controller checks its own settings when it is built), then the caller's overrides:
    'controller.name' and 'controller.<name>.<field>[.<field>...]' (the CLI's --set), so that
    `recon run` and `recon reproduce` reach a controller's settings as a scenario file does."""
    section = top.table(CONTROLLER)
    controller: dict[str, Any] = {"name": section.get("name", _controller_name, DEFAULT_CONTROLLER)}
    for key, value in section.data.items():
        if key == "name":
            continue
        if not isinstance(value, dict):
            raise _Invalid(
                section.key_path(key),
                f"expected a settings table [controller.{key}], got "
                f"{_describe(value)}; the only plain key in [controller] is 'name'",
            )
        controller[key] = value
    for key, value in (overrides or {}).items():
        where = f"override '{key}'"
        path = key.split(".")[1:]
        if path == ["name"]:
            controller["name"] = _controller_name(value, where)
            continue
        if len(path) < 2 or not all(path):
            raise _Invalid(
                where,
                "a controller override is 'controller.name=NAME' or 'controller.<name>.<field>=VALUE' "
                '(e.g. controller.safe-nmpc.cost_to_go="geodesic")',
            )
        table = controller
        for part in path[:-1]:
            inner = table.get(part, {})
            if not isinstance(inner, dict):
                raise _Invalid(where, f"'{part}' is a value, not a settings table, in the scenario's [controller]")
            table[part] = dict(inner)  # a copy: the file's tables (shared by other loads) stay as read
            table = table[part]
        table[path[-1]] = value
    return controller


# --- the world check -------------------------------------------------------------------------
#
# Run on the built Scenario, so it sees the final params. The drone is a disk of the collision
# radius r = drone.arm_m + drone.rotor_radius_m in the plane of the start altitude; the boxes
# that matter are those spanning that altitude +- r (sandbox.geometry.spans_altitude). Refused:
# a start or a POI closer than r to a box (the drone cannot be there). Warned: a start or POI
# closer than bounds.d_min_m (the ray bound is broken there), a POI no path reaches (on a grid of
# GRID_CELL_M cells keeping r), and a POI reached only through a passage narrower than twice the
# comfortable clearance (max(r, d_min) + TRACKING_MARGIN_M). The paper's `wall` world has two
# POIs behind its wall on purpose, so unreachable is a warning, not a refusal.

#: Allowance for tracking error on top of the larger of the collision radius and bounds.d_min_m
#: (the baselines' inflation 0.5 m is 0.40 m + this).
TRACKING_MARGIN_M = 0.1
#: Cell side of the reachability grid, m (sandbox.planning).
GRID_CELL_M = 0.1


def collision_radius_m(params: Params) -> float:
    """The drone's planar collision radius, m: centre to rotor tip (drone.arm_m + drone.rotor_radius_m)."""
    return params.drone.arm_m + params.drone.rotor_radius_m


def comfortable_clearance_m(params: Params) -> float:
    """The clearance a path should keep, m: max(collision radius, bounds.d_min_m) + TRACKING_MARGIN_M."""
    return max(collision_radius_m(params), params.bounds.d_min_m) + TRACKING_MARGIN_M


def _labelled_footprints(scenario: Scenario) -> list[tuple[str, Footprint]]:
    """("obstacles[i] (file.urdf)", footprint) of every box spanning the start altitude +- r."""
    z, r = scenario.start_xyz_m[2], collision_radius_m(scenario.params)
    return [
        (f"obstacles[{i}] ({obstacle.urdf.name})", box.footprint())
        for i, obstacle in enumerate(scenario.obstacles)
        for box in obstacle.boxes
        if spans_altitude(box, z, r)
    ]


def _check_world(scenario: Scenario) -> tuple[str, ...]:
    params = scenario.params
    r, d_min = collision_radius_m(params), params.bounds.d_min_m
    labelled = _labelled_footprints(scenario)
    start = np.asarray(scenario.start_xyz_m[:2], dtype=float)
    warnings: list[str] = []

    def nearest(xy) -> tuple[float, str]:
        """(signed distance to the nearest box, m: negative inside it; its label)."""
        if not labelled:
            return math.inf, ""
        d = [float(fp.signed_distance(xy)) for _, fp in labelled]
        k = int(np.argmin(d))
        return d[k], labelled[k][0]

    def where(d: float) -> str:
        return f"{-d:.3f} m inside the box" if d < 0 else f"{d:.3f} m from the box"

    d, which = nearest(start)
    path = "start.xyz_m"
    if d < r:
        raise _Invalid(
            path,
            f"the start ({start[0]:g}, {start[1]:g}) is inside {which} grown by the drone's "
            f"collision radius {r:.3f} m (drone.arm_m + drone.rotor_radius_m): its centre is "
            f"{where(d)}; move the start at least {r - d:.3f} m further from it",
        )
    if d < d_min:
        warnings.append(
            f"{path}: the start is {d:.3f} m from {which}, closer than bounds.d_min_m = {d_min:g} m: "
            "the distance bound is broken at t = 0; move the start further from it"
        )
    for k, poi in enumerate(scenario.pois):
        d, which = nearest(poi.xy_m)
        path = f"pois[{k}].xy_m"
        if d < r:
            at = "inside" if d <= 0.0 else f"{d:.3f} m from"
            raise _Invalid(
                path,
                f"POI '{poi.name}' at ({poi.xy_m[0]:g}, {poi.xy_m[1]:g}) is {at} {which}"
                + (f" ({-d:.3f} m deep)" if d < 0 else "")
                + ", "
                f"closer than the drone's collision radius {r:.3f} m (drone.arm_m + drone.rotor_radius_m), "
                f"so the drone cannot reach it; move the POI at least {r - d:.3f} m further out, "
                "or move the obstacle",
            )
        if d < d_min:
            warnings.append(
                f"{path}: POI '{poi.name}' is {d:.3f} m from {which}, closer than bounds.d_min_m = "
                f"{d_min:g} m: the drone's centre cannot get onto it"
            )
    warnings += _off_the_map(scenario)
    warnings += _reachability(scenario, labelled)
    return tuple(warnings)


def _off_the_map(scenario: Scenario) -> list[str]:
    """Warnings for the obstacles none of whose boxes meets the map: a user's misplaced position
    (centimetres for metres, a sign) leaves the world without the obstacle they meant."""
    w, h = scenario.map_size_m
    board = Footprint((w / 2, h / 2), (w / 2, h / 2))
    edges = [(a, b) for a, b in zip(board.corners(), np.roll(board.corners(), -1, axis=0), strict=True)]

    def meets(fp: Footprint) -> bool:
        return bool(
            np.any(board.distance(fp.corners()) == 0.0)
            or np.any(fp.contains(board.corners()))
            or any(bool(fp.crosses(a, b)) for a, b in edges)
        )

    out = []
    for i, obstacle in enumerate(scenario.obstacles):
        if obstacle.boxes and not any(meets(box.footprint()) for box in obstacle.boxes):
            x, y = obstacle.position_m[:2]
            out.append(
                f"obstacles[{i}].position_m: obstacles[{i}] ({obstacle.urdf.name}) placed at ({x:g}, {y:g}) "
                f"lies wholly outside the map [0, {w:g}] x [0, {h:g}] m, so it plays no part in the run; "
                "check its position_m (metres, in the map's frame)"
            )
    return out


def _reachability(scenario: Scenario, labelled: list[tuple[str, Footprint]]) -> list[str]:
    """Warnings for the POIs no path reaches from the start, or only through a narrow passage:
    the start's and each POI's connected components on the grid (sandbox.planning)."""
    from sandbox.planning import OccupancyGrid  # scipy, imported when a world has obstacles

    params = scenario.params
    r, comfort = collision_radius_m(params), comfortable_clearance_m(params)
    b = params.bounds
    start = scenario.start_xyz_m[:2]
    out: list[str] = []
    outside = [
        k
        for k, p in enumerate(scenario.pois)
        if not (b.x_m[0] <= p.xy_m[0] <= b.x_m[1] and b.y_m[0] <= p.xy_m[1] <= b.y_m[1])
    ]
    for k in outside:
        poi = scenario.pois[k]
        out.append(
            f"pois[{k}].xy_m: POI '{poi.name}' at ({poi.xy_m[0]:g}, {poi.xy_m[1]:g}) lies outside "
            f"bounds.x_m {list(b.x_m)} x bounds.y_m {list(b.y_m)}: the drone cannot reach it"
        )
    if not labelled:
        return out
    hard = OccupancyGrid.build([fp for _, fp in labelled], b.x_m, b.y_m, r, GRID_CELL_M)
    snap = GRID_CELL_M * math.sqrt(2)  # a point belongs to the components of the cells around it
    home = hard.labels_near(start, snap)
    unreachable = [
        k for k, p in enumerate(scenario.pois) if k not in outside and not hard.labels_near(p.xy_m, snap) & home
    ]
    if unreachable:
        walls = _enclosing(hard, home, labelled)
        for k in unreachable:
            poi = scenario.pois[k]
            out.append(
                f"pois[{k}].xy_m: POI '{poi.name}' at ({poi.xy_m[0]:g}, {poi.xy_m[1]:g}) cannot be reached: "
                f"no path from the start keeps the drone's collision radius {r:.3f} m from {walls} inside the "
                "map bounds; it will never be visited (open a gap or move it)"
            )
    soft = hard.with_clearance(comfort)
    reach = comfort - r + snap  # how far a start or POI may sit from the comfortable free space
    home = soft.labels_near(start, reach)
    for k, poi in enumerate(scenario.pois):
        if k in outside or k in unreachable or soft.labels_near(poi.xy_m, reach) & home:
            continue
        out.append(
            f"pois[{k}].xy_m: POI '{poi.name}' is reachable only through a passage narrower than "
            f"2 x {comfort:.2f} m (a path keeping the comfortable clearance max(collision radius, "
            f"bounds.d_min_m) + {TRACKING_MARGIN_M:g} m = {comfort:.2f} m from every obstacle does not exist); "
            "controllers may scrape the obstacles or give up: widen the passage"
        )
    return out


def _enclosing(grid, home: set[int], labelled: list[tuple[str, Footprint]]) -> str:
    """The obstacles that bound the start's region (nearest to the blocked cells beside it)."""
    from sandbox.planning import shifted

    region = np.isin(grid.labels, list(home))
    beside = region.copy()
    for dx, dy in ((1, 0), (-1, 0), (0, 1), (0, -1)):
        beside |= shifted(region, dx, dy)
    border = grid.centres()[beside & ~grid.free]
    if not len(border):
        return "the obstacles"
    nearest = np.argmin(np.array([fp.distance(border) for _, fp in labelled]), axis=0)
    names = list(dict.fromkeys(labelled[i][0] for i in nearest))
    return ", ".join(names) if len(names) <= 4 else f"{len(names)} obstacles ({', '.join(names[:4])}, ...)"


# --- URDF files and their collision boxes ----------------------------------------------------

Pose = tuple[float, float, float, float]  # x, y, z in metres, yaw in rad


def _urdf_file(section: _Table, key: str, folder: Path) -> Path:
    """A URDF path relative to the scenario file's folder; it must exist."""
    path = (folder / section.require(key, _name)).resolve()
    if not path.is_file():
        raise _Invalid(
            section.key_path(key),
            f"URDF file not found: {path} (paths are relative to the scenario file's folder {folder})",
        )
    return path


def _compose(base: Pose, xyz: tuple[float, float, float], yaw: float) -> Pose:
    """The pose (xyz, yaw) given in frame `base`, expressed in base's parent frame."""
    c, s = math.cos(base[3]), math.sin(base[3])
    return (base[0] + c * xyz[0] - s * xyz[1], base[1] + s * xyz[0] + c * xyz[1], base[2] + xyz[2], base[3] + yaw)


def _urdf_boxes(urdf: Path, path: str) -> list[tuple[tuple[float, float, float], float, tuple]]:
    """Every <collision> box of the URDF as (centre, yaw, size) in the root link's frame."""

    def bad(problem: str) -> _Invalid:
        return _Invalid(path, f"{urdf}: {problem}")

    try:
        root = ET.parse(urdf).getroot()
    except ET.ParseError as err:
        raise bad(f"not valid XML ({err})") from None
    if root.tag != "robot":
        raise bad(f"the root element must be <robot>, got <{root.tag}>")
    _check_meshes(root, urdf, bad)
    poses = _link_poses(root, bad)
    boxes = []
    for link in root.findall("link"):
        for collision in link.findall("collision"):
            xyz, yaw = _origin(collision, f"link '{link.get('name')}' <collision>", bad)
            pose = _compose(poses[link.get("name", "")], xyz, yaw)
            boxes.append((pose[:3], pose[3], _box_size(collision, link.get("name", ""), bad)))
    if not boxes:
        raise bad("has no <collision> boxes, so it has no footprint")
    return boxes


def _check_meshes(root: ET.Element, urdf: Path, bad) -> None:
    """Every <mesh filename> of the URDF exists (relative to the URDF's folder): PyBullet would
    otherwise fail at load time with C-level noise, or draw nothing."""
    for link in root.findall("link"):
        for kind in ("visual", "collision"):
            for mesh in link.findall(f"{kind}/geometry/mesh"):
                name = mesh.get("filename", "")
                if name.startswith("package://"):
                    continue  # resolved by a ROS package path, not ours to check
                path = (urdf.parent / name.removeprefix("file://")).resolve()
                if not name or not path.is_file():
                    raise bad(
                        f"link '{link.get('name')}' <{kind}> mesh '{name}' not found ({path}); "
                        "put the mesh file there or fix its filename (relative to the URDF's folder)"
                    )


def _origin(element: ET.Element, what: str, bad) -> tuple[tuple[float, float, float], float]:
    """An element's <origin xyz rpy>; only yaw rotations are supported for footprints."""
    origin = element.find("origin")
    attrs = origin.attrib if origin is not None else {}
    x, y, z = _floats(attrs.get("xyz", "0 0 0"), 3, f"{what} <origin xyz>", bad)
    roll, pitch, yaw = _floats(attrs.get("rpy", "0 0 0"), 3, f"{what} <origin rpy>", bad)
    if abs(roll) > 1e-9 or abs(pitch) > 1e-9:
        raise bad(
            f"{what} <origin rpy> has roll {roll:g} and pitch {pitch:g}; only yaw rotations "
            "are supported for footprints (use roll = pitch = 0 and resize the box)"
        )
    return (x, y, z), yaw


def _floats(text: str, n: int, what: str, bad) -> tuple[float, ...]:
    try:
        values = tuple(float(v) for v in text.split())
    except ValueError:
        values = ()
    if len(values) != n or not all(math.isfinite(v) for v in values):
        raise bad(f"{what} must hold {n} numbers, got '{text}'")
    return values


def _box_size(collision: ET.Element, link: str, bad) -> tuple[float, float, float]:
    geometry = collision.find("geometry")
    shape = geometry[0] if geometry is not None and len(geometry) else None
    if shape is None or shape.tag != "box":
        tag = f"<{shape.tag}>" if shape is not None else "no"
        raise bad(f"link '{link}' has {tag} collision geometry; only <box> is supported for obstacle footprints")
    sx, sy, sz = _floats(shape.get("size", ""), 3, f"link '{link}' <box size>", bad)
    if min(sx, sy, sz) <= 0:
        raise bad(f"link '{link}' <box size> must be positive, got {(sx, sy, sz)}")
    return sx, sy, sz


def _link_poses(root: ET.Element, bad) -> dict[str, Pose]:
    """Each link's pose in the root link's frame, composed along fixed joints."""
    links = [link.get("name", "") for link in root.findall("link")]
    parent_of: dict[str, tuple[str, tuple[float, float, float], float]] = {}
    for joint in root.findall("joint"):
        name = joint.get("name")
        if joint.get("type") != "fixed":
            raise bad(f"joint '{name}' is of type '{joint.get('type')}'; obstacles support fixed joints only")
        parent, child = joint.find("parent"), joint.find("child")
        if parent is None or child is None or parent.get("link") not in links or child.get("link") not in links:
            raise bad(f"joint '{name}' needs <parent link> and <child link> naming links of this file")
        parent_of[child.get("link", "")] = (parent.get("link", ""), *_origin(joint, f"joint '{name}'", bad))
    poses: dict[str, Pose] = {}

    def pose(link: str, depth: int = 0) -> Pose:
        if depth > len(links):
            raise bad("its joints form a cycle")
        if link not in poses:
            if link in parent_of:
                parent, xyz, yaw = parent_of[link]
                poses[link] = _compose(pose(parent, depth + 1), xyz, yaw)
            else:
                poses[link] = (0.0, 0.0, 0.0, 0.0)
        return poses[link]

    return {link: pose(link) for link in links}
