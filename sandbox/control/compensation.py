"""Latency compensation: a wrapper that gives any controller the state its input will land on.

    obs(x_t) --> [ predictor: x_t and the k inputs already sent ] --x_hat(t + k dt)--> [ inner ] --u--> (delay k) --> plant

With a known delay of k control periods, the input a controller returns at t reaches the plant
at t + k dt (the plant flies the k inputs sent before it first). A controller that plans from
x_t plans for a state that is gone by the time its input acts; with the NMPC, one period
(50 ms) of such a delay is enough to destabilise the attitude loop (docs/robustness.md). The
wrapper predicts

    x_hat(t + k dt) = Phi(u_{t-1}, Phi(u_{t-2}, ... Phi(u_{t-k}, x_t)))

with the shared model (sandbox/model/quadrotor.py, RK4 with `substeps` steps per period, each
input held for its period as the plant holds it) and the inputs already sent but not yet
applied, oldest first, and calls the inner controller with that state. This is the classic
predictor (Smith-predictor-like) for a pure input delay: exact when the model is.

k is a setting of the controller (the designer measured the latency), never read from the
scenario's `[disturbances]` table: `make_controller("comp-safe-nmpc", {"compensation":
{"latency_steps": 1}})`, or `--set controller.comp-safe-nmpc.compensation.latency_steps=1`.
Until k inputs have been sent, the queue holds the nominal hover input [m g, 0, 0, 0], which is
what the flight computer applies before the first command arrives (sandbox/sim/disturbances.py).

The observation's time, rays and heat are passed unchanged (the heat moves by a fraction of a
percent in k dt; the rays cannot be predicted without the map): only the state is predicted.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass, fields
from typing import Any

import numpy as np

from sandbox.control.base import ControllerInfo, Observation
from sandbox.model.layout import N_INPUT, POS, U
from sandbox.model.quadrotor import QuadrotorModel
from sandbox.scenario import Scenario


@dataclass(frozen=True)
class CompensationSettings:
    """Settings of the latency compensation; every field is checked when the object is built.

    Attributes
    ----------
    latency_steps : int
        k, the delay in control periods between the controller returning an input and the
        plant applying it (>= 0; 0 passes the observation through untouched).
    substeps : int
        RK4 steps per control period of the prediction (>= 1).
    """

    latency_steps: int = 1
    substeps: int = 4

    def __post_init__(self) -> None:
        for name, low in (("latency_steps", 0), ("substeps", 1)):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < low:
                raise ValueError(f"CompensationSettings.{name} must be an integer >= {low}, got {value!r}")

    @classmethod
    def from_dict(cls, table: dict[str, Any] | None) -> CompensationSettings:
        """Build from a TOML-like table; unknown keys raise ValueError listing the known ones."""
        table = dict(table or {})
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(table) - known)
        if unknown:
            from sandbox.options import did_you_mean

            raise ValueError(
                f"unknown compensation setting '{unknown[0]}'{did_you_mean(unknown[0], known)}; "
                f"known: {', '.join(sorted(known))}"
            )
        return cls(**table)


class DelayPredictor:
    """The k-step prediction through the shared model with the inputs sent but not yet applied.

    Parameters
    ----------
    model : QuadrotorModel
        The controllers' (nominal) model.
    dt_s : float
        The control period, s: each pending input is held for dt_s.
    latency_steps : int
        k, the number of pending inputs.
    substeps : int
        RK4 steps per period.
    """

    def __init__(self, model: QuadrotorModel, dt_s: float, latency_steps: int, substeps: int = 4):
        self.model, self.dt_s, self.k, self.substeps = model, float(dt_s), int(latency_steps), int(substeps)
        self.pending: deque[np.ndarray] = deque([model.hover_input()] * self.k, maxlen=max(self.k, 1))

    def predict(self, x: np.ndarray) -> np.ndarray:
        """The state k periods after x under the pending inputs (oldest first)."""
        x = np.array(x, dtype=float)
        h = self.dt_s / self.substeps
        for u in list(self.pending)[: self.k]:
            for _ in range(self.substeps):
                x = self.model.step_rk4(x, u, h)
        return x

    def sent(self, u: np.ndarray) -> None:
        """Record the input just returned to the plant (it lands k periods from now)."""
        if self.k > 0:
            self.pending.append(np.array(u, dtype=float))


class LatencyCompensation:
    """Any controller, given the state predicted k periods ahead (the Controller protocol).

    Parameters
    ----------
    inner
        The controller to wrap (bare, or behind the safety layer: the layer then judges the
        predicted state, the one its recovery input will land on).
    settings : CompensationSettings, optional
        k and the prediction's resolution.
    """

    def __init__(self, inner: Any, settings: CompensationSettings | None = None):
        self.inner = inner
        self.settings = settings or CompensationSettings()
        self.name = f"comp-{getattr(inner, 'name', type(inner).__name__)}"
        self.info = ControllerInfo()

    def reset(self, scenario: Scenario) -> None:
        params = scenario.params
        self.inner.reset(scenario)
        self.predictor = DelayPredictor(
            QuadrotorModel(params.drone),
            params.sim.control_period_s,
            self.settings.latency_steps,
            self.settings.substeps,
        )
        self.info = ControllerInfo()

    def act(self, obs: Observation) -> np.ndarray:
        x = np.asarray(obs.state, dtype=float)
        x_hat = self.predictor.predict(x) if self.settings.latency_steps > 0 else x
        inner_obs = Observation(t_s=obs.t_s, state=x_hat, distances_m=obs.distances_m, heat=obs.heat)
        u = np.asarray(self.inner.act(inner_obs), dtype=float)
        if u.shape != (N_INPUT,):
            raise ValueError(f"{self.name}: the inner controller returned an input of shape {u.shape}, not ({N_INPUT},)")
        if np.all(np.isfinite(u)):
            self.predictor.sent(u)
        else:  # the plant will not fly a non-finite input either: assume hover is what lands
            hover = np.zeros(N_INPUT)
            hover[U.FZ] = self.predictor.model.drone.hover_thrust_n
            self.predictor.sent(hover)
        inner_info = getattr(self.inner, "info", ControllerInfo())
        extra = dict(inner_info.extra)
        extra["comp_latency_steps"] = self.settings.latency_steps
        extra["comp_shift_m"] = float(np.linalg.norm(x_hat[POS] - x[POS]))
        self.info = ControllerInfo(
            solve_time_s=inner_info.solve_time_s,
            status=inner_info.status,
            fallback=inner_info.fallback,
            extra=extra,
        )
        return u


__all__ = ["CompensationSettings", "DelayPredictor", "LatencyCompensation"]
