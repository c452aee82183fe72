"""User-style worlds: a second, independent family of seeded worlds, written as a user writes them.

`sandbox.worldgen` draws its worlds from one generator (3 m boxes on the `conglomerate` base,
10 x 10 m, start at 1.8 m heading 0, the paper's gains). The worlds a user writes by hand in TOML
and URDF differ in ways that generator never makes; this module draws those, to attack the safety
claim of docs/safety.md with worlds it was not measured on:

- URDFs of several links on fixed joints (a U-shaped pocket, a wall with a gap, an octagonal
  "round" pillar of two boxes at 0 and 45 deg: cylinders are refused by the loader, so a user
  builds round things from boxes), obstacles of other heights, boxes placed by a link's
  `<origin>` rather than by the TOML's `position_m`;
- thin walls (0.08-0.15 m) at odd angles, clutter of many small boxes, a gap just wider than
  twice the comfortable clearance, obstacles touching or crossing the map's edge, a POI off a
  box's corner, a start facing a wall at close range;
- maps that are not 10 x 10 m (long and narrow, or large), no floor URDF, start altitudes in
  [1.6, 2.6] m and any heading, POIs with their own gains (k_inc, k_dec, k_sigma, l_max "auto").

Every world is written as files (`write_user_world`) and accepted only if `load_scenario` loads
it with **no warning**: what the family tests is a world the loader calls fine.
`big_map_world(seed, out_dir, side_m, n_pois)` draws the `big-map` kind at any side and POI count
(by default both from the seed: 15-40 m, 3-10 POIs), the family of docs/safety.md "Big maps: a
POI that starves".

`BAD_KINDS` is the other half: seeded worlds a user gets wrong (a POI inside an obstacle, a start
inside one, a missing URDF, a zero-size box, NaN coordinates, a cylinder, a POI no path reaches,
...). `bad_world(kind, seed, out_dir)` writes one and returns the TOML path and what the loader
must say (`BadWorld.expect`: a fragment of the message, or a warning for the kinds the loader
warns about rather than refuses).

>>> from sandbox.userworlds import user_family
>>> worlds = user_family("my_worlds", seeds=range(2))  # doctest: +SKIP
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from sandbox.geometry import Footprint, distance_to_footprints
from sandbox.options import check_choice
from sandbox.params import paper
from sandbox.scenario import Scenario, ScenarioError, comfortable_clearance_m, load_scenario

#: Default height of a user's obstacle, m: above the 2.8 m ceiling of bounds.z_m.
TALL_M = 3.0
#: POIs keep this far apart and from the start, m (the metrics' re-arm distance).
POI_SPACING_M = 1.5
#: Gap kept between obstacles (shape to shape), m, unless a kind says otherwise: wider than twice
#: the comfortable clearance (1.0 m) so no passage is narrower than the check allows.
GAP_M = 1.15
DEFAULT_TRIES = 200


class UserWorldError(ValueError):
    """No world of the requested kind could be drawn; the message says what to change."""


# ================================================================================================
# Plain data: links, obstacles, the world
# ================================================================================================
@dataclass(frozen=True)
class Link:
    """One collision box of a user's URDF, in the URDF's root frame.

    xy_m: centre, m; yaw_rad: about z; size_m: (sx, sy, sz), m; bottom_m: height of its bottom, m.
    """

    xy_m: tuple[float, float]
    size_m: tuple[float, float, float]
    yaw_rad: float = 0.0
    bottom_m: float = 0.0


@dataclass(frozen=True)
class Thing:
    """One [[obstacles]] entry: a URDF of one or more links, placed at (x, y) with a yaw."""

    name: str
    position_xy: tuple[float, float]
    yaw_rad: float
    links: tuple[Link, ...]

    def world_links(self) -> list[tuple[tuple[float, float], tuple[float, float], float, tuple[float, float]]]:
        """(centre xy, half sizes xy, yaw, (bottom, top)) of every link in the world frame."""
        c, s = math.cos(self.yaw_rad), math.sin(self.yaw_rad)
        out = []
        for link in self.links:
            x, y = link.xy_m
            centre = (self.position_xy[0] + c * x - s * y, self.position_xy[1] + s * x + c * y)
            half = (link.size_m[0] / 2, link.size_m[1] / 2)
            out.append((centre, half, self.yaw_rad + link.yaw_rad, (link.bottom_m, link.bottom_m + link.size_m[2])))
        return out

    def footprints(self, altitude_m: float, band_m: float) -> list[Footprint]:
        """Footprints of the links whose height meets altitude_m +- band_m (as the loader counts them)."""
        return [
            Footprint(c, h, yaw)
            for c, h, yaw, (lo, hi) in self.world_links()
            if lo <= altitude_m + band_m and hi >= altitude_m - band_m
        ]


@dataclass(frozen=True)
class PoiSpec:
    """A POI as a user writes it: name, position and its own gains."""

    name: str
    xy_m: tuple[float, float]
    k_inc: float
    k_dec: float
    k_sigma: float
    l_max: float | str  # m, or "auto"
    xi0: float


@dataclass(frozen=True)
class UserWorld:
    """A drawn user-style world before it is written."""

    kind: str
    seed: int
    name: str
    map_size_m: tuple[float, float]
    start_xyz_m: tuple[float, float, float]
    start_yaw_rad: float
    things: tuple[Thing, ...]
    pois: tuple[PoiSpec, ...]
    claims: dict[str, Any] = field(default_factory=dict)
    tries: int = 1


# ================================================================================================
# Drawing
# ================================================================================================
def _r(v: float) -> float:
    return round(float(v), 3)


def _outline(fp: Footprint, per_side: int = 10) -> np.ndarray:
    c = fp.corners()
    t = np.linspace(0.0, 1.0, per_side, endpoint=False)[:, None]
    return np.vstack([a + t * (b - a) for a, b in zip(c, np.roll(c, -1, axis=0), strict=True)])


class _Retry(Exception):
    """This draw failed; draw again."""


class _Draft:
    """A world being drawn: the user's choices so far, with the checks each addition needs."""

    def __init__(self, rng: np.random.Generator, size: tuple[float, float]):
        self.rng = rng
        self.size = (_r(size[0]), _r(size[1]))
        self.params = paper()
        self.r = self.params.drone.arm_m + self.params.drone.rotor_radius_m
        self.comfort = comfortable_clearance_m(self.params)
        # The start altitude and heading a user picks; kinds may override them.
        self.z = _r(rng.uniform(1.6, 2.6))
        self.yaw = _r(rng.uniform(-math.pi, math.pi))
        self.things: list[Thing] = []
        self.pois: list[tuple[float, float]] = []
        self.start: tuple[float, float] | None = None
        self.claims: dict[str, Any] = {}

    # -- geometry ---------------------------------------------------------------------------------
    def footprints(self) -> list[Footprint]:
        return [fp for t in self.things for fp in t.footprints(self.z, self.r)]

    def clearance(self, xy) -> float:
        return float(distance_to_footprints(np.asarray(xy, dtype=float), self.footprints()))

    def on_map(self, xy, margin: float = 0.0) -> bool:
        return margin <= xy[0] <= self.size[0] - margin and margin <= xy[1] <= self.size[1] - margin

    def uniform_xy(self, margin: float) -> np.ndarray:
        margin = min(margin, 0.45 * min(self.size))
        return self.rng.uniform([margin, margin], [self.size[0] - margin, self.size[1] - margin])

    def room_for(self, thing: Thing, gap_m: float) -> bool:
        """The thing's footprints keep gap_m (shape to shape) from the others'."""
        new = thing.footprints(self.z, self.r)
        old = self.footprints()
        for a in new:
            for b in old:
                if float(np.min(b.distance(_outline(a)))) < gap_m or float(np.min(a.distance(_outline(b)))) < gap_m:
                    return False
        return True

    def add(self, kind: str, position, yaw: float, links, gap_m: float = GAP_M, force: bool = False) -> Thing | None:
        thing = Thing(
            f"{kind}{len(self.things)}",
            (_r(position[0]), _r(position[1])),
            _r(yaw),
            tuple(
                Link(
                    (_r(k.xy_m[0]), _r(k.xy_m[1])),
                    (_r(k.size_m[0]), _r(k.size_m[1]), _r(k.size_m[2])),
                    _r(k.yaw_rad),
                    _r(k.bottom_m),
                )
                for k in links
            ),
        )
        if not force and not self.room_for(thing, gap_m):
            return None
        self.things.append(thing)
        return thing

    def place(self, kind: str, links, margin: float = 0.8, gap_m: float = GAP_M, tries: int = 200) -> Thing:
        for _ in range(tries):
            thing = self.add(kind, self.uniform_xy(margin), float(self.rng.uniform(-math.pi, math.pi)), links, gap_m)
            if thing is not None:
                return thing
        raise _Retry(f"no room for a {kind}")

    # -- POIs and start -----------------------------------------------------------------------------
    def poi_ok(self, xy, clearance_m: float | None = None) -> bool:
        clearance_m = self.comfort + 0.1 if clearance_m is None else clearance_m
        return (
            self.on_map(xy)
            and self.clearance(xy) >= clearance_m
            and all(math.dist(xy, q) >= POI_SPACING_M for q in self.pois)
            and (self.start is None or math.dist(xy, self.start) >= POI_SPACING_M)
        )

    def add_poi(self, xy, clearance_m: float | None = None) -> bool:
        xy = (_r(xy[0]), _r(xy[1]))
        if not self.poi_ok(xy, clearance_m):
            return False
        self.pois.append(xy)
        return True

    def random_pois(self, n_total: int, margin: float = 0.4, tries: int = 600) -> None:
        for _ in range(tries):
            if len(self.pois) >= n_total:
                return
            self.add_poi(self.uniform_xy(margin))
        raise _Retry(f"could not place {n_total} POIs")

    def random_start(self, clearance_m: float = 0.8, tries: int = 600) -> None:
        for _ in range(tries):
            xy = self.uniform_xy(0.5)
            if self.clearance(xy) >= clearance_m and all(math.dist(xy, q) >= POI_SPACING_M for q in self.pois):
                self.start = (_r(xy[0]), _r(xy[1]))
                return
        raise _Retry("no room for the start")


def _box(size_xy, height: float = TALL_M, xy=(0.0, 0.0), yaw: float = 0.0, bottom: float = 0.0) -> Link:
    return Link((float(xy[0]), float(xy[1])), (float(size_xy[0]), float(size_xy[1]), float(height)), yaw, bottom)


def _ring(half_m: float, thickness_m: float = 0.2) -> list[Link]:
    """Four walls closing a square of inner half-width half_m around the URDF's origin."""
    h, t = half_m, thickness_m
    return [
        _box((2 * h + 2 * t, t), xy=(0.0, h + t / 2)),
        _box((2 * h + 2 * t, t), xy=(0.0, -h - t / 2)),
        _box((t, 2 * h), xy=(h + t / 2, 0.0)),
        _box((t, 2 * h), xy=(-h - t / 2, 0.0)),
    ]


def _rot(yaw: float, v) -> np.ndarray:
    c, s = math.cos(yaw), math.sin(yaw)
    return np.array([c * v[0] - s * v[1], s * v[0] + c * v[1]])


# --- the kinds -----------------------------------------------------------------------------------


def _round_pillars(d: _Draft, n_pois: int) -> None:
    """Octagonal pillars: two square boxes at 0 and 45 deg in one URDF (a user's cylinder)."""
    n = int(d.rng.integers(3, 7))
    for _ in range(n):
        w = float(d.rng.uniform(0.3, 0.6))
        d.place("pillar", [_box((w, w)), _box((w, w), yaw=math.pi / 4)], gap_m=GAP_M)
    d.claims.update(pillars=n)
    d.random_start()
    d.random_pois(n_pois)


def _odd_walls(d: _Draft, n_pois: int) -> None:
    """Thin walls at odd angles (not within 5 deg of a multiple of 15 deg)."""
    n = int(d.rng.integers(2, 4))
    angles = []
    for _ in range(n):
        for _ in range(200):
            yaw = float(d.rng.uniform(-math.pi / 2, math.pi / 2))
            if abs(math.degrees(yaw) / 15 - round(math.degrees(yaw) / 15)) * 15 > 5:
                break
        length, t = float(d.rng.uniform(2.5, 5.0)), float(d.rng.uniform(0.08, 0.15))
        for _ in range(200):
            if d.add("wall", d.uniform_xy(1.5), yaw, [_box((length, t))]) is not None:
                angles.append(_r(math.degrees(yaw)))
                break
        else:
            raise _Retry("no room for a thin wall")
    d.claims.update(wall_angles_deg=angles)
    d.random_start()
    d.random_pois(n_pois)


def _clutter(d: _Draft, n_pois: int) -> None:
    """Many small boxes of mixed heights (some flown over: below the start altitude - r)."""
    n = int(d.rng.integers(12, 21))
    placed = 0
    for _ in range(n):
        side = d.rng.uniform(0.15, 0.5, 2)
        height = TALL_M if d.rng.random() < 0.8 else float(d.rng.uniform(0.5, d.z - d.r - 0.2))
        try:
            d.place("crate", [_box(side, height)], margin=0.5, gap_m=1.1, tries=60)
            placed += 1
        except _Retry:
            break
    if placed < 10:
        raise _Retry("fewer than 10 crates fit")
    d.claims.update(crates=placed)
    d.random_start()
    d.random_pois(n_pois)


def _pocket(d: _Draft, n_pois: int) -> None:
    """A U of three links (fixed joints) and a POI at its bottom."""
    mouth, depth, t = float(d.rng.uniform(1.3, 1.8)), float(d.rng.uniform(1.5, 2.5)), float(d.rng.uniform(0.1, 0.3))
    # frame: the U opens towards +x; its bottom is the wall at x = 0
    links = [
        _box((t, mouth + 2 * t), xy=(t / 2, 0.0)),
        _box((depth, t), xy=(t + depth / 2, mouth / 2 + t / 2)),
        _box((depth, t), xy=(t + depth / 2, -mouth / 2 - t / 2)),
    ]
    for _ in range(200):
        yaw = float(d.rng.uniform(-math.pi, math.pi))
        pos = d.uniform_xy(1.0)
        thing = Thing("probe", (float(pos[0]), float(pos[1])), yaw, tuple(links))
        mouth_xy = np.asarray(pos) + _rot(yaw, (t + depth + 1.0, 0.0))
        corners_ok = all(d.on_map(c, 0.3) for fp in thing.footprints(d.z, d.r) for c in fp.corners())
        if corners_ok and d.on_map(mouth_xy, 0.5):
            break
    else:
        raise _Retry("no room for the pocket")
    u = d.add("pocket", pos, yaw, links, force=True)
    assert u is not None
    bottom = np.asarray(u.position_xy) + _rot(u.yaw_rad, (t + float(d.rng.uniform(0.5, 0.7)), 0.0))
    if not d.add_poi(bottom, clearance_m=d.comfort):
        raise _Retry("the pocket's POI does not fit")
    d.claims.update(mouth_m=_r(mouth), depth_m=_r(depth), pocket_poi=f"P{len(d.pois)}")
    d.random_start()
    d.random_pois(n_pois)


def _narrow_gap(d: _Draft, n_pois: int) -> None:
    """A wall across the map (border to border, one URDF of two links) with one gap just wider
    than twice the comfortable clearance; POIs on both sides."""
    gap = float(d.rng.uniform(2 * d.comfort + 0.08, 2 * d.comfort + 0.3))
    t = float(d.rng.uniform(0.1, 0.25))
    across_x = bool(d.rng.random() < 0.5)  # the wall runs along y at x = c (splitting x)
    span = d.size[1] if across_x else d.size[0]
    c = float(d.rng.uniform(0.35, 0.65)) * (d.size[0] if across_x else d.size[1])
    g0 = float(d.rng.uniform(1.0, span - 1.0 - gap))
    a, b = g0, span - g0 - gap  # lengths of the two pieces, border to gap
    if across_x:
        links = [_box((t, a), xy=(0.0, a / 2)), _box((t, b), xy=(0.0, g0 + gap + b / 2))]
        pos = (c, 0.0)
    else:
        links = [_box((a, t), xy=(a / 2, 0.0)), _box((b, t), xy=(g0 + gap + b / 2, 0.0))]
        pos = (0.0, c)
    d.add("gapwall", pos, 0.0, links, force=True)
    d.claims.update(gap_m=_r(gap), wall_at_m=_r(c), across="x" if across_x else "y")
    d.random_start()
    side = (lambda xy: xy[0] > c) if across_x else (lambda xy: xy[1] > c)
    start_side = side(d.start)
    for _ in range(600):  # the far side first: at least two POIs there
        if sum(side(p) != start_side for p in d.pois) >= 2:
            break
        xy = d.uniform_xy(0.4)
        if side(xy) != start_side:
            d.add_poi(xy)
    else:
        raise _Retry("no POIs beyond the gap")
    d.random_pois(n_pois)


def _border_touch(d: _Draft, n_pois: int) -> None:
    """Boxes touching or crossing the map's edge (a user's box half outside the map)."""
    n = int(d.rng.integers(2, 5))
    for _ in range(n):
        for _ in range(200):
            sx, sy = d.rng.uniform(0.5, 2.5, 2)
            edge = int(d.rng.integers(4))
            out = float(d.rng.uniform(-0.3, 0.5))  # > 0: part of the box outside the map
            along = float(d.rng.uniform(0.8, (d.size[1] if edge < 2 else d.size[0]) - 0.8))
            xy = [
                (sx / 2 - out, along),
                (d.size[0] - sx / 2 + out, along),
                (along, sy / 2 - out),
                (along, d.size[1] - sy / 2 + out),
            ][edge]
            if d.add("edgebox", xy, 0.0, [_box((sx, sy))]) is not None:
                break
        else:
            raise _Retry("no room for a box on the edge")
    d.random_start()
    d.random_pois(n_pois)


def _corner_poi(d: _Draft, n_pois: int) -> None:
    """Boxes with a POI off a corner, on the diagonal, 0.45-0.75 m from it."""
    for _ in range(int(d.rng.integers(1, 4))):
        d.place("box", [_box(d.rng.uniform(0.8, 2.5, 2))], margin=1.5, gap_m=1.6)
    names = []
    for thing in d.things:
        fp = thing.footprints(d.z, d.r)[0]
        k = int(d.rng.integers(4))
        corner = fp.corners()[k]
        out = corner - np.asarray(fp.center_xy)
        xy = corner + out / np.linalg.norm(out) * float(d.rng.uniform(0.45, 0.75))
        if d.add_poi(xy, clearance_m=0.45):
            names.append(f"P{len(d.pois)}")
    if not names:
        raise _Retry("no corner POI fits")
    d.claims.update(corner_pois=names)
    d.random_start()
    d.random_pois(n_pois)


def _facing_wall(d: _Draft, n_pois: int) -> None:
    """A wall, and the start 0.5-1.0 m in front of it heading at it (some other boxes)."""
    length, t = float(d.rng.uniform(3.0, 6.0)), float(d.rng.uniform(0.1, 0.3))
    wall = d.place("wall", [_box((length, t))], margin=2.0)
    gap = float(d.rng.uniform(0.5, 1.0))
    normal_yaw = wall.yaw_rad + math.pi / 2 * float(d.rng.choice([-1.0, 1.0]))
    along = float(d.rng.uniform(-0.35, 0.35)) * length
    xy = np.asarray(wall.position_xy) + _rot(wall.yaw_rad, (along, 0.0)) + _rot(normal_yaw, (t / 2 + gap, 0.0))
    if not d.on_map(xy, 0.5):
        raise _Retry("the start in front of the wall is off the map")
    d.start = (_r(xy[0]), _r(xy[1]))
    d.yaw = _r(math.remainder(normal_yaw + math.pi, 2 * math.pi))  # heading at the wall
    for _ in range(int(d.rng.integers(0, 3))):
        try:
            d.place("box", [_box(d.rng.uniform(0.5, 1.5, 2))], tries=40)
        except _Retry:
            break
    if d.clearance(d.start) < gap - 1e-3:
        raise _Retry("a box came closer to the start than the wall")
    d.claims.update(start_gap_m=_r(gap), heading_rad=d.yaw)
    d.random_pois(n_pois)


def _long_map(d: _Draft, n_pois: int) -> None:
    """Boxes and a wall on a long narrow map (drawn by `_size`)."""
    for _ in range(int(d.rng.integers(2, 5))):
        d.place("box", [_box(d.rng.uniform(0.4, 1.5, 2))], margin=1.0)
    d.random_start()
    d.random_pois(n_pois)


def _big_map(d: _Draft, n_pois: int) -> None:
    """A large map with a few boxes, a U and a wall, POIs far apart."""
    for _ in range(int(d.rng.integers(3, 7))):
        d.place("box", [_box(d.rng.uniform(0.5, 3.0, 2))], margin=1.5)
    d.place("wall", [_box((float(d.rng.uniform(4.0, 8.0)), 0.2))], margin=3.0)
    d.random_start()
    d.random_pois(n_pois)


def _square(lo: float, hi: float) -> Callable[[np.random.Generator], tuple[float, float]]:
    def draw(rng: np.random.Generator) -> tuple[float, float]:
        s = float(rng.uniform(lo, hi))
        return s, s

    return draw


def _rect(rng: np.random.Generator) -> tuple[float, float]:
    w = rng.uniform(7.0, 14.0, 2)
    return float(w[0]), float(w[1])


def _long(rng: np.random.Generator) -> tuple[float, float]:
    long, short = float(rng.uniform(16.0, 24.0)), float(rng.uniform(5.0, 7.0))
    return (long, short) if rng.random() < 0.5 else (short, long)


#: kind -> (what it builds, map size drawer, builder, POIs).
KINDS: dict[
    str, tuple[str, Callable[[np.random.Generator], tuple[float, float]], Callable[[_Draft, int], None], int]
] = {
    "round-pillars": ("3-6 octagonal pillars 0.3-0.6 m across (two boxes at 0 and 45 deg)", _rect, _round_pillars, 5),
    "odd-walls": ("2-3 walls 0.08-0.15 m thin, 2.5-5 m long, at odd angles", _rect, _odd_walls, 5),
    "clutter": ("10-20 crates 0.15-0.5 m, some low enough to fly over", _square(8.0, 12.0), _clutter, 6),
    "pocket": ("a U of three links, mouth 1.3-1.8 m, 1.5-2.5 m deep, a POI at its bottom", _rect, _pocket, 4),
    "narrow-gap": ("a wall across the map with one gap 1.08-1.3 m wide, POIs beyond it", _rect, _narrow_gap, 5),
    "border-touch": ("boxes touching or crossing the map's edge", _rect, _border_touch, 5),
    "corner-poi": ("a POI 0.45-0.75 m off a box's corner, on its diagonal", _rect, _corner_poi, 5),
    "facing-wall": ("the start 0.5-1 m in front of a wall, heading at it", _rect, _facing_wall, 4),
    "long-map": ("a 16-24 x 5-7 m map with boxes", _long, _long_map, 6),
    "big-map": ("a 20-30 m square map with boxes and a wall", _square(20.0, 30.0), _big_map, 6),
}


#: `big_map_world`'s ranges when a side or POI count is not given: map side, m, and POIs
BIG_MAP_SIDE_M = (15.0, 40.0)
BIG_MAP_POIS = (3, 10)


def big_map_world(
    seed: int,
    out_dir: str | Path,
    side_m: float | None = None,
    n_pois: int | None = None,
    max_tries: int = DEFAULT_TRIES,
) -> Scenario:
    """A `big-map` world (boxes, a wall, POIs far apart, each with its own gains) on a square map
    of side `side_m` with `n_pois` POIs, written into out_dir and loaded with no warning.

    The family behind `tests/test_starved.py` (docs/safety.md, "Big maps: a POI that starved"):
    None draws the side uniformly in BIG_MAP_SIDE_M and the POI count in BIG_MAP_POIS from the
    seed, so one seed is one world. The `big-map` kind of KINDS is the 20-30 m, 6-POI case.
    """
    _check("big-map", seed, KINDS)
    rng = np.random.default_rng([int(seed), 7919, 104723])
    side = float(rng.uniform(*BIG_MAP_SIDE_M)) if side_m is None else float(side_m)
    n = int(rng.integers(BIG_MAP_POIS[0], BIG_MAP_POIS[1] + 1)) if n_pois is None else int(n_pois)
    if not (side >= 5.0 and math.isfinite(side)):
        raise ValueError(f"side_m must be a finite side of at least 5 m, got {side_m!r}")
    if n < 1:
        raise ValueError(f"n_pois must be at least 1, got {n_pois!r}")
    spec = (KINDS["big-map"][0], _square(side, side), _big_map, n)
    name = f"user-big-map-s{side:.0f}-n{n}-{int(seed):03d}"
    scenario, problem = _first_accepted(
        lambda: dataclasses.replace(_draw("big-map", seed, rng, max_tries, spec), name=name), out_dir, max_tries
    )
    if scenario is None:
        raise UserWorldError(
            f"no big map (side {side} m, {n} POIs) from seed {seed} passed the loader's check: {problem}"
        )
    return scenario


def _first_accepted(make_world, out_dir: str | Path, max_tries: int) -> tuple[Scenario | None, str]:
    """Draw (`make_world()`), write into out_dir and load, up to max_tries times: the first world
    the loader accepts with no warning, or None and the last problem it named."""
    problem = ""
    for _ in range(max_tries):
        world = make_world()
        for stale in Path(out_dir).glob("*.urdf") if Path(out_dir).is_dir() else ():
            stale.unlink()
        path = write_user_world(world, out_dir)
        try:
            scenario = load_scenario(path)
        except ScenarioError as err:
            problem = str(err)
            continue
        if scenario.warnings:
            problem = scenario.warnings[0]
            continue
        return scenario, ""
    return None, problem


def draw(kind: str, seed: int, max_tries: int = DEFAULT_TRIES) -> UserWorld:
    """Draw a user-style world of `kind` (see KINDS) from `seed` (geometry only, not yet checked
    by the loader: `user_world` writes and checks it)."""
    _check(kind, seed, KINDS)
    return _draw(kind, seed, np.random.default_rng([int(seed), 7919, list(KINDS).index(kind)]), max_tries)


def _check(kind: str, seed: int, kinds) -> None:
    check_choice(kind, tuple(kinds), "user world kind" if kinds is KINDS else "bad world kind")
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ValueError(f"seed must be a non-negative integer, got {seed!r}")


def _draw(kind: str, seed: int, rng: np.random.Generator, max_tries: int, spec=None) -> UserWorld:
    _, size_of, build, n_pois = KINDS[kind] if spec is None else spec
    problem = ""
    for attempt in range(1, max_tries + 1):
        d = _Draft(rng, size_of(rng))
        try:
            build(d, n_pois)
        except _Retry as why:
            problem = str(why)
            continue
        assert d.start is not None, f"user world kind {kind!r} drew no start"
        pois = tuple(
            PoiSpec(
                f"P{i + 1}",
                xy,
                _r(rng.uniform(0.5, 2.0)),
                _r(rng.uniform(1.5, 5.0)),
                _r(rng.uniform(0.7, 1.5)),
                "auto" if rng.random() < 0.5 else 10.0,
                _r(rng.uniform(0.0, 0.8)),
            )
            for i, xy in enumerate(d.pois)
        )
        return UserWorld(
            kind,
            int(seed),
            f"user-{kind}-{int(seed):03d}",
            d.size,
            (d.start[0], d.start[1], d.z),
            d.yaw,
            tuple(d.things),
            pois,
            d.claims,
            attempt,
        )
    raise UserWorldError(f"could not draw a '{kind}' user world from seed {seed} in {max_tries} tries: {problem}")


# ================================================================================================
# Files, as a user writes them
# ================================================================================================
def _f(v: float) -> str:
    return f"{v:g}"


def urdf_text(thing: Thing) -> str:
    """The URDF of a thing: the first link is the root, the others hang off it by fixed joints
    carrying their placement (as a user composes a U from three boards)."""
    lines = ['<?xml version="1.0"?>', f'<robot name="{thing.name}">']
    for i, link in enumerate(thing.links):
        name = "base" if i == 0 else f"part{i}"
        z = link.bottom_m + link.size_m[2] / 2
        size = " ".join(_f(v) for v in link.size_m)
        if i == 0:
            origin = f'<origin xyz="{_f(link.xy_m[0])} {_f(link.xy_m[1])} {_f(z)}" rpy="0 0 {_f(link.yaw_rad)}"/>'
        else:
            origin = f'<origin xyz="0 0 {_f(z)}" rpy="0 0 0"/>'
        lines += [
            f'  <link name="{name}">',
            '    <inertial><mass value="0"/><inertia ixx="0" ixy="0" ixz="0" iyy="0" iyz="0" izz="0"/></inertial>',
            f'    <collision>{origin}<geometry><box size="{size}"/></geometry></collision>',
            f'    <visual>{origin}<geometry><box size="{size}"/></geometry></visual>',
            "  </link>",
        ]
        if i:
            lines += [
                f'  <joint name="fix{i}" type="fixed">',
                f'    <parent link="base"/><child link="{name}"/>',
                f'    <origin xyz="{_f(link.xy_m[0])} {_f(link.xy_m[1])} 0" rpy="0 0 {_f(link.yaw_rad)}"/>',
                "  </joint>",
            ]
    lines.append("</robot>")
    return "\n".join(lines) + "\n"


def toml_text(world: UserWorld) -> str:
    """The scenario file a user would write for the world (no floor URDF, no [params])."""
    lines = [
        f"# A user-style world (sandbox.userworlds): kind '{world.kind}', seed {world.seed}.",
        f"# Claims: {world.claims}",
        f'name = "{world.name}"',
        f"description = \"user-style '{world.kind}' world, seed {world.seed}\"",
        "duration_s = 90.0",
        "",
        "[map]",
        f"size_m = [{_f(world.map_size_m[0])}, {_f(world.map_size_m[1])}]",
        "",
        "[start]",
        f"xyz_m = [{', '.join(_f(v) for v in world.start_xyz_m)}]",
        f"yaw_rad = {_f(world.start_yaw_rad)}",
    ]
    for p in world.pois:
        l_max = '"auto"' if p.l_max == "auto" else _f(float(p.l_max))
        lines += [
            "",
            "[[pois]]",
            f'name = "{p.name}"',
            f"xy_m = [{_f(p.xy_m[0])}, {_f(p.xy_m[1])}]",
            f"k_inc = {_f(p.k_inc)}",
            f"k_dec = {_f(p.k_dec)}",
            f"k_sigma = {_f(p.k_sigma)}",
            f"l_max_m = {l_max}",
            f"xi0 = {_f(p.xi0)}",
        ]
    for t in world.things:
        lines += [
            "",
            "[[obstacles]]",
            f'urdf = "{t.name}.urdf"',
            f"position_m = [{_f(t.position_xy[0])}, {_f(t.position_xy[1])}, 0]",
            f"yaw_rad = {_f(t.yaw_rad)}",
        ]
    lines += ["", "[controller]", 'name = "nmpc"']
    return "\n".join(lines) + "\n"


def write_user_world(world: UserWorld, out_dir: str | Path) -> Path:
    """Write the world's TOML and URDFs into out_dir (created); return the TOML's path."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    for t in world.things:
        (out / f"{t.name}.urdf").write_text(urdf_text(t))
    path = out / f"{world.name}.toml"
    path.write_text(toml_text(world))
    return path


def user_world(kind: str, seed: int, out_dir: str | Path, max_tries: int = DEFAULT_TRIES) -> Scenario:
    """Draw a world of `kind` from `seed`, write it into out_dir and load it: the first draw the
    loader accepts with no warning (raises UserWorldError naming the last problem otherwise)."""
    _check(kind, seed, KINDS)
    rng = np.random.default_rng([int(seed), 7919, list(KINDS).index(kind)])
    scenario, problem = _first_accepted(lambda: _draw(kind, seed, rng, max_tries), out_dir, max_tries)
    if scenario is None:
        raise UserWorldError(
            f"no '{kind}' user world from seed {seed} passed the loader's check in {max_tries} draws: {problem}"
        )
    return scenario


def user_family(out_dir: str | Path, seeds=range(2), kinds=None) -> list[Scenario]:
    """Every kind (default all of KINDS) for every seed, in out_dir/<name>/, kind-major order."""
    kinds = tuple(KINDS) if kinds is None else tuple(kinds)
    return [
        user_world(kind, int(seed), Path(out_dir) / f"user-{kind}-{int(seed):03d}") for kind in kinds for seed in seeds
    ]


# ================================================================================================
# Worlds a user gets wrong
# ================================================================================================
@dataclass(frozen=True)
class BadWorld:
    """A world with one mistake: the TOML to load, and what the loader must say about it.

    refused: True when `load_scenario` must raise ScenarioError; False when it loads with a
    warning. fragments: pieces of the message (the key path first), all of which it must hold.
    """

    kind: str
    seed: int
    path: Path
    refused: bool
    fragments: tuple[str, ...]


def _clean(seed: int, kind: str) -> tuple[_Draft, np.random.Generator]:
    """A plain valid world (2-3 boxes, 3 POIs) to put one mistake into."""
    rng = np.random.default_rng([int(seed), 104729, list(BAD_KINDS).index(kind)])
    for _ in range(DEFAULT_TRIES):
        d = _Draft(rng, _rect(rng))
        try:
            for _ in range(int(rng.integers(2, 4))):
                d.place("box", [_box(rng.uniform(0.8, 2.0, 2))], margin=1.5, gap_m=1.5)
            d.random_start(clearance_m=1.0)
            d.random_pois(3)
        except _Retry:
            continue
        return d, rng
    raise UserWorldError(f"could not draw a clean world for the bad kind '{kind}' from seed {seed}")


def _xy(v) -> tuple[float, float]:
    return (_r(v[0]), _r(v[1]))


def _inside(d: _Draft, thing: Thing, depth: tuple[float, float]) -> np.ndarray:
    """A point of thing's first link's footprint, at a local offset scaled by depth in [-1, 1]."""
    c, h, yaw, _ = thing.world_links()[0]
    return np.asarray(c) + _rot(yaw, (depth[0] * h[0], depth[1] * h[1]))


def _bad(kind: str, seed: int, out_dir: Path) -> BadWorld:
    d, rng = _clean(seed, kind)
    k = int(rng.integers(len(d.things)))
    thing = d.things[k]
    p = int(rng.integers(len(d.pois)))
    # (file, old, new): one text replacement in the written TOML ("toml") or the thing's URDF ("urdf")
    edit: tuple[str, str, str] | None = None
    refused, fragments = True, ()  # type: tuple[bool, tuple[str, ...]]
    name = f"P{p + 1}"
    if kind == "poi-inside":
        d.pois[p] = _xy(_inside(d, thing, tuple(rng.uniform(-0.8, 0.8, 2))))
        fragments = (
            f"pois[{p}].xy_m",
            f"POI '{name}'",
            "is inside",
            f"obstacles[{k}] ({thing.name}.urdf)",
            "move the POI",
        )
    elif kind == "poi-too-close":
        c, h, yaw, _ = thing.world_links()[0]
        gap = float(rng.uniform(0.05, 0.3))
        d.pois[p] = _xy(np.asarray(c) + _rot(yaw, (h[0] + gap, 0.0)))
        fragments = (f"pois[{p}].xy_m", "closer than the drone's collision radius 0.375 m", "move the POI at least")
    elif kind == "start-inside":
        d.start = _xy(_inside(d, thing, tuple(rng.uniform(-0.8, 0.8, 2))))
        fragments = ("start.xyz_m", "is inside", f"obstacles[{k}] ({thing.name}.urdf)", "move the start at least")
    elif kind == "urdf-missing":
        missing = thing.name
        edit = ("toml", f'urdf = "{missing}.urdf"', f'urdf = "{missing}_typo.urdf"')
        fragments = (f"obstacles[{k}].urdf", "URDF file not found", f"{missing}_typo.urdf")
    elif kind == "zero-size":
        axis = int(rng.integers(3))
        size = list(thing.links[0].size_m)
        size[axis] = 0.0
        d.things[k] = Thing(thing.name, thing.position_xy, thing.yaw_rad, (_box(size[:2], size[2]),))
        fragments = (f"obstacles[{k}].urdf", "<box size> must be positive")
    elif kind == "nan-position":
        axis = int(rng.integers(2))
        pos = thing.position_xy
        edit = (
            "toml",
            f"position_m = [{_f(pos[0])}, {_f(pos[1])}, 0]",
            f"position_m = [{'nan' if axis == 0 else _f(pos[0])}, {'nan' if axis == 1 else _f(pos[1])}, 0]",
        )
        fragments = (f"obstacles[{k}].position_m[{axis}]", "must be a finite number")
    elif kind == "nan-poi":
        xy = d.pois[p]
        edit = ("toml", f"xy_m = [{_f(xy[0])}, {_f(xy[1])}]", f"xy_m = [{_f(xy[0])}, nan]")
        fragments = (f"pois[{p}].xy_m[1]", "must be a finite number")
    elif kind == "nan-urdf":
        edit = ("urdf", '<box size="', '<box size="nan ')
        fragments = (f"obstacles[{k}].urdf", "<box size> must hold 3 numbers")
    elif kind == "cylinder":
        edit = ("urdf", '<geometry><box size="', '<geometry><cylinder radius="0.4" length="3" x="')
        fragments = (f"obstacles[{k}].urdf", "<cylinder> collision geometry", "only <box> is supported")
    elif kind == "rolled-box":
        edit = ("urdf", 'rpy="0 0 ', 'rpy="0.2 0 ')
        fragments = (f"obstacles[{k}].urdf", "has roll 0.2", "only yaw rotations are supported")
    elif kind == "start-altitude":
        d.z = _r(float(rng.choice([rng.uniform(0.3, 1.4), rng.uniform(2.9, 4.0)])))
        fragments = ("start.xyz_m", f"start z = {_f(d.z)} m is outside bounds.z_m [1.5, 2.8]")
    elif kind == "poi-off-map":
        d.pois[p] = (_r(d.size[0] + rng.uniform(0.2, 3.0)), d.pois[p][1])
        fragments = (f"pois[{p}].xy_m", "lies outside the map", "enlarge map.size_m")
    elif kind == "one-unreachable":
        # a closed ring of four walls around POI p
        cx, cy = d.pois[p]
        ring = _ring(float(rng.uniform(0.6, 1.0)))
        ring_thing = d.add("ring", (cx, cy), float(rng.uniform(-math.pi, math.pi)), ring, force=True)
        assert ring_thing is not None
        if d.clearance(d.start) < 0.6 or any(d.clearance(q) < 0.6 for q in d.pois):
            return _bad(kind, seed + 1000, out_dir)  # the ring came too close to the rest: another draw
        refused = False
        fragments = (f"pois[{p}].xy_m", f"POI '{name}'", "cannot be reached", f"({ring_thing.name}.urdf)", "open a gap")
    elif kind == "all-unreachable":
        # a closed ring of four walls around the start
        cx, cy = d.start  # type: ignore[misc]
        ring = _ring(float(rng.uniform(0.7, 1.0)))
        d.add("pen", (cx, cy), float(rng.uniform(-math.pi, math.pi)), ring, force=True)
        if any(d.clearance(q) < 0.6 for q in d.pois):
            return _bad(kind, seed + 1000, out_dir)
        refused = False  # a world with no POI to reach is warned, not refused (its run says it did not patrol)
        fragments = tuple(f"pois[{i}].xy_m: POI 'P{i + 1}' at" for i in range(len(d.pois))) + ("cannot be reached",)
    elif kind == "obstacle-off-map":
        far = (_r(d.size[0] + rng.uniform(5.0, 50.0)), _r(rng.uniform(0.0, d.size[1])))
        d.things[k] = Thing(thing.name, far, thing.yaw_rad, thing.links)
        refused = False
        fragments = (f"obstacles[{k}].position_m", "lies wholly outside the map", "plays no part")
    else:  # pragma: no cover - BAD_KINDS lists the kinds above
        raise AssertionError(kind)
    assert d.start is not None
    world = UserWorld(
        kind,
        int(seed),
        f"bad-{kind}-{int(seed):03d}",
        d.size,
        (d.start[0], d.start[1], d.z),
        d.yaw,
        tuple(d.things),
        tuple(PoiSpec(f"P{i + 1}", xy, 1.0, 3.0, 1.0, 10.0, 0.2) for i, xy in enumerate(d.pois)),
    )
    path = write_user_world(world, out_dir)
    if edit is not None:
        target = path if edit[0] == "toml" else path.parent / f"{thing.name}.urdf"
        text = target.read_text()
        assert edit[1] in text, f"bad world '{kind}': the text to replace is not in {target.name}"
        target.write_text(text.replace(edit[1], edit[2], 1))
    return BadWorld(kind, int(seed), path, refused, fragments)


#: kind -> what the mistake is (BadWorld says what the loader must answer).
BAD_KINDS: dict[str, str] = {
    "poi-inside": "a POI inside a box",
    "poi-too-close": "a POI 0.05-0.3 m from a box (inside the drone's collision radius)",
    "start-inside": "the start inside a box",
    "urdf-missing": "an [[obstacles]] entry naming a URDF that is not there",
    "zero-size": "a box of zero size along one axis",
    "nan-position": "nan in an obstacle's position_m",
    "nan-poi": "nan in a POI's xy_m",
    "nan-urdf": "nan in a URDF's <box size>",
    "cylinder": "a <cylinder> collision (only boxes are supported)",
    "rolled-box": "a collision box rolled 0.2 rad",
    "start-altitude": "the start below or above bounds.z_m",
    "poi-off-map": "a POI outside the map",
    "one-unreachable": "a POI inside a closed ring of walls (warned: never visited)",
    "all-unreachable": "the start inside a closed ring of walls: no POI reachable (warned for each)",
    "obstacle-off-map": "an obstacle placed wholly outside the map (warned)",
}


def bad_world(kind: str, seed: int, out_dir: str | Path) -> BadWorld:
    """Write a world with the mistake `kind` (see BAD_KINDS) drawn from `seed` into out_dir."""
    _check(kind, seed, BAD_KINDS)
    return _bad(kind, int(seed), Path(out_dir))
