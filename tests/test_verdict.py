"""The run verdict (sandbox/verdict.py): every failure reason on synthetic logs whose answer is
known, a clean log that passes, the thresholds at their edges, and real closed loops that crash."""

import json

import numpy as np
import pytest

from sandbox.cli import EXIT_RUN_FAILED, main
from sandbox.control.lqr import HoldPosition
from sandbox.log import RunRecorder, load_run
from sandbox.loop import run, scenario_meta, start_state
from sandbox.model.layout import S, U
from sandbox.params import override
from sandbox.scenario import load_scenario
from sandbox.verdict import Verdict, cascade_steps, first_breach_s, no_patrol_reason, verdict

N_STEPS = 200  # 10 s at 50 ms


def synthetic(scenario="arena", n=N_STEPS, edit=None, params_changes=None, controller="synthetic"):
    """A hover log of n steps at the scenario's start (plus the final row), recorded with
    RunRecorder; edit(k, row) may change a row's fields before it is recorded."""
    sc = load_scenario(scenario)
    params = override(sc.params, params_changes) if params_changes else sc.params
    dt = params.sim.control_period_s
    meta = {"scenario": scenario_meta(sc), "params": params.to_dict(), "controller": controller, "duration_s": n * dt}
    rec = RunRecorder(len(sc.pois), len(params.sensors.angles_rad), meta)
    u_hover = np.array([params.drone.hover_thrust_n, 0.0, 0.0, 0.0])
    for k in range(n + 1):
        last = k == n
        row = {
            "state": start_state(sc).copy(),
            "u": np.full(4, np.nan) if last else u_hover.copy(),
            "heat": np.full(len(sc.pois), 0.3),
            "d": np.full(len(params.sensors.angles_rad), 5.0),
            "contact": False,
            "fallback": False,
        }
        if edit is not None:
            edit(k, row)
        rec.record(
            k * dt,
            row["state"],
            row["u"],
            row["u"],
            False,
            row["heat"],
            row["d"],
            row["contact"],
            0.0 if not last else np.nan,
            row["fallback"],
            shield_mode=row.get("shield", -1),
            shield_time_s=row.get("shield_time_s", np.nan),
        )
    return rec.finish()


def test_a_clean_hover_log_is_ok():
    v = verdict(synthetic())
    assert v.ok and v.reasons == [] and v.codes == [] and v.first_failure_s is None
    assert v.line() == "VERDICT: OK" and v.label == "OK"


def test_contact_steps_are_counted_with_the_first_time():
    def edit(k, row):
        row["contact"] = 40 <= k < 52

    v = verdict(synthetic(edit=edit))
    assert not v.ok and v.codes == ["contact"]
    assert v.reasons == ["contact in 12 of 200 steps (first at 2 s)"]
    assert v.first_failure_s == pytest.approx(2.0)
    assert v.line() == "VERDICT: FAILED: contact in 12 of 200 steps (first at 2 s)"
    assert v.label == "FAILED (contact)"


@pytest.mark.parametrize("phi, fails", [(0.53, False), (0.54, True)])
def test_tilt_bound_with_its_one_percent_tolerance(phi, fails):
    """arena: tilt bound pi/6 = 0.5236 rad, tolerance 1% of the range 2 pi/6: 0.0105 rad, so the
    edge is at 0.5341 rad."""

    def edit(k, row):
        if k >= 100:
            row["state"][S.PHI] = phi

    v = verdict(synthetic(edit=edit))
    assert v.ok is not fails
    if fails:
        assert v.reasons == ["phi 0.54 rad > 0.524 rad bound (first at 5 s)"]


def test_left_the_map_names_the_axis_and_the_worst_excursion():
    def edit(k, row):
        if k >= 150:
            row["state"][S.X] = -0.1 - 0.06 * (k - 150)  # out to x = -3.1 m on the final row

    v = verdict(synthetic(edit=edit))
    assert v.codes[0] == "left-map"
    assert v.reasons[0] == "left the map at 7.5 s (x = -3.1 m at worst; map 3 x 5 m)"
    assert "x -3.1 m < 0 m bound (first at 7.5 s)" in v.reasons  # the map is also bounds.x_m


def test_below_the_floor():
    def edit(k, row):
        if k >= 120:
            row["state"][S.Z] = -0.3

    v = verdict(synthetic(edit=edit))
    assert v.codes[:1] == ["below-floor"] and v.reasons[0] == "below the floor at 6 s (z = -0.3 m at worst)"
    assert "z -0.3 m < 1.5 m bound (first at 6 s)" in v.reasons


@pytest.mark.parametrize(
    "horizon_s, run_steps, fails",
    [
        (1.5, 29, False),  # a blip: one step short of the 1.5 s plan (30 steps of 50 ms)
        (1.5, 30, True),  # the plan is spent: a cascade
        (1.0, 20, True),  # the threshold follows mpc.horizon_s, not a constant
        (1.0, 19, False),
    ],
)
def test_fallback_cascade_threshold_is_the_prediction_horizon(horizon_s, run_steps, fails):
    changes = {"mpc.horizon_s": horizon_s, "mpc.steps": round(horizon_s / 0.05)}

    def edit(k, row):
        row["fallback"] = 60 <= k < 60 + run_steps or 120 <= k < 120 + run_steps // 2

    log = synthetic(edit=edit, params_changes=changes)
    assert cascade_steps(log) == round(horizon_s / 0.05)
    v = verdict(log)
    assert v.ok is not fails
    if fails:
        assert v.codes == ["fallback-cascade"]
        assert v.reasons == [f"fallback cascade: {run_steps} consecutive fallbacks from 3 s"]


def test_several_cascades_are_summed_up():
    def edit(k, row):
        row["fallback"] = 20 <= k < 60 or 100 <= k < 135

    v = verdict(synthetic(edit=edit))
    assert v.reasons == [
        "fallback cascade: 40 consecutive fallbacks from 1 s (2 cascades, 75 fallbacks of the planner in all)"
    ]


def test_non_finite_state_stops_the_checks_at_that_row():
    def edit(k, row):
        if k >= 180:
            row["state"][:] = np.nan

    v = verdict(synthetic(edit=edit))
    assert v.codes == ["non-finite"] and v.reasons == ["non-finite state at 9 s (row 180)"]


def test_first_breach_of_an_input_bound_is_exact():
    """An input bound broken by the command held from row 77 is dated t_77 (the table leaves each
    log's final row out, the bisection must not)."""

    def edit(k, row):
        if k in (77, 150):
            row["u"][U.TAU_PHI] = 1.5  # bound 1.2 N m

    log = synthetic(edit=edit)
    assert first_breach_s(log, "tau_phi [N m]") == pytest.approx(77 * 0.05)
    assert np.isnan(first_breach_s(log, "phi [rad]"))
    assert verdict(log).reasons == ["tau_phi 1.5 N m > 1.2 N m bound (first at 3.85 s)"]


def test_verdict_round_trips_through_meta_json(tmp_path):
    from sandbox.log import save_run
    from sandbox.verdict import attach_verdict

    def edit(k, row):
        row["contact"] = k == 10

    log = synthetic(edit=edit)
    v = attach_verdict(log)
    save_run(log, tmp_path)
    back = Verdict.from_dict(json.loads((tmp_path / "meta.json").read_text())["verdict"])
    assert back == v and back.label == "FAILED (contact)"


def test_no_patrol_from_the_log_and_never_for_hover():
    log = synthetic(n=200)  # 10 s at the start; arena's POIs lie more than 1 m from it
    assert no_patrol_reason(log).startswith("no patrol: the drone stayed within 0.00 m of its start for 10 s")
    assert no_patrol_reason(synthetic(n=200, controller=HoldPosition.name)) is None
    assert no_patrol_reason(log, HoldPosition()) is None
    assert no_patrol_reason(synthetic(n=60)) is None  # 3 s: too short to tell

    def moving(k, row):
        row["state"][S.X] += 0.01 * k  # 2 m in 10 s

    assert no_patrol_reason(synthetic(edit=moving)) is None


# --- real closed loops -------------------------------------------------------------------------


def test_hover_started_upside_down_crashes_and_fails():
    """Hover LQR started at roll 2.6 rad on conglomerate: it falls onto the floor."""
    sc = load_scenario("conglomerate")
    x0 = start_state(sc)
    x0[S.PHI] = 2.6
    log = run(sc, HoldPosition(), 8.0, initial_state=x0)
    v = verdict(log)
    assert not v.ok and v.codes[0] == "contact" and "bounds" in v.codes
    hits = np.flatnonzero(log.contact)
    assert v.reasons[0] == f"contact in {hits.size} of 160 steps (first at {log.t_s[hits[0]]:g} s)"
    assert hits.size > 100 and log.state[:, S.Z].min() < 0.1  # it lies on the floor
    assert any(r.startswith("phi 3.14 rad > 0.524 rad") and r.endswith("(first at 0 s)") for r in v.reasons)
    assert any(r.startswith("z ") and "< 1.5 m bound" in r for r in v.reasons)


def test_recon_run_into_the_wall_reports_failed_and_exits_3(tmp_path, capsys):
    """`wall` with the baseline tour (POIs in file order): it flies from P3 to P4, behind the wall."""
    out = tmp_path / "run"
    rc = main(
        ["run", "wall", "--controller", "baseline", "--duration", "25", "--no-figures", "--quiet", "--out", str(out)]
    )
    assert rc == EXIT_RUN_FAILED == 3
    printed = capsys.readouterr().out.splitlines()
    [line] = [s for s in printed if s.startswith("VERDICT:")]
    log = load_run(out)
    hits = np.flatnonzero(log.contact)
    assert hits.size > 0
    assert line.startswith(f"VERDICT: FAILED: contact in {hits.size} of 500 steps (first at {log.t_s[hits[0]]:g} s)")
    meta = json.loads((out / "meta.json").read_text())
    assert meta["verdict"]["ok"] is False and meta["verdict"]["codes"][0] == "contact"
    assert "d [m]" not in line and "d 0." in line  # the ray bound, named and measured
    assert printed.index(line) < printed.index(next(s for s in printed if s.startswith("log:")))


def test_recon_run_says_no_patrol_for_tsp_with_no_reachable_poi(tmp_path, capsys):
    """wall.toml with only the two POIs behind the wall: accepted with a warning for each, tsp
    reaches none and holds the start. The summary says it did not patrol; the run itself is safe
    (hovering), so the verdict is OK and the exit status 0."""
    from sandbox.scenario import WORLDS_DIR

    head, *blocks = (WORLDS_DIR / "wall.toml").read_text().split("[[pois]]")
    kept = [b for b in blocks if "behind the wall" in b]
    assert len(kept) == 2
    text = head + "".join("[[pois]]" + b for b in kept)
    for urdf in ("wall.urdf", "floor_10x10.urdf"):
        text = text.replace(f'"{urdf}"', f'"{WORLDS_DIR / urdf}"')
    world = tmp_path / "behind_only.toml"
    world.write_text(text)
    out = tmp_path / "run"
    assert (
        main(
            ["run", str(world), "--controller", "tsp", "--duration", "6", "--no-figures", "--quiet", "--out", str(out)]
        )
        == 0
    )
    captured = capsys.readouterr()
    assert captured.err.count("recon: warning: ") == 2 and "cannot be reached" in captured.err
    printed = captured.out.splitlines()
    i = printed.index("VERDICT: OK")
    assert printed[i - 1] == "NO PATROL: no POI is reachable from the start; it held the start"
    meta = json.loads((out / "meta.json").read_text())
    assert meta["no_patrol"] == "no patrol: no POI is reachable from the start; it held the start"
    assert meta["verdict"]["ok"]


def test_the_path_figure_of_a_failed_run_says_so():
    import matplotlib

    matplotlib.use("Agg")
    from sandbox.plots.run import path_figure
    from sandbox.verdict import attach_verdict

    def edit(k, row):
        row["contact"] = k >= 90
        row["state"][S.X] += 0.002 * k  # 0.4 m in 10 s, inside the 3 m wide arena

    log = synthetic(edit=edit)
    assert [t.get_text() for t in path_figure(log).axes[0].texts if "FAILED" in t.get_text()] == []  # none recorded
    attach_verdict(log)
    ax = path_figure(log).axes[0]
    assert "FAILED (contact), from 4.5 s" in [t.get_text() for t in ax.texts]
    [marker] = [line for line in ax.lines if line.get_label() == "first failure"]
    assert marker.get_xdata()[0] == pytest.approx(log.state[90, S.X])


def test_a_verdict_needs_one_code_per_reason():
    with pytest.raises(ValueError, match=r"^Verdict: one code per reason, got 2 reason\(s\) and 1 code\(s\)$"):
        Verdict(False, ["contact in 3 of 10 steps", "left the map"], ["contact"])


# --- the safety layer's steps: visible, and a recovery is not a cascade ---------------------------
def shielded(recovery=range(0), filtered=range(0), fallback=range(0), n=N_STEPS):
    """A hover log behind the layer: rows in `recovery` under the recovery (reported as fallback,
    as the layer does), rows in `filtered` filtered, the rest passed; `fallback` adds inner
    fallbacks; the layer's own time 0.1 ms per step, 2 ms on filtered and recovery steps."""

    def edit(k, row):
        if k == n:
            return
        row["shield"] = 2 if k in recovery else 1 if k in filtered else 0
        row["shield_time_s"] = 2e-3 if row["shield"] else 1e-4
        row["fallback"] = k in recovery or k in fallback

    return synthetic(n=n, edit=edit)


def test_recovery_steps_are_counted_and_shown_but_are_not_a_failure():
    log = shielded(recovery=range(20, 52), filtered=range(100, 104))  # 32 steps: over the cascade's 30
    assert cascade_steps(log) == 30
    v = verdict(log)
    assert v.ok and v.codes == []
    assert v.shield == {
        "inner": 200 - 32 - 4,
        "filter": 4,
        "recovery": 32,
        "recoveries": 1,
        "layer_time_s": {"median": pytest.approx(1e-4), "p95": pytest.approx(2e-3)},
    }
    assert v.line() == "VERDICT: OK (safety layer: 4 filter steps, 32 recovery steps in 1 recovery)"
    back = Verdict.from_dict(json.loads(json.dumps(v.as_dict())))
    assert back == v and back.line() == v.line()


def test_inner_fallbacks_beside_a_recovery_still_make_a_cascade():
    # 3 inner fallbacks, 10 recovery steps, then 30 inner fallbacks: 33 of the planner's own steps
    # in a row without a plan (the recovery's steps neither counted nor ending the run)
    v = verdict(shielded(recovery=range(53, 63), fallback=[*range(50, 53), *range(63, 93)]))
    assert not v.ok and v.codes == ["fallback-cascade"]
    assert v.reasons[0] == (
        "fallback cascade: 33 consecutive fallbacks from 2.5 s (the planner's own steps; 1 recovery of the "
        "layer between them)"
    )
    assert v.line().endswith("(safety layer: 0 filter steps, 10 recovery steps in 1 recovery)")
    assert verdict(shielded(recovery=range(53, 63), fallback=[*range(50, 53), *range(63, 89)])).ok  # 29: a blip
    # one planner step that solves between them ends the run: 3 + 1 solved + 28 is no cascade
    assert verdict(shielded(recovery=range(53, 63), fallback=[*range(50, 53), *range(64, 92)])).ok


def test_a_planner_that_fails_between_every_recovery_is_a_cascade():
    """The layer recovers, hands back, the planner fails at once and the layer recovers again, 12
    times over: no recovery is held 10 s and no run of the planner's fallbacks is 30 steps long
    between two recoveries, yet the planner never flies a plan (48 of its steps in a row). Read as
    OK before; a cascade now (found by random per-POI gains on `wall`, docs/safety.md)."""
    recovery, fallback = [], []
    for cycle in range(12):
        k = 10 + 14 * cycle
        fallback += range(k, k + 4)  # the planner's own four steps, each a fallback
        recovery += range(k + 4, k + 14)  # then ten of the layer's
    v = verdict(shielded(recovery=recovery, fallback=fallback))
    assert v.codes == ["fallback-cascade"] and v.shield["recoveries"] == 12
    assert v.reasons[0].startswith(
        "fallback cascade: 48 consecutive fallbacks from 0.5 s (the planner's own steps; 11 recoveries"
    )
    # the same layer activity with a solved planner step in each gap is a patrol the layer keeps safe
    solved = [k for k in fallback if (k - 10) % 14 != 3]
    assert verdict(shielded(recovery=recovery, fallback=solved)).ok


@pytest.mark.parametrize("steps, fails", [(199, False), (200, True)])
def test_a_recovery_held_for_10_s_fails(steps, fails):
    """RECOVERY_HELD_S = 10 s is 200 steps at 50 ms: 199 steps under the recovery pass, 200 fail."""
    v = verdict(shielded(recovery=range(10, 10 + steps), n=220))
    assert v.ok is not fails and v.shield["recovery"] == steps and v.shield["recoveries"] == 1
    if fails:
        assert v.codes == ["recovery-held"]
        assert v.reasons == ["the safety layer's recovery held the drone 10 s from 0.5 s without handing back"]
        assert v.first_failure_s == pytest.approx(0.5)


def test_a_log_without_the_layer_has_no_shield_note():
    v = verdict(synthetic())
    assert v.shield is None and "shield" not in v.as_dict() and v.line() == "VERDICT: OK"


# ------------------------------------------------------------------------------------------------
# A start outside the bounds (issue 10's extreme starts): its own category, judged from re-entry
# ------------------------------------------------------------------------------------------------
def levelling(k, row, rate_peak=1.5, rate_at=None, recovery_rows=30):
    """Roll 0.6 rad at row 0 levelled linearly to 0 over rows 0..8 (0.075 rad per step: 1.5 rad/s),
    then hovering; the layer's recovery on rows 0..recovery_rows-1. rate_at: (row, rad/s) sets
    phi_dot on that row."""
    if k <= 8:
        row["state"][S.PHI] = 0.6 - 0.075 * k
        row["state"][S.PHI_DOT] = -rate_peak if 0 < k < 8 else 0.0
    if rate_at is not None and k == rate_at[0]:
        row["state"][S.PHI_DOT] = rate_at[1]
    row["shield"] = 2 if k < recovery_rows else 0
    row["shield_time_s"] = 1e-4


def test_a_start_outside_the_bounds_that_is_recovered_is_ok_and_says_so():
    """arena: tilt bound 0.5236 rad + 0.0105 tolerance: row 0 (0.6) and row 1 (0.525 < 0.5341:
    inside) -> back inside at 0.05 s; the layer hands back at row 30 (1.5 s)."""
    v = verdict(synthetic(edit=levelling))
    assert v.ok and v.codes == []
    assert v.start == {
        "broken": ["phi 0.6 rad > 0.524 rad"],
        "inside_s": pytest.approx(0.05),
        "on_the_way": [],
        "handback_s": pytest.approx(1.5),
    }
    assert v.line() == (
        "VERDICT: OK (start outside bounds: phi 0.6 rad > 0.524 rad; inside every bound from 0.05 s, "
        "safety layer handed back at 1.5 s; safety layer: 0 filter steps, 30 recovery steps in 1 recovery)"
    )
    assert Verdict.from_dict(json.loads(json.dumps(v.as_dict()))) == v  # meta.json keeps it


def test_a_bound_broken_after_the_state_was_back_inside_still_fails():
    # phi_dot 2.5 rad/s > 2 (+0.04) at row 20 (1 s), after the state was inside at row 1
    v = verdict(synthetic(edit=lambda k, row: levelling(k, row, rate_at=(20, 2.5))))
    assert not v.ok and v.codes == ["bounds"]
    assert v.reasons == ["phi_dot 2.5 rad/s > 2 rad/s bound (first at 1 s)"]
    assert v.start["broken"] == ["phi 0.6 rad > 0.524 rad"]  # still reported as the start's
    # ... and the same breach on a log that started inside fails the same way
    w = verdict(synthetic(edit=lambda k, row: row["state"].__setitem__(S.PHI_DOT, 2.5 if k == 20 else 0.0)))
    assert w.reasons == v.reasons and w.start is None


def test_what_is_broken_on_the_way_back_is_listed_not_hidden():
    """A levelling too slow to be inside at row 1: phi 0.6 - 0.01 k is inside (<= 0.5341) from row
    7; a phi_dot of 3 rad/s at row 3, while phi is still outside, is listed on the way."""

    def edit(k, row):
        if k <= 60:
            row["state"][S.PHI] = max(0.6 - 0.01 * k, 0.0)
            row["state"][S.PHI_DOT] = 3.0 if k == 3 else -0.2 * (0 < k < 60)
        row["shield"] = 2 if k < 30 else 0

    v = verdict(synthetic(edit=edit))
    assert v.ok
    assert v.start["inside_s"] == pytest.approx(0.35) and v.start["on_the_way"] == ["phi_dot 3 rad/s > 2 rad/s"]
    assert "(on the way: phi_dot 3 rad/s > 2 rad/s)" in v.line()


def test_a_start_that_never_gets_back_inside_fails_on_the_whole_log():
    v = verdict(synthetic(edit=lambda k, row: row["state"].__setitem__(S.PHI, 0.6)))
    assert not v.ok and v.codes == ["bounds"] and v.reasons == ["phi 0.6 rad > 0.524 rad bound (first at 0 s)"]
    assert v.start["inside_s"] is None and "never back inside every bound" in v.line()


def test_the_inputs_bounds_are_judged_on_every_row_even_before_re_entry():
    def edit(k, row):
        row["state"][S.VX] = 2.0 if k < 10 else 0.0  # 2 m/s > 0.6 m/s (arena) at the start, inside from row 10
        if k == 3:
            row["u"][U.TAU_PHI] = 3.0  # arena: torque bound 1.2 N m

    v = verdict(synthetic(edit=edit))
    assert not v.ok and v.reasons == ["tau_phi 3 N m > 1.2 N m bound (first at 0.15 s)"]
    assert v.start["broken"] == ["vx 2 m/s > 0.6 m/s"] and v.start["inside_s"] == pytest.approx(0.5)
