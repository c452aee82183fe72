"""Figures read from a run log (sandbox.log.RunData): path, heats, cost, distances.

These are the panels of the paper's Figs. 5-12: (a) the path with the POIs and arrows along the
direction of flight, (b) the heat of every POI, (c) the cost, and the ray distances of Fig. 8.
Each `draw_*` function draws one panel into a given Axes; each `*_figure` wraps one panel in a
Figure of its own. sandbox/plots/paper.py assembles them into the paper's figures.
"""

from __future__ import annotations

import matplotlib.pyplot as plt
import numpy as np
from matplotlib.patches import Circle, Polygon, Rectangle

from sandbox.log import RunData
from sandbox.model.layout import S
from sandbox.scenario import Box


def draw_map(ax, run: RunData) -> None:
    """The map's edge and the obstacles' box footprints of a run (from its meta), in metres."""
    sc = run.meta["scenario"]
    sx, sy = sc["map_size_m"]
    ax.add_patch(Rectangle((0, 0), sx, sy, fill=False, ec="0.3", lw=1.2))
    for obs in sc.get("obstacles", []):
        for b in obs.get("boxes", []):
            box = Box(tuple(b["center_m"]), tuple(b["size_m"]), b["yaw_rad"])
            ax.add_patch(Polygon(box.corners_xy(), closed=True, fc="0.55", ec="0.2", alpha=0.8))


def draw_path(ax, run: RunData, visit_radius_m: float = 1.0, arrows: int = 14, title: str | None = None):
    """Planar path with the map, obstacle footprints, POI circles (visit radius) and arrows."""
    sc = run.meta["scenario"]
    sx, sy = sc["map_size_m"]
    draw_map(ax, run)
    x, y = run.state[:, S.X], run.state[:, S.Y]
    ax.plot(x, y, color="tab:blue", lw=1.2, label="path")
    idx = np.linspace(0, len(x) - 2, arrows + 2, dtype=int)[1:-1]
    for i in idx:
        j = min(i + 3, len(x) - 1)
        if np.hypot(x[j] - x[i], y[j] - y[i]) > 1e-3:
            ax.annotate(
                "", xy=(x[j], y[j]), xytext=(x[i], y[i]), arrowprops=dict(arrowstyle="-|>", color="tab:blue", lw=1.2)
            )
    ax.plot(x[0], y[0], "o", color="tab:green", label="start")
    ax.plot(x[-1], y[-1], "s", color="tab:red", label="end")
    for p in sc["pois"]:
        ax.add_patch(Circle(p["xy_m"], visit_radius_m, fill=False, ec="tab:orange", ls="--"))
        ax.plot(*p["xy_m"], "x", color="tab:orange")
        ax.annotate(p["name"], p["xy_m"], textcoords="offset points", xytext=(6, 6), fontsize=9)
    verdict = run.meta.get("verdict")  # recorded by recon run / reproduce / compare (sandbox/verdict.py)
    if verdict and not verdict["ok"] and verdict.get("first_failure_s") is not None:
        k = min(int(np.searchsorted(run.t_s, verdict["first_failure_s"])), len(x) - 1)
        if np.isfinite(x[k]) and np.isfinite(y[k]):
            ax.plot(x[k], y[k], "X", color="firebrick", ms=10, label="first failure")
        ax.text(
            0.02,
            0.98,
            f"{verdict['label']}, from {verdict['first_failure_s']:g} s",
            transform=ax.transAxes,
            va="top",
            fontsize=9,
            color="firebrick",
            bbox=dict(fc="white", ec="firebrick", alpha=0.9),
        )
    ax.set(
        xlim=(-0.3, sx + 0.3),
        ylim=(-0.3, sy + 0.3),
        aspect="equal",
        xlabel="x [m]",
        ylabel="y [m]",
        title=title or f"{sc['name']}: path ({run.meta.get('controller', '')})",
    )
    ax.legend(loc="best", fontsize=8, framealpha=0.8)
    return ax


def draw_heat(ax, run: RunData, title: str | None = None):
    """Heat xi of every POI over time, with xi_max."""
    for i, name in enumerate(run.poi_names):
        ax.plot(run.t_s, run.heat[:, i], label=name)
    xi_max = run.meta.get("params", {}).get("heat", {}).get("xi_max", 1.0)
    ax.axhline(xi_max, color="0.5", ls=":", lw=1, label="$\\xi_{max}$")
    ax.set(
        xlabel="time [s]",
        ylabel="heat $\\xi$",
        ylim=(-0.03, xi_max * 1.05),
        title=title or f"{run.meta['scenario']['name']}: heat of each POI",
    )
    ax.legend(ncol=3, fontsize=8)
    ax.grid(alpha=0.3)
    return ax


def cost_series(run: RunData) -> tuple[np.ndarray, str]:
    """The controller's cost J over time, or (a baseline without one) the summed heat."""
    if np.isfinite(run.cost[:-1]).any():
        return run.cost, "cost J"
    return run.heat.sum(axis=1), "summed heat $\\sum_i \\xi_i$"


def draw_cost(ax, run: RunData, title: str | None = None):
    """The controller's cost J over time; without one (a baseline), the summed heat."""
    y, label = cost_series(run)
    ax.plot(run.t_s, y, color="tab:purple")
    ax.set(xlabel="time [s]", ylabel=label, title=title or f"{run.meta['scenario']['name']}: {label.split(' $')[0]}")
    ax.grid(alpha=0.3)
    return ax


def draw_distances(ax, run: RunData, d_min_m: float | None = None, title: str | None = None):
    """Ray distances over time with the d_min bound (the paper's Fig. 8)."""
    if d_min_m is None:
        d_min_m = run.meta.get("params", {}).get("bounds", {}).get("d_min_m", 0.4)
    for i, name in enumerate(run.ray_names):
        ax.plot(run.t_s, run.distances_m[:, i], label=f"d {name}")
    ax.axhline(d_min_m, color="tab:red", ls="--", lw=1, label=f"$d_{{min}}$ = {d_min_m:g} m")
    ax.set(
        xlabel="time [s]",
        ylabel="distance [m]",
        yscale="log",
        title=title or f"{run.meta['scenario']['name']}: ray distances",
    )
    ax.legend(ncol=3, fontsize=8)
    ax.grid(alpha=0.3, which="both")
    return ax


def path_figure(run: RunData, **kw):
    fig, ax = plt.subplots(figsize=(5.5, 5.5))
    draw_path(ax, run, **kw)
    return fig


def heat_figure(run: RunData, **kw):
    fig, ax = plt.subplots(figsize=(6.5, 3.3))
    draw_heat(ax, run, **kw)
    return fig


def cost_figure(run: RunData, **kw):
    fig, ax = plt.subplots(figsize=(6.5, 3.3))
    draw_cost(ax, run, **kw)
    return fig


def distances_figure(run: RunData, **kw):
    fig, ax = plt.subplots(figsize=(6.5, 3.3))
    draw_distances(ax, run, **kw)
    return fig


def run_figures(run: RunData) -> dict[str, plt.Figure]:
    """Every figure of a run, by file stem: path, heat, cost (and distances with obstacles; shield
    behind the safety layer; wind when the log has one, sandbox.plots.robustness.wind_figure),
    plus the paper's figures for its scenario (sandbox.plots.paper)."""
    from sandbox.plots.paper import scenario_figures

    figs = {"path": path_figure(run), "heat": heat_figure(run), "cost": cost_figure(run)}
    if run.meta.get("scenario", {}).get("obstacles"):
        figs["distances"] = distances_figure(run)
    figs.update(scenario_figures(run))
    if run.shield_mode is not None and (run.shield_mode >= 0).any():  # flown behind the safety layer
        from sandbox.plots.safety import shield_figure

        figs["shield"] = shield_figure(run)
    if "dist_wind_m_s" in getattr(run, "extras", {}):  # flown with a [disturbances.wind] table
        from sandbox.plots.robustness import wind_figure

        figs["wind"] = wind_figure(run)
    partial = run.meta.get("partial")
    if partial:  # an interrupted run: every figure says it shows only part of the planned flight
        flown, planned = partial.get("flown_s", float("nan")), partial.get("planned_s", float("nan"))
        note = f"PARTIAL LOG: {partial.get('reason', 'interrupted')} at t = {flown:.1f} s of {planned:g} s"
        for fig in figs.values():
            fig.text(0.5, 0.995, note, ha="center", va="top", fontsize=9, color="tab:red")
    return figs
