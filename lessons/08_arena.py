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
# # Lesson 8: the flying-arena experiment
#
# The paper's last experiment (Section IV-B, Fig. 12) flies a real quadrotor in a 3 x 5 m arena
# over three POIs with different heating gains, $K_{inc}$ = 1.0, 1.5 and 0.5, and the speed
# limited to $|v_x|, |v_y| \le 0.6$ m/s. The expected outcome: the POI that heats fastest is
# visited most often, the slowest least. `worlds/arena.toml` holds the world; the speed bound is
# a scenario parameter (`[params.bounds] vxy_m_s = 0.6`), so plant checks and controller agree.
#
# Two things change with the room's size.
#
# **The heating scale.** With the paper's $l_{\max}$ = 10 m, $s = (l/l_{\max})^2 \le 0.34$ in a
# 3 x 5 m room, and $h_{inc} = 2K_{inc}\, s\, \operatorname{sech}^2 s$ of (6) only ever runs on its
# lower, slow branch. The scenario sets `l_max_m = "auto"`: each POI's $l_{\max}$ is its distance
# to the farthest corner of the map (docs/paper.md#d13-l_max), so the far end of the room is near the
# peak of (6) at $l = 0.878\, l_{\max}$.
#
# **Visits.** A visit starts when the drone comes within $r$ = 1 m of a POI; the next one counts
# only after it has left beyond $r_{\text{re-arm}}$ = 1.5 m (hysteresis: no double counts while
# it hovers on the edge).

# %%
LESSON_ID = "08_arena"

import matplotlib.pyplot as plt
import numpy as np

from sandbox.claims import arena as arena_claims
from sandbox.control.nmpc import NMPC, NMPCSettings, preset_params
from sandbox.grading import runtime
from sandbox.loop import run
from sandbox.metrics import DEFAULT_RADIUS_M, DEFAULT_REARM_M, constraint_table, visit_times
from sandbox.model.heat import h_inc
from sandbox.model.layout import S
from sandbox.plots.run import heat_figure, path_figure
from sandbox.scenario import load_scenario

TEST_MODE = runtime.test_mode()

# %% [markdown]
# ## Exercise 1: $l_{\max}$ = "auto"
#
# For POIs at $(x_i, y_i)$ on a map $[0, L_x] \times [0, L_y]$, return each POI's distance to the
# farthest of the four corners.

# %%
def l_max_auto(poi_xy_m, map_size_m):
    """(N,) distances in m from each POI (poi_xy_m: (N, 2)) to its farthest map corner; map_size_m = (Lx, Ly)."""
    # BEGIN EXERCISE l_max_auto
    xy = np.atleast_2d(np.asarray(poi_xy_m, dtype=float))
    lx, ly = map_size_m
    dx = np.maximum(xy[:, 0], lx - xy[:, 0])
    dy = np.maximum(xy[:, 1], ly - xy[:, 1])
    return np.hypot(dx, dy)
    # END EXERCISE


# %%
world = load_scenario("arena", preset_params("default"))
poi_xy = np.array([p.xy_m for p in world.pois])
mine = l_max_auto(poi_xy, world.map_size_m)
lib = world.poi_gains().l_max_m
print(f"arena {world.map_size_m[0]:g} x {world.map_size_m[1]:g} m; |vx|, |vy| <= {world.params.bounds.vxy_m_s:g} m/s")
for p, l_mine, l_lib in zip(world.pois, mine, lib, strict=True):
    print(f"  {p.name} at {p.xy_m}: K_inc {p.k_inc:g}, l_max yours {l_mine:.3f} m, scenario's {l_lib:.3f} m")

l = np.linspace(0, np.hypot(*world.map_size_m), 200)
fig, ax = plt.subplots(figsize=(6, 3.5))
for l_max, style in ((10.0, "--"), (float(mine.max()), "-")):
    ax.plot(l, h_inc(l, 1.0, l_max), style, label=f"$l_{{\\max}}$ = {l_max:.2f} m")
ax.set_xlabel("l [m]"), ax.set_ylabel("$h_{inc}$ for $K_{inc}$ = 1"), ax.legend()
ax.set_title("(6) over the arena's distances")
print("figure:", runtime.show(fig, LESSON_ID, "h_inc_arena"))

# %% [markdown]
# ## Exercise 2: visits with hysteresis
#
# Given the sample times $t_k$ and the drone's distance $l_k$ to one POI, return the times at
# which a visit starts: the first sample with $l_k < r$ while *armed*; after it the counter is
# disarmed until a sample with $l_k > r_{\text{re-arm}}$. The drone starts armed.

# %%
def visit_starts(t_s, dist_m, radius_m, rearm_m):
    """Start times (list of float, s) of the visits of one POI from its distance samples."""
    # BEGIN EXERCISE visit_starts
    starts, armed = [], True
    for t, d in zip(t_s, dist_m, strict=True):
        if armed and d < radius_m:
            starts.append(float(t))
            armed = False
        elif not armed and d > rearm_m:
            armed = True
    return starts
    # END EXERCISE


# %% [markdown]
# ## Fly it
#
# The NMPC of lessons 6-7 with its default preset (`preset_params("default")` applied to the
# scenario, on top of the arena's own parameters). Test mode flies 25 s, the full lesson the
# scenario's 60 s.

# %%
fly_s = 25.0 if TEST_MODE else world.duration_s
nmpc = NMPC(NMPCSettings.from_preset("default"))
arena_run = run(world, nmpc, fly_s, gui=runtime.gui())
xy = arena_run.state[:, [S.X, S.Y]]
visits = [visit_starts(arena_run.t_s, np.linalg.norm(xy - p, axis=1), DEFAULT_RADIUS_M, DEFAULT_REARM_M)
          for p in poi_xy]
v_axis = float(np.abs(arena_run.state[:, [S.VX, S.VY]]).max())
v_norm = float(np.hypot(arena_run.state[:, S.VX], arena_run.state[:, S.VY]).max())
print(f"arena, {fly_s:g} s: fallbacks {int(arena_run.fallback.sum())}; max |vx|, |vy| {v_axis:.3f} m/s, "
      f"max planar speed {v_norm:.3f} m/s")
for p, times in zip(world.pois, visits, strict=True):
    print(f"  {p.name} (K_inc {p.k_inc:g}): {len(times)} visit(s) at {', '.join(f'{t:.1f}' for t in times)} s")
claims = arena_claims(arena_run)
for c in claims:
    print(f"  claim: {c.claim} -- {c.measured} -- {c.verdict}")
print("figure:", runtime.show(path_figure(arena_run, title="NMPC in the arena"), LESSON_ID, "arena_path"))
print("figure:", runtime.show(heat_figure(arena_run), LESSON_ID, "arena_heat"))

# %% [markdown]
# The speed bound is a bound on each axis, as in the paper: the planar speed may reach
# $0.6\sqrt2 \approx 0.85$ m/s on a diagonal. It is soft in the NMPC (exact penalty, lesson 7),
# so the plant may exceed it by a hair; the project's checks allow 1%.

# %% [markdown]
# ## Checks

# %%
bounds = constraint_table(arena_run)
assert np.allclose(mine, lib, atol=1e-12), f"l_max: yours {mine}, the scenario's {lib}"
assert visits == visit_times(arena_run), "your visits differ from sandbox.metrics.visit_times"
assert v_axis <= 1.01 * world.params.bounds.vxy_m_s, f"|v| reached {v_axis:.3f} m/s"
assert all(row.holds for row in bounds), [row.name for row in bounds if not row.holds]
assert not arena_run.fallback.any(), "a solve failed"
assert all(len(v) > 0 for v in visits), f"a POI was never visited: {[len(v) for v in visits]}"
assert all(c.holds for c in claims), [c.claim for c in claims if not c.holds]
print(f"lesson 8: all checks passed (max |v| {v_axis:.3f} m/s, visits {[len(v) for v in visits]})")

# %% [markdown]
# ## What to try
# - Put back the paper's $l_{\max}$ = 10 m: copy `worlds/arena.toml`, set `l_max_m = 10.0`, load
#   it by path. Do the visit counts still follow $K_{inc}$?
# - Loosen the speed bound (`{"bounds.vxy_m_s": 1.0}` in the overrides): more visits per minute?
# - Swap the gains of P2 and P3 in a copy of the world: does the visiting order follow?
# - The re-arm radius: count visits with `rearm_m = radius_m` and watch the count jump.
