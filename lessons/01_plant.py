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
# # Lesson 1: the plant
#
# Before any controller, meet the thing it controls: a PyBullet rigid body of 1.282 kg (the
# paper's drone) pushed by four rotors. We fly it open loop, find the thrust that holds it up,
# write the **mixer** that turns a body wrench into rotor thrusts, watch a rotor saturate, and
# read the four **ray sensors** that the paper's MPC uses to see obstacles.
#
# Run it as a script (`.venv/bin/python lessons/01_plant.py`), or open it as a notebook with
# jupytext. `RECON_GUI=1` opens the PyBullet window; `RECON_LESSON_TEST=1` runs it short and
# headless. Grade your exercises with `recon grade lessons/01_plant.py`.
#
# **State and input.** The drone's state is
# $\iota = [x, y, z, \phi, \theta, \psi, v_x, v_y, v_z, \dot\phi, \dot\theta, \dot\psi]$
# (metres, ZYX Euler angles in radians, world-frame velocities, Euler-angle rates) and the
# input is the body wrench $u = [f_z, \tau_\phi, \tau_\theta, \tau_\psi]$ (N, N m). Code
# names every entry: `x[S.Z]`, `u[U.FZ]`, never `x[2]`.

# %%
LESSON_ID = "01_plant"

import time

import matplotlib.pyplot as plt
import numpy as np

from sandbox.grading import runtime
from sandbox.model.layout import POS, S, U, make_input, make_state
from sandbox.params import paper
from sandbox.scenario import load_scenario
from sandbox.sim.mixer import Mixer
from sandbox.sim.plant import Plant
from sandbox.sim.sensors import RaySensors

TEST_MODE = runtime.test_mode()
params = paper()
drone = params.drone
print(f"mass {drone.mass_kg} kg, g = {drone.gravity_m_s2} m/s^2 -> hover thrust m g = {drone.hover_thrust_n:.3f} N")
print(f"thrust bound [0, {params.u_upper()[U.FZ]:.2f}] N (the paper prints 10 N: it cannot hold the drone up)")

# %% [markdown]
# ## Hover, open loop
#
# At rest and level, $\ddot z = -g + f_z/m$: the thrust $f_z = m g$ holds the drone still and
# $f_z = 1.1\, m g$ climbs it with $\ddot z = 0.1 g$, so $z(t) = z_0 + \tfrac12 (0.1 g) t^2$.
# The plant integrates Newton-Euler with PyBullet's semi-implicit Euler at 240 Hz.

# %%
dt_control = params.sim.control_period_s
n_climb = 20 if TEST_MODE else 40
with Plant(params, gui=runtime.gui()) as plant:
    plant.reset(make_state(pos_m=(2.0, 2.0, 2.0)))
    plant.step(make_input(drone.hover_thrust_n), 2 * int(params.sim.physics_hz))  # 2 s of hover thrust
    hover_drift_m = np.linalg.norm(plant.state()[POS] - (2.0, 2.0, 2.0))

    plant.reset(make_state(pos_m=(2.0, 2.0, 2.0)))
    t_climb = dt_control * np.arange(1, n_climb + 1)
    z_climb = []
    for _ in range(n_climb):
        plant.step(make_input(1.1 * drone.hover_thrust_n), params.sim.substeps)
        z_climb.append(plant.state()[S.Z])
        if runtime.gui():
            time.sleep(dt_control)
z_climb = np.array(z_climb)
z_analytic = 2.0 + 0.5 * 0.1 * drone.gravity_m_s2 * t_climb ** 2
climb_error_m = np.abs(z_climb - z_analytic).max()
print(f"after 2 s at f_z = m g the drone moved {hover_drift_m:.2e} m")
print(f"climb at 1.1 m g: largest gap to z0 + 0.05 g t^2 is {1e3 * climb_error_m:.2f} mm "
      "(the integrator's first-order error)")

fig, ax = plt.subplots(figsize=(5.5, 3.2))
ax.plot(t_climb, z_analytic, "k--", label="$z_0 + 0.05 g t^2$")
ax.plot(t_climb, z_climb, "o", ms=3, label="PyBullet")
ax.set(xlabel="time [s]", ylabel="z [m]", title="Open-loop climb at $f_z = 1.1\\, m g$")
ax.legend()
print("figure:", runtime.show(fig, LESSON_ID, "climb"))

# %% [markdown]
# ## The mixer
#
# The wrench comes from four rotor thrusts $f_i \ge 0$. With body axes x forward, y left,
# z up and the arms at $\pm 45°$, rotor $i$ sits at $(x_i, y_i) = (\pm a, \pm a)$,
# $a = \text{arm}/\sqrt 2$, and its drag twists the body by $s_i c_q f_i$ about z:
#
# | i | rotor | $(x_i, y_i)$ | spin | $s_i$ |
# |---|---|---|---|---|
# | 0 | front-left | $(+a, +a)$ | CCW | $-1$ |
# | 1 | rear-left | $(-a, +a)$ | CW | $+1$ |
# | 2 | rear-right | $(-a, -a)$ | CCW | $-1$ |
# | 3 | front-right | $(+a, -a)$ | CW | $+1$ |
#
# A thrust $f_i e_3$ at $r_i = (x_i, y_i, 0)$ gives the torque $r_i \times f_i e_3 = (y_i f_i, -x_i f_i, 0)$,
# so $u = A f$ with
#
# $$ A = \begin{bmatrix} 1 & 1 & 1 & 1 \\ y_0 & y_1 & y_2 & y_3 \\ -x_0 & -x_1 & -x_2 & -x_3 \\
#        c_q s_0 & c_q s_1 & c_q s_2 & c_q s_3 \end{bmatrix}. $$

# %%
def allocation_matrix(arm_m, yaw_moment_per_thrust_m):
    """The 4 x 4 allocation matrix A of the X-frame quadrotor: u = A f.

    Rows: [f_z, tau_phi, tau_theta, tau_psi]; columns: rotors 0..3 in the table's order
    (front-left, rear-left, rear-right, front-right). arm_m is the centre-to-rotor distance
    in metres, yaw_moment_per_thrust_m is c_q (N m of yaw torque per N of thrust).
    Return a NumPy array of shape (4, 4).
    """
    # BEGIN EXERCISE allocation_matrix
    a = arm_m / np.sqrt(2.0)
    x = a * np.array([1.0, -1.0, -1.0, 1.0])
    y = a * np.array([1.0, 1.0, -1.0, -1.0])
    spin = np.array([-1.0, 1.0, -1.0, 1.0])
    return np.vstack([np.ones(4), y, -x, yaw_moment_per_thrust_m * spin])
    # END EXERCISE


# %%
A = allocation_matrix(drone.arm_m, drone.yaw_moment_per_thrust_m)
mixer = Mixer(drone)
f_hover = np.linalg.solve(A, make_input(drone.hover_thrust_n))
print("your A matches the library's mixer:", np.allclose(A, mixer.allocation))
print(f"hover: each rotor pushes {f_hover.round(4)} N (m g / 4 = {drone.hover_thrust_n / 4:.4f} N); "
      f"limit {mixer.f_max_n:.3f} N per rotor")

# %% [markdown]
# ## Saturation
#
# Each rotor can only push between 0 and its limit. Yaw is the weak axis: the drag moment
# $c_q = 0.016$ m is tiny, so even with the other two rotors off, two rotors at hover thrust
# can only give $c_q\, m g \approx 0.20$ N m. Ask for 0.5 N m of yaw (the paper's bound allows
# 1.2 N m) and the mixer clips; the plant reports what it really applied.

# %%
u_ask = make_input(drone.hover_thrust_n, (0.0, 0.0, 0.5))
f_ask = np.linalg.solve(A, u_ask)
with Plant(params) as plant:
    report = plant.step(u_ask, 1)
print(f"rotor thrusts asked for {f_ask.round(3)} N -> clipped to [0, {mixer.f_max_n:.2f}]")
print(f"yaw torque asked 0.5 N m, applied {report.u_applied[U.TAU_PSI]:.4f} N m; saturated = {report.saturated}")

fig, ax = plt.subplots(figsize=(5.5, 3.2))
idx = np.arange(4)
ax.bar(idx - 0.2, f_ask, 0.4, label="asked ($A^{-1} u$)")
ax.bar(idx + 0.2, np.clip(f_ask, 0.0, mixer.f_max_n), 0.4, label="delivered (clipped)")
ax.axhline(mixer.f_max_n, color="tab:red", ls="--", lw=1, label="rotor limit")
ax.axhline(0.0, color="0.3", lw=0.8)
ax.set_xticks(idx, ["front-left", "rear-left", "rear-right", "front-right"], fontsize=8)
ax.set(ylabel="rotor thrust [N]", title="Hover thrust with 0.5 N m of yaw: two rotors saturate")
ax.legend(fontsize=8)
print("figure:", runtime.show(fig, LESSON_ID, "saturation"))

# %% [markdown]
# ## The ray sensors
#
# The paper's drone measures $N_d = 4$ horizontal distances, at body angles
# $\alpha_i = 0, \pi/2, \pi, 3\pi/2$ (front, left, back, right). The ray leaves the drone's
# centre along the world heading $\alpha_i + \psi$. For a wall that is the vertical plane
# $x = x_w$, the ray $p + s(\cos(\alpha+\psi), \sin(\alpha+\psi))$ hits it at
#
# $$ s = \frac{x_w - x}{\cos(\alpha + \psi)} \quad \text{if } s > 0, $$
#
# and never otherwise (it points away from the wall or along it).

# %%
def ray_hit_distance(x_m, y_m, psi_rad, alpha_rad, wall_x_m):
    """Distance in metres along the horizontal ray from (x_m, y_m) at world heading
    alpha_rad + psi_rad to the vertical plane x = wall_x_m; np.inf if the ray never hits it
    (pointing away from the plane or parallel to it). Scalars in, a float out.
    """
    # BEGIN EXERCISE ray_hit_distance
    c = np.cos(alpha_rad + psi_rad)
    gap = wall_x_m - x_m
    if abs(c) < 1e-12 or gap / c <= 0.0:
        return np.inf
    return float(gap / c)
    # END EXERCISE


# %% [markdown]
# The `wall` world has a 0.2 m thick wall whose face is at $x = 4.9$ m, for $y \in [0, 10]$ m.
# Your formula is for an infinite plane: a ray whose hit point falls outside the wall's extent
# misses, and the sensor then reads its maximum range, 12 m. Put the drone at a few poses and
# compare.

# %%
wall_world = load_scenario("wall")
poses = [(3.0, 4.0, 0.0), (3.0, 4.0, 0.3), (2.0, 6.0, -0.5), (4.0, 5.0, np.pi / 2), (1.0, 2.0, 2.5)]
r_max = wall_world.params.sensors.max_range_m
ray_gap_m = 0.0
with Plant(wall_world.params, wall_world.obstacles, wall_world.floor_urdf) as plant:
    sensors = RaySensors(plant, wall_world.params.sensors)
    for x, y, psi in poses:
        plant.reset(make_state(pos_m=(x, y, 1.8), euler_rad=(0.0, 0.0, psi)))
        measured = sensors.read()
        predicted = []
        for a in sensors.angles_rad:
            s = ray_hit_distance(x, y, psi, a, 4.9)
            on_wall = np.isfinite(s) and 0.0 <= y + s * np.sin(a + psi) <= 10.0
            predicted.append(min(s, r_max) if on_wall else r_max)
        predicted = np.array(predicted)
        ray_gap_m = max(ray_gap_m, np.abs(measured - predicted).max())
        print(f"pose ({x}, {y}, psi {psi:+.2f}): sensors {measured.round(3)}, formula {predicted.round(3)}")
print(f"largest gap sensors vs formula: {ray_gap_m:.2e} m")

# %% [markdown]
# ## Checks
# The lesson asserts what it showed: hover holds, the climb follows the analytic curve, the
# yaw command saturates, and your ray formula reproduces the sensors.

# %%
assert hover_drift_m < 1e-6, f"hover drifted {hover_drift_m} m"
assert climb_error_m < 0.01, f"climb off the analytic curve by {climb_error_m} m"
assert np.allclose(A, mixer.allocation), "allocation_matrix differs from the library's mixer"
assert report.saturated and report.u_applied[U.TAU_PSI] < 0.25
assert ray_gap_m < 1e-4, f"ray formula off the sensors by {ray_gap_m} m"
print("lesson 1: all checks passed")

# %% [markdown]
# ## What to try
# - Fly at $f_z = 10$ N, the paper's printed bound: how fast does the drone sink?
# - Command a roll torque of 0.01 N m for one control period and keep hover thrust afterwards:
#   how far has the drone drifted after 3 s? Open loop, the smallest tilt grows into a drift:
#   that is why lessons 2 and 3 need feedback.
# - Set `sensors.noise_std_m` with `paper()` + `override` and read the rays again.
# - Find the largest yaw torque the mixer delivers at hover thrust, and compare it with the
#   paper's 1.2 N m bound.
