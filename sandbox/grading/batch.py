"""Grade many submissions: student ids, parallel workers, one record each, a gradebook.

    subs = find_submissions(["submissions/"])            # or a list of files
    reports = grade_batch(subs, jobs=2, limits=Limits(wall_s=60))
    write_gradebook(reports, "gradebook.csv")

Every submission gets a record, including a file that does not parse, does not say its lesson,
or whose child is killed: `LessonReport.status` says which ("pass", "fail", or a did-not-run
status of `grader.STATUSES`). Each worker is a thread that waits on its submission's child
processes, so `jobs` children run at once; each busy worker has a grading server of its own
(`isolation`), which forks those children. The judging of a submission (the probes, in this
process) is done by one more thread, so a worker starts its next child as soon as the last one
ends: the children's slots do not wait for the judging (it depends only on what the children
sent, so the results are those of `grade_file`).
"""

from __future__ import annotations

import ast
import csv
import json
import os
from collections.abc import Callable, Iterable, Sequence
from concurrent.futures import FIRST_COMPLETED, Future, ThreadPoolExecutor, wait
from dataclasses import dataclass
from pathlib import Path

from sandbox.grading.grader import (
    ExerciseResult,
    LessonReport,
    collect_file,
    exercises_for,
    grade_file,
    prepare_references,
)
from sandbox.grading.loader import LessonLoadError, lesson_id_of, parse, read_source

#: Submission files a folder is searched for (a notebook is graded like its .py twin).
SUBMISSION_SUFFIXES = (".py", ".ipynb")
ID_SOURCES = ("auto", "folder", "file")


@dataclass(frozen=True)
class Submission:
    path: Path
    student_id: str


def student_id_for(path: Path, source: str = "auto", siblings: int = 1) -> str:
    """The student id of a submission file.

    "folder": the parent folder's name (submissions/alice/03_linear_mpc.py -> alice);
    "file": the file's stem (submissions/alice.py -> alice);
    "auto": the folder, unless several submissions share that folder (then the file stem).
    """
    if source not in ID_SOURCES:
        raise ValueError(f"unknown student-id source {source!r}; choose one of: {', '.join(ID_SOURCES)}")
    use_folder = source == "folder" or (source == "auto" and siblings <= 1)
    name = path.resolve().parent.name if use_folder else path.stem
    return name or path.stem


def find_submissions(
    paths: Sequence[str | Path], id_source: str = "auto", student_id: str | None = None, lesson_id: str | None = None
) -> list[Submission]:
    """Files and folders -> submissions (a folder: every .py / .ipynb below it that names a
    lesson in its file name, or every one when `lesson_id` is given). Raises ValueError for a
    path that does not exist or a folder holding no submission."""
    files: list[Path] = []
    for raw in paths:
        p = Path(raw)
        if p.is_dir():
            found = sorted(
                q
                for q in p.rglob("*")
                if q.suffix in SUBMISSION_SUFFIXES
                and q.is_file()
                and ".ipynb_checkpoints" not in q.parts
                and (lesson_id or q.name[:2].isdigit())
            )
            if not found:
                raise ValueError(f"no submission (NN_name.py or .ipynb) found under {p}")
            files += found
        elif p.is_file():
            files.append(p)
        else:
            raise ValueError(f"submission not found: {p}")
    if student_id is not None and len(files) != 1:
        raise ValueError(
            f"--student-id names one submission; {len(files)} were given (ids come from the folder or "
            "file names otherwise)"
        )
    per_folder: dict[Path, int] = {}
    for f in files:
        per_folder[f.resolve().parent] = per_folder.get(f.resolve().parent, 0) + 1
    return [Submission(f, student_id or student_id_for(f, id_source, per_folder[f.resolve().parent])) for f in files]


def _failed_report(sub: Submission, lesson_id: str | None, why: str, status: str = "load") -> LessonReport:
    result = ExerciseResult("(file)", 0, error=why, status=status)
    report = LessonReport(sub.path, lesson_id or "?", [result], student_id=sub.student_id)
    report.problems.append(why)
    return report


def grade_one(sub: Submission, limits=None, lesson_id: str | None = None, only=None) -> LessonReport:
    """One submission's record; never raises for a problem of the submission itself."""
    try:
        return grade_file(sub.path, lesson_id=lesson_id, only=only, limits=limits, student_id=sub.student_id)
    except LessonLoadError as exc:
        return _failed_report(sub, lesson_id, str(exc), exc.status)


def _collect_one(
    sub: Submission, judges: ThreadPoolExecutor, limits, lesson_id: str | None, only
) -> LessonReport | Future:
    """A worker's part of `grade_one`: the children; the judging is queued on `judges` (its
    future is returned), or the finished record when the file could not be graded at all."""
    try:
        finish = collect_file(sub.path, lesson_id=lesson_id, only=only, limits=limits, student_id=sub.student_id)
    except LessonLoadError as exc:
        return _failed_report(sub, lesson_id, str(exc), exc.status)
    return judges.submit(finish)


def _prepare(lesson_ids: list[str], seed: int | None) -> None:
    """The references of the lessons the batch will judge, computed by the judging thread while
    the workers' grading servers start (else the first judging would wait for them)."""
    for lesson in lesson_ids:
        try:
            prepare_references(lesson, seed)
        except LessonLoadError:  # not a lesson after all: its submissions say so themselves
            continue


def _tail_parts(sub: Submission, lesson_id: str | None, only) -> list[list[str]] | None:
    """The exercises of one of a batch's last submissions, one child each (None: keep the
    submission in one child: its lesson unknown, or a single exercise)."""
    try:
        tree = parse(read_source(sub.path), str(sub.path))
        lesson = lesson_id or lesson_id_of(tree, sub.path)
        names = [e.name for e in exercises_for(lesson)] if lesson else []
    except (LessonLoadError, SyntaxError, ValueError):  # the whole file's record says why
        return None
    if only and not set(only) <= set(names):  # an unknown exercise: refused for the whole file
        return None
    names = [n for n in names if not only or n in only]
    return [[n] for n in names] if len(names) > 1 else None


def merge_reports(parts: Sequence[LessonReport], order: Sequence[str]) -> LessonReport:
    """One submission's report from reports of some of its exercises each (`order`: the
    lesson's exercise names); the file's notes are the same in each part."""
    for p in parts:
        if any(r.name == "(file)" for r in p.results):  # the file itself could not be graded
            return p
    first = parts[0]
    results = sorted(
        (r for p in parts for r in p.results), key=lambda r: order.index(r.name) if r.name in order else -1
    )
    report = LessonReport(first.path, first.lesson_id, results, list(first.problems), student_id=first.student_id)
    report.seconds = sum(p.seconds for p in parts)
    return report


def grade_batch(
    subs: Iterable[Submission],
    jobs: int | None = None,
    limits=None,
    lesson_id: str | None = None,
    only=None,
    progress: Callable[[int, int, LessonReport], None] | None = None,
) -> list[LessonReport]:
    """Grade every submission with `jobs` parallel workers (default: the core count); the
    reports come back in the submissions' order; `progress(done, total, report)` after each.

    With more than one worker, each of the last `jobs` submissions of the queue is graded one
    exercise per child (as a child that dies in an exercise is followed by one per remaining
    exercise): the workers then run out of work together, not one of them finishing a whole
    submission alone (the time a batch of 20 lost at its end was one whole submission's). The
    records are those of one child per submission: each exercise is judged on its own.
    """
    subs = list(subs)
    jobs = max(1, int(jobs or os.cpu_count() or 1))
    reports: list[LessonReport | None] = [None] * len(subs)
    done = 0
    pool = ThreadPoolExecutor(max_workers=jobs)  # the workers: each waits on one child at a time
    judges = ThreadPoolExecutor(max_workers=1)  # the judging, off the workers' way
    # the lessons, as the file names say (a file's LESSON_ID line may differ: a guess suffices)
    guessed = [lesson_id or lesson_id_of(ast.Module([], []), s.path) for s in subs]
    judges.submit(_prepare, [g for g in dict.fromkeys(guessed) if g], getattr(limits, "seed", None))
    # the queue, in the given order: (submission, its exercises in this task: None for all)
    tasks: list[tuple[int, list[str] | None]] = []
    split: dict[int, list[str]] = {}  # submission -> its exercises, graded one per task
    for i, sub in enumerate(subs):
        parts = _tail_parts(sub, lesson_id, only) if jobs > 1 and i >= len(subs) - jobs else None
        if parts is None:
            tasks.append((i, list(only) if only else None))
        else:
            split[i] = [p[0] for p in parts]
            tasks += [(i, p) for p in parts]
    partial: dict[int, list[LessonReport]] = {}
    try:
        pending: dict[Future, int] = {
            pool.submit(_collect_one, subs[i], judges, limits, lesson_id, part): i for i, part in tasks
        }
        while pending:
            finished, _ = wait(pending, return_when=FIRST_COMPLETED)
            for fut in finished:
                i = pending.pop(fut)
                result = fut.result()
                if isinstance(result, Future):  # collected; its judging is queued
                    pending[result] = i
                    continue
                if i in split:
                    partial.setdefault(i, []).append(result)
                    if len(partial[i]) < len(split[i]):
                        continue
                    result = merge_reports(partial.pop(i), split[i])
                reports[i] = result
                done += 1
                if progress is not None:
                    progress(done, len(subs), result)
    except BaseException:
        # Ctrl-C (or a failure of the grader itself): the queued submissions are not started;
        # the running ones end within their limits
        pool.shutdown(wait=True, cancel_futures=True)
        judges.shutdown(wait=True, cancel_futures=True)
        raise
    pool.shutdown(wait=True)
    judges.shutdown(wait=True)
    return [r for r in reports if r is not None]


def gradebook_rows(reports: Sequence[LessonReport]) -> tuple[list[str], list[dict]]:
    """Header and rows: one row per submission, one column per exercise (its points earned)."""
    exercises: list[str] = []
    for r in reports:
        for e in r.results:
            if e.name != "(file)" and e.name not in exercises:
                exercises.append(e.name)
    header = ["student", "lesson", *exercises, "points", "max", "status", "seconds", "reason", "file"]
    rows = []
    for r in reports:
        row = {
            "student": r.student_id,
            "lesson": r.lesson_id,
            "points": r.score,
            "max": r.max_score,
            "status": r.status,
            "seconds": f"{r.seconds:.1f}",
            "file": str(r.path),
        }
        for e in r.results:
            if e.name != "(file)":
                row[e.name] = e.earned
        first = next((e for e in r.results if not e.passed), None)
        reason = (
            (
                first.error
                or (first.failed_probes[0].name + ": " + first.failed_probes[0].detail if first.failed_probes else "")
            )
            if first
            else ""
        )
        row["reason"] = f"{first.name}: {reason}"[:300] if first and reason else ""
        rows.append(row)
    return header, rows


def write_gradebook(reports: Sequence[LessonReport], path: str | Path) -> Path:
    header, rows = gradebook_rows(reports)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "w", newline="", encoding="utf-8", errors="backslashreplace") as fh:  # (undecodable file names)
        writer = csv.DictWriter(fh, fieldnames=header, restval="")
        writer.writeheader()
        writer.writerows(rows)
    return path


def write_records(reports: Sequence[LessonReport], folder: str | Path) -> list[Path]:
    """One JSON record per submission: FOLDER/<student>__<lesson>.json (names made unique)."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    written, used = [], set()
    for r in reports:
        stem = f"{_safe(r.student_id or r.path.stem)}__{_safe(r.lesson_id)}"
        name, k = stem, 1
        while name in used:
            k += 1
            name = f"{stem}_{k}"
        used.add(name)
        p = folder / f"{name}.json"
        p.write_text(json.dumps(r.to_dict(), indent=2))
        written.append(p)
    return written


def gradescope_results(report: LessonReport) -> dict:
    """Gradescope's autograder results.json for one submission (one test per exercise)."""
    tests = []
    for e in report.results:
        tests.append(
            {
                "name": e.name,
                "score": e.earned,
                "max_score": e.points,
                "status": "passed" if e.passed else "failed",
                "output": "\n".join(e.lines()),
            }
        )
    return {
        "score": report.score,
        "max_score": report.max_score,
        "execution_time": round(report.seconds, 1),
        "output": f"status: {report.status}",
        "tests": tests,
    }


def _safe(text: str) -> str:
    return "".join(c if c.isalnum() or c in "-_." else "_" for c in text) or "submission"


def progress_line(done: int, total: int, report: LessonReport) -> str:
    return (
        f"[{done}/{total}] {report.student_id or report.path.name} {report.lesson_id}: {report.score}/"
        f"{report.max_score} {report.status} ({report.seconds:.1f} s)"
    )


__all__ = [
    "Submission",
    "find_submissions",
    "student_id_for",
    "grade_one",
    "grade_batch",
    "merge_reports",
    "gradebook_rows",
    "write_gradebook",
    "write_records",
    "gradescope_results",
    "progress_line",
    "ID_SOURCES",
]
