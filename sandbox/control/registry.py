"""Controllers by name, for `recon run --controller NAME`.

Each entry builds a controller from the scenario's `[controller.NAME]` settings table, after
refusing a key the controller does not take (with the closest and every known one) and a value
of the wrong type (sandbox.options.check_keywords; the settings dataclasses check their ranges).
Controllers that need heavy imports are imported only when chosen. A controller whose module
is still being written (the NMPC) is listed anyway: choosing it raises ControllerNotAvailable
(a ValueError) that says so, until the module exposes its class.

Any registered controller can run behind the safety layer (sandbox/control/safety.py,
docs/safety.md), in either of two ways:
- the name prefix "safe-": `make_controller("safe-nmpc", {"safety": {...}, **nmpc_settings})`;
  the optional "safety" entry of the settings holds SafetySettings fields, the rest go to the
  inner controller;
- the keyword: `make_controller("nmpc", settings, safety=True | dict | SafetySettings)`.
A controller named explicitly (`--controller nmpc`, `make_controller("nmpc")`) runs bare. A
scenario's default controller (its `[controller] name`, flown when no controller is named, by
`recon run SCENARIO` and `recon reproduce`) runs behind the layer: `default_controller_name`
(measured: the layer changes none of the five paper scenarios' claims and keeps the extreme
starts off the walls; docs/safety.md).

Latency compensation (sandbox/control/compensation.py, docs/robustness.md) wraps any of these,
the layered ones too, with the name prefix "comp-": `make_controller("comp-safe-nmpc",
{"compensation": {"latency_steps": 1}, ...})`; the optional "compensation" entry holds
CompensationSettings fields (the known delay k or "auto", the bias estimates, `estimator =
"kalman"` for the EKF of sandbox/control/estimation.py with its `kalman` table), the rest go to
the wrapped controller. "comp-safe-nmpc" and "comp-nmpc" built by name start from
`CompensationSettings.measured("auto")`, the configuration measured on the robustness matrices
(docs/robustness.md, fourth round: the EKF, both bias estimates, the 0.05 m/s back-off, the delay
identified from the flight), which a "compensation" table overrides key by key; any other
"comp-X" starts from CompensationSettings' own defaults (no estimate, k = 0: the estimates need
the NMPC's known-acceleration hook). A scenario's default controller, when the scenario names
the NMPC, is "comp-safe-nmpc" (`DEFAULT_COMPENSATED`): the measured compensation around the
layered NMPC, which needs no delay told (docs/robustness.md, "Fourth round": the matrices with
the delay identified meet the targets as with it told, the undisturbed runs and `recon
reproduce`'s claims unchanged).
"""

from __future__ import annotations

import importlib
from collections.abc import Callable
from typing import Any


class ControllerNotAvailable(ValueError):
    """The controller is registered but its module or class does not exist (yet)."""


def _build(cls: type, name: str, settings: dict[str, Any], fields_of: type | None = None):
    """cls(**settings), after refusing a keyword cls does not take and a value of the wrong type
    (sandbox.options.check_keywords: the name, the closest and every known one). `fields_of`: the
    settings dataclass cls's ``**changes`` feed, whose fields are keywords too."""
    from sandbox.options import check_keywords

    check_keywords(cls, settings, "", fields_of)  # make_controller names the controller
    return cls(**settings)


def _baseline(settings: dict[str, Any]):
    from sandbox.control.lqr import WaypointTracker

    return _build(WaypointTracker, "baseline", settings)


def _hover(settings: dict[str, Any]):
    from sandbox.control.lqr import HoldPosition

    return _build(HoldPosition, "hover", settings)


def _tsp(settings: dict[str, Any]):
    from sandbox.control.baselines import TSPTour

    return _build(TSPTour, "tsp", settings)


def _greedy(settings: dict[str, Any]):
    from sandbox.control.baselines import Greedy

    return _build(Greedy, "greedy", settings)


def _greedy_arrival(settings: dict[str, Any]):
    from sandbox.control.baselines import GreedyArrival

    return _build(GreedyArrival, "greedy-arrival", settings)


def _optional(name: str, module: str, cls: str, fields_of: str | None = None) -> Callable[[dict[str, Any]], Any]:
    """A factory importing module.cls when called; ControllerNotAvailable if either is missing.
    `fields_of`: the name, in the same module, of the settings class cls's ``**changes`` feed."""

    def factory(settings: dict[str, Any]):
        try:
            imported = importlib.import_module(module)
            found = getattr(imported, cls)
            settings_cls = getattr(imported, fields_of) if fields_of else None
        except ModuleNotFoundError as exc:
            if exc.name != module:  # the module exists but one of its imports does not
                raise ControllerNotAvailable(
                    f"controller '{name}' is not available: {module} needs '{exc.name}', which is not installed"
                ) from exc
            raise ControllerNotAvailable(
                f"controller '{name}' is not available yet ({module.replace('.', '/')}.py does not exist)"
            ) from exc
        except AttributeError as exc:
            raise ControllerNotAvailable(
                f"controller '{name}' is not available yet ({module.replace('.', '/')}.py has no class {cls})"
            ) from exc
        return _build(found, name, settings, settings_cls)

    return factory


def _linear_mpc(settings: dict[str, Any]):
    from sandbox.control.linear_mpc import LinearMPC, LinearMPCSettings

    return _build(LinearMPC, "linear_mpc", settings, LinearMPCSettings)


CONTROLLERS: dict[str, tuple[Callable[[dict[str, Any]], Any], str]] = {
    "linear_mpc": (_linear_mpc, "linear MPC in CVXPY (hover model, Clarabel) flying the POIs in file order"),
    "baseline": (_baseline, "LQR about hover flying the POIs in file order (cruise at 0.7 v_max)"),
    "hover": (_hover, "LQR holding the start pose: the floor any controller must beat"),
    "tsp": (_tsp, "shortest-period cyclic tour over the reachable POIs (obstacle-aware), at the speed bound"),
    "greedy": (_greedy, "fly to the hottest POI, re-target on arrival, dwell with hysteresis"),
    "greedy-arrival": (_greedy_arrival, "greedy on the heat expected on arrival minus the flight time"),
    "nmpc": (_optional("nmpc", "sandbox.control.nmpc", "NMPC", "NMPCSettings"), "the paper's NMPC (CasADi/IPOPT)"),
    "scp_mpc": (
        _optional("scp_mpc", "sandbox.control.scp_mpc", "SCPHeatMPC", "SCPSettings"),
        "heat MPC by sequential convex programming (CVXPY QP per step, linearised heat, trust region)",
    ),
}


#: The name prefix that puts a controller behind the safety layer ("safe-nmpc").
SAFE_PREFIX = "safe-"


#: A scenario's default controller flies behind the safety layer (docs/safety.md, "Would it change
#: the paper scenarios?": measured with the layer and without, the claims are the same).
DEFAULT_BEHIND_LAYER = True


#: The name prefix that wraps a controller in the latency compensation ("comp-safe-nmpc").
COMP_PREFIX = "comp-"


#: A scenario that names the NMPC flies "comp-safe-nmpc" by default (the measured compensation
#: around the layered NMPC); False: "safe-nmpc", as before issue 17's fourth round.
DEFAULT_COMPENSATED = True

#: The names whose "compensation" table starts from CompensationSettings.measured("auto").
MEASURED_COMPENSATION = ("comp-safe-nmpc", "comp-nmpc")


def _compensation_table(name: str, table: dict[str, Any] | None) -> dict[str, Any] | None:
    """The compensation table a controller built by `name` gets: the measured configuration under
    the given keys for the names of MEASURED_COMPENSATION, the given table alone otherwise."""
    if name not in MEASURED_COMPENSATION:
        return table
    import dataclasses

    from sandbox.control.compensation import CompensationSettings

    base = dataclasses.asdict(CompensationSettings.measured("auto"))
    return {**base, **(table or {})}


def _strip_comp(name: str) -> str | None:
    """The wrapped name of "comp-X" when X is registered and not itself "comp-..." (one
    compensation: a second would predict the same delay twice), else None."""
    inner = name[len(COMP_PREFIX) :]
    if name.startswith(COMP_PREFIX) and not inner.startswith(COMP_PREFIX) and is_registered(inner):
        return name[len(COMP_PREFIX) :]
    return None


def default_controller_name(controller_table: dict[str, Any], fallback: str = "baseline") -> str:
    """The controller a run flies when none is named: the scenario's `[controller] name`
    (`fallback` when it has none) behind the safety layer ("baseline" -> "safe-baseline"), and
    the NMPC also inside the measured compensation ("nmpc" -> "comp-safe-nmpc", with
    DEFAULT_COMPENSATED). A name that already has a prefix, and a module:Class spec, are
    returned as they are."""
    name = str(controller_table.get("name", fallback))
    if DEFAULT_BEHIND_LAYER and name in CONTROLLERS:
        layered = SAFE_PREFIX + name
        if DEFAULT_COMPENSATED and COMP_PREFIX + layered in MEASURED_COMPENSATION:
            return COMP_PREFIX + layered
        return layered
    return name


def is_available(name: str) -> bool:
    """False for a registered controller whose module or class is missing (and unknown names)."""
    try:
        make_controller(name)
    except ControllerNotAvailable:
        return False
    except ValueError:
        return name in CONTROLLERS  # it exists; only its default settings are refused
    return True


def is_registered(name: str) -> bool:
    """True for a key of CONTROLLERS, for "safe-" + one, and for "comp-" + either."""
    if name.startswith(COMP_PREFIX) and _strip_comp(name) is not None:
        return True
    return name in CONTROLLERS or (name.startswith(SAFE_PREFIX) and name[len(SAFE_PREFIX) :] in CONTROLLERS)


def scenario_settings(controller_tables: dict[str, Any], name: str) -> dict[str, Any]:
    """The settings a scenario's `[controller.*]` tables give controller `name`.

    "safe-X" flies X with X's own table (e.g. `obstacle`'s `[controller.nmpc]`), updated by a
    `[controller.safe-X]` table if there is one (its "safety" entry holds the layer's settings).
    """

    def table(key: str) -> dict[str, Any]:
        value = controller_tables.get(key, {})
        return dict(value) if isinstance(value, dict) else {}

    wrapped = _strip_comp(name)
    if wrapped is not None:
        return {**scenario_settings(controller_tables, wrapped), **table(name)}
    if name.startswith(SAFE_PREFIX) and name[len(SAFE_PREFIX) :] in CONTROLLERS:
        return {**table(name[len(SAFE_PREFIX) :]), **table(name)}
    return table(name)


def unknown_controller(name: str, own: bool = False) -> str:
    """The message for a controller name nobody registered: the closest name (prefixes included)
    and every one; `own`: a user's module:Class is possible there too."""
    from sandbox.options import did_you_mean

    every = [p + n for p in ("", SAFE_PREFIX, COMP_PREFIX, COMP_PREFIX + SAFE_PREFIX) for n in CONTROLLERS]
    return (
        f"unknown controller '{name}'{did_you_mean(name, every)}; choose one of: {', '.join(CONTROLLERS)} "
        f"(or behind the safety layer: {', '.join(SAFE_PREFIX + n for n in CONTROLLERS)}; in the latency "
        f"compensation: {COMP_PREFIX}NAME, {COMP_PREFIX}{SAFE_PREFIX}NAME)"
        + (", or your own as module:Class or path/to/file.py:Class" if own else "")
    )


def make_controller(name: str, settings: dict[str, Any] | None = None, safety: Any = None):
    """Build controller `name`; unknown names and settings raise ValueError saying what is valid.

    Parameters
    ----------
    name
        A key of CONTROLLERS, or "safe-" + one (behind the safety layer).
    settings
        The controller's settings; with the "safe-" prefix, an optional "safety" entry holds the
        layer's (SafetySettings fields).
    safety
        None or False: no layer (unless the prefix asks for one); True: the layer with its
        defaults; a dict of SafetySettings fields or a SafetySettings: the layer with those.
    """
    settings = dict(settings or {})
    wrapped = _strip_comp(name)
    if wrapped is not None:
        from sandbox.control.compensation import CompensationSettings, LatencyCompensation

        comp = CompensationSettings.from_dict(_compensation_table(name, settings.pop("compensation", None)))
        return LatencyCompensation(make_controller(wrapped, settings, safety), comp)
    if name.startswith(SAFE_PREFIX) and name[len(SAFE_PREFIX) :] in CONTROLLERS:
        name = name[len(SAFE_PREFIX) :]
        table = settings.pop("safety", {})
        if safety not in (None, True, False):
            raise ValueError(
                f"'{SAFE_PREFIX}{name}' takes its safety settings from settings['safety'], "
                "not from the safety= keyword as well"
            )
        safety = table if table is not None else {}
    if name not in CONTROLLERS:
        raise ValueError(unknown_controller(name))
    factory, _ = CONTROLLERS[name]
    try:
        controller = factory(settings)
    except ControllerNotAvailable:
        raise
    except TypeError as exc:  # a SettingError too (sandbox/options.py): its message names the setting
        raise ValueError(f"bad settings for controller '{name}': {exc}") from exc
    if safety is None or safety is False:
        return controller
    from sandbox.control.safety import SafetyLayer, SafetySettings

    if safety is True:
        safety = {}
    if isinstance(safety, dict):
        table = dict(safety)
        safety = SafetySettings.from_dict(table)
    if not isinstance(safety, SafetySettings):
        raise ValueError(
            f"safety must be None, True, a dict of SafetySettings fields or a SafetySettings, "
            f"got {type(safety).__name__}"
        )
    return SafetyLayer(controller, safety)
