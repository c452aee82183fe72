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
# # Lesson 6: the full NMPC in CasADi
#
# Lesson 5 linearised the heat law about a guessed path and solved one QP per step. The paper
# solves the nonlinear problem itself: the rigid body (1), the distance states (4) and the heat
# law (5)-(7) in one state $\zeta = [\iota, d, \xi]$, by IPOPT. `sandbox/control/nmpc.py` is
# that controller; this lesson rebuilds its model by hand, checks it against the controller's
# plans, and flies it.
#
# ### Variables
# States $\zeta_0..\zeta_N$ and inputs $u_0..u_{N-1}$, all decision variables (**multiple
# shooting**: every node's state is an unknown, tied to the next by a defect constraint), plus
# slacks $s_k \ge 0$ for the soft bounds. $N$ = `mpc.steps` nodes over `mpc.horizon_s`.
#
# ### Dynamics
# $$ \zeta_0 = \hat\zeta(t) \tag{2} $$
# $$ \zeta_{k+1} = F(\zeta_k, u_k) := \mathrm{RK4}(f_\zeta, \zeta_k, u_k, \Delta t), \qquad
#    f_\zeta = \big[\, f(\iota, u) \;(1),\;\; \dot d \;(4),\;\; \dot\xi \;(5)\text{-}(7) \,\big] $$
#
# ### Constraints
# $u_{\min} \le u_k \le u_{\max}$ hard; $\zeta_{\min} - s_k \le \zeta_k \le \zeta_{\max} + s_k$ for the
# heat, the distances and the flight envelope (soft, exact penalty $\rho\, s_k$).
#
# ### Cost
# $$ J = \sum_{k=0}^{N-1} w\big(\|\zeta_k\|_Q^2 + \|u_k - u_{ref}\|_R^2 + \rho\cdot s_{k+1}\big)
#        + \|\zeta_N\|_{Q_f}^2 \tag{3} $$
# with $\zeta_{ref} = 0$ (cold POIs), $u_{ref}$ the hover input, $w = \Delta t / T_s$.
#
# ### Solve
# One NLP `ca.nlpsol(..., "ipopt")`, built once with $p = [\hat\zeta, \text{POI data}]$ as a
# parameter, solved every 50 ms from the previous solution shifted by one step (primal and dual).
# This lesson flies that solver (`solver="ipopt"`, IPOPT to convergence every step). The
# project's default NMPC solves the same OCP faster by real-time iteration (one SQP step per
# period on the stage QP, `NMPCSettings.solver`, docs/speed.md); its plan is one step from
# convergence, so the defect check below is a check of the converged NLP, i.e. of IPOPT.

# %%
LESSON_ID = "06_nmpc"

import casadi as ca
import numpy as np

from sandbox.control.base import Observation
from sandbox.control.nmpc import NMPC, PRESETS, NMPCSettings, preset_params
from sandbox.grading import runtime
from sandbox.loop import run
from sandbox.metrics import constraint_table, visit_times
from sandbox.model.distance import distance_rates
from sandbox.model.heat import heat_rates
from sandbox.model.layout import N_STATE, S
from sandbox.model.quadrotor import QuadrotorModel
from sandbox.plots.run import path_figure
from sandbox.scenario import load_scenario

TEST_MODE = runtime.test_mode()

# %% [markdown]
# ## Exercise 1: one RK4 step
#
# The transcription $F$ is one classic Runge-Kutta step with $u$ held over the interval:
#
# $$ k_1 = f(x, u),\; k_2 = f(x + \tfrac{\Delta t}{2} k_1, u),\; k_3 = f(x + \tfrac{\Delta t}{2} k_2, u),\;
#    k_4 = f(x + \Delta t\, k_3, u), \qquad x^+ = x + \tfrac{\Delta t}{6}(k_1 + 2k_2 + 2k_3 + k_4). $$
#
# Write it so it works on numbers *and* on CasADi symbols (only `+`, `*` and calls of `f`).

# %%
def rk4_step(f, x, u, dt):
    """x_next of one RK4 step of x_dot = f(x, u), u constant; x, u numbers, arrays or CasADi symbols."""
    # BEGIN EXERCISE rk4_step
    k1 = f(x, u)
    k2 = f(x + dt / 2 * k1, u)
    k3 = f(x + dt / 2 * k2, u)
    k4 = f(x + dt * k3, u)
    return x + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    # END EXERCISE


# %% [markdown]
# ## Exercise 2: the stacked dynamics $f_\zeta$
#
# $\zeta = [\iota\ (12),\ d\ (N_d),\ \xi\ (N_\xi)]$ (layout `S` for $\iota$). Return the CasADi
# column $\dot\zeta = [f(\iota, u),\ \dot d,\ \dot\xi]$ using the library's model functions,
# which accept `xp=ca`:
# - $f(\iota, u)$: `f_iota(iota, u)` (a `casadi.Function`, equation (1));
# - $\dot d_i = -[\cos(\alpha_i + \psi), \sin(\alpha_i + \psi)]\cdot[v_x, v_y]$: `distance_rates`;
# - $\dot\xi$ from the drone's planar position $(x, y)$: `heat_rates` (it includes the rate factor).

# %%
def zeta_dot(z, u, f_iota, angles_rad, pois, heat):
    """d zeta / dt as one CasADi column.

    z: CasADi column of 12 + n_d + n_xi (n_d = len(angles_rad), n_xi = pois.n); u: CasADi (4,);
    f_iota: casadi.Function (x, u) -> x_dot of (1); angles_rad: the rays' body-frame angles;
    pois: sandbox.model.heat.POIGains; heat: HeatParams.
    """
    # BEGIN EXERCISE zeta_dot
    n_d = len(angles_rad)
    iota = z[:N_STATE]
    xi = z[N_STATE + n_d:]
    d_dot = distance_rates(iota[S.VX], iota[S.VY], iota[S.PSI], angles_rad, xp=ca)
    xi_dot = heat_rates(ca.vertcat(iota[S.X], iota[S.Y]), xi, pois, heat, xp=ca)
    return ca.vertcat(f_iota(iota, u), d_dot, xi_dot)
    # END EXERCISE


# %% [markdown]
# ## The formulation: presets
#
# The notes in docs/paper.md#the-printed-formulation-stalls and lesson 5 found that the printed
# formulation stalls. The
# controller names its formulations as presets: NMPC settings plus the `Params` overrides the
# shared model (plant *and* controller) needs, applied through `load_scenario(name, overrides)`.
# The lesson reads them at run time (the project's calibration may move them):

# %%
for name, preset in PRESETS.items():
    print(f"preset {name!r}: settings {preset['settings']}, params {preset['params']}")

world = load_scenario("distributed", preset_params("default"))
nmpc = NMPC(NMPCSettings.from_preset("default", solver="ipopt"))
print(f"horizon {world.params.mpc.horizon_s:g} s in {world.params.mpc.steps} steps; "
      f"heat rate factor {world.params.heat.rate_factor:g}, normalised (7): {world.params.heat.gaussian_normalised}")

# %% [markdown]
# ## Fly the default preset on `distributed`
#
# Five POIs over 10 x 10 m, the drone starting in the lower-left corner.

# %%
fly_s = 15.0 if TEST_MODE else 60.0  # P5, the second POI, is reached at about 12 s
default_run = run(world, nmpc, fly_s, gui=runtime.gui())
default_visits = [len(v) for v in visit_times(default_run)]
solve_ms = 1e3 * default_run.solve_time_s
print(f"default, {fly_s:g} s: visits per POI {default_visits}; fallbacks {int(default_run.fallback.sum())}; "
      f"solve time median {np.nanmedian(solve_ms):.0f} ms, p95 {np.nanpercentile(solve_ms, 95):.0f} ms; "
      f"NLP builds {nmpc.n_builds}")
bounds = constraint_table(default_run)
for row in bounds:
    print(f"  {row.name:16s} [{row.lower:8.3g}, {row.upper:8.3g}]  plant {row.worst_low:8.3g} .. {row.worst_high:8.3g}"
          f"  {'ok' if row.holds else 'BROKEN'}")
print("figure:", runtime.show(path_figure(default_run, title="NMPC (default preset) on `distributed`"),
                              LESSON_ID, "default_path"))

# %% [markdown]
# **The run, animated, and one weight to move.** The top view below is drawn from the run's log
# (`sandbox/plots/animate.py`, a GIF): each POI coloured by its heat, the drone's trail behind it.
# In a notebook, the slider under it flies the default NMPC for 8 s again with another heat
# weight $q_\xi$ (the diagonal of $Q$ on every heat, the paper's 5000, on a log scale): when does
# the drone stop caring about the heats, and what does a larger weight change?

# %%
from sandbox import widgets

gif = widgets.animation(default_run, runtime.figure_dir(LESSON_ID) / "default_run.gif", speedup=6.0, fps=5, dpi=60)
print("animation:", gif)
if widgets.available() and runtime.in_notebook():
    from IPython.display import Image, display

    display(Image(filename=str(gif)))
    display(widgets.weight_sliders(duration_s=8.0))
else:
    print(widgets.unavailable_reason())

# %% [markdown]
# ## Your model against the controller's plan
#
# A plan is a solution of the NLP, so it satisfies the multiple-shooting defects
# $\zeta_{k+1} - F(\zeta_k, u_k) = 0$ to IPOPT's tolerance. The closed loop runs IPOPT at
# `tol = 1e-4` (enough to fly; a plan's defects then reach 1e-5), so the lesson re-solves the
# last measured state once, from a cold start, with `tol = 1e-8`. Rebuild
# $F$ from your two functions and measure that plan's defects: if your $f_\zeta$ or your RK4
# differs from the controller's, they will not vanish. The rigid body (1) and the heat (5)-(7)
# blocks must match to 1e-6. The distance block may not: how the rays' heading evolves over the horizon is a
# modelling choice of the controller (at the time of writing the NMPC's owner is trying a
# heading frozen at the measured yaw, `NMPCSettings.ray_yaw`), while your (4) uses
# $\alpha_i + \psi_k$; the lesson prints that block's defect without asserting it. The checker
# predicts the heats with the printed law (5)-(7) alone (`cost_to_go = "none"`,
# `heat_cold = "paper"`): the default's predictor adds a cost-to-go's travel term and fades the
# cooling of a cold POI (docs/nmpc.md "Cost-to-go", docs/deviations.md 15c and 15d), which your
# $f_\zeta$ is not asked to write.

# %%
model = QuadrotorModel(world.params.drone)
pois = world.poi_gains()
angles = world.params.sensors.angles_rad
nz = N_STATE + len(angles) + pois.n
z_s, u_s = ca.SX.sym("z", nz), ca.SX.sym("u", 4)
checker = NMPC(NMPCSettings.from_preset("default", solver="ipopt", tol=1e-8, max_iter=500,
                                         cost_to_go="none", heat_cold="paper"))
checker.reset(world)
checker.act(Observation(t_s=float(default_run.t_s[-1]), state=default_run.state[-1],
                        distances_m=default_run.distances_m[-1], heat=default_run.heat[-1]))
assert not checker.info.fallback, "the tight re-solve failed"
h = checker.dt / checker.settings.rk4_substeps
z_next = z_s
for _ in range(checker.settings.rk4_substeps):
    z_next = rk4_step(lambda z, u: zeta_dot(z, u, model.f_sym, angles, pois, world.params.heat), z_next, u_s, h)
F_mine = ca.Function("F_mine", [z_s, u_s], [z_next])
plan = checker.predicted()
Z, Up = plan["zeta"], plan["u"]
gaps = np.array([np.abs(np.asarray(F_mine(Z[k], Up[k])).ravel() - Z[k + 1]) for k in range(len(Up))])
d_block = slice(N_STATE, N_STATE + len(angles))
defects = np.delete(gaps, np.r_[d_block], axis=1).max(axis=1)  # iota and xi blocks
d_defects = gaps[:, d_block].max(axis=1)
print(f"plan of {len(Up)} intervals: largest defect under your F, iota and xi blocks {defects.max():.1e}; "
      f"distance block {d_defects.max():.1e} (ray heading: {getattr(nmpc.settings, 'ray_yaw', 'state')})")

# %% [markdown]
# ## The printed formulation
#
# The same world with the `paper-literal` preset: the cooling well normalised by
# $1/(2\pi\sigma^2)$ and Q's x, y weights kept, which with $\zeta_{ref} = 0$ pull the drone to
# the map's corner (0, 0).

# %%
literal_world = load_scenario("distributed", preset_params("paper-literal"))
literal = NMPC(NMPCSettings.from_preset("paper-literal", solver="ipopt"))
literal_run = run(literal_world, literal, fly_s)
literal_visits = [len(v) for v in visit_times(literal_run)]
end_xy = literal_run.state[-1, [S.X, S.Y]]
flown = {name: float(np.linalg.norm(np.diff(r.state[:, [S.X, S.Y]], axis=0), axis=1).sum())
         for name, r in (("default", default_run), ("paper-literal", literal_run))}
print(f"paper-literal, {fly_s:g} s: visits per POI {literal_visits}; ends at ({end_xy[0]:.2f}, {end_xy[1]:.2f}) m; "
      f"path flown: paper-literal {flown['paper-literal']:.1f} m, default {flown['default']:.1f} m")
print("figure:", runtime.show(path_figure(literal_run, title="NMPC (paper-literal preset) on `distributed`"),
                              LESSON_ID, "literal_path"))

# %% [markdown]
# The drone creeps over P1, the POI next to the start, and then barely moves: the normalised
# wells of hot POIs are shallow, $h_{inc}$ is a bowl around the POIs' centroid, and $Q$'s x, y
# weights with $\zeta_{ref} = 0$ pull towards the corner (0, 0). It never reaches a second POI
# while their heats grow (docs/paper.md#the-printed-formulation-stalls). Measured: 15 s, 0.8 m of path against the
# default preset's 6.2 m; 60 s, a slow drift towards the centroid that stops short of P5, 5.8 m
# against 29.8 m. (With colder initial heats it settled in the corner instead.)

# %% [markdown]
# ## `conglomerate` (outside test mode)
#
# Three POIs in a cluster (P1, P3, P5), P4 midway and P2 far away (the paper's Fig. 5): the far
# POI heats while the drone serves the cluster. The full lesson flies the scenario's 120 s with the default preset and
# prints the paper's claims for it (`sandbox/claims.py`).

# %%
if not TEST_MODE:
    from sandbox.claims import conglomerate as conglomerate_claims
    cong = load_scenario("conglomerate", preset_params("default"))
    cong_run = run(cong, NMPC(NMPCSettings.from_preset("default", solver="ipopt")), cong.duration_s, gui=runtime.gui())
    print(f"conglomerate, {cong.duration_s:g} s: visits per POI {[len(v) for v in visit_times(cong_run)]}; "
          f"fallbacks {int(cong_run.fallback.sum())}")
    for c in conglomerate_claims(cong_run):
        print(f"  claim: {c.claim} -- {c.measured} -- {c.verdict}")
    print("figure:", runtime.show(path_figure(cong_run, title="NMPC (default preset) on `conglomerate`"),
                                  LESSON_ID, "conglomerate_path"))

# %% [markdown]
# ## Checks

# %%
assert defects.max() < 1e-6, f"your F differs from the controller's plan by {defects.max():.2e}"
assert nmpc.n_builds == 1 and not default_run.fallback.any(), "rebuilt, or a solve failed"
assert all(row.holds for row in bounds), [row.name for row in bounds if not row.holds]
assert sum(n > 0 for n in default_visits) >= 2, f"default preset visited only {default_visits}"
assert sum(n > 0 for n in default_visits) > sum(n > 0 for n in literal_visits), (
    "the printed formulation was expected to stall")
assert sum(n > 0 for n in literal_visits) == 1 and literal_visits[0] > 0, (
    f"paper-literal was expected to visit P1 only: {literal_visits}")
assert flown["paper-literal"] < 0.5 * flown["default"], (
    f"the printed formulation was expected to stall: path flown {flown}")
print(f"lesson 6: all checks passed (defects {defects.max():.1e}; default visited "
      f"{sum(n > 0 for n in default_visits)} POIs, paper-literal {sum(n > 0 for n in literal_visits)})")

# %% [markdown]
# ## What to try
# - Run the lesson outside test mode to fly `conglomerate` for 120 s: does the drone leave the
#   cluster for the lone POI, and when?
# - Fly the project's default solver (`NMPCSettings.from_preset("default")`, real-time
#   iteration): how large are the defects of its plans under your F, and the solve times?
# - `NMPC(NMPCSettings.from_preset("default", solver="ipopt", hessian="gauss-newton"))`: how many IPOPT
#   iterations (`info.extra["iterations"]`) and how much solve time, against the default Hessian?
# - Halve the horizon's steps (`{"mpc.steps": 15}` in the overrides): what changes in the path?
# - `rk4_substeps=2` in the settings: do the defects under your one-step F still vanish? Why not?
