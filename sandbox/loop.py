"""The closed loop: observe -> act -> step -> log. One function; it knows no controller.

Every control period dt (params.sim.control_period_s):
    1. read the plant state x_k and the ray distances d_k, with the true heat xi_k;
    2. u_k = controller.act(Observation(t_k, x_k, d_k, xi_k))   (timed: solve_time_s);
    3. hold u_k for dt on the PyBullet plant (dt * physics_hz physics steps);
    4. integrate the true heat along the flown segment; record the row, with what the safety
       layer did if the controller runs behind one (its `info.extra["shield_mode"]` and
       `["shield_time_s"]`, sandbox/control/safety.py; logged as `shield_mode` codes of
       `sandbox.log.SHIELD_MODES` and `shield_time_s`).

Steps 1, 3 and 4 are `sandbox.sim.simulation.Simulation`, which the Gymnasium environments
(`sandbox.envs`) step too: the loop and the environments share one step function.

Interrupted (Ctrl-C, or a SIGTERM the caller turns into KeyboardInterrupt), `run` raises
`RunInterrupted` carrying the rows flown so far, marked partial in their meta, so the caller can
still save and draw them.
"""

from __future__ import annotations

import contextlib
import time
from collections.abc import Callable, Iterator
from dataclasses import asdict

import numpy as np

from sandbox.control.base import Controller
from sandbox.log import RunData, RunRecorder, package_versions, shield_code
from sandbox.model.layout import N_INPUT
from sandbox.scenario import Scenario
from sandbox.sim.plant import Plant
from sandbox.sim.simulation import LoopTiming, Simulation, start_state

__all__ = ["LoopTiming", "ProgressFn", "RunInterrupted", "run", "scenario_meta", "start_state"]

#: progress(step, n_steps, row) is called after every control step; row has t_s, heat_sum,
#: solve_time_s and fallbacks so far.
ProgressFn = Callable[[int, int, dict], None]


class RunInterrupted(KeyboardInterrupt):
    """`run` was interrupted; `data` is the log of the rows flown (meta["partial"] says so).

    A KeyboardInterrupt, so a caller that does not look for it stops as on Ctrl-C.
    """

    def __init__(self, data: RunData, reason: str):
        super().__init__(reason)
        self.data, self.reason = data, reason


def scenario_meta(scenario: Scenario) -> dict:
    """The scenario as plain JSON-able data, stored in a run's meta.json.

    Parameters
    ----------
    scenario : Scenario
        The loaded scenario.

    Returns
    -------
    dict
        Name, description, source file, map size, POIs, start pose, obstacles (URDF, placement
        and collision boxes) and the scenario's default controller.
    """
    return {
        "name": scenario.name,
        "description": scenario.description,
        "source": str(scenario.source),
        "map_size_m": list(scenario.map_size_m),
        "pois": [asdict(p) for p in scenario.pois],
        "start_xyz_m": list(scenario.start_xyz_m),
        "start_yaw_rad": scenario.start_yaw_rad,
        "obstacles": [
            {
                "urdf": str(o.urdf),
                "position_m": list(o.position_m),
                "yaw_rad": o.yaw_rad,
                "boxes": [asdict(b) for b in o.boxes],
            }
            for o in scenario.obstacles
        ],
        "controller": scenario.controller,
    }


@contextlib.contextmanager
def _timed(timing: LoopTiming, sim: Simulation, t_start: float) -> Iterator[None]:
    """Share `timing` with the simulation, and record the loop's wall time however it ends."""
    sim.timing = timing
    try:
        yield
    finally:
        timing.total_s = time.perf_counter() - t_start


def run(
    scenario: Scenario,
    controller: Controller,
    duration_s: float | None = None,
    seed: int = 0,
    gui: bool = False,
    progress: ProgressFn | None = None,
    on_frame: Callable[[Plant, int], None] | None = None,
    initial_state: np.ndarray | None = None,
    timing: LoopTiming | None = None,
) -> RunData:
    """Fly `controller` on `scenario` and return the log.

    Parameters
    ----------
    scenario : Scenario
        World, POIs, start pose and parameters of the run.
    controller : Controller
        Reset with the scenario, then asked for one input per control period.
    duration_s : float, optional
        Simulated time in s; default the scenario's `duration_s`. Rounded to whole control
        periods.
    seed : int
        Seed of the sensor noise and dropout.
    gui : bool
        Open the PyBullet window (needs a display).
    progress : ProgressFn, optional
        Called after every control step (see `ProgressFn`).
    on_frame : callable, optional
        ``on_frame(plant, k)`` after every control step (video frames).
    initial_state : numpy.ndarray, optional
        12-vector in layout `S`; default hovering at the scenario's start pose.
    timing : LoopTiming, optional
        Filled with where the wall time went (controller, plant, sensors, heat, the whole loop)
        and the simulated time, also when the run is interrupted; `recon run` prints it.

    Returns
    -------
    RunData
        One row per control period plus a final row with the last state (its inputs NaN).

    Raises
    ------
    ValueError
        If `duration_s` is not positive, or the controller returns anything but four finite
        numbers [f_z, tau_phi, tau_theta, tau_psi].
    """
    params = scenario.params
    duration_s = scenario.duration_s if duration_s is None else duration_s
    if duration_s <= 0:
        raise ValueError(f"duration_s must be positive, got {duration_s}")
    dt = params.sim.control_period_s
    n_steps = round(duration_s / dt)
    meta = {
        "scenario": scenario_meta(scenario),
        "params": params.to_dict(),
        "seed": seed,
        "controller": getattr(controller, "name", type(controller).__name__),
        "duration_s": n_steps * dt,
        "versions": package_versions(),
    }
    if scenario.disturbances.active:  # sandbox/sim/disturbances.py; absent: the meta is unchanged
        meta["disturbances"] = scenario.disturbances.to_dict()
    recorder = RunRecorder(len(scenario.pois), len(params.sensors.angles_rad), meta)
    fallbacks = 0
    timing = LoopTiming() if timing is None else timing
    t_start = time.perf_counter()

    with Simulation(scenario, gui=gui) as sim, _timed(timing, sim, t_start):
        obs = sim.reset(seed, initial_state)
        controller.reset(scenario)
        timing.setup_s = time.perf_counter() - t_start
        try:
            for k in range(n_steps):
                t0 = time.perf_counter()
                u = np.asarray(controller.act(obs), dtype=float)
                solve_time = time.perf_counter() - t0
                timing.controller_s += solve_time
                if u.shape != (N_INPUT,) or not np.isfinite(u).all():
                    raise ValueError(
                        f"controller '{meta['controller']}' returned {u!r} at t = {k * dt:.2f} s; "
                        f"it must return {N_INPUT} finite numbers [f_z, tau_phi, tau_theta, tau_psi]"
                    )
                step = sim.step(u, solve_time_s=solve_time)
                timing.simulated_s = (k + 1) * dt
                report = step.report
                info = controller.info
                fallbacks += bool(info.fallback)
                recorder.record(
                    obs.t_s,
                    step.true_before,
                    u,
                    report.u_applied,
                    report.saturated,
                    obs.heat,
                    obs.distances_m,
                    bool(report.contacts),
                    solve_time,
                    info.fallback,
                    info.extra.get("cost", np.nan),
                    shield_code(info.extra.get("shield_mode")),
                    info.extra.get("shield_time_s", np.nan),
                )
                recorder.record_extras(step.disturbance)
                obs = step.after
                if on_frame is not None:
                    on_frame(sim.plant, k)
                if progress is not None:
                    progress(
                        k + 1,
                        n_steps,
                        {
                            "t_s": (k + 1) * dt,
                            "heat_sum": float(obs.heat.sum()),
                            "solve_time_s": solve_time,
                            "fallbacks": fallbacks,
                        },
                    )
        except KeyboardInterrupt as exc:  # keep what was flown: the caller saves and draws it
            data = recorder.finish()
            flown = float(data.t_s[-1]) if len(data.t_s) else 0.0
            reason = str(exc) or "interrupted (SIGINT)"
            meta["partial"] = {"reason": reason, "flown_s": flown, "planned_s": n_steps * dt}
            meta["duration_s"] = flown
            raise RunInterrupted(data, reason) from None
        nan_u = np.full(N_INPUT, np.nan)
        recorder.record(
            n_steps * dt, sim.true_state, nan_u, nan_u, False, obs.heat, obs.distances_m, False, np.nan, False, np.nan
        )
        recorder.record_extras(sim.final_disturbance_row())
    return recorder.finish()
