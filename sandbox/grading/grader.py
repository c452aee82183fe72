"""Grade a lesson file: run each exercise's probes on the student's functions, judge, score.

    report = grade_file("submissions/alice/03_linear_mpc.py")           # isolated (default)
    report.text()        # per exercise: PASS/FAIL, the most telling failed probe, a hint; the score

A submission's exercises run in a child process forked for it by the lesson's grading server
(`isolation.run_in_child`: a temporary folder, OS limits on CPU time, memory and wall clock, an
audit hook, an unprivileged user when root; an exercise the child did not reach because it died
in an earlier one gets a child of its own). The
child only sends back the student's outputs as plain data (`harness`); the probes are computed
here, in the parent, against references the parent computes. So nothing the submission does
(patching the grader, exiting, looping, crashing) can turn into a pass: an exercise passes only
when the parent saw every probe pass and the child ended normally.

`grade_file(..., isolate=False)` runs the same two halves in this process, without limits or
guards: for the instructor's own solutions and the test suite, never for submissions.
"""

from __future__ import annotations

import ast
import importlib
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from pathlib import Path

from sandbox.grading import timing
from sandbox.grading.harness import Collect, Prepare, Replay, StopCollecting, StudentFailed
from sandbox.grading.loader import (
    LessonLoadError,
    SubmissionRefused,
    declared_lesson_id,
    lesson_id_of,
    load_lesson,
    named_lesson_id,
    parse,
    read_source,
)
from sandbox.grading.probes import Probe

#: Lesson id -> grader module; each module defines EXERCISES: a tuple of `Exercise`.
GRADER_MODULES = {
    "01_plant": "sandbox.grading.lesson01",
    "02_model": "sandbox.grading.lesson02",
    "03_linear_mpc": "sandbox.grading.lesson03",
    "04_obstacles": "sandbox.grading.lesson04",
    "05_heat_scp": "sandbox.grading.lesson05",
    "06_nmpc": "sandbox.grading.lesson06",
    "07_obstacles_nmpc": "sandbox.grading.lesson07",
    "08_arena": "sandbox.grading.lesson08",
    "09_safety": "sandbox.grading.lesson09",
    "10_wind": "sandbox.grading.lesson10",
}

#: Exercise statuses, each with what it means (a JSON record's "status").
STATUSES = {
    "pass": "every probe passed",
    "fail": "the code ran; at least one probe failed",
    "not_done": "the exercise still raises NotImplementedError (the stub)",
    "error": "the student's code raised an exception, or returned something that cannot be checked",
    "missing": "the exercise's function is not in the file",
    "refused": "the code used the library's own solution, or something the grader does not allow",
    "timeout": "killed at the wall-clock limit",
    "cpu": "killed at the CPU-time limit",
    "memory": "ran out of memory (the address-space limit)",
    "exit": "the code ended the grading process (sys.exit, os._exit)",
    "crash": "the grading process died (a signal, a broken extension)",
    "syntax": "the file does not parse",
    "load": "defining the file's functions failed (an import, a class body)",
}
#: Statuses that mean "the submission did not run": batch grading exits non-zero on them.
DID_NOT_RUN = frozenset({"timeout", "cpu", "memory", "exit", "crash", "syntax", "load", "refused"})


@dataclass(frozen=True)
class Exercise:
    """One exercise: the function the student writes and the grader that probes it.

    grade: `grade(ctx)` yields probes; it reaches the student's function only through `ctx`
        (`harness`: `ctx.call(*args)`, `ctx.run(lambda fn: ...)`), so it runs unchanged in the
        child (collect) and in the parent (judge).
    points: earned when every probe passes.
    hint: one sentence on what to check first when the exercise fails.
    forbidden: dotted names of library objects that solve the exercise; using one is refused
        (an AST check of the file in the parent, a tripwire on calls in the child).
    preload: modules the child imports before the student's code (the guards come after).
    references: functions `f(ctx)` computing the exercise's references with `ctx.shared` from
        the context alone (its seed), the same functions the grader calls; `prepare_references`
        runs them ahead: the grading server before its forks (every child starts with them
        instead of computing them again), a batch's judging thread while the servers start.
    """

    name: str
    grade: Callable
    points: int = 1
    hint: str = ""
    forbidden: tuple[str, ...] = ()
    preload: tuple[str, ...] = ()
    references: tuple[Callable, ...] = ()


@dataclass
class ExerciseResult:
    name: str
    points: int
    probes: list[Probe] = field(default_factory=list)
    error: str = ""  # why the exercise stopped (the student's exception, a kill, a refusal)
    status: str = ""  # one of STATUSES (set by grade_exercise)
    seconds: float = 0.0
    hint: str = ""

    @property
    def passed(self) -> bool:
        return not self.error and bool(self.probes) and all(p.passed for p in self.probes)

    @property
    def earned(self) -> int:
        return self.points if self.passed else 0

    @property
    def failed_probes(self) -> list[Probe]:
        return [p for p in self.probes if not p.passed]

    def lines(self, verbose: bool = False, all_failures: bool = False) -> list[str]:
        """The report of this exercise: the first failed probe in full (graders yield the most
        elementary probes first, so it is the most telling one), then a summary of the rest."""
        n_ok = sum(p.passed for p in self.probes)
        verdict = "PASS" if self.passed else "FAIL"
        out = [
            (
                f"  [{verdict}] {self.name}: {self.earned}/{self.points} point(s), {n_ok}/{len(self.probes)} probes "
                f"passed ({self.seconds:.1f} s)"
            )
        ]
        if self.error:
            out.append(f"         reason: {self.error}")
        failed = self.failed_probes
        if failed:
            first = failed[0]
            if len(failed) > 1:
                out.append(f"         {len(failed)} of {len(self.probes)} probes fail; the first (most elementary):")
            out.append(f"         probe '{first.name}' failed: {first.detail}")
            rest = failed[1:] if all_failures or verbose else failed[1:3]
            for p in rest:
                out.append(f"         probe '{p.name}' failed: {p.detail}")
            hidden = len(failed) - 1 - len(rest)
            if hidden > 0:
                out.append(f"         ... and {hidden} more failed probe(s) (--verbose lists them)")
        if verbose:
            out += [f"         probe '{p.name}' ok: {p.detail}" for p in self.probes if p.passed]
        hint = (failed[0].hint if failed and failed[0].hint else self.hint) if not self.passed else ""
        if hint and self.status not in ("not_done", "missing"):
            out.append(f"         hint: {hint}")
        return out

    def to_dict(self) -> dict:
        return {
            "name": self.name,
            "passed": self.passed,
            "status": self.status,
            "points": self.points,
            "earned": self.earned,
            "error": self.error,
            "seconds": round(self.seconds, 3),
            "hint": self.hint if not self.passed else "",
            "probes": [{"name": p.name, "passed": p.passed, "detail": p.detail} for p in self.probes],
        }


@dataclass
class LessonReport:
    path: Path
    lesson_id: str
    results: list[ExerciseResult]
    problems: list[str] = field(default_factory=list)  # file-level notes (missing exercises...)
    student_id: str = ""
    seconds: float = 0.0

    @property
    def score(self) -> int:
        return sum(r.earned for r in self.results)

    @property
    def max_score(self) -> int:
        return sum(r.points for r in self.results)

    @property
    def ran(self) -> bool:
        """False when any exercise did not run (killed, exited, crashed, refused, no parse)."""
        return not any(r.status in DID_NOT_RUN for r in self.results)

    @property
    def status(self) -> str:
        """ "pass" (full marks), "fail" (ran, points lost) or the first did-not-run status."""
        for r in self.results:
            if r.status in DID_NOT_RUN:
                return r.status
        return "pass" if self.score == self.max_score and self.results else "fail"

    def text(self, verbose: bool = False) -> str:
        who = f" for {self.student_id}" if self.student_id else ""
        lines = [f"grading {self.path}{who} (lesson {self.lesson_id})"]
        lines += [f"  note: {p}" for p in self.problems]
        for r in self.results:
            lines += r.lines(verbose)
        pct = 100.0 * self.score / self.max_score if self.max_score else 0.0
        lines.append(f"score: {self.score}/{self.max_score} ({pct:.0f}%)")
        return "\n".join(lines)

    def to_dict(self) -> dict:
        return {
            "student": self.student_id,
            "path": str(self.path),
            "lesson": self.lesson_id,
            "score": self.score,
            "max_score": self.max_score,
            "status": self.status,
            "seconds": round(self.seconds, 3),
            "problems": self.problems,
            "exercises": [r.to_dict() for r in self.results],
        }


def exercises_for(lesson_id: str) -> tuple[Exercise, ...]:
    if lesson_id not in GRADER_MODULES:
        raise LessonLoadError(f"no grader for lesson '{lesson_id}'; known lessons: {', '.join(GRADER_MODULES)}")
    return importlib.import_module(GRADER_MODULES[lesson_id]).EXERCISES


def prepare_references(lesson_id: str, seed: int | None = None) -> None:
    """Compute the shared references of the lesson's exercises (`Exercise.references`) in this
    process, for `seed`. Trusted code only. A reference that fails here is left alone: the
    grader that needs it computes it again, and meets the failure where it did before."""
    ctx = Prepare(seed)
    for exercise in exercises_for(lesson_id):
        for compute in exercise.references:
            try:
                compute(ctx)
            except Exception:  # noqa: BLE001 - see the docstring: the grader meets it again
                continue


# -- judging (parent) --------------------------------------------------------------------------
def _status_of(error: str) -> str:
    if error.startswith("not done yet"):
        return "not_done"
    if "not allowed while grading" in error:
        return "refused"
    if error.startswith("killed after the wall-clock"):
        return "timeout"
    if "CPU-time limit" in error:
        return "cpu"
    if "ran out of memory" in error:
        return "memory"
    if "sys.exit" in error or "os._exit" in error:
        return "exit"
    if error.startswith(("crashed", "the grading process was killed", "the grader's child", "sent ")):
        return "crash"
    return "error"


def judge(exercise: Exercise, values: list, error: str | None, seed: int | None = None) -> ExerciseResult:
    """Replay `exercise.grade` on the child's values (parent side); the probes decide."""
    result = ExerciseResult(exercise.name, exercise.points, hint=exercise.hint)
    ctx = Replay(values, error, seed)
    try:
        for probe in exercise.grade(ctx):
            result.probes.append(probe)
    except StudentFailed as exc:
        result.error = str(exc)
    except Exception as exc:  # noqa: BLE001 - the judge met an output it cannot use (a wrong type, shape)
        result.error = f"your function's output could not be checked: {type(exc).__name__}: {exc}"
    result.status = _status_of(result.error) if result.error else ("pass" if result.passed else "fail")
    return result


def _refused(exercise: Exercise, why: str) -> ExerciseResult:
    return ExerciseResult(exercise.name, exercise.points, error=why, status="refused", hint=exercise.hint)


def _judge_outcome(exercise: Exercise, path: Path, outcome, seed) -> ExerciseResult:
    """One exercise's result from what its child sent (parent side)."""
    if outcome.tripped:
        result = _refused(
            exercise,
            f"calls the library's own implementation of this exercise "
            f"({', '.join(outcome.tripped)}); write it yourself",
        )
    elif outcome.module and outcome.module != "lesson_under_grading":
        result = _refused(
            exercise,
            f"'{exercise.name}' is not defined in {path.name}: it is {outcome.module}'s function; write your own",
        )
    else:
        error = outcome.error
        if error is None and not outcome.finished:
            error = "the grading process stopped before this exercise finished (it wrote to the grader's channel?)"
        with timing.span(str(path), "judge"):
            result = judge(exercise, outcome.values, error, seed)
        if error and not result.error:  # every value arrived, but the child did not end well
            result.error = error
            result.status = _status_of(error)
    if (
        result.error
        and result.error == outcome.error
        and outcome.error.startswith(f"function '{exercise.name}' not found in")
    ):
        result.status = "missing"
    elif outcome.error and outcome.load_error and result.status in ("error", "fail"):
        result.status = "load"
    result.seconds = outcome.seconds
    return result


def grade_exercises_isolated(exercises, path: Path, lesson_id: str, source: str, limits) -> list[ExerciseResult]:
    """The exercises in one child process (isolation.run_in_child), judged here; an exercise the
    child did not reach (it died in an earlier one) gets a child of its own."""
    return collect_exercises_isolated(exercises, path, lesson_id, source, limits)()


def collect_exercises_isolated(
    exercises, path: Path, lesson_id: str, source: str, limits
) -> Callable[[], list[ExerciseResult]]:
    """Run the children of `grade_exercises_isolated` now; return the judging, to be called
    later (a batch judges one submission while the next one's child runs). The judging depends
    only on what the children sent, so when it runs does not change a result."""
    from sandbox.grading.guard import forbidden_uses
    from sandbox.grading.isolation import run_in_child

    results: dict[str, ExerciseResult] = {}
    with timing.span(str(path), "import check"):
        for e in exercises:
            uses = forbidden_uses(source, e.name, e.forbidden)
            if uses:
                results[e.name] = _refused(
                    e,
                    f"uses the library's own implementation of this exercise: "
                    f"{'; '.join(uses)}. Write it yourself (the instructions are in the lesson)",
                )
    outcomes: dict[str, object] = {}  # exercise -> its ChildOutcome, judged later
    pending = [e for e in exercises if e.name not in results]
    while pending:
        got = run_in_child(path, lesson_id, [e.name for e in pending], limits)
        outcomes.update((e.name, got[e.name]) for e in pending if e.name in got)
        left = [e for e in pending if e.name not in got]
        if len(left) == len(pending):  # the child reached none of them (it cannot start?): give up
            for e in left:
                results[e.name] = ExerciseResult(
                    e.name,
                    e.points,
                    status="crash",
                    hint=e.hint,
                    error="the grading process stopped before this exercise began",
                )
            break
        pending = left  # a fresh child for the rest: each round settles at least one exercise

    def judge_all() -> list[ExerciseResult]:
        for e in exercises:
            if e.name in outcomes:
                results[e.name] = _judge_outcome(e, path, outcomes[e.name], limits.seed)
        return [results[e.name] for e in exercises]

    return judge_all


def grade_exercise(exercise: Exercise, lesson, seed: int | None = None) -> ExerciseResult:
    """One exercise in this process (trusted code only): collect, then judge the same values."""
    fn = lesson.function(exercise.name)
    if fn is None:
        return ExerciseResult(
            exercise.name,
            exercise.points,
            status="missing",
            hint=exercise.hint,
            error=f"function '{exercise.name}' not found in {lesson.path.name} (do not rename it)",
        )
    values: list = []
    error = None
    t0 = time.perf_counter()
    try:
        for _ in exercise.grade(Collect(fn, values.append, seed)):
            pass
    except StopCollecting:
        pass
    except Exception as exc:  # noqa: BLE001 - any error in the student's code is that exercise's 0, with its reason
        error = _describe_exception(exc, lesson.path)
    result = judge(exercise, values, error, seed)
    result.seconds = time.perf_counter() - t0
    return result


def _describe_exception(exc: BaseException, path: Path) -> str:
    import traceback

    tb = traceback.extract_tb(exc.__traceback__)
    if isinstance(exc, NotImplementedError) and tb and tb[-1].filename == str(path):
        return f"not done yet (NotImplementedError: {exc})"  # the stub's own raise, not a library's
    frames = [f for f in tb if f.filename == str(path)]
    where = f" (line {frames[-1].lineno}: {frames[-1].line})" if frames else ""
    return f"raised {type(exc).__name__}: {exc}{where}"


def refuse_foreign_file(path: Path) -> None:
    """Raise SubmissionRefused for a file that is not the student's own to grade: a symbolic
    link (to another student's file, to the course's solution, to /etc/passwd), or the
    course's own lesson file under another name and folder (a hard link)."""
    import os

    from sandbox.grading.export import LESSONS_DIR

    if os.path.islink(path):
        raise SubmissionRefused(f"{path}: a symbolic link (to {os.readlink(path)}), not a file: submit the file itself")
    if path.resolve().parent == Path(LESSONS_DIR).resolve():
        return  # the course's lessons themselves (an instructor checking the solutions)
    try:
        course = [f for f in Path(LESSONS_DIR).glob("*") if f.is_file() and os.path.samefile(f, path)]
    except OSError:
        course = []
    if course:
        raise SubmissionRefused(f"{path}: this is the course's own file {course[0]} (a hard link), not a submission")


def _syntax_report(path: Path, lesson_id: str, exercises, exc: SyntaxError, student_id: str) -> LessonReport:
    why = f"{path.name}:{exc.lineno or 1}: syntax error: {exc.msg} (fix it, then grade again)"
    results = [ExerciseResult(e.name, e.points, error=why, status="syntax") for e in exercises]
    return LessonReport(path, lesson_id, results, student_id=student_id)


def grade_file(
    path: str | Path,
    lesson_id: str | None = None,
    only: Iterable[str] | None = None,
    limits=None,
    isolate: bool = True,
    student_id: str = "",
) -> LessonReport:
    """Grade every exercise of the lesson file at `path` (or only the named ones).

    isolate: run the student's code in child processes under `limits` (`isolation.Limits`,
        default limits when None); False runs it in this process (trusted files only).
    A file that does not parse gets a report whose exercises all carry the syntax error (in
    isolated mode; the in-process mode raises LessonLoadError as the loader does).
    """
    return collect_file(path, lesson_id, only, limits, isolate, student_id)()


def collect_file(
    path: str | Path,
    lesson_id: str | None = None,
    only: Iterable[str] | None = None,
    limits=None,
    isolate: bool = True,
    student_id: str = "",
) -> Callable[[], LessonReport]:
    """`grade_file` in two steps: this call reads the file and runs its children; the function
    it returns judges what they sent and builds the report (in isolated mode; in-process, it
    returns the finished report). Raises LessonLoadError as `grade_file` does."""
    from sandbox.grading.isolation import Limits

    t_start = time.perf_counter()
    path = Path(path)
    limits = (limits or Limits()).validate()
    if isolate:
        refuse_foreign_file(path)
    source = read_source(path)
    try:
        tree = parse(source, str(path))
    except SyntaxError as exc:
        tree, syntax = None, exc
    if lesson_id is None and tree is not None:
        declared, named = declared_lesson_id(tree), named_lesson_id(path)
        if declared and named and declared != named and named in GRADER_MODULES:
            raise LessonLoadError(
                f'{path}: the file is named for lesson {named} but says LESSON_ID = "{declared}": submit '
                f"lesson {named}'s own file (or pass the lesson id to grade it as {declared})"
            )
    lesson_id = lesson_id or (lesson_id_of(tree, path) if tree is not None else lesson_id_of(ast.Module([], []), path))
    if lesson_id is None:
        raise LessonLoadError(
            f'{path}: cannot tell which lesson this is (no LESSON_ID = "..." line and the '
            "file name does not start with NN_name); pass the lesson id"
        )
    exercises = exercises_for(lesson_id)
    wanted = set(only) if only else None
    if wanted:
        unknown = wanted - {e.name for e in exercises}
        if unknown:
            raise LessonLoadError(
                f"lesson {lesson_id} has no exercise {', '.join(sorted(unknown))}; it has "
                f"{', '.join(e.name for e in exercises)}"
            )
    chosen = [e for e in exercises if wanted is None or e.name in wanted]
    if tree is None:
        if not isolate:
            raise LessonLoadError(f"{path}:{syntax.lineno or 1}: syntax error: {syntax.msg} (fix it, then grade again)")
        report = _syntax_report(path, lesson_id, chosen, syntax, student_id)
        report.seconds = time.perf_counter() - t_start
        return lambda: report
    from sandbox.grading.regions import RegionError, find_regions

    problems = []
    try:
        marked = {r.name for r in find_regions(source, str(path))}
    except RegionError as exc:
        if not isolate:
            raise
        marked = set()
        problems.append(f"exercise markers: {exc}")
    for e in exercises:
        if e.name not in marked:
            problems.append(f"no '# BEGIN EXERCISE {e.name}' region in the file (graded anyway if the function exists)")
    timing.note(str(path), "parse", t_start, time.perf_counter())
    if not isolate:
        lesson = load_lesson(path)
        results = [grade_exercise(e, lesson, limits.seed) for e in chosen]
        report = LessonReport(path, lesson_id, results, problems, student_id=student_id)
        report.seconds = time.perf_counter() - t_start
        return lambda: report
    judge_all = collect_exercises_isolated(chosen, path, lesson_id, source, limits)
    collected_s = time.perf_counter() - t_start
    known_id: str = lesson_id  # (narrowed above; a closure does not see the narrowing)

    def finish() -> LessonReport:
        t_judge = time.perf_counter()
        report = LessonReport(path, known_id, judge_all(), problems, student_id=student_id)
        report.seconds = collected_s + time.perf_counter() - t_judge  # not the wait for a judge
        return report

    return finish


__all__ = [
    "Exercise",
    "ExerciseResult",
    "LessonReport",
    "GRADER_MODULES",
    "STATUSES",
    "DID_NOT_RUN",
    "grade_file",
    "collect_file",
    "grade_exercise",
    "judge",
    "exercises_for",
    "grade_exercises_isolated",
    "collect_exercises_isolated",
    "prepare_references",
]
