"""Seeded random worlds that pass the world check: boxes, walls, corridors, pillars, L-shapes,
POIs on the border and behind obstacles, starts near obstacles, and mixes of them.

>>> from sandbox.worldgen import generate
>>> scenario = generate("corridor", seed=3, out_dir="my_worlds/corridor-003")  # doctest: +SKIP

`layout(kind, seed)` draws a `Layout` (obstacles as boxes, POIs, start, and `claims`: what the
kind promises, e.g. a corridor's two walls and its gap), retrying until the world passes
`sandbox.scenario.check_world` with **no warning** (every POI reachable with the comfortable
clearance, the start and POIs clear of the ray bound); `write_world(layout, out_dir)` writes a
TOML and one URDF per obstacle (plus the base's floor) that `recon run out_dir/<name>.toml`
flies; `generate(kind, seed, out_dir)` does both and returns `load_scenario` of the file, so a
generated world goes through the same loader and check as a hand-written one.

Worlds are built on a base scenario (default `conglomerate`: 10 x 10 m, start altitude 1.8 m,
the paper's gains and parameters): its map, floor, params, controller table and the gains of its
first POI (given to every POI; initial heats are drawn in [0.1, 0.6]) are kept; its POIs,
obstacles and start are replaced. Obstacles are 3 m tall boxes standing on the floor
(above the 2.8 m ceiling, so never flown over). Coordinates are rounded to 1 mm, so the file and
the layout are the same world. Same (kind, seed, base, n_pois): the same world.

`family(out_dir, seeds)` writes and loads every kind for every seed (9 x 4 = 36 worlds by default):
a fixed family for tests and benchmarks.

The `recon worlds` command: `register(subparsers)` adds `recon worlds generate --kind K --seed S
--out DIR` (`--kind all`, `--count N` for several), `recon worlds list-kinds` and `recon worlds
fly`, the acceptance runner of issue 10: `fly_family` flies the default NMPC and the `tsp` tour on
every world of a family and `fly_table` reports, per world, contact steps, the verdict (falls,
bounds, fallback cascades), the reachable POIs visited, parks and the time-averaged summed heat
of both, with the median NMPC / tsp heat ratio (docs/safety.md has the measured table).
`fly_worlds` is the same runner for any list of worlds; `recon worlds fly --family user` flies
the user-style family of `sandbox.userworlds` with it (docs/safety.md, "User-style worlds").
"""

from __future__ import annotations

import dataclasses
import itertools
import math
import shutil
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from sandbox.geometry import Footprint, distance_to_footprints
from sandbox.options import check_choice
from sandbox.scenario import (
    Box,
    Obstacle,
    Scenario,
    ScenarioError,
    check_world,
    comfortable_clearance_m,
    load_scenario,
)

#: Height of every generated obstacle, m: above bounds.z_m's 2.8 m ceiling (no flying over).
HEIGHT_M = 3.0
WALL_THICKNESS_M = 0.2
#: POIs keep at least this far apart, m (the metrics' re-arm distance: two POIs closer would
#: share visits).
POI_SPACING_M = 1.5
#: How far a random start keeps from every obstacle, m (the `near-start` kind goes closer).
START_CLEARANCE_M = 1.0
DEFAULT_BASE = "conglomerate"
DEFAULT_POIS = 5
DEFAULT_TRIES = 100


class WorldGenError(ValueError):
    """No feasible world of the requested kind could be drawn; the message says what to change."""


# ================================================================================================
# The layout: plain data, no files
# ================================================================================================
@dataclass(frozen=True)
class Part:
    """One obstacle: a URDF with one or more boxes, placed at (x, y) with a yaw.

    boxes: (local centre (x, y) m, size (sx, sy) m) in the obstacle's frame; all HEIGHT_M tall.
    """

    name: str
    position_xy: tuple[float, float]
    yaw_rad: float
    boxes: tuple[tuple[tuple[float, float], tuple[float, float]], ...]

    def world_boxes(self) -> tuple[Box, ...]:
        c, s = math.cos(self.yaw_rad), math.sin(self.yaw_rad)
        out = []
        for (lx, ly), size in self.boxes:
            x, y = self.position_xy[0] + c * lx - s * ly, self.position_xy[1] + s * lx + c * ly
            out.append(
                Box(
                    center_m=(x, y, HEIGHT_M / 2),
                    size_m=(size[0], size[1], HEIGHT_M),
                    yaw_rad=math.remainder(self.yaw_rad, 2 * math.pi),
                )
            )
        return tuple(out)

    def footprints(self) -> list[Footprint]:
        return [box.footprint() for box in self.world_boxes()]


@dataclass(frozen=True)
class Layout:
    """A generated world before it is written: obstacles, POIs (name, xy), start, and claims."""

    kind: str
    seed: int
    name: str
    base: Scenario
    parts: tuple[Part, ...]
    pois_xy: tuple[tuple[float, float], ...]
    xi0: tuple[float, ...]
    start_xy: tuple[float, float]
    claims: dict[str, Any] = field(default_factory=dict)
    tries: int = 1

    def scenario(self, folder: Path | None = None) -> Scenario:
        """The layout as an in-memory Scenario (URDF paths in `folder`, not written)."""
        folder = Path(folder) if folder is not None else Path(".")
        gains = self.base.pois[0]
        pois = tuple(
            dataclasses.replace(gains, name=f"P{i + 1}", xy_m=xy, xi0=x0)
            for i, (xy, x0) in enumerate(zip(self.pois_xy, self.xi0, strict=True))
        )
        obstacles = tuple(
            Obstacle(
                urdf=folder / f"{p.name}.urdf",
                position_m=(*p.position_xy, 0.0),
                yaw_rad=p.yaw_rad,
                boxes=p.world_boxes(),
            )
            for p in self.parts
        )
        return dataclasses.replace(
            self.base,
            name=self.name,
            description=self.description(),
            source=folder / f"{self.name}.toml",
            pois=pois,
            obstacles=obstacles,
            start_xyz_m=(*self.start_xy, self.base.start_xyz_m[2]),
            warnings=(),
        )

    def description(self) -> str:
        return f"generated '{self.kind}' world, seed {self.seed}, on {self.base.name}: {KINDS[self.kind][0]}"

    def footprints(self) -> list[Footprint]:
        return [fp for p in self.parts for fp in p.footprints()]


# ================================================================================================
# Drawing
# ================================================================================================
def _r(v: float) -> float:
    return round(float(v), 3)


class _Draft:
    """A layout being drawn: parts, POIs and start so far, with the checks each addition needs."""

    def __init__(self, rng: np.random.Generator, base: Scenario):
        self.rng, self.base = rng, base
        self.size = base.map_size_m
        self.parts: list[Part] = []
        self.pois: list[tuple[float, float]] = []
        self.start: tuple[float, float] | None = None
        self.claims: dict[str, Any] = {}
        self._footprints: list[Footprint] = []
        self.poi_clearance = comfortable_clearance_m(base.params) + 0.1

    # -- obstacles --------------------------------------------------------------------------------
    def add(self, kind: str, position, yaw: float, boxes) -> Part:
        part = Part(
            f"{kind}{len(self.parts)}",
            (_r(position[0]), _r(position[1])),
            _r(yaw),
            tuple(((_r(c[0]), _r(c[1])), (_r(s[0]), _r(s[1]))) for c, s in boxes),
        )
        self.parts.append(part)
        self._footprints += part.footprints()
        return part

    def footprints(self) -> list[Footprint]:
        return list(self._footprints)

    def clearance(self, xy) -> float:
        return float(distance_to_footprints(np.asarray(xy, dtype=float), self._footprints))

    def on_map(self, xy, margin: float = 0.0) -> bool:
        return margin <= xy[0] <= self.size[0] - margin and margin <= xy[1] <= self.size[1] - margin

    def uniform_xy(self, margin: float) -> np.ndarray:
        """A uniform point margin m inside the map (the margin capped at half the shorter side)."""
        margin = min(margin, 0.5 * min(self.size))
        return self.rng.uniform([margin, margin], [self.size[0] - margin, self.size[1] - margin])

    def free_for_obstacle(self, fps: list[Footprint], gap_m: float) -> bool:
        """New footprints keep gap_m (distance between shapes, sampled on their corners and
        edges) from the existing ones, so passages stay open."""
        for new in fps:
            pts = _outline(new)
            for old in self.footprints():
                if float(np.min(old.distance(pts))) < gap_m or float(np.min(new.distance(_outline(old)))) < gap_m:
                    return False
        return True

    # -- POIs and start ----------------------------------------------------------------------------
    def poi_ok(self, xy) -> bool:
        return (
            self.on_map(xy)
            and self.clearance(xy) >= self.poi_clearance
            and all(math.dist(xy, q) >= POI_SPACING_M for q in self.pois)
            and (self.start is None or math.dist(xy, self.start) >= POI_SPACING_M)
        )

    def add_poi(self, xy) -> bool:
        xy = (_r(xy[0]), _r(xy[1]))
        if not self.poi_ok(xy):
            return False
        self.pois.append(xy)
        return True

    def random_pois(self, n_total: int, margin: float = 0.5, tries: int = 400) -> None:
        for _ in range(tries):
            if len(self.pois) >= n_total:
                return
            self.add_poi(self.uniform_xy(margin))
        raise _Retry(
            f"could not place {n_total} POIs {POI_SPACING_M:g} m apart and "
            f"{self.poi_clearance:.2f} m from the obstacles"
        )

    def random_start(self, tries: int = 400) -> None:
        for _ in range(tries):
            xy = self.uniform_xy(0.5)
            if self.clearance(xy) >= START_CLEARANCE_M and all(math.dist(xy, q) >= POI_SPACING_M for q in self.pois):
                self.start = (_r(xy[0]), _r(xy[1]))
                return
        raise _Retry(f"no start {START_CLEARANCE_M:g} m clear of the obstacles")


class _Retry(Exception):
    """This draw failed; draw again."""


def _outline(fp: Footprint, per_side: int = 12) -> np.ndarray:
    c = fp.corners()
    t = np.linspace(0.0, 1.0, per_side, endpoint=False)[:, None]
    return np.vstack([a + t * (b - a) for a, b in zip(c, np.roll(c, -1, axis=0), strict=True)])


def _box_part(d: _Draft, kind: str, size_xy, position=None, yaw=None, gap_m: float = 1.2, tries: int = 200) -> Part:
    """Place one box (size_xy) at a random free spot (or the given one) keeping gap_m from the rest."""
    for _ in range(tries):
        pos = d.uniform_xy(0.8) if position is None else np.asarray(position)
        angle = float(d.rng.uniform(-math.pi / 2, math.pi / 2)) if yaw is None else yaw
        fp = Footprint((float(pos[0]), float(pos[1])), (size_xy[0] / 2, size_xy[1] / 2), angle)
        if d.free_for_obstacle([fp], gap_m):
            return d.add(kind, pos, angle, [((0.0, 0.0), size_xy)])
        if position is not None:
            break
    raise _Retry(f"no room for a {size_xy[0]:.1f} x {size_xy[1]:.1f} m {kind}")


# --- the kinds ---------------------------------------------------------------------------------


def _boxes(d: _Draft, n_pois: int, count: tuple[int, int] = (2, 4)) -> None:
    for _ in range(int(d.rng.integers(count[0], count[1] + 1))):
        _box_part(d, "box", tuple(d.rng.uniform(0.6, 2.0, 2)))
    d.random_start()
    d.random_pois(n_pois)


def _walls(d: _Draft, n_pois: int, count: tuple[int, int] = (1, 3)) -> None:
    for _ in range(int(d.rng.integers(count[0], count[1] + 1))):
        _box_part(d, "wall", (float(d.rng.uniform(3.0, 6.0)), WALL_THICKNESS_M))
    d.random_start()
    d.random_pois(n_pois)


def _corridor(d: _Draft, n_pois: int) -> None:
    """Two parallel walls with an inner gap of 1.8-2.2 m; one or two POIs on its centre line."""
    length, gap = float(d.rng.uniform(5.0, 7.0)), _r(d.rng.uniform(1.8, 2.2))
    for _ in range(200):
        centre, yaw = d.uniform_xy(2.5), float(d.rng.uniform(-math.pi, math.pi))
        offset = gap / 2 + WALL_THICKNESS_M / 2
        part = Part(
            "probe",
            (float(centre[0]), float(centre[1])),
            yaw,
            (((0.0, offset), (length, WALL_THICKNESS_M)), ((0.0, -offset), (length, WALL_THICKNESS_M))),
        )
        if all(d.on_map(c, 0.2) for fp in part.footprints() for c in fp.corners()):
            break
    else:
        raise _Retry("no room for the corridor")
    a = d.add("corridor", centre, yaw, [((0.0, offset), (length, WALL_THICKNESS_M))])
    b = d.add("corridor", centre, yaw, [((0.0, -offset), (length, WALL_THICKNESS_M))])
    axis = np.array([math.cos(yaw), math.sin(yaw)])
    inside = []
    for u in (-0.25, 0.25)[: int(d.rng.integers(1, 3))]:
        xy = centre + u * length * axis
        if d.add_poi(xy):
            inside.append(f"P{len(d.pois)}")
    if not inside:
        raise _Retry("no POI fits in the corridor")
    gap = _r(a.boxes[0][0][1] - b.boxes[0][0][1] - WALL_THICKNESS_M)  # as written (offsets rounded to 1 mm)
    d.claims.update(
        corridor_walls=(a.name, b.name), gap_m=gap, length_m=_r(length), axis_yaw_rad=_r(yaw), pois_inside=inside
    )
    d.random_start()
    d.random_pois(n_pois)


def _pillars(d: _Draft, n_pois: int, count: tuple[int, int] = (5, 8)) -> None:
    n = int(d.rng.integers(count[0], count[1] + 1))
    for _ in range(n):
        side = float(d.rng.uniform(0.2, 0.3))
        _box_part(d, "pillar", (side, side), gap_m=1.1)
    d.claims.update(pillars=n, max_side_m=0.3)
    d.random_start()
    d.random_pois(n_pois)


def _l_shape(d: _Draft, n_pois: int) -> None:
    """An L of two boxes in one URDF (arms 2.5-4 m, 0.3-0.5 m thick) and a POI in its pocket."""
    a, b, t = float(d.rng.uniform(2.5, 4.0)), float(d.rng.uniform(2.5, 4.0)), float(d.rng.uniform(0.3, 0.5))
    arms = [((a / 2, t / 2), (a, t)), ((t / 2, b / 2), (t, b))]
    for _ in range(200):
        corner, yaw = d.uniform_xy(1.0), float(d.rng.uniform(-math.pi, math.pi))
        probe = Part("probe", (float(corner[0]), float(corner[1])), yaw, tuple(arms))
        if all(d.on_map(c, 0.3) for fp in probe.footprints() for c in fp.corners()):
            break
    else:
        raise _Retry("no room for the L")
    part = d.add("lshape", corner, yaw, arms)
    depth = float(d.rng.uniform(0.8, 1.1))
    c, s = math.cos(yaw), math.sin(yaw)
    local = (t + depth, t + depth)
    xy = (part.position_xy[0] + c * local[0] - s * local[1], part.position_xy[1] + s * local[0] + c * local[1])
    if not d.add_poi(xy):
        raise _Retry("the pocket POI does not fit")
    d.claims.update(l_part=part.name, arm_lengths_m=(_r(a), _r(b)), thickness_m=_r(t), pocket_poi=f"P{len(d.pois)}")
    d.random_start()
    d.random_pois(n_pois)


def _border_pois(d: _Draft, n_pois: int) -> None:
    """Two or three POIs on the map's edge (x or y at 0 or at the map size), a box or two."""
    for _ in range(int(d.rng.integers(1, 3))):
        _box_part(d, "box", tuple(d.rng.uniform(0.6, 1.6, 2)))
    names: list[str] = []
    want = int(d.rng.integers(2, 4))
    for _ in range(100):
        if len(names) >= want:
            break
        side = int(d.rng.integers(4))  # west, east (u along y), south, north (u along x)
        u = float(d.rng.uniform(0.0, d.size[1] if side < 2 else d.size[0]))
        xy = [(0.0, u), (d.size[0], u), (u, 0.0), (u, d.size[1])][side]
        if d.add_poi(xy):
            names.append(f"P{len(d.pois)}")
    if len(names) < 2:
        raise _Retry("could not place two border POIs")
    d.claims.update(border_pois=names)
    d.random_start()
    d.random_pois(n_pois)


def _behind(d: _Draft, n_pois: int, n_behind: tuple[int, int] = (2, 3)) -> None:
    """Boxes, then POIs placed past a box on the line from the start (line of sight blocked)."""
    for _ in range(int(d.rng.integers(2, 4))):
        _box_part(d, "box", tuple(d.rng.uniform(1.0, 2.0, 2)), gap_m=1.5)
    d.random_start()
    names: list[str] = []
    want = int(d.rng.integers(n_behind[0], n_behind[1] + 1))
    for _ in range(60):
        if len(names) >= want:
            break
        part = d.parts[int(d.rng.integers(len(d.parts)))]
        fp = part.footprints()[0]
        ray = np.asarray(fp.center_xy) - np.asarray(d.start)
        turn = float(d.rng.uniform(-0.25, 0.25))  # rad off the line through the box's centre
        ray = np.array([[math.cos(turn), -math.sin(turn)], [math.sin(turn), math.cos(turn)]]) @ (
            ray / np.linalg.norm(ray)
        )
        reach = float(np.hypot(*fp.half_xy)) + float(d.rng.uniform(0.7, 1.5))
        xy = np.asarray(fp.center_xy) + reach * ray
        if d.poi_ok((_r(xy[0]), _r(xy[1]))) and any(f.crosses(d.start, xy) for f in d.footprints()) and d.add_poi(xy):
            names.append(f"P{len(d.pois)}")
    if len(names) < n_behind[0]:
        raise _Retry("could not hide two POIs behind the boxes")
    d.claims.update(behind_pois=names)
    d.random_pois(n_pois)


def _near_start(d: _Draft, n_pois: int) -> None:
    """Boxes, and a start d_min + 0.02 to d_min + 0.3 m from a face of one of them."""
    for _ in range(int(d.rng.integers(1, 4))):
        _box_part(d, "box", tuple(d.rng.uniform(0.8, 2.0, 2)))
    d_min = d.base.params.bounds.d_min_m
    for _ in range(200):
        k = int(d.rng.integers(len(d.parts)))
        fp = d.parts[k].footprints()[0]
        gap = _r(d.rng.uniform(d_min + 0.02, d_min + 0.3))
        axis, sign = int(d.rng.integers(2)), float(d.rng.choice([-1.0, 1.0]))
        along = float(d.rng.uniform(-0.6, 0.6)) * fp.half_xy[1 - axis]
        local = np.zeros(2)
        local[axis], local[1 - axis] = sign * (fp.half_xy[axis] + gap), along
        c, s = math.cos(fp.yaw_rad), math.sin(fp.yaw_rad)
        xy = np.asarray(fp.center_xy) + np.array([c * local[0] - s * local[1], s * local[0] + c * local[1]])
        xy = (_r(xy[0]), _r(xy[1]))
        if d.on_map(xy, 0.5) and abs(d.clearance(xy) - gap) < 2e-3:
            d.start = xy
            d.claims.update(start_part=d.parts[k].name, start_clearance_m=_r(d.clearance(xy)))
            break
    else:
        raise _Retry("no start near a box")
    d.random_pois(n_pois)


def _mix(d: _Draft, n_pois: int) -> None:
    """A box, a wall, three pillars, then a POI behind an obstacle and one on the border."""
    _box_part(d, "box", tuple(d.rng.uniform(0.8, 1.8, 2)))
    _box_part(d, "wall", (float(d.rng.uniform(3.0, 5.0)), WALL_THICKNESS_M))
    for _ in range(3):
        side = float(d.rng.uniform(0.2, 0.3))
        _box_part(d, "pillar", (side, side), gap_m=1.1)
    d.random_start()
    for _ in range(100):
        fp = d.parts[int(d.rng.integers(2))].footprints()[0]
        ray = np.asarray(fp.center_xy) - np.asarray(d.start)
        xy = np.asarray(fp.center_xy) + ray / np.linalg.norm(ray) * (float(np.hypot(*fp.half_xy)) + 1.0)
        if d.poi_ok((_r(xy[0]), _r(xy[1]))) and any(f.crosses(d.start, xy) for f in d.footprints()) and d.add_poi(xy):
            d.claims["behind_pois"] = [f"P{len(d.pois)}"]
            break
    for _ in range(100):
        u = float(d.rng.uniform(0.0, d.size[0]))
        if d.add_poi((u, 0.0) if d.rng.random() < 0.5 else (u, d.size[1])):
            d.claims["border_pois"] = [f"P{len(d.pois)}"]
            break
    d.random_pois(n_pois)


#: kind -> (what it builds, the builder).
KINDS: dict[str, tuple[str, Callable[[_Draft, int], None]]] = {
    "boxes": ("2-4 boxes, 0.6-2 m sides, random yaw", _boxes),
    "walls": ("1-3 walls 3-6 m long, 0.2 m thick", _walls),
    "corridor": ("two parallel walls 5-7 m long with a 1.8-2.2 m gap, POIs inside it", _corridor),
    "pillars": ("5-8 pillars 0.2-0.3 m square", _pillars),
    "l-shape": ("an L-shaped obstacle (two boxes in one URDF) with a POI in its pocket", _l_shape),
    "border-pois": ("POIs on the map's edge, a box or two", _border_pois),
    "behind": ("2-3 boxes with POIs hidden behind them as seen from the start", _behind),
    "near-start": ("a start 0.02-0.3 m outside the ray bound d_min from a box", _near_start),
    "mix": ("a box, a wall, three pillars, a POI behind an obstacle and one on the border", _mix),
}


def _base(base: Scenario | str | Path) -> Scenario:
    return base if isinstance(base, Scenario) else load_scenario(base)


def layout(
    kind: str,
    seed: int,
    base: Scenario | str | Path = DEFAULT_BASE,
    n_pois: int = DEFAULT_POIS,
    max_tries: int = DEFAULT_TRIES,
) -> Layout:
    """Draw a feasible world of `kind` (see KINDS) from `seed`, on the base scenario.

    Retries up to max_tries draws until the world passes `check_world` with no warning; raises
    WorldGenError (naming the kind, the seed and the last problem) otherwise.
    """
    check_choice(kind, tuple(KINDS), "worldgen kind")
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ValueError(f"seed must be a non-negative integer, got {seed!r}")
    if isinstance(n_pois, bool) or not isinstance(n_pois, (int, np.integer)) or n_pois < 1:
        raise ValueError(f"n_pois must be a positive integer, got {n_pois!r}")
    scenario = _base(base)
    rng = np.random.default_rng([int(seed), list(KINDS).index(kind)])
    problem = ""
    for attempt in range(1, max_tries + 1):
        draft = _Draft(rng, scenario)
        try:
            KINDS[kind][1](draft, n_pois)
        except _Retry as why:
            problem = str(why)
            continue
        assert draft.start is not None, f"world kind {kind!r} drew no start"  # every kind's drawer sets one
        candidate = Layout(
            kind,
            int(seed),
            f"{kind}-{int(seed):03d}",
            scenario,
            tuple(draft.parts),
            tuple(draft.pois),
            tuple(_r(x) for x in rng.uniform(0.1, 0.6, len(draft.pois))),
            draft.start,
            draft.claims,
            attempt,
        )
        try:
            warnings = check_world(candidate.scenario())
        except ScenarioError as err:
            problem = str(err)
            continue
        if warnings:
            problem = warnings[0]
            continue
        return candidate
    raise WorldGenError(
        f"could not draw a feasible '{kind}' world from seed {seed} in {max_tries} tries on "
        f"'{scenario.name}' ({scenario.map_size_m[0]:g} x {scenario.map_size_m[1]:g} m, {n_pois} POIs); "
        f"last problem: {problem}; try another seed, fewer POIs or a larger map"
    )


# ================================================================================================
# Files
# ================================================================================================
URDF_TEMPLATE = """<?xml version="1.0"?>
<!-- Generated by sandbox.worldgen ({what}): {n} box(es), {height:g} m tall, bottom at z = 0.
     Static (mass 0); collision boxes only, as the scenario loader requires. -->
<robot name="{name}">
  <material name="{name}_colour"><color rgba="0.55 0.5 0.45 1"/></material>
  <link name="base">
    <inertial>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <mass value="0"/>
      <inertia ixx="0" ixy="0" ixz="0" iyy="0" iyz="0" izz="0"/>
    </inertial>
{elements}  </link>
</robot>
"""


def _urdf(part: Part, what: str) -> str:
    elements = ""
    for (x, y), (sx, sy) in part.boxes:
        origin = f'<origin xyz="{x:g} {y:g} {HEIGHT_M / 2:g}" rpy="0 0 0"/>'
        geometry = f'<geometry><box size="{sx:g} {sy:g} {HEIGHT_M:g}"/></geometry>'
        elements += (
            f"    <collision>\n      {origin}\n      {geometry}\n    </collision>\n"
            f'    <visual>\n      {origin}\n      {geometry}\n      <material name="{part.name}_colour"/>\n'
            f"    </visual>\n"
        )
    return URDF_TEMPLATE.format(what=what, n=len(part.boxes), height=HEIGHT_M, name=part.name, elements=elements)


def _toml_value(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, (int, np.integer)):
        return str(int(value))
    if isinstance(value, (float, np.floating)):
        return repr(float(value))
    if isinstance(value, str):
        return '"' + value.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(_toml_value(v) for v in value) + "]"
    raise TypeError(f"cannot write {value!r} to TOML")


def _param_changes(params) -> dict[str, Any]:
    """'section.field' -> value for every parameter differing from the paper preset (the map's
    x/y bounds excluded: the loader derives them from map.size_m)."""
    from sandbox.params import keys, paper

    ref, out = paper(), {}
    for key in keys(params):
        if key in ("bounds.x_m", "bounds.y_m"):
            continue
        sec, name = key.split(".")
        value, default = getattr(getattr(params, sec), name), getattr(getattr(ref, sec), name)
        if value != default and value is not None:
            out[key] = value
    return out


def _toml(lay: Layout, floor: str | None) -> str:
    s = lay.scenario()
    lines = [
        f"# Generated by sandbox.worldgen: kind '{lay.kind}', seed {lay.seed}, base '{lay.base.name}'",
        f"# ({lay.tries} draw(s)). Claims: {lay.claims}",
        f"name = {_toml_value(lay.name)}",
        f"description = {_toml_value(lay.description())}",
        f"duration_s = {_toml_value(s.duration_s)}",
        "",
        "[map]",
        f"size_m = {_toml_value(s.map_size_m)}",
    ]
    if floor:
        lines.append(f"floor = {_toml_value(floor)}")
    lines += ["", "[start]", f"xyz_m = {_toml_value(s.start_xyz_m)}", f"yaw_rad = {_toml_value(s.start_yaw_rad)}"]
    for part in lay.parts:
        lines += [
            "",
            "[[obstacles]]",
            f"urdf = {_toml_value(part.name + '.urdf')}",
            f"position_m = {_toml_value((*part.position_xy, 0.0))}",
            f"yaw_rad = {_toml_value(part.yaw_rad)}",
        ]
    for poi in s.pois:
        lines += ["", "[[pois]]", f"name = {_toml_value(poi.name)}", f"xy_m = {_toml_value(poi.xy_m)}"]
        lines += [f"{k} = {_toml_value(getattr(poi, k))}" for k in ("k_inc", "k_dec", "k_sigma", "l_max_m", "xi0")]
    changes = _param_changes(s.params)
    if changes:
        lines += ["", "[params]"] + [f'"{k}" = {_toml_value(v)}' for k, v in changes.items()]
    controller = dict(s.controller)
    lines += ["", "[controller]", f"name = {_toml_value(controller.pop('name', 'baseline'))}"]
    for name, settings in controller.items():
        lines += ["", f"[controller.{name}]"] + [f"{k} = {_toml_value(v)}" for k, v in settings.items()]
    return "\n".join(lines) + "\n"


def write_world(lay: Layout, out_dir: str | Path) -> Path:
    """Write the layout as `<out_dir>/<name>.toml`, one URDF per obstacle and a copy of the
    base's floor URDF beside it; return the TOML's path (`recon run` it, or `load_scenario`)."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    for part in lay.parts:
        (out / f"{part.name}.urdf").write_text(_urdf(part, f"'{lay.kind}' seed {lay.seed}"))
    floor = lay.base.floor_urdf
    if floor is not None:
        shutil.copyfile(floor, out / floor.name)
    path = out / f"{lay.name}.toml"
    path.write_text(_toml(lay, floor.name if floor is not None else None))
    return path


def generate(
    kind: str,
    seed: int,
    out_dir: str | Path,
    base: Scenario | str | Path = DEFAULT_BASE,
    n_pois: int = DEFAULT_POIS,
    max_tries: int = DEFAULT_TRIES,
) -> Scenario:
    """Draw a feasible world (`layout`), write it into out_dir (`write_world`) and load it back.

    Parameters
    ----------
    kind : str
        One of KINDS (`recon worlds list-kinds`).
    seed : int
        Non-negative; the same seed gives the same world.
    out_dir : path
        Folder for the TOML and URDFs (created; tests pass tmp_path).
    base : Scenario, scenario name or path
        Map, floor, params, POI gains and controller table come from it (default conglomerate).
    n_pois : int
        POIs in the world (kinds place their special ones first).
    max_tries : int
        Draws before WorldGenError.
    """
    return load_scenario(write_world(layout(kind, seed, base, n_pois, max_tries), out_dir))


def family(
    out_dir: str | Path,
    seeds=range(4),
    kinds=None,
    base: Scenario | str | Path = DEFAULT_BASE,
    n_pois: int = DEFAULT_POIS,
    max_tries: int = DEFAULT_TRIES,
) -> list[Scenario]:
    """Every kind (default: all of KINDS) for every seed, each world in out_dir/<kind>-<seed>/;
    in kind-major order. A fixed family for tests and benchmarks: 9 kinds x 4 seeds = 36 worlds."""
    scenario = _base(base)
    kinds = tuple(KINDS) if kinds is None else tuple(kinds)
    out = Path(out_dir)
    return [
        load_scenario(write_world(layout(kind, seed, scenario, n_pois, max_tries), out / f"{kind}-{int(seed):03d}"))
        for kind in kinds
        for seed in seeds
    ]


# ================================================================================================
# The acceptance runner (issue 10)
# ================================================================================================
#: The controllers `fly_family` compares: the default controller (the NMPC behind the safety
#: layer inside the measured compensation, what `recon run` flies when no controller is named;
#: sandbox/control/registry.py) and the bare `tsp` tour (the heat reference, flown as before so
#: the ratio keeps its meaning)
FLY_CONTROLLERS = ("comp-safe-nmpc", "tsp")
FLY_DURATION_S = 90.0


def reachable_pois(scenario: Scenario) -> list[int]:
    """Indices of the POIs the world check does not call unreachable or off the map."""
    bad = {
        k
        for k in range(len(scenario.pois))
        for w in scenario.warnings
        if w.startswith(f"pois[{k}]") and ("cannot be reached" in w or "outside" in w)
    }
    return [k for k in range(len(scenario.pois)) if k not in bad]


def coverage_time_s(scenario: Scenario, accel_m_s2: float = 0.5) -> float:
    """The time (s) a tour needs to visit every reachable POI once, from the start, at the speed
    bound: the `tsp` baseline's tour (its cycle entered at the POI nearest the start), its legs
    along the obstacle-aware road map, each timed rest to rest at the speed bound
    (`bounds.vxy_m_s`) and accel_m_s2 (the baselines' time model, sandbox/control/baselines.py),
    the closing leg back to the entry left out. 0 without a reachable POI.

    What `fly_summary` scales its "reachable POI unvisited" check by: the time the tsp baseline's
    tour needs (one tour, stopping at each POI; not a lower bound over every controller), so an
    unvisited POI in a shorter run is not judged (it is counted apart, never as met);
    docs/safety.md, "Big maps: a POI that starves".
    """
    from sandbox.control.baselines import plan_tour

    plan, road = plan_tour(scenario, scenario.params.bounds.vxy_m_s, accel_m_s2, entry="nearest")
    order = plan.order
    if not order:
        return 0.0
    start = len(scenario.pois)  # the start's index on the road map (after the POIs)
    legs = [road.time[start, order[0]]] + [road.time[a, b] for a, b in itertools.pairwise(order)]
    return float(sum(legs))


def fly_world(
    scenario: Scenario,
    controller: str,
    duration_s: float = FLY_DURATION_S,
    seed: int = 0,
    settings: dict[str, Any] | None = None,
) -> dict[str, Any]:
    """One run's row of the acceptance table: controller, verdict, contact steps, bounds broken,
    reachable POIs visited, the seconds flown and the world's `coverage_time_s` (visits are
    judged when the run is at least that long), parks, time-averaged summed heat J, solve times,
    wall time.

    `settings` update the scenario's settings of `controller` (for "safe-X", X's settings; the
    layer's go in their "safety" entry), e.g. ``{"cost_to_go": "geodesic"}``."""
    import time

    from sandbox.control.registry import make_controller, scenario_settings
    from sandbox.loop import run
    from sandbox.metrics import patrol_metrics
    from sandbox.verdict import verdict

    ctrl = make_controller(controller, {**scenario_settings(scenario.controller, controller), **(settings or {})})
    t0 = time.perf_counter()
    data = run(scenario, ctrl, duration_s=duration_s, seed=seed)
    wall = time.perf_counter() - t0
    m, v = patrol_metrics(data), verdict(data)
    reach = reachable_pois(scenario)
    names = data.poi_names
    visited = [k for k in reach if m["per_poi"][names[k]]["visits"] > 0]
    coverage = coverage_time_s(scenario)
    flown = float(data.t_s[-1] - data.t_s[0])
    return {
        "world": scenario.name,
        "controller": controller,
        "ok": v.ok,
        "verdict": v.label,
        "reasons": v.reasons,
        "contact_steps": m["contact_steps"],
        "bounds_broken": m["bounds_broken_names"],
        "reachable": len(reach),
        "visited": len(visited),
        # the run is long enough for a tour at the speed bound to visit every reachable POI
        "duration_s": flown,
        "coverage_s": coverage,
        "visits_judged": flown >= coverage,
        "parks": m["parks"],
        "park_s": m["park_s"],
        "J": m["J"],
        "fallbacks": m["fallbacks"],
        "shield": v.shield,
        "solve_ms_median": m["solve_ms_median"],
        "solve_ms_p95": m["solve_ms_p95"],
        "wall_s": wall,
    }


def _fly_one(job: tuple[str, str, float, dict[str, Any]]) -> dict[str, Any]:
    path, controller, duration, settings = job
    try:
        return fly_world(load_scenario(path), controller, duration, settings=settings if controller != "tsp" else None)
    except Exception as exc:  # noqa: BLE001 - a run that raises is a failed row, the others go on
        return {
            "world": Path(path).stem,
            "controller": controller,
            "ok": False,
            "verdict": "FAILED (error)",
            "reasons": [f"{type(exc).__name__}: {exc}"],
            "contact_steps": -1,
            "bounds_broken": [],
            "reachable": 0,
            "visited": 0,
            "parks": -1,
            "park_s": math.nan,
            "J": math.nan,
            "fallbacks": -1,
            "solve_ms_median": math.nan,
            "solve_ms_p95": math.nan,
            "wall_s": math.nan,
        }


def _check_fly_arguments(jobs, duration_s) -> None:
    """`fly_family`'s and `fly_worlds`' jobs and duration, refused before any world is written."""
    if not (isinstance(jobs, int) and jobs >= 1):
        raise ValueError(f"jobs must be a positive integer, got {jobs!r}")
    if not duration_s > 0:
        raise ValueError(f"the duration must be positive, got {duration_s!r} s")


def fly_family(
    out_dir: str | Path,
    seeds=range(4),
    kinds=None,
    duration_s: float = FLY_DURATION_S,
    controllers=FLY_CONTROLLERS,
    jobs: int = 1,
    progress: Callable[[dict], None] | None = None,
    settings: dict[str, Any] | None = None,
) -> list[dict[str, Any]]:
    """Write the family (`family`) into out_dir and fly every controller on every world.

    Parameters
    ----------
    out_dir : path
        Where the worlds are written (one folder per world).
    seeds, kinds
        As in `family` (default 4 seeds x 9 kinds = 36 worlds).
    duration_s : float
        Simulated time per run, s.
    controllers : sequence of str
        Registry names; the first is the one judged (default "safe-nmpc", the default
        controller), "tsp" the heat reference.
    jobs : int
        Runs flown in parallel processes (each run is single-threaded and seeded: the rows do not
        depend on `jobs`).
    progress : callable, optional
        Called with each row as it is done.
    settings : dict, optional
        Updates of every controller's settings but the tsp reference's (see `fly_world`).

    Returns
    -------
    list of dict
        One row per (world, controller), in family order (see `fly_world`).
    """
    _check_fly_arguments(jobs, duration_s)
    worlds = family(out_dir, seeds, kinds)
    return fly_worlds(worlds, duration_s, controllers, jobs, progress, settings)


def fly_worlds(
    worlds,
    duration_s: float = FLY_DURATION_S,
    controllers=FLY_CONTROLLERS,
    jobs: int = 1,
    progress: Callable[[dict], None] | None = None,
    settings: dict[str, Any] | None = None,
) -> list[dict[str, Any]]:
    """Fly every controller on every world (scenarios loaded from files, or TOML paths): the
    runner of `fly_family`, for any list of worlds (e.g. `sandbox.userworlds.user_family`).
    The other arguments and the rows are `fly_family`'s."""
    _check_fly_arguments(jobs, duration_s)
    paths = [str(w.source) if isinstance(w, Scenario) else str(w) for w in worlds]
    todo = [(path, c, float(duration_s), dict(settings or {})) for path in paths for c in controllers]
    rows: list[dict[str, Any]] = []
    if jobs == 1:
        for job in todo:
            rows.append(_fly_one(job))
            if progress:
                progress(rows[-1])
        return rows
    from sandbox.sweep import Case, DaskRunner  # a local Dask cluster of `jobs` processes (docs/sweeps.md)

    cases = [Case(f"{job[1]} on {job[0]} (#{i})", _fly_one, (job,)) for i, job in enumerate(todo)]
    with DaskRunner(n_workers=jobs) as runner:
        done = runner.map(cases, lambda i, n, r: progress(r.value) if progress and r.ok else None)
    for r in done:  # _fly_one returns a FAILED row itself; only a dead worker gets here without one
        if not r.ok:
            raise RuntimeError(f"the worker flying {r.label} died: {r.error}")
        rows.append(r.value)
    return rows


def fly_summary(rows: list[dict[str, Any]], judged: str = FLY_CONTROLLERS[0], reference: str = "tsp") -> dict[str, Any]:
    """The targets of issue 10 over the rows of `judged`: worlds, worlds with contact, contact
    steps, failed verdicts, worlds with a reachable POI unvisited, parks, and the median over
    worlds of J(judged) / J(reference), taken only over the worlds where the reference's run is
    OK (a tour that fell is no reference: its J is the heat of a drone on the floor);
    `reference_failed` counts the others.

    "Unvisited" scales with the map: a row whose run is shorter than the world's coverage time
    (`coverage_time_s`: a tour from the start at the speed bound) is not judged on its visits;
    `unvisited_unjudged` counts the worlds with a POI unvisited in such a run, and they keep the
    targets from being met (a check that could not be made is not a check that held). A row
    without `visits_judged` (from before the field) is judged."""
    mine = [r for r in rows if r["controller"] == judged]
    ref = {r["world"]: r for r in rows if r["controller"] == reference}
    ratios = [
        r["J"] / ref[r["world"]]["J"]
        for r in mine
        if r["world"] in ref and ref[r["world"]]["ok"] and ref[r["world"]]["J"] > 0
    ]
    return {
        "reference_failed": sum(r["world"] in ref and not ref[r["world"]]["ok"] for r in mine),
        "controller": judged,
        "worlds": len(mine),
        "worlds_with_contact": sum(r["contact_steps"] != 0 for r in mine),
        "contact_steps": sum(max(r["contact_steps"], 0) for r in mine),
        "failed": sum(not r["ok"] for r in mine),
        "unvisited_worlds": sum(r["visited"] < r["reachable"] and r.get("visits_judged", True) for r in mine),
        "unvisited_unjudged": sum(r["visited"] < r["reachable"] and not r.get("visits_judged", True) for r in mine),
        "parks": sum(max(r["parks"], 0) for r in mine),
        "park_s": float(np.nansum([r["park_s"] for r in mine])),
        "median_heat_ratio": float(np.median(ratios)) if ratios else math.nan,
        "targets_met": bool(mine)
        and all(
            r["ok"] and r["contact_steps"] == 0 and r["visited"] == r["reachable"] and r["parks"] == 0 for r in mine
        )
        and bool(ratios)
        and float(np.median(ratios)) <= 1.0,
    }


def _layer_cell(shield: dict[str, Any] | None) -> str:
    """ "3 / 0" (the safety layer's filter and recovery steps), "-" for a run without the layer."""
    return "-" if not shield else f"{int(shield.get('filter', 0))} / {int(shield.get('recovery', 0))}"


def _unjudged_note(row: dict[str, Any]) -> str:
    """ " (not judged: a tour needs 135 s)" for a row with a POI unvisited in a run shorter than
    its world's coverage time, else ""."""
    if row["visited"] >= row["reachable"] or row.get("visits_judged", True):
        return ""
    return f" (not judged: a tour needs {row['coverage_s']:.0f} s)"


def fly_table(rows: list[dict[str, Any]], judged: str = FLY_CONTROLLERS[0], reference: str = "tsp") -> list[str]:
    """The acceptance table (markdown) and its summary line."""
    ref = {r["world"]: r for r in rows if r["controller"] == reference}
    out = [
        (
            f"| world | {judged} verdict | contact steps | bounds broken | reachable POIs visited | parks (s) | "
            f"J {judged} | J {reference} | ratio | {reference} verdict | layer: filter / recovery steps |"
        ),
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in (r for r in rows if r["controller"] == judged):
        t = ref.get(r["world"])
        j_ref = t["J"] if t else math.nan
        ratio = r["J"] / j_ref if t and t["ok"] and j_ref > 0 else math.nan  # no ratio to a failed tour
        out.append(
            f"| {r['world']} | {r['verdict']} | {r['contact_steps']} | {len(r['bounds_broken'])} | "
            f"{r['visited']}/{r['reachable']}{_unjudged_note(r)} | {r['parks']} ({r['park_s']:.0f}) | {r['J']:.3f} | "
            f"{j_ref:.3f} | "
            f"{ratio:.2f} | {t['verdict'] if t else '-'} | {_layer_cell(r.get('shield'))} |"
        )
    s = fly_summary(rows, judged, reference)
    out.append("")
    out.append(
        f"{judged}: {s['worlds']} worlds, {s['failed']} FAILED, {s['worlds_with_contact']} with contact "
        f"({s['contact_steps']} steps), {s['unvisited_worlds']} with a reachable POI unvisited, "
        + (
            f"{s['unvisited_unjudged']} more with one unvisited in a run shorter than the tour needs "
            f"(not judged: fly them longer), "
            if s["unvisited_unjudged"]
            else ""
        )
        + f"{s['parks']} parks "
        f"({s['park_s']:.0f} s); median J {judged} / J {reference} = {s['median_heat_ratio']:.3f}"
        + (
            f" (over the {s['worlds'] - s['reference_failed']} worlds where {reference} is OK)"
            if s["reference_failed"]
            else ""
        )
        + "; "
        f"targets {'met' if s['targets_met'] else 'NOT met'}"
    )
    return out


# ================================================================================================
# recon worlds
# ================================================================================================
def cmd_generate(args) -> int:
    from sandbox.cli.common import CLIError

    kinds = tuple(KINDS) if args.kind == "all" else (args.kind,)
    if args.count < 1:
        raise CLIError(f"--count must be at least 1, got {args.count}")
    several = len(kinds) > 1 or args.count > 1
    try:
        base = _base(args.base)
        for kind in kinds:
            for seed in range(args.seed, args.seed + args.count):
                lay = layout(kind, seed, base, args.pois, args.max_tries)
                path = write_world(lay, Path(args.out) / lay.name if several else args.out)
                scenario = load_scenario(path)
                print(f"{path}  ({len(scenario.obstacles)} obstacles, {len(scenario.pois)} POIs, {lay.tries} draw(s))")
    except (ScenarioError, ValueError, OSError) as exc:
        raise CLIError(str(exc)) from exc
    if not several:
        print(f"fly it: recon run {path}")
    return 0


def cmd_list_kinds(args) -> int:
    width = max(len(k) for k in KINDS)
    for kind, (what, _) in KINDS.items():
        print(f"{kind:<{width}}  {what}")
    return 0


def cmd_fly(args) -> int:
    import sys
    import time

    from sandbox.cli.common import CLIError, parse_set
    from sandbox.control.registry import is_registered, make_controller

    user = getattr(args, "family", "generated") == "user"
    if user:
        from sandbox.userworlds import KINDS as USER_KINDS

        if args.kind not in (*USER_KINDS, "all"):
            raise CLIError(
                f"--kind with --family user must be one of {', '.join(USER_KINDS)} or all, got '{args.kind}'"
            )
    elif args.kind not in (*KINDS, "all"):
        raise CLIError(f"--kind must be one of {', '.join(KINDS)} or all, got '{args.kind}'")
    kinds = None if args.kind == "all" else (args.kind,)
    if args.count < 1:
        raise CLIError(f"--count must be at least 1, got {args.count}")
    if args.controller == "tsp" or not is_registered(args.controller):
        raise CLIError(
            f"--controller must be a registered controller other than the tsp reference "
            f"(e.g. safe-nmpc, nmpc), got '{args.controller}'"
        )
    settings = parse_set(args.controller_set)
    try:  # an unknown setting is refused here, once, rather than in every run's row
        make_controller(args.controller, settings)
    except ValueError as exc:
        raise CLIError(f"--controller-set: {exc}") from exc
    controllers = (args.controller, "tsp")
    t0 = time.perf_counter()

    def show(row: dict[str, Any]) -> None:
        print(
            f"{row['world']:<26} {row['controller']:<9} {row['verdict']:<22} contact {row['contact_steps']:>4}  "
            f"visited {row['visited']}/{row['reachable']}  parks {row['parks']}  J {row['J']:.3f}  "
            f"({row['wall_s']:.0f} s)",
            file=sys.stderr,
            flush=True,
        )

    try:
        seeds = range(args.seed, args.seed + args.count)
        if user:
            from sandbox.userworlds import user_family

            worlds = user_family(args.out, seeds, kinds)
        else:
            worlds = family(args.out, seeds, kinds)
        rows = fly_worlds(
            worlds,
            args.duration,
            controllers=controllers,
            jobs=args.jobs,
            progress=None if args.quiet else show,
            settings=settings,
        )
    except (ScenarioError, ValueError, OSError) as exc:
        raise CLIError(str(exc)) from exc
    lines = fly_table(rows, args.controller)
    text = "\n".join(lines) + f"\n\n{len(rows)} runs of {args.duration:g} s in {time.perf_counter() - t0:.0f} s wall\n"
    print(text)
    Path(args.out, "fly.md").write_text(text)
    return 0 if fly_summary(rows, args.controller)["targets_met"] else 3


def register(subparsers) -> None:
    """Add `recon worlds generate`, `recon worlds list-kinds` and `recon worlds fly`."""
    p = subparsers.add_parser("worlds", help="generate seeded random worlds that pass the world check")
    sub = p.add_subparsers(dest="worlds_command", metavar="{generate,list-kinds,fly}", required=True)
    g = sub.add_parser("generate", help="draw a world of one kind and write its TOML and URDFs")
    g.add_argument(
        "--kind",
        required=True,
        choices=(*KINDS, "all"),
        help="the kind of world (recon worlds list-kinds), or all of them",
    )
    g.add_argument("--seed", type=int, default=0, help="seed (default 0): the same seed gives the same world")
    g.add_argument("--count", type=int, default=1, help="worlds per kind, seeds SEED to SEED + COUNT - 1 (default 1)")
    g.add_argument(
        "--out",
        required=True,
        help="output folder (created); with several worlds, one sub-folder per world (<kind>-<seed>)",
    )
    g.add_argument("--base", default=DEFAULT_BASE, help=f"base scenario name or TOML path (default {DEFAULT_BASE})")
    g.add_argument("--pois", type=int, default=DEFAULT_POIS, help=f"number of POIs (default {DEFAULT_POIS})")
    g.add_argument(
        "--max-tries", type=int, default=DEFAULT_TRIES, help=f"draws before giving up (default {DEFAULT_TRIES})"
    )
    g.set_defaults(func=cmd_generate)
    k = sub.add_parser("list-kinds", help="list the kinds of world")
    k.set_defaults(func=cmd_list_kinds)
    f = sub.add_parser(
        "fly",
        help="fly the default controller (comp-safe-nmpc) and the tsp tour on a generated family (issue 10's "
        "acceptance); exit 3 when a target is not met",
    )
    f.add_argument(
        "--controller",
        default=FLY_CONTROLLERS[0],
        help=f"the controller judged (default {FLY_CONTROLLERS[0]}, the layered NMPC in the compensation, as "
        "`recon run` flies it; nmpc flies it bare); tsp is always flown as the heat reference",
    )
    f.add_argument(
        "--controller-set",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help='a setting of the judged controller, e.g. cost_to_go="geodesic" (TOML value; repeatable; '
        "for safe-X the settings of X)",
    )
    f.add_argument("--out", required=True, help="folder for the worlds and fly.md (the table)")
    f.add_argument(
        "--family",
        default="generated",
        choices=("generated", "user"),
        help="generated (this module's kinds, default) or user (sandbox.userworlds: user-style worlds)",
    )
    f.add_argument("--kind", default="all", help="one kind of the family, or all of them (default)")
    f.add_argument("--seed", type=int, default=0, help="first seed (default 0)")
    f.add_argument("--count", type=int, default=4, help="seeds per kind (default 4: 36 worlds)")
    f.add_argument(
        "--duration", type=float, default=FLY_DURATION_S, help=f"seconds per run (default {FLY_DURATION_S:g})"
    )
    f.add_argument("--jobs", type=int, default=1, help="runs in parallel processes (default 1)")
    f.add_argument("--quiet", action="store_true", help="no line per run on stderr")
    f.set_defaults(func=cmd_fly)
