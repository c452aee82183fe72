"""Run folders: what a closed-loop run records, and how it is written and read back.

A run folder holds
- `trajectory.npz`: the arrays of `RunData` under the same names;
- `trajectory.csv`: the same, one row per control instant, columns named with units
  (`t_s`, `x_m` ... `psi_dot_rad_s`, `cmd_fz_n` ..., `app_fz_n` ..., `saturated`,
  `xi_<POI>`, `d_<ray>_m`, `contact`, `solve_time_s`, `fallback`, `cost`, `shield_mode`,
  `shield_time_s`);
- `meta.json`: the scenario, every parameter, the controller, the seed and package versions
  ("versions": recon-sandbox's own version and, from a git checkout, "git_commit"); a run cut
  short (Ctrl-C, SIGTERM) holds "partial": {"reason", "flown_s", "planned_s"} and keeps the rows
  it flew; runs written by `recon run`, `reproduce` and `compare --save-runs` also hold "verdict" (OK or
  FAILED with its reasons, sandbox/verdict.py) and, from `run` and `compare`, "no_patrol" (why a
  patrolling controller did not patrol, or null).

The two shield columns say what the safety layer (sandbox/control/safety.py) did at each step:
`shield_mode` is a code of `SHIELD_MODES` (-1: the controller flew without the layer; 0: the
inner controller's input passed unchanged; 1: the CBF filter changed it; 2: the recovery flew),
`shield_time_s` the layer's own wall time that step (the inner controller excluded; NaN without
the layer). Logs written before these columns existed load with -1 and NaN.

Row k is the state observed at t_k and the command held from t_k to t_k+1; the last row is the
final state, with NaN commands (a partial log ends with its last full row instead).

`load_run` checks what it reads (LogError, one line each: a truncated or foreign npz, an empty
meta.json, a missing array, a POI or ray count that disagrees with meta.json); `claim_run_dir`
refuses a folder holding a run unless forced, and locks it against a second writer.
"""

from __future__ import annotations

import contextlib
import csv
import json
import os
import platform
import subprocess
import zipfile
from collections.abc import Iterator
from dataclasses import dataclass, field
from importlib import metadata
from pathlib import Path
from typing import Any

import numpy as np

from sandbox.model.layout import INPUT_NAMES, N_INPUT, N_STATE, STATE_NAMES

#: shield_mode codes of a run log, by the safety layer's mode (info.extra["shield_mode"]); -1 means
#: no layer. "inner" is the layer passing the inner controller's input through unchanged.
SHIELD_MODES = {"none": -1, "inner": 0, "filter": 1, "recovery": 2}


def shield_code(mode: str | None) -> int:
    """The log code of a layer mode ("inner", "filter", "recovery"; None or "" for no layer)."""
    if not mode:
        return SHIELD_MODES["none"]
    if mode not in SHIELD_MODES:
        raise ValueError(f"unknown shield mode {mode!r}; known: {', '.join(SHIELD_MODES)}")
    return SHIELD_MODES[mode]


RAY_NAMES = {0.0: "front", 90.0: "left", 180.0: "back", 270.0: "right"}


def ray_name(angle_rad: float) -> str:
    deg = round(float(np.degrees(angle_rad)) % 360.0, 6)
    return RAY_NAMES.get(deg, f"ray{deg:g}deg")


@dataclass
class RunData:
    """The arrays of one run (length N rows) and its metadata."""

    t_s: np.ndarray
    state: np.ndarray  # (N, 12), layout S
    u_cmd: np.ndarray  # (N, 4) as commanded, layout U
    u_applied: np.ndarray  # (N, 4) after the mixer's saturation
    saturated: np.ndarray  # (N,) bool
    heat: np.ndarray  # (N, N_xi)
    distances_m: np.ndarray  # (N, N_d)
    contact: np.ndarray  # (N,) bool: any contact during the period
    solve_time_s: np.ndarray  # (N,) wall time of controller.act
    fallback: np.ndarray  # (N,) bool
    cost: np.ndarray  # (N,) the controller's cost J at t_k (NaN if it has none)
    meta: dict[str, Any] = field(default_factory=dict)
    # Optional per-row arrays (N, ...) by name, e.g. the disturbances of sandbox/sim/disturbances.py
    # ("dist_wind_force_n"); saved in trajectory.npz as "extra_<name>", not in the CSV.
    extras: dict[str, np.ndarray] = field(default_factory=dict)
    shield_mode: np.ndarray | None = None  # (N,) int, a code of SHIELD_MODES (-1: no layer)
    shield_time_s: np.ndarray | None = None  # (N,) the layer's own wall time (NaN: no layer)

    ARRAYS = (
        "t_s",
        "state",
        "u_cmd",
        "u_applied",
        "saturated",
        "heat",
        "distances_m",
        "contact",
        "solve_time_s",
        "fallback",
        "cost",
    )
    #: Arrays a log may lack (written before they existed): filled with "no layer" when absent.
    SHIELD_ARRAYS = ("shield_mode", "shield_time_s")
    ALL_ARRAYS = ARRAYS + SHIELD_ARRAYS

    def __post_init__(self):
        n = len(self.t_s)
        if self.shield_mode is None:
            self.shield_mode = np.full(n, SHIELD_MODES["none"], dtype=np.int8)
        else:
            self.shield_mode = np.asarray(self.shield_mode).astype(np.int8)
        if self.shield_time_s is None:
            self.shield_time_s = np.full(n, np.nan)

    def shield_steps(self, mode: str) -> int:
        """How many rows the safety layer spent in `mode` ("inner", "filter", "recovery", "none")."""
        assert self.shield_mode is not None  # set by __post_init__
        return int(np.count_nonzero(self.shield_mode == shield_code(mode) if mode != "none" else self.shield_mode < 0))

    @property
    def poi_names(self) -> list[str]:
        return [p["name"] for p in self.meta.get("scenario", {}).get("pois", [])] or [
            f"P{i + 1}" for i in range(self.heat.shape[1])
        ]

    def head(self, n_rows: int) -> RunData:
        """The log of the first n_rows rows (the same meta), as if the run had been cut there."""
        if not 1 <= n_rows <= len(self.t_s):
            raise ValueError(f"n_rows must lie in [1, {len(self.t_s)}], got {n_rows}")
        return RunData(
            **{name: getattr(self, name)[:n_rows] for name in self.ALL_ARRAYS},
            meta=self.meta,
            extras={name: a[:n_rows] for name, a in self.extras.items()},
        )

    @property
    def ray_names(self) -> list[str]:
        angles = self.meta.get("params", {}).get("sensors", {}).get("angles_rad")
        if angles is None:
            return [f"ray{i}" for i in range(self.distances_m.shape[1])]
        return [ray_name(a) for a in angles]


#: A row's scalars are kept as Python floats (`finish` stacks them as np.array of 0-d copies
#: would be: the same float64 values); anything else is copied into a float array.
_SCALAR_TYPES = (float, int, np.floating, np.integer, np.bool_)


def _row_value(value: Any) -> float | np.ndarray:
    """One field of a row as `RunRecorder` stores it: a float, or a float array copy."""
    return float(value) if isinstance(value, _SCALAR_TYPES) else np.array(value, dtype=float, copy=True)


class RunRecorder:
    """Collects one row per control instant; `finish()` returns the RunData."""

    def __init__(self, n_poi: int, n_rays: int, meta: dict[str, Any] | None = None):
        self.rows: dict[str, list] = {name: [] for name in RunData.ALL_ARRAYS}
        self.extra_rows: dict[str, list] = {}
        self.n_poi, self.n_rays = n_poi, n_rays
        self.meta = meta or {}

    def record(
        self,
        t_s,
        state,
        u_cmd,
        u_applied,
        saturated,
        heat,
        distances_m,
        contact,
        solve_time_s=0.0,
        fallback=False,
        cost=np.nan,
        shield_mode=SHIELD_MODES["none"],
        shield_time_s=np.nan,
    ) -> None:
        values = (t_s, state, u_cmd, u_applied, saturated, heat, distances_m, contact, solve_time_s, fallback, cost)
        for name, value in zip(RunData.ALL_ARRAYS, (*values, shield_mode, shield_time_s), strict=True):
            self.rows[name].append(_row_value(value))

    def record_extras(self, values: dict[str, Any]) -> None:
        """This row's optional arrays (RunData.extras), after `record`; the same names every row."""
        for name, value in values.items():
            self.extra_rows.setdefault(name, []).append(_row_value(value))

    def finish(self) -> RunData:
        # an interrupt between two appends of `record` leaves one row half written: drop it
        n = min(len(vals) for vals in (*self.rows.values(), *self.extra_rows.values()))
        arr = {name: np.array(vals[:n]) for name, vals in self.rows.items()}
        shapes = {
            "state": N_STATE,
            "u_cmd": N_INPUT,
            "u_applied": N_INPUT,
            "heat": self.n_poi,
            "distances_m": self.n_rays,
        }
        for name, width in shapes.items():
            arr[name] = arr[name].reshape(n, width)
        for name in ("saturated", "contact", "fallback"):
            arr[name] = arr[name].astype(bool)
        arr["shield_mode"] = arr["shield_mode"].astype(np.int8)
        extras = {name: np.array(vals[:n]) for name, vals in self.extra_rows.items()}
        return RunData(**arr, meta=self.meta, extras=extras)


#: Key prefix of RunData.extras in trajectory.npz.
EXTRA_PREFIX = "extra_"

PACKAGE = "recon-sandbox"


def git_commit() -> str | None:
    """The commit of the git checkout this package runs from ("+dirty" with local changes), or
    None for an installed wheel (no .git beside sandbox/) or without git."""
    root = Path(__file__).resolve().parent.parent
    if not (root / ".git").exists():
        return None
    try:
        head = subprocess.run(
            ["git", "-C", str(root), "rev-parse", "HEAD"], capture_output=True, text=True, timeout=5, check=True
        ).stdout.strip()
        dirty = subprocess.run(
            ["git", "-C", str(root), "status", "--porcelain", "--untracked-files=no"],
            capture_output=True,
            text=True,
            timeout=5,
            check=True,
        ).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return None
    return f"{head}+dirty" if dirty else head


def code_version() -> str:
    """recon-sandbox's version, with the git commit when run from a checkout ("0.1.0 (git abc1234)")."""
    try:
        version = metadata.version(PACKAGE)
    except metadata.PackageNotFoundError:
        version = "unknown (not installed)"
    commit = git_commit()
    return f"{version} (git {commit[:12]}{'+dirty' if commit.endswith('+dirty') else ''})" if commit else version


#: package_versions' answer, once per process (see there).
_VERSIONS: dict[str, str] | None = None


def package_versions() -> dict[str, str]:
    """Python's and every runtime package's version, recon-sandbox's first; "git_commit" when
    the code runs from a git checkout.

    Looked up once per process (a copy is returned): the two git calls and eight metadata
    look-ups would otherwise be paid by every run of a sweep (docs/speed.md), and a process runs the
    code it imported, whatever is edited or committed later.
    """
    global _VERSIONS
    if _VERSIONS is None:
        _VERSIONS = _lookup_versions()
    return dict(_VERSIONS)


def _lookup_versions() -> dict[str, str]:
    versions = {"python": platform.python_version()}
    for pkg in (PACKAGE, "numpy", "scipy", "pybullet", "casadi", "cvxpy", "clarabel", "matplotlib"):
        try:
            versions[pkg] = metadata.version(pkg)
        except metadata.PackageNotFoundError:
            versions[pkg] = "not installed"
    commit = git_commit()
    if commit:
        versions["git_commit"] = commit
    return versions


def csv_columns(run: RunData) -> list[str]:
    return [
        "t_s",
        *STATE_NAMES,
        *(f"cmd_{n}" for n in INPUT_NAMES),
        *(f"app_{n}" for n in INPUT_NAMES),
        "saturated",
        *(f"xi_{n}" for n in run.poi_names),
        *(f"d_{n}_m" for n in run.ray_names),
        "contact",
        "solve_time_s",
        "fallback",
        "cost",
        "shield_mode",
        "shield_time_s",
    ]


def ensure_writable_dir(path: str | Path) -> Path:
    """Create folder `path` if needed and check that a file can be written in it."""
    out = Path(path)
    try:
        out.mkdir(parents=True, exist_ok=True)
        probe = out / ".write_test"
        probe.write_text("")
        probe.unlink()
    except OSError as exc:
        raise OSError(
            f"cannot write to the output folder '{out}' ({exc.strerror or exc}); choose another --out"
        ) from exc
    return out


def save_run(run: RunData, out_dir: str | Path) -> Path:
    """Write trajectory.npz, trajectory.csv and meta.json into out_dir (created if needed)."""
    out = ensure_writable_dir(out_dir)
    assert run.shield_mode is not None and run.shield_time_s is not None  # RunData fills them
    arrays: dict[str, Any] = {name: getattr(run, name) for name in RunData.ALL_ARRAYS}
    arrays.update({f"{EXTRA_PREFIX}{name}": a for name, a in run.extras.items()})
    np.savez_compressed(out / "trajectory.npz", **arrays)
    table = np.column_stack(
        [
            run.t_s,
            run.state,
            run.u_cmd,
            run.u_applied,
            run.saturated,
            run.heat,
            run.distances_m,
            run.contact,
            run.solve_time_s,
            run.fallback,
            run.cost,
            run.shield_mode,
            run.shield_time_s,
        ]
    )
    with open(out / "trajectory.csv", "w", newline="") as fh:
        writer = csv.writer(fh)
        writer.writerow(csv_columns(run))
        # one %-format a row rather than a format call a value: the same text (Python's own
        # float formatting, no quoting needed for a number) at a fifth of the time
        row_format = ",".join(["%.9g"] * table.shape[1]) + writer.dialect.lineterminator
        fh.writelines([row_format % tuple(row) for row in table.tolist()])
    (out / "meta.json").write_text(json.dumps(run.meta, indent=2, default=_json_default))
    return out


class LogError(ValueError):
    """A run folder's files are unreadable or disagree with each other; the message says which."""


#: Columns per row of each 2-D array (None: from meta.json, checked against it)
_WIDTHS = {"state": N_STATE, "u_cmd": N_INPUT, "u_applied": N_INPUT, "heat": None, "distances_m": None}


def load_run(run_dir: str | Path) -> RunData:
    """Read a run folder written by save_run, checking the log against its meta.json.

    Raises
    ------
    FileNotFoundError
        When the folder lacks trajectory.npz or meta.json.
    LogError
        (a ValueError) For a truncated or foreign trajectory.npz, an empty or invalid meta.json,
        a missing array, arrays of unequal length, or a POI or ray count other than meta.json's.
    """
    run_dir = Path(run_dir)
    npz, meta_path = run_dir / "trajectory.npz", run_dir / "meta.json"
    if not npz.exists() or not meta_path.exists():
        raise FileNotFoundError(
            f"'{run_dir}' is not a run folder: it needs trajectory.npz and meta.json (written by `recon run`)"
        )
    try:
        meta = json.loads(meta_path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        empty = " (the file is empty)" if not meta_path.read_bytes().strip() else ""
        raise LogError(f"{meta_path}: not valid JSON{empty}: {exc}; the run was not written completely") from None
    if not isinstance(meta, dict) or not isinstance(meta.get("scenario"), dict):
        raise LogError(f'{meta_path}: no "scenario" table: not the meta.json of a recon run')
    try:
        with np.load(npz, allow_pickle=False) as data:
            missing = [name for name in RunData.ARRAYS if name not in data.files]
            if missing:
                raise LogError(
                    f"{npz}: no {', '.join(repr(m) for m in missing)} array(s) (it holds "
                    f"{', '.join(data.files) or 'nothing'}): not a log of this recon-sandbox "
                    f"({meta.get('versions', {}).get(PACKAGE, 'unknown version')}); fly it again"
                )
            arrays = {name: data[name] for name in RunData.ALL_ARRAYS if name in data.files}
            extras = {f[len(EXTRA_PREFIX) :]: data[f] for f in data.files if f.startswith(EXTRA_PREFIX)}
    except (zipfile.BadZipFile, EOFError, OSError, ValueError) as exc:
        if isinstance(exc, LogError):
            raise
        raise LogError(
            f"{npz}: not a readable .npz log ({type(exc).__name__}: {exc}); the file is truncated or "
            "not written by `recon run`"
        ) from None
    _check_arrays({**arrays, **extras}, meta, npz)
    return RunData(**arrays, meta=meta, extras=extras)


def _check_arrays(arrays: dict[str, np.ndarray], meta: dict[str, Any], npz: Path) -> None:
    lengths = {name: len(a) if a.ndim else 0 for name, a in arrays.items()}  # the shield's too, when held
    if len(set(lengths.values())) != 1:
        raise LogError(f"{npz}: arrays of unequal length ({', '.join(f'{k} {v}' for k, v in lengths.items())})")
    if lengths["t_s"] == 0:
        raise LogError(f"{npz}: the log has no rows")
    n_poi = len(meta["scenario"].get("pois", []))
    angles = meta.get("params", {}).get("sensors", {}).get("angles_rad")
    widths = dict(_WIDTHS, heat=n_poi, distances_m=None if angles is None else len(angles))
    for name, width in widths.items():
        shape = arrays[name].shape
        if len(shape) != 2 or (width is not None and shape[1] != width):
            what = {"heat": f"meta.json lists {n_poi} POIs", "distances_m": f"meta.json lists {width} rays"}.get(
                name, f"the layout has {width}"
            )
            raise LogError(
                f"{npz}: '{name}' has shape {shape}, but {what}: the log and meta.json are from different runs"
            )


def version_mismatch(run: RunData) -> str | None:
    """A line saying the log was written by another recon-sandbox version than this one, or None."""
    written = run.meta.get("versions", {}).get(PACKAGE)
    try:
        current = metadata.version(PACKAGE)
    except metadata.PackageNotFoundError:
        return None
    if written and written != current:
        return f"the log was written by recon-sandbox {written}, this is {current}: figures may differ"
    return None


#: What a run folder holds (besides figures): a folder with one of these holds a run.
RUN_FILES = ("trajectory.npz", "trajectory.csv", "meta.json")
#: Figure and animation files --force removes with the old run, so none is left beside a new log
RUN_ARTEFACTS = ("*.png", "*.svg", "*.gif", "*.mp4")
LOCK_NAME = ".recon.lock"


class RunDirError(OSError):
    """A run folder cannot be claimed: it holds a run, or another writer holds its lock."""


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


@contextlib.contextmanager
def claim_run_dir(out_dir: str | Path, force: bool = False) -> Iterator[Path]:
    """Hold folder out_dir for one run: created if needed, refused when it already holds a run
    (unless `force`, which removes the old run's log, figures and animations first), and locked
    (`.recon.lock` with the writer's pid, made with O_EXCL) until the block ends.

    Raises
    ------
    RunDirError
        When the folder holds a run and not `force`, or another live process holds the lock.
    OSError
        When nothing can be written there.
    """
    out = ensure_writable_dir(out_dir)
    lock = out / LOCK_NAME
    for _ in range(2):
        try:
            fd = os.open(lock, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o644)
            break
        except FileExistsError:
            try:
                pid = int(lock.read_text().strip() or "0")
            except (OSError, ValueError):
                pid = 0
            if pid and pid != os.getpid() and _alive(pid):
                raise RunDirError(
                    f"another recon process (pid {pid}) is writing into '{out}'; wait for it "
                    f"or choose another --out (remove {lock} if that process is gone)"
                ) from None
            lock.unlink(missing_ok=True)  # left by a process that died: take it over
    else:
        raise RunDirError(f"cannot lock '{out}' ({lock} keeps reappearing): another writer is starting there")
    try:
        os.write(fd, f"{os.getpid()}\n".encode())
        os.close(fd)
        held = [name for name in RUN_FILES if (out / name).exists()]
        if held and not force:
            raise RunDirError(
                f"'{out}' already holds a run ({', '.join(held)}); pass --force to replace it "
                "(its log and figures are removed first), or choose another --out"
            )
        if held:
            for path in [*(out / name for name in RUN_FILES), *(p for g in RUN_ARTEFACTS for p in out.glob(g))]:
                path.unlink(missing_ok=True)
        yield out
    finally:
        lock.unlink(missing_ok=True)


def _json_default(obj):
    if isinstance(obj, Path):
        return str(obj)
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, (np.floating, np.integer, np.bool_)):
        return obj.item()
    raise TypeError(f"cannot write {type(obj).__name__} to meta.json")


__all__ = [
    "RunData",
    "RunRecorder",
    "save_run",
    "load_run",
    "ensure_writable_dir",
    "package_versions",
    "csv_columns",
    "LogError",
    "claim_run_dir",
    "RunDirError",
    "code_version",
    "git_commit",
    "version_mismatch",
    "RUN_FILES",
    "SHIELD_MODES",
    "shield_code",
]
