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
# # Lesson 10: a constant wind, and integral action
#
# Every controller so far had a perfect model: the plant was equation (1) and nothing else. Here
# the plant gets a constant wind (a scenario's `[disturbances.wind]` table, `worlds/README.md`),
# felt as a linear drag on the body,
#
# $$ F = c\,(w - v), $$
#
# with $w$ the wind velocity, $v$ the drone's and $c$ = `drone.drag_coefficient_n_s_m`. The
# controller's model does not know $F$. We fly the hover LQR, which is the unconstrained,
# infinite-horizon linear MPC about hover (lesson 3 without the bounds): its model is exact
# except for the wind.
#
# **What happens at steady state.** The drone at rest feels $F = c\,w$. To hover it must tilt its
# thrust $T$ so that $T + F - m g\, e_3 = 0$: $T = m g\, e_3 - F$, a tilt of
#
# $$ \theta = \operatorname{atan2}\big(\lVert F_{xy} \rVert,\; m g - F_z\big). $$
#
# A linear state feedback $u = -K (x - x_{ref})$ can only produce that tilt from a non-zero error:
# the drone settles *downwind* of its set-point, at the offset where $K$'s position gain
# supplies the force. The model mismatch becomes a steady error, whatever the horizon.
#
# **The remedy: integral action.** Accumulate the position error
# $I_{k+1} = I_k + (p_{ref} - p_k)\,\Delta t$ and shift the set-point the LQR sees by
# $k_i I$. At a steady state $I$ is constant, so $p = p_{ref}$ exactly: the integral does the
# work the offset did. Clamping $I$ to $\pm I_{\max}$ (anti-windup) keeps a long transient, or a
# saturated rotor, from winding it up into an overshoot. (An offset-free MPC does the same with
# a disturbance state estimated from the prediction error.)

# %%
LESSON_ID = "10_wind"

import dataclasses

import matplotlib.pyplot as plt
import numpy as np

from sandbox.control.registry import make_controller
from sandbox.grading import runtime
from sandbox.loop import run
from sandbox.model.layout import POS, S
from sandbox.scenario import load_scenario

TEST_MODE = runtime.test_mode()
WIND_M_S = (2.0, 1.0, 0.0)

# %% [markdown]
# ## Exercise 1: the tilt that balances a wind
#
# Return the tilt angle (rad) of the thrust that holds a drone of mass $m$ at rest in a wind
# $w$ (world frame, m/s) with drag coefficient $c$: $F = c\,w$ (the drone does not move), and
# the tilt of $T = m g\, e_3 - F$ from the vertical.

# %%
def steady_tilt_rad(wind_m_s, drag_n_s_m, mass_kg, gravity_m_s2):
    """Tilt (rad) of the hover thrust that cancels the drag c w of a constant wind w (3,)."""
    # BEGIN EXERCISE steady_tilt_rad
    force = drag_n_s_m * np.asarray(wind_m_s, dtype=float)
    return float(np.arctan2(np.hypot(force[0], force[1]), mass_kg * gravity_m_s2 - force[2]))
    # END EXERCISE


# %% [markdown]
# ## Exercise 2: the integral, with anti-windup
#
# Return $I_{k+1} = \operatorname{clip}(I_k + e_k\,\Delta t,\; -I_{\max},\; I_{\max})$, per axis:
# `integral` and `error_m` are (3,) arrays, `limit` a number or a (3,) array of
# $I_{\max} > 0$ (m s).

# %%
def integral_update(integral, error_m, dt_s, limit):
    """The clamped integral of the position error after one control period, (3,) in m s."""
    # BEGIN EXERCISE integral_update
    limit = np.asarray(limit, dtype=float)
    return np.clip(np.asarray(integral, dtype=float) + np.asarray(error_m, dtype=float) * dt_s, -limit, limit)
    # END EXERCISE


# %% [markdown]
# The wrapper below adds your integral to any controller that holds a point: it shifts the
# position the inner controller observes by $-k_i I$, so the inner controller steers towards
# $p_{ref} + k_i I$. The inner controller and its model are untouched.

# %%
class IntegralAction:
    """Integral action around a controller that holds `target` (the scenario's start)."""

    def __init__(self, inner, gain_per_s=1.0, limit_m_s=2.0):
        self.inner, self.gain_per_s, self.limit_m_s = inner, gain_per_s, limit_m_s
        self.name = f"{inner.name}+integral"

    @property
    def info(self):
        return self.inner.info

    def reset(self, scenario):
        self.inner.reset(scenario)
        self.target = np.array(scenario.start_xyz_m)
        self.dt_s = scenario.params.sim.control_period_s
        self.integral = np.zeros(3)

    def act(self, obs):
        self.integral = integral_update(self.integral, self.target - obs.state[POS], self.dt_s, self.limit_m_s)
        shifted = obs.state.copy()
        shifted[POS] -= self.gain_per_s * self.integral
        return self.inner.act(dataclasses.replace(obs, state=shifted))


# %% [markdown]
# ## Fly it
#
# The hover LQR on `conglomerate` in a wind of (2, 1, 0) m/s, without and with integral action.
# Test mode flies 12 s, the full lesson 25 s.

# %%
fly_s = 12.0 if TEST_MODE else 25.0
world = load_scenario("conglomerate", {"disturbances.wind.mean_m_s": list(WIND_M_S)})
drone = world.params.drone
start = np.array(world.start_xyz_m)
plain = run(world, make_controller("hover"), fly_s)
integral = run(world, IntegralAction(make_controller("hover")), fly_s)

tilt = steady_tilt_rad(WIND_M_S, drone.drag_coefficient_n_s_m, drone.mass_kg, drone.gravity_m_s2)
last = plain.t_s >= fly_s - 3.0
flown_tilt = float(np.arccos(np.cos(plain.state[last, S.PHI]) * np.cos(plain.state[last, S.THETA])).mean())
offset_plain = np.linalg.norm(plain.state[-1, POS] - start)
offset_integral = np.linalg.norm(integral.state[-1, POS] - start)
print(f"drag c = {drone.drag_coefficient_n_s_m:g} N s/m, wind {WIND_M_S} m/s: tilt yours {np.degrees(tilt):.3f} deg, "
      f"flown {np.degrees(flown_tilt):.3f} deg")
print(f"offset after {fly_s:g} s: hover LQR {100 * offset_plain:.1f} cm, "
      f"with integral action {100 * offset_integral:.2f} cm")

fig, ax = plt.subplots(figsize=(6, 3.5))
for data, label in ((plain, "hover LQR"), (integral, "+ integral action")):
    ax.plot(data.t_s, 100 * np.linalg.norm(data.state[:, POS] - start, axis=1), label=label)
ax.set_xlabel("t [s]"), ax.set_ylabel("distance from the set-point [cm]"), ax.legend()
ax.set_title(f"constant wind {WIND_M_S} m/s")
print("figure:", runtime.show(fig, LESSON_ID, "wind_offset"))

# %% [markdown]
# The paper's NMPC has the same blind spot: its model has no wind either. `recon robustness`
# flies it under wind, mass mismatch, delay and observation noise on the paper's scenarios;
# `docs/robustness.md` has the measured matrix.

# %% [markdown]
# ## Checks

# %%
assert abs(flown_tilt - tilt) < 0.02 * tilt, f"the plant flew {flown_tilt:.5f} rad, yours says {tilt:.5f} rad"
assert offset_plain > 0.05, f"the hover LQR should sit downwind, it is {offset_plain:.3f} m off"
downwind = (plain.state[-1, POS] - start)[:2] @ np.array(WIND_M_S[:2])
assert downwind > 0, "the offset should point downwind"
assert offset_integral < 0.1 * offset_plain, f"integral action left {offset_integral:.3f} m of {offset_plain:.3f} m"
assert not plain.contact.any() and not integral.contact.any()
print(f"lesson 10: all checks passed (offset {100 * offset_plain:.1f} cm -> {100 * offset_integral:.2f} cm)")

# %% [markdown]
# ## What to try
# - Raise the gain `gain_per_s` to 3, 5, 10: when does the integral make the drone ring?
# - Set `limit_m_s` to 0.01: the clamp stops the integral before it has cancelled the wind.
# - Add gusts (`"disturbances.wind.gust_std_m_s": 1.0`): the integral follows the slow part only.
# - Wrap the NMPC instead (`make_controller("nmpc")` on a one-POI world): does integral action
#   fight the heat objective?
