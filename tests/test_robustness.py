"""The robustness matrix (sandbox/robustness.py): its cases, its judgement, the command."""

from __future__ import annotations

import json
import math

import matplotlib
import numpy as np
import pytest

matplotlib.use("Agg")

from sandbox import robustness as rb
from sandbox.cli.main import main
from sandbox.control.registry import make_controller
from sandbox.loop import run
from sandbox.plots.robustness import envelope_figure, robustness_figure, wind_figure
from sandbox.scenario import load_scenario


def test_level_one_is_the_issues_disturbances():
    assert rb.case_overrides("wind") == {
        "disturbances.wind.mean_m_s": [2.0, 0.0, 0.0],
        "disturbances.wind.gust_std_m_s": 1.0,
        "disturbances.wind.gust_time_constant_s": 2.0,
    }
    assert rb.case_overrides("mass+20") == {"disturbances.mismatch.mass_scale": 1.2}
    assert rb.case_overrides("mass-20") == {"disturbances.mismatch.mass_scale": 0.8}
    assert rb.case_overrides("delay") == {"disturbances.latency.periods": 1}
    assert rb.case_overrides("noise") == {
        "disturbances.estimation.position_std_m": 0.02,
        "disturbances.estimation.attitude_std_rad": math.radians(1.0),
    }
    together = rb.case_overrides("all")
    for kind in ("wind", "mass+20", "delay", "noise"):
        assert rb.case_overrides(kind).items() <= together.items()
    assert rb.case_overrides(rb.REFERENCE) == {}


def test_levels_scale_each_kind():
    assert rb.case_overrides("wind", 0.5)["disturbances.wind.mean_m_s"] == [1.0, 0.0, 0.0]
    assert rb.case_overrides("mass-20", 0.5)["disturbances.mismatch.mass_scale"] == pytest.approx(0.9)
    assert rb.case_overrides("delay", 2.0)["disturbances.latency.periods"] == 2
    assert rb.case_overrides("noise", 2.0)["disturbances.estimation.position_std_m"] == pytest.approx(0.04)


@pytest.mark.parametrize("kind", rb.KINDS)
def test_every_case_loads_as_a_disturbed_scenario(kind):
    assert load_scenario("conglomerate", rb.case_overrides(kind)).disturbances.active


def test_unknown_kind_and_bad_level_are_refused():
    with pytest.raises(ValueError, match=r"robustness kind must be one of .*did you mean 'wind'"):
        rb.case_overrides("wnd")
    for level in (-1.0, math.nan, True):
        with pytest.raises(ValueError, match="level must be a finite number >= 0"):
            rb.case_overrides("wind", level)


def _cell(kind="wind", **changes) -> rb.Cell:
    base = {
        "scenario": "s", "controller": "c", "kind": kind, "level": 1.0, "contact_steps": 0, "falls": [],
        "bounds_broken": [], "fallbacks": 0, "fallback_cascade": False, "J": 1.0, "verdict": "OK", "wall_s": 0.0,
    }  # fmt: skip
    return rb.Cell(**{**base, **changes})


@pytest.mark.parametrize(
    ("changes", "reason"),
    [
        ({"contact_steps": 3}, "3 contact steps"),
        ({"falls": ["below the floor at 2 s"]}, "fall: below the floor"),
        ({"bounds_broken": ["vz 0.6 m/s > 0.5 m/s"]}, "bound: vz"),
        ({"fallback_cascade": True, "fallbacks": 40}, "fallback cascade (40 fallbacks)"),
        ({"J": 1.26}, "J 1.260 = 1.26 x undisturbed (> 1.25)"),
        ({"error": "RuntimeError: boom", "J": math.nan}, "error: RuntimeError: boom"),
    ],
)
def test_each_missed_target_fails_the_cell_with_its_reason(changes, reason):
    cell = _cell(**changes)
    rb.judge(cell, _cell(kind=rb.REFERENCE, J=1.0))
    assert not cell.ok and any(r.startswith(reason) for r in cell.reasons)


def test_a_cell_within_every_target_passes_and_its_ratio_is_kept():
    cell = _cell(J=1.25)
    rb.judge(cell, _cell(kind=rb.REFERENCE, J=1.0))
    assert cell.ok and cell.reasons == [] and cell.J_ratio == pytest.approx(1.25)
    orphan = _cell(J=1.0)
    rb.judge(orphan, None)
    assert not orphan.ok and orphan.reasons == ["no undisturbed J to compare with"]


def test_failed_cells_read_as_failures_in_table_json_and_figure():
    ok, bad = _cell(kind="noise"), _cell(kind="wind", contact_steps=2)
    ref = _cell(kind=rb.REFERENCE)
    for cell in (ok, bad, ref):
        rb.judge(cell, ref)
    result = rb.Result([ref, ok, bad], ["wind", "noise"], [1.0], 5.0, 0)
    assert not result.targets_met and result.failed() == [bad]
    table = rb.table_lines(result)
    assert "| wind@1 |" in table[4] and "FAILED: 2 contact steps" in table[4] and table[3].endswith("| met |")
    assert table[-1].startswith("2 of 3 cells meet the targets")
    data = json.loads(json.dumps(rb.to_json(result)))
    assert data["targets_met"] is False and [c["ok"] for c in data["cells"]] == [True, True, False]
    fig = robustness_figure(result)
    labels = [t.get_text() for t in fig.axes[0].texts]
    assert "1.00\ncontact" in labels and labels.count("1.00") == 1 and "ref" in labels
    cascade = _cell(fallback_cascade=True, fallbacks=9, contact_steps=1, falls=["below the floor"], J=2.0)
    rb.judge(cascade, ref)
    fig = robustness_figure(rb.Result([ref, cascade], ["wind"], [1.0], 5.0, 0))
    assert "2.00\ncontact, fall\ncascade, J" in [t.get_text() for t in fig.axes[0].texts]


def test_a_delayed_matrix_is_judged_against_the_base_matrixs_undisturbed_run():
    """join_delayed: the delayed matrix's own undisturbed run (a delay predicted, none flown) is
    dropped, and its cells take their J ratio from the base's undisturbed J (1.0 here, not 4.0)."""
    base_ref, wind = _cell(kind=rb.REFERENCE, J=1.0), _cell(kind="wind", J=1.1)
    for cell in (base_ref, wind):
        rb.judge(cell, base_ref)
    bad_ref = _cell(kind=rb.REFERENCE, J=4.0, falls=["below the floor at 1 s"])
    within, over = _cell(kind="delay", J=1.2), _cell(kind="all", J=1.3)
    for cell in (bad_ref, within, over):
        rb.judge(cell, bad_ref)
    assert within.J_ratio == pytest.approx(0.3) and over.ok  # against its own (failed) reference
    base = rb.Result([base_ref, wind], ["wind"], [1.0], 5.0, 0, {"c": {"compensation": {}}})
    delayed = rb.Result([bad_ref, within, over], ["delay", "all"], [1.0], 5.0, 0)
    joined = rb.join_delayed(base, delayed)
    assert [c.case for c in joined.cells] == ["none", "wind@1", "delay@1", "all@1"]
    assert joined.kinds == ["wind", "delay", "all"]
    got = {c.kind: c for c in joined.cells}
    assert got["delay"].ok and got["delay"].J_ratio == pytest.approx(1.2)
    assert not got["all"].ok and got["all"].reasons == ["J 1.300 = 1.30 x undisturbed (> 1.25)"]
    assert over.ok  # the delayed matrix's cells are not changed in place
    # and a joined matrix survives its JSON
    again = rb.from_json(json.loads(json.dumps(rb.to_json(joined))))
    assert [(c.case, c.ok, c.J_ratio) for c in again.cells] == [(c.case, c.ok, c.J_ratio) for c in joined.cells]


@pytest.mark.slow
def test_the_matrix_is_flown_and_judged_against_the_undisturbed_run():
    result = rb.robustness(["conglomerate"], ["hover"], kinds=["mass+20", "noise"], duration_s=5.0)
    assert [c.case for c in result.cells] == ["none", "mass+20@1", "noise@1"]
    none, mass, noise = result.cells
    assert none.ok and noise.ok
    # the hover LQR without integral action sags under 20 % more mass: below the z bound
    assert not mass.ok and any("z " in r and "< 1.5 m" in r for r in mass.bounds_broken)
    assert mass.J_ratio == pytest.approx(mass.J / none.J)


@pytest.mark.slow
def test_parallel_runs_give_the_same_cells():
    kw = {"kinds": ["delay"], "duration_s": 2.0}
    one = rb.robustness(["conglomerate"], ["hover"], jobs=1, **kw)
    two = rb.robustness(["conglomerate"], ["hover"], jobs=2, **kw)
    strip = [{k: v for k, v in vars(c).items() if k != "wall_s"} for c in one.cells]
    assert strip == [{k: v for k, v in vars(c).items() if k != "wall_s"} for c in two.cells]


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["conglomerate", "--controllers", "hovr"], "unknown controller 'hovr' (did you mean 'hover'?)"),
        (["conglomerate", "--kinds", "wnd"], "did you mean 'wind'"),
        (["conglomerate", "--levels", "one"], "--levels needs comma-separated numbers"),
        (["nowhere"], "unknown scenario 'nowhere'"),
    ],
)
def test_command_turns_user_errors_into_one_line_and_status_2(argv, message, capsys):
    assert main(["robustness", *argv]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and message in err


@pytest.mark.slow
def test_command_exits_3_when_a_target_is_missed_and_0_when_met(tmp_path, capsys):
    missed = main(["robustness", "conglomerate", "--controllers", "hover", "--kinds", "mass+20", "--duration", "5",
                   "--quiet", "--out", str(tmp_path / "a")])  # fmt: skip
    met = main(["robustness", "conglomerate", "--controllers", "hover", "--kinds", "noise", "--duration", "2",
                "--quiet", "--out", str(tmp_path / "b")])  # fmt: skip
    assert (missed, met) == (3, 0)
    for name in ("robustness.json", "robustness.md", "robustness.png"):
        assert (tmp_path / "a" / name).stat().st_size > 0
    assert json.loads((tmp_path / "a" / "robustness.json").read_text())["targets_met"] is False


def test_wind_figure_draws_the_logged_wind_and_drag():
    windy = load_scenario("conglomerate", rb.case_overrides("wind"))
    data = run(windy, make_controller("hover"), duration_s=1.0)
    fig = wind_figure(data)
    top, bottom = fig.axes
    for ax, name in ((top, "dist_wind_m_s"), (bottom, "dist_wind_force_n")):
        assert len(ax.lines) == 3
        for line, logged in zip(ax.lines, data.extras[name].T, strict=True):
            np.testing.assert_array_equal(line.get_ydata(), logged)  # the final row is NaN in both
    calm = run(load_scenario("conglomerate"), make_controller("hover"), duration_s=0.5)
    with pytest.raises(ValueError, match="no logged wind"):
        wind_figure(calm)


def test_run_figures_draw_the_wind_when_the_log_has_it():
    """`recon figures RUN` (sandbox.plots.run.run_figures): a "wind" figure with the logged wind
    for a windy run, none for a calm one."""
    import matplotlib.pyplot as plt

    from sandbox.plots.run import run_figures

    windy = run(load_scenario("wall", rb.case_overrides("wind")), make_controller("hover"), duration_s=0.5)
    figs = run_figures(windy)
    np.testing.assert_array_equal(figs["wind"].axes[0].lines[0].get_ydata(), windy.extras["dist_wind_m_s"][:, 0])
    plt.close("all")
    calm = run(load_scenario("wall"), make_controller("hover"), duration_s=0.5)
    assert "wind" not in run_figures(calm)
    plt.close("all")


def test_robustness_set_takes_recon_runs_controller_section_spelling_too(tmp_path, capsys):
    """`--set NAME.key=value` and recon run's `--set controller.NAME.key=value` are one setting."""
    out = []
    for i, key in enumerate(
        ("comp-baseline.compensation.latency_steps", "controller.comp-baseline.compensation.latency_steps")
    ):
        argv = ["robustness", "wall", "--controllers", "comp-baseline", "--kinds", "delay", "--duration", "0.2"]
        main([*argv, "--set", f"{key}=1", "--quiet", "--out", str(tmp_path / str(i))])
        out.append(json.loads((tmp_path / str(i) / "robustness.json").read_text())["controller_settings"])
    assert out[0] == out[1] == {"comp-baseline": {"compensation": {"latency_steps": 1}}}


def _warning_cell(job):
    import warnings

    warnings.warn(f"job {job} warns", RuntimeWarning, stacklevel=1)
    warnings.warn(f"job {job} warns", RuntimeWarning, stacklevel=1)
    return job * 2


def test_map_runs_warns_a_workers_warnings_in_the_caller_once_per_run():
    """With jobs > 1 the runs fly in spawned processes, whose warnings would go to their own
    stderr and skip the CLI's printer: map_runs warns them again here, each text once per run."""
    import warnings

    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        assert rb.map_runs(_warning_cell, [1, 2], n_jobs=2) == [2, 4]
    assert [(w.category, str(w.message)) for w in caught] == [
        (RuntimeWarning, "job 1 warns"),
        (RuntimeWarning, "job 2 warns"),
    ]


def test_a_cell_records_the_identified_delays_switches():
    """The default controller identifies the matrix's one period of delay at the first period, and
    the cell (and its JSON) says so; a controller told nothing has no record."""
    from sandbox.robustness import Job, fly_case, from_json, robustness, to_json

    cell = fly_case(Job("conglomerate", "comp-safe-nmpc", "delay", 1.0, 0.5, 0, "{}"))
    assert cell.error is None and cell.latency_switches == [[1, 0, 1]]
    result = robustness(["conglomerate"], ["safe-nmpc"], ["delay"], duration_s=0.2)
    assert all(c.latency_switches is None for c in result.cells)
    assert from_json(to_json(result)).cells[0].latency_switches is None


# --- beyond the matrix: the extra kinds and the envelope ---------------------------------------


def test_the_extra_kinds_are_the_model_errors_they_name():
    assert rb.case_overrides("inertia+50") == {"disturbances.mismatch.inertia_scale": 1.5}
    assert rb.case_overrides("inertia-30") == {"disturbances.mismatch.inertia_scale": pytest.approx(0.7)}
    assert rb.case_overrides("rotor-lag", 2.0) == {"disturbances.actuators.rotor_lag_s": pytest.approx(0.04)}
    for kind in rb.EXTRA_KINDS:
        assert kind not in rb.KINDS  # the issue's matrix (the command's default) is unchanged
        assert load_scenario("conglomerate", rb.case_overrides(kind)).disturbances.active


@pytest.mark.parametrize(
    ("kind", "level"), [("mass-20", 5.0), ("mass-20", 7.5), ("inertia-30", 10 / 3), ("inertia-30", 4.0)]
)
def test_a_level_that_leaves_no_mass_or_inertia_is_refused_before_flying(kind, level):
    with pytest.raises(ValueError, match=rf"{kind} at level {level:g} leaves .* not positive; choose a level below"):
        rb.case_overrides(kind, level)
    assert main(["robustness", "conglomerate", "--kinds", kind, "--levels", f"1,{level}"]) == 2


def _grid(kind: str, oks: dict[float, bool]) -> list[rb.Cell]:
    ref = _cell(kind=rb.REFERENCE)
    cells = [ref]
    for level, ok in oks.items():
        cell = _cell(kind=kind, level=level, **({} if ok else {"bounds_broken": [f"vz at level {level}"]}))
        rb.judge(cell, ref)
        cells.append(cell)
    return cells


def test_the_envelope_is_the_last_level_before_the_first_failure():
    cells = _grid("wind", {2.0: True, 0.5: True, 1.0: True, 3.0: False, 1.5: False, 4.0: True})
    cells += _grid("noise", {0.5: True, 1.0: True})[1:] + _grid("delay", {0.5: False, 1.0: False})[1:]
    by_kind = {
        e.kind: e for e in rb.envelope(rb.Result(cells, ["wind", "noise", "delay"], [0.5, 1, 1.5, 2, 3, 4], 5.0, 0))
    }
    wind = by_kind["wind"]
    assert (wind.holds_to, wind.first_failure) == (1.0, 1.5)  # 2.0 holds, but above a failure: not folded in
    assert wind.reason == "bound: vz at level 1.5" and wind.holds_again == (2.0, 4.0)
    assert (by_kind["noise"].holds_to, by_kind["noise"].first_failure, by_kind["noise"].holds_again) == (1.0, None, ())
    assert (by_kind["delay"].holds_to, by_kind["delay"].first_failure) == (None, 0.5)  # no flown level holds
    row = next(line for line in rb.envelope_lines(rb.Result(cells, ["delay"], [0.5, 1], 5.0, 0)) if "| delay |" in line)
    assert "| delay | - | no flown level holds | 0.5 |" in row


def test_the_envelope_table_and_figure_say_where_each_kind_stops_holding():
    cells = _grid("inertia-30", {0.5: True, 1.0: True, 1.5: False})
    result = rb.Result(cells, ["inertia-30"], [0.5, 1.0, 1.5], 5.0, 0)
    row = rb.envelope_lines(result)[2]
    assert row == "| s | c | inertia-30 | 1 | inertia_scale 0.7 | 1.5 | bound: vz at level 1.5 |"
    fig = envelope_figure(result)
    ax = fig.axes[0]
    assert [t.get_text() for t in ax.texts] == ["bounds"]  # only the failed cell is labelled
    outlined = [p for p in ax.patches if not p.get_fill() and p.get_edgecolor()[:3] == (0.0, 0.0, 0.0)]
    assert [p.get_x() + 0.5 for p in outlined] == [1.0]  # column 1: level 1.0, the last that holds


@pytest.mark.slow
def test_the_default_holds_the_model_errors_of_its_documented_envelope():
    """docs/robustness.md, "The envelope": on conglomerate the default controller holds inertia x 0.7
    and x 2.0 and a 20 ms rotor lag (the levels below its first failures there), 20 s each."""
    result = rb.robustness(["conglomerate"], ["comp-safe-nmpc"], ["inertia-30", "rotor-lag"], [1.0], 20.0)
    wide = rb.robustness(["conglomerate"], ["comp-safe-nmpc"], ["inertia+50"], [2.0], 20.0)
    for cell in result.cells + wide.cells:
        assert cell.ok, (cell.case, cell.reasons)
        if cell.kind != rb.REFERENCE:
            assert cell.J_ratio != 1.0  # the model error was flown: the heat differs from the undisturbed run


def test_a_runs_warnings_name_the_cell_they_came_from(monkeypatch):
    """In a matrix of many runs a bare "overflow encountered in multiply" does not say which run
    tumbled: fly_case tells each warning once, prefixed with its scenario, controller and case,
    also when the run then raises (the cell fails with the error)."""
    import warnings

    import sandbox.loop

    def tumbling(*args, **kwargs):
        for _ in range(3):
            warnings.warn("overflow encountered in multiply", RuntimeWarning, stacklevel=1)
        raise FloatingPointError("the state diverged")

    monkeypatch.setattr(sandbox.loop, "run", tumbling)
    with pytest.warns(RuntimeWarning) as told:
        cell = rb.fly_case(rb.Job("conglomerate", "hover", "inertia-30", 2.0, 1.0))
    assert [str(w.message) for w in told] == ["conglomerate hover inertia-30@2: overflow encountered in multiply"]
    assert cell.error == "FloatingPointError: the state diverged" and cell.verdict == "FAILED (error)"
