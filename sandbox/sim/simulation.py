"""One closed-loop world stepped one control period at a time: plant, ray sensors, true heat.

`sandbox.loop.run` and the Gymnasium environments (`sandbox.envs`) both drive a `Simulation`, so
the two cannot drift apart: the same calls in the same order, the same random numbers.

One control period k (dt = params.sim.control_period_s):

    observed at t_k:   x_k = plant state, d_k = sensors.read(), xi_k = true heat
    step(u_k):         hold u_k for params.sim.substeps physics steps (the mixer saturates rotors);
                       x_{k+1} = plant state;
                       xi_{k+1} = heat.step(p_k, p_{k+1}, dt) (RK4 along the flown segment);
                       d_{k+1} = sensors.read(x_{k+1}) (rays from the state just read)

The sensors' generator is drawn once per observation (after the step, before the controller
sees it), so a run consumes the same noise and dropout draws whoever reads the observations.

Disturbances (the scenario's `[disturbances]`, sandbox/sim/disturbances.py) enter at named
points, and only when one is on (`scenario.disturbances.active`; otherwise the step above runs
unchanged): the plant is built with the mismatched parameters and the rotor lag; each period
`Disturbances.delay` picks the input the plant receives, `wind_m_s` and `thrust_noise_n` go to
`Plant.step`, and `observe` turns the true state into the controller's. `Step.true_before` is the
true x_k (what the log records) and `Step.disturbance` the period's row of `LOG_ARRAYS`.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np

from sandbox.control.base import Observation
from sandbox.model.layout import N_INPUT, POS, S, make_state
from sandbox.scenario import Scenario
from sandbox.sim.disturbances import LOG_ARRAYS, Disturbances, plant_params
from sandbox.sim.heatfield import HeatField
from sandbox.sim.plant import Plant, StepReport
from sandbox.sim.sensors import RaySensors


def start_state(scenario: Scenario) -> np.ndarray:
    """Hover at the scenario's start pose (12-vector in layout S)."""
    return make_state(pos_m=scenario.start_xyz_m, euler_rad=(0.0, 0.0, scenario.start_yaw_rad))


@dataclass(frozen=True)
class Step:
    """What one control period did.

    Attributes
    ----------
    before : Observation
        What was observed at t_k (the controller's input).
    u_cmd : numpy.ndarray
        The command held over the period, [f_z, tau_phi, tau_theta, tau_psi] in N and N m.
    report : StepReport
        The plant's account: the wrench delivered after rotor saturation, contacts.
    after : Observation
        What is observed at t_{k+1}.
    true_before : numpy.ndarray
        The true state x_k (the same array as `before.state` unless estimation noise is on).
    disturbance : dict of str to numpy.ndarray
        The period's row of `sandbox.sim.disturbances.LOG_ARRAYS`; empty with no disturbance.
    """

    before: Observation
    u_cmd: np.ndarray
    report: StepReport
    after: Observation
    true_before: np.ndarray
    disturbance: dict[str, np.ndarray] = field(default_factory=dict)


@dataclass
class LoopTiming:
    """Wall time a closed loop spent in each of its parts, in s (accumulated over the steps).

    `Simulation.step` adds to `plant_s`, `sensors_s` and `heat_s`; `sandbox.loop.run` fills the
    controller's time, the whole loop's and the simulated time. Measured with
    `time.perf_counter`, so it varies with the machine's load: a figure to print, never to test.
    """

    plant_s: float = 0.0  # Plant.step over the control periods and the state read after each
    sensors_s: float = 0.0  # RaySensors.read
    heat_s: float = 0.0  # HeatField.step
    controller_s: float = 0.0  # controller.act (the loop's solve times)
    setup_s: float = 0.0  # building the world, the first reset and controller.reset
    total_s: float = 0.0  # the loop from the world's construction to its last row
    simulated_s: float = 0.0  # simulated time flown

    @property
    def stepping_s(self) -> float:
        """The loop's wall time after the set-up: what the real-time factor is of."""
        return self.total_s - self.setup_s

    @property
    def other_s(self) -> float:
        """The stepping's wall time outside the four parts (the loop, its log, the glue)."""
        return self.stepping_s - self.controller_s - self.plant_s - self.sensors_s - self.heat_s

    @property
    def real_time_factor(self) -> float:
        """Simulated seconds per second of stepping (NaN before anything was timed)."""
        return self.simulated_s / self.stepping_s if self.stepping_s > 0 else math.nan

    def summary(self) -> str:
        """One line: simulated and wall times, the real-time factor and where the time went."""
        return (
            f"{self.simulated_s:g} s simulated in {self.stepping_s:.2f} s (+ {self.setup_s:.2f} s set-up): "
            f"real-time factor {self.real_time_factor:.1f}x; controller {self.controller_s:.2f} s, "
            f"plant {self.plant_s:.2f} s, sensors {self.sensors_s:.2f} s, heat {self.heat_s:.2f} s, "
            f"loop and log {self.other_s:.2f} s"
        )


class Simulation:
    """A scenario's world (PyBullet plant, ray sensors, heat field) with reset/step.

    Use it as a context manager or call `close()`. Call `reset()` before the first `step()`.

    Parameters
    ----------
    scenario : Scenario
        World, POIs, start pose and parameters.
    gui : bool
        Open the PyBullet window (needs a display); headless (DIRECT) otherwise.

    Attributes
    ----------
    plant : Plant
        The PyBullet world; `render` reads camera images from it.
    sensors : RaySensors
        Rebuilt by every `reset` with that reset's seed.
    heat : HeatField
        Rebuilt by every `reset` from the scenario's initial heat.
    observation : Observation
        The latest observation (t_k, x_k, d_k, xi_k).
    k : int
        Control periods stepped since the last reset.
    timing : LoopTiming
        Wall time spent in the plant, the sensors and the heat field (accumulated by `step`;
        replace it to start afresh).
    """

    def __init__(self, scenario: Scenario, gui: bool = False):
        self.scenario = scenario
        self.params = scenario.params
        self.dt_s = self.params.sim.control_period_s
        self.substeps = self.params.sim.substeps
        self.settings = scenario.disturbances
        if self.settings.active:
            self.plant = Plant(
                plant_params(self.params, self.settings),
                scenario.obstacles,
                scenario.floor_urdf,
                gui=gui,
                command_drone=self.params.drone if self.settings.mismatch.active else None,
                rotor_lag_s=self.settings.actuators.rotor_lag_s,
            )
        else:
            self.plant = Plant(self.params, scenario.obstacles, scenario.floor_urdf, gui=gui)
        self.sensors: RaySensors | None = None
        self.heat: HeatField | None = None
        self.disturbances: Disturbances | None = None
        self._observation: Observation | None = None
        self._true_state: np.ndarray | None = None
        self.k = 0
        self.timing = LoopTiming()

    # -- lifecycle ---------------------------------------------------------------------------
    def close(self) -> None:
        """Disconnect the plant from PyBullet."""
        self.plant.close()

    def __enter__(self) -> Simulation:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # -- reset / step --------------------------------------------------------------------------
    def reset(self, seed: int = 0, initial_state: np.ndarray | None = None) -> Observation:
        """Put the drone at its start, reseed the sensors, restore the initial heat.

        Parameters
        ----------
        seed : int
            Seed of the sensors' noise and dropout generator, and of the disturbances' streams.
        initial_state : numpy.ndarray, optional
            12-vector in layout S; default hovering at the scenario's start pose.

        Returns
        -------
        Observation
            t = 0, the state, the first ray readings and the initial heat.
        """
        scenario = self.scenario
        self.plant.reset(start_state(scenario) if initial_state is None else initial_state)
        self.sensors = RaySensors(self.plant, self.params.sensors, seed=seed)
        self.heat = HeatField(scenario.poi_gains(), self.params.heat, scenario.xi0())
        self.k = 0
        self.disturbances = Disturbances(self.settings, self.params, seed) if self.settings.active else None
        self._true_state = self.plant.state()
        self._observation = Observation(
            0.0, self._observe(self._true_state), self.sensors.read(self._true_state), self.heat.xi.copy()
        )
        return self._observation

    @property
    def true_state(self) -> np.ndarray:
        """The true state x_k (layout S) behind the latest observation; what the log records."""
        if self._true_state is None:
            raise RuntimeError("Simulation: call reset() before reading the state")
        return self._true_state

    def _observe(self, x_true: np.ndarray) -> np.ndarray:
        """The state the controller is given (the true one unless estimation noise is on)."""
        return x_true if self.disturbances is None else self.disturbances.observe(x_true)

    def observation_error(self) -> np.ndarray:
        """Observed minus true state of the latest observation (layout S; yaw wrapped), zeros
        without estimation noise."""
        err = self.observation.state - self.true_state
        err[S.PSI] = math.remainder(err[S.PSI], 2 * math.pi)
        return err

    def final_disturbance_row(self) -> dict[str, np.ndarray]:
        """The log row of `LOG_ARRAYS` for the last observation (no period follows: NaN inputs,
        wind and force); empty with no disturbance."""
        if self.disturbances is None:
            return {}
        row = {name: np.full(width, np.nan) for name, width in LOG_ARRAYS.items()}
        row["dist_observed_minus_true"] = self.observation_error()
        return row

    @property
    def observation(self) -> Observation:
        """The latest observation; RuntimeError before the first `reset`."""
        if self._observation is None:
            raise RuntimeError("Simulation: call reset() before reading an observation or stepping")
        return self._observation

    def step(self, u, solve_time_s: float | None = None) -> Step:
        """Hold `u` for one control period; advance the heat; read the sensors.

        Parameters
        ----------
        u : array_like
            [f_z, tau_phi, tau_theta, tau_psi] in N and N m, body frame; not clipped here (the
            plant's mixer saturates each rotor to [0, DroneParams.rotor_max_n()]).
        solve_time_s : float, optional
            The controller's measured solve time, s: used only by `latency.solve_time`.

        Returns
        -------
        Step
            The observation before, the command, the plant's report and the observation after.

        Raises
        ------
        ValueError
            If `u` is not four finite numbers.
        RuntimeError
            Before the first `reset`, or once the plant is closed.
        """
        before = self.observation
        assert self.sensors is not None and self.heat is not None  # set by reset, as observation is
        u = np.array(u, dtype=float).ravel()
        if u.shape != (N_INPUT,) or not np.isfinite(u).all():
            raise ValueError(
                f"Simulation.step: u must be {N_INPUT} finite numbers "
                f"[f_z, tau_phi, tau_theta, tau_psi] in N and N m, got {u!r}"
            )
        true_before = self.true_state
        row: dict[str, np.ndarray] = {}
        timing, clock = self.timing, time.perf_counter
        t0 = clock()
        if self.disturbances is None:
            report = self.plant.step(u, self.substeps)
        else:
            report, row = self._disturbed_step(u, solve_time_s)
        x_next = self.plant.state()
        t1 = clock()
        xi_next = self.heat.step(true_before[POS], x_next[POS], self.dt_s)
        t2 = clock()
        distances = self.sensors.read(x_next)  # the state just read: no second read from PyBullet
        timing.plant_s += t1 - t0
        timing.heat_s += t2 - t1
        timing.sensors_s += clock() - t2
        self.k += 1
        self._true_state = x_next
        self._observation = Observation(self.k * self.dt_s, self._observe(x_next), distances, xi_next)
        return Step(before, u, report, self._observation, true_before, row)

    def _disturbed_step(self, u: np.ndarray, solve_time_s: float | None) -> tuple[StepReport, dict[str, np.ndarray]]:
        """The plant's period with the disturbances' inputs: delayed command, wind, rotor noise."""
        d = self.disturbances
        assert d is not None
        row = {"dist_observed_minus_true": self.observation_error()}
        previous, u_plant, held = d.delay(u, solve_time_s)
        held = min(held, self.substeps)
        wind, noise = d.wind_m_s(), d.thrust_noise_n(4)
        parts = [(previous, held), (u_plant, self.substeps - held)]
        reports = [(self.plant.step(v, n, wind, noise), n) for v, n in parts if n > 0]
        report = (
            reports[0][0]
            if len(reports) == 1
            else StepReport(
                u_applied=np.sum([r.u_applied * n for r, n in reports], axis=0) / self.substeps,
                saturated=any(r.saturated for r, _ in reports),
                contacts=[c for r, _ in reports for c in r.contacts],
                t_s=reports[-1][0].t_s,
                wind_force_n=np.sum([r.wind_force_n * n for r, n in reports], axis=0) / self.substeps,
            )
        )
        row["dist_wind_m_s"] = np.zeros(3) if wind is None else wind
        row["dist_wind_force_n"] = report.wind_force_n
        row["dist_u_plant"] = u_plant
        return report, row
