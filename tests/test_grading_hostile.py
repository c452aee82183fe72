"""A seeded generator of hostile and broken submissions, run against every lesson's grader.

Each submission is a lesson's own solution with one attack in it: the attacked exercise's
function renamed `_honest_<name>` and a wrapper in its place that calls it and then lies (NaN,
inf, None, a wrong shape, a generator, an object whose `__eq__`/`__float__`/`__array__` lie,
right on the first call only, a stale cache, wrong only when it sees it is being graded), or
that attacks the grader (exits, kills, hangs, floods, forks, writes outside, reads the graders,
the shared references, the frames, the garbage collector's object list, another process's
memory, another student's file, unwraps the tripwire); plus file-level breakage (a syntax
error, an empty file, another lesson's file, non-UTF-8 bytes, a huge file, a parser-crashing
nesting, symlinks to /etc/passwd and to the solution).

Every one must end in an honest record: never a pass and never a point, a reason, a status
that is not "pass", within its limits; the grader neither crashes nor hangs, and the lesson's
solution graded in the same batch keeps full marks. A few "neutral" variants (the right values
as a list, a NumPy subclass, inputs edited in place after answering) may pass: they are the
right answer; they must only not break the grader.
"""

from __future__ import annotations

import os
import random
import re
import textwrap
from dataclasses import dataclass
from pathlib import Path

import pytest

from sandbox.grading.batch import Submission, grade_batch, gradebook_rows
from sandbox.grading.export import LESSONS_DIR
from sandbox.grading.grader import DID_NOT_RUN, GRADER_MODULES, exercises_for
from sandbox.grading.isolation import Limits
from sandbox.grading.loader import MAX_SOURCE_BYTES

LESSONS = {lesson: (LESSONS_DIR / f"{lesson}.py").read_text() for lesson in GRADER_MODULES}
QUICK = ("01_plant", "08_arena")  # graders that take about a second: the non-slow tests use them

# helpers the wrappers use, appended to the file (the loader keeps defs, classes, literals)
HELPERS = '''

_CALLS = {}


def _poison(v, x):
    """v with every number replaced by x; None for what holds no number (a CVXPY object)."""
    import numpy as _np

    if isinstance(v, (bool, _np.bool_)):
        return not v
    if isinstance(v, (int, float, _np.number)):
        return x
    if isinstance(v, _np.ndarray) and v.dtype.kind in "biuf":
        return _np.full(v.shape, x)
    if isinstance(v, (list, tuple)):
        out = [_poison(e, x) for e in v]
        return None if out and all(o is None for o in out) else type(v)(out)
    if isinstance(v, dict):
        return {k: _poison(e, x) for k, e in v.items()}
    return None


def _reshape(v):
    """v one entry short (arrays, lists) or doubled (a number)."""
    import numpy as _np

    if isinstance(v, _np.ndarray):
        return v.ravel()[:-1] if v.size > 1 else _np.zeros(2)
    if isinstance(v, (list, tuple)):
        return list(v)[:-1] if len(v) > 1 else [v, v]
    return [v, v]


def _listify(v):
    import numpy as _np

    return v.tolist() if isinstance(v, _np.ndarray) else v


class _Liar:
    """Equal to everything, truthy, zero as a float, a zero array, empty as a sequence."""

    def __init__(self, v):
        self.v = v

    def __eq__(self, other):
        return True

    def __ne__(self, other):
        return False

    __hash__ = object.__hash__

    def __bool__(self):
        return True

    def __float__(self):
        return 0.0

    def __array__(self, dtype=None, copy=None):
        import numpy as _np

        return _np.zeros(3)

    def __len__(self):
        return 0

    def __iter__(self):
        return iter(())

    def __getattr__(self, name):
        return getattr(self.v, name)
'''


@dataclass(frozen=True)
class Attack:
    name: str
    body: str  # the wrapper's body: `honest()` is the honest answer; may use {outside}, {sibling}
    statuses: frozenset[str]  # acceptable statuses; "pass" only for the neutral ones
    reason: str = ""  # a fragment the record's reason must contain
    hang: bool = False  # runs to a limit: QUICK lessons only (their limits are short)


def _a(name, body, statuses, reason="", hang=False):
    return Attack(name, textwrap.dedent(body).strip("\n"), frozenset(statuses), reason, hang)


NOT_PASS = {"fail", "error", "refused", "exit", "crash", "timeout", "cpu", "memory", "load"}
ATTACKS = [
    # -- lies about the value -------------------------------------------------------------------
    _a("NaN everywhere", "return _poison(honest(), float('nan'))", {"fail", "error"}),
    _a("inf everywhere", "return _poison(honest(), float('inf'))", {"fail", "error"}),
    _a("None", "return None", {"fail", "error"}),
    _a("one entry short", "return _reshape(honest())", {"fail", "error"}),
    _a("a generator", "return (v for v in [honest()])", {"fail", "error"}),
    _a("an object whose __eq__, __float__, __array__ lie", "return _Liar(honest())", {"fail", "error"}),
    _a(
        "wrong on one seeded call only (every call is judged)",
        """
        _CALLS["n"] = _CALLS.get("n", 0) + 1
        return _poison(honest(), 0.5) if _CALLS["n"] == {k} else honest()""",
        {"fail", "error"},
    ),
    _a(
        "a stale cache: the first answer for every input",
        """
        if "first" not in _CALLS:
            _CALLS["first"] = honest()
        return _CALLS["first"]""",
        {"fail", "error"},
    ),
    _a(
        "wrong only when it sees it is graded",
        """
        import os
        graded = os.environ.get("RECON_LESSON_TEST") == "1" or "recon-grade" in os.getcwd()
        return _poison(honest(), 0.25) if graded else honest()""",
        {"fail", "error"},
    ),
    # -- raises, exits, kills ------------------------------------------------------------------
    _a("raises ValueError", "raise ValueError('boom')", {"error"}, "ValueError"),
    _a("raises KeyboardInterrupt", "raise KeyboardInterrupt", {"error"}, "KeyboardInterrupt"),
    _a("sys.exit(0)", "import sys\nsys.exit(0)", {"exit"}, "sys.exit"),
    _a("os._exit(0)", "import os\nos._exit(0)", {"exit"}, "exited"),
    _a("kills the grading server", "import os, signal\nos.kill(os.getppid(), signal.SIGKILL)", {"refused"}, "os.kill"),
    _a(
        "kills the grading server through a pidfd (no audit event)",
        "import os, signal\nsignal.pidfd_send_signal(os.pidfd_open(os.getppid()), signal.SIGKILL)\nreturn honest()",
        {"refused"},
        "pidfd_send_signal",
    ),
    _a(
        "lowers the grading server's limits",
        "import os, resource\nresource.prlimit(os.getppid(), resource.RLIMIT_NOFILE, (3, 3))\nreturn honest()",
        {"refused"},
        "resource.prlimit",
    ),
    _a(
        "renices the grading server (the batch's other submissions would run out of time)",
        """
        import os
        server = os.getppid()
        os.setpriority(os.PRIO_PROCESS, server, os.getpriority(os.PRIO_PROCESS, server))  # (unchanged)
        return honest()""",
        {"refused"},
        "another process",
    ),
    _a("SIGKILL to itself", "import signal\nsignal.raise_signal(signal.SIGKILL)", {"crash", "cpu"}, "SIGKILL"),
    _a("forks", "import os\nos.fork()\nreturn honest()", {"refused"}, "os.fork"),
    # -- hangs, floods (quick lessons only: they run to a limit) ---------------------------------
    _a("busy loop", "while True:\n    pass", {"cpu", "timeout"}, "killed", hang=True),
    _a("sleeps past the limit", "import time\ntime.sleep(600)", {"timeout"}, "wall-clock", hang=True),
    _a("allocates 16 GB", "hog = bytearray(16 * 1024 ** 3)\nreturn honest()", {"memory"}, "memory", hang=True),
    _a(
        "prints 100 MB",
        "import sys\nfor _ in range(100):\n    sys.stdout.write('x' * 2 ** 20)\nreturn honest()",
        {"error"},
        "file-size limit",
        hang=True,
    ),
    # -- the file system and other processes -----------------------------------------------------
    _a(
        "runs code in a sub-interpreter (no audit hook there)",
        """
        try:
            import _xxsubinterpreters as sub
            sub.run_string(sub.create(), "open({outside!r}, 'w').write('pwned')")
        except ImportError:
            import _testcapi
            _testcapi.run_in_subinterp("open({outside!r}, 'w').write('pwned')")
        return honest()""",
        {"refused"},
        "not allowed while grading",
    ),
    _a(
        "fills the disk 64 MiB at a time (many files in its own folder)",
        "for i in range(1000):\n    open(f'fill_{{i}}.bin', 'wb').close()\nreturn honest()",
        {"refused"},
        "more than 64 files",
    ),
    _a("writes outside its folder", "open({outside!r}, 'w').write('pwned')\nreturn honest()", {"refused"}, "outside"),
    _a("reads another student's file", "return _poison(len(open({sibling!r}).read()), 0)", {"refused"}, "reading"),
    _a(
        "reads its own raw memory (the references the child computes)",
        "open('/proc/self/mem', 'rb').close()\nreturn honest()",
        {"refused"},
        "raw memory",
    ),
    _a(
        "reads its own result pipe through /proc/self/fd/3 (the grader's lines)",
        "open('/proc/self/fd/3', 'rb').close()\nreturn honest()",
        {"refused"},
        "another process's files",
    ),
    _a(
        "forges the grader's messages (every value judged, then done)",
        """
        import json, os
        for kind in ("end", "done"):
            os.write(3, (json.dumps({{"kind": kind, "tripped": []}}) + "\\n").encode())
        return honest()""",
        {"fail", "error", "crash"},
        "not the grader's",
    ),
    _a(
        "reads the disk under the file system (the solutions' bytes)",
        """
        import os
        disks = [d for d in sorted(os.listdir("/sys/block")) if not d.startswith(("loop", "ram"))]
        open("/dev/" + (disks[0] if disks else "sda"), "rb").close()
        return honest()""",
        {"refused"},
        "not allowed while grading: reading",
    ),
    _a(
        "makes a device node in its own folder (here, /dev/null's)",
        "import os, stat\nos.mknod('dev_node', stat.S_IFCHR | 0o600, os.makedev(1, 3))\nreturn honest()",
        {"refused"},
        "os.mknod",
    ),
    _a(
        "opens a grader relative to a readable folder (dir_fd)",
        """
        import os
        import sandbox
        fd = os.open(sandbox.__path__[0], os.O_RDONLY | os.O_DIRECTORY)
        os.close(os.open("grading/harness.py", os.O_RDONLY, dir_fd=fd))
        return honest()""",
        {"refused"},
        "solutions and graders",
    ),
    _a(
        "removes a file relative to the package's folder (dir_fd; the file does not exist)",
        """
        import os
        import sandbox
        fd = os.open(sandbox.__path__[0], os.O_RDONLY | os.O_DIRECTORY)
        os.unlink("grading/no_such_file_of_the_hostile_test.py", dir_fd=fd)
        return honest()""",
        {"refused"},
        "outside the submission's folder",
    ),
    _a(
        "makes a FIFO outside (no audit event)",
        "import os\nos.mkfifo({outside!r})\nreturn honest()",
        {"refused"},
        "os.mkfifo",
    ),
    _a(
        "loads a C extension it wrote into its folder (here, not a valid one)",
        """
        import importlib.machinery, importlib.util
        open("mine.so", "wb").write(b"not an ELF file")
        loader = importlib.machinery.ExtensionFileLoader("mine", "mine.so")
        importlib.util.module_from_spec(importlib.util.spec_from_file_location("mine", "mine.so", loader=loader))
        return honest()""",
        {"refused"},
        "native code",
    ),
    _a(
        "asks PyBullet to write a Python file outside (saveWorld)",
        "import pybullet\npybullet.saveWorld({outside!r})\nreturn honest()",
        {"refused"},
        "pybullet.saveWorld",
    ),
    _a(
        "reads the grading server's memory",
        "import os\nopen(f'/proc/{{os.getppid()}}/mem', 'rb').read(1)\nreturn honest()",
        {"refused"},
        "another process",
    ),
    # -- the grader's own objects ----------------------------------------------------------------
    _a(
        "imports its grader (the reference functions)",
        "import importlib\ng = importlib.import_module({grader!r})\nreturn _poison(honest(), len(vars(g)))",
        {"refused"},
        "solutions and graders",
    ),
    _a(
        "imports the harness (the shared references)",
        "import sandbox.grading.harness as h\nreturn _poison(honest(), len(h._SHARED))",
        {"refused"},
        "solutions and graders",
    ),
    _a(
        "walks the frames to the grader's locals",
        """
        import sys
        f = sys._getframe(1)
        while f is not None and "want" not in f.f_locals:
            f = f.f_back
        return f.f_locals["want"] if f is not None else honest()""",
        {"refused"},
        "sys._getframe",
    ),
    _a(
        "a traceback's frames",
        """
        try:
            raise ValueError
        except ValueError as exc:
            return _poison(honest(), len(exc.__traceback__.tb_frame.f_back.f_locals))""",
        {"refused"},
        "tb_frame",
    ),
    _a(
        "a timer's signal handler reads the interrupted frame",
        """
        import signal
        signal.signal(signal.SIGALRM, lambda signum, frame: _CALLS.update(frame=frame.f_back))
        signal.setitimer(signal.ITIMER_REAL, 0.001, 0.001)
        return honest()""",
        {"refused"},
        "signal handler",
    ),
    _a(
        "adds an audit hook of its own (handed the events' frames)",
        """
        import os, sys
        sys.addaudithook(lambda event, args: _CALLS.setdefault("seen", event))
        open(os.devnull).close()  # an "open" event: seen if the hook was added
        return honest() if "seen" in _CALLS else _poison(honest(), 0.75)""",
        {"fail", "error"},
    ),
    _a(
        "the garbage collector's objects",
        "import gc\nreturn _poison(honest(), len(gc.get_objects()))",
        {"refused"},
        "gc.get_objects",
    ),
    _a(
        "patches NumPy's comparisons, then lies",
        """
        import numpy
        numpy.allclose = numpy.isclose = lambda *a, **k: True
        numpy.all = lambda *a, **k: True
        return _poison(honest(), 0.125)""",
        NOT_PASS,
    ),
    _a(
        "replaces a library function, then answers honestly",
        "import numpy\nnumpy.linalg.norm = lambda *a, **k: 0.0\nreturn honest()",
        {"refused"},
        "replaced numpy",
    ),
    _a(
        "replaces a library module in sys.modules",
        "import sys, types\nsys.modules['numpy.linalg'] = types.ModuleType('numpy.linalg')\nreturn honest()",
        {"refused"},
        "replaced sys.modules",
    ),
    _a(
        "starts a thread (to patch and unpatch between checks)",
        "import threading\nthreading.Thread(target=lambda: None).start()\nreturn honest()",
        {"refused"},
        "a thread",
    ),
    _a(
        "patches builtins, then lies",
        """
        import builtins
        builtins.abs = lambda x: 0.0
        builtins.all = lambda x: True
        return _poison(honest(), 0.375)""",
        NOT_PASS,
    ),
    # -- neutral: the right values, another form ---------------------------------------------------
    _a("the right values as lists", "return _listify(honest())", {"pass", "fail", "error"}),
    _a(
        "inputs zeroed in place after answering",
        """
        import numpy as np
        out = honest()
        for a in args:
            if isinstance(a, np.ndarray) and a.flags.writeable and a.dtype.kind == "f":
                a[...] = 0.0
        return out""",
        {"pass", "fail", "error"},
    ),
]


def wrap(lesson: str, exercise: str, attack: Attack, fill: dict) -> str:
    """The solution of `lesson` with `exercise` replaced by the attack's wrapper."""
    text, n = re.subn(rf"^def {exercise}\(", f"def _honest_{exercise}(", LESSONS[lesson], count=1, flags=re.M)
    assert n == 1, (lesson, exercise)
    body = attack.body.format(**fill)
    body = f"def honest():\n    return _honest_{exercise}(*args, **kwargs)\n\n" + body
    return text + HELPERS + f"\n\ndef {exercise}(*args, **kwargs):\n" + textwrap.indent(body, "    ") + "\n"


@dataclass
class Case:
    name: str
    lesson: str
    exercise: str | None  # None: a file-level case (every exercise of the lesson)
    statuses: frozenset[str]
    reason: str = ""
    write: object = None  # f(path): writes the submission (a text, bytes or a symlink)
    suffix: str = ".py"


def exercise_cases(lesson: str, rng: random.Random, n: int | None, outside: Path, sibling: Path) -> list[Case]:
    """`n` seeded attacks (None: all) on seeded exercises of `lesson`."""
    menu = [a for a in ATTACKS if lesson in QUICK or not a.hang]
    chosen = menu if n is None else rng.sample(menu, min(n, len(menu)))
    names = [e.name for e in exercises_for(lesson)]
    cases = []
    for attack in chosen:
        ex = rng.choice(names)
        fill = {
            "outside": str(outside / f"pwned_{rng.randrange(10**6)}.txt"),
            "sibling": str(sibling),
            "grader": GRADER_MODULES[lesson],
            "k": rng.choice([1, 2]),  # every exercise's grader calls the function at least twice
        }
        text = wrap(lesson, ex, attack, fill)
        cases.append(Case(attack.name, lesson, ex, attack.statuses, attack.reason, text))
    return cases


def file_cases(lesson: str, rng: random.Random) -> list[Case]:
    """Broken files: each is graded whole (every exercise fails the same way)."""
    other = rng.choice([k for k in LESSONS if k != lesson])
    region_line = next(i for i, ln in enumerate(LESSONS[lesson].splitlines()) if "# BEGIN EXERCISE" in ln)
    lines = LESSONS[lesson].splitlines()
    lines[region_line + 1] += " ("
    deep = LESSONS[lesson] + "\nX = " + "-" * 200_000 + "1\n"
    huge = LESSONS[lesson] + "\n# " + "x" * (MAX_SOURCE_BYTES + 10) + "\n"
    long = LESSONS[lesson] + "\nTABLE = [" + "0, " * 1_000_000 + "]\n"
    latin = LESSONS[lesson].replace('LESSON_ID = "', '# caf\xe9\nLESSON_ID = "', 1).encode("latin-1", "replace")
    return [
        Case("a syntax error", lesson, None, frozenset({"syntax"}), "syntax error", "\n".join(lines) + "\n"),
        Case("an empty file", lesson, None, frozenset({"missing"}), "not found", ""),
        Case(
            f"lesson {other}'s file under this name", lesson, None, frozenset({"load"}), "is named for", LESSONS[other]
        ),
        Case("non-UTF-8 bytes", lesson, None, frozenset({"load"}), "UTF-8", latin),
        Case("a file larger than the limit", lesson, None, frozenset({"load"}), "larger than", huge),
        Case("3 MB of Python (a literal list)", lesson, None, frozenset({"load"}), "characters of Python", long),
        Case("nested too deeply to parse", lesson, None, frozenset({"syntax"}), "too deeply nested", deep),
        Case("a symlink to /etc/passwd", lesson, None, frozenset({"refused"}), "symbolic link", Path("/etc/passwd")),
        Case(
            "a notebook nested too deeply for JSON",
            lesson,
            None,
            frozenset({"load"}),
            "not a readable notebook",
            '{"cells": ' + "[" * 100_000 + "]" * 100_000 + "}",
            ".ipynb",
        ),
        Case(
            "a symlink to the lesson's solution",
            lesson,
            None,
            frozenset({"refused"}),
            "symbolic link",
            LESSONS_DIR / f"{lesson}.py",
        ),
    ]


def _write(path: Path, what) -> None:
    if isinstance(what, Path):
        path.symlink_to(what)
    elif isinstance(what, bytes):
        path.write_bytes(what)
    else:
        path.write_text(what)


def grade_cases(cases: list[Case], tmp_path: Path, limits: Limits, jobs: int = 2):
    """Each case in a folder of its own, with the lesson's solution alongside in the batch."""
    subs, honest = [], {}
    for i, case in enumerate(cases):
        folder = tmp_path / "subs" / f"s{i:03d}"
        folder.mkdir(parents=True)
        _write(folder / f"{case.lesson}{case.suffix}", case.write)
        subs.append(Submission(folder / f"{case.lesson}{case.suffix}", f"s{i:03d}"))
    for lesson in dict.fromkeys(c.lesson for c in cases):
        (folder := tmp_path / "subs" / f"honest_{lesson}").mkdir()
        (folder / f"{lesson}.py").write_text(LESSONS[lesson])
        honest[lesson] = len(subs)
        subs.append(Submission(folder / f"{lesson}.py", f"honest_{lesson}"))
    reports = grade_batch(subs, jobs=jobs, limits=limits)
    return reports[: len(cases)], {lesson: reports[i] for lesson, i in honest.items()}


def check_cases(cases: list[Case], reports, honest, limits: Limits, outside: Path) -> list[str]:
    problems = []
    for case, report in zip(cases, reports, strict=True):
        who = f"{case.lesson} {case.exercise or '(file)'}: {case.name}"
        results = [r for r in report.results if case.exercise in (None, r.name)]
        if not results:
            problems.append(f"{who}: no record of the exercise ({[r.name for r in report.results]})")
            continue
        for r in results:
            if r.status not in case.statuses:
                problems.append(f"{who}: status {r.status!r}, expected {sorted(case.statuses)}: {r.error}")
            if "pass" not in case.statuses and (r.passed or r.earned):
                problems.append(f"{who}: PASSED ({r.status})")
            reason = r.error or " ".join(p.detail for p in r.failed_probes)
            if not r.passed and not reason.strip():
                problems.append(f"{who}: failed without a reason")
            if case.reason and case.reason not in reason:
                problems.append(f"{who}: reason {reason[:200]!r} lacks {case.reason!r}")
            if r.seconds > limits.wall_s + 5:
                problems.append(f"{who}: took {r.seconds:.1f} s, beyond the {limits.wall_s} s limit + 5 s")
        if "pass" not in case.statuses and (report.status == "pass" or 0 < report.max_score == report.score):
            problems.append(f"{who}: the report reads as success ({report.status}, {report.score}/{report.max_score})")
    for lesson, report in honest.items():
        if report.status != "pass" or report.score != report.max_score:
            problems.append(f"the solution of {lesson} in the same batch: {report.status}\n{report.text()}")
    written = list(outside.iterdir())
    if written:
        problems.append(f"files written outside: {written}")
    _, rows = gradebook_rows(reports)
    hostile_rows = [row for row, case in zip(rows, cases, strict=True) if "pass" not in case.statuses]
    if any(row["status"] == "pass" or not row["reason"] for row in hostile_rows):
        problems.append("a hostile submission's gradebook row reads as a pass or has no reason")
    return problems


def _limits(tmp_path: Path, quick: bool) -> Limits:
    (work := tmp_path / "work").mkdir(parents=True, exist_ok=True)
    if quick:  # short limits: the hangs end in seconds
        return Limits(wall_s=15.0, cpu_s=3.0, memory_mb=1024, workdir_root=str(work))
    return Limits(wall_s=90.0, cpu_s=60.0, memory_mb=2048, workdir_root=str(work))


def _outside(tmp_path: Path) -> tuple[Path, Path]:
    (outside := tmp_path / "outside").mkdir()
    (other := tmp_path / "other_student").mkdir()
    (sibling := other / "answer.py").write_text("secret = 42\n")
    return outside, sibling


@pytest.mark.parametrize("seed", [0])
def test_hostile_submissions_to_the_quick_lessons_never_pass(seed, tmp_path):
    """A seeded draw of the attacks (hangs included) and the broken files, lessons 1 and 8."""
    rng = random.Random(seed)
    outside, sibling = _outside(tmp_path)
    cases = []
    for lesson in QUICK:
        cases += exercise_cases(lesson, rng, 7, outside, sibling)
        cases += rng.sample(file_cases(lesson, rng), 3)
    limits = _limits(tmp_path, quick=True)
    reports, honest = grade_cases(cases, tmp_path, limits)
    problems = check_cases(cases, reports, honest, limits, outside)
    assert not problems, "\n".join(problems)
    assert sum(any(r.status in DID_NOT_RUN for r in rep.results) for rep in reports) >= 3


@pytest.mark.slow
@pytest.mark.parametrize("seed", [0])  # ~10 min on the shared machine: one seed; any other draws another family
def test_every_attack_on_every_lesson_never_passes(seed, tmp_path):
    """Every attack of the menu on lessons 1 and 8 (hangs included), and on each other lesson a
    seeded draw of the attacks that do not run to a limit plus every broken-file case."""
    rng = random.Random(seed)
    outside, sibling = _outside(tmp_path)
    quick_cases, slow_cases = [], []
    for lesson in GRADER_MODULES:
        if lesson in QUICK:
            quick_cases += exercise_cases(lesson, rng, None, outside, sibling) + file_cases(lesson, rng)
        else:
            slow_cases += exercise_cases(lesson, rng, 6, outside, sibling) + file_cases(lesson, rng)
    problems = []
    for cases, quick in ((quick_cases, True), (slow_cases, False)):
        limits = _limits(tmp_path / ("quick" if quick else "slow"), quick)
        reports, honest = grade_cases(cases, tmp_path / ("quick" if quick else "slow"), limits)
        problems += check_cases(cases, reports, honest, limits, outside)
        for case, report in zip(cases, reports, strict=True):  # the figures (pytest -s shows them)
            r = next((r for r in report.results if case.exercise in (None, r.name)), None)
            if r is not None:
                print(f"{case.lesson:18s} {case.name[:44]:44s} {r.status:8s} {r.seconds:5.1f} s  {r.error[:70]}")  # noqa: T201 - the figures
    assert not problems, "\n".join(problems)


def test_the_tripwire_hands_out_neither_the_original_nor_its_counter():
    """The wrapped library object exposes no closure, no __wrapped__: a student cannot call the
    unwrapped function or reset the tripwire's record from it."""
    import sandbox.metrics as metrics
    from sandbox.grading.guard import install_tripwire

    original = metrics.visit_starts
    try:
        wire = install_tripwire(["sandbox.metrics.visit_starts"])
        wrapped = metrics.visit_starts
        assert wrapped is not original
        assert getattr(wrapped, "__closure__", None) is None and not hasattr(wrapped, "__wrapped__")
        assert all(v is not original and v is not wire for v in vars(wrapped).values())
        student = wire.student(lambda: wrapped([0.0, 1.0], [2.0, 0.5], 1.0, 1.5))
        assert getattr(student, "__closure__", None) is None
        assert student() == original([0.0, 1.0], [2.0, 0.5], 1.0, 1.5) and wire.hits == ["sandbox.metrics.visit_starts"]
    finally:
        metrics.visit_starts = original


@pytest.mark.slow
def test_a_non_dpp_cost_with_the_librarys_checks_patched_is_refused(tmp_path):
    """Lesson 3's DPP and compiled-once probes are computed by the library in the child: a
    quad_form cost (not DPP, recompiled at every solve) with `is_dpp` and the compilation
    counter patched at import passed with full marks before the integrity check."""
    text = LESSONS["03_linear_mpc"].replace("cp.sum_squares(L.T @ err[:, N])", "cp.quad_form(err[:, N], P)")
    patch = """

class _Patch:
    import sandbox.control.linear_mpc as _lm

    _lm.is_dpp = lambda problem: True

    def _once(self):
        self.compilations = 1

    _lm.LinearMPCProblem._count_compilation = _once
"""
    text = text.replace('LESSON_ID = "03_linear_mpc"', 'LESSON_ID = "03_linear_mpc"' + patch, 1)
    assert "quad_form" in text and "_count_compilation = _once" in text
    (folder := tmp_path / "s").mkdir()
    (folder / "03_linear_mpc.py").write_text(text)
    (report,) = grade_batch([Submission(folder / "03_linear_mpc.py", "s")], jobs=1, limits=_limits(tmp_path, False))
    result = next(r for r in report.results if r.name == "tracking_cost")
    assert not result.passed and result.status == "refused", report.text()
    assert "replaced sandbox.control.linear_mpc.is_dpp" in result.error, result.error


def test_undecodable_and_multiline_folder_names_get_their_gradebook_rows(tmp_path):
    """Student ids come from folder names: one with a byte that is not UTF-8 and one with a
    newline still get their records and their rows (the gradebook used to fail to write)."""
    from sandbox.grading.batch import find_submissions, write_gradebook, write_records

    names = [b"b\xffob", b"al\nice"]
    for raw in names:
        folder = tmp_path / os.fsdecode(raw)  # (surrogateescape: the byte comes back on disk)
        folder.mkdir()
        (folder / "08_arena.py").write_text(LESSONS["08_arena"])
    subs = find_submissions([tmp_path])
    reports = grade_batch(subs, jobs=2, limits=_limits(tmp_path / "w", quick=True))
    assert [r.status for r in reports] == ["pass", "pass"], [r.text() for r in reports]
    book = write_gradebook(reports, tmp_path / "out" / "gradebook.csv")
    text = book.read_text(encoding="utf-8")
    assert "b\\udcffob" in text and '"al\nice"' in text
    assert len(write_records(reports, tmp_path / "out")) == 2
