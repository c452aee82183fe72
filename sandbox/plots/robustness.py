"""The robustness matrix as a heat-map (sandbox/robustness.py, docs/robustness.md).

`robustness_figure(result)` returns a Figure: one row per disturbance case, one column per
(scenario, controller); the colour is J / J_undisturbed (the time-averaged summed heat against
the undisturbed run of the same column, 1.0 white, the 1.25 target at the edge of the scale),
and a cell that misses any target (contact, fall, bound, fallback cascade, J ratio) is hatched
and labelled with what failed. `envelope_figure(result)` draws a grid of levels the other way
round: one panel per (scenario, controller), kinds down, levels across, the same colours and
hatching, the envelope's edge (the last level that holds) outlined. `wind_figure(run)` draws a disturbed run's
logged wind and drag.
"""

from __future__ import annotations

import matplotlib.pyplot as plt
import numpy as np
from matplotlib.colors import TwoSlopeNorm

#: Reason prefix (sandbox.robustness.judge) -> short label drawn in a failed cell.
_SHORT = {
    "error": "error",
    "fall:": "fall",
    "fallback cascade": "cascade",
    "bound:": "bounds",
    "J ": "J",
}


def _failed_label(reasons: list[str]) -> str:
    """'contact, fall / bounds, cascade': the failed targets, two per line."""
    found = ["contact" if r.endswith("contact steps") else next((v for k, v in _SHORT.items() if r.startswith(k)), "")
             for r in reasons]  # fmt: skip
    names = [n for n in dict.fromkeys(found) if n] or ["failed"]
    return "\n".join(", ".join(names[i : i + 2]) for i in range(0, len(names), 2))


def robustness_figure(result, title: str | None = None):
    """The matrix of `sandbox.robustness.Result` as a heat-map of J ratios with failed cells marked."""
    from sandbox.robustness import J_RATIO_MAX, REFERENCE

    columns = list(dict.fromkeys((c.scenario, c.controller) for c in result.cells))
    rows = list(dict.fromkeys(c.case for c in result.cells if c.kind != REFERENCE))
    rows = [REFERENCE, *rows]
    grid = np.full((len(rows), len(columns)), np.nan)
    cells = {(c.case, (c.scenario, c.controller)): c for c in result.cells}
    for i, case in enumerate(rows):
        for j, col in enumerate(columns):
            cell = cells.get((case, col))
            if cell is not None:
                grid[i, j] = 1.0 if case == REFERENCE else cell.J_ratio
    fig, ax = plt.subplots(figsize=(1.6 + 1.45 * len(columns), 1.0 + 0.8 * len(rows)), layout="constrained")
    norm = TwoSlopeNorm(vmin=0.75, vcenter=1.0, vmax=max(J_RATIO_MAX + 0.25, 1.01))
    cmap = plt.get_cmap("RdBu_r")
    image = ax.imshow(np.ma.masked_invalid(grid), cmap=cmap, norm=norm, aspect="auto")
    for i, case in enumerate(rows):
        for j, col in enumerate(columns):
            cell = cells.get((case, col))
            if cell is None:
                continue
            ratio = "ref" if case == REFERENCE else ("n/a" if not np.isfinite(cell.J_ratio) else f"{cell.J_ratio:.2f}")
            text = ratio if cell.ok else f"{ratio}\n{_failed_label(cell.reasons)}"
            value = grid[i, j] if np.isfinite(grid[i, j]) else 1.0
            r, g, b, _ = cmap(norm(value))
            dark = 0.299 * r + 0.587 * g + 0.114 * b < 0.5
            if not cell.ok:
                edge = "0.85" if dark else "0.45"
                ax.add_patch(plt.Rectangle((j - 0.5, i - 0.5), 1, 1, fill=False, hatch="//", edgecolor=edge, lw=0))
            ax.text(
                j, i, text, ha="center", va="center", fontsize=7, color="white" if dark else "black",
                fontweight="normal" if cell.ok else "bold",
                bbox=None if cell.ok else {"facecolor": cmap(norm(value)), "edgecolor": "none", "pad": 1.0},
            )  # fmt: skip
    ax.set_xticks(range(len(columns)), [f"{s}\n{c}" for s, c in columns], fontsize=8)
    ax.set_yticks(range(len(rows)), rows, fontsize=8)
    fig.colorbar(image, ax=ax, label="J / J undisturbed", shrink=0.9)
    ax.set_title(title or f"Robustness: J ratio; hatched = a target missed ({len(result.failed())} cells)", fontsize=9)
    return fig


def envelope_figure(result, title: str | None = None):
    """A matrix flown on a grid of levels (`sandbox.robustness.envelope`): per (scenario,
    controller) a panel of kinds (rows) by levels (columns), coloured by J ratio, a missed target
    hatched, and each kind's `holds_to` level outlined in black."""
    from sandbox.robustness import J_RATIO_MAX, REFERENCE, envelope

    panels = list(dict.fromkeys((c.scenario, c.controller) for c in result.cells))
    kinds = list(dict.fromkeys(c.kind for c in result.cells if c.kind != REFERENCE))
    levels = sorted({c.level for c in result.cells if c.kind != REFERENCE})
    edges = {(e.scenario, e.controller, e.kind): e.holds_to for e in envelope(result)}
    cells = {(c.scenario, c.controller, c.kind, c.level): c for c in result.cells}
    norm = TwoSlopeNorm(vmin=0.75, vcenter=1.0, vmax=max(J_RATIO_MAX + 0.25, 1.01))
    cmap = plt.get_cmap("RdBu_r")
    fig, axes = plt.subplots(
        len(panels), 1, figsize=(2.2 + 0.75 * len(levels), 0.9 + (0.42 * len(kinds) + 0.6) * len(panels)),
        layout="constrained", squeeze=False,
    )  # fmt: skip
    image = None
    for ax, (scenario, controller) in zip(axes[:, 0], panels, strict=True):
        grid = np.full((len(kinds), len(levels)), np.nan)
        for i, kind in enumerate(kinds):
            for j, level in enumerate(levels):
                cell = cells.get((scenario, controller, kind, level))
                if cell is None:
                    continue
                grid[i, j] = cell.J_ratio if np.isfinite(cell.J_ratio) else J_RATIO_MAX + 0.25
                if not cell.ok:
                    ax.add_patch(plt.Rectangle((j - 0.5, i - 0.5), 1, 1, fill=False, hatch="//", edgecolor="0.3", lw=0))
                    ax.text(j, i, _failed_label(cell.reasons).split("\n")[0], ha="center", va="center", fontsize=6)
            edge = edges.get((scenario, controller, kind))
            if edge is not None and edge in levels:
                j = levels.index(edge)
                ax.add_patch(plt.Rectangle((j - 0.5, i - 0.5), 1, 1, fill=False, edgecolor="black", lw=1.6))
        image = ax.imshow(np.ma.masked_invalid(grid), cmap=cmap, norm=norm, aspect="auto")
        ax.set_xticks(range(len(levels)), [f"{lv:g}" for lv in levels], fontsize=8)
        ax.set_yticks(range(len(kinds)), kinds, fontsize=8)
        ax.set_xlabel("level (multiples of the issue's disturbance)", fontsize=8)
        ax.set_title(f"{scenario}, {controller}", fontsize=9)
    if image is not None:
        fig.colorbar(image, ax=axes[:, 0].tolist(), label="J / J undisturbed", shrink=0.9)
    fig.suptitle(
        title or "Robustness envelope: outlined = the last level that holds; hatched = a target missed", fontsize=9
    )
    return fig


def wind_figure(run):
    """A disturbed run's wind velocity and drag force over time (world frame), from its log."""
    if "dist_wind_m_s" not in run.extras:
        raise ValueError("wind_figure: the run has no logged wind (fly it with a [disturbances.wind] table)")
    fig, (top, bottom) = plt.subplots(2, 1, sharex=True, figsize=(7, 4), layout="constrained")
    for i, axis in enumerate("xyz"):
        top.plot(run.t_s, run.extras["dist_wind_m_s"][:, i], label=f"w_{axis}")
        bottom.plot(run.t_s, run.extras["dist_wind_force_n"][:, i], label=f"F_{axis}")
    top.set_ylabel("wind (m/s)")
    bottom.set_ylabel("drag force (N)")
    bottom.set_xlabel("t (s)")
    top.legend(fontsize=8, ncol=3)
    bottom.legend(fontsize=8, ncol=3)
    return fig
