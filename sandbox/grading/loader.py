"""Load a lesson's exercise functions without running the lesson.

The file is parsed with `ast`; only the side-effect-free top level is executed: imports,
function and class definitions, and assignments of plain literals (such as LESSON_ID). The
lesson's simulations, figures and assertions (the other top-level statements) never run.
So an exercise function may use its arguments, the lesson's imports and the lesson's other
functions, but not variables computed by the lesson's cells.
"""

from __future__ import annotations

import ast
import json
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from sandbox.grading.regions import Region, RegionError, find_regions

_KEEP = (ast.Import, ast.ImportFrom, ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)


class LessonLoadError(ValueError):
    """The lesson file cannot be read or parsed; the message says where and why."""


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
    for node in tree.body:
        if isinstance(node, ast.Assign) and any(isinstance(t, ast.Name) and t.id == "LESSON_ID" for t in node.targets):
            try:
                value = ast.literal_eval(node.value)
            except ValueError:
                continue
            if isinstance(value, str):
                return value
    match = re.match(r"^(\d\d_[a-z0-9_]+)$", path.stem)
    return match.group(1) if match else None


def read_source(path: str | Path) -> str:
    """The Python text of a lesson file: a .py as is; a .ipynb's code cells joined as
    py:percent cells (markdown cells dropped: the exercise regions live in code cells)."""
    path = Path(path)
    try:
        text = path.read_text()
    except (OSError, UnicodeDecodeError) as exc:
        raise LessonLoadError(f"cannot read {path}: {getattr(exc, 'strerror', None) or exc}") from None
    if path.suffix != ".ipynb":
        return text
    try:
        cells = json.loads(text)["cells"]
        code = [
            "".join(c["source"]) if isinstance(c["source"], list) else str(c["source"])
            for c in cells
            if c.get("cell_type") == "code"
        ]
    except (ValueError, KeyError, TypeError) as exc:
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
    return "\n".join(lines) + "\n"


def load_lesson(path: str | Path) -> LoadedLesson:
    """Read, parse and define the lesson's functions (imports and literals included)."""
    path = Path(path)
    text = read_source(path)
    try:
        tree = ast.parse(text, filename=str(path))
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


__all__ = ["LoadedLesson", "LessonLoadError", "load_lesson", "lesson_id_of", "read_source"]
