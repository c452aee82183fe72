"""The lessons: the format (py:percent, maths, figures, "what to try") and a headless run of each.

A lesson asserts its own outcome (its last code cell), so a run that exits 0 and prints
"all checks passed" means its claims held. No timed assertion (speed is a benchmark's business,
not a test's): a lesson that hangs is stopped at HANG_LIMIT_S and fails.
"""

import os
import subprocess
import sys
import time
from pathlib import Path

import jupytext
import numpy as np
import pytest

from sandbox.grading.export import lesson_files
from sandbox.grading.regions import find_regions, student_version
from sandbox.grading.runtime import TEST_MODE_ENV

LESSONS = {p.stem: p for p in lesson_files()}
HANG_LIMIT_S = 300.0  # a hang guard, not a speed target
FAST = ("01_plant", "02_model", "03_linear_mpc")  # a few seconds each; the others fly longer


def run_lesson(path: Path, tmp_path: Path) -> tuple[subprocess.CompletedProcess, float]:
    env = {**os.environ, TEST_MODE_ENV: "1", "MPLBACKEND": "Agg", "RECON_LESSON_FIGURES": str(tmp_path / "figs")}
    env.pop("RECON_GUI", None)
    t0 = time.perf_counter()
    proc = subprocess.run(
        [sys.executable, str(path)], capture_output=True, text=True, env=env, cwd=tmp_path, timeout=HANG_LIMIT_S
    )
    return proc, time.perf_counter() - t0


@pytest.mark.parametrize("stem", sorted(LESSONS))
def test_lesson_format(stem):
    path = LESSONS[stem]
    text = path.read_text()
    nb = jupytext.read(path, fmt="py:percent")
    kinds = [c.cell_type for c in nb.cells]
    assert kinds.count("markdown") >= 4 and kinds.count("code") >= 4
    assert all(not c.get("outputs") for c in nb.cells if c.cell_type == "code")  # no outputs committed
    markdown = "\n".join(c.source for c in nb.cells if c.cell_type == "markdown")
    assert "$" in markdown, "no LaTeX maths"
    assert "## What to try" in markdown
    assert f'LESSON_ID = "{stem}"' in text
    assert "runtime.show(" in text, "no figure"
    assert "runtime.test_mode()" in text, "no test-mode switch"
    assert find_regions(text), "no exercise"
    assert "all checks passed" in text


@pytest.mark.parametrize("stem", FAST)
def test_fast_lessons_run_headless_and_pass_their_checks(stem, tmp_path):
    proc, _ = run_lesson(LESSONS[stem], tmp_path)
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-3000:]
    assert "all checks passed" in proc.stdout
    assert list((tmp_path / "figs" / stem).glob("*.png")), "no figure written"


@pytest.mark.slow
@pytest.mark.parametrize("stem", sorted(set(LESSONS) - set(FAST)))
def test_slow_lessons_run_headless_and_pass_their_checks(stem, tmp_path):
    test_fast_lessons_run_headless_and_pass_their_checks(stem, tmp_path)


def test_student_version_stops_at_the_first_exercise(tmp_path):
    student = tmp_path / "01_plant.py"
    student.write_text(student_version(LESSONS["01_plant"].read_text()))
    proc, _ = run_lesson(student, tmp_path)
    assert proc.returncode != 0
    assert "NotImplementedError: exercise 'allocation_matrix'" in proc.stderr


def test_lesson_9_student_version_stops_at_its_first_exercise(tmp_path):
    student = tmp_path / "09_safety.py"
    student.write_text(student_version(LESSONS["09_safety"].read_text()))
    proc, _ = run_lesson(student, tmp_path)
    assert proc.returncode != 0
    assert "NotImplementedError: exercise 'cbf_rows'" in proc.stderr


def test_lesson_5_figures_are_the_heat_law():
    """Figs. 2-4 are drawn from model.heat: check the plotted arrays at sample points against (6)-(7)."""
    from sandbox.params import HeatParams
    from sandbox.plots.heat_law import fig2_h_inc, fig3_sigma, fig4_h_dec

    hp = HeatParams()
    for fig, law in (
        (fig2_h_inc(), lambda k, l_m: k * 2 * (l_m / 10) ** 2 / np.cosh((l_m / 10) ** 2) ** 2),
        (fig3_sigma(), lambda k, xi: hp.sigma_min_m + np.tanh(k * xi) * (hp.sigma_max_m - hp.sigma_min_m)),
        (fig4_h_dec(), lambda k, l_m: -(k + 0.8) / (2 * np.pi * 1.5**2) * np.exp(-(l_m**2) / (2 * 1.5**2))),
    ):
        lines = [ln for ln in fig.axes[0].get_lines() if "=" in ln.get_label() and len(ln.get_xdata()) > 2]
        assert len(lines) >= 2
        for ln in lines:
            k = float(ln.get_label().split("=")[1].strip(" $"))
            x, y = np.asarray(ln.get_xdata()), np.asarray(ln.get_ydata())
            idx = np.linspace(0, len(x) - 1, 7, dtype=int)
            np.testing.assert_allclose(y[idx], law(k, x[idx]), rtol=1e-12, atol=1e-15)
