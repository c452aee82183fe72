"""Lessons as notebooks, and the notebooks' sliders (sandbox/widgets.py).

- A lesson converted to .ipynb by jupytext runs headless under a Jupyter kernel (nbclient), in
  test mode as tests/test_lessons.py runs the scripts, and computes the same numbers the script
  prints.
- `recon grade` on the .ipynb of a lesson grades it exactly as the .py: same score, same messages,
  for the reference solution and for the student's stub.
- The lesson-5 slider cell builds its panel in a kernel; the sliders redraw with the values moved;
  the drawn curves are the heat law's.
"""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from sandbox import widgets
from sandbox.grading.export import lesson_files
from sandbox.grading.regions import student_version
from sandbox.grading.runtime import TEST_MODE_ENV
from sandbox.model import heat
from sandbox.params import HeatParams

jupytext = pytest.importorskip("jupytext")
LESSONS = {p.stem: p for p in lesson_files()}
KERNEL_TIMEOUT_S = 600  # per cell: a hang guard, not a speed target


def to_notebook(lesson: Path, where: Path):
    """The lesson as jupytext reads it (py:percent -> notebook), written as where/NAME.ipynb."""
    nb = jupytext.read(lesson, fmt="py:percent")
    path = where / f"{lesson.stem}.ipynb"
    jupytext.write(nb, path, fmt="ipynb")
    return nb, path


def execute(nb, cwd: Path, monkeypatch) -> str:
    """Run every cell in a fresh python3 kernel in test mode; return the text the cells printed."""
    nbclient = pytest.importorskip("nbclient")
    pytest.importorskip("ipykernel")
    monkeypatch.setenv(TEST_MODE_ENV, "1")  # the kernel inherits the environment
    monkeypatch.setenv("RECON_LESSON_FIGURES", str(cwd / "figs"))
    monkeypatch.setenv("MPLBACKEND", "Agg")
    monkeypatch.delenv("RECON_GUI", raising=False)
    client = nbclient.NotebookClient(
        nb, timeout=KERNEL_TIMEOUT_S, kernel_name="python3", resources={"metadata": {"path": str(cwd)}}
    )
    client.execute()
    return "".join(
        out.get("text", "") for cell in nb.cells if cell.cell_type == "code" for out in cell.get("outputs", [])
    )


def number_after(text: str, label: str) -> float:
    match = re.search(re.escape(label) + r"\s*([-+0-9.eE]+)", text)
    assert match, f"{label!r} not printed:\n{text[-2000:]}"
    return float(match.group(1))


# -- a lesson executed as a notebook ------------------------------------------------------------
@pytest.mark.slow
def test_lesson_1_runs_as_a_notebook_and_computes_what_the_script_computes(tmp_path, monkeypatch):
    lesson = LESSONS["01_plant"]
    nb, path = to_notebook(lesson, tmp_path)
    assert path.is_file() and json.loads(path.read_text())["nbformat"] == 4
    printed = execute(nb, tmp_path, monkeypatch)
    assert "lesson 1: all checks passed" in printed, printed[-3000:]
    assert list((tmp_path / "figs" / "01_plant").glob("*.png")), "no figure written from the kernel"

    env = {**os.environ, TEST_MODE_ENV: "1", "MPLBACKEND": "Agg", "RECON_LESSON_FIGURES": str(tmp_path / "s")}
    script = subprocess.run(
        [sys.executable, str(lesson)], capture_output=True, text=True, env=env, cwd=tmp_path, timeout=600
    )
    assert script.returncode == 0, script.stderr[-2000:]
    from sandbox.params import DroneParams

    drone = DroneParams()
    for label in ("hover thrust m g =", "applied", "largest gap sensors vs formula:"):
        assert number_after(printed, label) == number_after(script.stdout, label), label
    assert number_after(printed, "hover thrust m g =") == pytest.approx(drone.mass_kg * drone.gravity_m_s2, abs=1e-3)
    assert number_after(printed, "largest gap sensors vs formula:") < 1e-9


# -- recon grade: .ipynb as .py -------------------------------------------------------------------
def graded(path: Path, capsys) -> dict:
    from sandbox.cli import main

    status = main(["grade", str(path), "--json"])
    report = json.loads(capsys.readouterr().out)
    report["exit_status"] = status
    for key in ("path", "student", "seconds"):  # where and how long, not what was judged
        report.pop(key, None)
    for exercise in report["exercises"]:
        exercise.pop("seconds", None)
    return report


@pytest.mark.slow
@pytest.mark.parametrize("version", ["solution", "stub"])
def test_recon_grade_judges_the_notebook_as_the_py(version, tmp_path, capsys):
    source = LESSONS["02_model"].read_text()
    text = source if version == "solution" else student_version(source)
    py = tmp_path / "02_model.py"
    py.write_text(text)
    nb_dir = tmp_path / "nb"
    nb_dir.mkdir()
    _, ipynb = to_notebook(py, nb_dir)
    as_py, as_nb = graded(py, capsys), graded(ipynb, capsys)
    assert as_nb == as_py
    if version == "solution":
        assert as_py["score"] == as_py["max_score"] == 2 and as_py["exit_status"] == 0
    else:
        assert as_py["score"] == 0 and as_py["exit_status"] == 1
        assert all("NotImplementedError" in e["error"] for e in as_py["exercises"])


# -- the slider cell of lesson 5 in a kernel -----------------------------------------------------
@pytest.mark.slow
def test_lesson_5_slider_cell_builds_its_panel_in_a_kernel(tmp_path, monkeypatch):
    nbformat = pytest.importorskip("nbformat")
    pytest.importorskip("ipywidgets")
    nb = jupytext.read(LESSONS["05_heat_scp"], fmt="py:percent")
    setup = next(c for c in nb.cells if c.cell_type == "code" and "LESSON_ID =" in c.source)
    sliders = next(c for c in nb.cells if c.cell_type == "code" and "heat_law_sliders()" in c.source)
    small = nbformat.v4.new_notebook(cells=[setup, sliders], metadata=nb.metadata)
    execute(small, tmp_path, monkeypatch)
    mimes = {key for out in small.cells[1].outputs for key in out.get("data", {})}
    assert "application/vnd.jupyter.widget-view+json" in mimes, small.cells[1].outputs


# -- sandbox.widgets ---------------------------------------------------------------------------
def test_heat_law_figure_draws_the_heat_law_at_the_chosen_gains():
    h = HeatParams()
    fig = widgets.heat_law_figure(k_inc=1.7, k_sigma=2.5, k_dec=6.0, sigma_m=0.9, heat_params=h)
    (mine2, paper2), (mine3, paper3), (mine4, paper4) = (ax.get_lines()[:2] for ax in fig.axes)
    l2, l4, xi = mine2.get_xdata(), mine4.get_xdata(), mine3.get_xdata()
    assert np.allclose(mine2.get_ydata(), heat.h_inc(l2, 1.7, 10.0), rtol=0, atol=1e-12)
    assert np.allclose(paper2.get_ydata(), heat.h_inc(l2, 1.0, 10.0), rtol=0, atol=1e-12)
    assert np.allclose(mine3.get_ydata(), heat.sigma(xi, 2.5, h.sigma_min_m, h.sigma_max_m), rtol=0, atol=1e-12)
    assert np.allclose(paper3.get_ydata(), heat.sigma(xi, 1.0, h.sigma_min_m, h.sigma_max_m), rtol=0, atol=1e-12)
    well = -(6.0 + 0.8) * np.exp(-(l4**2) / (2 * 0.9**2))  # (7) at xi = 0.8, unnormalised (the default law)
    assert not h.gaussian_normalised and np.allclose(mine4.get_ydata(), well, rtol=0, atol=1e-12)
    assert paper4.get_ydata()[0] == pytest.approx(-(3.0 + 0.8))  # the paper's K_dec = 3 at l = 0


def test_heat_law_figure_refuses_a_non_positive_gain():
    with pytest.raises(ValueError, match="k_dec must be positive, got 0"):
        widgets.heat_law_figure(k_dec=0)
    with pytest.raises(ValueError, match="slider 'x': need low <= start <= high"):
        widgets.SliderRange("x", "x", 1.0, 2.0, 0.1, 3.0)


def test_sliders_redraw_with_the_moved_value(monkeypatch):
    pytest.importorskip("ipywidgets")
    calls = []

    def spy(**kw):
        calls.append(kw)
        return widgets.plt.figure()

    monkeypatch.setattr(widgets, "heat_law_figure", spy)
    panel = widgets.heat_law_sliders()
    assert calls[-1] == {"k_inc": 1.0, "k_sigma": 1.0, "k_dec": 3.0, "sigma_m": 1.5, "heat_params": None}
    panel.sliders["k_dec"].value = 6.5
    assert len(calls) == 2 and calls[-1]["k_dec"] == 6.5 and calls[-1]["k_inc"] == 1.0


def test_without_ipywidgets_the_panel_says_what_to_install(monkeypatch):
    monkeypatch.setattr(widgets, "available", lambda: False)
    assert "pip install -e '.[notebook]'" in widgets.unavailable_reason()
    with pytest.raises(ModuleNotFoundError, match=r"pip install -e '\.\[notebook\]'"):
        widgets.heat_law_sliders()


@pytest.mark.slow
def test_weight_flight_flies_the_chosen_weight(tmp_path):
    log, fig = widgets.weight_flight(q_xi=50.0, duration_s=2.0)
    assert log.meta["params"]["mpc"]["q_xi"] == 50.0
    assert log.t_s[-1] == pytest.approx(2.0, abs=0.06)
    mean_heat = float(np.mean(log.heat.sum(axis=1)))
    assert f"summed heat {mean_heat:.2f}" in fig.axes[0].get_title()
    gif = widgets.animation(log, tmp_path / "run.gif", speedup=4.0)
    from PIL import Image

    with Image.open(gif) as im:
        assert im.n_frames >= 2
