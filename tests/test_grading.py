"""Export and grading: regions, the student version, the loader, and every grader.

Each grader must pass on the lesson's solution, fail on the exported stub, and fail on plausible
wrong answers. The wrong answers are generated here: a small edit (a sign, a transposition, a
missing term) applied to the solution's text inside its region, written to a copy of the lesson
in tmp_path.
"""

import ast
import json
import textwrap
from pathlib import Path

import pytest

from sandbox.cli import main
from sandbox.grading.export import LESSONS_DIR, ExportError, export_lessons, lesson_files
from sandbox.grading.grader import GRADER_MODULES, Exercise, exercises_for, grade_exercise, grade_file
from sandbox.grading.loader import LessonLoadError, load_lesson
from sandbox.grading.probes import Probe, close
from sandbox.grading.regions import RegionError, find_regions, student_version

LESSONS = {p.stem: p for p in lesson_files()}


def mutate(lesson: str, exercise: str, edits: list[tuple[str, str]], tmp_path: Path) -> Path:
    """A copy of the lesson whose `exercise` region has each (old, new) edit applied once."""
    text = LESSONS[lesson].read_text()
    region = next(r for r in find_regions(text) if r.name == exercise)
    lines = text.splitlines()
    body = "\n".join(region.body(lines))
    for old, new in edits:
        assert old in body, f"mutation {old!r} not found in {lesson}:{exercise}; update the test"
        body = body.replace(old, new, 1)
    out = lines[: region.begin + 1] + body.splitlines() + lines[region.end :]
    path = tmp_path / LESSONS[lesson].name
    path.write_text("\n".join(out) + "\n")
    return path


def replace_body(lesson: str, exercise: str, code: str, tmp_path: Path) -> Path:
    text = LESSONS[lesson].read_text()
    region = next(r for r in find_regions(text) if r.name == exercise)
    lines = text.splitlines()
    new = [region.indent + line if line else line for line in textwrap.dedent(code).strip("\n").splitlines()]
    path = tmp_path / LESSONS[lesson].name
    path.write_text("\n".join(lines[: region.begin + 1] + new + lines[region.end :]) + "\n")
    return path


def result_of(path: Path, exercise: str):
    """In-process grading: the judge is the same as in isolation (the isolated path is covered by
    test_grader_passes_the_solution_and_fails_the_stub and tests/test_grading_isolation.py)."""
    report = grade_file(path, only=[exercise], isolate=False)
    (result,) = report.results
    return result


# -- regions and the student version ---------------------------------------------------------
def test_every_lesson_has_regions_and_a_grader_for_each():
    assert sorted(LESSONS) == sorted(GRADER_MODULES)
    for stem, path in LESSONS.items():
        regions = {r.name for r in find_regions(path.read_text())}
        graded = {e.name for e in exercises_for(stem)}
        assert regions and regions == graded, (stem, regions, graded)


def test_student_version_stubs_each_region_and_keeps_the_instructions():
    for path in LESSONS.values():
        text = path.read_text()
        student = student_version(text)
        ast.parse(student)  # still valid Python
        assert student_version(student) == student  # idempotent: re-exporting changes nothing
        for region in find_regions(text):
            assert f"NotImplementedError(\"exercise '{region.name}'" in student
        # the solutions are gone: each region holds the one stub line, markers kept
        student_lines = student.splitlines()
        for region in find_regions(student):
            (line,) = region.body(student_lines)
            assert line.strip().startswith("raise NotImplementedError")
        # the instructions (docstrings, markdown) survive; outside the regions nothing changed
        for node in ast.parse(text).body:
            if isinstance(node, ast.FunctionDef) and ast.get_docstring(node):
                assert ast.get_docstring(node) in [
                    ast.get_docstring(n) for n in ast.parse(student).body if isinstance(n, ast.FunctionDef)
                ]
        assert text.count("# %% [markdown]") == student.count("# %% [markdown]")
        n_removed = sum(r.end - r.begin - 1 for r in find_regions(text))
        assert len(text.splitlines()) - len(student_lines) == n_removed - len(find_regions(text))


@pytest.mark.parametrize(
    "text, match",
    [
        ("# BEGIN EXERCISE a\nx = 1\n", "never closed"),
        ("# END EXERCISE\n", "without a matching"),
        ("# BEGIN EXERCISE a\n# BEGIN EXERCISE b\n# END EXERCISE\n", "inside exercise 'a'"),
        ("# BEGIN EXERCISE a\n# END EXERCISE\n# BEGIN EXERCISE a\n# END EXERCISE\n", "used twice"),
        ("#BEGIN EXERCISE a\n", "malformed exercise marker"),
    ],
)
def test_malformed_regions_are_reported_with_their_line(text, match):
    with pytest.raises(RegionError, match=match):
        find_regions(text, "lesson.py")


def test_export_writes_student_versions_and_protects_work(tmp_path):
    written = export_lessons(tmp_path / "student")
    names = sorted(p.path.name for p in written)
    assert names == sorted([*(p.name for p in LESSONS.values()), "README.md"])
    target = tmp_path / "student" / "01_plant.py"
    assert "raise NotImplementedError" in target.read_text()
    target.write_text(target.read_text() + "\n# my work\n")
    with pytest.raises(ExportError, match="--force"):
        export_lessons(tmp_path / "student")
    export_lessons(tmp_path / "student", force=True)
    assert "# my work" not in target.read_text()
    with pytest.raises(ExportError, match="lessons folder itself"):
        export_lessons(LESSONS_DIR)


# -- the loader ------------------------------------------------------------------------------
def test_loader_defines_functions_without_running_the_lesson(tmp_path):
    path = tmp_path / "01_plant.py"
    path.write_text(
        "import numpy as np\nLESSON_ID = '01_plant'\nraise SystemExit('the lesson ran')\n"
        "X = np.zeros(3)\nX[0] = 1.0\n\ndef f():\n    return np.ones(2)\n"
    )
    lesson = load_lesson(path)
    assert lesson.lesson_id == "01_plant" and lesson.function("f")().sum() == 2.0
    assert "X" not in lesson.namespace


def test_loader_reports_syntax_errors_with_the_line(tmp_path):
    path = tmp_path / "02_model.py"
    path.write_text("def f(:\n    pass\n")
    with pytest.raises(LessonLoadError, match=r"02_model.py:1: syntax error"):
        load_lesson(path)


def test_student_exceptions_fail_only_their_exercise(tmp_path):
    """In-process grading (trusted code): an exception fails the exercise with its line. Endless
    loops, exits and the rest of the hostile family: tests/test_grading_isolation.py."""
    path = tmp_path / "lesson.py"
    path.write_text("def fine():\n    return 1\n\ndef broken():\n    return 1 / 0\n")
    lesson = load_lesson(path)
    r = grade_exercise(Exercise("broken", lambda ctx: [Probe("runs", ctx.call() == 1)]), lesson)
    assert not r.passed and r.status == "error" and "ZeroDivisionError" in r.error and "line 5" in r.error
    r = grade_exercise(Exercise("fine", lambda ctx: [Probe("runs", ctx.call() == 1)]), lesson)
    assert r.passed and r.status == "pass"
    r = grade_exercise(Exercise("missing", lambda ctx: []), lesson)
    assert "not found" in r.error and r.status == "missing"


def test_close_probe_explains_the_worst_entry():
    p = close("probe", [[1.0, 2.0], [3.0, 4.5]], [[1.0, 2.0], [3.0, 4.0]], atol=1e-6)
    assert not p.passed and "index (1, 1)" in p.detail and "off by 0.5" in p.detail
    assert "transposed" in close("t", [[1.0, 2.0]], [[1.0], [2.0]]).detail


# -- every grader: solution passes, stub fails, wrong answers fail ------------------------------
FAST = ["01_plant", "02_model", "03_linear_mpc", "06_nmpc", "07_obstacles_nmpc", "08_arena"]
FAST.append("10_wind")  # lesson 10 (its own line: lesson 9 is added on another branch)


@pytest.mark.parametrize("lesson", FAST)
def test_grader_passes_the_solution_and_fails_the_stub(lesson, tmp_path):
    report = grade_file(LESSONS[lesson])
    assert report.score == report.max_score, report.text()
    stub = tmp_path / LESSONS[lesson].name
    stub.write_text(student_version(LESSONS[lesson].read_text()))
    report = grade_file(stub)
    assert report.score == 0 and all("NotImplementedError" in r.error for r in report.results), report.text()


@pytest.mark.slow
@pytest.mark.parametrize("lesson", ["04_obstacles", "05_heat_scp"])
def test_slow_graders_pass_the_solution_and_fail_the_stub(lesson, tmp_path):
    test_grader_passes_the_solution_and_fails_the_stub(lesson, tmp_path)


WRONG = [
    # lesson 1
    (
        "01_plant",
        "allocation_matrix",
        "transposed matrix",
        [
            (
                "return np.vstack([np.ones(4), y, -x, yaw_moment_per_thrust_m * spin])",
                "return np.vstack([np.ones(4), y, -x, yaw_moment_per_thrust_m * spin]).T",
            )
        ],
    ),
    ("01_plant", "allocation_matrix", "sign error in the pitch row", [("y, -x,", "y, x,")]),
    (
        "01_plant",
        "allocation_matrix",
        "spins swapped",
        [("spin = np.array([-1.0, 1.0, -1.0, 1.0])", "spin = np.array([1.0, -1.0, 1.0, -1.0])")],
    ),
    ("01_plant", "ray_hit_distance", "yaw ignored", [("np.cos(alpha_rad + psi_rad)", "np.cos(alpha_rad)")]),
    (
        "01_plant",
        "ray_hit_distance",
        "negative distances for rays pointing away",
        [("if abs(c) < 1e-12 or gap / c <= 0.0:", "if abs(c) < 1e-12:")],
    ),
    (
        "01_plant",
        "ray_hit_distance",
        "sine instead of cosine",
        [("np.cos(alpha_rad + psi_rad)", "np.sin(alpha_rad + psi_rad)")],
    ),
    # lesson 2
    ("02_model", "discretize_zoh", "missing Ts", [("scipy.linalg.expm(block * dt_s)", "scipy.linalg.expm(block)")]),
    ("02_model", "discretize_zoh", "transposed Ad", [("return E[:n, :n], E[:n, n:]", "return E[:n, :n].T, E[:n, n:]")]),
    (
        "02_model",
        "discretize_zoh",
        "forward Euler instead of ZOH",
        [("E = scipy.linalg.expm(block * dt_s)", "E = np.eye(n + m) + block * dt_s")],
    ),
    ("02_model", "controllability_matrix", "transposed A", [("Ad @ blocks[-1]", "Ad.T @ blocks[-1]")]),
    ("02_model", "controllability_matrix", "one block short", [("range(n - 1)", "range(n - 2)")]),
    ("02_model", "controllability_matrix", "blocks reversed", [("np.hstack(blocks)", "np.hstack(blocks[::-1])")]),
    # lesson 3
    ("03_linear_mpc", "dynamics_constraints", "transposed Ad", [("Ad @ X[:, :N]", "Ad.T @ X[:, :N]")]),
    ("03_linear_mpc", "dynamics_constraints", "gravity term c missing", [(" + np.outer(c, np.ones(N))", "")]),
    ("03_linear_mpc", "dynamics_constraints", "sign error on Bd", [("+ Bd @ U", "- Bd @ U")]),
    ("03_linear_mpc", "dynamics_constraints", "no initial condition", [("[X[:, 0] == x0,\n", "[\n")]),
    (
        "03_linear_mpc",
        "tracking_cost",
        "quad_form: not DPP, recompiled every solve",
        [("cp.sum_squares(L.T @ err[:, N])", "cp.quad_form(err[:, N], P)")],
    ),
    ("03_linear_mpc", "tracking_cost", "transposed Cholesky factor", [("L.T @ err[:, N]", "L @ err[:, N]")]),
    (
        "03_linear_mpc",
        "tracking_cost",
        "terminal cost missing",
        [("\n            + cp.sum_squares(L.T @ err[:, N]))", ")")],
    ),
    ("03_linear_mpc", "tracking_cost", "input not measured from u_ref", [("(U - np.outer(u_ref, np.ones(N)))", "U")]),
    # lesson 6
    ("06_nmpc", "rk4_step", "missing 1/6", [("x + dt / 6 * (", "x + dt * (")]),
    ("06_nmpc", "rk4_step", "third stage from k1", [("k3 = f(x + dt / 2 * k2, u)", "k3 = f(x + dt / 2 * k1, u)")]),
    ("06_nmpc", "rk4_step", "equal stage weights", [("k1 + 2 * k2 + 2 * k3 + k4", "k1 + k2 + k3 + k4")]),
    ("06_nmpc", "rk4_step", "last stage at half a step", [("k4 = f(x + dt * k3, u)", "k4 = f(x + dt / 2 * k3, u)")]),
    ("06_nmpc", "zeta_dot", "yaw ignored in (4)", [("iota[S.PSI], angles_rad", "0.0, angles_rad")]),
    (
        "06_nmpc",
        "zeta_dot",
        "d_dot and xi_dot stacked in the wrong order",
        [("ca.vertcat(f_iota(iota, u), d_dot, xi_dot)", "ca.vertcat(f_iota(iota, u), xi_dot, d_dot)")],
    ),
    (
        "06_nmpc",
        "zeta_dot",
        "heat from the velocity instead of the position",
        [("ca.vertcat(iota[S.X], iota[S.Y])", "ca.vertcat(iota[S.VX], iota[S.VY])")],
    ),
    # lesson 7
    (
        "07_obstacles_nmpc",
        "soft_slack",
        "no floor at zero (negative slack inside the box)",
        [("np.maximum(0.0, np.maximum(below, above))", "np.maximum(below, above)")],
    ),
    (
        "07_obstacles_nmpc",
        "soft_slack",
        "the upper bound ignored",
        [("np.maximum(0.0, np.maximum(below, above))", "np.maximum(0.0, below)")],
    ),
    (
        "07_obstacles_nmpc",
        "soft_slack",
        "sign error on the lower side",
        [("below = np.asarray(lower, dtype=float) - z", "below = z - np.asarray(lower, dtype=float)")],
    ),
    (
        "07_obstacles_nmpc",
        "soft_slack",
        "distance to the nearer bound (abs) instead of the violation",
        [("np.maximum(0.0, np.maximum(below, above))", "np.abs(np.maximum(below, above))")],
    ),
    # lesson 8
    (
        "08_arena",
        "l_max_auto",
        "nearest corner instead of the farthest",
        [
            ("np.maximum(xy[:, 0], lx - xy[:, 0])", "np.minimum(xy[:, 0], lx - xy[:, 0])"),
            ("np.maximum(xy[:, 1], ly - xy[:, 1])", "np.minimum(xy[:, 1], ly - xy[:, 1])"),
        ],
    ),
    ("08_arena", "l_max_auto", "squared distance", [("np.hypot(dx, dy)", "dx ** 2 + dy ** 2")]),
    ("08_arena", "l_max_auto", "map sides swapped", [("lx, ly = map_size_m", "ly, lx = map_size_m")]),
    (
        "08_arena",
        "visit_starts",
        "no hysteresis (re-armed at the visit radius)",
        [("elif not armed and d > rearm_m:", "elif not armed and d >= radius_m:")],
    ),
    ("08_arena", "visit_starts", "never re-armed", [("            armed = True", "            armed = False")]),
    (
        "08_arena",
        "visit_starts",
        "l <= r counted as a visit",
        [("if armed and d < radius_m:", "if armed and d <= radius_m:")],
    ),
    (
        "06_nmpc",
        "zeta_dot",
        "xi sliced from the distance states",
        [("xi = z[N_STATE + n_d:]", "xi = z[N_STATE:N_STATE + pois.n]")],
    ),
]

WRONG += [  # lesson 10 (its own block: lesson 9 is added on another branch)
    (
        "10_wind",
        "steady_tilt_rad",
        "vertical wind ignored",
        [("mass_kg * gravity_m_s2 - force[2]", "mass_kg * gravity_m_s2")],
    ),
    (
        "10_wind",
        "steady_tilt_rad",
        "small-angle tilt |F| / (m g)",
        [
            (
                "float(np.arctan2(np.hypot(force[0], force[1]), mass_kg * gravity_m_s2 - force[2]))",
                "float(np.hypot(force[0], force[1]) / (mass_kg * gravity_m_s2 - force[2]))",
            )
        ],
    ),
    (
        "10_wind",
        "steady_tilt_rad",
        "the x component only",
        [("np.hypot(force[0], force[1])", "abs(force[0])")],
    ),
    (
        "10_wind",
        "integral_update",
        "no anti-windup clamp",
        [(" * dt_s, -limit, limit)", " * dt_s, -np.inf, np.inf)")],
    ),
    (
        "10_wind",
        "integral_update",
        "dt forgotten",
        [("np.asarray(error_m, dtype=float) * dt_s", "np.asarray(error_m, dtype=float)")],
    ),
    (
        "10_wind",
        "integral_update",
        "clamped to [0, limit] (one-sided)",
        [(" * dt_s, -limit, limit)", " * dt_s, 0.0, limit)")],
    ),
]

SLOW_WRONG = [
    (
        "04_obstacles",
        "augment_with_distances",
        "sign error",
        [("= -np.cos(heading)", "= np.cos(heading)"), ("= -np.sin(heading)", "= np.sin(heading)")],
    ),
    ("04_obstacles", "augment_with_distances", "yaw ignored", [("+ psi_rad", "")]),
    (
        "04_obstacles",
        "augment_with_distances",
        "v_x and v_y columns swapped",
        [
            ("Az[n:, S.VX] = -np.cos(heading)", "Az[n:, S.VY] = -np.cos(heading)"),
            ("Az[n:, S.VY] = -np.sin(heading)", "Az[n:, S.VX] = -np.sin(heading)"),
        ],
    ),
    (
        "05_heat_scp",
        "heat_jacobians",
        "sigma's dependence on xi forgotten",
        [("J_xi = -G - (pois.k_dec + xi) * dG_dsig * dsig_dxi", "J_xi = -G")],
    ),
    (
        "05_heat_scp",
        "heat_jacobians",
        "sign error in e = p - p_i",
        [
            (
                "e = np.asarray(pos_xy_m, dtype=float)[None, :2] - pois.xy_m",
                "e = pois.xy_m - np.asarray(pos_xy_m, dtype=float)[None, :2]",
            )
        ],
    ),
    ("05_heat_scp", "heat_jacobians", "rate factor missing", [("c = heat.rate_factor", "c = 1.0")]),
]


@pytest.mark.parametrize("lesson, exercise, why, edits", WRONG, ids=[f"{w[1]}: {w[2]}" for w in WRONG])
def test_grader_fails_a_wrong_answer(lesson, exercise, why, edits, tmp_path):
    result = result_of(mutate(lesson, exercise, edits, tmp_path), exercise)
    assert not result.passed, f"{exercise} with '{why}' passed"
    assert result.error or any(not p.passed and p.detail for p in result.probes)


@pytest.mark.slow
@pytest.mark.parametrize("lesson, exercise, why, edits", SLOW_WRONG, ids=[f"{w[1]}: {w[2]}" for w in SLOW_WRONG])
def test_slow_grader_fails_a_wrong_answer(lesson, exercise, why, edits, tmp_path):
    test_grader_fails_a_wrong_answer(lesson, exercise, why, edits, tmp_path)


def test_lesson_6_heat_law_by_hand_without_the_rate_factor_fails(tmp_path):
    """xi_dot written out from (6)-(7) but without heat.rate_factor: a plausible slip."""
    path = replace_body(
        "06_nmpc",
        "zeta_dot",
        """
        from sandbox.model import heat as law
        n_d = len(angles_rad)
        iota = z[:N_STATE]
        xi = z[N_STATE + n_d:]
        d_dot = distance_rates(iota[S.VX], iota[S.VY], iota[S.PSI], angles_rad, xp=ca)
        l = law.planar_distance(ca.vertcat(iota[S.X], iota[S.Y]), ca.DM(pois.xy_m), xp=ca)
        xi_dot = (law.h_inc(l, ca.DM(pois.k_inc), ca.DM(pois.l_max_m), xp=ca)
                  + law.h_dec(l, xi, ca.DM(pois.k_dec), ca.DM(pois.k_sigma), heat, xp=ca))
        return ca.vertcat(f_iota(iota, u), d_dot, xi_dot)
    """,
        tmp_path,
    )
    result = result_of(path, "zeta_dot")
    assert not result.passed and any("xi_dot" in p.name and not p.passed for p in result.probes)
    # the same by hand with the rate factor passes: behaviour, not text
    path = replace_body(
        "06_nmpc",
        "zeta_dot",
        """
        from sandbox.model import heat as law
        n_d = len(angles_rad)
        iota = z[:N_STATE]
        xi = z[N_STATE + n_d:]
        d_dot = distance_rates(iota[S.VX], iota[S.VY], iota[S.PSI], angles_rad, xp=ca)
        l = law.planar_distance(ca.vertcat(iota[S.X], iota[S.Y]), ca.DM(pois.xy_m), xp=ca)
        xi_dot = heat.rate_factor * (law.h_inc(l, ca.DM(pois.k_inc), ca.DM(pois.l_max_m), xp=ca)
                                     + law.h_dec(l, xi, ca.DM(pois.k_dec), ca.DM(pois.k_sigma), heat, xp=ca))
        return ca.vertcat(f_iota(iota, u), d_dot, xi_dot)
    """,
        tmp_path,
    )
    assert result_of(path, "zeta_dot").passed


def test_a_different_correct_answer_passes(tmp_path):
    """Behaviour, not text: a loop over k instead of the vectorised line passes too."""
    path = replace_body(
        "03_linear_mpc",
        "dynamics_constraints",
        """
        cons = [X[:, 0] == x0]
        for k in range(U.shape[1]):
            cons.append(X[:, k + 1] == Ad @ X[:, k] + Bd @ U[:, k] + c)
        return cons
    """,
        tmp_path,
    )
    assert result_of(path, "dynamics_constraints").passed


# -- the command line ------------------------------------------------------------------------
def test_cli_export_and_grade(tmp_path, capsys):
    assert main(["lessons", "export", str(tmp_path / "s")]) == 0
    assert main(["grade", str(tmp_path / "s" / "02_model.py")]) == 1
    out = capsys.readouterr().out
    assert "[FAIL] discretize_zoh" in out and "score: 0/2 (0%)" in out
    assert main(["grade", str(LESSONS["02_model"]), "--json"]) == 0
    report = json.loads(capsys.readouterr().out)
    assert report["score"] == report["max_score"] == 2
    assert main(["grade", str(tmp_path / "nope.py")]) == 2
    renamed = tmp_path / "submission.py"
    renamed.write_text(LESSONS["02_model"].read_text())  # LESSON_ID inside the file tells the lesson
    assert main(["grade", str(renamed), "--exercise", "discretize_zoh"]) == 0
    assert main(["grade", str(renamed), "--exercise", "no_such"]) == 2


# -- the instructor's seed ---------------------------------------------------------------------
@pytest.mark.parametrize("seed", [2024])
def test_another_seed_draws_other_probes_that_judge_alike(seed, tmp_path):
    """--seed changes the random probes (the installed package is not the answer key); the
    solutions still pass and the wrong answers still fail."""
    from sandbox.grading.isolation import Limits

    published = grade_file(LESSONS["01_plant"], isolate=False)
    mine = grade_file(LESSONS["01_plant"], isolate=False, limits=Limits(seed=seed))

    def names(r):
        return [p.name for e in r.results for p in e.probes]

    assert names(published) != names(mine)  # e.g. "equals the library mixer at arm 0.213 m, ..."
    for lesson in FAST:
        report = grade_file(LESSONS[lesson], isolate=False, limits=Limits(seed=seed))
        assert report.score == report.max_score, report.text()
    for lesson, exercise, why, edits in WRONG[::3]:
        path = mutate(lesson, exercise, edits, tmp_path)
        (result,) = grade_file(path, only=[exercise], isolate=False, limits=Limits(seed=seed)).results
        assert not result.passed, f"{exercise} with '{why}' passed at seed {seed}"


# -- lesson 9 (safety filter) ------------------------------------------------------------------
LESSON9_WRONG = [
    (
        "cbf_rows",
        "curvature term missing",
        [("b = -2.0 * k_1_s * h_dot - k_1_s**2 * h - curvature", "b = -2.0 * k_1_s * h_dot - k_1_s**2 * h")],
    ),
    ("cbf_rows", "k instead of k^2 on h (first-order decay)", [("- k_1_s**2 * h", "- k_1_s * h")]),
    ("cbf_rows", "normal towards the obstacle", [("r = p - np.asarray(points", "r = -p + -np.asarray(points")]),
    ("cbf_rows", "factor 2 missing on h_dot", [("-2.0 * k_1_s * h_dot", "-k_1_s * h_dot")]),
    ("cbf_rows", "curvature with the wrong sign", [("- curvature", "+ curvature")]),
    ("cbf_rows", "|v|^2 only, the normal part not removed", [("(v @ v - h_dot**2) / dist", "(v @ v) / dist")]),
    ("cbf_rows", "h without d_safe (the clearance to the point itself)", [("h = dist - d_safe_m", "h = dist")]),
    ("safe_acceleration", "rows reversed (N a <= b)", [("N @ a >= b - s", "N @ a <= b + s")]),
    (
        "safe_acceleration",
        "the box missing",
        [("constraints = [N @ a >= b - s, cp.abs(a) <= a_max]", "constraints = [N @ a >= b - s]")],
    ),
    (
        "safe_acceleration",
        "closest to zero instead of a_des",
        [("cp.sum_squares(a - np.asarray(a_des, dtype=float))", "cp.sum_squares(a)")],
    ),
    ("safe_acceleration", "slack so cheap that the rows never bite", [("+ slack_weight * s", "+ 1e-3 * s")]),
    (
        "safe_acceleration",
        "returns a_des unfiltered",
        [("return np.asarray(a.value, dtype=float)", "return np.asarray(a_des, dtype=float)")],
    ),
]
#: the QP's grader builds and solves ~50 CVXPY problems (several seconds): its wrong answers are slow
LESSON9_SLOW = {"safe_acceleration"}


@pytest.mark.parametrize(
    "exercise, why, edits",
    [pytest.param(*w, marks=[pytest.mark.slow] if w[0] in LESSON9_SLOW else []) for w in LESSON9_WRONG],
    ids=[f"{w[0]}: {w[1]}" for w in LESSON9_WRONG],
)
def test_lesson_9_grader_fails_a_wrong_answer(exercise, why, edits, tmp_path):
    test_grader_fails_a_wrong_answer("09_safety", exercise, why, edits, tmp_path)


@pytest.mark.slow
def test_lesson_9_grader_passes_the_solution_and_fails_the_stub(tmp_path):
    test_grader_passes_the_solution_and_fails_the_stub("09_safety", tmp_path)


def test_lesson_9_rows_graded_without_the_library_solution(tmp_path):
    """The library's own rows solve cbf_rows: calling them is refused, not graded."""
    path = replace_body(
        "09_safety",
        "cbf_rows",
        """
        from sandbox.control.safety import SafetyLayer
        layer = SafetyLayer(None)
        return SafetyLayer.cbf_rows(layer, p_xy, v_xy)
    """,
        tmp_path,
    )
    result = result_of(path, "cbf_rows")
    assert not result.passed and "SafetyLayer.cbf_rows" in result.error
