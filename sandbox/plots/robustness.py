"""The robustness matrix as a heat-map (sandbox/robustness.py, docs/robustness.md).

`robustness_figure(result)` returns a Figure: one row per disturbance case, one column per
(scenario, controller); the colour is J / J_undisturbed (the time-averaged summed heat against
the undisturbed run of the same column, 1.0 white, the 1.25 target at the edge of the scale),
and a cell that misses any target (contact, fall, bound, fallback cascade, J ratio) is hatched
and labelled with what failed. `wind_figure(run)` draws a disturbed run's logged wind and drag.
"""

from __future__ import annotations

import matplotlib.pyplot as plt
import numpy as np
from matplotlib.colors import TwoSlopeNorm

#: Short labels of the failed targets, drawn in a hatched cell.
_SHORT = (("contact", "contact"), ("fall", "fall"), ("bound", "bounds"), ("fallback", "fallback"), ("J ", "J"))


def _failed_label(reasons: list[str]) -> str:
    found = [short for key, short in _SHORT if any(r.startswith(key) or f" {key}" in r[:12] for r in reasons)]
    if any(r.startswith("error") for r in reasons):
        found.insert(0, "error")
    return "\n".join(dict.fromkeys(found)) or "failed"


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
    fig, ax = plt.subplots(figsize=(1.3 + 1.25 * len(columns), 1.0 + 0.55 * len(rows)), layout="constrained")
    norm = TwoSlopeNorm(vmin=0.75, vcenter=1.0, vmax=max(J_RATIO_MAX + 0.25, 1.01))
    image = ax.imshow(np.ma.masked_invalid(grid), cmap="RdBu_r", norm=norm, aspect="auto")
    for i, case in enumerate(rows):
        for j, col in enumerate(columns):
            cell = cells.get((case, col))
            if cell is None:
                continue
            ratio = "ref" if case == REFERENCE else ("n/a" if not np.isfinite(cell.J_ratio) else f"{cell.J_ratio:.2f}")
            text = ratio if cell.ok else f"{ratio}\n{_failed_label(cell.reasons)}"
            if not cell.ok:
                ax.add_patch(plt.Rectangle((j - 0.5, i - 0.5), 1, 1, fill=False, hatch="///", edgecolor="0.3", lw=0))
            ax.text(j, i, text, ha="center", va="center", fontsize=7, color="black" if cell.ok else "darkred")
    ax.set_xticks(range(len(columns)), [f"{s}\n{c}" for s, c in columns], fontsize=8)
    ax.set_yticks(range(len(rows)), rows, fontsize=8)
    fig.colorbar(image, ax=ax, label="J / J undisturbed", shrink=0.9)
    ax.set_title(title or f"Robustness: J ratio; hatched = a target missed ({len(result.failed())} cells)", fontsize=9)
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
