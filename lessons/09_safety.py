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
# # Lesson 9: a safety filter, a control barrier function in CVXPY
#
# Lessons 4 and 7 put the obstacles into the MPC: the constraints hold only as long as the
# optimiser succeeds and its model is right. A **safety filter** sits between any controller and
# the plant instead: it takes the controller's input and changes it only when it would lead
# towards an obstacle. The filter of `sandbox/control/safety.py` (docs/safety.md) works on the
# planar acceleration $a$ (the attitude loop realises it) and on the points $q$ where the rays
# hit something. For one point, the **barrier** is the clearance beyond a safe distance:
#
# $$ h(p) = \lVert p - q \rVert - d_{\text{safe}}, \qquad n = \frac{p - q}{\lVert p - q \rVert}. $$
#
# $h \ge 0$ is the safe set. $a$ appears only in the second derivative (relative degree 2):
#
# $$ \dot h = n \cdot v, \qquad
#    \ddot h = n \cdot a + \frac{\lVert v \rVert^2 - (n \cdot v)^2}{\lVert p - q \rVert}. $$
#
# The **exponential CBF** condition asks $\psi_1 = \dot h + k h$ to obey $\dot \psi_1 + k \psi_1 \ge 0$:
# then $\psi_1$ and $h$ can only decay towards zero as $e^{-kt}$ and never cross it. Written out,
#
# $$ \ddot h + 2 k \dot h + k^2 h \ge 0 \iff
#    n \cdot a \ \ge\ b = -2 k\, n \cdot v - k^2 h - \frac{\lVert v \rVert^2 - (n \cdot v)^2}{\lVert p - q \rVert}, $$
#
# one **linear** inequality in $a$ per point. The filter is the closest safe acceleration, a QP:
#
# $$ \min_{a,\, s \ge 0} \lVert a - a_{\text{des}} \rVert^2 + \rho\, s \quad \text{s.t.} \quad
#    N a \ge b - s, \quad |a_x|, |a_y| \le a_{\max}. $$
#
# The slack $s$ with a large $\rho$ is lesson 7's exact penalty: zero whenever braking within
# $a_{\max}$ can meet every row; when it cannot, the drone brakes as hard as it may.

# %%
LESSON_ID = "09_safety"

import math

import cvxpy as cp
import matplotlib.pyplot as plt
import numpy as np

from sandbox.control.base import ControllerInfo
from sandbox.control.lqr import HoverLQR
from sandbox.control.safety import SafetyLayer, SafetySettings
from sandbox.grading import runtime
from sandbox.loop import run
from sandbox.metrics import min_clearance_m
from sandbox.model.layout import S, make_state
from sandbox.plots.safety import safety_figure
from sandbox.scenario import load_scenario

TEST_MODE = runtime.test_mode()

# %% [markdown]
# ## Exercise 1: the CBF rows
#
# Given the drone's planar position $p$ (m) and velocity $v$ (m/s), the obstacle points
# (an $m \times 2$ array), $d_{\text{safe}}$ and $k$, return $N$ ($m \times 2$, row $j$ is
# $n_j$) and $b$ ($m$ entries), so that the condition reads $N a \ge b$. NumPy, vectorised.

# %%
def cbf_rows(p_xy, v_xy, points, d_safe_m, k_1_s):
    """Rows (N, b) of the second-order CBF conditions N a >= b, one per obstacle point.

    p_xy, v_xy: (2,) position (m) and velocity (m/s); points: (m, 2) obstacle points (m);
    d_safe_m: the distance kept (m); k_1_s: the rate k (1/s). Returns N (m, 2), b (m,).
    """
    # BEGIN EXERCISE cbf_rows
    p = np.asarray(p_xy, dtype=float)
    v = np.asarray(v_xy, dtype=float)
    r = p - np.asarray(points, dtype=float).reshape(-1, 2)
    dist = np.linalg.norm(r, axis=1)
    n = r / dist[:, None]
    h = dist - d_safe_m
    h_dot = n @ v
    curvature = (v @ v - h_dot**2) / dist
    b = -2.0 * k_1_s * h_dot - k_1_s**2 * h - curvature
    return n, b
    # END EXERCISE


# %% [markdown]
# ### Check it against the definition
#
# Along a path $p(t) = p_0 + v_0 t + a t^2 / 2$ with a constant $a$, the row says
# $N a - b = \ddot h + 2 k \dot h + k^2 h$ at $t = 0$. Finite differences of $h$ give the
# right-hand side without any of the formulas above.

# %%
rng = np.random.default_rng(9)
p0, v0, a0 = np.array([2.0, 5.0]), np.array([0.9, 0.3]), np.array([-1.0, 0.5])
q = np.array([[4.0, 5.2], [4.0, 5.9]])
k, d_safe, eps = 3.0, 0.40, 1e-4
N, b = cbf_rows(p0, v0, q, d_safe, k)


def h(t):
    return np.linalg.norm(p0 + v0 * t + 0.5 * a0 * t**2 - q, axis=1) - d_safe


h_dot_fd = (h(eps) - h(-eps)) / (2 * eps)
h_ddot_fd = (h(eps) - 2 * h(0.0) + h(-eps)) / eps**2
fd_gap = float(np.max(np.abs((N @ a0 - b) - (h_ddot_fd + 2 * k * h_dot_fd + k**2 * h(0.0)))))
print(f"N a - b against finite differences of h: largest gap {fd_gap:.2e}")

# %% [markdown]
# ## Exercise 2: the filter's QP
#
# Build and solve the QP above in CVXPY with Clarabel (`solver=cp.CLARABEL`) and return the
# safe acceleration, a NumPy array of 2. When `a_des` already meets every row, it must come back
# unchanged (to the solver's accuracy).

# %%
def safe_acceleration(a_des, N, b, a_max, slack_weight=1e4):
    """The planar acceleration closest to a_des with N a >= b - s, s >= 0 (cost rho s) and
    |a_x|, |a_y| <= a_max, solved by CVXPY (Clarabel). Returns a (2,) NumPy array."""
    # BEGIN EXERCISE safe_acceleration
    a = cp.Variable(2)
    s = cp.Variable(nonneg=True)
    N = np.asarray(N, dtype=float).reshape(-1, 2)
    b = np.asarray(b, dtype=float).reshape(-1)
    objective = cp.Minimize(cp.sum_squares(a - np.asarray(a_des, dtype=float)) + slack_weight * s)
    constraints = [N @ a >= b - s, cp.abs(a) <= a_max]
    cp.Problem(objective, constraints).solve(solver=cp.CLARABEL)
    return np.asarray(a.value, dtype=float)
    # END EXERCISE


# %% [markdown]
# ## What the filter does to one command
#
# The drone at $p_0$ flies at 0.95 m/s towards two points of a wall 2 m ahead and asks to keep
# accelerating. The rows bite only when the wall is close enough for the speed: the figure
# scans the distance and shows the commanded and the filtered forward acceleration.

# %%
gaps = np.linspace(0.45, 3.0, 60)


def wall_pts(gap):
    """Two points of a wall `gap` m ahead of p0 (along +x), 0.6 m apart."""
    return np.array([[p0[0] + gap, p0[1] - 0.3], [p0[0] + gap, p0[1] + 0.3]])


a_ask, v_fwd = np.array([1.0, 0.0]), np.array([0.95, 0.0])
a_safe = np.array([safe_acceleration(a_ask, *cbf_rows(p0, v_fwd, wall_pts(g), d_safe, k), 7.0) for g in gaps])
bites = gaps[np.argmax(a_safe[:, 0] >= a_ask[0] - 1e-4)]
print(f"at 0.95 m/s the filter leaves the command alone beyond {bites:.2f} m from the wall, brakes nearer")

fig, ax = plt.subplots(figsize=(6.5, 3.8))
ax.plot(gaps, np.full_like(gaps, a_ask[0]), "--", color="0.4", label="asked $a_x$")
ax.plot(gaps, a_safe[:, 0], color="tab:orange", label="filtered $a_x$")
ax.axvline(d_safe, color="tab:red", lw=1, label="$d_{safe}$")
ax.set(xlabel="distance to the wall [m]", ylabel="$a_x$ [m/s$^2$]", title=f"the CBF filter at 0.95 m/s, k = {k:g} /s")
ax.grid(alpha=0.3), ax.legend(fontsize=8)
print("figure:", runtime.show(fig, LESSON_ID, "filter"))

# %% [markdown]
# ## A corner case, flown without and with your filter
#
# A controller that does not look where it goes: the hover LQR of lesson 3's family flying at
# 0.9 m/s along a fixed heading, 0.3 rad left of the box in `obstacle` (footprint
# $[4, 6] \times [4, 6]$ m, the paper's four rays). Alone it flies into the box. Behind the
# layer, with your `cbf_rows` and `safe_acceleration` in place of the library's
# (`SafetyLayer(inner, barrier=..., project=...)`), the filter bends the path along the face;
# the recovery half of the layer (an LQR hover when the state leaves its feasible set) stays on.

# %%
class Rammer:
    """Flies at speed_m_s along heading_rad with the hover LQR, whatever is in the way."""

    name = "rammer"

    def __init__(self, heading_rad=0.3, speed_m_s=0.9):
        self.heading, self.speed = heading_rad, speed_m_s

    def reset(self, scenario):
        self.lqr, self.z = HoverLQR(scenario.params), scenario.start_xyz_m[2]
        self.info = ControllerInfo()

    def act(self, obs):
        e = np.array([math.cos(self.heading), math.sin(self.heading)])
        carrot, v = obs.state[[S.X, S.Y]] + 0.3 * e, self.speed * e
        return self.lqr.command(obs.state, make_state((*carrot, self.z), (0, 0, 0), (*v, 0.0)))


box = load_scenario("obstacle", {"sensors.angles_rad": [0.0, math.pi / 2, math.pi, 3 * math.pi / 2]})
start = make_state((2.0, 5.0, 1.8))
corner_s = 8.0 if TEST_MODE else 14.0
bare = run(box, Rammer(), corner_s, initial_state=start, gui=runtime.gui())
layer = SafetyLayer(Rammer(), SafetySettings(), barrier=cbf_rows, project=safe_acceleration)
safe = run(box, layer, corner_s, initial_state=start, gui=runtime.gui())
counts = {m: safe.shield_steps(m) for m in ("inner", "filter", "recovery")}
print(f"without the filter: {int(bare.contact.sum())} contact steps, smallest clearance {min_clearance_m(bare):.3f} m")
print(f"with your filter: {int(safe.contact.sum())} contact steps, smallest clearance {min_clearance_m(safe):.3f} m; "
      f"steps passed {counts['inner']}, filtered {counts['filter']}, recovery {counts['recovery']}")
fig = safety_figure(bare, safe, title="a controller flying at the box: without and with the CBF filter")
print("figure:", runtime.show(fig, LESSON_ID, "corner"))

# %% [markdown]
# ## Checks

# %%
assert fd_gap < 1e-4, f"the rows disagree with finite differences of h by {fd_gap:.2e}"
assert a_safe[-1, 0] >= a_ask[0] - 1e-4, "far from the wall the filter should leave the command alone"
assert a_safe[0, 0] < 0, "at 0.45 m and 0.95 m/s the filter should brake"
assert bare.contact.any(), "the corner case should hit the box without the filter"
assert not safe.contact.any(), f"{int(safe.contact.sum())} contact steps behind the filter"
assert counts["filter"] > 0, "the filter never acted"
assert safe.state[:, S.Z].min() > box.params.bounds.z_m[0] - 0.15, "the drone sank"
print(f"lesson 9: all checks passed (no contact behind the filter; {counts['filter']} filtered steps)")

# %% [markdown]
# ## What to try
# - Change $k$ (`SafetySettings(cbf_rate_1_s=...)`): at which distance does the filter begin to
#   brake at 0.95 m/s? The condition becomes active near $h = 2 v / k$: check it on the figure.
# - Drop the curvature term $(\lVert v \rVert^2 - (n \cdot v)^2) / \lVert p - q \rVert$ from
#   your rows and fly the corner again: the drone slides along the face too fast.
# - Turn off the memory of hit points (`SafetySettings(memory_s=0.0)`): each row then comes from
#   this step's rays only. What happens at the end of the face (docs/safety.md has the numbers)?
# - Fly `heading_rad=0.785` from (2, 2): the corner approached diagonally is between the four
#   rays. No filter on the rays can see it; what does the recovery do after the touch?
# - Put the NMPC behind your filter: `SafetyLayer(NMPC(...), barrier=cbf_rows, project=safe_acceleration)`
#   on `wall`, and count the filtered steps.
