"""sandbox.worldgen: seeded, feasible, and each kind builds what it claims (checked on the world
as `load_scenario` reads it back from the written TOML and URDFs)."""

from __future__ import annotations

import argparse
import itertools
import math

import numpy as np
import pytest

from sandbox import worldgen
from sandbox.geometry import Footprint
from sandbox.scenario import check_world, collision_radius_m, load_scenario

SEEDS = (0, 1, 2, 3)


@pytest.fixture(scope="module")
def base():
    return load_scenario(worldgen.DEFAULT_BASE)


def footprint_of(scenario, part_name: str) -> list[Footprint]:
    (obstacle,) = [o for o in scenario.obstacles if o.urdf.stem == part_name]
    return [box.footprint() for box in obstacle.boxes]


def poi_xy(scenario, name: str) -> np.ndarray:
    return np.array(next(p.xy_m for p in scenario.pois if p.name == name))


@pytest.mark.parametrize("kind", tuple(worldgen.KINDS))
def test_every_kind_loads_from_its_files_and_passes_the_world_check(kind, base, tmp_path):
    for seed in SEEDS:
        lay = worldgen.layout(kind, seed, base)
        path = worldgen.write_world(lay, tmp_path / f"s{seed}")
        sc = load_scenario(path)
        assert sc.warnings == () and check_world(sc) == ()
        assert sc.name == f"{kind}-{seed:03d}" and len(sc.pois) == worldgen.DEFAULT_POIS and sc.obstacles
        assert sc.floor_urdf is not None and sc.floor_urdf.parent == tmp_path / f"s{seed}"
        # the files are the layout: same boxes, POIs and start
        loaded = [b for o in sc.obstacles for b in o.boxes]
        assert len(loaded) == len(lay.footprints())
        for box, fp in zip(loaded, lay.footprints(), strict=True):
            np.testing.assert_allclose(box.footprint().corners(), fp.corners(), atol=1e-9)
            assert box.z_extent_m() == (0.0, worldgen.HEIGHT_M)
        np.testing.assert_allclose([p.xy_m for p in sc.pois], lay.pois_xy)
        assert sc.start_xyz_m == (*lay.start_xy, base.start_xyz_m[2])
        assert sc.params == base.params and sc.controller == base.controller
        # POIs apart and clear of every obstacle by more than the collision radius
        xy = np.array([p.xy_m for p in sc.pois])
        spacing = np.linalg.norm(xy[:, None] - xy[None], axis=-1) + np.eye(len(xy)) * 99
        assert spacing.min() >= worldgen.POI_SPACING_M - 1e-9
        fps = sc.footprints()
        assert min(float(np.min(fp.distance(xy))) for fp in fps) >= collision_radius_m(sc.params)


@pytest.mark.parametrize("kind", tuple(worldgen.KINDS))
def test_same_seed_same_world_other_seed_other_world(kind, base, tmp_path):
    a = worldgen.write_world(worldgen.layout(kind, 5, base), tmp_path / "a").read_text()
    b = worldgen.write_world(worldgen.layout(kind, 5, base), tmp_path / "b").read_text()
    c = worldgen.write_world(worldgen.layout(kind, 6, base), tmp_path / "c").read_text()
    assert a == b and a != c
    for urdf in (tmp_path / "a").glob("*.urdf"):
        assert urdf.read_text() == (tmp_path / "b" / urdf.name).read_text()


@pytest.mark.parametrize("seed", SEEDS)
def test_corridor_has_two_parallel_walls_with_the_gap_it_claims(seed, base, tmp_path):
    sc = worldgen.generate("corridor", seed, tmp_path, base)
    claims = worldgen.layout("corridor", seed, base).claims
    (a,), (b,) = (footprint_of(sc, name) for name in claims["corridor_walls"])
    assert a.half_xy == b.half_xy and math.isclose(a.yaw_rad, b.yaw_rad, abs_tol=1e-12)
    assert 2 * a.half_xy[0] == pytest.approx(claims["length_m"], abs=1e-3) and 5.0 <= claims["length_m"] <= 7.0
    thickness = 2 * a.half_xy[1]
    normal = np.array([-math.sin(a.yaw_rad), math.cos(a.yaw_rad)])
    axis = np.array([math.cos(a.yaw_rad), math.sin(a.yaw_rad)])
    offset = np.asarray(b.center_xy) - np.asarray(a.center_xy)
    assert abs(offset @ axis) < 1e-6  # side by side, not staggered
    gap = abs(offset @ normal) - thickness
    assert gap == pytest.approx(claims["gap_m"], abs=1e-9) and 1.8 - 2e-3 <= claims["gap_m"] <= 2.2 + 2e-3
    mid = (np.asarray(a.center_xy) + np.asarray(b.center_xy)) / 2
    for name in claims["pois_inside"]:  # between the walls, within their length
        rel = poi_xy(sc, name) - mid
        assert abs(rel @ normal) < gap / 2 and abs(rel @ axis) < a.half_xy[0]


@pytest.mark.parametrize("seed", SEEDS)
def test_behind_pois_are_hidden_from_the_start_yet_reachable(seed, base, tmp_path):
    sc = worldgen.generate("behind", seed, tmp_path, base)
    names = worldgen.layout("behind", seed, base).claims["behind_pois"]
    assert len(names) >= 2
    start = np.array(sc.start_xyz_m[:2])
    for name in names:
        assert any(fp.crosses(start, poi_xy(sc, name)) for fp in sc.footprints())
    assert sc.warnings == ()  # so every one is reachable with the comfortable clearance


@pytest.mark.parametrize("seed", SEEDS)
def test_l_shape_pocket_poi_lies_in_the_pocket(seed, base, tmp_path):
    sc = worldgen.generate("l-shape", seed, tmp_path, base)
    claims = worldgen.layout("l-shape", seed, base).claims
    (obstacle,) = [o for o in sc.obstacles if o.urdf.stem == claims["l_part"]]
    assert len(obstacle.boxes) == 2  # one URDF, two collision boxes
    t = claims["thickness_m"]
    arm_a, arm_b = claims["arm_lengths_m"]
    c, s = math.cos(obstacle.yaw_rad), math.sin(obstacle.yaw_rad)
    rel = poi_xy(sc, claims["pocket_poi"]) - np.asarray(obstacle.position_m[:2])
    local = np.array([c * rel[0] + s * rel[1], -s * rel[0] + c * rel[1]])
    assert t < local[0] < arm_a and t < local[1] < arm_b  # inside the L's inner corner
    distances = [float(box.footprint().distance(poi_xy(sc, claims["pocket_poi"]))) for box in obstacle.boxes]
    assert all(0.7 <= d <= 1.2 for d in distances)  # near both arms


@pytest.mark.parametrize("seed", SEEDS)
def test_pillars_walls_border_and_near_start_are_what_they_say(seed, base, tmp_path):
    sc = worldgen.generate("pillars", seed, tmp_path / "p", base)
    sides = [s for o in sc.obstacles for b in o.boxes for s in b.size_m[:2]]
    assert 5 <= len(sc.obstacles) <= 8 and max(sides) <= 0.3
    sc = worldgen.generate("walls", seed, tmp_path / "w", base)
    for box in (b for o in sc.obstacles for b in o.boxes):
        assert box.size_m[1] == worldgen.WALL_THICKNESS_M and 3.0 <= box.size_m[0] <= 6.0
    sc = worldgen.generate("border-pois", seed, tmp_path / "b", base)
    sx, sy = sc.map_size_m
    for name in worldgen.layout("border-pois", seed, base).claims["border_pois"]:
        x, y = poi_xy(sc, name)
        assert x in (0.0, sx) or y in (0.0, sy)
    sc = worldgen.generate("near-start", seed, tmp_path / "n", base)
    claims = worldgen.layout("near-start", seed, base).claims
    d_min = sc.params.bounds.d_min_m
    nearest = min(float(fp.distance(sc.start_xyz_m[:2])) for fp in sc.footprints())
    assert nearest == pytest.approx(claims["start_clearance_m"], abs=2e-3)
    assert d_min + 0.02 - 2e-3 <= nearest <= d_min + 0.3 + 2e-3  # outside the check's margins, yet near
    (part,) = footprint_of(sc, claims["start_part"])
    assert float(part.distance(sc.start_xyz_m[:2])) == pytest.approx(nearest, abs=1e-9)


def test_infeasible_requests_raise_a_clear_error(base):
    arena = load_scenario("arena")  # 3 x 5 m: no room for a 5-7 m corridor
    with pytest.raises(
        worldgen.WorldGenError,
        match=r"could not draw a feasible 'corridor' world from seed 0 in 5 "
        r"tries on 'arena' \(3 x 5 m, 5 POIs\); last problem: no room "
        r"for the corridor; try another seed",
    ):
        worldgen.layout("corridor", 0, arena, max_tries=5)
    with pytest.raises(worldgen.WorldGenError, match=r"last problem: could not place 40 POIs 1.5 m apart"):
        worldgen.layout("boxes", 0, base, n_pois=40, max_tries=3)
    with pytest.raises(
        ValueError, match=r"worldgen kind must be one of 'boxes', .*got 'pilars' \(did you mean 'pillars'\?\)"
    ):
        worldgen.layout("pilars", 0, base)
    with pytest.raises(ValueError, match="seed must be a non-negative integer"):
        worldgen.layout("boxes", -1, base)
    with pytest.raises(ValueError, match="n_pois must be a positive integer"):
        worldgen.layout("boxes", 0, base, n_pois=0)


def test_recon_worlds_command(tmp_path, capsys):
    parser = argparse.ArgumentParser(prog="recon")
    worldgen.register(parser.add_subparsers(dest="command"))
    args = parser.parse_args(["worlds", "generate", "--kind", "pillars", "--seed", "3", "--out", str(tmp_path)])
    assert args.func(args) == 0
    out = capsys.readouterr().out
    path = tmp_path / "pillars-003.toml"
    assert str(path) in out and f"recon run {path}" in out
    assert load_scenario(path).name == "pillars-003"
    args = parser.parse_args(["worlds", "list-kinds"])
    assert args.func(args) == 0
    listed = capsys.readouterr().out.splitlines()
    assert [line.split()[0] for line in listed] == list(worldgen.KINDS)
    from sandbox.cli import CLIError

    args = parser.parse_args(
        [
            "worlds",
            "generate",
            "--kind",
            "corridor",
            "--base",
            "arena",
            "--max-tries",
            "3",
            "--out",
            str(tmp_path / "x"),
        ]
    )
    with pytest.raises(CLIError, match="could not draw a feasible 'corridor' world"):
        args.func(args)
    with pytest.raises(SystemExit):
        parser.parse_args(["worlds", "generate", "--kind", "forest", "--out", str(tmp_path)])
    args = parser.parse_args(
        ["worlds", "generate", "--kind", "all", "--seed", "2", "--count", "2", "--out", str(tmp_path / "all")]
    )
    assert args.func(args) == 0
    written = sorted(p.name for p in (tmp_path / "all").glob("*/*.toml"))
    assert written == sorted(f"{k}-{s:03d}.toml" for k in worldgen.KINDS for s in (2, 3))
    assert len(capsys.readouterr().out.splitlines()) == 2 * len(worldgen.KINDS)


def test_family_is_every_kind_for_every_seed(base, tmp_path):
    worlds = worldgen.family(tmp_path, seeds=(7,), base=base)
    assert [w.name for w in worlds] == [f"{k}-007" for k in worldgen.KINDS]
    assert all(w.warnings == () and w.source.parent.name == w.name for w in worlds)


def test_a_base_with_its_own_params_and_controller_settings_is_carried_into_the_file(tmp_path):
    import dataclasses

    eight = [k * math.pi / 4 for k in range(8)]
    obstacle = dataclasses.replace(
        load_scenario("obstacle", {"sensors.angles_rad": eight}),
        controller={"name": "nmpc", "nmpc": {"d_backoff_m": 0.2}},
    )
    sc = worldgen.generate("pillars", 0, tmp_path, obstacle)
    assert sc.params == obstacle.params and len(sc.params.sensors.angles_rad) == 8
    assert sc.controller == {"name": "nmpc", "nmpc": {"d_backoff_m": 0.2}}


@pytest.mark.slow
def test_fly_runner_reports_the_targets_per_world(tmp_path):
    """The acceptance runner on one pillar world (20 s): one row per controller with the run's own
    figures, the default NMPC without contact, and a summary that says whether the targets hold."""
    rows = worldgen.fly_family(tmp_path, seeds=[0], kinds=["pillars"], duration_s=20.0)
    assert [(r["world"], r["controller"]) for r in rows] == [
        ("pillars-000", worldgen.FLY_CONTROLLERS[0]),
        ("pillars-000", "tsp"),
    ]
    nmpc = rows[0]
    assert nmpc["ok"] and nmpc["contact_steps"] == 0 and nmpc["bounds_broken"] == []
    assert nmpc["shield"] is not None and rows[1]["shield"] is None  # behind the layer; the reference bare
    assert nmpc["reachable"] == 5 and 0 <= nmpc["visited"] <= 5 and np.isfinite(nmpc["J"]) and nmpc["J"] > 0
    summary = worldgen.fly_summary(rows)
    assert summary["worlds"] == 1 and summary["median_heat_ratio"] == pytest.approx(rows[0]["J"] / rows[1]["J"])
    assert summary["targets_met"] == (nmpc["visited"] == 5 and nmpc["parks"] == 0 and summary["median_heat_ratio"] <= 1)
    table = worldgen.fly_table(rows)
    assert table[2].startswith("| pillars-000 | OK | 0 | 0 |")
    shield = nmpc["shield"]
    assert table[2].endswith(f"| {shield['filter']} / {shield['recovery']} |")
    assert ("targets met" in table[-1]) == summary["targets_met"]


def test_recon_worlds_fly_judges_the_default_controller_and_refuses_bad_choices(tmp_path):
    from sandbox.cli import CLIError
    from sandbox.control.registry import default_controller_name

    # the default controller of a run (the NMPC behind the safety layer), not the bare NMPC
    assert worldgen.FLY_CONTROLLERS == (default_controller_name({"name": "nmpc"}), "tsp")
    parser = argparse.ArgumentParser(prog="recon")
    worldgen.register(parser.add_subparsers(dest="command"))
    args = parser.parse_args(["worlds", "fly", "--out", str(tmp_path)])
    assert args.controller == worldgen.FLY_CONTROLLERS[0] and args.controller_set == []
    for argv, message in (
        (["--controller", "tsp"], "other than the tsp reference"),
        (["--controller", "nmpcx"], "registered controller"),
        (["--controller-set", "bogus=1"], "--controller-set: bad settings for controller 'nmpc'.*bogus"),
        (["--controller-set", "cost_to_go=geodesic", "--controller-set", "nope"], "--set needs section.key=value"),
    ):
        args = parser.parse_args(["worlds", "fly", "--out", str(tmp_path / "w"), "--count", "1", *argv])
        with pytest.raises(CLIError, match=message):
            args.func(args)
    assert not (tmp_path / "w").exists()  # refused before a world was written or flown


def test_fly_summary_counts_failures_as_failures():
    row = {
        "world": "w",
        "controller": worldgen.FLY_CONTROLLERS[0],
        "ok": False,
        "verdict": "FAILED (contact)",
        "contact_steps": 12,
        "bounds_broken": [],
        "reachable": 3,
        "visited": 3,
        "parks": 0,
        "park_s": 0.0,
        "J": 1.0,
    }
    ref = dict(row, controller="tsp", ok=True, verdict="OK", contact_steps=0, J=2.0)
    s = worldgen.fly_summary([row, ref])
    assert s["failed"] == 1 and s["worlds_with_contact"] == 1 and s["contact_steps"] == 12
    assert s["median_heat_ratio"] == 0.5 and not s["targets_met"]  # a lower J does not hide the contact


def test_the_coverage_time_is_the_tours_legs_at_the_speed_bound():
    """coverage_time_s on a world without obstacles: the tsp order's straight legs from the start,
    each timed rest to rest at the speed bound (t = L / v + v / a, or 2 sqrt(L / a) when short),
    the closing leg left out."""
    from sandbox.control.baselines import plan_tour, segment_time_s

    sc = load_scenario("distributed")
    v, a = sc.params.bounds.vxy_m_s, 0.5
    order = plan_tour(sc, v, a, entry="nearest")[0].order
    xy = sc.poi_gains().xy_m
    points = [np.asarray(sc.start_xyz_m[:2]), *(xy[k] for k in order)]
    legs = [float(np.linalg.norm(q - p)) for p, q in itertools.pairwise(points)]
    expected = sum(L / v + v / a if L >= v * v / a else 2 * math.sqrt(L / a) for L in legs)
    assert expected == pytest.approx(sum(segment_time_s(L, v, a) for L in legs))
    assert worldgen.coverage_time_s(sc) == pytest.approx(expected, rel=1e-9)
    assert len(order) == len(sc.pois) and 20.0 < expected < 90.0  # a 10 x 10 m map: judged in 90 s


def test_an_unvisited_poi_in_a_run_shorter_than_the_tour_needs_is_not_judged_and_not_met():
    judged = worldgen.FLY_CONTROLLERS[0]

    def row(world, controller, visited, duration_s, coverage_s):
        return {
            "world": world,
            "controller": controller,
            "ok": True,
            "verdict": "OK",
            "contact_steps": 0,
            "bounds_broken": [],
            "reachable": 6,
            "visited": visited,
            "duration_s": duration_s,
            "coverage_s": coverage_s,
            "visits_judged": duration_s >= coverage_s,
            "parks": 0,
            "park_s": 0.0,
            "J": 1.0,
            "shield": None,
        }

    short = [row("big", judged, 3, 90.0, 109.4), row("big", "tsp", 5, 90.0, 109.4)]
    s = worldgen.fly_summary(short)
    assert s["unvisited_worlds"] == 0 and s["unvisited_unjudged"] == 1 and not s["targets_met"]
    table = worldgen.fly_table(short)
    assert "3/6 (not judged: a tour needs 109 s)" in table[2]
    assert "1 more with one unvisited in a run shorter than the tour needs" in table[-1]
    assert "targets NOT met" in table[-1]
    long = [row("big", judged, 5, 330.0, 109.4), row("big", "tsp", 6, 330.0, 109.4)]
    s = worldgen.fly_summary(long)
    assert s["unvisited_worlds"] == 1 and s["unvisited_unjudged"] == 0 and not s["targets_met"]
    assert "not judged" not in "".join(worldgen.fly_table(long))
    done = [row("big", judged, 6, 90.0, 109.4), row("big", "tsp", 6, 90.0, 109.4)]
    assert worldgen.fly_summary(done)["targets_met"]  # all visited: met, however short the run


def test_reachable_pois_leave_out_those_the_world_check_cannot_reach():
    wall = load_scenario("wall")  # its POIs behind the wall are warned unreachable
    reach = worldgen.reachable_pois(wall)
    warned = [k for k in range(len(wall.pois)) if any(w.startswith(f"pois[{k}]") for w in wall.warnings)]
    assert warned == [3, 4] and reach == [0, 1, 2]


@pytest.mark.slow
def test_the_default_controller_meets_issue_10s_targets_on_the_generated_family(tmp_path):
    """Issue 10's acceptance, flown as `recon worlds fly --count 4 --duration 90 --jobs 2` does:
    the 36 generated worlds (4 seeds x 9 kinds), 90 s each, the default controller and the tsp
    tour. Every world: a verdict OK (no fall, tumble or bound broken), 0 contact steps, every
    reachable POI visited, no park; and the median J(default) / J(tsp) at most 1."""
    rows = worldgen.fly_family(tmp_path, seeds=SEEDS, duration_s=90.0, jobs=2)
    s = worldgen.fly_summary(rows)
    assert s["worlds"] == len(SEEDS) * len(worldgen.KINDS) >= 30
    bad = [
        (r["world"], r["verdict"], r["contact_steps"], f"{r['visited']}/{r['reachable']}", r["parks"])
        for r in rows
        if r["controller"] == s["controller"]
        and not (r["ok"] and r["contact_steps"] == 0 and r["visited"] == r["reachable"] and r["parks"] == 0)
    ]
    assert not bad, f"worlds missing a target (world, verdict, contact steps, visited, parks): {bad}"
    assert s["median_heat_ratio"] <= 1.0, f"median J / J_tsp {s['median_heat_ratio']:.3f} > 1"
    assert s["targets_met"]


def test_the_heat_ratio_leaves_out_worlds_where_the_reference_failed():
    """A tsp tour that fell has the J of a drone on the floor: no ratio against it."""

    def row(world, controller, ok, J):
        return {
            "world": world,
            "controller": controller,
            "ok": ok,
            "verdict": "OK" if ok else "FAILED (below-floor)",
            "contact_steps": 0,
            "bounds_broken": [],
            "visited": 5,
            "reachable": 5,
            "parks": 0,
            "park_s": 0.0,
            "J": J,
            "shield": None,
        }

    judged = worldgen.FLY_CONTROLLERS[0]
    rows = [
        row("a", judged, True, 1.0),
        row("a", "tsp", True, 2.0),
        row("b", judged, True, 3.0),
        row("b", "tsp", False, 1.0),
    ]
    s = worldgen.fly_summary(rows)
    assert s["median_heat_ratio"] == pytest.approx(0.5) and s["reference_failed"] == 1 and s["targets_met"]
    table = worldgen.fly_table(rows)
    assert "| b | OK |" in table[3] and "| nan |" in table[3]
    assert "(over the 1 worlds where tsp is OK)" in table[-1]
    rows[1]["ok"] = False
    assert math.isnan(worldgen.fly_summary(rows)["median_heat_ratio"]) and not worldgen.fly_summary(rows)["targets_met"]
