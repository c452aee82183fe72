"""Grade a lesson file: load its exercise functions, run each exercise's probes, score.

    report = grade_file("lessons/03_linear_mpc.py")
    report.text()        # per exercise: PASS/FAIL, the failed probe and by how much; the score

An exercise passes when every one of its probes passes; it then earns its points. Each
exercise runs in isolation (the library's reference stands in for every other exercise) under
a time limit, and an exception in the student's code fails that exercise with its message.
"""

from __future__ import annotations

import importlib
import signal
import threading
import time
import traceback
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Iterable

from sandbox.grading.loader import LoadedLesson, LessonLoadError, load_lesson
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
}


@dataclass(frozen=True)
class Exercise:
    """One exercise: the function the student writes and the grader that probes it.

    `grade(fn)` yields probes; it may raise (the student's code failed), which fails the
    exercise with the exception's message.
    """

    name: str
    grade: Callable[[Callable], Iterable[Probe]]
    points: int = 1
    time_limit_s: float = 120.0


@dataclass
class ExerciseResult:
    name: str
    points: int
    probes: list[Probe] = field(default_factory=list)
    error: str = ""  # set when the student's code raised or timed out
    seconds: float = 0.0

    @property
    def passed(self) -> bool:
        return not self.error and bool(self.probes) and all(p.passed for p in self.probes)

    @property
    def earned(self) -> int:
        return self.points if self.passed else 0


@dataclass
class LessonReport:
    path: Path
    lesson_id: str
    results: list[ExerciseResult]
    problems: list[str] = field(default_factory=list)  # file-level notes (missing exercises...)

    @property
    def score(self) -> int:
        return sum(r.earned for r in self.results)

    @property
    def max_score(self) -> int:
        return sum(r.points for r in self.results)

    def text(self, verbose: bool = False) -> str:
        lines = [f"grading {self.path} (lesson {self.lesson_id})"]
        lines += [f"  note: {p}" for p in self.problems]
        for r in self.results:
            n_ok = sum(p.passed for p in r.probes)
            verdict = "PASS" if r.passed else "FAIL"
            lines.append(f"  [{verdict}] {r.name}: {r.earned}/{r.points} point(s), {n_ok}/{len(r.probes)} probes "
                         f"passed ({r.seconds:.1f} s)")
            if r.error:
                lines.append(f"         reason: {r.error}")
            for p in r.probes:
                if not p.passed:
                    lines.append(f"         probe '{p.name}' failed: {p.detail}")
                elif verbose:
                    lines.append(f"         probe '{p.name}' ok: {p.detail}")
        pct = 100.0 * self.score / self.max_score if self.max_score else 0.0
        lines.append(f"score: {self.score}/{self.max_score} ({pct:.0f}%)")
        return "\n".join(lines)

    def to_dict(self) -> dict:
        return {"path": str(self.path), "lesson": self.lesson_id, "score": self.score, "max_score": self.max_score,
                "problems": self.problems,
                "exercises": [{"name": r.name, "passed": r.passed, "points": r.points, "earned": r.earned,
                               "error": r.error, "seconds": r.seconds,
                               "probes": [{"name": p.name, "passed": p.passed, "detail": p.detail} for p in r.probes]}
                              for r in self.results]}


class GradingTimeout(Exception):
    pass


@contextmanager
def _time_limit(seconds: float):
    """SIGALRM-based limit (main thread on POSIX); elsewhere no limit."""
    usable = hasattr(signal, "SIGALRM") and threading.current_thread() is threading.main_thread()
    if not usable or seconds <= 0:
        yield
        return

    def on_alarm(signum, frame):
        raise GradingTimeout(f"took longer than {seconds:g} s (an endless loop?)")

    previous = signal.signal(signal.SIGALRM, on_alarm)
    signal.setitimer(signal.ITIMER_REAL, seconds)
    try:
        yield
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, previous)


def exercises_for(lesson_id: str) -> tuple[Exercise, ...]:
    if lesson_id not in GRADER_MODULES:
        raise LessonLoadError(f"no grader for lesson '{lesson_id}'; known lessons: {', '.join(GRADER_MODULES)}")
    return importlib.import_module(GRADER_MODULES[lesson_id]).EXERCISES


def _describe_exception(exc: BaseException, path: Path) -> str:
    if isinstance(exc, NotImplementedError):
        return f"not done yet (NotImplementedError: {exc})"
    # the innermost frame in the student's file, if any
    frames = [f for f in traceback.extract_tb(exc.__traceback__) if f.filename == str(path)]
    where = f" (line {frames[-1].lineno}: {frames[-1].line})" if frames else ""
    return f"raised {type(exc).__name__}: {exc}{where}"


def grade_exercise(exercise: Exercise, lesson: LoadedLesson) -> ExerciseResult:
    result = ExerciseResult(exercise.name, exercise.points)
    fn = lesson.function(exercise.name)
    if fn is None:
        result.error = f"function '{exercise.name}' not found in {lesson.path.name} (do not rename it)"
        return result
    t0 = time.perf_counter()
    try:
        with _time_limit(exercise.time_limit_s):
            for probe in exercise.grade(fn):
                result.probes.append(probe)
    except GradingTimeout as exc:
        result.error = f"timed out: {exc}"
    except Exception as exc:  # the student's code failed inside a probe
        result.error = _describe_exception(exc, lesson.path)
    result.seconds = time.perf_counter() - t0
    return result


def grade_file(path: str | Path, lesson_id: str | None = None, only: Iterable[str] | None = None) -> LessonReport:
    """Grade every exercise of the lesson file at `path` (or only the named ones)."""
    lesson = load_lesson(path)
    lesson_id = lesson_id or lesson.lesson_id
    if lesson_id is None:
        raise LessonLoadError(f"{path}: cannot tell which lesson this is (no LESSON_ID = \"...\" line and the "
                              "file name does not start with NN_name); pass the lesson id")
    exercises = exercises_for(lesson_id)
    wanted = set(only) if only else None
    if wanted:
        unknown = wanted - {e.name for e in exercises}
        if unknown:
            raise LessonLoadError(f"lesson {lesson_id} has no exercise {', '.join(sorted(unknown))}; it has "
                                  f"{', '.join(e.name for e in exercises)}")
    problems = []
    marked = {r.name for r in lesson.regions}
    for e in exercises:
        if e.name not in marked:
            problems.append(f"no '# BEGIN EXERCISE {e.name}' region in the file (graded anyway if the function exists)")
    results = [grade_exercise(e, lesson) for e in exercises if wanted is None or e.name in wanted]
    return LessonReport(Path(path), lesson_id, results, problems)


__all__ = ["Exercise", "ExerciseResult", "LessonReport", "GRADER_MODULES", "grade_file", "grade_exercise",
           "exercises_for"]
