"""Grid planning around grown obstacles: occupancy and geodesic distance fields.

`OccupancyGrid.build(footprints, x_range, y_range, clearance_m)` lays square cells (default
0.1 m) over the region the drone's centre may occupy (the map bounds) and marks a cell free
when its centre is at least clearance_m (Euclidean) from every footprint: the configuration
space of a round drone of that radius (the footprints are open sets, so a centre exactly at
clearance_m is free, as in `sandbox.geometry`).

`distance_field(grid, goal_xy)` is the geodesic distance (m) from a goal to every free cell:
Dijkstra on the grid with a 16-cell neighbourhood (the 8 neighbours plus the 8 knight moves),
a move allowed only when every cell its segment touches is free (no corner cutting), so the
cells it reaches are the goal's 4-connected component (`OccupancyGrid.labels`, which the world
check uses for reachability). It is the cost-to-go of a
shortest obstacle-avoiding path, and `DistanceField.at(points)` interpolates it anywhere.

Accuracy. The 16-neighbourhood's paths are at most `NEIGHBOURHOOD_ERROR[16]` (2.75 %) longer
than the straight line in free space (worst at atan(0.236) = 13.3 deg off a grid axis); 8 gives
8.24 %, 32 (adding (3, 1), (3, 2) moves) 1.2 %. Near obstacles the path hugs cell centres,
within one cell (cell_m) of the true boundary of the grown obstacle. The field is therefore an
estimate with an error of a few percent plus about a cell; `tests/test_geometry.py` measures it
against the straight line and a hand-computed detour.

Speed: a 10 x 10 m map at 0.1 m (10^4 cells) builds its grid in about 1 ms and its move graph
plus one field in about 10 ms (scipy.sparse.csgraph); its components in under 1 ms.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass
from functools import cached_property
from typing import ClassVar

import numpy as np
from scipy.sparse import coo_matrix, csr_matrix
from scipy.sparse.csgraph import dijkstra

from sandbox.geometry import Footprint
from sandbox.options import check_choice

#: Moves of each neighbourhood (one of each +- pair; edges are undirected).
MOVES = {
    8: ((1, 0), (0, 1), (1, 1), (1, -1)),
    16: ((1, 0), (0, 1), (1, 1), (1, -1), (2, 1), (1, 2), (2, -1), (1, -2)),
    32: (
        (1, 0),
        (0, 1),
        (1, 1),
        (1, -1),
        (2, 1),
        (1, 2),
        (2, -1),
        (1, -2),
        (3, 1),
        (1, 3),
        (3, -1),
        (1, -3),
        (3, 2),
        (2, 3),
        (3, -2),
        (2, -3),
    ),
}


def _worst_ratio(moves) -> float:
    """Largest (path length / straight line) of a free-space grid path built from `moves`: a
    straight line between two consecutive move directions u, v is flown as a u + b v (a, b >= 0)."""
    vectors = sorted(set(moves) | {(-a, -b) for a, b in moves}, key=lambda v: math.atan2(v[1], v[0]))
    worst = 1.0
    for u, v in zip(vectors, vectors[1:] + vectors[:1], strict=True):
        lo, hi = math.atan2(u[1], u[0]), math.atan2(v[1], v[0])
        hi += 2 * math.pi if hi <= lo else 0.0
        theta = np.linspace(lo, hi, 2001)
        coef = np.linalg.solve(np.array([u, v], dtype=float).T, np.array([np.cos(theta), np.sin(theta)]))
        worst = max(worst, float(np.max(coef[0] * math.hypot(*u) + coef[1] * math.hypot(*v))))
    return worst


#: Worst free-space overestimate factor of each neighbourhood (8: 1.0824, 16: 1.0275, 32: ~1.012).
NEIGHBOURHOOD_ERROR = {n: _worst_ratio(m) for n, m in MOVES.items()}


def _crossed_cells(move: tuple[int, int]) -> list[tuple[int, int]]:
    """Cells (dx, dy) the segment from (0, 0) to `move` touches, endpoints excluded: dense
    samples, each counted in every cell within 1e-3 cell of it, so a segment through a cell
    corner counts all the cells meeting there (no corner cutting: a diagonal move needs both
    orthogonal neighbours free). A path of such moves is then also a 4-connected chain of free
    cells, so the field's reachable cells are the start's 4-connected component."""
    t = (np.arange(4001)) / 4000
    pts = np.outer(t, move)
    cells = set()
    for ex in (-1e-3, 1e-3):
        for ey in (-1e-3, 1e-3):
            cells |= set(map(tuple, np.floor(pts + 0.5 + [ex, ey]).astype(int)))
    return sorted((int(x), int(y)) for x, y in cells if (x, y) not in ((0, 0), tuple(move)))


#: The cells crossed by each move, computed once.
CROSSED = {move: _crossed_cells(move) for move in MOVES[32]}


@dataclass(frozen=True)
class OccupancyGrid:
    """Square cells over a rectangle; `free[iy, ix]` when the cell centre is clear.

    Attributes
    ----------
    origin_xy : (float, float)
        Lower-left corner of the covered rectangle, m; cell (iy, ix) is centred at
        origin + ((ix + 0.5) cell_m, (iy + 0.5) cell_m).
    cell_m : float
        Cell side, m.
    free : ndarray of bool, (ny, nx)
        Cell centre at least clearance_m from every footprint.
    clearance_m : float
        The clearance the grid was built with, m.
    neighbourhood : int
        8, 16 or 32: the moves of `distance_field`.
    signed_distance_m : ndarray (ny, nx)
        Signed Euclidean distance (m) from each cell centre to the nearest footprint (negative
        inside one, inf with none): the map `with_clearance` thresholds again.
    """

    origin_xy: tuple[float, float]
    cell_m: float
    free: np.ndarray
    clearance_m: float
    neighbourhood: int = 16
    signed_distance_m: np.ndarray | None = None  # (ny, nx): cell centre to the nearest footprint

    @classmethod
    def build(
        cls,
        footprints: Iterable[Footprint],
        x_range_m: tuple[float, float],
        y_range_m: tuple[float, float],
        clearance_m: float,
        cell_m: float = 0.1,
        neighbourhood: int = 16,
    ) -> OccupancyGrid:
        """The grid over [x0, x1] x [y0, y1] (m), cells free at clearance_m from every footprint."""
        check_choice(neighbourhood, tuple(MOVES), "OccupancyGrid neighbourhood")
        if not cell_m > 0 or clearance_m < 0:
            raise ValueError(f"cell_m must be > 0 and clearance_m >= 0, got {cell_m} and {clearance_m}")
        (x0, x1), (y0, y1) = x_range_m, y_range_m
        if not (x1 > x0 and y1 > y0):
            raise ValueError(f"empty region x {x_range_m}, y {y_range_m}")
        nx, ny = max(math.ceil((x1 - x0) / cell_m - 1e-9), 1), max(math.ceil((y1 - y0) / cell_m - 1e-9), 1)
        grid = cls(
            (float(x0), float(y0)), float(cell_m), np.ones((ny, nx), dtype=bool), float(clearance_m), neighbourhood
        )
        centres = grid.centres().reshape(-1, 2)
        sd = np.full(len(centres), np.inf)
        for fp in footprints:
            sd = np.minimum(sd, np.asarray(fp.signed_distance(centres)))
        return grid.with_clearance(clearance_m, sd.reshape(ny, nx))

    def with_clearance(self, clearance_m: float, signed_distance_m: np.ndarray | None = None) -> OccupancyGrid:
        """The same cells over the same footprints, free at another clearance (m)."""
        sd = self.signed_distance_m if signed_distance_m is None else signed_distance_m
        if sd is None:
            raise ValueError("this grid holds no signed distances: build it with OccupancyGrid.from_footprints")
        if clearance_m < 0:
            raise ValueError(f"clearance_m must be >= 0, got {clearance_m}")
        return OccupancyGrid(self.origin_xy, self.cell_m, sd >= clearance_m, float(clearance_m), self.neighbourhood, sd)

    def bilinear_cells(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """For planar points (n, 2), m: the lower-left cell (ix0, iy0) of the four cell centres
        around each point (clipped to the grid) and the fractions (tx, ty) in [0, 1] towards the
        next ones, for bilinear interpolation between cell centres."""
        ny, nx = self.free.shape
        fx = (points[:, 0] - self.origin_xy[0]) / self.cell_m - 0.5
        fy = (points[:, 1] - self.origin_xy[1]) / self.cell_m - 0.5
        ix0 = np.clip(np.floor(fx).astype(int), 0, max(nx - 2, 0))
        iy0 = np.clip(np.floor(fy).astype(int), 0, max(ny - 2, 0))
        return ix0, iy0, np.clip(fx - ix0, 0.0, 1.0), np.clip(fy - iy0, 0.0, 1.0)

    @property
    def shape(self) -> tuple[int, int]:
        """The grid's (ny, nx) cell counts."""
        return self.free.shape

    def centres(self) -> np.ndarray:
        """Cell centres (ny, nx, 2), m."""
        ny, nx = self.free.shape
        xs = self.origin_xy[0] + (np.arange(nx) + 0.5) * self.cell_m
        ys = self.origin_xy[1] + (np.arange(ny) + 0.5) * self.cell_m
        return np.stack(np.meshgrid(xs, ys), axis=-1)

    def cell_of(self, points) -> np.ndarray:
        """(n, 2) integer (iy, ix) of the cells holding the points (clamped to the grid)."""
        p = np.asarray(points, dtype=float).reshape(-1, 2)
        ny, nx = self.free.shape
        ix = np.clip(np.floor((p[:, 0] - self.origin_xy[0]) / self.cell_m).astype(int), 0, nx - 1)
        iy = np.clip(np.floor((p[:, 1] - self.origin_xy[1]) / self.cell_m).astype(int), 0, ny - 1)
        return np.column_stack([iy, ix])

    @cached_property
    def labels(self) -> np.ndarray:
        """(ny, nx) int: the 4-connected component of every free cell (1, 2, ...; 0 blocked).
        Two free cells are joined by a grid path (any neighbourhood) iff their labels agree."""
        from scipy.ndimage import label

        return label(self.free)[0]

    def labels_near(self, xy, radius_m: float) -> set[int]:
        """The components of the free cells whose centres lie within radius_m of xy."""
        centres = self.centres().reshape(-1, 2)
        near = np.linalg.norm(centres - np.asarray(xy, dtype=float), axis=1) <= radius_m
        found = self.labels.ravel()[near]
        return {int(k) for k in found[found > 0]}

    @cached_property
    def _graph(self):
        """The free cells' moves as a sparse symmetric matrix of lengths (m)."""
        ny, nx = self.free.shape
        index = np.arange(ny * nx).reshape(ny, nx)
        rows, cols, lengths = [], [], []
        for dx, dy in MOVES[self.neighbourhood]:
            ok = self.free.copy()
            for cx, cy in [(0, 0), (dx, dy), *CROSSED[(dx, dy)]]:
                ok &= shifted(self.free, cx, cy)
            iy, ix = np.nonzero(ok)
            rows.append(index[iy, ix])
            cols.append(index[iy + dy, ix + dx])
            lengths.append(np.full(len(iy), math.hypot(dx, dy) * self.cell_m))
        r, c, w = (np.concatenate(v) for v in (rows, cols, lengths))
        n = ny * nx + 1  # one extra node, last: the virtual source of distance_field (no edges here)
        # one direction per edge: distance_field runs Dijkstra on it as an undirected graph
        return coo_matrix((w, (r, c)), shape=(n, n)).tocsr()


def shifted(free: np.ndarray, dx: int, dy: int) -> np.ndarray:
    """A boolean grid moved by whole cells: out[iy, ix] = free[iy + dy, ix + dx] (False off the grid)."""
    ny, nx = free.shape
    out = np.zeros_like(free)
    ys, yd = slice(max(dy, 0), ny + min(dy, 0)), slice(max(-dy, 0), ny + min(-dy, 0))
    xs, xd = slice(max(dx, 0), nx + min(dx, 0)), slice(max(-dx, 0), nx + min(-dx, 0))
    out[yd, xd] = free[ys, xs]
    return out


@dataclass(frozen=True)
class DistanceField:
    """Geodesic distance (m) from a goal to every cell of a grid (inf: blocked or cut off).

    Attributes
    ----------
    grid : OccupancyGrid
    goal_xy : (float, float)
    values_m : ndarray (ny, nx)
    snap_m : float
        The radius within which the goal was joined to the free cells straight, m.
    """

    grid: OccupancyGrid
    goal_xy: tuple[float, float]
    values_m: np.ndarray
    snap_m: float = 0.0

    def at(self, points):
        """The field at planar points (n, 2) or (2,), m: bilinear between the four surrounding
        cell centres where all four are finite, else the smallest (value + straight distance)
        over the finite ones among them; inf where none is."""
        p = np.asarray(points, dtype=float)
        single = p.ndim == 1
        p = p.reshape(-1, 2)
        g = self.grid
        ny, nx = g.free.shape
        ix0, iy0, tx, ty = g.bilinear_cells(p)
        corners = [(0, 0), (1, 0), (0, 1), (1, 1)]
        vals_l: list[np.ndarray] = []
        weights_l: list[np.ndarray] = []
        detours: list[np.ndarray] = []
        centres = g.centres()
        for dx, dy in corners:
            iy, ix = np.minimum(iy0 + dy, ny - 1), np.minimum(ix0 + dx, nx - 1)
            v = self.values_m[iy, ix]
            vals_l.append(v)
            weights_l.append((tx if dx else 1 - tx) * (ty if dy else 1 - ty))
            detours.append(v + np.linalg.norm(centres[iy, ix] - p, axis=1))
        vals, weights = np.array(vals_l), np.array(weights_l)
        all_finite = np.all(np.isfinite(vals), axis=0)
        with np.errstate(invalid="ignore"):
            bilinear = np.sum(np.where(np.isfinite(vals), vals, 0.0) * weights, axis=0)
        out = np.where(all_finite, bilinear, np.min(np.array(detours), axis=0))
        # within the goal's snap radius the goal is joined straight (as distance_field joins it)
        to_goal = np.linalg.norm(p - np.asarray(self.goal_xy), axis=1)
        out = np.where(to_goal <= self.snap_m, np.minimum(out, to_goal), out)
        return float(out[0]) if single else out

    def reachable(self, points):
        """Whether a path exists from the goal to each point (the field is finite there)."""
        v = np.asarray(self.at(points))
        return bool(np.isfinite(v)) if v.ndim == 0 else np.isfinite(v)


def shortest_paths(graph, source: int) -> tuple[np.ndarray, np.ndarray]:
    """Dijkstra from one node of an undirected weighted graph: the one graph search of sandbox/
    (the grid's distance fields here, the `tsp` and greedy baselines' visibility road map).

    Parameters
    ----------
    graph : scipy sparse matrix (n, n)
        Edge lengths (m); each edge stored once or both ways, read as undirected. A length of 0
        reads as "no edge": give a coincident pair a tiny length (1e-12).
    source : int

    Returns
    -------
    dist : ndarray (n,)
        Path lengths from the source, m (inf: unreachable).
    prev : ndarray (n,) of int
        The node before each one on its shortest path; -1 at the source and where unreachable.
    """
    dist, prev = dijkstra(graph, directed=False, indices=int(source), return_predecessors=True)
    return dist, np.where(prev < 0, -1, prev)


def distance_field(grid: OccupancyGrid, goal_xy, snap_m: float | None = None) -> DistanceField:
    """The geodesic distance field from goal_xy over the grid's free cells.

    The goal is joined to the free cells within snap_m of it (default: one cell diagonal,
    cell_m sqrt(2)), each starting at its straight distance to the goal; a goal with no free
    cell that near gives a field of inf everywhere.

    Parameters
    ----------
    grid : OccupancyGrid
        The free cells (obstacles grown by the grid's clearance).
    goal_xy : array_like, shape (2,)
        The goal's planar position, m.
    snap_m : float, optional
        How far from the goal a free cell may be to start the field, m.

    Returns
    -------
    DistanceField
        The geodesic distance to the goal of every cell centre, m (inf where unreachable).
    """
    goal = np.asarray(goal_xy, dtype=float).reshape(2)
    snap = grid.cell_m * math.sqrt(2) if snap_m is None else snap_m
    centres = grid.centres().reshape(-1, 2)
    offsets = np.linalg.norm(centres - goal, axis=1)
    sources = np.flatnonzero(grid.free.ravel() & (offsets <= snap))
    n = grid.free.size
    if not len(sources):
        return DistanceField(grid, (float(goal[0]), float(goal[1])), np.full(grid.shape, np.inf), snap)
    # edges from the virtual node n (the graph's last, empty row) to the sources, appended to the
    # CSR arrays as they are (a length of 0 would read as "no edge")
    base = grid._graph
    graph = csr_matrix(
        (
            np.r_[base.data, np.maximum(offsets[sources], 1e-12)],
            np.r_[base.indices, sources],
            np.r_[base.indptr[:-1], base.indptr[-1] + len(sources)],
        ),
        shape=base.shape,
    )
    dist = shortest_paths(graph, n)[0][:n]
    return DistanceField(grid, (float(goal[0]), float(goal[1])), dist.reshape(grid.shape), snap)


#: `GeodesicGuide.virtual_goals` (and the paths behind `distances`) in C: the same operations in
#: the same order as its numpy code, compiled without -march=native and with -ffp-contract=off (no
#: fused multiply-adds), so the goals equal numpy's to the last bit; one call a solve instead of
#: some forty numpy operations and a Python loop over the goals (docs/speed.md, "The limit per
#: step"). V holds every goal's field (n, ny, nx) row-major; the probe points are p0 and
#: p0 + offsets[j]; out (n, 2) the virtual goals, D (n) the geodesic distances, best (n) the best
#: probe direction (-1: none finite).
GUIDE_C = b"""
#include <math.h>

static void recon_cell(double p, double o, double cell, int n, long *i0, long *i1, double *t)
{
    double f = (p - o) / cell - 0.5;
    double fl = floor(f);
    long hi = n - 2 > 0 ? n - 2 : 0;
    long i = isnan(fl) || fl < 0 ? 0 : (fl > (double)hi ? hi : (long)fl);
    double u = f - (double)i;
    u = u < 0.0 ? 0.0 : u;
    u = u > 1.0 ? 1.0 : u;
    *i0 = i;
    *i1 = i + 1 < n - 1 ? i + 1 : n - 1;
    *t = u;
}

void recon_guide(int n, int ny, int nx, const double *V, double ox, double oy, double cell, int m,
                 const double *offsets, const double *dirs, double r, const double *p0,
                 const double *goals, double tol_mul, double tol_add, double *out, double *D,
                 int *best)
{
    long k00[m + 1], k01[m + 1], k10[m + 1], k11[m + 1];
    double tx[m + 1], ty[m + 1], sx[m + 1], sy[m + 1];
    for (int j = 0; j <= m; j++) {
        double px = j ? p0[0] + offsets[2 * (j - 1)] : p0[0];
        double py = j ? p0[1] + offsets[2 * (j - 1) + 1] : p0[1];
        long ix0, ix1, iy0, iy1;
        recon_cell(px, ox, cell, nx, &ix0, &ix1, &tx[j]);
        recon_cell(py, oy, cell, ny, &iy0, &iy1, &ty[j]);
        k00[j] = iy0 * nx + ix0;
        k01[j] = iy0 * nx + ix1;
        k10[j] = iy1 * nx + ix0;
        k11[j] = iy1 * nx + ix1;
        sx[j] = 1 - tx[j];
        sy[j] = 1 - ty[j];
    }
    for (int g = 0; g < n; g++) {
        const double *W = V + (long)g * ny * nx;
        double at = 0.0, bestv = INFINITY;
        int b = -1;
        for (int j = 0; j <= m; j++) {
            double v = W[k00[j]] * sx[j] * sy[j] + W[k01[j]] * tx[j] * sy[j] + W[k10[j]] * sx[j] * ty[j]
                       + W[k11[j]] * tx[j] * ty[j];
            if (j == 0)
                at = v;
            else if (isfinite(v) && (b < 0 || v < bestv)) {
                b = j - 1;
                bestv = v;
            }
        }
        double through = b >= 0 ? bestv + r : INFINITY;
        double d = isfinite(at) ? at : through;
        D[g] = d;
        best[g] = b;
        out[2 * g] = goals[2 * g];
        out[2 * g + 1] = goals[2 * g + 1];
        if (b < 0)
            continue;
        double dx = goals[2 * g] - p0[0], dy = goals[2 * g + 1] - p0[1];
        double straight = sqrt(dx * dx + dy * dy);
        if (d <= straight * tol_mul + tol_add || !(bestv < d))
            continue;
        out[2 * g] = p0[0] + d * dirs[2 * b];
        out[2 * g + 1] = p0[1] + d * dirs[2 * b + 1];
    }
}
"""


class GeodesicGuide:
    """A coarse global guide for a local planner: the geodesic distance fields of several goals
    and, at a point p0, each goal's *virtual goal* v = p0 + D(p0) t, with D the goal's geodesic
    distance and t = -grad D(p0) / |grad D(p0)| the first direction of its shortest path.

    |p - v| equals D at p0 and has its gradient there (a first-order model of the field), so a
    local cost written on straight-line distances to v pulls along the path around the
    obstacles instead of straight into them. Where the straight line is as short as the path
    (within the grid's error, `straight_tol`), or D is not finite at p0 (p0 inside the grown
    obstacles, or the goal cut off), v is the goal itself. Build it at a clearance below the one
    the local planner keeps (the NMPC: the collision radius, below its half-spaces' clearance), so
    that a drone held at its own clearance is on the grid's free cells.

    Parameters
    ----------
    footprints : iterable of Footprint
    x_range_m, y_range_m : (float, float)
        The region of the grid (the map bounds), m.
    goals_xy : array (n, 2)
        The goals (the POIs), m.
    clearance_m : float
        The grid's clearance from the footprints, m.
    cell_m : float
        Cell side, m.
    compiled : bool or None
        `virtual_goals` and `distances` through `GUIDE_C` (None: when a C compiler is found;
        False: numpy only; True: raise RuntimeError without a compiler). Both give the same
        numbers to the last bit (tests/test_planning.py).
    """

    #: relative excess of the field over the straight distance still read as "straight": the
    #: 16-neighbourhood's worst error (2.75 %) with room, plus one cell diagonal
    STRAIGHT_REL = 0.04

    def __init__(
        self,
        footprints: Iterable[Footprint],
        x_range_m,
        y_range_m,
        goals_xy,
        clearance_m: float,
        cell_m: float = 0.1,
        compiled: bool | None = None,
    ):
        self.goals = np.ascontiguousarray(np.asarray(goals_xy, dtype=float).reshape(-1, 2))
        self.grid = OccupancyGrid.build(list(footprints), tuple(x_range_m), tuple(y_range_m), clearance_m, cell_m)
        self.fields = [distance_field(self.grid, g) for g in self.goals]
        self.cell_m = float(cell_m)
        self._values = np.ascontiguousarray(
            np.stack([f.values_m for f in self.fields]) if self.fields else np.zeros((0, 1, 1))
        )
        self._fast = None if compiled is False or not len(self.goals) else self._compiled()
        if compiled and len(self.goals) and self._fast is None:
            raise RuntimeError("GeodesicGuide(compiled=True) needs a C compiler (CC or gcc on PATH)")
        if self._fast is not None:
            dirs, offsets = (np.ascontiguousarray(a) for a in self._probe_dirs)
            ny, nx = self.grid.free.shape
            ox, oy = self.grid.origin_xy
            n = len(self.goals)
            # p0 in, the virtual goals, D and the best probe out: buffers whose addresses are taken once
            self._p0, self._out = np.zeros(2), np.zeros((n, 2))
            self._D, self._best = np.zeros(n), np.zeros(n, dtype=np.intc)
            self._fast_keep = (dirs, offsets)  # their addresses are in _fast_args
            self._fast_args = (
                len(self.goals),
                ny,
                nx,
                self._values.ctypes.data,
                float(ox),
                float(oy),
                self.grid.cell_m,
                self.N_DIRECTIONS,
                offsets.ctypes.data,
                dirs.ctypes.data,
                self.PROBE_CELLS * self.cell_m,
                self._p0.ctypes.data,
                self.goals.ctypes.data,
                1 + self.STRAIGHT_REL,
                self.cell_m * math.sqrt(2),
                self._out.ctypes.data,
                self._D.ctypes.data,
                self._best.ctypes.data,
            )

    _LIB: ClassVar[list] = []  # [the compiled GUIDE_C's function, or None], filled on first use

    @classmethod
    def _compiled(cls):
        """The compiled `GUIDE_C` (cached on disk with the NMPC's stage functions), or None without
        a C compiler (numpy then)."""
        if not cls._LIB:
            import ctypes

            from sandbox.control.nmpc_solvers import compiled_source, compiler_available

            fn = None
            if compiler_available():
                try:
                    path, _ = compiled_source("recon_geodesic_guide", GUIDE_C, None, ("-O2", "-ffp-contract=off"))
                    fn = ctypes.CDLL(str(path)).recon_guide
                    vp, ci, cd = ctypes.c_void_p, ctypes.c_int, ctypes.c_double
                    fn.argtypes = [ci, ci, ci, vp, cd, cd, cd, ci, vp, vp, cd, vp, vp, cd, cd, vp, vp, vp]
                    fn.restype = None
                except (RuntimeError, OSError):
                    fn = None
            cls._LIB.append(fn)
        return cls._LIB[0]

    def _fast_path(self, p0: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(virtual goals (n, 2), D (n,), best probe (n,)) from p0 (2,) through `GUIDE_C` (copies:
        the buffers are overwritten by the next call)."""
        assert self._fast is not None
        self._p0[:] = p0
        self._fast(*self._fast_args)
        return self._out.copy(), self._D.copy(), self._best.copy()

    def field_at(self, points) -> np.ndarray:
        """Every goal's field at points (m, 2): (n_goals, m), bilinear between the four cell
        centres around each point, inf where one of them is blocked (a fast `DistanceField.at`
        for points away from the obstacles)."""
        p = np.asarray(points, dtype=float).reshape(-1, 2)
        g = self.grid
        ny, nx = g.free.shape
        ix0, iy0, tx, ty = g.bilinear_cells(p)
        V = self._values
        ix1, iy1 = np.minimum(ix0 + 1, nx - 1), np.minimum(iy0 + 1, ny - 1)
        with np.errstate(invalid="ignore"):
            return (
                V[:, iy0, ix0] * (1 - tx) * (1 - ty)
                + V[:, iy0, ix1] * tx * (1 - ty)
                + V[:, iy1, ix0] * (1 - tx) * ty
                + V[:, iy1, ix1] * tx * ty
            )

    #: directions probed for the path's first direction, and the probe radius in cells
    N_DIRECTIONS = 32
    PROBE_CELLS = 3

    def _probe(self, p0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """At p0 (2,), m: the probe directions (N_DIRECTIONS, 2), every goal's field at p0
        (n_goals,) and at the probes (n_goals, N_DIRECTIONS)."""
        dirs, offsets = self._probe_dirs
        values = self.field_at(np.vstack([p0, p0 + offsets]))
        return dirs, values[:, 0], values[:, 1:]

    @cached_property
    def _probe_dirs(self) -> tuple[np.ndarray, np.ndarray]:
        """The probe directions (N_DIRECTIONS, 2) and the probes' offsets from p0, m (the same
        every solve: computed once)."""
        r = self.PROBE_CELLS * self.cell_m
        ang = 2 * np.pi * np.arange(self.N_DIRECTIONS) / self.N_DIRECTIONS
        dirs = np.column_stack([np.cos(ang), np.sin(ang)])
        return dirs, r * dirs

    def _path(self, p0, probe=None) -> tuple[np.ndarray, np.ndarray]:
        """Every goal's geodesic distance D (n,), m (inf: cut off), and the index of the best probe
        direction (n,) (-1 where no probe is finite), from p0 (2,); `probe`: `_probe(p0)` if known."""
        _, at, around = self._probe(p0) if probe is None else probe
        r = self.PROBE_CELLS * self.cell_m
        finite = np.isfinite(around)
        best = np.where(finite.any(axis=1), np.argmin(np.where(finite, around, np.inf), axis=1), -1)
        # p0 on the edge of the grid's free cells (a blocked cell among its four): the path
        # through the best probe
        through = np.where(best >= 0, around[np.arange(len(best)), np.maximum(best, 0)] + r, np.inf)
        D = np.where(np.isfinite(at), at, through)
        return D, best

    def distances(self, p0) -> np.ndarray:
        """Every goal's geodesic distance (n,) from p0 (2,), m: the field there, or through the
        best probe where p0 is on the edge of the free cells; inf where the goal is cut off. Within
        the straight-line tolerance of `virtual_goals` the straight distance (the goal in sight)."""
        p0 = np.asarray(p0, dtype=float).reshape(2)
        D = self._fast_path(p0)[1] if self._fast is not None else self._path(p0)[0]
        straight = np.linalg.norm(self.goals - p0, axis=1)
        return np.where(
            np.isfinite(D) & (D <= straight * (1 + self.STRAIGHT_REL) + self.cell_m * math.sqrt(2)), straight, D
        )

    def virtual_goals(self, p0) -> np.ndarray:
        """The virtual goals (n, 2) seen from p0 (2,), m (see the class docstring).

        The path's first direction t is the steepest descent of the field among N_DIRECTIONS
        directions at PROBE_CELLS cells from p0 (a discrete descent, not a central difference:
        on a ridge of the field, where two paths round an obstacle are equally long, the
        difference quotient points straight into the obstacle; the discrete descent picks a side).
        """
        p0 = np.asarray(p0, dtype=float).reshape(2)
        if self._fast is not None:
            return self._fast_path(p0)[0]
        out = self.goals.copy()
        probe = self._probe(p0)
        dirs, _, around = probe
        D, best = self._path(p0, probe)
        d = self.goals - p0
        # the straight distances as GUIDE_C computes them (np.linalg.norm of one vector can differ
        # from it in the last bit: it sums through BLAS)
        straights = np.sqrt(d[:, 0] * d[:, 0] + d[:, 1] * d[:, 1])
        for i in range(len(self.goals)):
            if best[i] < 0:
                continue  # cut off, or deep in the grown obstacles: the goal itself
            straight = float(straights[i])
            if D[i] <= straight * (1 + self.STRAIGHT_REL) + self.cell_m * math.sqrt(2) or not around[i, best[i]] < D[i]:
                continue
            out[i] = p0 + D[i] * dirs[best[i]]
        return out
