"""The claims checker on synthetic logs whose answers are known: every claim check fails on a
run that lacks the behaviour it names (a straight tour, a hover, a dip, chatter, ...)."""

from pathlib import Path

import numpy as np
import pytest

from sandbox.claims import check_run, claims_markdown, high_frequency_share
from sandbox.log import RunData
from sandbox.loop import scenario_meta
from sandbox.model.layout import S
from sandbox.scenario import load_scenario


def synthetic_run(scenario_name, xy_path, heat=None, dt=0.5, distances=None, contact=None, cost=None):
    sc = load_scenario(scenario_name)
    xy = np.asarray(xy_path, dtype=float)
    n = len(xy)
    state = np.zeros((n, 12))
    state[:, [S.X, S.Y]] = xy
    state[:, S.Z] = 2.0
    n_poi = len(sc.pois)
    return RunData(
        t_s=np.arange(n) * dt,
        state=state,
        u_cmd=np.tile([12.58, 0, 0, 0], (n, 1)),
        u_applied=np.tile([12.58, 0, 0, 0], (n, 1)),
        saturated=np.zeros(n, bool),
        heat=np.full((n, n_poi), 0.5) if heat is None else heat,
        distances_m=np.full((n, 4), 12.0) if distances is None else distances,
        contact=np.zeros(n, bool) if contact is None else contact,
        solve_time_s=np.zeros(n),
        fallback=np.zeros(n, bool),
        cost=np.full(n, np.nan) if cost is None else cost,
        meta={
            "scenario": scenario_meta(sc),
            "params": sc.params.to_dict(),
            "controller": "synthetic",
            "duration_s": (n - 1) * dt,
        },
    )


def _dwell(points, steps=4):
    return [p for p in points for _ in range(steps)]


def by_claim(claims, words):
    [c] = [c for c in claims if words in c.claim]
    return c


def _xy(scenario):
    return {p.name: p.xy_m for p in load_scenario(scenario).pois}


def _tour(scenario, names, steps=4):
    xy = _xy(scenario)
    return _dwell([xy[n] for n in names], steps)


CYCLING = ["P1", "P3", "P5", "P1", "P3", "P5", "P4", "P2"]


def test_basin_claim_needs_the_cycle_not_one_return():
    cycling = check_run(synthetic_run("conglomerate", _tour("conglomerate", CYCLING)))
    assert by_claim(cycling, "visited at least 2 times").holds
    assert "2 round(s) before P2" in by_claim(cycling, "visited at least 2 times").measured
    # one return (P1 again) is not a cycle: P3 and P5 are passed once
    one_return = check_run(synthetic_run("conglomerate", _tour("conglomerate", ["P1", "P3", "P5", "P1", "P4", "P2"])))
    assert by_claim(one_return, "visited at least 2 times").holds is False
    # a straight tour through every POI
    straight = check_run(synthetic_run("conglomerate", _tour("conglomerate", ["P1", "P3", "P5", "P4", "P2"])))
    assert by_claim(straight, "visited at least 2 times").holds is False
    assert by_claim(straight, "every POI is visited").holds
    # cycling for ever without reaching P2 is a stuck condition, not the paper's behaviour
    stuck = check_run(synthetic_run("conglomerate", _tour("conglomerate", CYCLING[:6] * 2)))
    assert by_claim(stuck, "visited at least 2 times").holds is False


def _escape_run(steps, p2_heat_at_departure):
    """The cycling tour, each POI held `steps` samples of 0.5 s; P2's heat ramps to the given value
    at the last basin sample and stays there."""
    run = synthetic_run("conglomerate", _tour("conglomerate", CYCLING, steps))
    n = len(run.t_s)
    i_dep = 6 * steps - 1  # the last sample on P5 before P4
    run.heat[:, 1] = np.minimum(
        np.linspace(0.1, p2_heat_at_departure, i_dep + 1).tolist() + [p2_heat_at_departure] * (n - i_dep - 1), 1.0
    )
    return run


def test_escape_time_window_and_p2_heat_at_departure():
    # 28 samples of 0.5 s per POI: P2 (the 8th) first reached at 7 x 14 s = 98 s + its approach
    run = _escape_run(32, 0.9)  # P2 at 7 x 16 = 112 s
    claims = check_run(run)
    assert by_claim(claims, "first reached within 100-130 s").holds
    assert "P2 first reached at 112.0 s" in by_claim(claims, "first reached within").measured
    assert by_claim(claims, "heat when the drone leaves the basin").holds
    assert "0.90 at 95.5 s" in by_claim(claims, "heat when the drone leaves").measured
    early = check_run(_escape_run(4, 0.9))  # the same tour, P2 at 14 s
    assert by_claim(early, "first reached within").holds is False
    # stuck in the basin while P2 saturates: hot, but the drone never leaves for it
    stuck = synthetic_run("conglomerate", _tour("conglomerate", CYCLING[:6] * 2, 32), heat=np.full((384, 5), 1.0))
    c = by_claim(check_run(stuck), "heat when the drone leaves the basin")
    assert c.holds is False and c.measured == "P2 never reached (its highest heat 1.00)"
    cold = check_run(_escape_run(32, 0.4))  # on time but P2 is far from its maximum
    assert by_claim(cold, "heat when the drone leaves the basin").holds is False
    assert by_claim(cold, "first reached within").holds


def test_cost_minimised_once_p2_is_reached():
    path = _tour("conglomerate", CYCLING, 8)  # P2 at 7 x 4 = 28 s, the run ends at 31.5 s
    t = np.arange(len(path)) * 0.5
    words = "turns down at P2"
    peak = check_run(synthetic_run("conglomerate", path, cost=100.0 - (t - 28.0) ** 2))  # rises, then falls
    c = by_claim(peak, words)
    assert c.holds and c.measured == "J -300 at 8.0 s, 100 at P2 (28.0 s), lowest 87.75 in the 10 s after"
    # falling all along (the basin's cooling, as the default run): no turn at P2
    assert by_claim(check_run(synthetic_run("conglomerate", path, cost=50.0 - t)), words).holds is False
    # rising on after P2 is reached: not minimised
    assert by_claim(check_run(synthetic_run("conglomerate", path, cost=1.0 + t)), words).holds is False
    # a hover: P2 never reached
    hover = check_run(
        synthetic_run(
            "conglomerate",
            np.tile(load_scenario("conglomerate").start_xyz_m[:2], (200, 1)),
            cost=np.linspace(1.0, 9.0, 200),
        )
    )
    c = by_claim(hover, words)
    assert c.holds is False and c.measured == "not measured: P2 never reached"


def test_conglomerate_misses_a_poi():
    claims = check_run(synthetic_run("conglomerate", _tour("conglomerate", ["P1", "P3", "P5"])))
    assert by_claim(claims, "every POI is visited").holds is False
    assert "P2 never" in by_claim(claims, "every POI is visited").measured


def _cost_claim(cost, heat=None):
    n = len(cost)
    return check_run(synthetic_run("distributed", np.full((n, 2), 5.0), heat=heat, cost=cost))


def test_distributed_cost_minimum_must_have_settled():
    n = 240  # 120 s at 0.5 s
    t = np.arange(n) * 0.5
    words = "comes before 45 s"
    # falls to its minimum at 30 s and stays near it: settled
    settled = 10.0 - 6.0 * np.minimum(t, 30.0) / 30.0 + 0.5 * (t > 30) * np.sin(t) ** 2
    assert by_claim(_cost_claim(settled), words).holds
    # a dip at 30 s, then back up to its start: a minimum in time, but nothing settled
    dip = 10.0 - 6.0 * np.exp(-(((t - 30.0) / 5.0) ** 2))
    c = by_claim(_cost_claim(dip), words)
    assert c.holds is False and "of the drop" in c.measured
    # a hover: the heat (and J) only grow; the minimum is the end of the transient
    hover = by_claim(_cost_claim(4.0 + 0.05 * t), words)
    assert hover.holds is False and "not below J(5 s)" in hover.measured
    # still falling after 45 s: the minimum comes late
    assert by_claim(_cost_claim(10.0 - 0.05 * t), words).holds is False
    # a minimum inside the start transient (the altitude drop) does not count
    assert by_claim(_cost_claim(np.where(t < 2.0, 1.0, 10.0 - 0.01 * t)), words).holds is False
    # too short to tell
    short = by_claim(_cost_claim(settled[:60]), words)
    assert short.holds is False and short.measured.startswith("not measured")


def test_distributed_peak_heat():
    n = 120
    heat = np.full((n, 5), 0.4)
    assert by_claim(_cost_claim(np.ones(n), heat), "no heat reaches").holds
    heat[100, 2] = 1.0
    assert by_claim(_cost_claim(np.ones(n), heat), "no heat reaches").holds is False


def _wall_run(xy, heat=None, cost=None, contact=None, front=None):
    d = np.full((len(xy), 4), 12.0)
    d[:, 0] = 4.9 - xy[:, 0] if front is None else front
    return synthetic_run("wall", xy, heat=heat, distances=d, cost=cost, contact=contact)


def test_wall_visits_its_side_stops_and_the_cost_grows():
    xy = np.array(_tour("wall", ["P1", "P2", "P3", "P2", "P1"], 30), dtype=float)  # 75 s
    n = len(xy)
    heat = np.column_stack([np.full(n, 0.3)] * 3 + [np.linspace(0.3, 1.0, n), np.linspace(0.2, 0.9, n)])
    claims = check_run(_wall_run(xy, heat=heat))
    assert all(by_claim(claims, w).holds for w in ("on the drone's side of the wall", "stays on its side", "grows"))
    # only P1 visited: not the accessible part of the map
    only_p1 = check_run(_wall_run(np.array(_tour("wall", ["P1"], 150), dtype=float), heat=heat))
    c = by_claim(only_p1, "on the drone's side of the wall")
    assert c.holds is False and "P2 never" in c.measured
    # the cost grows but the POIs behind the wall were cooled: not the paper's reason
    cooled = heat.copy()
    cooled[:, 3] = np.linspace(0.3, 0.1, n)
    assert by_claim(check_run(_wall_run(xy, heat=cooled)), "grows").holds is False
    # a controller's own cost, NaN on the final row as in every log: the last finite value counts
    cost = np.linspace(1.0, 2.0, n)
    cost[-1] = np.nan
    assert by_claim(check_run(_wall_run(xy, heat=heat, cost=cost)), "grows").holds
    assert by_claim(check_run(_wall_run(xy, heat=heat, cost=cost[::-1].copy())), "grows").holds is False
    # too close to the wall, and a touch
    front = 4.9 - xy[:, 0]
    front[60] = 0.30
    contact = np.zeros(n, bool)
    contact[61] = True
    assert by_claim(check_run(_wall_run(xy, heat=heat, front=front)), "stays on its side").holds is False
    assert by_claim(check_run(_wall_run(xy, heat=heat, contact=contact)), "stays on its side").holds is False


def test_obstacle_slowdown_against_free_space():
    slow = synthetic_run("obstacle", _tour("obstacle", ["P1", "P5", "P3", "P2", "P4"], 40))  # P4 at 80 s
    fast = synthetic_run("obstacle", _tour("obstacle", ["P1", "P5", "P3", "P2", "P4"], 20))  # P4 at 40 s
    words = "later than with the same POIs and no box"
    c = by_claim(check_run(slow, free_run=fast), words)
    assert c.holds and "80.0 s with the box, 40.0 s without: ratio 2.00" in c.measured
    assert by_claim(check_run(fast, free_run=fast), words).holds is False  # no slower than free space
    c = by_claim(check_run(slow), words)  # no comparison flown
    assert c.holds is False and c.measured == "not measured: no free-space run"
    assert by_claim(check_run(slow, free_run=fast), "no contact and every POI").holds


def test_obstacle_cost_is_minimised_not_growing():
    path = _tour("obstacle", ["P1", "P5", "P3", "P2", "P4"], 40)
    t = np.arange(len(path)) * 0.5
    words = "is minimised, not growing"
    assert by_claim(check_run(synthetic_run("obstacle", path, cost=10.0 - 0.03 * t)), words).holds
    assert by_claim(check_run(synthetic_run("obstacle", path, cost=10.0 + 0.03 * t)), words).holds is False


def _arena_run(vxy, dt=0.05):
    xy = np.column_stack([1.5 + np.cumsum(vxy[:, 0]) * dt, 2.5 + np.cumsum(vxy[:, 1]) * dt])
    run = synthetic_run("arena", xy, dt=dt)
    run.state[:, [S.VX, S.VY]] = vxy
    return run


def test_arena_smoothness_fails_on_chatter():
    t = np.arange(1200) * 0.05  # 60 s
    smooth = 0.5 * np.column_stack([np.cos(2 * np.pi * t / 12.0), np.sin(2 * np.pi * t / 8.0)])
    run = _arena_run(smooth)
    words = "acceleration's energy above 2 Hz"
    assert high_frequency_share(run) < 0.01
    chatter = smooth + 0.05 * np.where(np.arange(len(t)) % 2, 1.0, -1.0)[:, None]  # 10 Hz bang-bang
    assert high_frequency_share(_arena_run(chatter)) > 0.9
    c = by_claim(check_run(_arena_run(chatter)), words)
    assert c.holds is False and "energy share above 2 Hz 0.9" in c.measured
    # smooth but never through P3: not "guiding the UAV through the POIs"
    assert by_claim(check_run(run), words).holds is False


def test_arena_bounds_map_and_the_ordering_beyond_the_paper():
    xy = _tour("arena", ["P1", "P2", "P3", "P2", "P1", "P2"], 10)
    claims = check_run(synthetic_run("arena", xy))
    assert by_claim(claims, "stays in the 3 x 5 m map").holds
    [order] = [c for c in claims if c.table == "beyond"]
    assert order.holds and "P2: 3 visits, P3: 1" in order.measured
    claims = check_run(synthetic_run("arena", _tour("arena", ["P3", "P1", "P3", "P2"], 10)))
    assert next(c for c in claims if c.table == "beyond").holds is False
    out = synthetic_run("arena", xy)
    out.state[5, S.X] = 3.2
    assert by_claim(check_run(out), "stays in the 3 x 5 m map").holds is False


def test_every_paper_row_quotes_the_paper_and_tables_are_separate():
    paper_text = (Path(__file__).resolve().parent.parent / "sandbox" / "claims.py").read_text()
    for scenario, names in (
        ("conglomerate", CYCLING),
        ("distributed", ["P1"]),
        ("wall", ["P1"]),
        ("obstacle", ["P1"]),
        ("arena", ["P1"]),
    ):
        claims = check_run(synthetic_run(scenario, _tour(scenario, names)))
        assert {c.table for c in claims} >= {"paper", "engineering"}
        for c in claims:
            assert c.quote, c.claim
        md = claims_markdown(claims)
        assert md.index("### The paper's claims") < md.index("### Engineering checks")
    assert "cyclic movement between the points" in paper_text


def test_bounds_claim_names_what_broke():
    n = 20
    run = synthetic_run("arena", np.full((n, 2), 1.0))
    run.state[5, S.VX] = 0.9  # arena bound 0.6 m/s
    claims = check_run(run)
    assert by_claim(claims, "bound of Section IV").holds is False
    assert "vx [m/s]" in by_claim(claims, "bound of Section IV").measured
    assert by_claim(claims, "run verdict OK").holds is False
    assert "\\|vx\\|" in claims_markdown(claims)  # pipes escaped in the Markdown table


def test_a_failed_run_makes_its_claims_not_hold():
    """A run with a contact: every pass/fail claim reads "no" with the reason; reported ones stay."""
    from sandbox.reproduce import failed_run_claims
    from sandbox.verdict import verdict

    path = _tour("conglomerate", CYCLING)
    clean = synthetic_run("conglomerate", path)
    assert verdict(clean).ok and failed_run_claims(check_run(clean), verdict(clean)) == check_run(clean)
    contact = np.zeros(len(path), bool)
    contact[7] = True
    crashed = synthetic_run("conglomerate", path, contact=contact)
    v = verdict(crashed)
    assert v.reasons == ["contact in 1 of 31 steps (first at 3.5 s)"]
    before, after = check_run(crashed), failed_run_claims(check_run(crashed), v)
    assert by_claim(before, "every POI is visited").holds is True
    assert [c.claim for c in after] == [c.claim for c in before]
    for b, a in zip(before, after, strict=True):
        assert a.holds is (None if b.holds is None else False)
        assert a.measured == f"{b.measured}; run FAILED (contact)"


@pytest.mark.slow
def test_recon_reproduce_reports_each_verdict_and_exits_3_on_a_crash(tmp_path, capsys):
    """The baseline tour (POIs in file order) flies into `wall`'s wall from P3 to P4 (contact from
    about 20 s); the other four scenarios fly clean in 30 s."""
    import json

    from sandbox.cli import EXIT_RUN_FAILED, main

    out = tmp_path / "rep"
    assert (
        main(["reproduce", "--controller", "baseline", "--duration", "30", "--quiet", "--out", str(out)])
        == EXIT_RUN_FAILED
    )
    printed = capsys.readouterr().out.splitlines()
    lines = {s.split(":")[0]: s for s in printed if ": VERDICT: " in s}
    assert set(lines) == {"conglomerate", "distributed", "wall", "obstacle", "obstacle-free", "arena"}
    assert lines["wall"].startswith("wall: VERDICT: FAILED: contact in ")
    assert all(
        lines[n].endswith("VERDICT: OK") for n in ("conglomerate", "distributed", "obstacle", "obstacle-free", "arena")
    )
    rows = json.loads((out / "claims.json").read_text())
    wall = [r for r in rows if r["scenario"] == "wall"]
    assert wall and all(r["holds"] is False and r["measured"].endswith("; run FAILED (contact, bounds)") for r in wall)
    assert not any("run FAILED" in r["measured"] for r in rows if r["scenario"] != "wall")
    meta = json.loads((out / "wall" / "meta.json").read_text())
    assert meta["verdict"]["codes"][0] == "contact"
    assert "`VERDICT: FAILED: contact in" in (out / "README.md").read_text()


@pytest.mark.parametrize("scenario", ["conglomerate", "distributed", "wall", "obstacle", "arena"])
@pytest.mark.parametrize("n_rows", [2, 11, 61])
def test_short_runs_are_checked_without_an_error(scenario, n_rows):
    """`recon reproduce --duration 5` used to end in an IndexError (wall read J at 30 s). A run
    too short for a claim makes that claim "no" with the reason, never an exception."""
    sc = load_scenario(scenario)
    xy = np.tile(sc.start_xyz_m[:2], (n_rows, 1))
    claims = check_run(synthetic_run(scenario, xy, dt=0.05))
    assert claims and all(c.holds in (True, False, None) for c in claims)
    if scenario == "wall":
        c = by_claim(claims, "grows from 30 s")
        assert c.holds is False and c.measured.startswith("not measured: the run ends at")


def test_fig12_panels_read_b_c_d_and_name_the_objective_and_visit_radius():
    from sandbox.plots.paper import fig12

    run = synthetic_run("arena", _tour("arena", ["P1", "P2", "P3"], 10), cost=np.linspace(3.0, 1.0, 30))
    fig = fig12(run)
    path = fig.axes[2]
    assert path.get_title().startswith("(b) path")
    right = sorted(fig.axes[:2], key=lambda ax: -ax.get_position().y0)  # top to bottom
    assert right[0].get_title().startswith("(c) NMPC objective J") and right[1].get_title().startswith("(d) heat")
    assert any("visit radius" in t.get_text() for t in path.get_legend().get_texts())
    # a controller without an objective: the summed heat, named as such, never "J"
    plain = fig12(synthetic_run("arena", _tour("arena", ["P1", "P2", "P3"], 10)))
    [objective_ax] = [ax for ax in plain.axes if ax.get_title().startswith("(c)")]
    assert "summed heat" in objective_ax.get_lines()[0].get_label()


def test_fig4_shows_the_printed_and_the_flown_cooling_law():
    from sandbox.plots.heat_law import fig4_h_dec

    fig = fig4_h_dec()
    printed, flown = fig.axes
    assert "printed" in printed.get_title() and "flown" in flown.get_title()
    for a, b in zip(printed.get_lines(), flown.get_lines(), strict=True):
        np.testing.assert_allclose(b.get_ydata(), a.get_ydata() * 2 * np.pi * 1.5**2, rtol=1e-12)


def test_study_points_scale_k_dec_and_drop_the_box_and_figures_read_the_results():
    """sandbox/study.py: a point's scenario carries its overrides; the free-space twin has no
    obstacle; each figure function returns a Figure drawn from the results it is given."""
    from sandbox.study import FIGURES, Point, scenario_for

    p = Point("t", "obstacle", "x", {"heat.rate_factor": 0.01}, k_dec_scale=0.25)
    sc, free = scenario_for(p), scenario_for(p, free=True)
    assert sc.params.heat.rate_factor == 0.01 and [q.k_dec for q in sc.pois] == [0.75] * 5
    assert sc.obstacles and not free.obstacles and free.pois == sc.pois
    base = {"params": {}, "nmpc": {}, "k_dec_scale": 1.0, "duration_s": 130.0, "contact_steps": 0, "rounds": 2}
    results = [
        {
            **base,
            "sweep": "cong-options",
            "scenario": "conglomerate",
            "label": "default",
            "escape_s": 23.6,
            "p2_heat_departure": 0.37,
        },
        {
            **base,
            "sweep": "cong-rate-sigma",
            "scenario": "conglomerate",
            "label": "r",
            "escape_s": None,
            "p2_heat_departure": 1.0,
            "params": {"heat.rate_factor": 0.01, "heat.sigma_max_m": 3.0},
        },
        {
            **base,
            "sweep": "obst-rate-rays",
            "scenario": "obstacle",
            "label": "o",
            "coverage_s": 90.0,
            "coverage_free_s": 45.0,
            "ratio": 2.0,
        },
    ]
    figs = {stem: make(results) for stem, make in FIGURES.items()}
    escape_map = figs["study-escape-map"].axes[0]
    assert [t.get_text() for t in escape_map.texts] == ["23.6\n2 rd", "never\n2 rd"]  # sigma 2, then 3
    [bar] = figs["study-obstacle-ratio"].axes[0].patches
    assert bar.get_width() == 2.0


@pytest.mark.slow
def test_recon_reproduce_quiet_prints_no_empty_scenario_headers(tmp_path, capsys):
    """--quiet drops the progress bars, and with them the "name:" line each bar sat under (six bare
    headers on stderr before); the verdict lines on stdout stay, one per run."""
    import re

    from sandbox.cli import main

    main(["reproduce", "--controller", "hover", "--duration", "1", "--quiet", "--out", str(tmp_path / "rep")])
    captured = capsys.readouterr()
    assert not [line for line in captured.err.splitlines() if re.fullmatch(r"[\w-]+:", line.strip())]
    assert len([line for line in captured.out.splitlines() if ": VERDICT: " in line]) == 6
