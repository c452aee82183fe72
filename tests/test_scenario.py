"""The scenario loader: the five shipped worlds, the TOML schema, and its error messages."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest

from sandbox.scenario import (
    WORLDS_DIR,
    Scenario,
    ScenarioError,
    check_world,
    farthest_corner_m,
    list_scenarios,
    load_scenario,
)

SHIPPED = ("arena", "conglomerate", "distributed", "obstacle", "wall")

# --- throwaway URDFs and TOML files -------------------------------------------------------------

BOX_URDF = """<?xml version="1.0"?>
<robot name="crate">
  <link name="base">
    <collision>
      <origin xyz="{xyz}" rpy="{rpy}"/>
      <geometry>{geometry}</geometry>
    </collision>
  </link>
</robot>
"""


def write_urdf(
    folder: Path,
    name: str = "crate.urdf",
    xyz: str = "0 0 1.5",
    rpy: str = "0 0 0",
    geometry: str = '<box size="2 2 3"/>',
) -> Path:
    path = folder / name
    path.write_text(BOX_URDF.format(xyz=xyz, rpy=rpy, geometry=geometry))
    return path


HEADER = 'name = "t"\ndescription = "a test world"\nduration_s = 60.0\n'
MAP = "[map]\nsize_m = [10.0, 10.0]\n"
START = "[start]\nxyz_m = [1.0, 1.0, 1.8]\n"
POIS = '[[pois]]\nname = "A"\nxy_m = [2.0, 2.0]\n\n[[pois]]\nname = "B"\nxy_m = [8.0, 8.0]\n'
OBSTACLE = '[[obstacles]]\nurdf = "crate.urdf"\nposition_m = [5.0, 5.0, 0.0]\n'


def toml(header=HEADER, map_=MAP, start=START, pois=POIS, extra="") -> str:
    return "\n".join([header, map_, start, pois, extra])


@pytest.fixture
def world(tmp_path):
    """Write a TOML (and the crate URDF beside it) into tmp_path; return its path."""
    write_urdf(tmp_path)

    def write(text: str, name: str = "bad_world.toml") -> Path:
        path = tmp_path / name
        path.write_text(text)
        return path

    return write


# --- the five shipped scenarios -----------------------------------------------------------------


def test_list_scenarios_gives_the_five_with_descriptions():
    listed = dict(list_scenarios())
    assert set(SHIPPED) <= set(listed)
    for name in SHIPPED:
        assert listed[name] and "\n" not in listed[name]


@pytest.mark.parametrize("name", SHIPPED)
def test_shipped_scenario_loads_with_pois_on_the_map(name):
    sc = load_scenario(name)
    assert isinstance(sc, Scenario) and sc.name == name and sc.source == WORLDS_DIR / f"{name}.toml"
    sx, sy = sc.map_size_m
    assert sc.params.bounds.x_m == (0.0, sx) and sc.params.bounds.y_m == (0.0, sy)
    for poi in sc.pois:
        assert 0 <= poi.xy_m[0] <= sx and 0 <= poi.xy_m[1] <= sy
        assert 0 < poi.xi0 <= sc.params.heat.xi_max  # sensible non-zero initial heats
    x, y, z = sc.start_xyz_m
    assert 0 <= x <= sx and 0 <= y <= sy and 1.5 <= z <= 2.0
    assert sc.floor_urdf is not None and sc.floor_urdf.is_file()
    assert sc.controller["name"] == "nmpc"
    assert sc.params.heat.rate_factor == type(sc.params.heat)().rate_factor  # left to calibration
    gains = sc.poi_gains()
    assert gains.n == len(sc.pois) and gains.xy_m.shape == (len(sc.pois), 2)
    np.testing.assert_allclose(sc.xi0(), [p.xi0 for p in sc.pois])


@pytest.mark.parametrize("name", ("conglomerate", "distributed", "wall", "obstacle"))
def test_ten_metre_maps_have_five_pois_with_the_papers_gains(name):
    sc = load_scenario(name)
    assert sc.map_size_m == (10.0, 10.0) and [p.name for p in sc.pois] == ["P1", "P2", "P3", "P4", "P5"]
    assert {(p.k_inc, p.k_dec, p.k_sigma, p.l_max_m) for p in sc.pois} == {(1.0, 3.0, 1.0, 10.0)}


def test_conglomerate_clusters_p1_p3_p5_and_keeps_p2_far():
    pois = {p.name: np.array(p.xy_m) for p in load_scenario("conglomerate").pois}
    basin = [pois["P1"], pois["P3"], pois["P5"]]
    assert max(np.linalg.norm(a - b) for a in basin for b in basin) < 3.0
    centroid = np.mean(basin, axis=0)
    assert np.linalg.norm(pois["P2"] - centroid) > 7.0
    assert np.linalg.norm(pois["P2"] - centroid) > np.linalg.norm(pois["P4"] - centroid) > 3.0


def test_wall_footprint_splits_the_map_at_x_5():
    sc = load_scenario("wall")
    (wall,) = sc.obstacles
    (box,) = wall.boxes
    corners = box.corners_xy()
    assert corners[:, 0].min() == pytest.approx(4.9) and corners[:, 0].max() == pytest.approx(5.1)
    assert corners[:, 1].min() == pytest.approx(0.0) and corners[:, 1].max() == pytest.approx(10.0)
    assert box.center_m[2] - box.size_m[2] / 2 == pytest.approx(0.0)
    assert box.center_m[2] + box.size_m[2] / 2 > sc.params.bounds.z_m[1]  # no flying over it
    sides = [p.xy_m[0] < 5.0 for p in sc.pois]
    assert sides.count(True) == 3 and sides.count(False) == 2
    assert sc.start_xyz_m[0] < 4.9


def test_obstacle_box_sits_in_the_centre_clear_of_pois_and_start():
    sc = load_scenario("obstacle")
    (box,) = sc.obstacles[0].boxes
    corners = box.corners_xy()
    np.testing.assert_allclose(corners.min(axis=0), [4.0, 4.0])
    np.testing.assert_allclose(corners.max(axis=0), [6.0, 6.0])
    radius = sc.params.drone.arm_m + sc.params.drone.rotor_radius_m
    for poi in sc.pois:
        assert not box.contains_xy(poi.xy_m, radius + 0.5)
    assert not box.contains_xy(sc.start_xyz_m[:2], radius)


def test_obstacle_needs_no_scenario_local_safety_settings():
    """The default NMPC keeps off the box with the map's half-spaces (docs/safety.md): `obstacle`
    has the paper's four rays and no [controller.nmpc] table, like the other scenarios."""
    for name in ("obstacle", "conglomerate", "distributed", "wall", "arena"):
        sc = load_scenario(name)
        np.testing.assert_allclose(sc.params.sensors.angles_rad, np.arange(4) * np.pi / 2, atol=1e-12)
        assert "nmpc" not in sc.controller


def test_obstacle_shares_distributed_p1_to_p4_and_its_initial_heats():
    dist, obst = load_scenario("distributed"), load_scenario("obstacle")
    assert [p.xy_m for p in dist.pois[:4]] == [p.xy_m for p in obst.pois[:4]]
    assert [p.xi0 for p in dist.pois] == [p.xi0 for p in obst.pois] == [0.8, 0.3, 0.6, 0.2, 0.6]


def test_arena_takes_the_experiments_numbers_and_auto_l_max():
    sc = load_scenario("arena")
    assert sc.map_size_m == (3.0, 5.0) and sc.floor_urdf.name == "arena_3x5.urdf"
    assert [p.k_inc for p in sc.pois] == [1.0, 1.5, 0.5]
    assert sc.params.bounds.vxy_m_s == 0.6
    assert sc.params.bounds.x_m == (0.0, 3.0) and sc.params.bounds.y_m == (0.0, 5.0)
    for poi in sc.pois:
        assert poi.l_max_m == pytest.approx(farthest_corner_m(poi.xy_m, (3.0, 5.0)))
    assert sc.pois[0].l_max_m == pytest.approx(math.hypot(3.0 - 0.8, 5.0 - 1.0))


def test_overrides_apply_last():
    sc = load_scenario("arena", {"heat.rate_factor": 0.2})
    assert sc.params.heat.rate_factor == 0.2 and sc.params.bounds.vxy_m_s == 0.6
    assert load_scenario("arena", {"bounds.vxy_m_s": 0.3}).params.bounds.vxy_m_s == 0.3


def test_unknown_override_key_is_named():
    with pytest.raises(ScenarioError, match=r"heat\.rate_factr.*did you mean 'heat\.rate_factor'"):
        load_scenario("arena", {"heat.rate_factr": 0.2})


def test_override_of_wrong_type_is_named():
    with pytest.raises(ScenarioError, match=r"override 'heat\.rate_factor'"):
        load_scenario("arena", {"heat.rate_factor": "fast"})


def test_controller_overrides_reach_the_controller_tables(world):
    """--set controller.<name>.<field>=value sets what a [controller.<name>] table would, nested
    tables included, and leaves the file's own tables as read (a second load sees the file)."""
    path = world(
        toml(
            extra='[controller]\nname = "nmpc"\n[controller.nmpc]\nd_backoff_m = 0.2\n[controller.nmpc.extra]\na = 1\n'
        )
    )
    sc = load_scenario(
        path,
        {
            "controller.name": "safe-nmpc",
            "controller.nmpc.horizon_steps": 20,
            "controller.nmpc.extra.b": 2,
            "controller.safe-nmpc.safety.filter_attitude": "rate-limited",
        },
    )
    assert sc.controller["name"] == "safe-nmpc"
    assert sc.controller["nmpc"] == {"d_backoff_m": 0.2, "horizon_steps": 20, "extra": {"a": 1, "b": 2}}
    assert sc.controller["safe-nmpc"] == {"safety": {"filter_attitude": "rate-limited"}}
    plain = load_scenario(path)
    assert plain.controller["nmpc"] == {"d_backoff_m": 0.2, "extra": {"a": 1}}
    assert plain.controller["name"] != "safe-nmpc" and "safe-nmpc" not in plain.controller


@pytest.mark.parametrize(
    "key, value, match",
    [
        ("controller.nmpc", 1, r"override 'controller\.nmpc'.*controller\.<name>\.<field>=VALUE"),
        ("controller.", 1, r"override 'controller\.'"),
        ("controller.nmpc..x", 1, r"override 'controller\.nmpc\.\.x'"),
        ("controller.name", "", r"override 'controller\.name'.*must not be empty"),
        ("controller.name.x", 1, r"'name' is a value, not a settings table"),
    ],
)
def test_bad_controller_overrides_are_named(key, value, match):
    with pytest.raises(ScenarioError, match=match):
        load_scenario("obstacle", {key: value})


def test_unknown_scenario_name_lists_the_available_ones():
    with pytest.raises(ScenarioError) as err:
        load_scenario("wal")
    message = str(err.value)
    assert "unknown scenario 'wal'" in message and "did you mean 'wall'" in message
    for name in SHIPPED:
        assert name in message


def test_scenario_is_frozen():
    sc = load_scenario("distributed")
    with pytest.raises(dataclasses.FrozenInstanceError):
        sc.duration_s = 1.0  # type: ignore[misc]


# --- the schema, on throwaway files -------------------------------------------------------------


def test_a_path_loads_and_urdf_paths_are_relative_to_it(world, tmp_path):
    path = world(toml(extra=OBSTACLE), name="mine.toml")
    sc = load_scenario(str(path))
    assert sc.source == path.resolve() and sc.name == "t" and sc.description == "a test world"
    assert sc.obstacles[0].urdf == (tmp_path / "crate.urdf").resolve()
    assert sc.floor_urdf is None and sc.duration_s == 60.0
    assert load_scenario(path).name == "t"  # a Path works too


def test_defaults_fill_in_what_the_file_leaves_out(world):
    header = 'description = "minimal"\n'
    sc = load_scenario(world(toml(header=header), name="minimal.toml"))
    assert sc.name == "minimal" and sc.duration_s == 120.0 and sc.start_yaw_rad == 0.0
    assert sc.controller == {"name": "baseline"} and sc.obstacles == ()
    assert (sc.pois[0].k_inc, sc.pois[0].k_dec, sc.pois[0].k_sigma, sc.pois[0].l_max_m, sc.pois[0].xi0) == (
        1.0,
        3.0,
        1.0,
        10.0,
        0.0,
    )


def test_shared_poi_defaults_and_individual_overrides(world):
    pois = POIS.replace('name = "B"', 'name = "B"\nk_inc = 2.5\nl_max_m = 4.0')
    extra = '[defaults.poi]\nk_inc = 0.5\nk_dec = 6\nxi0 = 0.25\nl_max_m = "auto"\n'
    sc = load_scenario(world(toml(pois=pois, extra=extra)))
    a, b = sc.pois
    assert (a.k_inc, a.k_dec, a.xi0) == (0.5, 6.0, 0.25) and (b.k_inc, b.k_dec, b.xi0) == (2.5, 6.0, 0.25)
    assert a.l_max_m == pytest.approx(math.hypot(8.0, 8.0)) and b.l_max_m == 4.0


def test_farthest_corner():
    assert farthest_corner_m((0.0, 0.0), (3.0, 4.0)) == pytest.approx(5.0)
    assert farthest_corner_m((1.5, 2.0), (3.0, 4.0)) == pytest.approx(2.5)


def test_params_nested_tables_and_dotted_keys(world):
    extra = '[params]\n"mpc.steps" = 20\n\n[params.heat]\nrate_factor = 0.2\nsigma_max_m = 3\n'
    sc = load_scenario(world(toml(extra=extra)))
    assert sc.params.mpc.steps == 20 and sc.params.heat.rate_factor == 0.2
    assert sc.params.heat.sigma_max_m == 3.0
    overridden = load_scenario(world(toml(extra=extra)), {"heat.rate_factor": 0.7})
    assert overridden.params.heat.rate_factor == 0.7 and overridden.params.mpc.steps == 20


def test_map_sets_xy_bounds_unless_params_set_them(world):
    sc = load_scenario(world(toml(map_="[map]\nsize_m = [6, 8]\n", pois=POIS.replace("8.0, 8.0", "5.0, 7.0"))))
    assert sc.params.bounds.x_m == (0.0, 6.0) and sc.params.bounds.y_m == (0.0, 8.0)
    extra = "[params.bounds]\nx_m = [0.5, 9.5]\n"
    sc = load_scenario(world(toml(extra=extra)))
    assert sc.params.bounds.x_m == (0.5, 9.5) and sc.params.bounds.y_m == (0.0, 10.0)


def test_controller_table_keeps_free_form_settings(world):
    extra = (
        '[controller]\nname = "nmpc"\n\n[controller.nmpc]\nhorizon_steps = 30\n'
        "solver = { max_iter = 50 }\n\n[controller.baseline]\ncruise = 0.7\n"
    )
    sc = load_scenario(world(toml(extra=extra)))
    assert sc.controller == {
        "name": "nmpc",
        "nmpc": {"horizon_steps": 30, "solver": {"max_iter": 50}},
        "baseline": {"cruise": 0.7},
    }


def test_obstacle_boxes_compose_urdf_origin_with_placement(world, tmp_path):
    write_urdf(tmp_path, "offset.urdf", xyz="1 0 0.5", rpy="0 0 0.5", geometry='<box size="2 1 1"/>')
    extra = '[[obstacles]]\nurdf = "offset.urdf"\nposition_m = [5.0, 5.0, 0.0]\nyaw_rad = 1.5707963267948966\n'
    (box,) = load_scenario(world(toml(extra=extra))).obstacles[0].boxes
    np.testing.assert_allclose(box.center_m, (5.0, 6.0, 0.5), atol=1e-12)  # (1, 0) turned by 90 deg
    assert box.size_m == (2.0, 1.0, 1.0) and box.yaw_rad == pytest.approx(math.pi / 2 + 0.5)


def test_urdf_fixed_joints_place_child_links(world, tmp_path):
    (tmp_path / "two.urdf").write_text("""<robot name="two">
      <link name="a"><collision><origin xyz="0 0 1"/><geometry><box size="1 1 2"/></geometry></collision></link>
      <link name="b"><collision><geometry><box size="1 1 2"/></geometry></collision></link>
      <joint name="ab" type="fixed"><parent link="a"/><child link="b"/>
        <origin xyz="3 0 1" rpy="0 0 1.5707963267948966"/></joint>
    </robot>""")
    extra = '[[obstacles]]\nurdf = "two.urdf"\nposition_m = [2.0, 5.0, 0.0]\n'
    a, b = load_scenario(world(toml(extra=extra))).obstacles[0].boxes
    np.testing.assert_allclose(a.center_m, (2.0, 5.0, 1.0))
    np.testing.assert_allclose(b.center_m, (5.0, 5.0, 1.0))
    assert b.yaw_rad == pytest.approx(math.pi / 2)


def test_start_above_a_low_box_is_allowed(world, tmp_path):
    write_urdf(tmp_path, "low.urdf", xyz="0 0 0.25", geometry='<box size="2 2 0.5"/>')
    extra = '[[obstacles]]\nurdf = "low.urdf"\nposition_m = [1.0, 1.0, 0.0]\n'
    sc = load_scenario(world(toml(pois=POIS.replace("[2.0, 2.0]", "[1.2, 0.8]"), extra=extra)))
    assert len(sc.obstacles) == 1 and sc.warnings == ()  # a POI over it too: the drone flies above


# --- the world check: refused above (MALFORMED), warned here -----------------------------------


def wall_with_gap(folder: Path, gap_m: float) -> str:
    """Two boxes 0.2 m thick along x = 5 closing the 10 m map but for a gap of gap_m centred on y = 5."""
    lo, hi = 5.0 - gap_m / 2, 5.0 + gap_m / 2
    text = ""
    for name, y0, y1 in (("south.urdf", 0.0, lo), ("north.urdf", hi, 10.0)):
        write_urdf(folder, name, xyz=f"0 {(y0 + y1) / 2} 1.5", geometry=f'<box size="0.2 {y1 - y0} 3"/>')
        text += f'[[obstacles]]\nurdf = "{name}"\nposition_m = [5.0, 0.0, 0.0]\n\n'
    return text


@pytest.mark.parametrize(
    "gap_m, expected",
    [
        (
            0.6,
            (
                "cannot be reached: no path from the start keeps the drone's collision radius 0.375 m from "
                "obstacles[0] (south.urdf), obstacles[1] (north.urdf)"
            ),
        ),
        (0.9, "reachable only through a passage narrower than 2 x 0.50 m"),
        (1.3, None),
    ],
)
def test_poi_behind_a_wall_is_warned_by_the_width_of_its_gap(world, tmp_path, gap_m, expected):
    """2 r = 0.75 m < 0.9 m < 2 x (d_min + 0.1 m) = 1.0 m: passable but not comfortably."""
    sc = load_scenario(world(toml(extra=wall_with_gap(tmp_path, gap_m))))
    if expected is None:
        assert sc.warnings == ()
    else:
        (warning,) = sc.warnings
        assert warning.startswith("pois[1].xy_m: POI 'B'") and expected in warning


def test_start_and_poi_closer_than_the_ray_bound_are_warned(world):
    text = toml(
        start="[start]\nxyz_m = [6.39, 5.0, 1.8]\n", pois=POIS.replace("[8.0, 8.0]", "[5.0, 3.62]"), extra=OBSTACLE
    )
    sc = load_scenario(world(text))
    assert sc.warnings[0] == (
        "start.xyz_m: the start is 0.390 m from obstacles[0] (crate.urdf), closer than "
        "bounds.d_min_m = 0.4 m: the distance bound is broken at t = 0; move the start "
        "further from it"
    )
    assert sc.warnings[1].startswith(
        "pois[1].xy_m: POI 'B' is 0.380 m from obstacles[0] (crate.urdf), closer than bounds.d_min_m = 0.4 m"
    )
    assert len(sc.warnings) == 2
    # 0.424 m from the corner (6, 6) diagonally: clear of the round drone, and of the ray bound
    assert load_scenario(world(toml(start="[start]\nxyz_m = [6.3, 6.3, 1.8]\n", extra=OBSTACLE))).warnings == ()


def test_poi_outside_explicit_bounds_is_warned(world):
    sc = load_scenario(world(toml(extra="[params.bounds]\nx_m = [0.0, 7.0]\n")))
    (warning,) = sc.warnings
    assert warning.startswith("pois[1].xy_m: POI 'B' at (8, 8) lies outside bounds.x_m [0.0, 7.0]")


def test_shipped_worlds_pass_the_check_and_only_wall_warns():
    for name in SHIPPED:
        sc = load_scenario(name)
        if name == "wall":  # the paper's two POIs behind the wall, on purpose
            assert [w.split(":")[0] for w in sc.warnings] == ["pois[3].xy_m", "pois[4].xy_m"]
            assert all("cannot be reached" in w and "obstacles[0] (wall.urdf)" in w for w in sc.warnings)
        else:
            assert sc.warnings == (), name


def test_check_world_refuses_a_scenario_built_in_code():
    sc = load_scenario("obstacle")
    moved = dataclasses.replace(sc, pois=(dataclasses.replace(sc.pois[0], xy_m=(5.0, 5.0)), *sc.pois[1:]))
    with pytest.raises(
        ScenarioError,
        match=r"obstacle\.toml: pois\[0\]\.xy_m: POI 'P1' at \(5, 5\) is inside "
        r"obstacles\[0\] \(box\.urdf\)",
    ):
        check_world(moved)
    assert check_world(sc) == ()


# --- malformed files: each message names the file, the key and the fix --------------------------


def _pois_with(line: str, which: str = "A") -> str:
    return POIS.replace(f'name = "{which}"', f'name = "{which}"\n{line}')


MALFORMED = {
    "toml syntax": (toml(header=HEADER + "duration_s = = 3\n"), ["TOML syntax error", "line 4"]),
    "unknown top-level key": (
        toml(header=HEADER.replace("duration_s", "durration_s")),
        ["durration_s", "unknown key 'durration_s' in the top level", "did you mean 'duration_s'"],
    ),
    "unknown poi key": (
        toml(pois=_pois_with("k_incc = 2.0", "B")),
        ["pois[1].k_incc", "unknown key 'k_incc' in [[pois]] (did you mean 'k_inc'?)"],
    ),
    "unknown start key": (
        toml(start=START + "yaw = 0.0\n"),
        ["start.yaw", "unknown key 'yaw' in [start] (did you mean 'yaw_rad'?)"],
    ),
    "unknown map key": (toml(map_=MAP + "sise = 3\n"), ["map.sise", "unknown key 'sise' in [map]"]),
    "unknown obstacle key": (
        toml(extra=OBSTACLE + "postion_m = [1, 1, 0]\n"),
        ["obstacles[0].postion_m", "(did you mean 'position_m'?)"],
    ),
    "unknown defaults key": (
        toml(extra='[defaults.poi]\nk_dec = 2.0\nname = "x"\n'),
        ["defaults.poi.name", "unknown key 'name' in [defaults.poi] (allowed: k_inc,"],
    ),
    "unknown params section": (
        toml(extra="[params.haet]\nrate_factor = 0.1\n"),
        ["params.haet.rate_factor", "did you mean 'heat.rate_factor'", "sections: drone,"],
    ),
    "top-level key after a table": (
        toml(start=START + "duration_s = 5.0\n", header='name = "t"\n'),
        ["start.duration_s", "top-level keys must come before"],
    ),
    "missing map.size_m": (
        toml(map_='[map]\nfloor = "crate.urdf"\n'),
        ["map.size_m", "missing required key 'size_m' in [map]"],
    ),
    "missing pois": (toml(pois=""), ["pois", "missing required [[pois]]"]),
    "missing start": (toml(start=""), ["start", "missing required table [start]"]),
    "missing poi name": (
        toml(pois="[[pois]]\nxy_m = [2.0, 2.0]\n"),
        ["pois[0].name", "missing required key 'name' in [[pois]]"],
    ),
    "string for a number": (
        toml(pois=_pois_with('k_inc = "abc"')),
        ["pois[0].k_inc", "expected a number, got string 'abc'"],
    ),
    "bool for a number": (
        toml(header=HEADER.replace("60.0", "true")),
        ["duration_s", "expected a number, got boolean true"],
    ),
    "list of wrong length": (
        toml(pois=POIS.replace("[2.0, 2.0]", "[2.0, 2.0, 1.0]")),
        ["pois[0].xy_m", "expected an array of 2 numbers [x, y], got an array of 3"],
    ),
    "item of wrong type": (
        toml(start='[start]\nxyz_m = [1.0, "one", 1.8]\n'),
        ["start.xyz_m[1]", "expected a number, got string 'one'"],
    ),
    "not finite": (toml(pois=_pois_with("k_dec = nan")), ["pois[0].k_dec", "finite"]),
    "poi outside the map": (
        toml(pois=POIS.replace("[8.0, 8.0]", "[11.0, 8.0]")),
        ["pois[1].xy_m", "POI 'B' at (11, 8) lies outside the map [0, 10] x [0, 10]"],
    ),
    "duplicate poi names": (
        toml(pois=POIS.replace('"B"', '"A"')),
        ["pois[1].name", "duplicate POI name 'A' (also pois[0])"],
    ),
    "empty pois": (toml(header=HEADER + "pois = []\n", pois=""), ["pois", "at least one"]),
    "misplaced top-level key": (
        toml(pois="pois = []\n"),
        ["missing required [[pois]] entries", "found 'pois' inside [start]"],
    ),
    "zero k_inc": (toml(pois=_pois_with("k_inc = 0")), ["pois[0].k_inc", "must be positive, got 0"]),
    "negative k_dec": (toml(pois=_pois_with("k_dec = -3.0")), ["pois[0].k_dec", "must be positive, got -3"]),
    "zero k_sigma": (toml(pois=_pois_with("k_sigma = 0.0", "B")), ["pois[1].k_sigma", "must be positive"]),
    "zero l_max": (toml(pois=_pois_with("l_max_m = 0")), ["pois[0].l_max_m", "must be positive"]),
    "bad l_max word": (
        toml(pois=_pois_with('l_max_m = "far"')),
        ["pois[0].l_max_m", "expected a positive number or \"auto\", got string 'far'"],
    ),
    "shared gain non-positive": (
        toml(extra="[defaults.poi]\nk_dec = -1\n"),
        ["defaults.poi.k_dec", "must be positive"],
    ),
    "xi0 above xi_max": (toml(pois=_pois_with("xi0 = 1.5")), ["pois[0].xi0", "must lie in [0, 1]"]),
    "xi0 negative": (toml(pois=_pois_with("xi0 = -0.1")), ["pois[0].xi0", "must lie in [0, 1]"]),
    "sigma_min above sigma_max": (
        toml(extra="[params.heat]\nsigma_min_m = 3.0\n"),
        ["params: heat.sigma_min_m (3.0) must not exceed heat.sigma_max_m"],
    ),
    "unknown params key": (
        toml(extra="[params.heat]\nrate_factr = 0.1\n"),
        [
            "params.heat.rate_factr",
            "unknown parameter 'heat.rate_factr'",
            "did you mean 'heat.rate_factor'",
            "keys of 'heat': heat.sigma_min_m",
        ],
    ),
    "params plain key": (
        toml(extra="[params]\nrate_factor = 0.1\n"),
        ["params.rate_factor", "section table such as [params.heat]"],
    ),
    "params wrong type": (
        toml(extra='[params]\n"heat.rate_factor" = "fast"\n'),
        ["params.heat.rate_factor", "needs a value like"],
    ),
    "params set twice": (
        toml(extra='[params]\n"heat.xi_max" = 2.0\n\n[params.heat]\nxi_max = 2.0\n'),
        ["params.heat.xi_max", "set twice"],
    ),
    "start outside the map": (
        toml(start="[start]\nxyz_m = [-0.5, 1.0, 1.8]\n"),
        ["start.xyz_m", "the start at (-0.5, 1) lies outside the map"],
    ),
    "start below z bounds": (
        toml(start="[start]\nxyz_m = [1.0, 1.0, 1.0]\n"),
        ["start.xyz_m", "start z = 1 m is outside bounds.z_m [1.5, 2.8]"],
    ),
    "start above z bounds": (toml(start="[start]\nxyz_m = [1.0, 1.0, 3.0]\n"), ["start z = 3 m is outside bounds.z_m"]),
    "start outside explicit bounds": (
        toml(extra="[params.bounds]\nx_m = [2.0, 8.0]\n"),
        ["start x = 1 m is outside bounds.x_m [2, 8]"],
    ),
    "start yaw out of range": (toml(start=START + "yaw_rad = 4.0\n"), ["start.yaw_rad", "bounds.psi_rad"]),
    "start inside a grown obstacle": (
        toml(start="[start]\nxyz_m = [6.3, 5.0, 1.8]\n", extra=OBSTACLE),
        ["start.xyz_m", "inside obstacles[0] (crate.urdf)", "0.375 m"],
    ),
    "start in the corner region of a grown obstacle": (
        toml(start="[start]\nxyz_m = [6.2, 6.2, 1.8]\n", extra=OBSTACLE),  # 0.283 m from the corner (6, 6)
        ["start.xyz_m", "inside obstacles[0] (crate.urdf)", "0.283 m from the box", "at least 0.092 m further"],
    ),
    "poi inside an obstacle": (
        toml(pois=POIS.replace("[8.0, 8.0]", "[5.5, 4.0]"), extra=OBSTACLE),
        [
            "pois[1].xy_m",
            "POI 'B' at (5.5, 4) is inside obstacles[0] (crate.urdf)",
            "collision radius 0.375 m",
            "move the POI at least 0.375 m further out",
        ],
    ),
    "poi beside an obstacle": (
        toml(pois=POIS.replace("[8.0, 8.0]", "[6.2, 5.0]"), extra=OBSTACLE),
        ["pois[1].xy_m", "is 0.200 m from obstacles[0] (crate.urdf)", "at least 0.175 m"],
    ),
    "missing urdf file": (
        toml(extra=OBSTACLE.replace("crate.urdf", "nope/walll.urdf")),
        ["obstacles[0].urdf", "URDF file not found", "nope/walll.urdf"],
    ),
    "missing floor file": (toml(map_=MAP + 'floor = "floor.urdf"\n'), ["map.floor", "URDF file not found"]),
    "missing obstacle urdf key": (
        toml(extra="[[obstacles]]\nposition_m = [5.0, 5.0, 0.0]\n"),
        ["obstacles[0].urdf", "missing required key 'urdf' in [[obstacles]]"],
    ),
    "non-positive duration": (toml(header=HEADER.replace("60.0", "0.0")), ["duration_s", "must be positive"]),
    "multi-line description": (toml(header='description = """one\ntwo"""\n'), ["description", "single line"]),
    "pois not tables": (
        toml(header=HEADER + 'pois = ["A", "B"]\n', pois=""),
        ["pois", "expected an array of tables [[pois]]"],
    ),
    "map not a table": (toml(map_='map = "big"\n'), ["map", "expected a table [map], got string 'big'"]),
    "controller plain key": (
        toml(extra='[controller]\nname = "baseline"\nhorizon = 3\n'),
        ["controller.horizon", "the only plain key in [controller] is 'name'"],
    ),
}

# Obstacle URDF problems: (file name, URDF text) -> expected substrings.
BAD_URDFS = {
    "cylinder collision": (
        BOX_URDF.format(xyz="0 0 1", rpy="0 0 0", geometry='<cylinder radius="1" length="2"/>'),
        ["<cylinder> collision geometry", "only <box> is supported"],
    ),
    "rolled box": (
        BOX_URDF.format(xyz="0 0 1", rpy="0.3 0 0", geometry='<box size="1 1 1"/>'),
        ["roll 0.3 and pitch 0", "only yaw rotations are supported"],
    ),
    "bad box size": (
        BOX_URDF.format(xyz="0 0 1", rpy="0 0 0", geometry='<box size="1 1"/>'),
        ["<box size> must hold 3 numbers"],
    ),
    "no collision": ('<robot name="v"><link name="a"/></robot>', ["has no <collision> boxes"]),
    "not xml": ("<robot", ["not valid XML"]),
    "revolute joint": (
        (
            '<robot name="j"><link name="a"/><link name="b"/><joint name="h" type="revolute">'
            '<parent link="a"/><child link="b"/></joint></robot>'
        ),
        ["fixed joints only"],
    ),
}


@pytest.mark.parametrize("text, expected", MALFORMED.values(), ids=MALFORMED.keys())
def test_malformed_file_is_rejected_with_a_specific_message(world, text, expected):
    path = world(text)
    with pytest.raises(ScenarioError) as err:
        load_scenario(path)
    message = str(err.value)
    assert path.name in message
    for fragment in expected:
        assert fragment in message, f"{fragment!r} not in {message!r}"


@pytest.mark.parametrize("urdf, expected", BAD_URDFS.values(), ids=BAD_URDFS.keys())
def test_unsupported_obstacle_urdf_is_rejected(world, tmp_path, urdf, expected):
    (tmp_path / "crate.urdf").write_text(urdf)
    path = world(toml(extra=OBSTACLE))
    with pytest.raises(ScenarioError) as err:
        load_scenario(path)
    message = str(err.value)
    assert path.name in message and "crate.urdf" in message and "obstacles[0].urdf" in message
    for fragment in expected:
        assert fragment in message, f"{fragment!r} not in {message!r}"


def test_missing_file_path_is_rejected(tmp_path):
    with pytest.raises(ScenarioError, match="scenario file not found"):
        load_scenario(tmp_path / "absent.toml")


def test_syntax_error_in_a_listed_file_is_reported(tmp_path, monkeypatch):
    import sandbox.scenario as scenario

    (tmp_path / "broken.toml").write_text("name = \n")
    monkeypatch.setattr(scenario, "WORLDS_DIR", tmp_path)
    with pytest.raises(ScenarioError, match=r"broken\.toml: TOML syntax error"):
        scenario.list_scenarios()
