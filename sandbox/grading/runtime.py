"""What a lesson needs at run time: the test-mode switch, the GUI switch, figure output.

    RECON_LESSON_TEST=1   short and headless: fewer steps, no GUI, Agg, figures written only
    RECON_GUI=1           open the PyBullet GUI (ignored in test mode; needs a display)

A lesson reads `TEST_MODE = test_mode()` once at the top and scales its run lengths with it;
`show(fig, stem)` writes the figure to runs/lessons/<lesson>/<stem>.png and, in a notebook,
displays it inline.
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

TEST_MODE_ENV = "RECON_LESSON_TEST"
GUI_ENV = "RECON_GUI"
FIGURE_DIR_ENV = "RECON_LESSON_FIGURES"
#: Where lesson figures land unless RECON_LESSON_FIGURES says otherwise (runs/ is not committed).
DEFAULT_FIGURE_ROOT = Path("runs") / "lessons"


def _flag(name: str) -> bool:
    return os.environ.get(name, "").strip().lower() in ("1", "true", "yes", "on")


def test_mode() -> bool:
    """True when the lesson must run short and headless (RECON_LESSON_TEST=1)."""
    return _flag(TEST_MODE_ENV)


def gui() -> bool:
    """True when the student asked for the PyBullet GUI (RECON_GUI=1) outside test mode."""
    return _flag(GUI_ENV) and not test_mode()


def in_notebook() -> bool:
    return "ipykernel" in sys.modules


def figure_dir(lesson_id: str) -> Path:
    root = Path(os.environ.get(FIGURE_DIR_ENV, DEFAULT_FIGURE_ROOT))
    return root / lesson_id


def show(fig, lesson_id: str, stem: str) -> Path:
    """Save `fig` as PNG under figure_dir(lesson_id); display it inline in a notebook; return the path."""
    from sandbox.plots import save_figure

    if in_notebook() and not test_mode():
        from IPython.display import display

        display(fig)
    return save_figure(fig, figure_dir(lesson_id) / stem, formats=("png",))[0]


__all__ = ["TEST_MODE_ENV", "GUI_ENV", "test_mode", "gui", "in_notebook", "figure_dir", "show"]
