"""mkdocs hook: one page per lesson, rendered from lessons/NN_name.py (py:percent), with its figures.

The lessons are the source: each page is generated at build time (nothing generated is committed).
Markdown cells become the page's text, code cells become Python blocks, and after a code cell that
draws a figure (`runtime.show(fig, LESSON_ID, "stem")`, or writes an animation's .gif) comes that
figure, read from the folder the lessons write to (`RECON_LESSON_FIGURES`, default runs/lessons;
`make docs` fills it by running each lesson short and headless). A lesson without figures is a
warning, so a strict build (`mkdocs build --strict`) fails rather than publish a page without them.
"""

from __future__ import annotations

import logging
import os
import re
from pathlib import Path

import jupytext
from mkdocs.structure.files import File, Files

log = logging.getLogger("mkdocs.hooks.lessons")

ROOT = Path(__file__).resolve().parents[2]
LESSON_DIR = ROOT / "lessons"
#: Where the generated pages live in the site: docs/lessons/NN_name.md is the lesson's summary page,
#: lessons/code/NN_name.md the lesson itself.
PAGE_DIR = "lessons/code"
QUOTED = re.compile(r"""["']([A-Za-z0-9_\-]+)(?:\.(?:png|gif))?["']""")


def figure_root() -> Path:
    root = Path(os.environ.get("RECON_LESSON_FIGURES", ROOT / "runs" / "lessons"))
    return root if root.is_absolute() else ROOT / root


def lesson_files() -> list[Path]:
    return sorted(LESSON_DIR.glob("[0-9][0-9]_*.py"))


def render(lesson: Path, figures: dict[str, str]) -> tuple[str, list[str]]:
    """The page's Markdown and the figure stems it shows, in order."""
    nb = jupytext.read(lesson, fmt="py:percent")
    parts = [
        (
            f'!!! note "Generated from `lessons/{lesson.name}`"\n'
            f"    Run it as a script (`.venv/bin/python lessons/{lesson.name}`) or open it as a notebook "
            f"(`make notebooks`, then `.venv/bin/jupyter lab lessons/`). The figures below come from a short "
            f"headless run (`RECON_LESSON_TEST=1`).\n"
        )
    ]
    shown: list[str] = []
    for cell in nb.cells:
        source = cell.source.strip("\n")
        if not source:
            continue
        if cell.cell_type == "markdown":
            parts.append(source)
            continue
        parts.append(f"```python\n{source}\n```")
        if "runtime.show(" not in source and ".gif" not in source:
            continue
        named = [s for s in dict.fromkeys(QUOTED.findall(source)) if s in figures and s not in shown]
        for stem in named:
            parts.append(f"![{stem}]({figures[stem]})")
            shown.append(stem)
    return "\n\n".join(parts) + "\n", shown


def on_files(files: Files, config) -> Files:
    root = figure_root()
    for lesson in lesson_files():
        stem = lesson.stem
        fig_dir = root / stem
        pngs = sorted([*fig_dir.glob("*.png"), *fig_dir.glob("*.gif")]) if fig_dir.is_dir() else []
        figures = {p.stem: f"../figures/{stem}/{p.name}" for p in pngs}
        page, shown = render(lesson, figures)
        files.append(File.generated(config, f"{PAGE_DIR}/{stem}.md", content=page))
        for p in pngs:
            if p.stem in shown:
                files.append(File.generated(config, f"lessons/figures/{stem}/{p.name}", abs_src_path=str(p)))
        if not pngs:
            log.warning("lesson %s: no figures in %s (run `make lessons` or `make docs`)", stem, fig_dir)
        elif not shown:
            log.warning("lesson %s: none of the figures in %s is named by a code cell", stem, fig_dir)
    return files
