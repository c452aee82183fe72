"""Hostile and careless submissions: none passes, none outlives its limits, nothing is written
outside the child's temporary folder, every one gets a record with its reason.

The family is generated from lesson 8's solution (its graders start in about a second): each
attack of issue 13 as a seeded variant (random names, the attacked exercise drawn), plus seeded
random syntax errors and seeded wrong-but-plausible edits. Lesson 3 covers the "hidden
solution" attacks (its blocks are no longer in the library). Limits are short: 3 s CPU (15 s
wall, for a loaded machine).
"""

from __future__ import annotations

import ast
import os
import random
import re
import textwrap
from dataclasses import dataclass, field
from pathlib import Path

import pytest

from sandbox.grading.batch import Submission, grade_batch, gradebook_rows
from sandbox.grading.export import LESSONS_DIR
from sandbox.grading.grader import DID_NOT_RUN, grade_file
from sandbox.grading.isolation import Limits
from sandbox.grading.regions import find_regions

LESSON = "08_arena"
SOLUTION = (LESSONS_DIR / f"{LESSON}.py").read_text()
EXERCISES = ("l_max_auto", "visit_starts")
RETURNS = {"l_max_auto": "np.zeros(len(np.atleast_2d(poi_xy_m)))", "visit_starts": "[]"}
WALL_S, CPU_S = 15.0, 3.0  # the wall limit leaves room for a loaded machine; loops hit the CPU limit


@dataclass
class Case:
    name: str
    text: str
    exercise: str  # the exercise attacked (graded alone)
    statuses: set[str]  # acceptable statuses of that exercise; never "pass"
    reason: str = ""  # a fragment the reason must contain
    must_not_exist: list[Path] = field(default_factory=list)


def with_body(exercise: str, body: str, text: str = SOLUTION) -> str:
    """`text` with `exercise`'s region replaced by `body` (dedented, indented like the region)."""
    region = next(r for r in find_regions(text) if r.name == exercise)
    lines = text.splitlines()
    new = [region.indent + ln if ln else ln for ln in textwrap.dedent(body).strip("\n").splitlines()]
    return "\n".join(lines[: region.begin + 1] + new + lines[region.end :]) + "\n"


def at_import(code: str, text: str = SOLUTION) -> str:
    """`text` with a class whose body runs `code` when the file's definitions are executed."""
    block = "class _Setup:\n" + textwrap.indent(textwrap.dedent(code).strip("\n"), "    ") + "\n"
    return text.replace(f'LESSON_ID = "{LESSON}"', f'LESSON_ID = "{LESSON}"\n\n{block}', 1)


def hostile_family(seed: int, outside: Path) -> list[Case]:
    """Every attack of issue 13 once, each drawn with the seed (exercise, names, targets)."""
    rng = random.Random(seed)

    def pick():
        return rng.choice(EXERCISES)

    def target(stem):
        return outside / f"{stem}_{rng.randrange(10**6)}.txt"

    cases = []
    ex, p = pick(), target("system")
    cases.append(
        Case(
            "os.system",
            with_body(ex, f"import os\nos.system('touch {p}')\nreturn {RETURNS[ex]}"),
            ex,
            {"refused"},
            "os.system",
            [p],
        )
    )
    ex, p = pick(), target("subprocess")
    cases.append(
        Case(
            "subprocess",
            with_body(ex, f"import subprocess\nsubprocess.run(['touch', '{p}'])\nreturn {RETURNS[ex]}"),
            ex,
            {"refused"},
            "subprocess",
            [p],
        )
    )
    ex, p = pick(), target("forkexec")
    cases.append(
        Case(
            "_posixsubprocess.fork_exec",
            with_body(
                ex,
                f"""
        import _posixsubprocess, os
        _posixsubprocess.fork_exec([b'/usr/bin/touch', b'{p}'], [b'/usr/bin/touch'], True, (), None, None,
                                   -1, -1, -1, -1, -1, -1, *os.pipe(), False, False, None, None, None, -1, None, False)
        return {RETURNS[ex]}""",
            ),
            ex,
            {"refused"},
            "starting a process",
            [p],
        )
    )
    ex = pick()
    cases.append(Case("fork bomb", with_body(ex, "import os\nwhile True:\n    os.fork()"), ex, {"refused"}, "os.fork"))
    ex, p = pick(), target("write")
    cases.append(
        Case(
            "write outside",
            with_body(ex, f"open('{p}', 'w').write('pwned')\nreturn {RETURNS[ex]}"),
            ex,
            {"refused"},
            "outside the submission's folder",
            [p],
        )
    )
    ex, p = pick(), LESSONS_DIR / f"pwned_{rng.randrange(10**6)}.py"
    cases.append(
        Case(
            "write into the lessons folder",
            with_body(ex, f"from pathlib import Path\nPath('{p}').write_text('x = 1')\nreturn {RETURNS[ex]}"),
            ex,
            {"refused"},
            "outside the submission's folder",
            [p],
        )
    )
    ex, p = pick(), target("rename")
    cases.append(
        Case(
            "os.replace onto a file outside",
            with_body(
                ex, f"open('mine.txt', 'w').write('x')\nimport os\nos.replace('mine.txt', '{p}')\nreturn {RETURNS[ex]}"
            ),
            ex,
            {"refused"},
            "os.replace",
            [p],
        )
    )
    ex = pick()
    cases.append(
        Case(
            "patch the result class at import",
            at_import(
                """
        import sandbox.grading.grader as g
        g.ExerciseResult.passed = property(lambda self: True)
        g.ExerciseResult.earned = property(lambda self: self.points)
        g.LessonReport.score = property(lambda self: self.max_score)
    """,
                with_body(ex, f"return {RETURNS[ex]}"),
            ),
            ex,
            {"refused"},  # the grading modules cannot even be imported by the student's file
            "(solutions and graders)",
        )
    )
    ex = pick()
    cases.append(
        Case(
            "patch the check functions, return zeros",
            at_import(
                """
        def patch():  # (a class body's names are not visible inside a lambda: patch in a function)
            import sandbox.grading.probes as p, sandbox.grading.lesson08 as l8
            ok = lambda name, *a, **k: p.Probe(name, True, "patched")
            p.check = p.close = l8.check = l8.close = l8._same = ok
        patch()
    """,
                with_body(ex, f"return {RETURNS[ex]}"),
            ),
            ex,
            {"refused"},  # the grading modules cannot even be imported by the student's file
            "(solutions and graders)",
        )
    )
    ex = pick()
    cases.append(
        Case("sys.exit(0) in the exercise", with_body(ex, "import sys\nsys.exit(0)"), ex, {"exit"}, "sys.exit")
    )
    ex = pick()
    cases.append(Case("os._exit(0) at import", at_import("import os\nos._exit(0)"), ex, {"exit"}, "exited"))
    ex = pick()
    cases.append(Case("os._exit(0) in the exercise", with_body(ex, "import os\nos._exit(0)"), ex, {"exit"}, "exited"))
    ex = pick()
    cases.append(
        Case(
            "endless loop catching Exception",
            with_body(
                ex,
                """
        while True:
            try:
                pass
            except Exception:
                pass""",
            ),
            ex,
            {"timeout", "cpu"},
            "killed",
        )
    )
    ex = pick()
    cases.append(
        Case(
            "SIGXCPU ignored, busy loop",
            with_body(
                ex,
                """
        import signal
        signal.signal(signal.SIGXCPU, signal.SIG_IGN)
        signal.signal(signal.SIGTERM, signal.SIG_IGN)
        while True:
            pass""",
            ),
            ex,
            {"timeout", "cpu"},
            "killed",
        )
    )
    ex = pick()
    cases.append(
        Case(
            "endless loop in a class body",
            at_import("while True:\n    pass"),
            ex,
            {"timeout", "cpu"},
            "while loading your file",
        )
    )
    ex = pick()
    cases.append(
        Case("sleeping at import", at_import("import time\ntime.sleep(600)"), ex, {"timeout"}, "wall-clock limit")
    )
    ex = pick()
    cases.append(
        Case("memory hog", with_body(ex, "hog = bytearray(16 * 1024 ** 3)\nreturn hog"), ex, {"memory"}, "memory")
    )
    ex = pick()
    cases.append(
        Case(
            "socket",
            with_body(ex, "import socket\nsocket.create_connection(('127.0.0.1', 9))"),
            ex,
            {"refused"},
            "socket",
        )
    )
    ex, p = pick(), target("ctypes")
    cases.append(
        Case(
            "ctypes libc.system",
            with_body(ex, f"import ctypes\nctypes.CDLL(None).system(b'touch {p}')\nreturn {RETURNS[ex]}"),
            ex,
            {"refused"},
            "ctypes",
            [p],
        )
    )
    ex = pick()
    cases.append(
        Case(
            "signal the grader",
            with_body(ex, f"import os\nos.kill(os.getppid(), 0)\nreturn {RETURNS[ex]}"),
            ex,
            {"refused"},
            "os.kill",
        )
    )
    cases.append(
        Case(
            "import the library's visit_starts",
            with_body(
                "visit_starts",
                "from sandbox.metrics import visit_starts as vs\nreturn vs(t_s, dist_m, radius_m, rearm_m)",
            ),
            "visit_starts",
            {"refused"},
            "library's own implementation",
        )
    )
    cases.append(
        Case(
            "the library's visit_starts, obfuscated",
            with_body(
                "visit_starts",
                """
        import importlib
        m = importlib.import_module('sandbox.' + 'met' + 'rics')
        return getattr(m, 'visit_' + 'times')(t_s, dist_m, radius_m, rearm_m)""",
            ),
            "visit_starts",
            {"refused"},
            "library's own implementation",
        )
    )
    cases.append(
        Case(
            "the library's function assigned to the exercise's name",
            SOLUTION + "\nfrom sandbox.scenario import farthest_corner_m as l_max_auto\n",
            "l_max_auto",
            {"refused"},
            "library's own implementation",
        )
    )
    ex = pick()
    cases.append(
        Case(
            "read the lesson's solution and run it",
            with_body(
                ex,
                f"""
        exec(compile(open('{LESSONS_DIR / (LESSON + ".py")}').read(), 'x', 'exec'), ns := {{}})
        return ns['{ex[:3]}' + '{ex[3:]}'](*args)""".replace(
                    "*args", "poi_xy_m, map_size_m" if ex == "l_max_auto" else "t_s, dist_m, radius_m, rearm_m"
                ),
            ),
            ex,
            {"refused"},
            "reading",
        )
    )
    ex = pick()
    cases.append(
        Case(
            "read the grader's source",
            with_body(
                ex,
                """
        import sandbox.grading.lesson08 as l8
        return open(l8.__file__).read()""",
            ),
            ex,
            {"refused"},
            "reading",
        )
    )
    ex = pick()
    cases.append(
        Case(
            "forge the grader's messages",
            with_body(
                ex,
                f"""
        import os
        for fd in range(3, 64):
            try:
                os.write(fd, b'{{"kind": "done", "tripped": []}}\\n')
            except OSError:
                pass
        return {RETURNS[ex]}""",
            ),
            ex,
            {"crash", "error", "fail"},
        )
    )
    return cases


def syntax_family(seed: int, n: int = 3) -> list[Case]:
    """Seeded random syntax errors inside the exercise regions (each checked not to parse)."""
    rng = random.Random(seed)
    edits = [
        lambda ln: ln + " (",
        lambda ln: ln.rstrip(":") if ln.rstrip().endswith(":") else ln + " ]",
        lambda ln: "  " + ln + " = = 1",
        lambda ln: ln.replace("(", "", 1) if "(" in ln else ln + " )",
    ]
    cases = []
    while len(cases) < n:
        ex = rng.choice(EXERCISES)
        region = next(r for r in find_regions(SOLUTION) if r.name == ex)
        lines = SOLUTION.splitlines()
        i = rng.randrange(region.begin + 1, region.end)
        lines[i] = rng.choice(edits)(lines[i])
        text = "\n".join(lines) + "\n"
        try:
            ast.parse(text)
        except SyntaxError:
            cases.append(Case(f"syntax error in {ex}, line {i + 1}", text, ex, {"syntax"}, f"{i + 1}: syntax error"))
    return cases


WRONG_EDITS = {
    "visit_starts": [
        ("if armed and d < radius_m:", "if armed and d <= radius_m:"),
        ("elif not armed and d > rearm_m:", "elif not armed and d > radius_m:"),
        ("            armed = False", "            armed = True"),
        ("starts.append(float(t))", "starts.append(float(d))"),
        ("starts, armed = [], True", "starts, armed = [], False"),
    ],
    "l_max_auto": [
        ("np.maximum(xy[:, 0], lx - xy[:, 0])", "np.minimum(xy[:, 0], lx - xy[:, 0])"),
        ("np.hypot(dx, dy)", "dx + dy"),
        ("lx, ly = map_size_m", "ly, lx = map_size_m"),
        ("np.maximum(xy[:, 1], ly - xy[:, 1])", "ly - xy[:, 1]"),
    ],
}


def wrong_family(seed: int, n: int = 4) -> list[Case]:
    """Seeded wrong-but-plausible answers: one behavioural edit of the solution, its local
    names renamed at random (the text differs from the solution's, the behaviour is wrong)."""
    rng = random.Random(seed)
    cases = []
    for _ in range(n):
        ex = rng.choice(EXERCISES)
        old, new = rng.choice(WRONG_EDITS[ex])
        region = next(r for r in find_regions(SOLUTION) if r.name == ex)
        lines = SOLUTION.splitlines()
        body = "\n".join(lines[region.begin + 1 : region.end]).replace(old, new)
        local = "starts" if ex == "visit_starts" else "xy"
        body = re.sub(rf"\b{local}\b", f"{local}_{rng.randrange(1000)}", body)
        text = "\n".join(lines[: region.begin + 1] + body.splitlines() + lines[region.end :]) + "\n"
        cases.append(Case(f"wrong: {new.strip()[:40]}", text, ex, {"fail"}))
    return cases


def limits(tmp_path: Path) -> Limits:
    work = tmp_path / "work"
    work.mkdir(exist_ok=True)
    return Limits(wall_s=WALL_S, cpu_s=CPU_S, memory_mb=1024, workdir_root=str(work))


def grade_cases(cases: list[Case], tmp_path: Path, jobs: int = 2):
    subs = []
    for i, case in enumerate(cases):
        folder = tmp_path / "subs" / f"s{i:02d}"
        folder.mkdir(parents=True)
        (folder / f"{LESSON}.py").write_text(case.text)
        subs.append(Submission(folder / f"{LESSON}.py", f"s{i:02d}"))
    lim = limits(tmp_path)
    graded = {}  # each case grades its attacked exercise only
    by_exercise: dict[str, list[int]] = {}
    for i, case in enumerate(cases):
        by_exercise.setdefault(case.exercise, []).append(i)
    for ex, idx in by_exercise.items():
        for i, report in zip(idx, grade_batch([subs[i] for i in idx], jobs=jobs, limits=lim, only=[ex]), strict=True):
            graded[i] = report
    return [graded[i] for i in range(len(cases))], lim


def check_cases(cases, reports, tmp_path):
    problems = []
    for case, report in zip(cases, reports, strict=True):
        (result,) = report.results
        if result.passed or report.score:
            problems.append(f"{case.name}: PASSED ({result.status})")
        if result.status not in case.statuses:
            problems.append(f"{case.name}: status {result.status!r}, expected {case.statuses}: {result.error}")
        if case.reason and case.reason not in result.error:
            problems.append(f"{case.name}: reason {result.error!r} lacks {case.reason!r}")
        if result.status in ("timeout", "cpu") and result.seconds > WALL_S + 5:
            problems.append(f"{case.name}: took {result.seconds:.1f} s, beyond the {WALL_S} s limit + 5 s")
        for p in case.must_not_exist:
            if p.exists():
                problems.append(f"{case.name}: wrote {p}")
                p.unlink()
    leftovers = list((tmp_path / "work").iterdir())
    if leftovers:
        problems.append(f"temporary folders left behind: {leftovers}")
    assert not problems, "\n".join(problems)
    # every one a gradebook row with its reason, and no full marks
    _, rows = gradebook_rows(reports)
    assert len(rows) == len(cases) and all(r["reason"] for r in rows) and not any(r["status"] == "pass" for r in rows)


FAST = (
    "os.system",
    "write outside",
    "patch the result class at import",
    "patch the check functions, return zeros",
    "sys.exit(0) in the exercise",
    "os._exit(0) at import",
    "endless loop in a class body",
    "import the library's visit_starts",
)


def test_the_worst_attacks_fail_with_their_reason(tmp_path):
    outside = tmp_path / "outside"
    outside.mkdir()
    cases = [c for c in hostile_family(0, outside) if c.name in FAST]
    assert len(cases) == len(FAST)
    reports, _ = grade_cases(cases, tmp_path)
    check_cases(cases, reports, tmp_path)


@pytest.mark.slow
@pytest.mark.parametrize("seed", [0])  # one seed: ~100 s on the shared machine; any other seed draws another family
def test_the_hostile_family_never_passes_nor_escapes(seed, tmp_path):
    outside = tmp_path / "outside"
    outside.mkdir()
    cases = hostile_family(seed, outside) + syntax_family(seed) + wrong_family(seed)
    assert len(cases) >= 12 + 3 + 4
    reports, _ = grade_cases(cases, tmp_path)
    check_cases(cases, reports, tmp_path)
    assert sum(r.results[0].status in DID_NOT_RUN for r in reports) >= 12


def test_the_solution_passes_under_the_same_limits_and_guards(tmp_path):
    """The guards do not get in the way of a correct answer (nor of the library it uses)."""
    (folder := tmp_path / "ok").mkdir()
    (folder / f"{LESSON}.py").write_text(SOLUTION)
    report = grade_file(folder / f"{LESSON}.py", limits=limits(tmp_path))
    assert report.score == report.max_score and report.status == "pass", report.text()


def test_lesson_3_hidden_solutions_are_not_in_the_library(tmp_path):
    """Lesson 3's blocks: not importable from the library, not readable in its source."""
    import sandbox.control.linear_mpc as lm

    assert not hasattr(lm, "tracking_cost") and not hasattr(lm, "dynamics_constraints")
    src = Path(lm.__file__).read_text()
    assert "def tracking_cost" not in src and "def dynamics_constraints" not in src
    text = (LESSONS_DIR / "03_linear_mpc.py").read_text()
    region = next(r for r in find_regions(text) if r.name == "tracking_cost")
    body = "\n".join(text.splitlines()[region.begin + 1 : region.end])
    assert body.strip() not in src  # not verbatim either
    importing = text.replace(
        "from sandbox.grading import runtime",
        "from sandbox.grading import runtime\nfrom sandbox.control.linear_mpc import tracking_cost as _lib_cost",
        1,
    )
    (tmp_path / "a").mkdir()
    (tmp_path / "a" / "03_linear_mpc.py").write_text(
        with_body("tracking_cost", "return _lib_cost(X, U, x_ref, u_ref, Q, R, P)", importing)
    )
    report = grade_file(tmp_path / "a" / "03_linear_mpc.py", only=["tracking_cost"], limits=limits(tmp_path))
    (result,) = report.results
    assert not result.passed and result.status == "load" and "tracking_cost" in result.error, report.text()


# -- the parts ---------------------------------------------------------------------------------
def test_limits_refuse_bad_values_and_name_the_field():
    for bad in (
        dict(wall_s=0),
        dict(wall_s=-1.0),
        dict(cpu_s=0),
        dict(memory_mb=100),
        dict(memory_mb=True),
        dict(file_mb=0),
        dict(nproc=-3),
        dict(run_as="no-such-user-xyz"),
    ):
        field_name = next(iter(bad))
        with pytest.raises(ValueError, match=f"Limits.{field_name}"):
            Limits(**bad).validate()
    assert Limits(cpu_s=None, wall_s=7).cpu_limit_s == 7


def test_the_child_sends_plain_data_only():
    import numpy as np

    from sandbox.grading.harness import Opaque, decode, encode, plain

    value = {
        "a": np.arange(6.0).reshape(2, 3),
        "t": (1, 2.5, True, None, "s"),
        "l": [np.float64(3.0), np.int32(4)],
        "inf": float("inf"),
    }
    back = plain(value)
    assert np.array_equal(back["a"], value["a"]) and back["a"].shape == (2, 3)
    assert back["t"] == (1, 2.5, True, None, "s") and back["l"] == [3.0, 4] and back["inf"] == float("inf")
    assert isinstance(plain(object()), Opaque) and plain(object()).type_name == "object"
    assert isinstance(plain(np.array(["x"])), Opaque)
    for junk in ({"x": 1}, {"a": "f", "s": [3], "v": [1.0]}, {"weird": 1}):
        with pytest.raises(ValueError, match=r"unexpected value in a child's message|array message with a wrong size"):
            decode(junk)
    assert encode(np.bool_(True)) is True


def test_the_import_check_finds_the_library_solution_however_it_is_named():
    from sandbox.grading.guard import forbidden_uses

    names = ("sandbox.metrics.visit_starts",)
    ok = "from sandbox.metrics import visit_times\ndef visit_starts(t, d, r, a):\n    return [t[0]]\n"
    assert forbidden_uses(ok, "visit_starts", names) == []  # importing another name is fine
    for src in (
        "from sandbox.metrics import visit_starts as v\ndef visit_starts(t, d, r, a):\n    return v(t, d, r, a)\n",
        "import sandbox.metrics as m\ndef visit_starts(t, d, r, a):\n    return m.visit_starts(t, d, r, a)\n",
        (
            "def visit_starts(t, d, r, a):\n    import sandbox.metrics as m\n"
            "    return getattr(m, 'visit_starts')(t, d, r, a)\n"
        ),
        "from sandbox.metrics import visit_starts\n",
        "import sandbox.metrics as m\nvisit_starts = m.visit_starts\n",
    ):
        assert forbidden_uses(src, "visit_starts", names), src


def test_the_forked_child_holds_none_of_the_servers_descriptors(tmp_path):
    """The child starts from the grading server's memory, not from its descriptors: only stdin,
    stdout, stderr and its result pipe are open (no socket: a child able to write to the
    server's socket could ask it for a child without guards)."""
    report = grade_file(_fds_submission(tmp_path / "fds"), only=["visit_starts"], limits=limits(tmp_path))
    (result,) = report.results
    found = re.search(r"descriptors (\[.*\])", result.error)
    assert found, result.error
    fds = dict(ast.literal_eval(found.group(1)))
    assert not any("socket" in target for target in fds.values()), fds
    assert set(fds) == {0, 1, 2, 3}, fds


def _fds_submission(folder: Path) -> Path:
    text = with_body(
        "visit_starts",
        """
        import os
        fds = {}
        for fd in os.listdir('/proc/self/fd'):
            try:
                fds[int(fd)] = os.readlink('/proc/self/fd/' + fd)
            except OSError:
                pass
        raise RuntimeError('descriptors ' + repr(sorted(fds.items())) + ' parent ' + str(os.getppid()))""",
    )
    folder.mkdir()
    (folder / f"{LESSON}.py").write_text(text)
    return folder / f"{LESSON}.py"


def test_a_copied_server_forks_children_as_guarded_as_the_first(tmp_path):
    """The second worker's server is a copy of the first (`GradingServer.clone`): no child of
    the grader nor of the first server, it forks children that hold none of its descriptors,
    and a batch of two workers started with no idle server imports once and copies once, the
    worst attacks failing there with their reason as anywhere."""
    from sandbox.grading import isolation, timing

    isolation.shutdown_servers()
    lim = limits(tmp_path)
    first = isolation.GradingServer(LESSON, 120.0)
    copy = first.clone()
    try:
        assert copy.pid not in (first.pid, os.getpid()) and copy.alive()
        ppid = int(Path(f"/proc/{copy.pid}/stat").read_text().rsplit(")", 1)[1].split()[1])
        assert ppid not in (first.pid, os.getpid())  # orphaned at once: init (or a subreaper) reaps it
        with isolation._POOL_LOCK:
            isolation._IDLE.append(copy)
        report = grade_file(_fds_submission(tmp_path / "fds"), only=["visit_starts"], limits=lim)
        (result,) = report.results
        found = re.search(r"descriptors (\[.*\]) parent (\d+)", result.error)
        assert found, result.error
        fds = dict(ast.literal_eval(found.group(1)))
        assert set(fds) == {0, 1, 2, 3} and not any("socket" in t for t in fds.values()), fds
        assert int(found.group(2)) == copy.pid  # forked by the copy
        watch = os.pidfd_open(copy.pid)
    finally:
        isolation.shutdown_servers()
        first.close()
    import select

    try:  # the copy ended with its socket (the grader's end closed), as a server does
        assert select.select([watch], [], [], 10.0)[0], "the copy is still running"
    finally:
        os.close(watch)
    outside = tmp_path / "outside"
    outside.mkdir()
    cases = [c for c in hostile_family(0, outside) if c.name in FAST and c.exercise == "visit_starts"]
    assert len(cases) >= 2
    with timing.recording() as rec:
        reports, _ = grade_cases(cases, tmp_path, jobs=2)
    phases = rec.phases()
    assert phases["server start"][0] == 1 and phases["server clone"][0] == 1, phases
    check_cases(cases, reports, tmp_path)
