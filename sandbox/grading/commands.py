"""`recon lessons ...` and `recon grade ...`: the lesson tooling on the command line.

    recon lessons list                        the lessons, their exercises and points
    recon lessons export DIR [--force]        write the student versions (stubs in place of solutions)
    recon grade LESSON_FILE [--exercise NAME] [--lesson ID] [--json] [--verbose]

`recon grade` exits 0 when every exercise passes, 1 when any fails, 2 on a usage error.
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

    p = subparsers.add_parser("grade", help="autograde the exercises of a lesson file")
    p.add_argument("lesson_file", help="a lesson file, e.g. the student's 03_linear_mpc.py")
    p.add_argument("--lesson", help="lesson id if the file name does not say it (e.g. 03_linear_mpc)")
    p.add_argument("--exercise", action="append", default=[], metavar="NAME", help="grade only this exercise (repeatable)")
    p.add_argument("--json", action="store_true", help="print the report as JSON")
    p.add_argument("--verbose", action="store_true", help="also list the probes that passed")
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


def cmd_grade(args) -> int:
    from sandbox.cli import CLIError
    from sandbox.grading.grader import grade_file
    from sandbox.grading.loader import LessonLoadError
    from sandbox.grading.regions import RegionError

    os.environ.setdefault("MPLBACKEND", "Agg")
    path = Path(args.lesson_file)
    if not path.is_file():
        raise CLIError(f"lesson file not found: {path}")
    try:
        report = grade_file(path, lesson_id=args.lesson, only=args.exercise or None)
    except (LessonLoadError, RegionError) as exc:
        raise CLIError(str(exc)) from exc
    print(json.dumps(report.to_dict(), indent=2) if args.json else report.text(verbose=args.verbose))
    return 0 if report.score == report.max_score else 1
