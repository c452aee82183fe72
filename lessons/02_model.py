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
# # Lesson 2: the model
#
# An MPC predicts with a model. Here is the paper's model, equation (1), written in CasADi
# (`sandbox/model/quadrotor.py`), held against the PyBullet plant; then linearised at hover,
# discretised two ways, and checked for controllability.
#
# $$ \ddot p = -g e_3 + \tfrac{1}{m} f_z R(\eta) e_3, \qquad
#    \ddot\eta = M(\eta)^{-1}\big(-C(\eta,\dot\eta)\dot\eta + T(\eta)^\top \tau\big), $$
#
# with $M = T^\top I T$, $C = T^\top S(\omega) I T + T^\top I \dot T$ and body rates
# $\omega = T(\eta)\dot\eta$. The paper prints $T\tau$; Euler-Lagrange gives $T^\top\tau$
# (the power of the torque is $\tau\cdot\omega = (T^\top\tau)\cdot\dot\eta$), and the library uses
# $T^\top$ (docs/model.md has the derivation and the test against Newton-Euler).

# %%
LESSON_ID = "02_model"

import matplotlib.pyplot as plt
import numpy as np
import scipy.linalg

from sandbox.grading import runtime
from sandbox.model.layout import EULER, N_STATE, POS, S, U, make_input, make_state
from sandbox.model.quadrotor import QuadrotorModel
from sandbox.params import paper
from sandbox.sim.plant import Plant

TEST_MODE = runtime.test_mode()
params = paper()
model = QuadrotorModel(params.drone)

# %% [markdown]
# ## Equation (1) against PyBullet
#
# Start tilted and rotating, hold a constant input for 1 s, and integrate the CasADi model
# with RK4 at 1 ms. The plant is an independent rigid body (Bullet's Newton-Euler, 240 Hz):
# the gap is Bullet's first-order integration error, not a modelling error.

# %%
x0 = make_state((2.0, 2.0, 2.0), (0.2, -0.1, 0.3), (0.3, -0.2, 0.1), (0.5, -0.4, 0.8))
u_const = make_input(1.02 * params.drone.hover_thrust_n, (0.01, -0.02, 0.005))
duration_s = 0.5 if TEST_MODE else 1.0
x_model = model.simulate(x0, u_const, duration_s, dt_s=1e-3)[-1]
with Plant(params, gui=runtime.gui()) as plant:
    plant.reset(x0)
    plant.step(u_const, round(duration_s * params.sim.physics_hz))
    x_plant = plant.state()
model_plant_pos_m = np.linalg.norm(x_model[POS] - x_plant[POS])
model_plant_angle_rad = np.abs(x_model[EULER] - x_plant[EULER]).max()
print(f"after {duration_s} s: model vs plant {1e3 * model_plant_pos_m:.2f} mm in position, "
      f"{1e3 * model_plant_angle_rad:.2f} mrad in attitude")

# %% [markdown]
# ## Linearised at hover
#
# At $x^* = $ hover, $u^* = [m g, 0, 0, 0]$, the Jacobians $A = \partial f/\partial x$ and
# $B = \partial f/\partial u$ give $\dot{\delta x} = A\,\delta x + B\,\delta u$. Read the chain:
# a torque accelerates an Euler rate ($1/I$), the rate turns an angle, a pitch angle
# accelerates $v_x$ by $g\theta$ (roll: $v_y$ by $-g\phi$), the velocity moves the position.
# Four integrators from $\tau_\theta$ to $x$.

# %%
A, B = model.linearize(model.hover_state(), model.hover_input())
print(f"dvx/dtheta = {A[S.VX, S.THETA]:.2f}, dvy/dphi = {A[S.VY, S.PHI]:.2f} (m/s^2 per rad)")
print(f"dvz/dfz = {B[S.VZ, U.FZ]:.4f} = 1/m, dphi_ddot/dtau_phi = {B[S.PHI_DOT, U.TAU_PHI]:.2f} = 1/I_xx")

# %% [markdown]
# ## Discretisation: zero-order hold against forward Euler
#
# The controller holds each input for $\Delta t = 50$ ms. For a linear system with the input
# held constant over the step, the exact discrete model is
#
# $$ x_{k+1} = A_d x_k + B_d u_k, \qquad
#    \begin{bmatrix} A_d & B_d \\ 0 & I \end{bmatrix}
#    = \exp\!\left(\begin{bmatrix} A & B \\ 0 & 0 \end{bmatrix} \Delta t\right), $$
#
# (the zero-order hold, ZOH). Forward Euler, as the paper discretises, takes
# $A_d = I + A\Delta t$, $B_d = B\Delta t$: fine at the paper's 1 ms, not at 50 ms, where
# $B_d$ then says that a torque moves only an Euler rate within one step.
#
# Note that $A$ can be singular (the hover model's is), so avoid formulas with $A^{-1}$.

# %%
def discretize_zoh(A, B, dt_s):
    """Exact zero-order-hold discretisation of x_dot = A x + B u over dt_s seconds.

    A: (n, n), B: (n, m) NumPy arrays. Return (Ad, Bd) with shapes (n, n) and (n, m).
    Use the block matrix exponential above (scipy.linalg.expm is imported as scipy.linalg).
    """
    # BEGIN EXERCISE discretize_zoh
    n, m = B.shape
    block = np.zeros((n + m, n + m))
    block[:n, :n] = A
    block[:n, n:] = B
    E = scipy.linalg.expm(block * dt_s)
    return E[:n, :n], E[:n, n:]
    # END EXERCISE


# %% [markdown]
# Compare both with the exact response of the linear model (RK4 at 0.1 ms) to a roll-torque
# doublet: $\tau_\phi = +0.02$ N m for 0.2 s, then $-0.02$ N m for 0.2 s, from hover.

# %%
dt = params.sim.control_period_s
Ad_zoh, Bd_zoh = discretize_zoh(A, B, dt)
Ad_eul, Bd_eul = QuadrotorModel.discretize(A, B, dt, "euler")
n_steps = 20
u_seq = np.zeros((n_steps, 4))
u_seq[:4, U.TAU_PHI], u_seq[4:8, U.TAU_PHI] = 0.02, -0.02


def exact_linear_step(x, u, dt_s, h=1e-4):
    """RK4 on x_dot = A x + B u with a fine step (the reference)."""
    for _ in range(round(dt_s / h)):
        k1 = A @ x + B @ u
        k2 = A @ (x + h / 2 * k1) + B @ u
        k3 = A @ (x + h / 2 * k2) + B @ u
        k4 = A @ (x + h * k3) + B @ u
        x = x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    return x


xs = {"exact": [np.zeros(N_STATE)], "zoh": [np.zeros(N_STATE)], "euler": [np.zeros(N_STATE)]}
for u in u_seq:
    xs["exact"].append(exact_linear_step(xs["exact"][-1], u, dt))
    xs["zoh"].append(Ad_zoh @ xs["zoh"][-1] + Bd_zoh @ u)
    xs["euler"].append(Ad_eul @ xs["euler"][-1] + Bd_eul @ u)
xs = {k: np.array(v) for k, v in xs.items()}
zoh_error = np.abs(xs["zoh"] - xs["exact"]).max()
euler_error_y_m = np.abs(xs["euler"][:, S.Y] - xs["exact"][:, S.Y]).max()
print(f"ZOH: largest error on any state over 1 s {zoh_error:.1e} (exact up to round-off)")
print(f"Euler at 50 ms: y off by up to {100 * euler_error_y_m:.1f} cm of a "
      f"{100 * np.abs(xs['exact'][:, S.Y]).max():.1f} cm response")

t = dt * np.arange(n_steps + 1)
fig, ax = plt.subplots(figsize=(5.5, 3.2))
ax.plot(t, 100 * xs["exact"][:, S.Y], "k-", label="exact (linear model)")
ax.plot(t, 100 * xs["zoh"][:, S.Y], "o", ms=4, mfc="none", label="ZOH, 50 ms")
ax.plot(t, 100 * xs["euler"][:, S.Y], "s", ms=3, label="forward Euler, 50 ms")
ax.set(xlabel="time [s]", ylabel="y [cm]", title="Roll-torque doublet from hover: y(t)")
ax.legend(fontsize=8)
print("figure:", runtime.show(fig, LESSON_ID, "zoh_vs_euler"))

# %% [markdown]
# ## Controllability
#
# The discrete pair $(A_d, B_d)$ is controllable when the controllability matrix
#
# $$ \mathcal{C} = \begin{bmatrix} B_d & A_d B_d & A_d^2 B_d & \cdots & A_d^{n-1} B_d \end{bmatrix}
#    \in \mathbb{R}^{n \times nm} $$
#
# has rank $n$: every state can then be reached from every other in $n$ steps.

# %%
def controllability_matrix(Ad, Bd):
    """[Bd, Ad Bd, Ad^2 Bd, ..., Ad^(n-1) Bd] as one (n, n*m) NumPy array (blocks in this order)."""
    # BEGIN EXERCISE controllability_matrix
    n = Ad.shape[0]
    blocks = [Bd]
    for _ in range(n - 1):
        blocks.append(Ad @ blocks[-1])
    return np.hstack(blocks)
    # END EXERCISE


# %%
rank_full = np.linalg.matrix_rank(controllability_matrix(Ad_zoh, Bd_zoh))
rank_no_yaw = np.linalg.matrix_rank(controllability_matrix(Ad_zoh, Bd_zoh[:, :3]))
print(f"rank with all four inputs: {rank_full} of {N_STATE}")
print(f"rank without the yaw torque: {rank_no_yaw} (psi and psi_dot are out of reach)")

# %% [markdown]
# ## Checks

# %%
assert model_plant_pos_m < 0.02 and model_plant_angle_rad < 0.01, "model and plant disagree"
assert np.allclose(Ad_zoh, QuadrotorModel.discretize(A, B, dt, "zoh")[0], atol=1e-10)
assert zoh_error < 1e-8, f"ZOH is not exact: {zoh_error}"
assert euler_error_y_m > 0.01, "Euler at 50 ms should be visibly off"
assert rank_full == N_STATE and rank_no_yaw == N_STATE - 2
print("lesson 2: all checks passed")

# %% [markdown]
# ## What to try
# - Repeat the Euler comparison at $\Delta t$ = 1 ms (the paper's) and 10 ms: how does the
#   error scale with $\Delta t$?
# - Linearise at a tilted, moving state with `model.linearize(x, u)`: which entries of $A$
#   change? (The MPC of lesson 3 uses the hover model everywhere.)
# - Use `QuadrotorModel(torque_map="paper_printed")` and compare it with the plant from the
#   tilted start above.
# - Remove the thrust column of $B_d$: which states become uncontrollable?
