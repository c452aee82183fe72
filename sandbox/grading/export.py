"""Write the student version of the lessons: every exercise region replaced by its stub.

`export_lessons(dest)` copies each lesson NN_name.py of the lessons folder (and its README.md)
into `dest` with `regions.student_version`. It refuses to write into the lessons folder itself
and, unless `force`, to overwrite a file that differs from what it would write (a student's
work in progress).
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path

from sandbox.grading.regions import find_regions, student_version
from sandbox.resources import lessons_dir

#: The lessons folder of this checkout (lessons/ beside sandbox/).
LESSONS_DIR = lessons_dir()  # the clone's lessons/ or the installed package's (sandbox/resources.py)
LESSON_FILE_RE = re.compile(r"^\d\d_[a-z0-9_]+\.py$")


class ExportError(ValueError):
    """The export cannot proceed; the message says why and what to do."""


@dataclass(frozen=True)
class Exported:
    path: Path
    exercises: tuple[str, ...]
    unchanged: bool  # the file was already identical


def lesson_files(source: Path | None = None) -> list[Path]:
    source = Path(source) if source is not None else LESSONS_DIR
    if not source.is_dir():
        raise ExportError(f"lessons folder not found: {source}")
    files = sorted(p for p in source.iterdir() if LESSON_FILE_RE.match(p.name))
    if not files:
        raise ExportError(f"no lesson files (NN_name.py) in {source}")
    return files


def export_lessons(dest: str | Path, source: Path | None = None, force: bool = False) -> list[Exported]:
    """Write the student versions into dest (created); returns what was written."""
    source = Path(source) if source is not None else LESSONS_DIR
    dest = Path(dest)
    if dest.resolve() == source.resolve():
        raise ExportError(f"refusing to export into the lessons folder itself ({source}): the solutions would be lost")
    files = lesson_files(source)
    plans: list[tuple[Path, str, tuple[str, ...]]] = []
    for path in files:
        text = path.read_text()
        names = tuple(r.name for r in find_regions(text, str(path)))
        plans.append((dest / path.name, student_version(text, str(path)), names))
    readme = source / "README.md"
    if readme.is_file():
        plans.append((dest / "README.md", readme.read_text(), ()))
    clobber = [p for p, text, _ in plans if p.is_file() and p.read_text() != text]
    if clobber and not force:
        raise ExportError(
            f"{len(clobber)} file(s) in {dest} differ from the student version and would be "
            f"overwritten ({', '.join(p.name for p in clobber)}); pass --force to overwrite them"
        )
    try:
        dest.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise ExportError(f"cannot create {dest}: {exc.strerror or exc}") from None
    written = []
    for path, text, names in plans:
        unchanged = path.is_file() and path.read_text() == text
        if not unchanged:
            path.write_text(text)
        written.append(Exported(path, names, unchanged))
    return written


__all__ = ["LESSONS_DIR", "export_lessons", "lesson_files", "Exported", "ExportError"]
