"""Patrol baselines on the shared low-level tracker: a cyclic tour (`tsp`) and greedy ones.

All of them fly with `WaypointTracker` (sandbox/control/lqr.py): the hover LQR behind a carrot
with a trapezoidal speed profile, rest to rest on every segment (the carrot stops on each
waypoint, then the next one is taken once the drone is within the tracker's tolerance). They fly
at the scenario's start altitude and yaw; the floor `hover` is `HoldPosition` in lqr.py.

Paths. Where a world has box obstacles, paths are shortest paths on a visibility graph: its
nodes are the POIs, the start and the corners of every box footprint grown by `inflation_m`
(default 0.5 m: the drone's collision radius is 0.375 m and the ray bound d >= 0.40 m, plus
0.1 m for tracking error); an edge joins two nodes when the straight segment between them stays
out of every grown footprint (tested against footprints grown by inflation_m - 0.05 m, so edges
along a grown side are allowed) and corners outside the map are dropped. A start or POI closer
to a box than that (a start beside a wall) keeps its edges, tested with the margin it has, so
the tour can leave it; one inside a box has none. Boxes that do not span
the flight altitude (+-0.5 m) are ignored. A POI that no path reaches from the start (a wall
across the map) is *unreachable*: the controllers patrol the reachable ones and report the rest.

Time model. A segment of length L flown rest to rest at cruise speed v with acceleration a
takes  t(L) = L / v + v / a  when L >= v^2 / a  (a trapezoid), else  2 sqrt(L / a)  (a triangle).
A path's time is the sum over its segments, so every waypoint (POI or corner) costs a stop: the
"corner slow-down" of up to v / a = 2 s at v = 1 m/s, a = 0.5 m/s^2.

`tsp` (`TSPTour`): the cyclic tour over the reachable POIs that minimises the modelled period
(sum of the path times above, which is the tour length / v plus v / a per waypoint): exact over
all (N-1)! orders for N <= 8 (24 for N = 5), nearest neighbour + 2-opt beyond. Its entry POI
and direction (2 N choices) are chosen on the scenario: each is flown on the time model from
the start for the scenario's duration, the true heat law integrated along it, and the lowest
time-averaged summed heat wins (`entry="nearest"` takes the POI nearest the start instead, in
the cheaper direction). Flown at the speed bound: the carrot cruises at v = v_max - 0.2 s * a
(0.9 m/s for v_max = 1 m/s, a = 0.5 m/s^2), because the tracker overshoots its carrot's speed
by about 0.19 s * a at the end of each acceleration ramp; the drone's peak speed then sits at the
bound (a planar speed of at most v_max keeps |vx| and |vy| inside it on any heading).

`greedy` (`Greedy`): fly to the hottest reachable POI. Decision times: t = 0; each arrival (the
carrot has stopped on the target POI and the drone is within the tracker's tolerance of it, so
well inside the 1 m visit radius), where the target becomes the hottest POI, which may be the one
it is on; and, while it dwells on a POI, every `check_period_s`, when another POI's score
exceeds the current one's by more than `hysteresis` (heat units), the switch goes to the hottest.
In flight the target never changes (no chattering there); the hysteresis stops it from
alternating between dwelling and leaving. At every decision time the target is the argmax of
the score over the reachable POIs (for `greedy`, the observed heat; among equal scores, as when
several heats sit at xi_max, the one with the shortest flight). The decisions are kept in
`controller.decisions` and flagged in info.extra ("decision", "target_poi").

`greedy-arrival` (`GreedyArrival`): the same, with the score

    score_j = min(xi_max, xi_j + G_j) - w * tau_j,   G_j = c * integral_0^tau_j h_inc(l_j(t)) dt

where tau_j is the modelled flight time from where the drone is (the POI it dwells on, or the
start) to POI j along its path, G_j the heat POI j gains on the way (the heating term (6) with the
rate factor c, integrated along that planned flight), and w the price of a second of flight in
heat units (default 0.4 c /s: the heating rate of a POI about 4.5 m away with K_inc = 1, so a
second of flight costs about what a second of neglect adds to one POI). The POI it dwells on
scores its current heat (tau = 0). "Expected on arrival" leaves the cooling term (7) out on
purpose: the wells are wide (sigma up to 2 m; the whole 3 x 5 m arena lies within 2 sigma), so
the approach itself cools the POI, and a prediction with cooling ranks a POI low precisely
because flying there works. Tried first, it sat on one POI of the arena for the whole run.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from scipy.sparse import coo_matrix, csr_matrix

from sandbox.control.base import Observation
from sandbox.control.lqr import WaypointTracker
from sandbox.geometry import Footprint
from sandbox.model import heat as heat_law
from sandbox.model.layout import POS
from sandbox.options import check_choice, check_range
from sandbox.planning import shortest_paths
from sandbox.scenario import Scenario

INFLATION_M = 0.5  # collision radius 0.375 m, ray bound 0.40 m, plus margin for tracking error
EDGE_SLACK_M = 0.05  # edges are tested against footprints grown by INFLATION_M - EDGE_SLACK_M
EXACT_TSP_MAX_N = 8
#: The tracker overshoots its carrot's cruise speed by about 0.19 s * accel_m_s2 at the end of
#: each acceleration ramp (the feed-forward attitude steps to zero; measured on the plant for
#: a = 0.5 and 1 m/s^2, v = 0.5-1 m/s). Cruising at v_max - this * a keeps |vx|, |vy| <= v_max.
TRACKER_OVERSHOOT_S = 0.2


def cruise_speed_m_s(scenario: Scenario, accel_m_s2: float, speed_m_s: float | None = None) -> float:
    """The baselines' cruise speed: the given one, else the speed bound less the tracker's overshoot."""
    if speed_m_s is not None:
        return speed_m_s
    v_max = scenario.params.bounds.vxy_m_s
    return max(v_max - TRACKER_OVERSHOOT_S * accel_m_s2, 0.5 * v_max)


# ================================================================================================
# Geometry: grown box footprints and the visibility graph
# ================================================================================================
def footprints(scenario: Scenario, altitude_m: float | None = None, band_m: float = 0.5) -> list[Footprint]:
    """Footprints of the boxes that span the flight altitude (+- band_m; default: the start's)."""
    return scenario.footprints(altitude_m, band_m)


def flight_points(scenario: Scenario, margin_m: float = INFLATION_M) -> np.ndarray:
    """Where the baselines fly to visit each POI (n, 2), m: the POI, moved inside the map by
    margin_m from its edges where it lies closer (a POI on the border: flown to exactly, the
    tracker's overshoot took the drone off the map, FAILED left-map). The map edge keeps the
    margin the boxes' inflation keeps; a POI moved by at most margin_m sqrt(2) (0.71 m at 0.5 m)
    is still visited (visit radius 1 m)."""
    xy = np.array([p.xy_m for p in scenario.pois], dtype=float).reshape(-1, 2)
    size = np.asarray(scenario.map_size_m, dtype=float)
    margin = np.minimum(margin_m, size / 2)
    return np.clip(xy, margin, size - margin)


class RoadMap:
    """Shortest obstacle-avoiding planar paths between fixed points (the POIs and the start).

    `dist[i, j]` is the path length in m (inf if unreachable), `time[i, j]` its modelled time in
    s (rest to rest at every waypoint), `path(i, j)` the polyline (k, 2) from point i to point j.
    """

    def __init__(
        self,
        points_xy,
        map_size_m: tuple[float, float],
        obstacles: list[Footprint],
        speed_m_s: float,
        accel_m_s2: float,
        inflation_m: float = INFLATION_M,
    ):
        self.points = np.asarray(points_xy, dtype=float).reshape(-1, 2)
        self.obstacles = obstacles
        self.inflation_m = inflation_m
        self.test_grow_m = max(inflation_m - EDGE_SLACK_M, 0.0)
        self.speed_m_s, self.accel_m_s2 = speed_m_s, accel_m_s2
        corners = []
        for fp in obstacles:
            for c in fp.corners(inflation_m):
                inside_map = 0.0 <= c[0] <= map_size_m[0] and 0.0 <= c[1] <= map_size_m[1]
                if inside_map and not any(o.contains(c, self.test_grow_m) for o in obstacles):
                    corners.append(c)
        self.corners = np.array(corners, dtype=float).reshape(-1, 2)
        self.nodes = np.vstack([self.points, self.corners])
        # A point (the start, a POI) closer to a box than test_grow_m, e.g. a start beside a wall,
        # would have no edge and the tour would hover: its edges are tested with the margin it
        # has (the growth at which the box's rectangle reaches it). Inside a box: no edges.
        point_grow = [min([self.test_grow_m, *(float(fp.margin_at(p)) for fp in obstacles)]) for p in self.points]
        self.node_grow_m = np.array(point_grow + [self.test_grow_m] * len(self.corners))
        self._graph = self._visibility_graph()
        n = len(self.points)
        self.dist = np.full((n, n), np.inf)
        self.time = np.full((n, n), np.inf)
        self._paths: dict[tuple[int, int], np.ndarray] = {}
        for i in range(n):
            prev = shortest_paths(self._graph, i)[1]
            for j in range(n):
                path = self._walk(prev, i, j)
                if path is not None:
                    poly = self.nodes[path]
                    self._paths[(i, j)] = poly
                    self.dist[i, j] = polyline_length_m(poly)
                    self.time[i, j] = polyline_time_s(poly, speed_m_s, accel_m_s2)

    def visible(self, a, b, grow_m: float | None = None) -> bool:
        """Segment a-b clear of every footprint grown by grow_m (default test_grow_m)."""
        grow = self.test_grow_m if grow_m is None else grow_m
        return not any(fp.crosses(a, b, grow) for fp in self.obstacles)

    def _visibility_graph(self) -> csr_matrix:
        """The visible pairs of nodes as a sparse matrix of lengths (m), each edge once."""
        m = len(self.nodes)
        rows, cols, lengths = [], [], []
        blocked = self.node_grow_m < 0.0
        for i in range(m):
            for j in range(i + 1, m):
                grow = min(self.node_grow_m[i], self.node_grow_m[j])
                if blocked[i] or blocked[j] or not self.visible(self.nodes[i], self.nodes[j], grow):
                    continue
                rows.append(i)
                cols.append(j)
                # a zero length would read as "no edge" (a POI on a grown corner)
                lengths.append(max(float(np.linalg.norm(self.nodes[i] - self.nodes[j])), 1e-12))
        return coo_matrix((lengths, (rows, cols)), shape=(m, m)).tocsr()

    @staticmethod
    def _walk(prev: np.ndarray, i: int, j: int) -> list[int] | None:
        """The nodes from i to j along the predecessors of a search from i (None: unreachable)."""
        if j == i:
            return [i]
        if prev[j] < 0:
            return None
        path = [j]
        while path[-1] != i:
            path.append(int(prev[path[-1]]))
        return path[::-1]

    def path(self, i: int, j: int) -> np.ndarray:
        """Polyline (k, 2) from point i to point j (both included); KeyError if unreachable."""
        return self._paths[(i, j)]

    def reachable(self, i: int) -> list[int]:
        return [j for j in range(len(self.points)) if np.isfinite(self.dist[i, j])]


# ================================================================================================
# The time model: rest-to-rest trapezoids
# ================================================================================================
def segment_time_s(length_m: float, speed_m_s: float, accel_m_s2: float) -> float:
    """Rest-to-rest time of one straight segment: L/v + v/a (trapezoid) or 2 sqrt(L/a) (triangle)."""
    if length_m <= 0:
        return 0.0
    if length_m >= speed_m_s**2 / accel_m_s2:
        return length_m / speed_m_s + speed_m_s / accel_m_s2
    return 2.0 * math.sqrt(length_m / accel_m_s2)


def polyline_length_m(points) -> float:
    p = np.asarray(points, dtype=float)
    return float(np.linalg.norm(np.diff(p, axis=0), axis=1).sum()) if len(p) > 1 else 0.0


def polyline_time_s(points, speed_m_s: float, accel_m_s2: float) -> float:
    p = np.asarray(points, dtype=float)
    return float(
        sum(segment_time_s(float(np.linalg.norm(b - a)), speed_m_s, accel_m_s2) for a, b in itertools.pairwise(p))
    )


def _segment_distance(tau: np.ndarray, length: float, v: float, a: float) -> np.ndarray:
    """Distance covered after tau seconds on a rest-to-rest segment of this length."""
    total = segment_time_s(length, v, a)
    tau = np.clip(tau, 0.0, total)
    if length >= v * v / a:
        ta = v / a
        cruise = v * v / (2 * a) + v * (tau - ta)
        return np.where(
            tau < ta, 0.5 * a * tau**2, np.where(tau < total - ta, cruise, length - 0.5 * a * (total - tau) ** 2)
        )
    half = total / 2
    return np.where(tau < half, 0.5 * a * tau**2, length - 0.5 * a * (total - tau) ** 2)


def sample_route(
    start_xy, waypoints_xy, loop_start: int | None, speed_m_s: float, accel_m_s2: float, t_end_s: float, dt_s: float
) -> np.ndarray:
    """Planar positions (K, 2) at t = 0, dt, ..., flying start -> waypoints (then wrapping to
    loop_start forever when it is not None) rest to rest on every segment."""
    pts = [np.asarray(start_xy, dtype=float)[:2]] + [np.asarray(w, dtype=float)[:2] for w in waypoints_xy]
    segments: list[tuple[np.ndarray, np.ndarray, float]] = []
    for a, b in itertools.pairwise(pts):
        segments.append((a, b, float(np.linalg.norm(b - a))))
    cycle = []
    if loop_start is not None and len(waypoints_xy) > 0:
        loop_pts = [*pts[1 + loop_start :], pts[1 + loop_start]]
        cycle = [(a, b, float(np.linalg.norm(b - a))) for a, b in itertools.pairwise(loop_pts)]
    times = np.arange(0.0, t_end_s + dt_s / 2, dt_s)
    out = np.empty((len(times), 2))
    t0, k, i = 0.0, 0, 0
    queue = list(segments)
    cycle_time = sum(segment_time_s(L, speed_m_s, accel_m_s2) for _, _, L in cycle)
    while k < len(times):
        if i >= len(queue):
            if cycle and cycle_time > 0:
                queue.extend(cycle)
            else:  # nothing left to fly: hold the last point
                out[k:] = pts[-1] if not queue else queue[-1][1]
                break
        a, b, L = queue[i]
        T = segment_time_s(L, speed_m_s, accel_m_s2)
        j = k
        while j < len(times) and times[j] <= t0 + T:
            j += 1
        if j > k:
            s = _segment_distance(times[k:j] - t0, L, speed_m_s, accel_m_s2)
            direction = (b - a) / L if L > 0 else np.zeros(2)
            out[k:j] = a + s[:, None] * direction
        k, t0, i = j, t0 + T, i + 1
    return out


def predicted_heat(positions_xy: np.ndarray, xi0, scenario: Scenario, dt_s: float) -> np.ndarray:
    """Heat of every POI along one or many planned flights: positions (..., K, 2) -> xi (..., K, N).

    The plant's law (5)-(7) with its rate factor, RK4 with the position held over each step,
    clipped to [0, xi_max] like the plant's true heat."""
    gains, hp = scenario.poi_gains(), scenario.params.heat
    pos = np.asarray(positions_xy, dtype=float)
    dist_all_m = np.linalg.norm(pos[..., :, None, :] - gains.xy_m, axis=-1)  # (..., K, N)
    xi = np.broadcast_to(np.asarray(xi0, dtype=float), dist_all_m[..., 0, :].shape).copy()
    out = np.empty_like(dist_all_m)

    def rate(dist_m, x):
        return heat_law.xi_dot(dist_m, x, gains.k_inc, gains.k_dec, gains.k_sigma, gains.l_max_m, hp)

    for k in range(dist_all_m.shape[-2]):
        out[..., k, :] = xi
        dist_m = dist_all_m[..., k, :]
        k1 = rate(dist_m, xi)
        k2 = rate(dist_m, xi + dt_s / 2 * k1)
        k3 = rate(dist_m, xi + dt_s / 2 * k2)
        k4 = rate(dist_m, xi + dt_s * k3)
        xi = np.clip(xi + dt_s / 6 * (k1 + 2 * k2 + 2 * k3 + k4), 0.0, hp.xi_max)
    return out


# ================================================================================================
# The tour
# ================================================================================================
def best_cycle(cost: np.ndarray) -> list[int]:
    """Order of a minimum-cost cycle through all nodes of a symmetric cost matrix (n, n): exact
    over the (n-1)! orders that start at node 0 for n <= 8, nearest neighbour + 2-opt beyond."""
    n = len(cost)
    if n <= 2:
        return list(range(n))
    if n <= EXACT_TSP_MAX_N:
        best: list[int] = []  # always replaced: n >= 3 has orders with perm[0] < perm[-1]
        best_cost = math.inf
        for perm in itertools.permutations(range(1, n)):
            if perm[0] > perm[-1]:  # each cycle once, not once per direction
                continue
            cycle = (0, *perm)
            c = sum(cost[cycle[k], cycle[(k + 1) % n]] for k in range(n))
            if c < best_cost - 1e-12:
                best, best_cost = list(cycle), c
        return best
    order, left = [0], set(range(1, n))
    while left:
        nxt = min(left, key=lambda j: cost[order[-1], j])
        order.append(nxt)
        left.remove(nxt)
    improved = True
    while improved:
        improved = False
        for i in range(1, n - 1):
            for j in range(i + 1, n):
                a, b, c, d = order[i - 1], order[i], order[j], order[(j + 1) % n]
                if cost[a, c] + cost[b, d] < cost[a, b] + cost[c, d] - 1e-12:
                    order[i : j + 1] = order[i : j + 1][::-1]
                    improved = True
    return order


def cycle_cost(order: list[int], cost: np.ndarray) -> float:
    n = len(order)
    return float(sum(cost[order[k], order[(k + 1) % n]] for k in range(n))) if n > 1 else 0.0


@dataclass
class TourPlan:
    """The tour `tsp` flies, with its model."""

    order: list[int]  # POI indices in flying order, starting at the entry POI
    order_names: list[str]
    waypoints_xy: np.ndarray  # lead-in (start -> entry, excluded start) then one cycle
    loop_start: int  # index of the entry POI in waypoints_xy
    length_m: float  # one cycle
    period_s: float  # modelled: sum of rest-to-rest segment times of one cycle
    cruise_period_s: float  # length / v, without the corner slow-downs
    n_stops: int  # waypoints per cycle (POIs and corners), each a stop
    unreachable: list[str]
    options: list[dict[str, Any]] = field(default_factory=list)  # entry/direction -> predicted J


def plan_tour(
    scenario: Scenario,
    speed_m_s: float,
    accel_m_s2: float,
    inflation_m: float = INFLATION_M,
    entry: str = "simulate",
    horizon_s: float | None = None,
    dt_s: float = 0.1,
) -> tuple[TourPlan, RoadMap]:
    """Plan the cyclic tour over the POIs reachable from the start (see the module docstring)."""
    if entry not in ("simulate", "nearest"):
        raise ValueError(f"tsp: entry must be 'simulate' or 'nearest', got {entry!r}")
    pois_xy = flight_points(scenario, inflation_m)
    n = len(pois_xy)
    start = np.asarray(scenario.start_xyz_m[:2], dtype=float)
    road = RoadMap(
        np.vstack([pois_xy, start]), scenario.map_size_m, footprints(scenario), speed_m_s, accel_m_s2, inflation_m
    )
    s = n  # index of the start among the road map's points
    reach = [i for i in road.reachable(s) if i < n]
    names = [p.name for p in scenario.pois]
    unreachable = [names[i] for i in range(n) if i not in reach]
    if not reach:
        return TourPlan([], [], np.zeros((0, 2)), 0, 0.0, 0.0, 0.0, 0, unreachable), road
    sub = road.time[np.ix_(reach, reach)]
    cyc = [reach[k] for k in best_cycle(sub)]

    def route(order: list[int]) -> tuple[np.ndarray, int, np.ndarray]:
        lead = road.path(s, order[0])[1:-1]
        cycle = [pois_xy[order[0]][None]]
        for k in range(len(order)):
            a, b = order[k], order[(k + 1) % len(order)]
            if a != b:
                cycle.append(road.path(a, b)[1:])
        cycle_pts = np.vstack(cycle)
        if len(order) > 1:
            cycle_pts = cycle_pts[:-1]  # the closing point is the entry POI again
        return np.vstack([lead.reshape(-1, 2), cycle_pts]), len(lead), cycle_pts

    candidates: list[list[int]] = []
    for k in range(len(cyc)):
        for direction in (1, -1) if len(cyc) > 2 else (1,):
            order = [cyc[(k + direction * m) % len(cyc)] for m in range(len(cyc))]
            candidates.append(order)
    options = []
    if entry == "nearest":
        first = min(reach, key=lambda i: (road.time[s, i], i))
        entering = [o for o in candidates if o[0] == first]
        chosen = min(entering, key=lambda o: road.time[o[0], o[1]] if len(o) > 1 else 0.0)
    else:
        horizon = scenario.duration_s if horizon_s is None else horizon_s
        tracks = []
        for order in candidates:
            wps, loop_start, _ = route(order)
            tracks.append(sample_route(start, wps, loop_start, speed_m_s, accel_m_s2, horizon, dt_s))
        xi = predicted_heat(np.stack(tracks), scenario.xi0(), scenario, dt_s)  # (C, K, N)
        total = xi.sum(axis=-1)
        j_pred = (0.5 * (total[:, 1:] + total[:, :-1]).sum(axis=1) * dt_s) / (dt_s * (total.shape[1] - 1))
        for order, j in zip(candidates, j_pred, strict=True):  # one track, one J per candidate
            options.append({"order": [names[i] for i in order], "predicted_J": float(j)})
        chosen = candidates[int(np.argmin(j_pred))]
    wps, loop_start, cycle_pts = route(chosen)
    closed = np.vstack([cycle_pts, cycle_pts[:1]])
    plan = TourPlan(
        order=chosen,
        order_names=[names[i] for i in chosen],
        waypoints_xy=wps,
        loop_start=loop_start,
        length_m=polyline_length_m(closed),
        period_s=polyline_time_s(closed, speed_m_s, accel_m_s2),
        cruise_period_s=polyline_length_m(closed) / speed_m_s,
        n_stops=len(cycle_pts) if len(chosen) > 1 else 0,
        unreachable=unreachable,
        options=options,
    )
    return plan, road


def _check_tracker_numbers(
    owner: str, inflation_m: float, accel_m_s2: float, speed_m_s: float | None, tolerance_m: float
) -> None:
    """The numbers every baseline tour shares: ValueError naming the one out of range."""
    check_range(inflation_m, f"{owner}.inflation_m", 0.0)
    check_range(accel_m_s2, f"{owner}.accel_m_s2", 0.0, strict=True)
    check_range(speed_m_s, f"{owner}.speed_m_s", 0.0, strict=True, optional=True)
    check_range(tolerance_m, f"{owner}.tolerance_m", 0.0, strict=True)


class TSPTour(WaypointTracker):
    """The shortest-period cyclic tour over the reachable POIs, flown at the speed bound.

    TSPTour(speed_m_s=None (v_max - 0.2 s * accel), accel_m_s2=0.5, inflation_m=0.5, entry="simulate",
    horizon_s=None (the scenario's duration), tolerance_m=0.15). After reset, `plan` holds the
    TourPlan (order, period model, unreachable POIs).
    """

    name = "tsp"

    def __init__(
        self,
        speed_m_s: float | None = None,
        accel_m_s2: float = 0.5,
        inflation_m: float = INFLATION_M,
        entry: str = "simulate",
        horizon_s: float | None = None,
        tolerance_m: float = 0.15,
    ):
        super().__init__(speed_m_s=speed_m_s, tolerance_m=tolerance_m, loop=True, accel_m_s2=accel_m_s2)
        check_choice(entry, ("simulate", "nearest"), "TSPTour.entry")
        _check_tracker_numbers("TSPTour", inflation_m, accel_m_s2, speed_m_s, tolerance_m)
        check_range(horizon_s, "TSPTour.horizon_s", 0.0, strict=True, optional=True)
        self.inflation_m, self.entry, self.horizon_s = inflation_m, entry, horizon_s
        self._speed_setting = speed_m_s
        self.plan: TourPlan | None = None

    def reset(self, scenario: Scenario) -> None:
        speed = cruise_speed_m_s(scenario, self.accel_m_s2, self._speed_setting)
        self.plan, self.roadmap = plan_tour(
            scenario, speed, self.accel_m_s2, self.inflation_m, self.entry, self.horizon_s
        )
        z = scenario.start_xyz_m[2]
        if len(self.plan.waypoints_xy):
            self._waypoints_arg = np.column_stack([self.plan.waypoints_xy, np.full(len(self.plan.waypoints_xy), z)])
        else:  # nothing reachable: hold the start
            self._waypoints_arg = np.asarray(scenario.start_xyz_m, dtype=float).reshape(1, 3)
        self.loop_start = self.plan.loop_start
        self._speed_arg = speed
        super().reset(scenario)
        self.info.extra.update(
            {"tour": self.plan.order_names, "unreachable": self.plan.unreachable, "period_model_s": self.plan.period_s}
        )


# ================================================================================================
# Greedy
# ================================================================================================
@dataclass(frozen=True)
class Decision:
    """One greedy decision: when, why, the scores it compared and the target it chose."""

    t_s: float
    kind: str  # "start", "arrival" or "switch"
    target: int  # POI index
    heat: np.ndarray  # observed heat at t_s
    scores: np.ndarray  # score of every POI (-inf if unreachable)


class Greedy(WaypointTracker):
    """Fly to the hottest reachable POI; re-target on arrival; dwell with hysteresis.

    Greedy(hysteresis=0.1, check_period_s=0.25, speed_m_s=None (v_max - 0.2 s * accel), accel_m_s2=0.5,
    inflation_m=0.5, tolerance_m=0.15). `decisions` lists every Decision of the last run.
    """

    name = "greedy"

    def __init__(
        self,
        hysteresis: float = 0.1,
        check_period_s: float = 0.25,
        speed_m_s: float | None = None,
        accel_m_s2: float = 0.5,
        inflation_m: float = INFLATION_M,
        tolerance_m: float = 0.15,
    ):
        super().__init__(speed_m_s=speed_m_s, tolerance_m=tolerance_m, loop=False, accel_m_s2=accel_m_s2)
        check_range(hysteresis, f"{type(self).__name__}.hysteresis", 0.0)
        check_range(check_period_s, f"{type(self).__name__}.check_period_s", 0.0, strict=True)
        _check_tracker_numbers(type(self).__name__, inflation_m, accel_m_s2, speed_m_s, tolerance_m)
        self.hysteresis, self.check_period_s, self.inflation_m = hysteresis, check_period_s, inflation_m
        self._speed_setting = speed_m_s
        self.decisions: list[Decision] = []

    # -- set-up ---------------------------------------------------------------------------------
    def reset(self, scenario: Scenario) -> None:
        self.scenario = scenario
        speed = cruise_speed_m_s(scenario, self.accel_m_s2, self._speed_setting)
        self._speed_arg = speed
        self._waypoints_arg = np.asarray(scenario.start_xyz_m, dtype=float).reshape(1, 3)
        super().reset(scenario)
        pois_xy = flight_points(scenario, self.inflation_m)
        self.n_poi = len(pois_xy)
        self.start_index = self.n_poi  # the start is the road map's last point
        self.roadmap = RoadMap(
            np.vstack([pois_xy, np.asarray(scenario.start_xyz_m[:2])]),
            scenario.map_size_m,
            footprints(scenario),
            speed,
            self.accel_m_s2,
            self.inflation_m,
        )
        self.reachable = [i for i in self.roadmap.reachable(self.start_index) if i < self.n_poi]
        self.unreachable = [scenario.pois[i].name for i in range(self.n_poi) if i not in self.reachable]
        self.z = scenario.start_xyz_m[2]
        self.at = self.start_index  # road-map point the drone dwells on / left from
        self.goal: int | None = None  # POI index flown to or dwelt on
        self.mode = "start"  # "start", "transit", "dwell" or "idle" (nothing reachable)
        self.next_check_s = 0.0
        self.decisions = []
        self.info.extra.update({"target_poi": -1, "decision": False, "unreachable": self.unreachable})

    # -- scores ---------------------------------------------------------------------------------
    def scores(self, obs: Observation) -> np.ndarray:
        """Score of every POI (-inf if unreachable); greedy: the observed heat."""
        s = np.full(self.n_poi, -np.inf)
        s[self.reachable] = np.asarray(obs.heat, dtype=float)[self.reachable]
        return s

    # -- the decision logic ---------------------------------------------------------------------
    def _decide(self, obs: Observation, kind: str, scores: np.ndarray | None = None) -> None:
        scores = self.scores(obs) if scores is None else scores
        best = np.flatnonzero(scores >= scores.max() - 1e-9)  # ties (saturated heats): the nearest
        target = int(min(best, key=lambda j: (self.roadmap.time[self.at, j] if j != self.at else 0.0, j)))
        self.decisions.append(Decision(float(obs.t_s), kind, target, np.array(obs.heat, dtype=float), scores.copy()))
        self.info.extra["decision"] = True
        self.info.extra["target_poi"] = target
        if target == self.goal and self.at == target:
            self.mode = "dwell"
            self.next_check_s = obs.t_s + self.check_period_s
            return
        path = self.roadmap.path(self.at, target)[1:]
        self.set_waypoints(np.column_stack([path, np.full(len(path), self.z)]), target=0, loop=False)
        self.goal, self.mode = target, "transit"

    def _update_target(self, obs: Observation) -> None:
        self.info.extra["decision"] = False
        if self.mode == "start":
            if not self.reachable:
                self.mode = "idle"
                return
            self._decide(obs, "start")
        elif self.mode == "transit":
            last = len(self.waypoints) - 1
            at_goal = np.linalg.norm(obs.state[POS] - self.waypoints[last]) < self.tolerance_m
            if self.target == last and self.carrot_at_target() and at_goal:
                assert self.goal is not None  # "transit" is entered only by _decide, which sets goal
                self.at = self.goal
                self._decide(obs, "arrival")
            else:
                super()._update_target(obs)
        elif self.mode == "dwell" and obs.t_s + 1e-9 >= self.next_check_s:
            self.next_check_s = obs.t_s + self.check_period_s
            assert self.goal is not None  # "dwell" is entered only by _decide, which sets goal
            scores = self.scores(obs)
            others = np.delete(scores, self.goal)
            if others.size and others.max() > scores[self.goal] + self.hysteresis:
                self._decide(obs, "switch", scores)


class GreedyArrival(Greedy):
    """Greedy on score_j = heat expected on arrival at POI j - w * flight time to j.

    GreedyArrival(time_weight_per_s=None (0.4 * heat.rate_factor), prediction_dt_s=0.1,
    **Greedy settings). See the module docstring for the score.
    """

    name = "greedy-arrival"

    def __init__(self, time_weight_per_s: float | None = None, prediction_dt_s: float = 0.1, **settings: Any):
        super().__init__(**settings)
        check_range(time_weight_per_s, "GreedyArrival.time_weight_per_s", 0.0, optional=True)
        check_range(prediction_dt_s, "GreedyArrival.prediction_dt_s", 0.0, strict=True)
        self._time_weight_arg, self.prediction_dt_s = time_weight_per_s, prediction_dt_s

    def reset(self, scenario: Scenario) -> None:
        super().reset(scenario)
        hp = scenario.params.heat
        self.time_weight_per_s = 0.4 * hp.rate_factor if self._time_weight_arg is None else self._time_weight_arg
        # heat gained on the way, G[f, j] = c * integral of h_inc(l_j(t)) dt along the planned
        # flight from road-map point f to POI j (it does not depend on the heat), and tau[f, j]
        g, dt = scenario.poi_gains(), self.prediction_dt_s
        n_points = len(self.roadmap.points)
        self.gain_on_way = np.zeros((n_points, self.n_poi))
        self.flight_time_s = np.where(
            np.isfinite(self.roadmap.time[:, : self.n_poi]), self.roadmap.time[:, : self.n_poi], np.inf
        )
        for f in [self.start_index, *self.reachable]:
            for j in self.reachable:
                if j == f:
                    continue
                poly = self.roadmap.path(f, j)
                tau = float(self.roadmap.time[f, j])
                track = sample_route(poly[0], poly[1:], None, self.speed_m_s, self.accel_m_s2, tau, dt)
                dist_m = np.linalg.norm(track - g.xy_m[j], axis=1)
                rate = hp.rate_factor * heat_law.h_inc(dist_m, g.k_inc[j], g.l_max_m[j])
                self.gain_on_way[f, j] = float(np.sum(0.5 * (rate[1:] + rate[:-1])) * dt)

    def arrival_heat(self, xi_now: np.ndarray, origin: int) -> np.ndarray:
        """Heat expected on arrival at every POI flown to from road-map point origin."""
        xi_max = self.scenario.params.heat.xi_max
        return np.minimum(np.asarray(xi_now, dtype=float) + self.gain_on_way[origin], xi_max)

    def scores(self, obs: Observation) -> np.ndarray:
        origin = self.at
        s = np.full(self.n_poi, -np.inf)
        value = self.arrival_heat(obs.heat, origin) - self.time_weight_per_s * self.flight_time_s[origin]
        s[self.reachable] = value[self.reachable]
        if origin < self.n_poi:
            s[origin] = float(obs.heat[origin])  # where it dwells: tau = 0
        return s
