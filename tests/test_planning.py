"""sandbox.planning's graph search and geodesic guide, and the NMPC's cost-to-go built on them
(sandbox.control.ocp.travel_gains, NMPCSettings.cost_to_go): the pull points along the
geodesic path, its size is the derived cost-to-go, the setting refuses unknown values, and
(slow) a pocket world is patrolled without parking."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.sparse import coo_matrix

from sandbox import worldgen
from sandbox.control.nmpc import NMPC, NMPCSettings
from sandbox.control.nmpc_solvers import compiler_available
from sandbox.control.ocp import TRAVEL_SHARE_MAX, XI_FLOOR, NMPCParamLayout, travel_gains
from sandbox.model.layout import N_STATE, S
from sandbox.planning import GeodesicGuide, shortest_paths
from sandbox.scenario import collision_radius_m


def test_shortest_paths_lengths_and_predecessors():
    # 0 -1- 1 -1- 2, and 0 -3- 2 (longer), 3 isolated; each edge stored once
    g = coo_matrix(([1.0, 1.0, 3.0], ([0, 1, 0], [1, 2, 2])), shape=(4, 4)).tocsr()
    dist, prev = shortest_paths(g, 0)
    assert dist[:3].tolist() == [0.0, 1.0, 2.0] and math.isinf(dist[3])
    assert prev.tolist() == [-1, 0, 1, -1]
    dist, prev = shortest_paths(g, 2)  # read as undirected
    assert dist[:3].tolist() == [2.0, 1.0, 0.0] and prev.tolist()[:3] == [1, 2, -1]


def behind_world(tmp_path):
    """A generated `behind` world: its first POI is hidden from the start by a box."""
    sc = worldgen.generate("behind", 0, tmp_path)
    name = worldgen.layout("behind", 0, worldgen.DEFAULT_BASE).claims["behind_pois"][0]
    j = [p.name for p in sc.pois].index(name)
    return sc, j


def test_guide_distances_go_round_the_box_and_are_straight_in_sight(tmp_path):
    sc, j = behind_world(tmp_path)
    b = sc.params.bounds
    guide = GeodesicGuide(sc.footprints(), b.x_m, b.y_m, sc.poi_gains().xy_m, collision_radius_m(sc.params))
    p0 = np.asarray(sc.start_xyz_m[:2])
    D = guide.distances(p0)
    straight = np.linalg.norm(sc.poi_gains().xy_m - p0, axis=1)
    assert D[j] > straight[j] * 1.05  # hidden: the path goes round
    assert np.isclose(D[j], guide.fields[j].at(p0))
    seen = [i for i in range(len(D)) if not any(fp.crosses(p0, sc.poi_gains().xy_m[i], 0.5) for fp in sc.footprints())]
    assert seen and np.allclose(D[seen], straight[seen])  # in sight: the straight distance


@pytest.mark.skipif(not compiler_available(), reason="no C compiler: the guide stays in numpy")
def test_compiled_guide_equals_numpy_to_the_last_bit():
    """GeodesicGuide through its C port (planning.GUIDE_C) gives numpy's virtual goals and
    geodesic distances to the last bit on a seeded family of worlds: 0-6 rotated boxes, goals
    inside a box (cut off) and in the open, cells of 0.1-0.25 m, points in the open, inside the
    grown boxes, on the grid's edge and off it; and the family exercises every branch (goal
    itself, straight in sight, moved along the path)."""
    from sandbox.geometry import Footprint

    rng = np.random.default_rng(16)
    moved = kept = cut = 0
    for trial in range(30):
        fps = [
            Footprint(
                (float(rng.uniform(1, 9)), float(rng.uniform(1, 9))),
                (float(rng.uniform(0.1, 1.5)), float(rng.uniform(0.1, 1.5))),
                float(rng.choice([0.0, rng.uniform(-3, 3)])),
            )
            for _ in range(int(rng.integers(0, 7)))
        ]
        goals = rng.uniform(0, 10, (int(rng.integers(1, 8)), 2))
        if fps and trial % 3 == 0:
            goals[0] = fps[0].center_xy  # inside a box: cut off
        cell = float(rng.choice([0.1, 0.2, 0.25]))
        fast = GeodesicGuide(fps, (0, 10), (0, 10), goals, 0.3, cell, compiled=True)
        slow = GeodesicGuide(fps, (0, 10), (0, 10), goals, 0.3, cell, compiled=False)
        points = rng.uniform(-0.5, 10.5, (40, 2))
        points[:3] = [[0.0, 0.0], [10.0, 5.0], [5.0, 10.0]]  # on the grid's edges
        if fps:
            points[3] = fps[-1].center_xy  # deep in a grown box
        for p in points:
            v = fast.virtual_goals(p)
            assert np.array_equal(v, slow.virtual_goals(p)), f"trial {trial}, p0 {p}: virtual goals differ"
            assert np.array_equal(fast.distances(p), slow.distances(p)), f"trial {trial}, p0 {p}: distances differ"
            same = np.all(v == goals, axis=1)
            moved += int((~same).sum())
            kept += int(same.sum())
            cut += int(np.isinf(slow.distances(p)).sum())
    assert moved > 100 and kept > 100 and cut > 10, (moved, kept, cut)


def test_travel_gains_target_the_largest_heat_per_metre_with_the_derived_weight():
    xi, D = np.array([0.2, 0.4, 0.0, 0.3]), np.array([1.0, 8.0, 3.0, np.inf])
    v, dt, N, q, qf, floor = 1.0, 0.05, 30, 250.0, 10.0, 2.0
    a = travel_gains(xi, D, v, dt, N, q, qf, floor)
    # scores 0.2 / 2 (floored), 0.4 / 8; the cool one and the unreachable one never
    assert np.flatnonzero(a).tolist() == [0]
    g = q * (0.2**2 + 0.4**2 + 0.3**2) / (dt * v)  # cost per metre: stage cost per s x s per m
    C = (N - 1) * q + qf
    uncapped = g / (2 * 0.2 * C)
    assert a[0] == pytest.approx(min(uncapped, TRAVEL_SHARE_MAX * 0.2 / (v * N * dt)))
    # below the cap the gain scales it, and a cooler target's heat is floored at XI_FLOOR
    a = travel_gains(np.array([0.01, 0.0]), np.array([1.0, 1.0]), v, dt, N, q, qf, floor, gain=1.0)
    assert a[0] == pytest.approx(
        min(q * 0.01**2 / (dt * v) / (2 * XI_FLOOR * C), TRAVEL_SHARE_MAX * 0.01 / (v * N * dt))
    )
    assert not travel_gains(np.zeros(3), np.ones(3), v, dt, N, q, qf, floor).any()
    with pytest.raises(ValueError, match="speed_m_s"):
        travel_gains(xi, D, 0.0, dt, N, q, qf, floor)


def test_the_cost_to_go_pulls_along_the_geodesic_path(tmp_path):
    """At the start of a `behind` world, with only the hidden POI warm, the travel term of the
    predictor's heat law lowers that POI's predicted heat fastest along the path's first
    direction round the box (a_j v dt l / sqrt(l^2 + sigma_max^2) per step at speed v, l the
    distance to the virtual POI), not along the straight line into the box, and not at all
    across the path."""
    sc, j = behind_world(tmp_path)
    xi0 = np.zeros(len(sc.pois))
    xi0[j] = 0.5
    ctrl = NMPC(cost_to_go="geodesic")
    ctrl.reset(sc)
    zeta = np.zeros(ctrl.ocp.nz)
    zeta[[S.X, S.Y, S.Z]] = sc.start_xyz_m
    zeta[ctrl.layout.xi] = xi0
    q = ctrl.stage_params(zeta)
    lay = ctrl.ocp.model.params
    assert isinstance(lay, NMPCParamLayout) and q[lay.psi_ray] == zeta[S.PSI] and q.size == lay.size
    a = q[lay.travel]
    assert np.flatnonzero(a).tolist() == [j] and a[j] > 0
    p0 = zeta[[S.X, S.Y]]
    virtual = q[lay.xy].reshape(-1, 2, order="F")[j]
    path_dir = (virtual - p0) / np.linalg.norm(virtual - p0)
    goal = sc.poi_gains().xy_m[j]
    straight_dir = (goal - p0) / np.linalg.norm(goal - p0)
    assert path_dir @ straight_dir < math.cos(math.radians(10))  # the box is in the way
    # the path's first direction is where the geodesic field falls fastest
    guide, r = ctrl.guide, 0.3
    D0 = guide.fields[j].at(p0)
    slope = (guide.fields[j].at(p0 + r * path_dir) - D0) / r
    assert slope == pytest.approx(-1.0, abs=0.1)

    none = NMPC(cost_to_go="none")
    none.reset(sc)
    q_none = none.stage_params(zeta)
    dt, v = ctrl.dt, 0.5
    u = ctrl.u_hover

    def travel_drop(direction):
        z = zeta.copy()
        z[[S.VX, S.VY]] = v * np.asarray(direction)
        with_term = np.asarray(ctrl.F(z, u, q)).ravel()[ctrl.layout.xi][j]
        without = np.asarray(none.F(z, u, q_none)).ravel()[none.layout.xi][j]
        return without - with_term

    along = travel_drop(path_dir)
    # the distance to the virtual POI, smoothed within the widest cooling well
    l_virtual = float(np.linalg.norm(virtual - p0))
    smooth = l_virtual / math.hypot(l_virtual, sc.params.heat.sigma_max_m)
    assert along == pytest.approx(a[j] * v * dt * smooth, rel=0.02)
    assert travel_drop(straight_dir) == pytest.approx(along * (path_dir @ straight_dir), rel=0.05)
    across = np.array([-path_dir[1], path_dir[0]])
    assert abs(travel_drop(across)) < 0.02 * along
    assert travel_drop(-path_dir) == pytest.approx(-along, rel=0.02)


def test_cost_to_go_setting_refuses_unknown_values():
    with pytest.raises(ValueError, match="geodesic") as err:
        NMPCSettings(cost_to_go="geodesc")
    assert "none" in str(err.value)
    assert NMPCParamLayout(3).size == 19  # no travel block: the paper's q, 6 per POI and psi_ray
    with pytest.raises(ValueError, match="cost_to_go_gain"):
        NMPCSettings(cost_to_go_gain=-1.0)
    assert NMPCSettings().cost_to_go == "geodesic"  # the default: the parks remedy (docs/safety.md)
    assert NMPCSettings.from_preset("paper-literal").cost_to_go == "none"
    # without it the stage parameters are the paper's: no travel block
    assert NMPCParamLayout(3).size == NMPCParamLayout(3, cost_to_go=True).size - 5  # 3 gains, travel_from


@pytest.mark.slow
def test_no_parking_in_an_l_pocket_world(tmp_path):
    """l-shape-003 of the generated family (90 s, seeded): with cost_to_go "none" the drone sat
    in the pocket of the L for 55 s (docs/safety.md); with "geodesic" and heat_cold "fading" (the
    parks remedy, an option) it parks nowhere, without contact, visiting every POI."""
    from sandbox.loop import run
    from sandbox.metrics import parks, patrol_metrics
    from sandbox.verdict import verdict

    sc = worldgen.generate("l-shape", 3, tmp_path)
    data = run(sc, NMPC(cost_to_go="geodesic", heat_cold="fading"), duration_s=90.0, seed=0)
    m = patrol_metrics(data)
    assert verdict(data).ok and m["contact_steps"] == 0
    assert parks(data) == []
    assert all(m["per_poi"][n]["visits"] > 0 for n in data.poi_names)
    assert data.state.shape[1] >= N_STATE
