"""`recon compare`: random layouts, the paired table, the figure and the command's errors."""

import json

import numpy as np
import pytest

from sandbox import cli
from sandbox.compare import compare, markdown, paired_counts, random_layouts, to_json, write_outputs
from sandbox.control import registry
from sandbox.control.baselines import footprints
from sandbox.scenario import load_scenario


def test_random_layouts_are_seeded_spaced_and_clear_of_obstacles():
    base = load_scenario("obstacle")
    a = random_layouts(base, 4, seed=7)
    b = random_layouts(base, 4, seed=7)
    assert [s.pois for s in a] == [s.pois for s in b]  # the same layouts for every controller
    assert a[0].pois != a[1].pois and random_layouts(base, 1, seed=8)[0].pois != a[0].pois
    for sc in a:
        xy = np.array([p.xy_m for p in sc.pois])
        assert len(xy) == len(base.pois)
        d = np.linalg.norm(xy[:, None] - xy[None], axis=-1) + np.eye(len(xy)) * 99
        assert d.min() >= 2.0
        assert xy.min() >= 1.0 and xy.max() <= 9.0
        assert not any(fp.contains(p, 1.0) for fp in footprints(sc) for p in xy)
        # everything else is the base scenario's
        assert sc.start_xyz_m == base.start_xyz_m and sc.obstacles == base.obstacles and sc.params == base.params
        assert [p.xi0 for p in sc.pois] == [p.xi0 for p in base.pois]


def test_random_layouts_that_cannot_fit_say_so():
    with pytest.raises(ValueError, match="could not place 5 POIs"):
        random_layouts(load_scenario("distributed"), 1, min_spacing_m=6.0, max_tries=500)


def test_compare_tables_on_short_runs(tmp_path):
    cmp = compare(["arena"], ["tsp", "hover"], duration_s=20.0, random_layouts_n=2, seed=1)
    assert [g.kind for g in cmp.groups] == ["scenario", "random"]
    assert len(cmp.records) == 2 * (1 + 2) and not any(r.error for r in cmp.records)
    assert all(r.status == "ok" and r.verdict["ok"] for r in cmp.records)
    # paired: every controller flew the same layouts
    layouts = {r.controller: [r.pois_xy_m for r in cmp.records if r.layout is not None] for r in cmp.records}
    assert layouts["tsp"] == layouts["hover"]
    md = markdown(cmp)
    assert "| arena |" in md and "| arena, 2 random layouts |" in md and "best" in md
    assert "heat.gaussian_normalised = false" in md
    js = to_json(cmp)
    s = js["groups"][1]["summary"]["tsp"]["J"]
    assert s["q1"] <= s["median"] <= s["q3"] and s["n"] == 2
    # the runner's accounting: every run's CPU (never more than its wall time: one thread) and the sums
    assert all(0 < r.cpu_s <= r.wall_s + 0.05 for r in cmp.records)
    t = js["timing"]
    assert t["runner"] == "serial" and t["cases"] == 6 and t["slots"] == 1
    assert t["case_cpu_s"] == pytest.approx(sum(r.cpu_s for r in cmp.records))
    assert t["case_wall_s"] == pytest.approx(sum(r.wall_s for r in cmp.records)) and t["case_wall_s"] <= t["wall_s"]
    paths = write_outputs(cmp, tmp_path)
    assert {p.name for p in paths} == {"compare.md", "compare.json", "compare.png", "compare.svg"}
    json.loads((tmp_path / "compare.json").read_text())  # strict JSON: no NaN


def test_nmpc_column_in_the_comparison(tmp_path):
    """The NMPC flies in `recon compare` like any baseline: a column of its own, paired layouts,
    and it beats the floor (hover) on the arena within 20 s."""
    code = cli.main(["compare", "arena", "--controllers", "nmpc,hover", "--duration", "20", "--out", str(tmp_path)])
    assert code == 0
    md = (tmp_path / "compare.md").read_text()
    assert "| scenario | nmpc | hover |" in md and "pending" not in md
    runs = {r["controller"]: r for r in json.loads((tmp_path / "compare.json").read_text())["runs"]}
    assert runs["nmpc"]["error"] is None and runs["nmpc"]["metrics"]["fallbacks"] == 0
    assert runs["nmpc"]["metrics"]["J"] < 0.8 * runs["hover"]["metrics"]["J"]


def test_heat_law_paper_flies_the_printed_cooling_well():
    """--heat-law paper must switch the law the plant integrates (the printed 1/(2 pi sigma^2) well
    cools less), not just relabel the table."""
    from sandbox.compare import heat_law_overrides

    assert load_scenario("arena", heat_law_overrides("paper")).params.heat.gaussian_normalised is True
    assert load_scenario("arena", heat_law_overrides("calibrated")).params.heat.gaussian_normalised is False
    J = {
        law: compare(["arena"], ["tsp"], duration_s=10.0, heat_law=law).records[0].metrics["J"]
        for law in ("calibrated", "paper")
    }
    assert J["paper"] > 1.05 * J["calibrated"], J


@pytest.mark.slow
def test_recon_compare_distributed_five_layouts_hover_worst(tmp_path, capsys):
    """The issue's acceptance command (with 60 s runs to keep the suite short)."""
    out = tmp_path / "cmp"
    code = cli.main(
        [
            "compare",
            "distributed",
            "--controllers",
            "tsp,greedy,hover",
            "--random-layouts",
            "5",
            "--duration",
            "60",
            "--out",
            str(out),
        ]
    )
    assert code == 0
    captured = capsys.readouterr()
    err = captured.err
    assert err.count("J = ") == 3 * 6  # a progress line per run
    # stdout leads with the J table (as `recon sweep` prints its own), then the files written
    printed = captured.out.splitlines()
    assert printed[1] == "| scenario | tsp | greedy | hover |"
    rows = [line for line in printed if line.startswith("| distributed")]
    assert len(rows) == 2 and all(line.count("**") == 2 for line in rows)  # one best per row
    assert printed[-4:] == [str(out / n) for n in ("compare.md", "compare.json", "compare.png", "compare.svg")]
    for name in ("compare.md", "compare.json", "compare.png", "compare.svg"):
        assert (out / name).stat().st_size > 0
    data = json.loads((out / "compare.json").read_text())
    random_group = data["groups"][1]
    assert random_group["paired_counts_J"]["hover"] == {"best": 0, "worst": 5, "paired": 5, "failed": 0, "no_patrol": 0}
    for r in data["runs"]:
        assert r["error"] is None and r["metrics"]["bounds_broken"] == 0, r
        assert r["status"] == "ok" and r["verdict"]["ok"], r
    # and on the file's own layout too
    j = {r["controller"]: r["metrics"]["J"] for r in data["runs"] if r["layout"] is None}
    assert j["hover"] > max(j["tsp"], j["greedy"])


def test_unavailable_controller_is_noted_not_fatal(tmp_path, capsys, monkeypatch):
    missing = registry._optional("nmpc", "sandbox.control.no_such_module", "NMPC")
    monkeypatch.setitem(registry.CONTROLLERS, "nmpc", (missing, "test"))
    out = tmp_path / "cmp"
    code = cli.main(["compare", "arena", "--controllers", "nmpc,hover", "--duration", "5", "--out", str(out)])
    assert code == 0
    err = capsys.readouterr().err
    assert "controller 'nmpc' is not available yet" in err
    md = (out / "compare.md").read_text()
    assert "nmpc: column pending" in md and "not available yet" in md and "| arena |" in md
    assert "--controllers nmpc,hover" in md


@pytest.mark.parametrize(
    "argv, message",
    [
        (["compare", "distributed", "--controllers", "tsp,bogus"], "unknown controller 'bogus'"),
        (["compare", "no_such_world", "--controllers", "hover"], "unknown scenario 'no_such_world'"),
        (["compare", "distributed", "--controllers", "hover", "--duration", "-1"], "duration must be positive"),
        (["compare", "distributed", "--controllers", "hover", "--set", "heat.nope=1"], "unknown parameter"),
    ],
)
def test_errors_are_one_line_and_exit_2(argv, message, capsys, tmp_path):
    assert cli.main(argv + ["--out", str(tmp_path / "x")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("recon: error:") and message in err[0], err


def test_only_unavailable_controllers_is_an_error(capsys, tmp_path, monkeypatch):
    missing = registry._optional("nmpc", "sandbox.control.no_such_module", "NMPC")
    monkeypatch.setitem(registry.CONTROLLERS, "nmpc", (missing, "test"))
    assert cli.main(["compare", "arena", "--controllers", "nmpc", "--out", str(tmp_path)]) == 2
    assert "none of the requested controllers is available" in capsys.readouterr().err


# --- failed runs are marked and never ranked --------------------------------------------------


def _record(group, layout, controller, J, failed=False, no_patrol=None):
    from sandbox.compare import RunRecord

    verdict = {
        "ok": not failed,
        "reasons": ["contact in 3 of 400 steps (first at 5 s)"] if failed else [],
        "codes": ["contact"] if failed else [],
        "first_failure_s": 5.0 if failed else None,
        "label": "FAILED (contact)" if failed else "OK",
    }
    name = "s" if layout is None else f"s-layout{layout:02d}"
    return RunRecord(group, name, layout, controller, [], metrics={"J": J}, verdict=verdict, no_patrol=no_patrol)


def _comparison(rows):
    """rows: (layout, controller, J, failed, no_patrol); layout None = the scenario's own."""
    from sandbox.compare import Comparison, Group

    groups = [Group("s", "s", "scenario", 1), Group("s, 3 random layouts", "s", "random", 3)]
    records = [_record("s" if k is None else groups[1].name, k, c, J, f, n) for k, c, J, f, n in rows]
    return Comparison(
        ["nmpc", "tsp", "hover"],
        {},
        groups,
        records,
        {
            "scenarios": ["s"],
            "controllers_requested": ["nmpc", "tsp", "hover"],
            "duration_s": 20.0,
            "random_layouts": 3,
            "seed": 0,
            "heat_law": "calibrated",
            "overrides": {},
            "visit_radius_m": 1.0,
            "rearm_m": 1.5,
        },
    )


def test_a_failed_run_with_the_lowest_J_is_never_ranked_best():
    """nmpc has the lowest J on every run but FAILED on the scenario and on layouts 0 and 1; tsp
    did not patrol on layout 2."""
    cmp = _comparison(
        [
            (None, "nmpc", 0.5, True, None),
            (None, "tsp", 1.0, False, None),
            (None, "hover", 2.0, False, None),
            (0, "nmpc", 0.4, True, None),
            (0, "tsp", 1.1, False, None),
            (0, "hover", 1.9, False, None),
            (1, "nmpc", 0.3, True, None),
            (1, "tsp", 0.9, False, None),
            (1, "hover", 2.1, False, None),
            (2, "nmpc", 0.6, False, None),
            (2, "tsp", 2.2, False, "no patrol: it held the start"),
            (2, "hover", 2.2, False, None),
        ]
    )
    counts = paired_counts(cmp, "s, 3 random layouts")
    assert counts["nmpc"] == {"best": 1, "worst": 0, "paired": 1, "failed": 2, "no_patrol": 0}
    assert counts["tsp"] == {"best": 2, "worst": 0, "paired": 2, "failed": 0, "no_patrol": 1}
    assert counts["hover"] == {"best": 0, "worst": 3, "paired": 3, "failed": 0, "no_patrol": 0}
    assert paired_counts(cmp, "s")["tsp"]["best"] == 1 and paired_counts(cmp, "s")["nmpc"]["best"] == 0
    assert cmp.best("s") == ["tsp"]  # not nmpc's 0.5
    assert cmp.summary("s, 3 random layouts", "nmpc", "J")["median"] == 0.6  # the one run that passed
    assert cmp.cell(cmp.groups[0], "nmpc", "J") == "FAILED (contact)"
    assert cmp.cell(cmp.groups[1], "nmpc", "J") == "0.6 [0.6, 0.6] (1/3) (2 FAILED)"
    assert cmp.cell(cmp.groups[1], "tsp", "J") == "1 [0.95, 1.05] (2/3) (1 no patrol)"
    md = markdown(cmp)
    assert "| s | FAILED (contact) | **1** | 2 |" in md
    assert "best 1, worst 0 of 1; FAILED 2" in md and "best 2, worst 0 of 2; no patrol 1" in md
    assert "- **FAILED: nmpc on s:** contact in 3 of 400 steps (first at 5 s)." in md
    js = to_json(cmp)
    assert [r["status"] for r in js["runs"]][:3] == ["failed", "ok", "ok"]
    assert js["groups"][1]["summary"]["nmpc"]["J"]["failed"] == 2


def test_recon_compare_marks_a_crash_and_exits_3(tmp_path, capsys):
    """The baseline tour flies through `wall`'s wall on its first random layout (contact from about
    9 s): FAILED, not ranked, exit status 3; tsp and hover pass."""
    out = tmp_path / "cmp"
    rc = cli.main(
        [
            "compare",
            "wall",
            "--controllers",
            "baseline,tsp,hover",
            "--duration",
            "12",
            "--random-layouts",
            "1",
            "--seed",
            "2",
            "--out",
            str(out),
        ]
    )
    assert rc == cli.EXIT_RUN_FAILED
    err = capsys.readouterr().err
    assert "1 of 6 runs FAILED their verdict" in err
    [line] = [s for s in err.splitlines() if "layout 00" in s and "baseline" in s]
    assert "FAILED (contact, bounds)" in line
    data = json.loads((out / "compare.json").read_text())
    runs = {(r["layout"], r["controller"]): r for r in data["runs"]}
    crashed = runs[(0, "baseline")]
    assert crashed["status"] == "failed" and crashed["metrics"]["contact_steps"] > 0
    assert crashed["verdict"]["reasons"][0].startswith(f"contact in {crashed['metrics']['contact_steps']} of 240 steps")
    assert all(r["status"] == "ok" for k, r in runs.items() if k != (0, "baseline"))
    counts = data["groups"][1]["paired_counts_J"]
    assert counts["baseline"] == {"best": 0, "worst": 0, "paired": 0, "failed": 1, "no_patrol": 0}
    assert counts["tsp"]["paired"] == counts["hover"]["paired"] == 1
    md = (out / "compare.md").read_text()
    assert "| wall, 1 random layouts | 1 FAILED of 1 |" in md


def test_tsp_and_greedy_patrol_from_a_start_inside_their_inflation():
    """obstacle's 2 x 2 m box with the start 0.42 m from its face: clear of the drone's collision
    radius (0.375 m), inside the road maps' grown footprint (0.45 m). The road map tests the
    start's edges with the margin it has, so both baselines leave the start and patrol."""
    import dataclasses

    base = load_scenario("obstacle")
    sc = dataclasses.replace(base, name="obstacle-start-near-box", start_xyz_m=(3.58, 5.0, 1.8))
    cmp = compare([sc], ["tsp", "greedy"], duration_s=8.0)
    for rec in cmp.records:
        assert rec.status == "ok" and rec.verdict["ok"], (rec.controller, rec.status, rec.no_patrol)
        assert rec.metrics["path_length_m"] > 1.0, rec.controller


def test_a_baseline_with_no_reachable_poi_says_no_patrol():
    """wall with only the two POIs behind the wall: tsp and greedy reach none and hold the start.
    They say so instead of a J; hover is the floor and keeps its J."""
    import dataclasses

    base = load_scenario("wall")
    behind = tuple(p for p in base.pois if p.xy_m[0] > 5.0)
    assert len(behind) == 2
    sc = dataclasses.replace(base, name="wall-behind-only", pois=behind)
    cmp = compare([sc], ["tsp", "greedy", "hover"], duration_s=8.0)
    status = {r.controller: r for r in cmp.records}
    for name in ("tsp", "greedy"):
        assert status[name].status == "no patrol" and status[name].verdict["ok"]
        assert status[name].no_patrol == "no patrol: no POI is reachable from the start; it held the start"
        assert status[name].metrics["path_length_m"] < 0.05  # what the log says: it did not move
    assert status["hover"].status == "ok" and np.isfinite(status["hover"].metrics["J"])
    md = markdown(cmp)
    assert "| wall-behind-only | no patrol | no patrol |" in md
    assert "(no J reported)" in md
    assert cmp.best("wall-behind-only") == []  # one ranked controller: nothing to rank
