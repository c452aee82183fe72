"""The safety layer's figures (docs/safety.md).

- `safety_figure(bare, safe)`: one case flown without and with the layer, three panels: the two
  paths over the map (obstacle footprints, POIs, contact points as red crosses; on the layer's
  path the steps where the filter or the recovery acted), and the smallest ray distance of both
  runs against time with d_min;
- `shield_figure(run)`: when the layer acted, from one run's log: its mode at each step (pass,
  filter, recovery) and its own time per step. `recon run` / `recon figures` draw it as
  `shield.png` for every run flown behind the layer.

The modes come from the log's `shield_mode` column (sandbox/log.py); `modes=` (the layer's
info.extra["shield_mode"] strings, one per step) overrides them.
"""

from __future__ import annotations

from collections.abc import Sequence

import matplotlib.pyplot as plt
import numpy as np

from sandbox.log import SHIELD_MODES, RunData
from sandbox.model.layout import S
from sandbox.plots.run import draw_map

MODE_COLOURS = {"inner": "tab:blue", "filter": "tab:orange", "recovery": "tab:purple"}
#: What each mode is called in the figures' legends ("inner": the layer passed the input through).
MODE_LABELS = {"inner": "pass", "filter": "filtered", "recovery": "recovery"}


def shield_modes(run: RunData) -> list[str] | None:
    """The layer's mode at each step of the log ("inner", "filter", "recovery"), the final row
    left out; None for a run flown without the layer."""
    codes = np.asarray(run.shield_mode)[:-1]
    if not (codes >= 0).any():
        return None
    names = {c: m for m, c in SHIELD_MODES.items()}
    return [names[int(c)] for c in codes]


def _map(ax, run: RunData) -> None:
    sc = run.meta["scenario"]
    draw_map(ax, run)
    for p in sc["pois"]:
        ax.plot(*p["xy_m"], "x", color="tab:green")
        ax.annotate(p["name"], p["xy_m"], textcoords="offset points", xytext=(5, 5), fontsize=8)


def draw_shielded_path(ax, run: RunData, modes: Sequence[str] | None = None, title: str = "", xlim=None, ylim=None):
    """The path, coloured by the layer's mode at each step (default: the log's), with the contact
    steps marked."""
    _map(ax, run)
    if modes is None:
        modes = shield_modes(run)
    x, y = run.state[:, S.X], run.state[:, S.Y]
    n = len(run.contact) - 1  # the last row is the final state, without an input
    if modes is None:
        ax.plot(x, y, color=MODE_COLOURS["inner"], lw=1.0, label="path")
    else:
        modes = list(modes)[:n]
        for mode, colour in MODE_COLOURS.items():
            mask = np.array([m == mode for m in modes] + [False] * (len(x) - len(modes)))
            seg_x = np.where(mask, x, np.nan)
            seg_y = np.where(mask, y, np.nan)
            if mask.any():
                ax.plot(
                    seg_x,
                    seg_y,
                    color=colour,
                    lw=1.6 if mode != "inner" else 1.0,
                    label=f"{MODE_LABELS[mode]} ({int(mask.sum())} steps)",
                )
    hit = np.flatnonzero(run.contact)
    if hit.size:
        ax.plot(x[hit], y[hit], "x", color="red", ms=6, label=f"contact ({hit.size} steps)")
    ax.plot(x[0], y[0], "o", color="tab:green", ms=5, label="start")
    sx, sy = run.meta["scenario"]["map_size_m"]
    ax.set(
        xlim=xlim or (-0.3, sx + 0.3),
        ylim=ylim or (-0.3, sy + 0.3),
        aspect="equal",
        xlabel="x [m]",
        ylabel="y [m]",
        title=title,
    )
    ax.legend(loc="best", fontsize=7, framealpha=0.85)
    return ax


def draw_min_distance(ax, runs: dict[str, RunData], d_min_m: float | None = None):
    """Smallest ray reading against time for each run (the first three: one colour each), with
    d_min and the contact steps."""
    # strict=False: a fourth run is left out, as it always was (safety_figure passes two)
    for (label, run), colour in zip(runs.items(), ("tab:red", "tab:blue", "tab:green"), strict=False):
        d = np.min(run.distances_m, axis=1)
        ax.plot(run.t_s, d, color=colour, lw=1.0, label=label)
        hit = np.flatnonzero(run.contact)
        if hit.size:
            ax.plot(run.t_s[hit], d[hit], "x", color=colour, ms=4)
    if d_min_m is None:
        first = next(iter(runs.values()))
        d_min_m = first.meta.get("params", {}).get("bounds", {}).get("d_min_m")
    if d_min_m is not None:
        ax.axhline(d_min_m, color="0.4", ls="--", lw=1, label="$d_{min}$")
    ax.set(
        xlabel="time [s]", ylabel="smallest ray distance [m]", ylim=(0, 2.5), title="smallest ray reading (x: contact)"
    )
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    return ax


def safety_figure(
    bare: RunData, safe: RunData, modes: Sequence[str] | None = None, xlim=None, ylim=None, title: str | None = None
):
    """Three panels: the bare run's path, the layer's path (by mode: `modes`, default the log's),
    the smallest ray distance."""
    fig, axes = plt.subplots(1, 3, figsize=(15, 5), gridspec_kw={"width_ratios": [1, 1, 1.2]})
    nb, ns = int(bare.contact.sum()), int(safe.contact.sum())
    draw_shielded_path(axes[0], bare, None, f"without the layer: {nb} contact steps", xlim, ylim)
    draw_shielded_path(axes[1], safe, modes, f"with the layer: {ns} contact steps", xlim, ylim)
    draw_min_distance(axes[2], {"without": bare, "with": safe})
    fig.suptitle(
        title or f"{bare.meta['scenario']['name']}: {bare.meta.get('controller', '')} without and with the safety layer"
    )
    fig.tight_layout()
    return fig


def shield_figure(run: RunData):
    """When the safety layer acted: its mode at each step (a band per mode) over the smallest ray
    reading, and its own time per step (ms, log scale). ValueError for a run without the layer."""
    modes = shield_modes(run)
    if modes is None:
        raise ValueError(
            "shield_figure: this run was flown without the safety layer (its log's shield_mode is -1 "
            "everywhere); fly it with a 'safe-' controller"
        )
    t = run.t_s[:-1]
    fig, (ax1, ax2) = plt.subplots(2, 1, figsize=(9, 5), sharex=True, gridspec_kw={"height_ratios": [2, 1]})
    d = np.min(run.distances_m[:-1], axis=1) if run.distances_m.shape[1] else np.full(len(t), np.nan)
    ax1.plot(t, d, color="0.3", lw=1.0, label="smallest ray distance")
    d_min = run.meta.get("params", {}).get("bounds", {}).get("d_min_m")
    if d_min is not None:
        ax1.axhline(d_min, color="0.4", ls="--", lw=1, label="$d_{min}$")
    dt = float(np.median(np.diff(run.t_s))) if len(run.t_s) > 1 else 0.05
    for mode in ("filter", "recovery"):
        mask = np.array([m == mode for m in modes])
        if mask.any():
            ax1.fill_between(
                t,
                0,
                1,
                where=mask,
                step="post",
                transform=ax1.get_xaxis_transform(),
                color=MODE_COLOURS[mode],
                alpha=0.3,
                label=f"{MODE_LABELS[mode]} ({int(mask.sum())} steps, {mask.sum() * dt:.2f} s)",
            )
    hit = np.flatnonzero(run.contact[:-1])
    if hit.size:
        ax1.plot(t[hit], d[hit], "x", color="red", ms=5, label=f"contact ({hit.size} steps)")
    passed = sum(m == "inner" for m in modes)
    ax1.set(ylabel="distance [m]", ylim=(0, 3.0), title=f"safety layer: when it acted ({passed} steps passed through)")
    ax1.legend(fontsize=7, loc="upper right")
    ax1.grid(alpha=0.3)
    layer_ms = np.asarray(run.shield_time_s)[:-1] * 1e3
    ax2.semilogy(t, np.where(layer_ms > 0, layer_ms, np.nan), ".", ms=2, color="tab:blue")
    finite = layer_ms[np.isfinite(layer_ms)]
    if finite.size:
        ax2.set_title(
            f"layer's own time per step: median {np.median(finite):.2f} ms, p95 {np.percentile(finite, 95):.2f} ms",
            fontsize=9,
        )
    ax2.set(xlabel="time [s]", ylabel="layer time [ms]")
    ax2.grid(alpha=0.3, which="both")
    fig.tight_layout()
    return fig


__all__ = [
    "safety_figure",
    "shield_figure",
    "shield_modes",
    "draw_shielded_path",
    "draw_min_distance",
    "MODE_COLOURS",
    "MODE_LABELS",
]
