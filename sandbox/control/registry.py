"""Controllers by name, for `recon run --controller NAME`.

Each entry builds a controller from the scenario's `[controller.NAME]` settings table.
Controllers that need heavy imports are imported only when chosen.
"""

from __future__ import annotations

from typing import Any, Callable


def _baseline(settings: dict[str, Any]):
    from sandbox.control.lqr import WaypointTracker
    return WaypointTracker(**settings)


def _hover(settings: dict[str, Any]):
    from sandbox.control.lqr import HoldPosition
    return HoldPosition(**settings)


CONTROLLERS: dict[str, tuple[Callable[[dict[str, Any]], Any], str]] = {
    "baseline": (_baseline, "LQR about hover flying the POIs in file order (cruise at 0.7 v_max)"),
    "hover": (_hover, "LQR holding the start pose: the floor any controller must beat"),
}


def make_controller(name: str, settings: dict[str, Any] | None = None):
    """Build controller `name`; unknown names and settings raise ValueError saying what is valid."""
    if name not in CONTROLLERS:
        raise ValueError(f"unknown controller '{name}'; choose one of: {', '.join(CONTROLLERS)}")
    factory, _ = CONTROLLERS[name]
    try:
        return factory(dict(settings or {}))
    except TypeError as exc:
        raise ValueError(f"bad settings for controller '{name}': {exc}") from exc
