"""Load a lesson's exercise functions without running the lesson.

The file is parsed with `ast`; only the side-effect-free top level is executed: imports,
function and class definitions, and assignments of plain literals (such as LESSON_ID). The
lesson's simulations, figures and assertions (the other top-level statements) never run.
So an exercise function may use its arguments, the lesson's imports and the lesson's other
functions, but not variables computed by the lesson's cells.
"""

from __future__ import annotations

import ast
import io
import json
import re
import tokenize
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from sandbox.grading.regions import Region, RegionError, find_regions

_KEEP = (ast.Import, ast.ImportFrom, ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)


#: Largest lesson file read (bytes): a lesson is ~30 KB, a notebook with its figures a few MB;
#: a larger file is refused before it is read (it would be read whole, then parsed, here).
MAX_SOURCE_BYTES = 16 * 1024 * 1024
#: Largest Python text (characters, a notebook's code cells joined) parsed: 130 times the largest lesson;
#: the parser's tree of a larger one costs the grader hundreds of MB.
MAX_PYTHON_CHARS = 2_000_000


class LessonLoadError(ValueError):
    """The lesson file cannot be read or parsed; the message says where and why.

    status: the record's status (`grader.STATUSES`) when the file cannot be graded at all."""

    status = "load"


class SubmissionRefused(LessonLoadError):
    """The file is not the student's own work to grade (a link, the course's solution file)."""

    status = "refused"


def parse(text: str, filename: str) -> ast.Module:
    """ast.parse, with the parser's own limits as a SyntaxError: a file nested too deeply (a
    200 KB expression) makes it raise RecursionError or MemoryError instead."""
    try:
        return ast.parse(text, filename=filename)
    except (RecursionError, MemoryError):
        raise SyntaxError(
            "too deeply nested to parse (an expression or block nested thousands of levels)", (filename, 1, 0, "")
        ) from None


@dataclass
class LoadedLesson:
    path: Path
    lesson_id: str | None  # LESSON_ID = "..." in the file, else the NN_name file stem
    regions: list[Region]
    namespace: dict[str, Any]

    def function(self, name: str):
        fn = self.namespace.get(name)
        return fn if callable(fn) else None


def _is_literal_assign(node: ast.stmt) -> bool:
    if not isinstance(node, (ast.Assign, ast.AnnAssign)) or node.value is None:
        return False
    targets = node.targets if isinstance(node, ast.Assign) else [node.target]
    if not all(isinstance(t, ast.Name) for t in targets):  # NAME = literal only, no x[i] = ...
        return False
    try:
        ast.literal_eval(node.value)
    except ValueError:
        return False
    return True


def lesson_id_of(tree: ast.Module, path: Path) -> str | None:
    """The file's LESSON_ID = "..." line, else its NN_name file stem, else None."""
    return declared_lesson_id(tree) or named_lesson_id(path)


def named_lesson_id(path: Path) -> str | None:
    """The lesson the file name says (03_linear_mpc.py -> 03_linear_mpc), or None."""
    match = re.match(r"^(\d\d_[a-z0-9_]+)$", path.stem)
    return match.group(1) if match else None


def declared_lesson_id(tree: ast.Module) -> str | None:
    """The file's LESSON_ID = "..." line, or None."""
    for node in tree.body:
        if isinstance(node, ast.Assign) and any(isinstance(t, ast.Name) and t.id == "LESSON_ID" for t in node.targets):
            try:
                value = ast.literal_eval(node.value)
            except ValueError:
                continue
            if isinstance(value, str):
                return value
    return None


def read_source(path: str | Path) -> str:
    """The Python text of a lesson file: a .py as is; a .ipynb's code cells joined as
    py:percent cells (markdown cells dropped: the exercise regions live in code cells)."""
    path = Path(path)
    try:
        size = path.stat().st_size
        if size > MAX_SOURCE_BYTES:
            raise LessonLoadError(
                f"{path}: {size / 1e6:.1f} MB, larger than the {MAX_SOURCE_BYTES / 1e6:.0f} MB a lesson file may "
                "be (clear the notebook's outputs, or submit the .py)"
            )
        raw = path.read_bytes()
    except OSError as exc:
        raise LessonLoadError(f"cannot read {path}: {exc.strerror or exc}") from None
    try:
        # Python's own rule for source files: UTF-8 unless a coding line says otherwise
        encoding = tokenize.detect_encoding(io.BytesIO(raw).readline)[0] if path.suffix != ".ipynb" else "utf-8"
        text = raw.decode(encoding)
    except (SyntaxError, UnicodeDecodeError, LookupError) as exc:
        raise LessonLoadError(
            f"{path}: not readable as text ({exc}); save it as UTF-8 (the editor's 'encoding' menu)"
        ) from None
    if path.suffix != ".ipynb":
        return _checked_length(path, text)
    try:
        cells = json.loads(text)["cells"]
        code = [
            "".join(c["source"]) if isinstance(c["source"], list) else str(c["source"])
            for c in cells
            if c.get("cell_type") == "code"
        ]
    except (ValueError, KeyError, TypeError, RecursionError) as exc:
        raise LessonLoadError(
            f"{path}: not a readable notebook ({type(exc).__name__}: {exc}); save it again "
            "from Jupyter or submit the .py"
        ) from None
    # IPython magics and shell escapes are not Python: comment them out
    lines = [
        "# " + line if line.lstrip().startswith(("%", "!")) else line
        for cell in code
        for line in (["# %%"] + cell.splitlines() + [""])
    ]
    return _checked_length(path, "\n".join(lines) + "\n")


def _checked_length(path: Path, text: str) -> str:
    if len(text) > MAX_PYTHON_CHARS:
        raise LessonLoadError(
            f"{path}: {len(text) / 1e6:.1f} million characters of Python, more than the "
            f"{MAX_PYTHON_CHARS / 1e6:g} million a lesson file may hold (the course's lessons hold 15 000 at most)"
        )
    return text


def load_lesson(path: str | Path) -> LoadedLesson:
    """Read, parse and define the lesson's functions (imports and literals included)."""
    path = Path(path)
    text = read_source(path)
    try:
        tree = parse(text, str(path))
    except SyntaxError as exc:
        raise LessonLoadError(f"{path}:{exc.lineno}: syntax error: {exc.msg} (fix it, then grade again)") from None
    try:
        regions = find_regions(text, str(path))
    except RegionError:  # malformed markers do not stop grading (grade_file reports them)
        regions = []
    body = [node for node in tree.body if isinstance(node, _KEEP) or _is_literal_assign(node)]
    module = ast.Module(body=body, type_ignores=[])
    namespace: dict[str, Any] = {"__name__": "lesson_under_grading", "__file__": str(path)}
    try:
        exec(compile(module, str(path), "exec"), namespace)
    except Exception as exc:  # noqa: BLE001 - an import or a definition failed: say which
        raise LessonLoadError(f"{path}: defining the lesson's functions failed: {type(exc).__name__}: {exc}") from None
    return LoadedLesson(path, lesson_id_of(tree, path), regions, namespace)


__all__ = [
    "LoadedLesson",
    "LessonLoadError",
    "SubmissionRefused",
    "MAX_SOURCE_BYTES",
    "MAX_PYTHON_CHARS",
    "load_lesson",
    "lesson_id_of",
    "named_lesson_id",
    "declared_lesson_id",
    "parse",
    "read_source",
]
