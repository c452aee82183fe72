# ---
# jupyter:
#   jupytext:
#     formats: ipynb,py:percent
#     text_representation:
#       extension: .py
#       format_name: percent
#   kernelspec:
#     display_name: Python 3
#     language: python
#     name: python3
# ---

# %% [markdown]
# # Lesson 5: heat in a convex program
#
# The paper's task is not to reach a waypoint but to keep every point of interest (POI) cold.
# Each POI $i$ has a heat $\xi_i$ that grows while the drone is far and falls while it is near,
# with $l_i$ the planar distance from the drone to the POI:
#
# $$ \dot\xi_i = c\,\big(h_{inc}(l_i) + h_{dec}(l_i, \xi_i)\big) \tag{5} $$
# $$ h_{inc} = K_{inc}\, 2 r^2 l^2 \operatorname{sech}^2(r^2 l^2), \quad r = 1/l_{\max} \tag{6} $$
# $$ h_{dec} = -\frac{K_{dec} + \xi}{2\pi\sigma^2} e^{-l^2 / (2\sigma^2)}, \quad
#    \sigma = \sigma_{\min} + \tanh(K_\sigma \xi)(\sigma_{\max} - \sigma_{\min}) \tag{7} $$
#
# ($c$ is the rate factor of docs/deviations.md, item 5.) The MPC minimises the predicted summed
# heat. That objective is nonlinear in the drone's position, so lessons 3-4's QP does not
# apply directly. **Sequential convex programming** (SCP) linearises the heat dynamics about a
# guess of the path, solves the QP, and repeats, keeping each new path inside a trust region
# where the linearisation can be believed. One linearise-and-solve per control period
# (a "real-time iteration") is what `sandbox/control/scp_mpc.py` does.

# %%
LESSON_ID = "05_heat_scp"

import numpy as np

from sandbox.control.lqr import HoldPosition
from sandbox.control.scp_mpc import SCPHeatMPC
from sandbox.grading import runtime
from sandbox.loop import run
from sandbox.metrics import mean_summed_heat, visit_times
from sandbox.model.heat import heat_rates
from sandbox.params import HeatParams
from sandbox.plots.heat_law import fig2_h_inc, fig3_sigma, fig4_h_dec
from sandbox.plots.run import heat_figure, path_figure
from sandbox.scenario import load_scenario

TEST_MODE = runtime.test_mode()

# %% [markdown]
# ## The heat law: the paper's Figs. 2-4
#
# Drawn by `sandbox/plots/heat_law.py` from the library's heat law. Below, the plotted arrays
# are checked at sample points against equations (6)-(7) typed out afresh.

# %%
fig2, fig3, fig4 = fig2_h_inc(), fig3_sigma(), fig4_h_dec()
hp = HeatParams()


def curves(fig):
    """(label, x, y) of every labelled curve (skips the reference lines)."""
    return [(ln.get_label(), np.asarray(ln.get_xdata(), float), np.asarray(ln.get_ydata(), float))
            for ln in fig.axes[0].get_lines() if "=" in ln.get_label() and len(ln.get_xdata()) > 2]


fig_gap = 0.0
for label, l, y in curves(fig2):  # h_inc for K_inc = 0.5 .. 2, l_max = 10 m
    k_inc, r2 = float(label.split("=")[1].strip(" $")), 1.0 / 10.0 ** 2
    idx = np.linspace(0, len(l) - 1, 9, dtype=int)
    by_hand = k_inc * 2 * r2 * l[idx] ** 2 / np.cosh(r2 * l[idx] ** 2) ** 2
    fig_gap = max(fig_gap, np.abs(y[idx] - by_hand).max())
for label, xi, y in curves(fig3):  # sigma(xi) for K_sigma = 1 and 3
    k_sigma = float(label.split("=")[1].strip(" $"))
    by_hand = hp.sigma_min_m + np.tanh(k_sigma * xi) * (hp.sigma_max_m - hp.sigma_min_m)
    fig_gap = max(fig_gap, np.abs(y - by_hand).max())
for label, l, y in curves(fig4):  # h_dec at xi = 0.8, sigma = 1.5 m
    k_dec = float(label.split("=")[1].strip(" $"))
    by_hand = -(k_dec + 0.8) / (2 * np.pi * 1.5 ** 2) * np.exp(-l ** 2 / (2 * 1.5 ** 2))
    fig_gap = max(fig_gap, np.abs(y - by_hand).max())
print(f"Figs. 2-4: {sum(len(curves(f)) for f in (fig2, fig3, fig4))} curves, largest gap to (6)-(7): {fig_gap:.1e}")
print(f"h_inc peaks at l = {10 * np.sqrt(0.7717):.2f} m for l_max = 10 m, with value 0.8955 K_inc")
for fig, stem in ((fig2, "fig2_h_inc"), (fig3, "fig3_sigma"), (fig4, "fig4_h_dec")):
    print("figure:", runtime.show(fig, LESSON_ID, stem))

# %% [markdown]
# **Move the gains.** In a notebook (the `notebook` extra), the sliders below redraw Figs. 2-4 for
# your $K_{inc}$, $K_\sigma$, $K_{dec}$ and $\sigma$, the paper's curve dashed beside each
# (`sandbox/widgets.py`). Within what distance does a POI at $\xi$ = 0.8 cool down (the well of
# (7) deeper than the heating of (6) there), and how do $K_{dec}$ and $\sigma$ move that radius?
# Run as a script, the cell only says why it shows no sliders.

# %%
from sandbox import widgets

if widgets.available() and runtime.in_notebook():
    from IPython.display import display

    display(widgets.heat_law_sliders())
else:
    print(widgets.unavailable_reason())

# %% [markdown]
# ## Exercise: the linearised heat dynamics
#
# SCP needs $f = \dot\xi$ and its Jacobians along the guessed path. With $e = p - p_i$ (the
# drone's planar position minus POI $i$'s), $l^2 = |e|^2$, $s = l^2 / l_{\max}^2$:
#
# $$ \frac{\partial h_{inc}}{\partial p} = 2K_{inc}\operatorname{sech}^2(s)\,\big(1 - 2 s\tanh s\big)\,
#    \frac{2e}{l_{\max}^2}, \qquad
#    \frac{\partial h_{dec}}{\partial p} = (K_{dec} + \xi)\, G\, \frac{e}{\sigma^2}, $$
# $$ \frac{\partial h_{dec}}{\partial \xi} = -G - (K_{dec} + \xi)\,\frac{\partial G}{\partial\sigma}\,
#    \frac{\partial\sigma}{\partial\xi}, \qquad
#    \frac{\partial\sigma}{\partial\xi} = K_\sigma (1 - \tanh^2(K_\sigma\xi))(\sigma_{\max} - \sigma_{\min}), $$
#
# with $G = e^{-l^2/(2\sigma^2)}$ and $\partial G/\partial\sigma = G\, l^2/\sigma^3$ when the
# Gaussian is not normalised, and $G = e^{-l^2/(2\sigma^2)} / (2\pi\sigma^2)$,
# $\partial G/\partial\sigma = G\,(l^2/\sigma^3 - 2/\sigma)$ when it is
# (`heat.gaussian_normalised`, the paper's form). Multiply everything by the rate factor
# `heat.rate_factor`. Do not forget that $\sigma$ depends on $\xi$.

# %%
def heat_jacobians(pos_xy_m, xi, pois, heat):
    """xi_dot and its Jacobians at one drone position, for every POI.

    pos_xy_m: (2,) drone position in m; xi: (N,) heats; pois: sandbox.model.heat.POIGains
    (arrays xy_m (N, 2), k_inc, k_dec, k_sigma, l_max_m, each (N,)); heat: HeatParams
    (sigma_min_m, sigma_max_m, rate_factor, gaussian_normalised).
    Return (f, J_p, J_xi): f (N,) = xi_dot, J_p (N, 2) = d f_i / d(x, y), J_xi (N,) = d f_i / d xi_i.
    """
    # BEGIN EXERCISE heat_jacobians
    e = np.asarray(pos_xy_m, dtype=float)[None, :2] - pois.xy_m
    l2 = np.sum(e ** 2, axis=1)
    s = l2 / pois.l_max_m ** 2
    sech2 = 1.0 / np.cosh(s) ** 2
    h_inc = pois.k_inc * 2.0 * s * sech2
    dhinc_dp = (pois.k_inc * 2.0 * sech2 * (1.0 - 2.0 * s * np.tanh(s)) * 2.0 / pois.l_max_m ** 2)[:, None] * e
    th = np.tanh(pois.k_sigma * xi)
    sig = heat.sigma_min_m + th * (heat.sigma_max_m - heat.sigma_min_m)
    G = np.exp(-l2 / (2.0 * sig ** 2))
    dG_dsig = G * l2 / sig ** 3
    if heat.gaussian_normalised:
        G = G / (2.0 * np.pi * sig ** 2)
        dG_dsig = G * (l2 / sig ** 3 - 2.0 / sig)
    dsig_dxi = pois.k_sigma * (1.0 - th ** 2) * (heat.sigma_max_m - heat.sigma_min_m)
    f = h_inc - (pois.k_dec + xi) * G
    J_p = dhinc_dp + ((pois.k_dec + xi) * G / sig ** 2)[:, None] * e
    J_xi = -G - (pois.k_dec + xi) * dG_dsig * dsig_dxi
    c = heat.rate_factor
    return c * f, c * J_p, c * J_xi
    # END EXERCISE


# %% [markdown]
# Check it against central finite differences of the library's heat law at a few points:

# %%
# The printed law (7), normalised by 2 pi sigma^2, at rate factor 0.05: the sandbox's default
# heat law is the calibrated one (docs/deviations.md), so the printed one is asked for by name.
PRINTED = {"heat.gaussian_normalised": True, "heat.rate_factor": 0.05}
distributed = load_scenario("distributed", PRINTED)
pois = distributed.poi_gains()
rng = np.random.default_rng(0)
fd_gap = 0.0
for _ in range(5):
    p, xi = rng.uniform(0, 10, 2), rng.uniform(0, 1, pois.n)
    f, J_p, J_xi = heat_jacobians(p, xi, pois, distributed.params.heat)
    h = 1e-6
    J_p_fd = np.column_stack([(heat_rates(p + h * d, xi, pois, distributed.params.heat)
                               - heat_rates(p - h * d, xi, pois, distributed.params.heat)) / (2 * h)
                              for d in np.eye(2)])
    J_xi_fd = np.array([(heat_rates(p, xi + h * d, pois, distributed.params.heat)
                         - heat_rates(p, xi - h * d, pois, distributed.params.heat))[i] / (2 * h)
                        for i, d in enumerate(np.eye(pois.n))])
    fd_gap = max(fd_gap, np.abs(f - heat_rates(p, xi, pois, distributed.params.heat)).max(),
                 np.abs(J_p - J_p_fd).max(), np.abs(J_xi - J_xi_fd).max())
print(f"your Jacobians vs finite differences: largest gap {fd_gap:.1e}")

# %% [markdown]
# ## The SCP step
#
# With the previous plan shifted by one control period as the reference path
# $(\bar p_k, \bar\xi_k)$ ($\bar\xi$ re-simulated from the measured heat), each POI's heat
# becomes affine in the decision variables,
#
# $$ \xi_{k+1} = \xi_k + \Delta t\,\big[f_k + J_{p,k}(p_k - \bar p_k) + J_{\xi,k}(\xi_k - \bar\xi_k)\big],
#    \qquad \|p_k - \bar p_k\|_\infty \le r, $$
#
# and the QP of lesson 3 gains the heat states and the cost $q_\xi \sum_k \|\xi_k\|^2$
# ($q_\xi$ = 5000, the paper's), with soft bounds $0 \le \xi \le 1$. The coefficients are
# `cp.Parameter`s: the problem is still built once. Horizon: 15 steps of 0.1 s (1.5 s, the
# paper's); one QP every 0.1 s, its first input held for two control periods of 50 ms, the
# zero-order hold the prediction assumes. Note that $h_{dec} < 0$ even at $\xi = 0$: a cold POI keeps cooling in the
# prediction, and the soft bound $\xi \ge 0$ pushes the drone away from it.

# %% [markdown]
# ## The printed formulation stalls
#
# Fly the `distributed` world (five POIs spread over 10 x 10 m) with equation (7) as printed.
# The yardstick is hovering at the start (`HoldPosition`): the time-averaged summed heat
# $J = \frac1T\int \sum_i \xi_i\,dt$ must drop well below the hover's.

# %%
literal_s = 30.0 if TEST_MODE else 120.0
literal = SCPHeatMPC()
literal_run = run(distributed, literal, literal_s, gui=runtime.gui())
literal_hover = run(distributed, HoldPosition(), literal_s)
literal_visits = [len(v) for v in visit_times(literal_run)]
J_literal, J_literal_hover = mean_summed_heat(literal_run), mean_summed_heat(literal_hover)
print(f"printed (7), {literal_s:g} s: J = {J_literal:.3f} vs hover {J_literal_hover:.3f} "
      f"({100 * (1 - J_literal / J_literal_hover):.0f}% lower); visits per POI {literal_visits}")

# %% [markdown]
# The drone cools P1 and P5, then parks near the POIs' centroid while the far ones saturate:
# the stall of docs/paper.md (the printed formulation stalls), here with an SCP instead of IPOPT. It is the
# objective, not the solver: $h_{inc}$ grows with $l^2$, so "heat up as little as possible" is
# a bowl centred on the POIs' centroid, and the cooling wells of (7) are divided by
# $2\pi\sigma^2$, so the wide well of a hot POI is also a shallow one. With $K_{dec}$ = 3 the
# wells never beat the bowl, and a 1.5 s horizon cannot see the pay-off of a 6 m trip.
#
# **This lesson's formulation.** Drop the normalisation, `heat.gaussian_normalised = False`
# (a scenario override, the hypothesis of docs/paper.md that the authors' code used an
# unnormalised Gaussian): a hot POI's well is then both wide and deep enough to pull the drone
# across the map. The lesson also pins the heat rate factor to 0.05, the value it was measured
# with, so that its numbers do not move if the project's default is recalibrated.

# %%
LESSON_OVERRIDES = {"heat.gaussian_normalised": False, "heat.rate_factor": 0.05}
tour_world = load_scenario("distributed", LESSON_OVERRIDES)
tour_s = 120.0
scp = SCPHeatMPC(heat_jacobians=heat_jacobians, record=True)
tour_run = run(tour_world, scp, tour_s, gui=runtime.gui())
hover_run = run(tour_world, HoldPosition(), tour_s)
visits = visit_times(tour_run)
J_scp, J_hover = mean_summed_heat(tour_run), mean_summed_heat(hover_run)
solve_ms = 1e3 * np.array([plan.solve_time_s for plan in scp.history])
reduction = 1.0 - J_scp / J_hover
print(f"unnormalised (7), {tour_s:g} s: J = {J_scp:.3f} vs hover {J_hover:.3f} ({100 * reduction:.0f}% lower)")
for name, times in zip(tour_run.poi_names, visits, strict=True):
    print(f"  {name}: {len(times)} visit(s), first at {times[0]:.1f} s" if times else f"  {name}: never visited")
print(f"{len(solve_ms)} QPs, solve time median {np.median(solve_ms):.1f} ms, p95 {np.percentile(solve_ms, 95):.1f} ms; "
      f"fallbacks {int(tour_run.fallback.sum())}; CVXPY compilations {scp.compilations}")
print("figure:", runtime.show(path_figure(tour_run, title="SCP heat MPC on `distributed` (unnormalised (7))"),
                              LESSON_ID, "tour_path"))
print("figure:", runtime.show(heat_figure(tour_run), LESSON_ID, "tour_heat"))

# %% [markdown]
# ## Checks

# %%
assert fig_gap < 1e-12, f"Figs. 2-4 differ from (6)-(7) by {fig_gap}"
assert fd_gap < 1e-6, f"heat_jacobians differs from finite differences by {fd_gap}"
assert all(len(v) > 0 for v in visits), f"POIs never visited: {[len(v) for v in visits]}"
assert reduction >= 0.30, f"J only {100 * reduction:.0f}% below hovering"
assert scp.compilations == 1 and not tour_run.fallback.any()
assert sum(n == 0 for n in literal_visits) >= 2, "the printed formulation was expected to stall"
print(f"lesson 5: all checks passed (J {100 * reduction:.0f}% below hover, every POI visited)")

# %% [markdown]
# ## What to try
# - Set `heat.rate_factor` to 0.1 in `LESSON_OVERRIDES`: every POI is still visited, but the
#   heats rise faster than one drone can serve them (measured: 24% below hover instead of 43%).
# - Shrink the trust region (`SCPHeatMPC(trust_region_m=0.3)`) or take two SCP iterations per
#   step (`iterations=2`): does the tour change? what does it cost in solve time?
# - Put back the paper's weak pull towards the origin (`xy_pull=True`).
# - Fly `conglomerate` with the same overrides: does the drone leave the basin for P2?
# - Compare with the NMPC (`recon run distributed --controller nmpc`): it solves the
#   nonlinear problem to convergence at every step instead of one convex step.
