"""`recon lessons ...` and `recon grade ...`: the lesson tooling on the command line.

    recon lessons list                        the lessons, their exercises and points
    recon lessons export DIR [--force]        write the student versions (stubs in place of solutions)
    recon grade SUBMISSION... [--jobs N] [--out DIR] [--csv FILE] [--json] [--verbose]
                [--time-limit S] [--cpu-limit S] [--memory-mb MB] [--seed N] [--student-id ID]

A SUBMISSION is a lesson file (.py or .ipynb) or a folder of them. `recon grade` exits 0 when
every submission earns full marks, 1 when some exercise fails, 3 when some submission did not
run (a syntax error, a kill at a limit, an exit, a crash, a refused library solution), 2 on a
usage error.
"""

from __future__ import annotations

import json
import os
from pathlib import Path


def register(subparsers) -> None:
    p = subparsers.add_parser("lessons", help="the lessons: list them, export the student version")
    sub = p.add_subparsers(dest="lessons_command", required=True)
    q = sub.add_parser("list", help="list the lessons with their exercises")
    q.set_defaults(func=cmd_list)
    q = sub.add_parser("export", help="write the student version of every lesson into DIR")
    q.add_argument("dir", help="destination folder (created)")
    q.add_argument("--force", action="store_true", help="overwrite files in DIR that differ (a student's work)")
    q.add_argument("--from", dest="source", help="lessons folder to export (default: this checkout's lessons/)")
    q.set_defaults(func=cmd_export)

    p = subparsers.add_parser("grade", help="autograde submissions (lesson files or folders), isolated, in parallel")
    p.add_argument(
        "submissions",
        nargs="+",
        metavar="SUBMISSION",
        help="lesson files (e.g. submissions/alice/03_linear_mpc.py, .py or .ipynb) or folders of them",
    )
    p.add_argument("--lesson", help="lesson id if the file names do not say it (e.g. 03_linear_mpc)")
    p.add_argument(
        "--exercise", action="append", default=[], metavar="NAME", help="grade only this exercise (repeatable)"
    )
    p.add_argument("--student-id", help="the student id of a single submission (default: from the folder name)")
    p.add_argument(
        "--id-from",
        default="auto",
        choices=("auto", "folder", "file"),
        help="where student ids come from: the folder name, the file stem, or auto (the folder unless "
        "several submissions share it)",
    )
    p.add_argument(
        "-j", "--jobs", type=int, default=None, help=f"parallel workers (default: the core count, {os.cpu_count()})"
    )
    p.add_argument(
        "--time-limit",
        type=float,
        default=60.0,
        metavar="S",
        help="wall-clock seconds per exercise before the child is killed (default 60)",
    )
    p.add_argument(
        "--cpu-limit",
        type=float,
        default=None,
        metavar="S",
        help="CPU seconds per exercise (RLIMIT_CPU; default: the time limit)",
    )
    p.add_argument(
        "--memory-mb",
        type=int,
        default=2048,
        metavar="MB",
        help="address-space limit per exercise in MiB (RLIMIT_AS; default 2048)",
    )
    p.add_argument(
        "--seed",
        type=int,
        default=None,
        help="seed of the probes' random inputs (default: the published probes); keep yours private",
    )
    p.add_argument(
        "--run-as",
        default="auto",
        metavar="USER",
        help="when run as root, run the children as USER ('auto': nobody, if it can reach Python; 'none': stay root)",
    )
    p.add_argument("--out", metavar="DIR", help="write one JSON record per submission and gradebook.csv into DIR")
    p.add_argument("--csv", metavar="FILE", help="write the gradebook CSV to FILE")
    p.add_argument(
        "--gradescope", metavar="FILE", help="write Gradescope's results.json for the (single) submission to FILE"
    )
    p.add_argument("--json", action="store_true", help="print the records as JSON (one object, or a list)")
    p.add_argument("--verbose", action="store_true", help="list every failed probe and the probes that passed")
    p.set_defaults(func=cmd_grade)


def cmd_list(args) -> int:
    from sandbox.grading.export import lesson_files
    from sandbox.grading.grader import GRADER_MODULES, exercises_for
    from sandbox.grading.regions import find_regions

    try:
        files = lesson_files()
    except ValueError as exc:
        from sandbox.cli import CLIError

        raise CLIError(str(exc)) from exc
    for path in files:
        regions = [r.name for r in find_regions(path.read_text(), str(path))]
        graded = {e.name: e.points for e in exercises_for(path.stem)} if path.stem in GRADER_MODULES else {}
        listed = ", ".join(f"{n} ({graded.get(n, '?')} pt)" for n in regions)
        print(f"{path.stem:<16} {listed}")
    return 0


def cmd_export(args) -> int:
    from sandbox.cli import CLIError
    from sandbox.grading.export import ExportError, export_lessons
    from sandbox.grading.regions import RegionError

    try:
        written = export_lessons(args.dir, Path(args.source) if args.source else None, force=args.force)
    except (ExportError, RegionError) as exc:
        raise CLIError(str(exc)) from exc
    for item in written:
        what = f"{len(item.exercises)} exercise(s): {', '.join(item.exercises)}" if item.exercises else "copied"
        print(f"{item.path}  ({what}{', unchanged' if item.unchanged else ''})")
    print(f"student version in {args.dir}/; grade a file with: recon grade {Path(args.dir) / written[0].path.name}")
    return 0


def _limits(args):
    from sandbox.cli import CLIError
    from sandbox.grading.isolation import Limits

    run_as = None if str(args.run_as).lower() == "none" else args.run_as
    try:
        return Limits(
            wall_s=args.time_limit, cpu_s=args.cpu_limit, memory_mb=args.memory_mb, seed=args.seed, run_as=run_as
        ).validate()
    except ValueError as exc:
        raise CLIError(
            str(exc)
            .replace("Limits.wall_s", "--time-limit")
            .replace("Limits.cpu_s", "--cpu-limit")
            .replace("Limits.memory_mb", "--memory-mb")
            .replace("Limits.run_as", "--run-as")
        ) from None


def cmd_grade(args) -> int:
    import sys

    from sandbox.cli import CLIError
    from sandbox.grading import batch
    from sandbox.grading.grader import exercises_for
    from sandbox.grading.loader import LessonLoadError

    os.environ.setdefault("MPLBACKEND", "Agg")
    if args.jobs is not None and args.jobs < 1:
        raise CLIError(f"--jobs must be at least 1, got {args.jobs}")
    limits = _limits(args)
    try:
        subs = batch.find_submissions(args.submissions, args.id_from, args.student_id, args.lesson)
    except ValueError as exc:
        raise CLIError(str(exc)) from None
    if args.lesson or args.exercise:  # usage errors first, before any child starts
        try:
            names = {e.name for e in exercises_for(args.lesson)} if args.lesson else None
        except LessonLoadError as exc:
            raise CLIError(str(exc)) from None
        if names is not None and set(args.exercise) - names:
            raise CLIError(
                f"lesson {args.lesson} has no exercise {', '.join(sorted(set(args.exercise) - names))}; "
                f"it has {', '.join(sorted(names))}"
            )
    if args.gradescope and len(subs) != 1:
        raise CLIError(f"--gradescope writes one submission's results.json; {len(subs)} submissions were given")
    single = len(subs) == 1
    if single:  # one file: a usage error (unknown lesson or exercise) is reported as such
        from sandbox.grading.grader import grade_file

        try:
            reports = [
                grade_file(
                    subs[0].path,
                    lesson_id=args.lesson,
                    only=args.exercise or None,
                    limits=limits,
                    student_id=subs[0].student_id,
                )
            ]
        except LessonLoadError as exc:
            raise CLIError(str(exc)) from exc
    else:

        def progress(done, total, report):
            print(batch.progress_line(done, total, report), file=sys.stderr, flush=True)

        reports = batch.grade_batch(
            subs, jobs=args.jobs, limits=limits, lesson_id=args.lesson, only=args.exercise or None, progress=progress
        )
    if args.json:
        records = [r.to_dict() for r in reports]
        print(json.dumps(records[0] if single else records, indent=2))
    elif single:
        print(reports[0].text(verbose=args.verbose))
    else:
        _header, rows = batch.gradebook_rows(reports)
        width = max(len(r["student"]) for r in rows)
        for row in rows:
            print(
                f"{row['student']:<{width}}  {row['lesson']:<17} {row['points']:>3}/{row['max']:<3} "
                f"{row['status']:<8} {row['reason'][:90]}"
            )
        n_ran = sum(r.ran for r in reports)
        print(
            f"{len(reports)} submissions: {sum(r.status == 'pass' for r in reports)} full marks, "
            f"{len(reports) - n_ran} did not run"
        )
    if args.out:
        written = batch.write_records(reports, args.out)
        book = batch.write_gradebook(reports, Path(args.out) / "gradebook.csv")
        print(f"{len(written)} record(s) and {book} written", file=sys.stderr)
    if args.csv:
        print(f"gradebook: {batch.write_gradebook(reports, args.csv)}", file=sys.stderr)
    if args.gradescope:
        Path(args.gradescope).write_text(json.dumps(batch.gradescope_results(reports[0]), indent=2))
    if not all(r.ran for r in reports):
        return 3
    return 0 if all(r.status == "pass" for r in reports) else 1
