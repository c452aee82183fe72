"""Session-wide test set-up: nothing the tests run writes outside a temporary folder.

Before any test module is imported (so before matplotlib reads its configuration), every
folder the code under test would otherwise take from the user's home or the working directory
is pointed into one temporary folder for the session, removed when the session ends:

    RECON_CACHE_DIR        compiled NMPC stage functions (default ~/.cache/recon); a cold cache
                           each session, so the suite's time does not depend on what an earlier
                           run or `recon bench` left there
    MPLCONFIGDIR           matplotlib's configuration and font cache (default ~/.config/matplotlib
                           and ~/.cache/matplotlib)
    RECON_LESSON_FIGURES   figures a lesson writes through `sandbox.grading.runtime.show`
                           (default runs/lessons/ under the working directory)
    MPLBACKEND             Agg, headless

Set RECON_TEST_CACHE_DIR=FOLDER to keep the compile cache in FOLDER across sessions (a warm
cache for the edit loop; CI never sets it).

Subprocesses (the lessons run as scripts) inherit the same environment. Tests that write a
run, a comparison or a bench pass `--out` under pytest's `tmp_path`; the CLI's `runs/`
defaults are not used by any test.
"""

from __future__ import annotations

import os
import shutil
import tempfile
from pathlib import Path

import pytest

#: The environment variables pointed into the session's temporary folder, each its own subfolder.
SESSION_DIRS = {
    "RECON_CACHE_DIR": "compile-cache",
    "MPLCONFIGDIR": "matplotlib",
    "RECON_LESSON_FIGURES": "lesson-figures",
}

#: Opt-in for the edit loop: a folder the compile cache persists in across sessions (CI never
#: sets it; the suite's figures in docs are measured without it).
KEEP_CACHE_ENV = "RECON_TEST_CACHE_DIR"

_session_root: Path | None = None
_saved_env: dict[str, str | None] = {}


def pytest_configure(config: pytest.Config) -> None:
    """Create the session folder and point the environment at it (runs before collection)."""
    global _session_root
    _session_root = Path(tempfile.mkdtemp(prefix="recon-tests-"))
    for name in (*SESSION_DIRS, "MPLBACKEND"):
        _saved_env[name] = os.environ.get(name)
    for name, sub in SESSION_DIRS.items():
        folder = _session_root / sub
        folder.mkdir()
        os.environ[name] = str(folder)
    if os.environ.get(KEEP_CACHE_ENV):  # the developer's opt-in warm cache for the edit loop
        # absolute: the lessons run as subprocesses in another working directory
        os.environ["RECON_CACHE_DIR"] = str(Path(os.environ[KEEP_CACHE_ENV]).expanduser().resolve())
    os.environ["MPLBACKEND"] = "Agg"


def pytest_unconfigure(config: pytest.Config) -> None:
    """Restore the environment and remove the session folder."""
    for name, value in _saved_env.items():
        if value is None:
            os.environ.pop(name, None)
        else:
            os.environ[name] = value
    if _session_root is not None:
        shutil.rmtree(_session_root, ignore_errors=True)


def pytest_report_header(config: pytest.Config) -> str:
    """Say where the session's compile cache is, so a slow first NMPC test is not a surprise."""
    if os.environ.get(KEEP_CACHE_ENV):
        return f"recon: compile cache {os.environ['RECON_CACHE_DIR']} (kept, from ${KEEP_CACHE_ENV})"
    return f"recon: compile cache {os.environ.get('RECON_CACHE_DIR')} (cold, removed after the session)"


@pytest.fixture(autouse=True)
def _close_figures():
    """Close every matplotlib figure a test left open (pyplot keeps them, and a later test that
    draws a run's dozen figures would pass matplotlib's 20-figure warning)."""
    yield
    import sys

    if "matplotlib.pyplot" in sys.modules:
        sys.modules["matplotlib.pyplot"].close("all")
