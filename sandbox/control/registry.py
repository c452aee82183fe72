"""Controllers by name, for `recon run --controller NAME`.

Each entry builds a controller from the scenario's `[controller.NAME]` settings table.
Controllers that need heavy imports are imported only when chosen. A controller whose module
is still being written (the NMPC) is listed anyway: choosing it raises ControllerNotAvailable
(a ValueError) that says so, until the module exposes its class.
"""

from __future__ import annotations

import importlib
from typing import Any, Callable


class ControllerNotAvailable(ValueError):
    """The controller is registered but its module or class does not exist (yet)."""


def _baseline(settings: dict[str, Any]):
    from sandbox.control.lqr import WaypointTracker
    return WaypointTracker(**settings)


def _hover(settings: dict[str, Any]):
    from sandbox.control.lqr import HoldPosition
    return HoldPosition(**settings)


def _tsp(settings: dict[str, Any]):
    from sandbox.control.baselines import TSPTour
    return TSPTour(**settings)


def _greedy(settings: dict[str, Any]):
    from sandbox.control.baselines import Greedy
    return Greedy(**settings)


def _greedy_arrival(settings: dict[str, Any]):
    from sandbox.control.baselines import GreedyArrival
    return GreedyArrival(**settings)


def _optional(name: str, module: str, cls: str) -> Callable[[dict[str, Any]], Any]:
    """A factory importing module.cls when called; ControllerNotAvailable if either is missing."""
    def factory(settings: dict[str, Any]):
        try:
            found = getattr(importlib.import_module(module), cls)
        except ModuleNotFoundError as exc:
            if exc.name != module:  # the module exists but one of its imports does not
                raise ControllerNotAvailable(f"controller '{name}' is not available: {module} needs "
                                             f"'{exc.name}', which is not installed") from exc
            raise ControllerNotAvailable(f"controller '{name}' is not available yet "
                                         f"({module.replace('.', '/')}.py does not exist)") from exc
        except AttributeError as exc:
            raise ControllerNotAvailable(f"controller '{name}' is not available yet "
                                         f"({module.replace('.', '/')}.py has no class {cls})") from exc
        return found(**settings)
    return factory


def _linear_mpc(settings: dict[str, Any]):
    from sandbox.control.linear_mpc import LinearMPC
    return LinearMPC(**settings)


CONTROLLERS: dict[str, tuple[Callable[[dict[str, Any]], Any], str]] = {
    "linear_mpc": (_linear_mpc, "linear MPC in CVXPY (hover model, Clarabel) flying the POIs in file order"),
    "baseline": (_baseline, "LQR about hover flying the POIs in file order (cruise at 0.7 v_max)"),
    "hover": (_hover, "LQR holding the start pose: the floor any controller must beat"),
    "tsp": (_tsp, "shortest-period cyclic tour over the reachable POIs (obstacle-aware), at the speed bound"),
    "greedy": (_greedy, "fly to the hottest POI, re-target on arrival, dwell with hysteresis"),
    "greedy-arrival": (_greedy_arrival, "greedy on the heat expected on arrival minus the flight time"),
    "nmpc": (_optional("nmpc", "sandbox.control.nmpc", "NMPC"), "the paper's NMPC (CasADi/IPOPT)"),
    "scp_mpc": (_optional("scp_mpc", "sandbox.control.scp_mpc", "SCPHeatMPC"), "heat MPC by sequential convex programming (CVXPY QP per step, linearised heat, trust region)"),
}


def is_available(name: str) -> bool:
    """False for a registered controller whose module or class is missing (and unknown names)."""
    try:
        make_controller(name)
    except ControllerNotAvailable:
        return False
    except ValueError:
        return name in CONTROLLERS  # it exists; only its default settings are refused
    return True


def make_controller(name: str, settings: dict[str, Any] | None = None):
    """Build controller `name`; unknown names and settings raise ValueError saying what is valid."""
    if name not in CONTROLLERS:
        raise ValueError(f"unknown controller '{name}'; choose one of: {', '.join(CONTROLLERS)}")
    factory, _ = CONTROLLERS[name]
    try:
        return factory(dict(settings or {}))
    except ControllerNotAvailable:
        raise
    except TypeError as exc:
        raise ValueError(f"bad settings for controller '{name}': {exc}") from exc
