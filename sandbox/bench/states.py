"""The recorded states `recon bench` measures latency on (worlds/bench_states.npz).

Consecutive control steps of IPOPT closed loops of the five scenarios, several windows per
scenario; `record_states(path)` regenerates the file (`recon bench --record-states PATH`).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from sandbox.resources import worlds_dir

#: Where the recorded states live: a small .npz committed with the code in the worlds folder
#: (the clone's worlds/ or the installed package's; sandbox/resources.py).
STATES_PATH = worlds_dir() / "bench_states.npz"

SCENARIOS = ("conglomerate", "distributed", "wall", "obstacle", "arena")
#: windows of consecutive control steps recorded per scenario: (start time s, steps)
WINDOWS = ((5.0, 30), (20.0, 30))

#: progress(done, total, what) after every unit of work (CLI draws the bar)
ProgressFn = Callable[[int, int, str], None]


def record_states(
    path: str | Path = STATES_PATH, scenarios=SCENARIOS, windows=WINDOWS, progress: ProgressFn | None = None
) -> Path:
    """Fly IPOPT closed loops of `scenarios` and keep the observations of the `windows`."""
    from sandbox.control.nmpc import NMPC
    from sandbox.loop import run
    from sandbox.scenario import load_scenario

    dt = None
    arrays: dict[str, Any] = {}
    seg_names, seg_scen = [], []
    for i, name in enumerate(scenarios):
        scenario = load_scenario(name)
        dt = scenario.params.sim.control_period_s
        t_end = max(t0 + n * dt for t0, n in windows)
        data = run(scenario, NMPC(solver="ipopt"), t_end + dt)
        for w, (t0, n) in enumerate(windows):
            k0 = round(t0 / dt)
            key = f"{name}_{w}"
            sl = slice(k0, k0 + n)
            arrays[f"{key}/t_s"] = data.t_s[sl]
            arrays[f"{key}/state"] = data.state[sl]
            arrays[f"{key}/distances_m"] = data.distances_m[sl]
            arrays[f"{key}/heat"] = data.heat[sl]
            seg_names.append(key)
            seg_scen.append(name)
        if progress:
            progress(i + 1, len(scenarios), f"recorded {name}")
    arrays["segments"] = np.array(seg_names)
    arrays["scenarios"] = np.array(seg_scen)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    np.savez_compressed(path, **arrays)
    return path


@dataclass
class Segment:
    name: str
    scenario: str
    t_s: np.ndarray
    state: np.ndarray
    distances_m: np.ndarray
    heat: np.ndarray

    def observations(self, n: int | None = None):
        from sandbox.control.base import Observation

        k = len(self.t_s) if n is None else min(n, len(self.t_s))
        return [Observation(float(self.t_s[i]), self.state[i], self.distances_m[i], self.heat[i]) for i in range(k)]


def load_states(path: str | Path = STATES_PATH) -> list[Segment]:
    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"no bench states at {path}; record them with `recon bench --record-states {path}`")
    what = f"{path}: not a bench states file (an .npz that `recon bench --record-states` writes)"
    try:
        z = np.load(path, allow_pickle=False)
    except (ValueError, OSError, EOFError) as exc:  # empty, binary, text, a folder
        raise ValueError(f"{what}: {getattr(exc, 'strerror', None) or exc}") from None
    if not isinstance(z, np.lib.npyio.NpzFile):
        raise ValueError(f"{what}: it holds one array, not the segments")
    with z:
        try:
            return [
                Segment(
                    str(name),
                    str(scen),
                    z[f"{name}/t_s"],
                    z[f"{name}/state"],
                    z[f"{name}/distances_m"],
                    z[f"{name}/heat"],
                )
                for name, scen in zip(z["segments"], z["scenarios"], strict=True)
            ]
        except (KeyError, ValueError) as exc:
            raise ValueError(f"{what}: {exc}") from None
