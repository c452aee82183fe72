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
# # Lesson 4: obstacles as linear constraints
#
# The paper's drone knows nothing about the obstacles' shapes. It measures $N_d = 4$ distances
# along body-fixed rays (lesson 1) and predicts how they change, equation (4), with the ray's
# world heading $\alpha_i + \psi$ (docs/deviations.md, item 4):
#
# $$ \dot d_i = -\begin{bmatrix} \cos(\alpha_i + \psi) & \sin(\alpha_i + \psi) \end{bmatrix}
#    \begin{bmatrix} v_x \\ v_y \end{bmatrix}, \qquad d_i \ge d_{\min} = 0.40 \text{ m}. $$
#
# Linearised at hover ($v = 0$, yaw $\psi_0$) the $\psi$-term drops out (it multiplies $v$), so
# $\dot d = D v_{xy}$ with constant rows $D_i = -[\cos(\alpha_i + \psi_0), \sin(\alpha_i + \psi_0)]$.
# Append $d$ to the state, $z = [\iota, d]$, discretise $z$ with the same zero-order hold, and
# the wall becomes one more linear constraint of lesson 3's QP, at every step of the horizon:
#
# $$ d_k \ge d_{\min} - s_k, \quad s_k \ge 0, \qquad \text{cost} \mathrel{+}= \rho \textstyle\sum_k s_k. $$
#
# The slack $s$ keeps the QP feasible if the plant overshoots by a millimetre ($d_1$ depends
# only on the measured velocity); with a large $\rho$ it is an exact penalty: zero whenever the
# hard constraint can hold. The model assumes a flat obstacle facing each ray: exact for a wall
# normal to the ray, an approximation otherwise.

# %%
LESSON_ID = "04_obstacles"

import matplotlib.pyplot as plt
import numpy as np

from sandbox.control.linear_mpc import LinearMPC
from sandbox.grading import runtime
from sandbox.loop import run
from sandbox.model.layout import N_STATE, POS, S, make_state
from sandbox.plots.run import path_figure
from sandbox.scenario import load_scenario

TEST_MODE = runtime.test_mode()

# %% [markdown]
# ## Exercise: the distance states
#
# Given the continuous hover model $(A, B)$ of the 12-state drone, build the continuous model of
# $z = [\iota, d]$:
#
# $$ A_z = \begin{bmatrix} A & 0 \\ D\, E_v & 0 \end{bmatrix}, \qquad
#    B_z = \begin{bmatrix} B \\ 0 \end{bmatrix}, $$
#
# where $D E_v$ places the $N_d \times 2$ matrix $D$ in the columns of $v_x$ and $v_y$
# (`S.VX`, `S.VY`). The library discretises the result.

# %%
def augment_with_distances(A, B, angles_rad, psi_rad):
    """Continuous (A_z, B_z) of z = [iota (12), d (N_d)] with d_dot = D [vx, vy].

    A: (12, 12), B: (12, 4) NumPy arrays; angles_rad: the N_d body angles alpha_i;
    psi_rad: the yaw psi_0 of the linearisation. Rows of D: -[cos(alpha_i + psi_0), sin(alpha_i + psi_0)].
    Return A_z (12 + N_d, 12 + N_d) and B_z (12 + N_d, 4).
    """
    # BEGIN EXERCISE augment_with_distances
    n, m = B.shape
    heading = np.asarray(angles_rad, dtype=float) + psi_rad
    n_d = heading.size
    Az = np.zeros((n + n_d, n + n_d))
    Az[:n, :n] = A
    Az[n:, S.VX] = -np.cos(heading)
    Az[n:, S.VY] = -np.sin(heading)
    Bz = np.zeros((n + n_d, m))
    Bz[:n] = B
    return Az, Bz
    # END EXERCISE


# %% [markdown]
# ## Towards the wall
#
# The `wall` world: a wall at $x \in [4.9, 5.1]$ m across the whole map. The drone starts at
# (1, 1) and is sent to a waypoint behind the wall, (8, 1). The front ray sees the wall face
# 3.9 m ahead. We use $P = Q$ as terminal weight (why not lesson 3's Riccati $P$: see below).

# %%
wall = load_scenario("wall")
goal_behind_wall = np.array([8.0, 1.0, 1.8])
duration_s = 8.0 if TEST_MODE else 12.0
controller = LinearMPC(waypoints_m=[goal_behind_wall], loop=False, with_distances=True, terminal="q",
                       record=True, augment=augment_with_distances)
wall_run = run(wall, controller, duration_s, gui=runtime.gui())
front = wall_run.distances_m[:, 0]
print(f"front distance: min {front.min():.4f} m, final {front[-1]:.4f} m; "
      f"largest x {wall_run.state[:, S.X].max():.3f} m "
      f"(wall face at 4.9 m); contacts: {int(wall_run.contact.sum())}")
print(f"largest d slack used: {max(s.slack.max() for s in controller.history):.1e} m")

# %% [markdown]
# ## Why not the Riccati terminal cost?
#
# Lesson 3's $P$ is the cost-to-go of the *unconstrained* LQR: it believes the drone may keep
# flying towards the waypoint after the horizon, through the wall. So the best plan ends the
# horizon *moving fast* towards the goal: it waits, then takes a run-up so as to reach
# $d_N = 0.40$ at full speed and tilted forward. The receding horizon replays that plan at
# every step, and the drone hovers where the run-up starts. With $P = Q$ the terminal speed is
# penalised and the plan ends at rest on the constraint.

# %%
dare = LinearMPC(waypoints_m=[goal_behind_wall], loop=False, with_distances=True, terminal="dare", record=True)
dare_run = run(wall, dare, duration_s)
plan = dare.history[-1]
print(f"Riccati P: the drone stops at d = {dare_run.distances_m[-1, 0]:.3f} m; its last plan ends at "
      f"d_N = {plan.X[N_STATE, -1]:.3f} m with v_x = {plan.X[S.VX, -1]:.2f} m/s")

t = wall_run.t_s
fig, axes = plt.subplots(2, 1, figsize=(6.5, 5), sharex=True)
axes[0].plot(t, wall_run.distances_m[:, 0], label="front ray, P = Q")
axes[0].plot(dare_run.t_s, dare_run.distances_m[:, 0], "--", label="front ray, Riccati P")
axes[0].axhline(wall.params.bounds.d_min_m, color="tab:red", lw=1, label="$d_{min}$ = 0.40 m")
axes[0].set(ylabel="distance [m]", ylim=(0, 4.2), title="Flying at a wall with the distance constraint")
axes[0].legend(fontsize=8)
axes[1].plot(t, wall_run.state[:, S.VX], label="$v_x$, P = Q")
axes[1].plot(dare_run.t_s, dare_run.state[:, S.VX], "--", label="$v_x$, Riccati P")
axes[1].set(xlabel="time [s]", ylabel="$v_x$ [m/s]")
axes[1].legend(fontsize=8)
print("figure:", runtime.show(fig, LESSON_ID, "wall"))

# %% [markdown]
# ## Why it cannot go around: the paper's limitation (ii)
#
# "Due to the lack of knowledge of the obstacles' geometry, it is impossible to plan a suitable
# path to avoid obstacles but only to avoid collisions." The `obstacle` world has a 2 x 2 m box
# at the centre ($[4, 6] \times [4, 6]$). Send the drone from (2, 5) to (8, 5), straight behind
# it: it stops 0.40 m from the face and stays. The quadratic cost only says "get closer", and
# the four rays say nothing about where the box ends: a local minimum.
#
# Offset the goal to $y = 6.2$, just past the box's edge, and it slides along the face until the
# front ray slips past the corner; the model then sees free space ahead, but the drone's body
# (radius 0.375 m) does not fit: it clips the corner. Four rays see four lines, not a box.

# %%
box = load_scenario("obstacle")
box_s = 6.0 if TEST_MODE else 12.0
stuck = LinearMPC(waypoints_m=[(8.0, 5.0, 1.8)], loop=False, with_distances=True, terminal="q")
stuck_run = run(box, stuck, box_s, initial_state=make_state((2.0, 5.0, 1.8)))
corner = LinearMPC(waypoints_m=[(8.0, 6.2, 1.8)], loop=False, with_distances=True, terminal="q")
corner_run = run(box, corner, box_s, initial_state=make_state((2.0, 5.0, 1.8)))
stuck_gap_m = float(np.linalg.norm(stuck_run.state[-1, POS] - (8.0, 5.0, 1.8)))
print(f"goal behind the box: stopped at x = {stuck_run.state[-1, S.X]:.3f} m, front d = "
      f"{stuck_run.distances_m[-1, 0]:.3f} m, still {stuck_gap_m:.2f} m from the goal; "
      f"contacts {int(stuck_run.contact.sum())}")
print(f"goal 0.2 m past the edge: {int(corner_run.contact.sum())} control periods in contact with the box")
fig = path_figure(stuck_run, title="Goal straight behind the box: stuck at d = 0.40 m")
fig.axes[0].plot(8.0, 5.0, "*", ms=12, color="tab:purple", label="goal")
fig.axes[0].plot(corner_run.state[:, S.X], corner_run.state[:, S.Y], color="tab:red", lw=1, label="goal at y = 6.2")
fig.axes[0].plot(8.0, 6.2, "*", ms=12, color="tab:red")
fig.axes[0].legend(fontsize=8, loc="upper right")
print("figure:", runtime.show(fig, LESSON_ID, "box"))

# %% [markdown]
# ## Checks

# %%
assert front.min() >= 0.38, f"the front distance fell to {front.min():.3f} m"
assert abs(front[-1] - 0.40) < 0.01, f"stopped at {front[-1]:.3f} m instead of 0.40 m"
assert wall_run.state[:, S.X].max() < 4.9 and not wall_run.contact.any(), "the drone crossed or touched the wall"
assert dare_run.distances_m[-1, 0] > 0.5, "with the Riccati P the drone should stop short"
assert stuck_gap_m > 4.0 and not stuck_run.contact.any(), "the drone should be stuck in front of the box"
assert corner_run.contact.any(), "the corner case should show the rays' blind spot"
print("lesson 4: all checks passed")

# %% [markdown]
# ## What to try
# - Raise `d_min` (`sandbox.params.override(params, {"bounds.d_min_m": 0.8})`) on a copy of the
#   scenario (`dataclasses.replace(wall, params=...)`) and check the stopping distance.
# - Fly the wall with the start yaw at 0.5 rad (make_state(..., euler_rad=(0, 0, 0.5)) as
#   `initial_state`): the front ray is oblique, equation (4) is then only approximate. Does the
#   drone still stop in time? (The linearisation uses the yaw of the scenario's start.)
# - Add diagonal rays (`sensors.angles_rad`) and retry the corner case.
# - Add `sensors.noise_std_m = 0.02`: what happens to the slack and to the minimum distance?
