"""`recon compare`: random layouts, the paired table, the figure and the command's errors."""

import json

import numpy as np
import pytest

from sandbox import cli
from sandbox.compare import compare, markdown, random_layouts, to_json, write_outputs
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
    # paired: every controller flew the same layouts
    layouts = {r.controller: [r.pois_xy_m for r in cmp.records if r.layout is not None] for r in cmp.records}
    assert layouts["tsp"] == layouts["hover"]
    md = markdown(cmp)
    assert "| arena |" in md and "| arena, 2 random layouts |" in md and "best" in md
    assert "heat.gaussian_normalised = false" in md
    js = to_json(cmp)
    s = js["groups"][1]["summary"]["tsp"]["J"]
    assert s["q1"] <= s["median"] <= s["q3"] and s["n"] == 2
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
    J = {law: compare(["arena"], ["tsp"], duration_s=10.0, heat_law=law).records[0].metrics["J"]
         for law in ("calibrated", "paper")}
    assert J["paper"] > 1.05 * J["calibrated"], J


@pytest.mark.slow
def test_recon_compare_distributed_five_layouts_hover_worst(tmp_path, capsys):
    """The issue's acceptance command (with 60 s runs to keep the suite short)."""
    out = tmp_path / "cmp"
    code = cli.main(["compare", "distributed", "--controllers", "tsp,greedy,hover", "--random-layouts", "5",
                     "--duration", "60", "--out", str(out)])
    assert code == 0
    err = capsys.readouterr().err
    assert err.count("J = ") == 3 * 6  # a progress line per run
    for name in ("compare.md", "compare.json", "compare.png", "compare.svg"):
        assert (out / name).stat().st_size > 0
    data = json.loads((out / "compare.json").read_text())
    random_group = data["groups"][1]
    assert random_group["paired_counts_J"]["hover"] == {"best": 0, "worst": 5, "paired": 5}
    for r in data["runs"]:
        assert r["error"] is None and r["metrics"]["bounds_broken"] == 0, r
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


@pytest.mark.parametrize("argv, message", [
    (["compare", "distributed", "--controllers", "tsp,bogus"], "unknown controller 'bogus'"),
    (["compare", "no_such_world", "--controllers", "hover"], "unknown scenario 'no_such_world'"),
    (["compare", "distributed", "--controllers", "hover", "--duration", "-1"], "duration must be positive"),
    (["compare", "distributed", "--controllers", "hover", "--set", "heat.nope=1"], "unknown parameter"),
])
def test_errors_are_one_line_and_exit_2(argv, message, capsys, tmp_path):
    assert cli.main(argv + ["--out", str(tmp_path / "x")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("recon: error:") and message in err[0], err


def test_only_unavailable_controllers_is_an_error(capsys, tmp_path, monkeypatch):
    missing = registry._optional("nmpc", "sandbox.control.no_such_module", "NMPC")
    monkeypatch.setitem(registry.CONTROLLERS, "nmpc", (missing, "test"))
    assert cli.main(["compare", "arena", "--controllers", "nmpc", "--out", str(tmp_path)]) == 2
    assert "none of the requested controllers is available" in capsys.readouterr().err
