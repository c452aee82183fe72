"""The controller interface and what a controller sees each control period.

A controller never touches PyBullet; it receives an `Observation` and returns the input
u = [f_z, tau_phi, tau_theta, tau_psi] (N, N m), held by the plant for one control period.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np

from sandbox.scenario import Scenario


@dataclass(frozen=True)
class Observation:
    """What the drone knows at time t_s."""

    t_s: float
    state: np.ndarray  # iota, 12-vector in the layout of sandbox.model.layout.S
    distances_m: np.ndarray  # one reading per ray, sensors.max_range_m when nothing is hit
    heat: np.ndarray  # xi of every POI (the heat is assumed observed, as in the paper)


@dataclass
class ControllerInfo:
    """Optional per-step diagnostics a controller exposes after `act` (logged by the loop)."""

    solve_time_s: float = 0.0
    status: str = "ok"
    fallback: bool = False
    extra: dict[str, Any] = field(default_factory=dict)


class Controller(Protocol):
    name: str
    info: ControllerInfo

    def reset(self, scenario: Scenario) -> None: ...

    def act(self, obs: Observation) -> np.ndarray: ...
