"""The paper's figures, one function each, drawn from run logs (and the heat law for Figs. 2-4).

    Fig. 2-4   heat law           sandbox.plots.heat_law.fig2_h_inc / fig3_sigma / fig4_h_dec
    Fig. 5     conglomerate       (a) path, (b) heats, (c) NMPC objective J
    Fig. 6     distributed        (a) path, (b) heats, (c) NMPC objective J
    Fig. 7     wall               path with the wall
    Fig. 8     wall               the four ray distances with the 0.4 m bound
    Fig. 9     wall               NMPC objective J
    Fig. 10    obstacle           path with the box
    Fig. 11    obstacle           NMPC objective J
    Fig. 12    arena              (b) path, (c) NMPC objective J, (d) heats

The paper's "cost function" is the NMPC objective J (the controller's logged cost, quadratic
cost (3) at the current state); the summed heat sum_i xi_i is a different quantity (the run
summary's and `recon compare`'s figure) and is named so wherever it appears. A controller that
logs no objective gets the summed heat in these panels, labelled as such.

`FIGURES_BY_SCENARIO` says which figures a scenario's run makes; `scenario_figures(run)` returns
them by file stem. Every function returns a Figure; none shows or saves it.
"""

from __future__ import annotations

from collections.abc import Callable

import matplotlib.pyplot as plt
from matplotlib.figure import Figure
from matplotlib.lines import Line2D

from sandbox.claims import VISIT_RADIUS_M, objective
from sandbox.log import RunData
from sandbox.plots.heat_law import fig2_h_inc, fig3_sigma, fig4_h_dec
from sandbox.plots.run import draw_distances, draw_heat, draw_path


def draw_objective(ax, run: RunData, title: str):
    """The paper's "cost function": the NMPC objective J (its own name, never the summed heat)."""
    J, name = objective(run)
    ax.plot(run.t_s, J, color="tab:purple", label=name)
    ax.set(
        xlabel="time [s]", ylabel=name if name == "NMPC objective J" else "summed heat $\\sum_i \\xi_i$", title=title
    )
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    return ax


def _three_panels(run: RunData, number: int, what: str, labels=("a", "b", "c"), cost_on_top: bool = False):
    """Path on the left; heats and the NMPC objective stacked on the right (Figs. 5, 6, 12).

    `labels` are the letters of (path, heats, objective); the right-hand panels are stacked so
    their letters read top to bottom in order (Fig. 12: (b) path, (c) objective, (d) heats)."""
    fig = plt.figure(figsize=(12, 5.2), layout="constrained")
    grid = fig.add_gridspec(2, 2, width_ratios=(1.0, 1.25))
    top, bottom = fig.add_subplot(grid[0, 1]), fig.add_subplot(grid[1, 1])
    path_ax = fig.add_subplot(grid[:, 0])
    heat_ax, cost_ax = (bottom, top) if cost_on_top else (top, bottom)
    a, b, c = labels
    _path(path_ax, run, title=f"({a}) path")
    draw_heat(heat_ax, run, title=f"({b}) heat of each POI")
    draw_objective(cost_ax, run, title=f"({c}) NMPC objective J (the paper's cost function)")
    fig.suptitle(f"Fig. {number}: {what} ({run.meta.get('controller', '')}, {run.meta['duration_s']:.0f} s)")
    return fig


def _path(ax, run: RunData, title: str):
    """draw_path with the visit-radius circles named in the legend."""
    draw_path(ax, run, visit_radius_m=VISIT_RADIUS_M, title=title)
    handles, _labels = ax.get_legend_handles_labels()
    handles.append(
        Line2D([], [], color="tab:orange", ls="--", marker="x", label=f"POI, {VISIT_RADIUS_M:g} m visit radius")
    )
    ax.legend(handles=handles, loc="best", fontsize=8, framealpha=0.8)
    return ax


def _single(draw, run: RunData, number: int, what: str, **kw):
    fig, ax = plt.subplots(figsize=(6.5, 5.5) if draw is _path else (7, 3.4), layout="constrained")
    draw(ax, run, title=f"Fig. {number}: {what}", **kw)
    return fig


def fig5(run: RunData):
    """Fig. 5: POIs forming a conglomerate."""
    return _three_panels(run, 5, "POIs forming a conglomerate")


def fig6(run: RunData):
    """Fig. 6: POIs spatially distributed."""
    return _three_panels(run, 6, "POIs spatially distributed")


def fig7(run: RunData):
    """Fig. 7: the path in the map with a wall."""
    return _single(_path, run, 7, "trajectory in the map with a wall")


def fig8(run: RunData):
    """Fig. 8: the ray distances while flying in the map with a wall."""
    return _single(draw_distances, run, 8, "distances in the map with a wall")


def fig9(run: RunData):
    """Fig. 9: the cost with the wall (the POIs behind it cannot be cooled)."""
    return _single(draw_objective, run, 9, "NMPC objective J in the map with a wall")


def fig10(run: RunData):
    """Fig. 10: the path in the map with an obstacle."""
    return _single(_path, run, 10, "trajectory in the map with an obstacle")


def fig11(run: RunData):
    """Fig. 11: the cost in the map with an obstacle."""
    return _single(draw_objective, run, 11, "NMPC objective J in the map with an obstacle")


def fig12(run: RunData):
    """Fig. 12 (b)-(d): the flying-arena experiment."""
    fig = _three_panels(run, 12, "flying arena, three POIs", labels=("b", "d", "c"), cost_on_top=True)
    return fig


FIGURES_BY_SCENARIO = {
    "conglomerate": {"fig05": fig5},
    "distributed": {"fig06": fig6},
    "wall": {"fig07": fig7, "fig08": fig8, "fig09": fig9},
    "obstacle": {"fig10": fig10, "fig11": fig11},
    "arena": {"fig12": fig12},
}

HEAT_LAW_FIGURES: dict[str, Callable[[], Figure]] = {"fig02": fig2_h_inc, "fig03": fig3_sigma, "fig04": fig4_h_dec}


def scenario_figures(run: RunData) -> dict[str, plt.Figure]:
    """The paper's figures that this run's scenario makes, by file stem (none for other scenarios)."""
    makers = FIGURES_BY_SCENARIO.get(run.meta["scenario"]["name"], {})
    return {stem: make(run) for stem, make in makers.items()}
