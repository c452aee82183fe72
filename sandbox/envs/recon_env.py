"""`ReconEnv`: a scenario as a Gymnasium environment, over the same Simulation as `sandbox.loop.run`.

One environment step is one control period dt (params.sim.control_period_s, 0.05 s): the action
is held on the PyBullet plant for dt, the true heat is integrated along the flown segment and the
rays are read, by `sandbox.sim.simulation.Simulation.step`, the function `loop.run` calls too.
docs/gym.md has the layouts, the reward, the termination rules and the measured step rate.

Observation (`EnvSettings.observation`):
    "dict" (default)  {"state": iota (12,), layout S of sandbox.model.layout (m, rad, m/s, rad/s);
                       "distances_m": d (N_d,), one reading per ray, in params.sensors.angles_rad
                       order, sensors.max_range_m when nothing is hit;
                       "heat": xi (N_xi,), one entry per POI in file order, in [0, xi_max]}
    "zeta"            one float64 vector zeta = [iota | d | xi] of length 12 + N_d + N_xi, the
                      NMPC's own optimisation state (sandbox.model.layout.ZetaLayout, `env.layout`)

Action (`EnvSettings.action`):
    "wrench" (default)  u = [f_z, tau_phi, tau_theta, tau_psi] in N and N m (body frame), the
                        Box [params.u_lower(), params.u_upper()]. Not clipped by the environment:
                        the plant's mixer clips each rotor to [0, rotor_max_n], exactly as in
                        loop.run (info["saturated"] says when).
    "velocity"          set-points [vx, vy, vz, psi_dot] in m/s and rad/s within the speed and
                        Euler-rate bounds (clipped to them). They move a reference (position and
                        yaw integrate the set-points, kept within the LQR's 0.5 m position-error
                        clip of the drone) that the hover LQR of sandbox/control/lqr.py tracks;
                        a zero action holds the position.

Reward: minus the summed heat over the period, r_k = -(dt / 2) (sum_i xi_i(t_k) + sum_i xi_i(t_k+1)),
the trapezoid rule, so the return of an episode that is not terminated is -T J with J the
mean summed heat of `recon run`'s summary (sandbox.metrics.mean_summed_heat) over T = n dt.
On termination the step also charges the rest of the episode at the worst heat,
-(n - k - 1) dt N_xi xi_max (`EnvSettings.terminal_cost = "worst-heat"`, default): the heat never
exceeds xi_max, so ending the episode early never pays ("none" leaves it out).

Termination (info["failure"], the codes of sandbox.verdict): "non-finite" state, "below-floor"
(z < 0 m), "left-map" (x or y outside [0, size]), "contact" (any contact during the period,
info["contacts"] names the bodies). Truncation: after round(duration_s / dt) steps, the
scenario's duration unless `EnvSettings.duration_s` says otherwise.

Seeding: `reset(seed=s)` seeds the sensors' noise and dropout with s itself, so an episode with
seed s sees the readings of `loop.run(..., seed=s)`; `reset()` without a seed draws the sensors'
seed from the environment's `np_random`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Any, Literal, get_args

import gymnasium as gym
import numpy as np
import pybullet as p
from gymnasium import spaces

from sandbox.control.base import Observation
from sandbox.log import RunData, RunRecorder, package_versions
from sandbox.model.layout import N_INPUT, N_STATE, POS, S, ZetaLayout, make_state
from sandbox.options import check_choice, settings_class
from sandbox.scenario import Scenario, load_scenario
from sandbox.sim.plant import StepReport
from sandbox.sim.simulation import Simulation
from sandbox.verdict import FLOOR_Z_M

ObservationMode = Literal["dict", "zeta"]
ActionMode = Literal["wrench", "velocity"]
TerminalCost = Literal["worst-heat", "none"]

#: info["failure"] codes, in sandbox.verdict's order
FAILURE_CODES = ("non-finite", "below-floor", "left-map", "contact")


@settings_class
@dataclass(frozen=True)
class EnvSettings:
    """The choices an environment makes on top of its scenario (each checked when built).

    Attributes
    ----------
    observation : {"dict", "zeta"}
        "dict": named parts state / distances_m / heat; "zeta": one vector [iota | d | xi].
    action : {"wrench", "velocity"}
        "wrench": thrust and body torques; "velocity": velocity and yaw-rate set-points through
        the hover LQR.
    terminal_cost : {"worst-heat", "none"}
        What a terminated episode is charged for the steps it did not fly (see the module).
    duration_s : float, optional
        Episode length in s (rounded to whole control periods); None: the scenario's duration.
    render_width_px, render_height_px : int
        Size of the `render()` image in pixels.
    """

    observation: ObservationMode = "dict"
    action: ActionMode = "wrench"
    terminal_cost: TerminalCost = "worst-heat"
    duration_s: float | None = None
    render_width_px: int = 320
    render_height_px: int = 240

    def __post_init__(self):
        check_choice(self.observation, get_args(ObservationMode), "EnvSettings.observation")
        check_choice(self.action, get_args(ActionMode), "EnvSettings.action")
        check_choice(self.terminal_cost, get_args(TerminalCost), "EnvSettings.terminal_cost")
        if self.duration_s is not None and not (isinstance(self.duration_s, (int, float)) and self.duration_s > 0):
            raise ValueError(
                f"EnvSettings.duration_s must be a positive number of seconds or None, got {self.duration_s!r}"
            )
        for name in ("render_width_px", "render_height_px"):
            value = getattr(self, name)
            if not (isinstance(value, int) and not isinstance(value, bool) and value > 0):
                raise ValueError(f"EnvSettings.{name} must be a positive int, got {value!r}")


SETTINGS_FIELDS = tuple(f.name for f in fields(EnvSettings))


def failure_codes(state: np.ndarray, report: StepReport | None, map_size_m) -> list[str]:
    """The failures one step shows, with `sandbox.verdict`'s codes, thresholds and order.

    Parameters
    ----------
    state : numpy.ndarray
        The state at the end of the step (layout S).
    report : StepReport, optional
        The plant's report of the step (None: no contact test).
    map_size_m : (float, float)
        The map is [0, size_x] x [0, size_y] m.

    Returns
    -------
    list of str
        Codes from FAILURE_CODES; empty when the step is fine.
    """
    x = np.asarray(state, dtype=float)
    codes = []
    if not np.all(np.isfinite(x)):
        codes.append("non-finite")
    else:
        if x[S.Z] < FLOOR_Z_M:
            codes.append("below-floor")
        if not (0.0 <= x[S.X] <= map_size_m[0] and 0.0 <= x[S.Y] <= map_size_m[1]):
            codes.append("left-map")
    if report is not None and report.contacts:
        codes.append("contact")
    return codes


class ReconEnv(gym.Env):
    """A reconnaissance scenario as a Gymnasium environment (see the module docstring).

    Parameters
    ----------
    scenario : str, path or Scenario
        A scenario name ("conglomerate"), a TOML path, or a loaded Scenario.
    render_mode : {None, "rgb_array"}
        "rgb_array": `render()` returns an (H, W, 3) uint8 image from PyBullet's TinyRenderer
        (headless, no display needed).
    overrides : dict, optional
        'section.field' parameter changes applied after the scenario's [params] (as `--set`).
    **settings
        Fields of `EnvSettings` (observation, action, terminal_cost, duration_s,
        render_width_px, render_height_px).

    Raises
    ------
    ValueError
        For an unknown setting or a refused value (the message lists the allowed ones), or an
        unknown render mode.
    sandbox.scenario.ScenarioError
        If the scenario file is malformed.
    """

    # render_fps: one frame per control period (0.05 s by default; set per scenario in __init__).
    # Gymnasium declares `metadata` as a plain attribute, so it is one here too (not a ClassVar).
    metadata = {"render_modes": ["rgb_array"], "render_fps": 20}  # noqa: RUF012

    def __init__(
        self,
        scenario: str | Path | Scenario | None = None,
        render_mode: str | None = None,
        overrides: dict[str, Any] | None = None,
        **settings: Any,
    ):
        unknown = sorted(set(settings) - set(SETTINGS_FIELDS))
        if unknown:
            raise ValueError(
                f"ReconEnv: unknown setting(s) {', '.join(unknown)}; "
                f"the settings are: scenario, render_mode, overrides, {', '.join(SETTINGS_FIELDS)}"
            )
        if scenario is None:
            raise ValueError(
                "ReconEnv needs a scenario: a name from `recon list`, a TOML path or a Scenario, "
                "e.g. gymnasium.make('recon/Scenario-v0', scenario='worlds/wall.toml')"
            )
        check_choice(render_mode, (None, *self.metadata["render_modes"]), "ReconEnv render_mode")
        self.settings = EnvSettings(**settings)
        if isinstance(scenario, Scenario):
            if overrides:
                raise ValueError(
                    "ReconEnv: overrides apply to a scenario loaded by name or path; "
                    "for a Scenario object apply them before (sandbox.params.override)"
                )
            self.scenario = scenario
        else:
            self.scenario = load_scenario(scenario, overrides)
        self.render_mode = render_mode
        params = self.scenario.params
        self.params = params
        self.dt_s = params.sim.control_period_s
        self.metadata = {**self.metadata, "render_fps": round(1.0 / self.dt_s)}  # one frame per step
        duration = self.scenario.duration_s if self.settings.duration_s is None else self.settings.duration_s
        self.n_steps = max(1, round(duration / self.dt_s))
        self.layout = ZetaLayout(len(params.sensors.angles_rad), len(self.scenario.pois))
        self._worst_step_heat = self.dt_s * self.layout.n_xi * params.heat.xi_max  # heat units x s
        self.observation_space = self._observation_space()
        self._action_box = self._action_space()
        self.action_space = self._action_box
        self._sim = Simulation(self.scenario)
        self._recorder: RunRecorder | None = None
        self._sensor_seed = 0
        self._done = False
        if self.settings.action == "velocity":
            from sandbox.control.lqr import HoverLQR

            self._lqr = HoverLQR(params)
            self._ref = np.zeros(N_STATE)

    # -- spaces --------------------------------------------------------------------------------
    def _observation_space(self) -> spaces.Space:
        params = self.params
        state = spaces.Box(-np.inf, np.inf, (N_STATE,), np.float64)
        dist = spaces.Box(0.0, params.sensors.max_range_m, (self.layout.n_d,), np.float64)
        heat = spaces.Box(0.0, params.heat.xi_max, (self.layout.n_xi,), np.float64)
        if self.settings.observation == "dict":
            return spaces.Dict({"state": state, "distances_m": dist, "heat": heat})
        return spaces.Box(
            np.concatenate([state.low, dist.low, heat.low]),
            np.concatenate([state.high, dist.high, heat.high]),
            dtype=np.float64,
        )

    def _action_space(self) -> spaces.Box:
        params = self.params
        if self.settings.action == "wrench":
            return spaces.Box(params.u_lower(), params.u_upper(), dtype=np.float64)
        b = params.bounds
        hi = np.array([b.vxy_m_s, b.vxy_m_s, b.vz_m_s, b.euler_rate_rad_s])
        return spaces.Box(-hi, hi, dtype=np.float64)

    # -- Gymnasium API ---------------------------------------------------------------------------
    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        """Start an episode at the scenario's start (hovering), with the initial heat.

        Parameters
        ----------
        seed : int, optional
            Seeds `np_random` and, as itself, the sensors' noise and dropout.
        options : dict, optional
            {"initial_state": 12-vector in layout S} to start elsewhere.

        Returns
        -------
        observation, info
        """
        super().reset(seed=seed)
        options = dict(options or {})
        unknown = sorted(set(options) - {"initial_state"})
        if unknown:
            raise ValueError(f"ReconEnv.reset: unknown option(s) {', '.join(unknown)}; the options are: initial_state")
        sensor_seed = seed if seed is not None else int(self.np_random.integers(0, 2**32))
        obs = self._sim.reset(sensor_seed, options.get("initial_state"))
        self._done = False
        # the meta (package versions are slow to collect: docs/gym.md) is built only when run_data() asks
        self._recorder = RunRecorder(self.layout.n_xi, self.layout.n_d)
        self._sensor_seed = sensor_seed
        if self.settings.action == "velocity":
            self._ref = obs.state.copy()
        return self._observe(obs), {"t_s": obs.t_s, "sensor_seed": sensor_seed}

    def step(self, action):
        """Hold the action for one control period (see the module docstring for each part)."""
        if self._recorder is None:
            raise RuntimeError("ReconEnv: call reset() before step()")
        if self._done:
            raise RuntimeError("ReconEnv: the episode is over (terminated or truncated); call reset()")
        u = self._wrench(np.asarray(action, dtype=float).ravel())
        step = self._sim.step(u)
        before, after, report = step.before, step.after, step.report
        # the log and the termination judge the true state; the observation may carry the
        # [disturbances.estimation] noise (sandbox/sim/disturbances.py), as in sandbox/loop.py
        self._recorder.record(
            before.t_s,
            step.true_before,
            u,
            report.u_applied,
            report.saturated,
            before.heat,
            before.distances_m,
            bool(report.contacts),
        )
        self._recorder.record_extras(step.disturbance)
        failure = failure_codes(self._sim.true_state, report, self.scenario.map_size_m)
        terminated = bool(failure)
        truncated = not terminated and self._sim.k >= self.n_steps
        reward = -0.5 * self.dt_s * (float(before.heat.sum()) + float(after.heat.sum()))
        if terminated and self.settings.terminal_cost == "worst-heat":
            reward -= (self.n_steps - self._sim.k) * self._worst_step_heat
        self._done = terminated or truncated
        if self._done:
            nan_u = np.full(N_INPUT, np.nan)
            true_after = self._sim.true_state
            self._recorder.record(after.t_s, true_after, nan_u, nan_u, False, after.heat, after.distances_m, False)
            self._recorder.record_extras(self._sim.final_disturbance_row())
        info = {
            "t_s": after.t_s,
            "u_cmd": u.copy(),  # never the caller's action array itself
            "u_applied": report.u_applied,
            "saturated": report.saturated,
            "contacts": sorted({c.body_name for c in report.contacts}),
            "failure": failure,
            "heat_sum": float(after.heat.sum()),
        }
        return self._observe(after), reward, terminated, truncated, info

    def render(self):
        """An (H, W, 3) uint8 view of the map from above one corner (None unless rgb_array)."""
        if self.render_mode is None:
            return None
        w, h = self.settings.render_width_px, self.settings.render_height_px
        sx, sy = self.scenario.map_size_m
        cid = self._sim.plant.client
        view = p.computeViewMatrixFromYawPitchRoll(
            cameraTargetPosition=[sx / 2, sy / 2, 0.0],
            distance=0.9 * math.hypot(sx, sy),
            yaw=-30.0,
            pitch=-60.0,
            roll=0.0,
            upAxisIndex=2,
            physicsClientId=cid,
        )
        proj = p.computeProjectionMatrixFOV(fov=50.0, aspect=w / h, nearVal=0.1, farVal=100.0, physicsClientId=cid)
        _, _, rgba, _, _ = p.getCameraImage(w, h, view, proj, renderer=p.ER_TINY_RENDERER, physicsClientId=cid)
        return np.asarray(rgba, dtype=np.uint8).reshape(h, w, 4)[:, :, :3].copy()

    def close(self):
        """Disconnect the PyBullet world."""
        self._sim.close()

    # -- helpers -----------------------------------------------------------------------------
    @property
    def simulation(self) -> Simulation:
        """The shared Simulation (plant, sensors, heat) this environment steps."""
        return self._sim

    def run_data(self) -> RunData:
        """The episode so far as a run log (the rows `loop.run` records; the final row once it is
        over), for sandbox.metrics, sandbox.verdict and the plots. Solve times are 0 and costs NaN: the
        environment does not time or question the policy."""
        if self._recorder is None:
            raise RuntimeError("ReconEnv: no episode yet; call reset()")
        log = self._recorder.finish()
        log.meta = self._meta(self._sensor_seed)
        return log

    def _meta(self, seed: int) -> dict[str, Any]:
        from sandbox.loop import scenario_meta

        return {
            "scenario": scenario_meta(self.scenario),
            "params": self.params.to_dict(),
            "seed": seed,
            "controller": f"gymnasium ({self.settings.action} actions)",
            "duration_s": self.n_steps * self.dt_s,
            "versions": package_versions(),
        }

    def _observe(self, obs: Observation):
        if self.settings.observation == "dict":
            return {"state": obs.state.copy(), "distances_m": obs.distances_m.copy(), "heat": obs.heat.copy()}
        return self.layout.pack(obs.state, obs.distances_m, obs.heat)

    def _wrench(self, action: np.ndarray) -> np.ndarray:
        box = self._action_box
        if action.shape != box.shape or not np.all(np.isfinite(action)):
            names = (
                "[f_z, tau_phi, tau_theta, tau_psi] in N and N m"
                if self.settings.action == "wrench"
                else "[vx, vy, vz, psi_dot] in m/s and rad/s"
            )
            raise ValueError(f"ReconEnv.step: the action must be {N_INPUT} finite numbers {names}, got {action!r}")
        if self.settings.action == "wrench":
            return action
        return self._velocity_wrench(np.clip(action, box.low, box.high))

    def _velocity_wrench(self, setpoint: np.ndarray) -> np.ndarray:
        """The hover LQR's input tracking a reference moved by the velocity set-points."""
        x = self._sim.observation.state
        ref = self._ref
        ref[POS] = ref[POS] + setpoint[:3] * self.dt_s
        lead = ref[POS] - x[POS]
        limit = self._lqr.max_pos_error_m
        if np.linalg.norm(lead) > limit:  # the drone is held back: keep the reference within reach
            ref[POS] = x[POS] + lead * (limit / np.linalg.norm(lead))
        ref[S.PSI] = ref[S.PSI] + setpoint[3] * self.dt_s
        self._ref = make_state(ref[POS], (0.0, 0.0, ref[S.PSI]), setpoint[:3], (0.0, 0.0, setpoint[3]))
        return self._lqr.command(x, self._ref)
