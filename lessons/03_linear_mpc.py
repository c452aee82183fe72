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
# # Lesson 3: linear MPC in CVXPY
#
# A model predictive controller solves an optimal control problem at every control period,
# applies the first input, and solves again from the new measured state. With the hover model
# of lesson 2 the problem is a quadratic program (QP):
#
# $$
# \begin{aligned}
# \min_{x, u}\ & \sum_{k=0}^{N-1} \|x_k - r\|_Q^2 + \|u_k - u^*\|_R^2 \;+\; \|x_N - r\|_P^2 \\
# \text{s.t.}\ & x_0 = x_{\text{measured}} \\
#  & x_{k+1} = A_d x_k + B_d u_k + c, \qquad c = (I - A_d)x^* - B_d u^* \quad \text{(gravity)} \\
#  & x_{\min} \le x_k \le x_{\max}, \ k = 1..N \qquad u_{\min} \le u_k \le u_{\max}
# \end{aligned}
# $$
#
# with the paper's bounds (Section IV): $|\phi|, |\theta| \le \pi/6$, $|v_x|, |v_y| \le 1$ m/s,
# $|v_z| \le 0.5$ m/s, Euler rates $\le 2$ rad/s, $z \in [1.5, 2.8]$ m, $f_z \in [0, 2mg]$,
# $|\tau| \le 1.2$ N m; the paper's $Q$ and $R$; and $P$ from the discrete Riccati equation
# (the cost-to-go of the unconstrained LQR). $N = 20$ steps of 50 ms: a 1 s horizon.
#
# **Build once, solve many times.** Everything that changes between steps ($x_0$ and $r$) is a
# `cp.Parameter`. If the problem is *disciplined parametrised* (DPP), CVXPY compiles it once
# into a parametric QP and each re-solve only maps the new parameter values into the solver's
# data. `sandbox/control/linear_mpc.py` holds the builder; you write two of its blocks.

# %%
LESSON_ID = "03_linear_mpc"

import cvxpy as cp
import matplotlib.pyplot as plt
import numpy as np

from sandbox.control.linear_mpc import LinearModel, LinearMPC, LinearMPCProblem, LinearMPCSettings, bound_violation
from sandbox.grading import runtime
from sandbox.loop import run
from sandbox.metrics import constraint_table
from sandbox.model.layout import POS, S, make_state
from sandbox.scenario import load_scenario

TEST_MODE = runtime.test_mode()

# %% [markdown]
# ## Exercise: the dynamics constraints
#
# `X` is the `cp.Variable` of shape $(n, N+1)$ holding $x_0 \dots x_N$ column by column, `U` of
# shape $(m, N)$ holds $u_0 \dots u_{N-1}$, `x0` is the parameter of the measured state.
# A loop over $k$ works; one vectorised line (`X[:, 1:] == ...`) compiles faster.

# %%
def dynamics_constraints(X, U, x0, Ad, Bd, c):
    """The prediction model as a list of CVXPY constraints.

    X: cp.Variable (n, N+1); U: cp.Variable (m, N); x0: cp.Parameter (n,);
    Ad (n, n), Bd (n, m), c (n,): NumPy arrays. Return [x_0 == x0, and
    x_{k+1} == Ad x_k + Bd u_k + c for k = 0 .. N-1].
    """
    # BEGIN EXERCISE dynamics_constraints
    N = U.shape[1]
    return [X[:, 0] == x0,
            X[:, 1:] == Ad @ X[:, :N] + Bd @ U + np.outer(c, np.ones(N))]
    # END EXERCISE


# %% [markdown]
# ## Exercise: the tracking cost, DPP-compliant
#
# Write $\|e\|_W^2$ as `cp.sum_squares(M @ e)` with $M^\top M = W$: for the diagonal $Q$ and
# $R$, $M = \operatorname{diag}(\sqrt{q})$; for the dense $P$, $M = L^\top$ with
# $L$ = `np.linalg.cholesky(P)` ($P = L L^\top$). Why not `cp.quad_form(x - r, P)`? With $r$ a
# parameter, CVXPY's QP path does not accept it as DPP: it would silently rebuild the whole
# problem at every solve (the grader counts compilations).

# %%
def tracking_cost(X, U, x_ref, u_ref, Q, R, P):
    """sum_{k<N} ||x_k - r_k||_Q^2 + ||u_k - u_ref||_R^2 + ||x_N - r_N||_P^2 as a CVXPY expression.

    X: (12, N+1) CVXPY expression (the drone states); U: cp.Variable (4, N);
    x_ref: cp.Parameter (12, N+1) (column k is r_k); u_ref: NumPy (4,), the hover input;
    Q (12, 12), R (4, 4): diagonal NumPy arrays; P (12, 12): dense, positive definite.
    """
    # BEGIN EXERCISE tracking_cost
    N = U.shape[1]
    err = X - x_ref
    L = np.linalg.cholesky(P)
    return (cp.sum_squares(np.diag(np.sqrt(np.diag(Q))) @ err[:, :N])
            + cp.sum_squares(np.diag(np.sqrt(np.diag(R))) @ (U - np.outer(u_ref, np.ones(N))))
            + cp.sum_squares(L.T @ err[:, N]))
    # END EXERCISE


# %% [markdown]
# ## One solve, open loop
#
# Build the problem with your two blocks and solve it once from hover at the start of the
# `distributed` world, towards a waypoint 3.6 m away and 0.5 m up. The prediction rides the
# velocity bound: the horizon (1 s) is shorter than the trip, the terminal cost $P$ says
# "keep coming".

# %%
scenario = load_scenario("distributed")
params = scenario.params
goal = np.array([4.0, 3.0, 2.3])
x_start = make_state(scenario.start_xyz_m)
model = LinearModel.hover(params)
problem = LinearMPCProblem(model, params, LinearMPCSettings(steps=20), dynamics_constraints, tracking_cost)
first = problem.solve(x_start, make_state(goal))
print(f"status {first.status}, DPP: {problem.problem.is_dpp()}, "
      f"{problem.problem.size_metrics.num_scalar_variables} variables, "
      f"first solve {1e3 * first.wall_time_s:.0f} ms (it compiles)")
again = problem.solve(x_start + 0.01, make_state(goal))
print(f"second solve {1e3 * again.wall_time_s:.1f} ms wall: the parametric program is reused "
      f"(compilations: {problem.compilations}, builds: {problem.builds})")

# %% [markdown]
# ## Closed loop on PyBullet
#
# The controller `LinearMPC` owns one such problem: `reset` builds it, every `act` assigns
# $x_0$ and $r$ and re-solves with Clarabel (an interior-point solver). `record=True` keeps
# every solution, so that we can check the predictions afterwards.

# %%
duration_s = 8.0 if TEST_MODE else 12.0
controller = LinearMPC(waypoints_m=[goal], loop=False, steps=20, record=True,
                       dynamics=dynamics_constraints, cost=tracking_cost)
data = run(scenario, controller, duration_s, gui=runtime.gui())
mpc = controller.mpc
final_error_m = float(np.linalg.norm(data.state[-1, POS] - goal))
solve_ms = 1e3 * np.array([s.wall_time_s for s in controller.history])  # wall clock of each re-solve
reported_ms = 1e3 * np.array([s.solve_time_s for s in controller.history])  # Clarabel's own report
print(f"final distance to the waypoint: {100 * final_error_m:.2f} cm after {duration_s:g} s")
print(f"solve time (wall clock of Problem.solve: parameters -> Clarabel -> solution): median "
      f"{np.median(solve_ms):.2f} ms, p95 {np.percentile(solve_ms, 95):.2f} ms "
      f"(Clarabel's own report: median {np.median(reported_ms):.2f} ms)")

# %% [markdown]
# ## Does every bound hold?
#
# On the *predictions* the bounds are hard constraints: they hold up to the solver's
# tolerance. On the *plant* they hold only as well as the linear hover model predicts the
# nonlinear PyBullet drone: we allow 1% of each bound's range.

# %%
worst_pred = {key: max(bound_violation(mpc, s)[key] for s in controller.history) for key in ("state", "input")}
print(f"largest bound violation on {len(controller.history)} predicted trajectories: "
      f"states {worst_pred['state']:.1e}, inputs {worst_pred['input']:.1e}")
table = [row for row in constraint_table(data) if row.name not in ("xi", "d [m]")]
for row in table:
    print(f"  {row.name:<18} [{row.lower:7.3f}, {row.upper:7.3f}]  seen [{row.worst_low:8.4f}, {row.worst_high:8.4f}]"
          f"  {'ok' if row.holds else 'BROKEN'}")

t = data.t_s
fig, axes = plt.subplots(2, 1, figsize=(6.5, 5), sharex=True)
for axis, name in ((S.X, "x"), (S.Y, "y"), (S.Z, "z")):
    axes[0].plot(t, data.state[:, axis], label=name)
    axes[0].axhline(goal[axis - S.X], color="0.6", ls=":", lw=1)
axes[0].set(ylabel="position [m]", title="Linear MPC on PyBullet: a 3.6 m waypoint step")
axes[0].legend(fontsize=8, ncol=3)
for axis, name in ((S.VX, "$v_x$"), (S.VY, "$v_y$"), (S.VZ, "$v_z$")):
    axes[1].plot(t, data.state[:, axis], label=name)
for bound in (params.bounds.vxy_m_s, params.bounds.vz_m_s):
    axes[1].axhline(bound, color="tab:red", ls="--", lw=0.8)
axes[1].set(xlabel="time [s]", ylabel="velocity [m/s]")
axes[1].legend(fontsize=8, ncol=3)
print("figure:", runtime.show(fig, LESSON_ID, "closed_loop"))

# %% [markdown]
# ## Clarabel against OSQP
#
# Same QP, another solver: OSQP (ADMM, first order) is a separate `LinearMPCProblem`, because
# switching the solver of one CVXPY problem changes its compiled form. Re-solve the states the
# closed loop visited and compare the first input, the bound violations and the time.

# %%
osqp = LinearMPCProblem(model, params, LinearMPCSettings(steps=20, solver="OSQP"))
clarabel = LinearMPCProblem(model, params, LinearMPCSettings(steps=20, solver="CLARABEL"))
visited = data.state[:-1:4]
rows = []
for x in visited:
    a, b = clarabel.solve(x, make_state(goal)), osqp.solve(x, make_state(goal))
    rows.append((a.wall_time_s, b.wall_time_s, np.abs(a.u0 - b.u0).max(),
                 bound_violation(clarabel, a)["state"], bound_violation(osqp, b)["state"], b.status))
rows = np.array(rows, dtype=object)
osqp_gap_n = float(np.max(rows[:, 2]))
print(f"{len(visited)} states: median solve time (wall clock) "
      f"Clarabel {1e3 * np.median(rows[:, 0].astype(float)):.2f} ms, "
      f"OSQP {1e3 * np.median(rows[:, 1].astype(float)):.2f} ms")
print(f"largest |u0 (Clarabel) - u0 (OSQP)| = {osqp_gap_n:.2e}; largest state-bound violation: "
      f"Clarabel {np.max(rows[:, 3].astype(float)):.1e}, OSQP {np.max(rows[:, 4].astype(float)):.1e}; "
      f"OSQP statuses {sorted(set(rows[:, 5]))}")

# %% [markdown]
# ## Checks

# %%
assert final_error_m < 0.05, f"the waypoint was missed by {final_error_m:.3f} m"
assert worst_pred["state"] < 1e-6 and worst_pred["input"] < 1e-6, f"predicted bounds violated: {worst_pred}"
failed = [row.name for row in table if not row.holds]
assert not failed, f"bounds broken on the plant: {failed}"
assert mpc.problem.is_dpp(), "the problem is not DPP"
assert mpc.builds == 1 and mpc.compilations == 1, f"built {mpc.builds}x, compiled {mpc.compilations}x"
assert controller.solutions == len(data.t_s) - 1 and not data.fallback.any()
print(f"lesson 3: all checks passed (solve-time median {np.median(solve_ms):.2f} ms)")

# %% [markdown]
# ## What to try
# - Replace the Riccati terminal weight by $P = Q$ (`LinearMPCSettings(terminal="q")`): the
#   approach gets slower. Why does the short horizon need a good terminal cost?
# - Shorten the horizon to 5 steps. Do the bounds still hold on the plant?
# - Tighten `bounds.vxy_m_s` to 0.6 m/s (the paper's experiment) with `sandbox.params.override`.
# - Write `tracking_cost` with `cp.quad_form(err[:, N], P)` and watch `problem.compilations`
#   and the solve time: CVXPY warns that the problem is not DPP and recompiles at every step.
# - Why does OSQP's prediction overshoot the bounds slightly? Try
#   `solver_options={"eps_abs": 1e-7, "eps_rel": 1e-7}`.
