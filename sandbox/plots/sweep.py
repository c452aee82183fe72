"""The figure of `recon sweep`: a heat map of one metric over the swept keys.

- Two grid keys (or more: the first two, the median over the others): a grid of cells coloured
  by the metric, each cell annotated with its value; a cell whose runs all FAILED is hatched and
  reads "FAILED", one where some failed says how many.
- One grid key: the metric against the key's values, FAILED points marked on the axis.
- Random keys: the samples as dots on the first two keys (or the metric against the only one),
  coloured by the metric; FAILED samples as black crosses.

FAILED runs are never drawn as values (sandbox.sweep.SweepRow.value is NaN for them, except for
the metric "failed" itself, 1 for a FAILED run).
"""

from __future__ import annotations

import matplotlib.pyplot as plt
import numpy as np


def _ticks(values) -> list[str]:
    return [str(v) for v in values]


def sweep_figure(sweep, metric: str = "J", title: str | None = None):
    """Heat map of `metric` over a sandbox.sweep.Sweep (returns the Figure; never shows it).

    Parameters
    ----------
    sweep : sandbox.sweep.Sweep
        The sweep's axes and rows.
    metric : str
        A key of sandbox.metrics.METRICS, "contacts" or "failed".
    title : str, optional
        Default: the scenario, controller and metric.
    """
    axes_, rows = sweep.axes, sweep.rows
    title = title or f"{sweep.settings['scenario']}, {sweep.settings['controller']}: {metric}"
    if any(a.random for a in axes_):
        fig = _scatter(axes_, rows, metric)
    elif len(axes_) == 1:
        fig = _line(axes_[0], rows, metric)
    else:
        fig = _grid(axes_, rows, metric)
    fig.suptitle(title, fontsize=10)
    return fig


def _grid(axes_, rows, metric: str):
    ax_y, ax_x = axes_[0], axes_[1]
    ny, nx = len(ax_y.values), len(ax_x.values)
    cells: list[list[list]] = [[[] for _ in range(nx)] for _ in range(ny)]
    for r in rows:
        cells[ax_y.values.index(r.point[ax_y.key])][ax_x.values.index(r.point[ax_x.key])].append(r)
    value = np.full((ny, nx), np.nan)
    failed = np.zeros((ny, nx), dtype=int)
    count = np.zeros((ny, nx), dtype=int)
    for i in range(ny):
        for j in range(nx):
            failed[i, j] = sum(r.failed for r in cells[i][j])
            count[i, j] = len(cells[i][j])
            value[i, j] = _median([r.value(metric) for r in cells[i][j]])
    fig, ax = plt.subplots(figsize=(max(4.0, 0.9 * nx + 2.5), max(3.0, 0.6 * ny + 1.8)))
    im = ax.imshow(np.ma.masked_invalid(value), cmap="viridis_r", origin="lower", aspect="auto")
    fig.colorbar(im, ax=ax, label=_label(metric) + (" (median over the other keys)" if len(axes_) > 2 else ""))
    for i in range(ny):
        for j in range(nx):
            if failed[i, j] == count[i, j] and count[i, j]:
                ax.add_patch(plt.Rectangle((j - 0.5, i - 0.5), 1, 1, fill=False, hatch="xx", color="0.3"))
                ax.text(j, i, "FAILED", ha="center", va="center", fontsize=7, color="k")
                continue
            text = f"{value[i, j]:.3g}" if np.isfinite(value[i, j]) else "-"
            if failed[i, j]:
                text += f"\n{failed[i, j]}/{count[i, j]} FAILED"
            light = (
                np.isfinite(value[i, j]) and float(np.asarray(im.norm(value[i, j]))) < 0.5
            )  # viridis_r: low is yellow
            ax.text(j, i, text, ha="center", va="center", fontsize=7, color="k" if light else "w")
    ax.set_xticks(range(nx), _ticks(ax_x.values))
    ax.set_yticks(range(ny), _ticks(ax_y.values))
    ax.set_xlabel(ax_x.key)
    ax.set_ylabel(ax_y.key)
    return fig


def _line(axis, rows, metric: str):
    fig, ax = plt.subplots(figsize=(max(4.0, 0.6 * len(axis.values) + 2.5), 3.2))
    xs = np.arange(len(axis.values))
    by = {v: [r for r in rows if r.point[axis.key] == v] for v in axis.values}
    ys = np.array([_median([r.value(metric) for r in by[v]]) for v in axis.values])
    ax.plot(xs, ys, "o-", color="C0")
    bad = [i for i, v in enumerate(axis.values) if any(r.failed for r in by[v])]
    if bad and metric != "failed":
        floor = np.nanmin(ys) if np.isfinite(ys).any() else 0.0
        ax.plot(xs[bad], np.full(len(bad), floor), "kx", markersize=9, label="FAILED")
        ax.legend(fontsize=8)
    ax.set_xticks(xs, _ticks(axis.values))
    ax.set_xlabel(axis.key)
    ax.set_ylabel(metric)
    ax.grid(alpha=0.3)
    return fig


def _label(metric: str) -> str:
    """The metric's name with which way is better (sandbox/metrics.py)."""
    from sandbox.metrics import METRICS

    better = {m.key: m.better for m in METRICS}.get("contact_steps" if metric == "contacts" else metric, "lower")
    return f"{metric} ({better} is better)" if better else metric


def _median(values) -> float:
    """The median of the finite values; NaN when there is none (every run FAILED)."""
    v = np.asarray(values, dtype=float)
    return float(np.median(v[np.isfinite(v)])) if np.isfinite(v).any() else float("nan")


def _coord(axis, row) -> float:
    v = row.point[axis.key]
    return float(v) if axis.random else float(axis.values.index(v))


def _scatter(axes_, rows, metric: str):
    fig, ax = plt.subplots(figsize=(5.5, 4.0))
    ok = [r for r in rows if np.isfinite(r.value(metric))]
    bad = [r for r in rows if r.failed]
    if len(axes_) >= 2:
        ax_x, ax_y = axes_[0], axes_[1]
        sc = ax.scatter(
            [_coord(ax_x, r) for r in ok],
            [_coord(ax_y, r) for r in ok],
            c=[r.value(metric) for r in ok],
            cmap="viridis_r",
            s=40,
        )
        if ok:
            fig.colorbar(sc, ax=ax, label=metric)
        if bad and metric != "failed":
            ax.plot([_coord(ax_x, r) for r in bad], [_coord(ax_y, r) for r in bad], "kx", markersize=9, label="FAILED")
            ax.legend(fontsize=8)
        ax.set_ylabel(ax_y.key)
        for axis, set_ticks in ((ax_x, ax.set_xticks), (ax_y, ax.set_yticks)):
            if not axis.random:
                set_ticks(range(len(axis.values)), _ticks(axis.values))
    else:
        ax_x = axes_[0]
        ax.plot([_coord(ax_x, r) for r in ok], [r.value(metric) for r in ok], "o", color="C0")
        if bad and metric != "failed":
            floor = min((r.value(metric) for r in ok), default=0.0)
            ax.plot([_coord(ax_x, r) for r in bad], [floor] * len(bad), "kx", markersize=9, label="FAILED")
            ax.legend(fontsize=8)
        ax.set_ylabel(metric)
    ax.set_xlabel(ax_x.key)
    ax.grid(alpha=0.3)
    return fig
