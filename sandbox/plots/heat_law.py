"""The paper's Figs. 2-4, drawn from the library's heat law (model/heat.py).

Each function returns (Figure); the plotted arrays are stored on the lines, so a test can read
them back with `line.get_xdata()` / `get_ydata()` and compare them to the law.
"""

from __future__ import annotations

from collections.abc import Sequence

import matplotlib.pyplot as plt
import numpy as np
from matplotlib.figure import Figure

from sandbox.model import heat
from sandbox.params import HeatParams


def fig2_h_inc(
    k_inc_values: Sequence[float] = (0.5, 1.0, 1.5, 2.0),
    l_max_m: float = 10.0,
    l_range_m: tuple[float, float] = (0.0, 15.0),
) -> Figure:
    """Fig. 2: h_inc(l) of (6) for several K_inc, r = 1 / l_max."""
    l_m = np.linspace(l_range_m[0], l_range_m[1], 400)
    fig, ax = plt.subplots(figsize=(5.5, 3.5))
    for k in k_inc_values:
        ax.plot(l_m, heat.h_inc(l_m, k, l_max_m), label=f"$K_{{inc}}$ = {k:g}")
    ax.axvline(l_max_m * np.sqrt(0.7717), color="0.6", ls=":", lw=1, label="peak, l = 0.878 $l_{max}$")
    ax.set(
        xlabel="planar distance l [m]",
        ylabel="$h_{inc}$ [1/s]",
        title=f"Fig. 2: heating term, $l_{{max}}$ = {l_max_m:g} m",
    )
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    return fig


def fig3_sigma(
    heat_params: HeatParams | None = None,
    k_sigma_values: Sequence[float] = (1.0, 3.0),
    xi_range: tuple[float, float] = (0.0, 1.0),
) -> Figure:
    """Fig. 3: sigma(xi) = sigma_min + tanh(K_sigma xi)(sigma_max - sigma_min)."""
    h = heat_params or HeatParams()
    xi = np.linspace(xi_range[0], xi_range[1], 300)
    fig, ax = plt.subplots(figsize=(5.5, 3.5))
    for k in k_sigma_values:
        ax.plot(xi, heat.sigma(xi, k, h.sigma_min_m, h.sigma_max_m), label=f"$K_\\sigma$ = {k:g}")
    ax.axhline(h.sigma_min_m, color="0.6", ls=":", lw=1)
    ax.axhline(h.sigma_max_m, color="0.6", ls=":", lw=1)
    ax.set(
        xlabel="heat $\\xi$",
        ylabel="$\\sigma$ [m]",
        title=f"Fig. 3: well width, $\\sigma$ in [{h.sigma_min_m:g}, {h.sigma_max_m:g}] m",
    )
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    return fig


def fig4_h_dec(
    k_dec_values: Sequence[float] = (1.0, 2.0, 3.0, 4.0),
    xi: float = 0.8,
    sigma_m: float = 1.5,
    l_range_m: tuple[float, float] = (0.0, 10.0),
    normalised: bool | None = None,
) -> Figure:
    """Fig. 4: h_dec(l) of (7) for several K_dec at xi = 0.8, sigma = 1.5 m, as printed and as flown.

    Panel (a), ``fig.axes[0]``: the printed law, normalised by 1 / (2 pi sigma^2) (the paper's
    Fig. 4). Panel (b), ``fig.axes[1]``: the law every run flies by default
    (``heat.gaussian_normalised = false``): the same well without that factor, 2 pi sigma^2 =
    14.1 times deeper at sigma = 1.5 m (docs/sensors-heat.md, docs/deviations.md). With
    `normalised` True or False only that one law is drawn, in a single panel.
    """
    l_m = np.linspace(l_range_m[0], l_range_m[1], 400)
    laws = (True, False) if normalised is None else (normalised,)
    fig, axes = plt.subplots(1, len(laws), figsize=(5.5 * len(laws), 3.5), layout="constrained", squeeze=False)
    depth = 2 * np.pi * sigma_m**2
    for ax, norm in zip(axes[0], laws, strict=True):
        for k in k_dec_values:
            ax.plot(l_m, heat.h_dec_at_sigma(l_m, xi, k, sigma_m, norm), label=f"$K_{{dec}}$ = {k:g}")
        what = (
            "(a) printed in the paper: normalised, $1/(2\\pi\\sigma^2)$"
            if norm
            else f"(b) flown by default: unnormalised ({depth:.1f}x deeper)"
        )
        ax.set(
            xlabel="planar distance l [m]",
            ylabel="$h_{dec}$ [1/s] (before the rate factor)",
            title=what if len(laws) > 1 else f"Fig. 4: cooling term, {what[4:]}",
        )
        ax.legend(fontsize=8)
        ax.grid(alpha=0.3)
    if len(laws) > 1:
        fig.suptitle(f"Fig. 4: cooling term (7), $\\xi$ = {xi:g}, $\\sigma$ = {sigma_m:g} m")
    return fig
