"""sandbox.userworlds: the user-style family loads cleanly and builds what each kind claims; the
worlds a user gets wrong are refused (or warned) with the message that says what to fix, and
`recon run` turns each refusal into one line; the two layer changes the family called for
(yaw-last desaturation, the one-step rate guard) and the LQR's heading frame, checked with
numbers; and, slow, the default controller flies a fixed slice of the family safely."""

from __future__ import annotations

import math

import numpy as np
import pytest

from sandbox import userworlds as uw
from sandbox.control.lqr import HoverLQR
from sandbox.control.safety import _NO_MARGINS, SafetySettings, desaturate, guard_rates
from sandbox.geometry import Footprint
from sandbox.model.layout import EULER_RATE, S, U, make_state
from sandbox.model.quadrotor import QuadrotorModel
from sandbox.params import paper
from sandbox.scenario import ScenarioError, comfortable_clearance_m, load_scenario
from sandbox.sim.mixer import Mixer

SEEDS = (0, 1, 2)


def boxes(sc) -> list[Footprint]:
    return [b.footprint() for o in sc.obstacles for b in o.boxes]


# --- the good family ----------------------------------------------------------------------------


@pytest.mark.parametrize("kind", tuple(uw.KINDS))
def test_every_user_kind_loads_with_no_warning_and_is_not_the_generated_family(kind, tmp_path):
    for seed in SEEDS:
        sc = uw.user_world(kind, seed, tmp_path / f"s{seed}")
        assert sc.warnings == () and sc.name == f"user-{kind}-{seed:03d}"
        assert sc.floor_urdf is None and sc.obstacles
        assert len(sc.pois) == uw.KINDS[kind][3]
        # a user's choices, not the generator's: start altitude and heading drawn, gains per POI
        assert 1.6 <= sc.start_xyz_m[2] <= 2.6 and -math.pi <= sc.start_yaw_rad <= math.pi
        assert len({(p.k_inc, p.k_dec, p.k_sigma) for p in sc.pois}) == len(sc.pois)
        # POIs apart, and clear of every box spanning the flight altitude by the collision radius
        xy = np.array([p.xy_m for p in sc.pois])
        gaps = np.linalg.norm(xy[:, None] - xy[None], axis=-1) + 99 * np.eye(len(xy))
        assert gaps.min() >= uw.POI_SPACING_M - 1e-9
        r = sc.params.drone.arm_m + sc.params.drone.rotor_radius_m
        assert min(float(np.min(fp.distance(xy))) for fp in sc.footprints()) >= r


def test_same_seed_same_files(tmp_path):
    for kind in uw.KINDS:
        a = uw.user_world(kind, 4, tmp_path / "a")
        b = uw.user_world(kind, 4, tmp_path / "b")
        assert a.source.read_text() == b.source.read_text()
        assert sorted(p.read_text() for p in a.source.parent.glob("*.urdf")) == sorted(
            p.read_text() for p in b.source.parent.glob("*.urdf")
        )
    c = uw.user_world("clutter", 5, tmp_path / "c")
    assert c.source.read_text() != uw.user_world("clutter", 4, tmp_path / "d").source.read_text()


def test_big_map_worlds_take_the_side_and_poi_count_asked_and_draw_them_from_the_seed(tmp_path):
    sc = uw.big_map_world(3, tmp_path / "asked", side_m=33.0, n_pois=9)
    assert sc.warnings == () and len(sc.pois) == 9 and sc.params.bounds.x_m == (0.0, 33.0)
    assert sc.params.bounds.y_m == (0.0, 33.0) and sc.name == "user-big-map-s33-n9-003"
    drawn = [uw.big_map_world(seed, tmp_path / f"d{seed}") for seed in range(4)]
    for w in drawn:
        side, n = w.params.bounds.x_m[1], len(w.pois)
        assert uw.BIG_MAP_SIDE_M[0] <= side <= uw.BIG_MAP_SIDE_M[1]
        assert uw.BIG_MAP_POIS[0] <= n <= uw.BIG_MAP_POIS[1] and w.warnings == ()
    assert len({w.params.bounds.x_m[1] for w in drawn}) == 4  # the seeds draw different sides
    again = uw.big_map_world(2, tmp_path / "again")
    assert again.source.read_text() == drawn[2].source.read_text()
    for bad, message in ((dict(side_m=3.0), "side_m"), (dict(n_pois=0), "n_pois")):
        with pytest.raises(ValueError, match=message):
            uw.big_map_world(0, tmp_path / "bad", **bad)


def test_the_kinds_build_what_they_claim(tmp_path):
    comfort = comfortable_clearance_m(paper())
    for seed in SEEDS:
        # odd-angle thin walls: thickness 0.08-0.15 m, no angle within 5 deg of a multiple of 15 deg
        sc = uw.user_world("odd-walls", seed, tmp_path / f"w{seed}")
        for fp in boxes(sc):
            assert 0.04 <= min(fp.half_xy) <= 0.075
            deg = math.degrees(fp.yaw_rad) % 15
            assert 5 - 1e-6 <= deg <= 10 + 1e-6
        # octagonal pillars: two boxes per URDF, same centre, 45 deg apart
        sc = uw.user_world("round-pillars", seed, tmp_path / f"p{seed}")
        for o in sc.obstacles:
            a, b = (box.footprint() for box in o.boxes)
            np.testing.assert_allclose(a.center_xy, b.center_xy, atol=1e-9)
            assert math.remainder(b.yaw_rad - a.yaw_rad, math.pi / 2) == pytest.approx(math.pi / 4, abs=1e-3)
        # a U of three links, the POI inside it: the three boards hit by rays from the POI
        sc = uw.user_world("pocket", seed, tmp_path / f"u{seed}")
        (u,) = sc.obstacles
        assert len(u.boxes) == 3
        poi = np.array(sc.pois[0].xy_m)
        hits = sum(
            any(np.isfinite(b.footprint().ray_distance(poi, u.yaw_rad + a)) for b in u.boxes)
            for a in (math.pi, math.pi / 2, -math.pi / 2)  # the bottom and both arms
        )
        assert hits == 3
        assert not any(np.isfinite(b.footprint().ray_distance(poi, u.yaw_rad)) for b in u.boxes)  # the mouth
        # a gap just above twice the comfortable clearance, border to border
        sc = uw.user_world("narrow-gap", seed, tmp_path / f"g{seed}")
        a, b = boxes(sc)
        gap = float(np.min(a.distance(b.corners())))
        assert 2 * comfort + 0.08 - 2e-3 <= gap <= 2 * comfort + 0.3 + 2e-3
        # the start 0.5-1 m in front of a wall, heading at it: the forward ray meets the wall
        sc = uw.user_world("facing-wall", seed, tmp_path / f"f{seed}")
        start = np.array(sc.start_xyz_m[:2])
        ahead = min(float(fp.ray_distance(start, sc.start_yaw_rad)) for fp in boxes(sc))
        assert 0.5 - 2e-3 <= ahead <= 1.0 + 2e-3
        # maps that are not 10 x 10 m
        w, h = uw.user_world("long-map", seed, tmp_path / f"l{seed}").map_size_m
        assert max(w, h) / min(w, h) >= 16 / 7
        assert min(uw.user_world("big-map", seed, tmp_path / f"b{seed}").map_size_m) >= 20
        # boxes touching or crossing the map's edge
        sc = uw.user_world("border-touch", seed, tmp_path / f"e{seed}")
        edge = [
            min(c[0], c[1], sc.map_size_m[0] - c[0], sc.map_size_m[1] - c[1]) for fp in boxes(sc) for c in fp.corners()
        ]
        assert min(edge) <= 0.3 + 1e-6


def test_a_clutter_world_holds_low_crates_the_check_ignores(tmp_path):
    """Crates lower than the start altitude minus the collision radius are flown over: the loader
    reads them, and the check's footprints leave them out."""
    found = 0
    for seed in range(6):
        sc = uw.user_world("clutter", seed, tmp_path / f"c{seed}")
        all_boxes = [b for o in sc.obstacles for b in o.boxes]
        low = [b for b in all_boxes if b.z_extent_m()[1] < sc.start_xyz_m[2] - 0.375]
        assert len(sc.footprints()) == len(all_boxes) - len(low)
        found += len(low)
    assert found > 0


# --- the bad family -------------------------------------------------------------------------------


@pytest.mark.parametrize("kind", tuple(uw.BAD_KINDS))
def test_every_mistake_gets_its_message(kind, tmp_path):
    for seed in SEEDS:
        bad = uw.bad_world(kind, seed, tmp_path / f"s{seed}")
        if bad.refused:
            with pytest.raises(ScenarioError) as err:
                load_scenario(bad.path)
            message = str(err.value)
            assert "\n" not in message
            assert message.startswith(f"{bad.path}: {bad.fragments[0]}")  # the file, then the key path
        else:
            sc = load_scenario(bad.path)
            assert any(w.startswith(bad.fragments[0]) for w in sc.warnings), sc.warnings  # key path first
            message = " | ".join(sc.warnings)
        for fragment in bad.fragments:
            assert fragment in message, (kind, seed, message)


def test_a_poi_or_start_deep_inside_a_box_is_told_the_whole_distance(tmp_path):
    """Deep inside, 'move at least r' would leave it inside: the message adds the depth."""
    for kind, what in (("poi-inside", "POI"), ("start-inside", "start")):
        bad = uw.bad_world(kind, 0, tmp_path / kind)
        with pytest.raises(ScenarioError) as err:
            load_scenario(bad.path)
        message = str(err.value)
        depth = float(
            message.split(" m inside the box" if what == "start" else " m deep")[0].split("(")[-1].split()[-1]
        )
        move = float(message.split("at least ")[1].split(" m")[0])
        assert depth > 0 and move == pytest.approx(depth + 0.375, abs=2e-3)


def test_recon_run_refuses_each_bad_world_in_one_line(tmp_path, capsys, monkeypatch):
    from sandbox.cli import main
    from sandbox.cli.common import EXIT_USER_ERROR

    monkeypatch.chdir(tmp_path)
    monkeypatch.delenv("RECON_DEBUG", raising=False)
    refused = 0
    for kind in uw.BAD_KINDS:
        bad = uw.bad_world(kind, 1, tmp_path / kind)
        if not bad.refused:
            continue
        refused += 1
        status = main(["run", str(bad.path), "--duration", "1", "--no-figures", "--quiet"])
        err = capsys.readouterr().err.strip().splitlines()
        assert status == EXIT_USER_ERROR and len(err) == 1, (kind, err)
        assert err[0].startswith("recon: error: ") and bad.fragments[0] in err[0] and "Traceback" not in err[0]
    assert refused == sum(uw.bad_world(k, 1, tmp_path / "again" / k).refused for k in uw.BAD_KINDS) >= 12
    assert not (tmp_path / "runs").exists()


def test_bad_choices_are_refused_with_the_known_ones(tmp_path):
    with pytest.raises(ValueError, match="pocket"):
        uw.user_world("pockets", 0, tmp_path)
    with pytest.raises(ValueError, match="poi-inside"):
        uw.bad_world("poi_inside", 0, tmp_path)
    with pytest.raises(ValueError, match="non-negative integer"):
        uw.bad_world("poi-inside", -1, tmp_path)
    with pytest.raises(ValueError, match="non-negative integer"):
        uw.user_world("pocket", -1, tmp_path)


# --- the fixes the family called for --------------------------------------------------------------


@pytest.fixture(scope="module")
def mixer():
    return Mixer(paper().drone)


def test_desaturate_leaves_a_feasible_input_alone_and_makes_the_others_feasible(mixer):
    hover = paper().drone.hover_thrust_n
    u = np.array([hover, 0.05, -0.03, 0.01])
    assert desaturate(u, mixer) is u
    rng = np.random.default_rng(3)
    kept_roll_pitch = 0
    for _ in range(400):
        u = np.array([rng.uniform(0.3, 1.9) * hover, *rng.uniform(-1.2, 1.2, 2), rng.uniform(-1.2, 1.2)])
        out = desaturate(u, mixer)
        f = mixer.allocation_inv @ out
        assert f.min() >= -1e-9 and f.max() <= mixer.f_max_n + 1e-9
        # the yaw torque keeps its sign and never grows; it is the largest that fits
        assert 0 <= out[U.TAU_PSI] / u[U.TAU_PSI] <= 1 + 1e-12
        if out[U.TAU_PSI] != u[U.TAU_PSI]:
            more = out.copy()
            more[U.TAU_PSI] += 1e-6 * np.sign(u[U.TAU_PSI])
            g = mixer.allocation_inv @ more
            assert g.min() < -1e-12 or g.max() > mixer.f_max_n + 1e-12
        # roll and pitch kept whenever their spread fits in the rotors' range
        spread = mixer.allocation_inv[:, 1:3] @ u[1:3]
        if spread.max() - spread.min() <= mixer.f_max_n:
            np.testing.assert_allclose(out[1:3], u[1:3], atol=1e-12)
            kept_roll_pitch += 1
        else:
            assert np.all(np.abs(out[1:3]) < np.abs(u[1:3]))
    assert kept_roll_pitch > 100


def test_the_plant_clip_loses_the_roll_torque_that_desaturate_keeps(mixer):
    """The case behind the change: 0.5 N m of yaw at hover thrust with a braking roll torque."""
    u = np.array([paper().drone.hover_thrust_n, 0.3, 0.0, 0.5])
    flown, saturated = mixer.apply_limits(u)
    assert saturated and abs(flown[U.TAU_PHI]) < 0.5 * 0.3  # the rotors' clip: most of the roll torque gone
    out = desaturate(u, mixer)
    assert out[U.TAU_PHI] == pytest.approx(0.3) and 0 < out[U.TAU_PSI] < 0.5
    np.testing.assert_allclose(mixer.apply_limits(out)[0], out, atol=1e-9)  # flown as sent


def test_the_rate_guard_keeps_the_models_rates_on_the_bound():
    params = paper()
    model = QuadrotorModel(params.drone)
    J, bound, dt = params.drone.inertia_kg_m2, params.bounds.euler_rate_rad_s, params.sim.control_period_s
    rng = np.random.default_rng(5)
    acted = 0
    for _ in range(60):
        x = make_state(
            (5, 5, 2),
            tuple(rng.uniform(-0.35, 0.35, 2)) + (rng.uniform(-3, 3),),
            euler_rate_rad_s=tuple(rng.uniform(-1.9, 1.9, 3)),
        )
        u = np.array([params.drone.hover_thrust_n, *rng.uniform(-0.4, 0.4, 3)])
        before = np.abs(model.step_rk4(x, u, dt)[EULER_RATE]).max()
        out = guard_rates(x, u, J, bound, dt)
        after = np.abs(model.step_rk4(x, out, dt)[EULER_RATE]).max()
        if out is u:
            assert before <= bound + 0.02  # the midpoint estimate let it through: inside, up to its error
        else:
            acted += 1
            assert before > bound and after <= bound + 0.02
            assert out[U.FZ] == u[U.FZ]
    assert acted > 10


def test_the_guard_and_the_desaturation_are_settings_that_refuse_unknown_values():
    assert SafetySettings().rate_guard == "one-step" and SafetySettings().actuator_limits == "yaw-last"
    assert _NO_MARGINS.rate_guard == "one-step"
    with pytest.raises(ValueError, match="one-step"):
        SafetySettings(rate_guard="two-step")
    with pytest.raises(ValueError, match="yaw-last"):
        SafetySettings(actuator_limits="clip")


def test_the_hover_lqr_is_the_same_at_every_heading():
    """Its gain is designed at yaw 0; fed a turned state and reference it must give the same input."""
    lqr = HoverLQR(paper())
    rng = np.random.default_rng(2)
    for _ in range(20):
        x = make_state(
            tuple(rng.uniform(3, 7, 2)) + (1.8,),
            tuple(rng.uniform(-0.2, 0.2, 2)) + (0.0,),
            tuple(rng.uniform(-0.5, 0.5, 2)) + (0.0,),
        )
        ref = make_state(tuple(rng.uniform(3, 7, 2)) + (1.8,), (0.0, 0.0, 0.0))
        psi = rng.uniform(-math.pi, math.pi)
        c, s = math.cos(psi), math.sin(psi)
        turned = []
        for v in (x, ref):
            w = v.copy()
            w[[S.X, S.Y]] = [c * v[S.X] - s * v[S.Y], s * v[S.X] + c * v[S.Y]]
            w[[S.VX, S.VY]] = [c * v[S.VX] - s * v[S.VY], s * v[S.VX] + c * v[S.VY]]
            w[S.PSI] += psi
            turned.append(w)
        np.testing.assert_allclose(lqr.command(*turned), lqr.command(x, ref), atol=1e-9)


# --- flown ----------------------------------------------------------------------------------------

#: A fixed slice of the family: worlds that failed before the fixes (a start heading far from 0:
#: facing-wall 0 at 2.12 rad, pocket 1 at 2.87 rad, odd-walls 1 at -2.29 rad; a rate bound: narrow-gap
#: 0, round-pillars 0) and kinds the generated family has none of (corner-poi, border-touch).
FLOWN = (
    ("facing-wall", 0),
    ("pocket", 1),
    ("odd-walls", 1),
    ("narrow-gap", 0),
    ("round-pillars", 0),
    ("corner-poi", 0),
)


@pytest.mark.slow
def test_the_default_controller_flies_a_slice_of_the_user_family_safely(tmp_path):
    """60 s each, the default controller: verdict OK (no fall, tumble or bound broken) and 0
    contact steps on every world, and each reachable POI visited."""
    from sandbox.worldgen import FLY_CONTROLLERS, fly_worlds

    worlds = [uw.user_world(kind, seed, tmp_path / f"{kind}-{seed}") for kind, seed in FLOWN]
    rows = fly_worlds(worlds, 60.0, controllers=(FLY_CONTROLLERS[0],), jobs=2)
    assert len(rows) == len(FLOWN)
    bad = [
        (r["world"], r["verdict"], r["reasons"][:2], r["contact_steps"])
        for r in rows
        if not (r["ok"] and r["contact_steps"] == 0)
    ]
    assert not bad, bad
    assert all(r["visited"] == r["reachable"] for r in rows), [(r["world"], r["visited"], r["reachable"]) for r in rows]


def test_the_guards_attitude_dynamics_are_the_shared_models():
    from sandbox.control.safety import _euler_accel

    params = paper()
    model = QuadrotorModel(params.drone)
    rng = np.random.default_rng(8)
    for _ in range(50):
        x = make_state(
            (1, 2, 2),
            tuple(rng.uniform(-1.0, 1.0, 2)) + (rng.uniform(-3, 3),),
            euler_rate_rad_s=tuple(rng.uniform(-3, 3, 3)),
        )
        u = np.array([rng.uniform(5, 20), *rng.uniform(-1, 1, 3)])
        got = _euler_accel(x[S.PHI], x[S.THETA], tuple(x[EULER_RATE]), tuple(u[1:]), params.drone.inertia_kg_m2)
        np.testing.assert_allclose(got, model.f(x, u)[EULER_RATE], rtol=1e-9, atol=1e-9)


def test_recon_worlds_fly_takes_the_user_family_and_refuses_a_kind_of_the_other(tmp_path):
    import argparse

    from sandbox import worldgen
    from sandbox.cli import CLIError

    parser = argparse.ArgumentParser(prog="recon")
    worldgen.register(parser.add_subparsers(dest="command"))
    for argv, message in (
        (["--family", "user", "--kind", "corridor"], "with --family user must be one of round-pillars"),
        (["--kind", "pocket"], "--kind must be one of boxes"),
    ):
        args = parser.parse_args(["worlds", "fly", "--out", str(tmp_path / "w"), "--count", "1", *argv])
        with pytest.raises(CLIError, match=message):
            args.func(args)
    assert not (tmp_path / "w").exists()
    with pytest.raises(SystemExit):
        parser.parse_args(["worlds", "fly", "--out", str(tmp_path), "--family", "users"])
