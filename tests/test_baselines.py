"""Patrol baselines: paths round obstacles, the exact tour, its period model, greedy's decisions."""

import itertools
import math
from pathlib import Path

import numpy as np
import pytest

from sandbox import worldgen
from sandbox.control import registry
from sandbox.control.base import Observation
from sandbox.control.baselines import (
    INFLATION_M,
    Footprint,
    Greedy,
    GreedyArrival,
    RoadMap,
    TSPTour,
    best_cycle,
    cycle_cost,
    flight_points,
    footprints,
    plan_tour,
    polyline_length_m,
    polyline_time_s,
    sample_route,
    segment_time_s,
)
from sandbox.loop import run
from sandbox.metrics import broken_bounds, patrol_metrics, visit_times
from sandbox.model.layout import make_state
from sandbox.params import paper
from sandbox.scenario import POI, Scenario, load_scenario
from sandbox.verdict import verdict

CALIBRATED = {"heat.gaussian_normalised": False}


# --- geometry and the time model -------------------------------------------------------------


def test_segment_crossing_a_grown_box():
    fp = Footprint((5.0, 5.0), (1.0, 1.0), 0.0)
    assert fp.crosses((0.0, 5.0), (10.0, 5.0), 0.5)
    assert not fp.crosses((0.0, 6.5), (10.0, 6.5), 0.5)  # along the grown side: allowed
    assert not fp.crosses((0.0, 7.0), (10.0, 7.0), 0.5)
    assert not fp.crosses((3.0, 3.0), (3.4, 9.0), 0.5)
    assert fp.crosses((3.0, 3.0), (7.0, 7.0), 0.5)  # the diagonal
    rotated = Footprint((5.0, 5.0), (1.0, 1.0), math.pi / 4)
    assert rotated.crosses((3.0, 5.0), (7.0, 5.0), 0.0)
    assert not rotated.crosses((3.0, 6.5), (7.0, 6.5), 0.0)  # the corner reaches y = 5 + sqrt(2)


def test_shortest_path_round_a_box_and_a_wall():
    box = [Footprint((5.0, 5.0), (1.0, 1.0), 0.0)]
    road = RoadMap([(2.0, 5.0), (8.0, 5.0)], (10.0, 10.0), box, 1.0, 0.5, inflation_m=0.5)
    path = road.path(0, 1)
    # via two corners of the grown box, (3.5, 6.5) and (6.5, 6.5) (or their mirror images)
    assert len(path) == 4 and np.allclose(np.abs(path[1:3, 1] - 5.0), 1.5)
    assert road.dist[0, 1] == pytest.approx(2 * math.hypot(1.5, 1.5) + 3.0)
    assert road.time[0, 1] == pytest.approx(polyline_time_s(path, 1.0, 0.5))
    wall = [Footprint((5.0, 5.0), (0.1, 5.0), 0.0)]  # the map's full height: no way round
    road = RoadMap([(2.0, 5.0), (8.0, 5.0), (2.0, 1.0)], (10.0, 10.0), wall, 1.0, 0.5)
    assert road.reachable(0) == [0, 2] and math.isinf(road.dist[0, 1])


def test_a_start_inside_the_inflation_still_leaves():
    """A start 0.42 m from a box face (inside the 0.45 m test growth, outside the drone's 0.375 m
    radius) keeps its edges, tested with its own 0.42 m margin; the rest of the path keeps 0.45 m.
    A start inside the box itself has none."""
    box = [Footprint((5.0, 5.0), (1.0, 1.0), 0.0)]
    road = RoadMap([(8.0, 5.0), (6.42, 5.0)], (10.0, 10.0), box, 1.0, 0.5, inflation_m=0.5)
    assert road.reachable(1) == [0, 1] and road.node_grow_m[1] == pytest.approx(0.42)
    assert road.dist[1, 0] == pytest.approx(8.0 - 6.42)  # straight out, away from the box
    road = RoadMap([(2.0, 5.0), (6.42, 5.0)], (10.0, 10.0), box, 1.0, 0.5, inflation_m=0.5)
    path = road.path(1, 0)
    assert len(path) > 2 and not box[0].crosses(path[0], path[1], 0.42)
    assert not any(box[0].crosses(a, b, 0.45) for a, b in itertools.pairwise(path[1:]))
    road = RoadMap([(2.0, 5.0), (5.5, 5.0)], (10.0, 10.0), box, 1.0, 0.5, inflation_m=0.5)
    assert road.reachable(1) == [1] and road.reachable(0) == [0]


def test_trapezoid_time_and_sampled_route():
    assert segment_time_s(6.0, 1.0, 0.5) == pytest.approx(6.0 + 2.0)  # L/v + v/a
    assert segment_time_s(1.0, 1.0, 0.5) == pytest.approx(2 * math.sqrt(2.0))  # triangle, L < v^2/a
    pts = sample_route((0.0, 0.0), [(6.0, 0.0), (6.0, 1.0)], None, 1.0, 0.5, 20.0, 0.01)
    t_first = segment_time_s(6.0, 1.0, 0.5)
    assert np.allclose(pts[round(t_first / 0.01)], (6.0, 0.0), atol=1e-6)
    assert np.allclose(pts[-1], (6.0, 1.0))
    assert np.abs(np.diff(pts, axis=0)).max() / 0.01 <= 1.0 + 1e-6  # never faster than v


def test_exact_cycle_is_the_best_of_all_orders():
    rng = np.random.default_rng(3)
    for n in (3, 5, 6):
        xy = rng.uniform(0, 10, (n, 2))
        cost = np.linalg.norm(xy[:, None] - xy[None], axis=-1)
        order = best_cycle(cost)
        brute = min(cycle_cost([0, *p], cost) for p in itertools.permutations(range(1, n)))
        assert sorted(order) == list(range(n))
        assert cycle_cost(order, cost) == pytest.approx(brute)
    xy = rng.uniform(0, 10, (11, 2))  # beyond the exact limit: a valid, 2-opt-improved cycle
    cost = np.linalg.norm(xy[:, None] - xy[None], axis=-1)
    assert sorted(best_cycle(cost)) == list(range(11))


def test_tour_plans_on_the_paper_scenarios():
    wall = load_scenario("wall", CALIBRATED)
    plan, _ = plan_tour(wall, 0.9, 0.5)
    assert plan.unreachable == ["P4", "P5"] and sorted(plan.order_names) == ["P1", "P2", "P3"]
    obstacle = load_scenario("obstacle", CALIBRATED)
    plan, _ = plan_tour(obstacle, 0.9, 0.5)
    assert sorted(plan.order_names) == ["P1", "P2", "P3", "P4", "P5"] and not plan.unreachable
    # every leg flown, lead-in included, keeps clear of the box grown by 0.45 m
    legs = np.vstack([obstacle.start_xyz_m[:2], plan.waypoints_xy, plan.waypoints_xy[plan.loop_start]])
    for fp in footprints(obstacle):
        assert not any(fp.crosses(a, b, 0.45) for a, b in itertools.pairwise(legs))
    # 2 N entry/direction options, scored on the scenario; the chosen one is the best scored
    assert len(plan.options) == 10
    best = min(plan.options, key=lambda o: o["predicted_J"])
    assert best["order"] == plan.order_names


# --- tsp in closed loop ----------------------------------------------------------------------


def test_tsp_on_distributed_cycles_in_a_fixed_order_at_the_modelled_period():
    scenario = load_scenario("distributed", CALIBRATED)
    controller = TSPTour()
    data = run(scenario, controller, duration_s=130.0)
    plan = controller.plan
    names = [p.name for p in scenario.pois]
    order = [names.index(n) for n in plan.order_names]
    # the visits, from the first visit of the entry POI on, repeat the tour's order
    visits = visit_times(data)
    t_entry = visits[order[0]][0]
    events = sorted((t, i) for i, ts in enumerate(visits) for t in ts if t >= t_entry)
    seq = [i for _, i in events]
    assert len(seq) >= 2 * len(order) + 1
    assert seq == [order[k % len(order)] for k in range(len(seq))]
    # measured period (every complete revisit interval of every POI) against the model
    intervals = np.concatenate([np.diff([t for t in ts if t >= t_entry]) for ts in visits])
    assert intervals.size >= len(order)
    cruise = plan.length_m / controller.speed_m_s
    assert plan.period_s == pytest.approx(cruise + plan.n_stops * controller.speed_m_s / controller.accel_m_s2)
    assert np.all(np.abs(intervals / plan.period_s - 1.0) < 0.15), (intervals, plan.period_s)
    # the speed bound and every other bound of Section IV hold (1% tolerance)
    assert broken_bounds(data) == []
    assert not data.contact.any()
    assert np.abs(data.state[:, 6:8]).max() > 0.95 * scenario.params.bounds.vxy_m_s  # it flies at the bound


@pytest.mark.slow
def test_tsp_round_the_box_and_before_the_wall_keeps_its_distance():
    for name in ("obstacle", "wall"):
        scenario = load_scenario(name, CALIBRATED)
        data = run(scenario, TSPTour(), duration_s=60.0)
        m = patrol_metrics(data)
        assert broken_bounds(data) == [], name
        assert m["min_ray_distance_m"] > 0.45 and m["min_clearance_m"] > 0.45 and m["contact_steps"] == 0
    # the wall: the reachable POIs are all visited, the two behind it never
    assert [v["visits"] > 0 for v in m["per_poi"].values()] == [True, True, True, False, False]


# --- greedy ----------------------------------------------------------------------------------


def test_greedy_targets_only_the_hottest_at_its_decision_times():
    scenario = load_scenario("distributed", CALIBRATED)
    controller = Greedy()
    data = run(scenario, controller, duration_s=90.0)
    dt = scenario.params.sim.control_period_s
    assert len(controller.decisions) >= 5
    kinds = {d.kind for d in controller.decisions}
    assert "start" in kinds and "arrival" in kinds
    for d in controller.decisions:
        k = round(d.t_s / dt)
        assert data.t_s[k] == pytest.approx(d.t_s)
        logged = data.heat[k]  # the heat the loop logged at that step: what the controller saw
        assert np.allclose(logged, d.heat)
        assert logged[d.target] >= logged.max() - 1e-9, (d, logged)  # the hottest (ties: any of them)
    assert broken_bounds(data) == [] and not data.contact.any()
    # it patrols: every POI visited
    assert min(len(v) for v in visit_times(data)) >= 1


def test_greedy_on_the_wall_targets_the_hottest_reachable_poi():
    scenario = load_scenario("wall", CALIBRATED)
    controller = Greedy()
    data = run(scenario, controller, duration_s=40.0)
    assert controller.unreachable == ["P4", "P5"]
    dt = scenario.params.sim.control_period_s
    for d in controller.decisions:
        reachable_heat = data.heat[round(d.t_s / dt)][:3]
        assert d.target < 3 and reachable_heat[d.target] >= reachable_heat.max() - 1e-9


def free_scenario(pois, start=(5.0, 5.0, 1.8)) -> Scenario:
    return Scenario(
        name="free",
        description="",
        source=Path("test"),
        map_size_m=(10.0, 10.0),
        pois=tuple(POI(f"P{i + 1}", xy) for i, xy in enumerate(pois)),
        start_xyz_m=start,
        start_yaw_rad=0.0,
        floor_urdf=None,
        obstacles=(),
        params=paper(),
        duration_s=60.0,
    )


def fly_kinematic(controller, heat, seconds, t0=0.0, dt=0.05) -> float:
    """Drive a controller for `seconds` from t0 with a drone that sits exactly on its carrot (no
    plant: fast) and a fixed observed heat; returns the clock at the end."""
    t = t0
    for _ in range(round(seconds / dt)):
        controller.act(Observation(t, make_state(controller.carrot), np.full(4, 12.0), np.asarray(heat, dtype=float)))
        t += dt
    return t


def test_greedy_dwells_within_the_hysteresis_and_leaves_beyond_it():
    scenario = free_scenario([(3.0, 5.0), (7.0, 5.0)], start=(3.0, 4.0, 1.8))
    controller = Greedy(hysteresis=0.1)
    controller.reset(scenario)
    # P1 hottest at the start: it flies there, arrives, P1 still hottest: it dwells
    t = fly_kinematic(controller, (0.6, 0.5), 8.0)
    assert [d.kind for d in controller.decisions] == ["start", "arrival"]
    assert [d.target for d in controller.decisions] == [0, 0] and controller.mode == "dwell"
    # P2 overtakes P1 by less than the hysteresis: no decision, it stays
    t = fly_kinematic(controller, (0.5, 0.58), 5.0, t)
    assert len(controller.decisions) == 2 and controller.mode == "dwell"
    # by more: one switch (within a check period), to the hottest
    fly_kinematic(controller, (0.5, 0.65), controller.check_period_s + 0.05, t)
    assert len(controller.decisions) == 3
    assert [d.kind for d in controller.decisions][-1] == "switch" and controller.decisions[-1].target == 1
    assert controller.mode == "transit"


def test_greedy_arrival_scores_the_heat_gained_on_the_way_minus_the_flight_time():
    scenario = free_scenario([(1.0, 1.0), (5.0, 6.0), (9.0, 9.0)], start=(5.0, 5.0, 1.8))
    controller = GreedyArrival()
    controller.reset(scenario)
    s = controller.start_index
    obs = Observation(0.0, make_state((5.0, 5.0, 1.8)), np.full(4, 12.0), np.array([0.5, 0.5, 0.5]))
    scores = controller.scores(obs)
    w = 0.4 * scenario.params.heat.rate_factor
    assert controller.time_weight_per_s == pytest.approx(w)
    tau = controller.flight_time_s[s]
    gain = controller.gain_on_way[s]
    assert np.allclose(scores, np.minimum(0.5 + gain, 1.0) - w * tau)
    assert gain[0] > gain[1] > 0  # the far POI heats more on the (longer) way there
    assert tau[1] == pytest.approx(segment_time_s(1.0, controller.speed_m_s, controller.accel_m_s2))
    fly_kinematic(controller, (0.5, 0.5, 0.5), 0.1)
    assert controller.decisions[0].target == int(np.argmax(scores))


def test_greedy_breaks_ties_between_saturated_pois_by_flight_time():
    scenario = free_scenario([(9.0, 9.0), (6.0, 5.0), (1.0, 1.0)], start=(5.0, 5.0, 1.8))
    controller = Greedy()
    controller.reset(scenario)
    fly_kinematic(controller, (1.0, 1.0, 1.0), 0.1)
    assert controller.decisions[0].target == 1  # all at xi_max: the nearest


# --- the registry ----------------------------------------------------------------------------


def test_registry_builds_the_baselines_with_settings():
    assert isinstance(registry.make_controller("tsp"), TSPTour)
    assert registry.make_controller("greedy", {"hysteresis": 0.2}).hysteresis == 0.2
    assert isinstance(registry.make_controller("greedy-arrival"), GreedyArrival)
    with pytest.raises(ValueError, match="bad settings for controller 'tsp'"):
        registry.make_controller("tsp", {"nope": 1})


def test_a_controller_whose_module_is_missing_says_it_is_not_available(monkeypatch):
    factory = registry._optional("nmpc", "sandbox.control.no_such_module", "NMPC")
    monkeypatch.setitem(registry.CONTROLLERS, "nmpc", (factory, "test"))
    with pytest.raises(registry.ControllerNotAvailable, match="controller 'nmpc' is not available yet"):
        registry.make_controller("nmpc")
    assert not registry.is_available("nmpc") and registry.is_available("tsp")
    no_class = registry._optional("nmpc", "sandbox.control.baselines", "NoSuchClass")
    monkeypatch.setitem(registry.CONTROLLERS, "nmpc", (no_class, "test"))
    with pytest.raises(registry.ControllerNotAvailable, match="has no class NoSuchClass"):
        registry.make_controller("nmpc")


# --- the road map's search, and tours inside the map ----------------------------------------


@pytest.mark.parametrize("name", ["conglomerate", "distributed", "wall", "obstacle", "arena"])
def test_road_map_paths_are_the_shortest_on_its_visibility_graph(name):
    """RoadMap's search (planning.shortest_paths) against Floyd-Warshall on the same graph, on the
    five paper scenarios: the same lengths, and each path's polyline has its length."""
    sc = load_scenario(name, CALIBRATED)
    pois = np.array([p.xy_m for p in sc.pois]).reshape(-1, 2)
    road = RoadMap(np.vstack([pois, sc.start_xyz_m[:2]]), sc.map_size_m, footprints(sc), 0.9, 0.5)
    W = road._graph.toarray()
    m = len(road.nodes)
    D = np.where((W > 0) | (W.T > 0), np.maximum(W, W.T), np.inf)
    np.fill_diagonal(D, 0.0)
    for k in range(m):
        D = np.minimum(D, D[:, k : k + 1] + D[k : k + 1, :])
    n = len(road.points)
    assert np.array_equal(np.isinf(road.dist), np.isinf(D[:n, :n]))
    finite = np.isfinite(D[:n, :n])
    assert np.allclose(road.dist[finite], D[:n, :n][finite])
    for i, j in zip(*np.nonzero(finite), strict=True):
        assert polyline_length_m(road.path(i, j)) == pytest.approx(road.dist[i, j])


@pytest.mark.parametrize("kind", ["border-pois", "mix"])
@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_tsp_tour_stays_inside_the_map(kind, seed, tmp_path):
    """On generated worlds with POIs on the map's border, the tour flies to points that keep the
    inflation margin from the map's edges (its corner waypoints are inside the map, as before),
    each within the visit radius of the POI it stands in for."""
    sc = worldgen.generate(kind, seed, tmp_path)
    plan, _ = plan_tour(sc, 0.9, 0.5)
    size = np.asarray(sc.map_size_m)
    wps = plan.waypoints_xy
    assert np.all(wps >= 0.0) and np.all(wps <= size)
    fly = flight_points(sc)
    assert np.all(fly >= INFLATION_M - 1e-9) and np.all(fly <= size - INFLATION_M + 1e-9)
    for i in plan.order:  # every POI of the tour is flown to at its flight point
        assert np.min(np.linalg.norm(wps - fly[i], axis=1)) < 1e-9
    pois = np.array([p.xy_m for p in sc.pois])
    on_edge = np.any((pois < INFLATION_M) | (pois > size - INFLATION_M), axis=1)
    assert on_edge.any()  # the kind puts POIs on the border
    assert np.all(np.linalg.norm(fly - pois, axis=1) < 1.0)  # visited from there (1 m radius)
    assert np.allclose(fly[~on_edge], pois[~on_edge])  # the others are flown to exactly


@pytest.mark.slow
def test_tsp_flies_a_border_world_without_leaving_the_map(tmp_path):
    """border-pois-000 (30 s): the tour that left the map there (FAILED left-map) now stays on it,
    without contact, and visits every POI it reaches in that time."""
    sc = worldgen.generate("border-pois", 0, tmp_path)
    data = run(sc, TSPTour(), duration_s=30.0, seed=0)
    v = verdict(data)
    assert "left-map" not in v.codes and v.ok
    pos = data.state[:, :2]
    assert pos.min() >= 0.0 and np.all(pos <= np.asarray(sc.map_size_m))
