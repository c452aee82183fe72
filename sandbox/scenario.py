"""Scenario files: one TOML per case in worlds/, loaded into frozen dataclasses.

This is the only module that reads raw configuration. `load_scenario(name_or_path)` returns a
`Scenario` or raises `ScenarioError` with a message that names the file, the key and the fix;
nothing is half-loaded.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from sandbox.model.heat import POIGains
from sandbox.params import Params

#: Folder holding the URDFs and the scenario TOML files.
WORLDS_DIR = Path(__file__).resolve().parent.parent / "worlds"


class ScenarioError(ValueError):
    """A scenario file is malformed; the message names the file, the key and the fix."""


@dataclass(frozen=True)
class POI:
    """One point of interest: position on the map and the gains of equations (6)-(7)."""

    name: str
    xy_m: tuple[float, float]
    k_inc: float = 1.0
    k_dec: float = 3.0
    k_sigma: float = 1.0
    l_max_m: float = 10.0
    xi0: float = 0.0  # initial heat


@dataclass(frozen=True)
class Box:
    """An axis-aligned (in the obstacle's frame) collision box, world footprint via `corners_xy`."""

    center_m: tuple[float, float, float]
    size_m: tuple[float, float, float]
    yaw_rad: float = 0.0

    def corners_xy(self) -> np.ndarray:
        """The four planar corners (4, 2) of the box in the world frame."""
        hx, hy = self.size_m[0] / 2, self.size_m[1] / 2
        c, s = np.cos(self.yaw_rad), np.sin(self.yaw_rad)
        local = np.array([[hx, hy], [-hx, hy], [-hx, -hy], [hx, -hy]])
        return local @ np.array([[c, s], [-s, c]]) + np.asarray(self.center_m[:2])

    def contains_xy(self, xy, margin_m: float = 0.0) -> bool:
        """True when planar point xy lies inside the footprint grown by margin_m."""
        d = np.asarray(xy, dtype=float) - np.asarray(self.center_m[:2])
        c, s = np.cos(self.yaw_rad), np.sin(self.yaw_rad)
        local = np.array([c * d[0] + s * d[1], -s * d[0] + c * d[1]])
        return bool(abs(local[0]) <= self.size_m[0] / 2 + margin_m and abs(local[1]) <= self.size_m[1] / 2 + margin_m)


@dataclass(frozen=True)
class Obstacle:
    """A static URDF placed in the world; `boxes` are its collision boxes in world coordinates."""

    urdf: Path
    position_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    yaw_rad: float = 0.0
    boxes: tuple[Box, ...] = ()


@dataclass(frozen=True)
class Scenario:
    """Everything one run needs: the map, the POIs, the start, the world and the settings."""

    name: str
    description: str
    source: Path  # the TOML file it came from
    map_size_m: tuple[float, float]
    pois: tuple[POI, ...]
    start_xyz_m: tuple[float, float, float]
    start_yaw_rad: float
    floor_urdf: Path | None
    obstacles: tuple[Obstacle, ...]
    params: Params  # the preset with the scenario's [params] overrides and map bounds applied
    duration_s: float = 120.0
    controller: dict[str, Any] = field(default_factory=dict)  # controller name -> settings

    def poi_gains(self) -> POIGains:
        """The POIs as arrays, the form the heat law broadcasts over."""
        return POIGains(
            xy_m=np.array([p.xy_m for p in self.pois], dtype=float).reshape(-1, 2),
            k_inc=np.array([p.k_inc for p in self.pois], dtype=float),
            k_dec=np.array([p.k_dec for p in self.pois], dtype=float),
            k_sigma=np.array([p.k_sigma for p in self.pois], dtype=float),
            l_max_m=np.array([p.l_max_m for p in self.pois], dtype=float),
        )

    def xi0(self) -> np.ndarray:
        return np.array([p.xi0 for p in self.pois], dtype=float)
