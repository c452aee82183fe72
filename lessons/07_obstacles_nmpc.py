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
# # Lesson 7: obstacles in the NMPC, with distance states
#
# Lesson 4 put the ray distances into a linear model; lesson 6's $\zeta$ already carries them.
# Each ray $i$ (body angle $\alpha_i$: front, left, back, right) measures $d_i$, and the model
# assumes a flat obstacle facing the ray:
#
# $$ \dot d_i = -\big[\cos(\alpha_i + \psi),\ \sin(\alpha_i + \psi)\big] \cdot [v_x, v_y] \tag{4} $$
#
# with the bound $d_i \ge d_{\min}$ = 0.40 m at every node. The NMPC makes it **soft**: a slack
# $s \ge 0$ per node and ray, $d_i + s \ge d_{\min}$, and the cost $\rho\, s$ (an exact
# penalty). Soft, because the measured $d$ can start a hair below the bound (the plant lags the
# model), and a hard bound would then make the NLP infeasible; exact, because for $\rho$ above
# the bound's multiplier the soft problem has the hard problem's solution whenever that exists.

# %%
LESSON_ID = "07_obstacles_nmpc"

import casadi as ca
import matplotlib.pyplot as plt
import numpy as np

from sandbox.control.nmpc import NMPC, NMPCSettings, preset_params
from sandbox.grading import runtime
from sandbox.loop import run
from sandbox.metrics import constraint_table, min_clearance_m, visit_times
from sandbox.model.layout import S
from sandbox.plots.run import draw_path, path_figure
from sandbox.scenario import load_scenario

TEST_MODE = runtime.test_mode()

# %% [markdown]
# ## Exercise: the smallest slack
#
# For a soft box $\text{lower} - s \le z \le \text{upper} + s$, $s \ge 0$, the cheapest feasible
# slack is how far $z$ lies outside the box, zero inside it. Elementwise, with either bound
# possibly infinite ($-\infty$ / $+\infty$: no bound on that side):
#
# $$ s^\star(z) = \max\big(0,\ \text{lower} - z,\ z - \text{upper}\big). $$
#
# The exact penalty pays $\rho\, s^\star$; the lesson measures it on the plant and on the plans.

# %%
def soft_slack(z, lower, upper):
    """The smallest s >= 0 with lower - s <= z <= upper + s, elementwise (NumPy; bounds may be +-inf)."""
    # BEGIN EXERCISE soft_slack
    z = np.asarray(z, dtype=float)
    below = np.asarray(lower, dtype=float) - z
    above = z - np.asarray(upper, dtype=float)
    return np.maximum(0.0, np.maximum(below, above))
    # END EXERCISE


# %% [markdown]
# ## Why "exact": a one-variable example
#
# $\min_x (x - 2)^2$ s.t. $x \le 1$: the solution is $x = 1$, the bound's multiplier
# $\lambda = 2$. Softened, $\min_{x, s} (x - 2)^2 + \rho s$ s.t. $x - s \le 1$, $s \ge 0$: the
# penalty is exact for $\rho > \lambda$ (then $x = 1$, $s = 0$) and leaks below it
# ($x = 2 - \rho/2$).

# %%
x, s, rho = ca.SX.sym("x"), ca.SX.sym("s"), ca.SX.sym("rho")
toy = ca.nlpsol("toy", "ipopt", {"x": ca.vertcat(x, s), "p": rho, "f": (x - 2) ** 2 + rho * s, "g": x - s},
                {"print_time": False, "ipopt.print_level": 0, "ipopt.sb": "yes"})
toy_x = {}
for r in (1.0, 3.0, 100.0):
    sol = toy(x0=[0, 0], p=r, lbx=[-ca.inf, 0], ubx=[ca.inf, ca.inf], ubg=1.0, lbg=-ca.inf)
    toy_x[r] = float(sol["x"][0])
    print(f"rho = {r:5g}: x = {toy_x[r]:.4f}, smallest slack {float(soft_slack(toy_x[r], -np.inf, 1.0)):.4f}")

# %% [markdown]
# ## `wall`: stop in front of it
#
# A wall at x = 5 m splits the map; P4 and P5 lie behind it. The NMPC (the default preset, as in
# lesson 6: `preset_params("default")` applied to the scenario; here with the project's default
# solver, the real-time iteration of docs/speed.md, which solves the same OCP) cools P1-P3 and
# then, at about 19 s, heads for the POIs it cannot reach, until the front ray's bound stops it.
#
# The plant lags the model a little (the controller sees the drone every 50 ms; PyBullet's
# motors are not the model's instantaneous forces), so a plan that touches $d_{\min}$ exactly
# lets the plant overshoot it by a centimetre or two. The controller's predictor therefore keeps
# $d \ge d_{\min} + $ `d_backoff_m`, a margin in `NMPCSettings`; the lesson prints the value in use
# (it belongs to the NMPC's calibration, not to this lesson).

# %%
wall_s = 25.0 if TEST_MODE else 60.0  # the drone reaches the wall at about 19 s
wall = load_scenario("wall", preset_params("default"))
nmpc = NMPC(NMPCSettings.from_preset("default"))
backoff = getattr(nmpc.settings, "d_backoff_m", 0.0)
print(f"predictor's distance margin d_backoff_m = {backoff:g} m "
      f"(the plan keeps d >= {wall.params.bounds.d_min_m + backoff:g} m)")
wall_run = run(wall, nmpc, wall_s, gui=runtime.gui())
d_min = wall.params.bounds.d_min_m
front = wall_run.distances_m[:, wall_run.ray_names.index("front")]
plant_slack = soft_slack(wall_run.distances_m, d_min, np.inf)
wall_boxes = [b for o in wall_run.meta["scenario"]["obstacles"] for b in o["boxes"]]
wall_face = min(b["center_m"][0] - b["size_m"][0] / 2 for b in wall_boxes)
x_max = float(wall_run.state[:, S.X].max())
print(f"wall, {wall_s:g} s: visits per POI {[len(v) for v in visit_times(wall_run)]}; max x {x_max:.2f} m "
      f"(wall face at {wall_face:.2f} m); min front distance {front.min():.3f} m (bound {d_min:g} m); "
      f"contact steps {int(wall_run.contact.sum())}; fallbacks {int(wall_run.fallback.sum())}")
print(f"plant: largest distance slack {plant_slack.max():.4f} m")

plan = nmpc.predicted()
lay = nmpc.layout
plan_slack = soft_slack(plan["zeta"][1:, lay.d], d_min, np.inf)
print(f"last plan: front distance {plan['zeta'][0, lay.d][0]:.3f} -> {plan['zeta'][-1, lay.d][0]:.3f} m; "
      f"largest slack {plan_slack.max():.2e} m")

fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(11, 4.5))
draw_path(ax1, wall_run, title="NMPC on `wall`")
ax2.plot(wall_run.t_s, front, label="front ray $d_1$")
ax2.axhline(d_min, color="k", ls="--", label="$d_{\\min}$")
ax2.set_xlabel("t [s]"), ax2.set_ylabel("distance [m]"), ax2.set_ylim(0, 5), ax2.legend()
fig.tight_layout()
print("figure:", runtime.show(fig, LESSON_ID, "wall"))

# %% [markdown]
# ## `obstacle`: a box in the middle of the map
#
# Four rays see a box only when one of them points at it. Approached diagonally, the corner is
# between the rays: (4) keeps predicting $d = $ the sensor's range for every ray, and the
# prediction learns of the box only when a ray finally hits it, possibly already within
# $d_{\min}$. The flat-obstacle model is exact for a wall normal to the ray, an approximation
# for a box: a ray sweeping onto a corner, or meeting a face obliquely, changes faster than (4)
# predicts. `worlds/obstacle.toml` therefore deviates from the paper in two scenario-local
# settings (docs/calibration.md): eight rays every 45 degrees (`[params.sensors]`) and a 0.2 m
# predictor margin (`[controller.nmpc] d_backoff_m`), so the plan keeps $d \ge$ 0.60 m near the
# box. The full run (outside test mode) flies `obstacle` for 90 s with the scenario's own NMPC
# settings and prints what happens: watch the contact steps and the smallest clearance.

# %%
if not TEST_MODE:
    box_world = load_scenario("obstacle", preset_params("default"))
    box_settings = box_world.controller.get("nmpc", {})
    print(f"obstacle: {len(box_world.params.sensors.angles_rad)} rays; the scenario's NMPC settings {box_settings}")
    box_run = run(box_world, NMPC(NMPCSettings.from_preset("default", **box_settings)), 90.0, gui=runtime.gui())
    print(f"obstacle, 90 s: visits per POI {[len(v) for v in visit_times(box_run)]}; smallest clearance to the box "
          f"{min_clearance_m(box_run):.3f} m; contact steps {int(box_run.contact.sum())}; "
          f"fallbacks {int(box_run.fallback.sum())}")
    print("figure:", runtime.show(path_figure(box_run, title="NMPC on `obstacle`"), LESSON_ID, "obstacle_path"))

# %% [markdown]
# ## Checks

# %%
assert abs(toy_x[100.0] - 1.0) < 1e-4 and abs(toy_x[3.0] - 1.0) < 1e-4, "the penalty should be exact for rho > 2"
assert abs(toy_x[1.0] - 1.5) < 1e-4, "below the multiplier the penalty leaks: x = 2 - rho / 2"
assert front.min() >= 0.38, f"front distance {front.min():.3f} m < 0.38 m (margin d_backoff_m = {backoff:g} m)"
assert front.min() < 0.6, f"the drone never reached the wall (min front distance {front.min():.2f} m)"
assert x_max < wall_face and not wall_run.contact.any(), (
    f"crossed or touched the wall (margin d_backoff_m = {backoff:g} m)")
assert plant_slack.max() <= 0.02, f"the plant's distance slack reached {plant_slack.max():.3f} m"
assert plan_slack.max() < 1e-3, f"the plan needs a slack of {plan_slack.max():.2e} m: not exact"
assert all(row.holds for row in constraint_table(wall_run)), "a bound broke on the plant"
print(f"lesson 7: all checks passed (front distance >= {front.min():.3f} m, plan slack {plan_slack.max():.1e} m)")

# %% [markdown]
# ## What to try
# - Make the distance penalty weak: `NMPCSettings.from_preset("default", slack_weight_d=1.0)`. How
#   far past $d_{\min}$ does the plan go before heat wins?
# - Remove the predictor's margin (`NMPCSettings.from_preset("default", d_backoff_m=0.0)`): how
#   close does the plant come to the wall? (Measured at the time of writing, 25 s: 0.401 m
#   without it, 0.421 m with 0.02 m, no contact either way; with an earlier NMPC the plant
#   overshot to 0.382 m and touched the wall without the margin.)
# - Rotate the drone's start (`load_scenario("wall", {...})` with a different `start_yaw_rad` in a
#   copy of `worlds/wall.toml`): the wall is then seen by a ray at $\alpha_i + \psi$.
# - Fly `obstacle` for 90 s (run the lesson outside test mode) and look for the step where a ray
#   first sees the box: what was the drone's velocity relative to the rays?
# - Fly `obstacle` with the paper's four rays
#   (`load_scenario("obstacle", {"sensors.angles_rad": [0.0, math.pi / 2, math.pi, 3 * math.pi / 2]})`)
#   or with the default margin (`d_backoff_m=0.02`): does the drone touch the box, and where?
