"""A seeded fuzzer of bad inputs for every `recon` command: each is refused at validation with
one line on stderr and exit status 2, never a traceback, and writes nothing.

Every family below draws one kind of bad input (an unknown name near a real one, a path that is
missing, empty, binary, a folder or under a file, a TOML with one field broken, a bad `--set`
key or value, a bad number, a conflicting pair of flags, an unwritable --out) for one command,
its other arguments valid and short (a 1 s flight). A bad input the validation misses shows up
as a flight (`sandbox.loop.run` is replaced by one that fails the case) or, for the work that is
no flight (a benchmark, a Dask scheduler), by the per-case alarm; never as a pass. For each case:

- the exit status is EXIT_USER_ERROR (2, documented in `recon run --help`);
- stderr holds exactly one `recon: error: ...` line (only `recon: warning: ...` lines besides),
  no "Traceback", and the line names what to fix: the bad token, the flag or the key (`needle`);
- nothing is written: the case's folder holds afterwards only what the case put there, and the
  checkout's runs/ and worlds/ are unchanged.

The test keeps FUZZ_SEEDS (0-4) x CASES_PER_SEED cases (every family at least once per seed;
about 6 s, as `sandbox.loop.run` is replaced by one that fails the case); set
RECON_FUZZ_SEEDS=0-99 (a range or a comma list) to draw more, as was done to find the defects
this file now guards (docs/cli.md, "The fuzzer").
"""

from __future__ import annotations

import dataclasses
import os
import random
import re
import signal
import string
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import pytest

from sandbox.cli import main
from sandbox.cli.common import EXIT_USER_ERROR
from sandbox.scenario import WORLDS_DIR

REPO = Path(__file__).resolve().parents[1]
#: seconds a case may take: a bad input refused at validation takes well under one
CASE_TIMEOUT_S = 60


def _seeds() -> list[int]:
    text = os.environ.get("RECON_FUZZ_SEEDS", "0-4")
    out: list[int] = []
    for part in text.split(","):
        lo, _, hi = part.partition("-")
        out += list(range(int(lo), int(hi or lo) + 1))
    return out


FUZZ_SEEDS = _seeds()


# --- the bad values ---------------------------------------------------------------------------
SCENARIOS = sorted(p.stem for p in WORLDS_DIR.glob("*.toml"))
CONTROLLERS = ["linear_mpc", "baseline", "hover", "tsp", "greedy", "greedy-arrival", "nmpc", "scp_mpc"]
#: real --set keys, each with a value of the right type
SET_KEYS = {
    "heat.rate_factor": "0.02",
    "drone.mass_kg": "1.5",
    "mpc.steps": "20",
    "bounds.z_m": "[0.5, 2.5]",
    "sensors.noise_std_m": "0.01",
    "sim.control_period_s": "0.05",
}
NMPC_FIELDS = ["cost_to_go", "max_iter", "ray_yaw", "obstacle_rows", "qp_tol", "heat_distance", "solver"]
SAFETY_FIELDS = ["d_safe_m", "cbf_rate_1_s", "memory_s", "handback_fraction", "filter"]
TSP_FIELDS = ["inflation_m", "accel_m_s2", "entry", "speed_m_s"]
BAD_NUMBERS = ["nan", "inf", "-inf", "1e999", "-1", "abc", "", "1,5", "0x1p3", "--", "1e-999"]


def typo(rng: random.Random, word: str) -> str:
    """`word` with one character dropped, doubled, swapped or replaced: a near miss."""
    i = rng.randrange(len(word))
    how = rng.choice(["drop", "double", "swap", "replace"])
    if how == "drop" and len(word) > 2:
        out = word[:i] + word[i + 1 :]
    elif how == "swap" and i < len(word) - 1 and word[i] != word[i + 1]:
        out = word[:i] + word[i + 1] + word[i] + word[i + 2 :]
    elif how == "replace":
        out = word[:i] + rng.choice([c for c in string.ascii_lowercase if c != word[i]]) + word[i + 1 :]
    else:
        out = word[:i] + word[i] + word[i:]
    return out if out != word else word + "x"


def junk(rng: random.Random) -> str:
    return "".join(rng.choice(string.ascii_lowercase) for _ in range(rng.randint(3, 9)))


def bad_number(rng: random.Random, positive: bool = True) -> str:
    values = BAD_NUMBERS + (["0", "-0.5"] if positive else [])
    return rng.choice(values)


@dataclass
class Case:
    argv: list[str]
    needle: str | tuple[str, ...]  # what the error line must name (any of them, case-insensitive)


class Ctx:
    """The case's folder and the bad paths in it."""

    def __init__(self, root: Path, rng: random.Random):
        self.root, self.rng = root, rng
        self.plain = root / "notes.txt"
        self.plain.write_text("not a scenario\n")

    def bad_path(self, suffix: str = ".toml") -> tuple[str, str]:
        """(path, needle): missing, empty, binary, a folder, under a file, or not TOML."""
        kind = self.rng.choice(["missing", "empty", "binary", "folder", "under-file", "text"])
        path = self.root / f"{kind}{suffix}"
        if kind == "empty":
            path.write_bytes(b"")
        elif kind == "binary":
            path.write_bytes(bytes(self.rng.randrange(256) for _ in range(512)))
        elif kind == "folder":
            path.mkdir()
        elif kind == "under-file":
            path = self.plain / f"x{suffix}"
        elif kind == "text":
            path.write_text("this is = not [valid\n")
        return str(path), path.name

    def unwritable(self, folder: bool = True) -> str:
        """An output path no one can create: one under a regular file, or for a `folder` the
        file itself (its error names the flag or the path: UNWRITABLE)."""
        return str(self.plain) if folder and self.rng.random() < 0.3 else str(self.plain / "out")

    def scenario(self, edit: Callable[[str], str], name: str = "mutant.toml") -> str:
        """wall.toml with absolute URDF paths, edited."""
        text = (WORLDS_DIR / "wall.toml").read_text()
        for urdf in ("wall.urdf", "floor_10x10.urdf"):
            text = text.replace(f'"{urdf}"', f'"{WORLDS_DIR / urdf}"')
        path = self.root / name
        path.write_text(edit(text))
        return str(path)


RUN = ["--controller", "hover", "--duration", "1", "--no-figures", "--quiet"]


#: what the error of an unwritable output path must name: the flag, or the path's file
UNWRITABLE = ("--out", "notes.txt")


def _out(ctx: Ctx) -> list[str]:
    return ["--out", str(ctx.root / "out")]


# --- the families: (command, name) -> Case ----------------------------------------------------
def f_run_scenario_name(rng, ctx):
    name = rng.choice([typo(rng, rng.choice(SCENARIOS)), junk(rng), "../" + rng.choice(SCENARIOS), "wall.tom"])
    return Case(["run", name, *RUN, *_out(ctx)], name.rpartition("/")[2])


def f_run_scenario_path(rng, ctx):
    path, needle = ctx.bad_path()
    return Case(["run", path, *RUN, *_out(ctx)], needle)


#: one-field mutations of wall.toml: (old, new, needle)
TOML_MUTATIONS = [
    ("duration_s = 60.0", 'duration_s = "long"', "duration_s"),
    ("duration_s = 60.0", "duration_s = -5.0", "duration_s"),
    ("duration_s = 60.0", "duration_s = 0.0", "duration_s"),
    ("duration_s = 60.0", "duration_s = nan", "duration_s"),
    ("duration_s = 60.0", "duration_s = inf", "duration_s"),
    ("duration_s = 60.0", "duration_s = [60.0]", "duration_s"),
    ("duration_s = 60.0", "duration_s = 60.0\ndurration_s = 1.0", "durration_s"),
    ("[map]", "[map]\nsise_m = 3", "sise_m"),
    ("size_m = [10.0, 10.0]", 'size_m = "big"', "size_m"),
    ("size_m = [10.0, 10.0]", "size_m = [10.0]", "size_m"),
    ("size_m = [10.0, 10.0]", "size_m = [1e308, 1e308]", "size_m"),
    ("size_m = [10.0, 10.0]", "size_m = [100000.0, 10.0]", "size_m"),
    ("size_m = [10.0, 10.0]", "size_m = [10.0, inf]", "size_m"),
    ("xyz_m = [1.0, 1.0, 1.8]", "xyz_m = [1.0, 1.0]", "xyz_m"),
    ("xyz_m = [1.0, 1.0, 1.8]", 'xyz_m = ["a", 1.0, 1.8]', "xyz_m"),
    ("yaw_rad = 0.0\n\n[defaults.poi]", "yaw_rad = nan\n\n[defaults.poi]", "yaw_rad"),
    ("k_inc = 1.0", "k_inc = -inf", "k_inc"),
    ("k_inc = 1.0", 'k_inc = "hot"', "k_inc"),
    ("k_inc = 1.0", "k_incc = 1.0", "k_incc"),
    ('name = "P1"\nxy_m = [2.0, 2.0]', 'name = "P1"\nxy_m = [2.0]', "xy_m"),
    ('name = "P1"\nxy_m = [2.0, 2.0]', 'name = "P1"\nxy_m = "here"', "xy_m"),
    ("xi0 = 0.3", "xi0 = nan", "xi0"),
    ("xi0 = 0.3", "xi_0 = 0.3", "xi_0"),
    ('name = "nmpc"', 'name = "nmcp"', "nmcp"),
    ('name = "nmpc"', "name = 5", "name"),
    (
        '[controller]\nname = "nmpc"',
        '[controller]\nname = "nmpc"\n[controller.nmpc]\ncost_to_goo = "none"',
        "cost_to_goo",
    ),
    ('[controller]\nname = "nmpc"', '[controller]\nname = "nmpc"\n[controller.nmpc]\nmax_iter = "many"', "max_iter"),
    ('[controller]\nname = "nmpc"', '[controller]\nname = "nmpc"\n[controller.nmpc]\nray_yaw = "frozn"', "ray_yaw"),
    ('[controller]\nname = "nmpc"', '[controller]\nname = "hover"\n[controller.hover]\ntolerance = 0.1', "tolerance"),
    ("[map]", "[params.heat]\nrate_factr = 0.1\n\n[map]", "rate_factr"),
    ("[map]", '[params.heat]\nrate_factor = "fast"\n\n[map]', "rate_factor"),
    ("[map]", "[params.drone]\nmass_kg = -1.0\n\n[map]", "mass_kg"),
    ("[map]", "[params.sim]\ncontrol_period_s = 0.0\n\n[map]", "control_period_s"),
    ("[map]", "[disturbances.wind]\nmean_ms = [1.0, 0.0, 0.0]\n\n[map]", "mean_ms"),
    ("[map]", '[disturbances.wind]\nmean_m_s = "strong"\n\n[map]', "mean_m_s"),
    ("[map]", "[disturbances.wnd]\nmean_m_s = [1.0, 0.0, 0.0]\n\n[map]", "wnd"),
    ("[map]", "[map", "syntax"),
    ("[[pois]]", "[[pois]\n", "syntax"),
    ('urdf = "', 'urdf = "missing_', "missing_"),
    ("position_m = [5.0, 5.0, 0.0]", "position_m = [5.0, nan, 0.0]", "position_m"),
    ("[map]", "[mapp]\nsize_m = [1.0, 1.0]\n[map]", "mapp"),
    ("duration_s = 60.0", "duration_s = 1979-05-27", "duration_s"),  # a TOML date
    ("duration_s = 60.0", "duration_s = {s = 60.0}", "duration_s"),  # an inline table
    ("duration_s = 60.0", "duration_s = true", "duration_s"),
    ("xi0 = 0.3", "xi0 = 07:32:00", "xi0"),  # a TOML time
    ('name = "P2"', 'name = "P1"', "P1"),  # two POIs named alike
    ('name = "P1"', "name = 1", "name"),
    ('[controller]\nname = "nmpc"', '[controller]\nname = "nmpc"\nnmpc = 3', "nmpc"),
    ('[controller]\nname = "nmpc"', '[controller]\nname = "nmpc"\n[controller.nmpc]\nsoft_iota = "X"', "soft_iota"),
    ('[controller]\nname = "nmpc"', '[controller]\nname = "nmpc"\n[controller.nmpc]\nqp_heats = -1', "qp_heats"),
    ('[controller]\nname = "nmpc"', '[controller]\nname = "tsp"\n[controller.tsp]\nentry = "nearst"', "entry"),
    (
        '[controller]\nname = "nmpc"',
        '[controller]\nname = "greedy"\n[controller.greedy]\nhysteresis = -1.0',
        "hysteresis",
    ),
    (
        '[controller]\nname = "nmpc"',
        '[controller]\nname = "linear_mpc"\n[controller.linear_mpc]\nsolver = "GUROBY"',
        "solver",
    ),
    (
        '[controller]\nname = "nmpc"',
        '[controller]\nname = "linear_mpc"\n[controller.linear_mpc]\nwaypoints_m = [1, 2]',
        "waypoints_m",
    ),
    (
        '[controller]\nname = "nmpc"',
        '[controller]\nname = "nmpc"\n[controller.safe-nmpc.safety]\nd_safe_mm = 0.5',
        "d_safe_mm",
    ),
    (
        '[controller]\nname = "nmpc"',
        '[controller]\nname = "nmpc"\n[controller.comp-safe-nmpc.compensation]\nlatency_steps = "sometimes"',
        "latency_steps",
    ),
    (
        '[controller]\nname = "nmpc"',
        '[controller]\nname = "nmpc"\n[controller.comp-safe-nmpc.compensation.kalman]\ngian = 1.0',
        "gian",
    ),
    ("[[pois]]", "pois = 5\n[[poiz]]", "poi"),
    ('urdf = "', 'urdf = 5\nx = "', "urdf"),
]


def f_run_toml(rng, ctx):
    old, new, needle = rng.choice(TOML_MUTATIONS)

    def edit(text: str) -> str:
        assert old in text, old
        return text.replace(old, new, 1)

    # a [controller.X] table is read when X flies: fly the controller the mutation names
    flown = re.search(r"\[controller\.([\w-]+)[].]", new)
    argv = ["run", ctx.scenario(edit), *RUN, *_out(ctx)]
    if flown:
        argv[3] = flown.group(1)
    return Case(argv, needle)


def bad_set(rng: random.Random) -> tuple[str, str]:
    """A bad --set item and what its error must name."""
    key = rng.choice(list(SET_KEYS))
    ctrl = rng.choice(["nmpc", "safe-nmpc", "comp-safe-nmpc"])
    choices = [
        (f"{typo(rng, key)}={SET_KEYS[key]}", None),  # an unknown key near a real one
        (key, key),  # no '='
        (f"={SET_KEYS[key]}", "--set"),  # no key
        (f"{key}=[1, 2, 3]", key),  # wrong type
        (f"{key}=nan", key),
        (f"{key}=1e999", key),
        (f"{key}={junk(rng)}", key),
        (f"{key.partition('.')[0]}={SET_KEYS[key]}", key.partition(".")[0]),  # a section, no field
        (f"{key}.extra={SET_KEYS[key]}", key),  # too deep
        (f"controller.{ctrl}.{typo(rng, rng.choice(NMPC_FIELDS))}=1", None),
        (f'controller.{ctrl}.max_iter="many"', "max_iter"),
        (f"controller.{ctrl}.qp_tol=-1", "qp_tol"),
        (f"controller.{ctrl}.ray_yaw={typo(rng, 'frozen')}", "ray_yaw"),
        (f"controller.safe-nmpc.safety.{typo(rng, rng.choice(SAFETY_FIELDS))}=1", None),
        ("controller.safe-nmpc.safety.handback_fraction=2", "handback_fraction"),
        (f"disturbances.wind.{typo(rng, 'mean_m_s')}=[1, 0, 0]", None),
        ('disturbances.wind.mean_m_s="x"', "mean_m_s"),
        (f"disturbances.{typo(rng, 'wind')}.mean_m_s=[1, 0, 0]", None),
    ]
    item, needle = rng.choice(choices)
    if needle is None:  # the unknown word itself
        needle = next(p for p in re.split(r"[.=]", item) if p and not _known_word(p))
    return item, needle


def _known_word(word: str) -> bool:
    known = {"controller", "safety", "disturbances", "wind", "nmpc", "safe-nmpc", "comp-safe-nmpc", "compensation"}
    known |= {p for k in SET_KEYS for p in k.split(".")}
    return word in known or word.startswith(("[", "0", "1", '"')) or word.lstrip("-").replace(".", "").isdigit()


def f_run_set(rng, ctx):
    item, needle = bad_set(rng)
    base = ["run", "wall", "--controller", rng.choice(["hover", "nmpc"]), "--duration", "1", "--quiet"]
    if "controller." in item:
        base[3] = item.split(".")[1] if "safety" not in item else "safe-nmpc"
    return Case([*base, "--no-figures", "--set", item, *_out(ctx)], needle)


def f_run_number(rng, ctx):
    flag = rng.choice(["--duration", "--seed"])
    value = bad_number(rng, positive=flag == "--duration")
    if flag == "--seed":
        value = rng.choice([value, "-1", "1.5", "4294967296", "1e12"])
    if value == "1e-999" and flag == "--seed":
        value = "-7"
    args = ["run", "wall", "--controller", "hover", "--no-figures", "--quiet", *_out(ctx)]
    args += ["--duration", "1"] if flag == "--seed" else []
    return Case([*args, f"{flag}={value}"], flag)


def f_run_controller(rng, ctx):
    name = rng.choice(CONTROLLERS)
    bad = rng.choice(
        [
            typo(rng, name),
            "safe-" + typo(rng, name),
            "comp-" + typo(rng, name),
            "safe-",
            "comp-",
            "safe-safe-" + name,
            f"{junk(rng)}:Thing",
            f"{ctx.root / 'absent.py'}:Cls",
            "mod:1bad",
            ":Cls",
        ]
    )
    needle = bad.rpartition(":")[0].rpartition("/")[2] if ":" in bad and bad.rpartition(":")[0] else bad
    return Case(["run", "wall", "--controller", bad, "--duration", "1", "--no-figures", "--quiet", *_out(ctx)], needle)


def f_run_solver(rng, ctx):
    if rng.random() < 0.5:
        bad = typo(rng, rng.choice(["ipopt", "rti-hpipm", "rti-osqp"]))
        return Case(["run", "wall", "--controller", "nmpc", "--solver", bad, "--duration", "1", *_out(ctx)], bad)
    ctrl = rng.choice(["hover", "tsp", "baseline"])
    return Case(["run", "wall", "--controller", ctrl, "--solver", "ipopt", "--duration", "1", *_out(ctx)], "--solver")


def f_run_out(rng, ctx):
    if rng.random() < 0.5:
        return Case(["run", "wall", *RUN, "--out", ctx.unwritable()], UNWRITABLE)
    record = rng.choice([str(ctx.plain / "a.gif"), str(ctx.root / "a.avi"), str(ctx.root / "noext")])
    return Case(["run", "wall", *RUN, *_out(ctx), "--record", record], "--record")


def f_figures(rng, ctx):
    kind = rng.choice(["missing", "empty-folder", "file", "under-file", "binary-log"])
    path = ctx.root / "runfolder"
    if kind == "empty-folder":
        path.mkdir()
    elif kind == "file":
        path = ctx.plain
    elif kind == "under-file":
        path = ctx.plain / "run"
    elif kind == "binary-log":
        path.mkdir()
        (path / "trajectory.npz").write_bytes(bytes(rng.randrange(256) for _ in range(300)))
        (path / "meta.json").write_text("{not json")
    return Case(["figures", str(path)], path.name)


def f_reproduce(rng, ctx):
    how = rng.choice(["duration", "seed", "set", "controller", "out"])
    base = ["reproduce", "--quiet", "--duration", "1", "--controller", "hover", *_out(ctx)]
    if how == "duration":
        return Case([*base, "--duration", bad_number(rng)], "--duration")
    if how == "seed":
        return Case([*base, "--seed", rng.choice(["-1", "x", "2.5"])], "--seed")
    if how == "set":
        item, needle = bad_set(rng)
        if "controller." in item or "disturbances." in item:
            item, needle = f"{typo(rng, 'heat.rate_factor')}=0.1", None
            needle = item.partition("=")[0]
        return Case([*base, "--set", item], needle)
    if how == "controller":
        bad = typo(rng, rng.choice(CONTROLLERS))
        return Case([*base, "--controller", bad], bad)
    return Case([*base, "--out", ctx.unwritable()], UNWRITABLE)


def bad_controller_list(rng: random.Random) -> tuple[str, str]:
    good = rng.sample(["tsp", "hover", "greedy", "baseline"], 2)
    bad = typo(rng, rng.choice(CONTROLLERS))
    return rng.choice(
        [
            (",".join([*good, bad]), bad),
            ("", "controllers"),
            (",", "controllers"),
            (f"{good[0]},,{good[1]}", "controllers"),
        ]
    )


def f_compare(rng, ctx):
    how = rng.choice(["scenario", "controllers", "layouts", "jobs", "scheduler", "out", "set", "number"])
    base = ["compare", "wall", "--controllers", "hover", "--duration", "1", "--quiet", *_out(ctx)]
    if how == "scenario":
        bad = typo(rng, rng.choice(SCENARIOS))
        return Case([*base[:1], "wall", bad, *base[2:]], bad)
    if how == "controllers":
        value, needle = bad_controller_list(rng)
        return Case([*base, "--controllers", value], needle)
    if how == "layouts":
        return Case([*base, "--random-layouts", rng.choice(["-1", "1.5", "x", "100001"])], "--random-layouts")
    if how == "jobs":
        return Case([*base, "--jobs", rng.choice(["0", "-2", "1.5", "many", "100000"])], "--jobs")
    if how == "scheduler":
        if rng.random() < 0.5:  # conflicting: both a local cluster and a scheduler
            return Case([*base, "--jobs", "2", "--scheduler", "tcp://127.0.0.1:1"], "--scheduler")
        bad = rng.choice(["notaurl", "tcp://", "http://x:y"])
        return Case([*base, "--scheduler", bad], "--scheduler")
    if how == "out":
        return Case([*base, "--out", ctx.unwritable()], UNWRITABLE)
    if how == "set":
        item, needle = bad_set(rng)
        return Case([*base, "--set", item], needle)
    flag = rng.choice(["--duration", "--visit-radius", "--seed"])
    return Case([*base, flag, bad_number(rng) if flag != "--seed" else "-3"], flag)


def f_sweep(rng, ctx):
    base = ["sweep", "wall", "--controller", "hover", "--duration", "1", "--quiet", *_out(ctx)]
    how = rng.choice(["grid", "random", "samples", "metric", "jobs", "out", "set"])
    if how == "grid":
        key = rng.choice(list(SET_KEYS))
        value, needle = rng.choice(
            [
                (f"{typo(rng, key)}=1,2", None),
                (key, key),
                (f"{key}=", key),
                (f"{key}=a,b", key),
                (f"{key}=nan,1", key),
                (f"layout={junk(rng)}", "layout"),
                (f"controller=hover,{typo(rng, 'tsp')}", None),  # (--controller dropped below)
            ]
        )
        if needle is None:
            needle = value.partition("=")[0] if "controller" not in value else value.rpartition(",")[2]
        if value.startswith("controller="):  # a controller axis goes without --controller
            base = [a for i, a in enumerate(base) if a != "--controller" and base[i - 1] != "--controller"]
        return Case([*base, "--grid", value], needle)
    if how == "random":
        key = rng.choice(["heat.rate_factor", "drone.mass_kg"])
        value, needle = rng.choice(
            [(f"{key}=2:1", key), (f"{key}=a:b", key), (f"{key}=1", key), (f"{key}=nan:1", key), (f"{key}=0:inf", key)]
        )
        return Case([*base, "--random", value, "--samples", "2"], needle)
    if how == "samples":
        if rng.random() < 0.5:
            return Case([*base, "--random", "heat.rate_factor=0.01:0.02"], "--samples")
        return Case([*base, "--grid", "heat.rate_factor=0.01", "--samples", "3"], "--samples")
    if how == "metric":
        bad = rng.choice([typo(rng, "contacts"), junk(rng), "j"])
        return Case([*base, "--grid", "heat.rate_factor=0.01", "--metric", bad], bad)
    if how == "jobs":
        return Case([*base, "--grid", "heat.rate_factor=0.01", "--jobs", rng.choice(["0", "x", "-1"])], "--jobs")
    if how == "out":
        return Case([*base, "--grid", "heat.rate_factor=0.01", "--out", ctx.unwritable()], UNWRITABLE)
    item, needle = bad_set(rng)
    return Case([*base, "--grid", "heat.rate_factor=0.01", "--set", item], needle)


def f_lessons(rng, ctx):
    if rng.random() < 0.5:
        return Case(["lessons", "export", ctx.unwritable()], UNWRITABLE)
    path, needle = ctx.bad_path(suffix="")
    return Case(["lessons", "export", str(ctx.root / "dest"), "--from", path], needle)


def f_grade(rng, ctx):
    how = rng.choice(["path", "lesson", "exercise", "number", "id-from", "out"])
    sub = ctx.root / "03_linear_mpc.py"
    sub.write_text("x = 1\n")
    base = ["grade", str(sub)]
    if how == "path":
        path, needle = ctx.bad_path(suffix=".py")
        return Case(["grade", path], needle)
    if how == "lesson":
        bad = rng.choice(["99", junk(rng), "03_linear_mcp"])
        return Case([*base, "--lesson", bad], bad)
    if how == "exercise":
        bad = typo(rng, "tracking_cost")
        return Case([*base, "--exercise", bad], bad)
    if how == "number":
        flag = rng.choice(["--jobs", "--time-limit", "--memory-mb", "--cpu-limit"])
        return Case([*base, flag, rng.choice(["0", "-1", "nan", "x"])], flag)
    if how == "id-from":
        return Case([*base, "--id-from", typo(rng, "folder")], "--id-from")
    flag = rng.choice(["--out", "--csv", "--gradescope"])
    return Case([*base, flag, ctx.unwritable(folder=flag == "--out")], (flag, "notes.txt"))


def f_bench(rng, ctx):
    how = rng.choice(["configs", "steps", "duration", "states", "out", "loop-scenario", "loop-controller", "peer"])
    base = ["bench", "--quick", "--no-closed-loop", "--steps", "2", "--quiet", "--out", str(ctx.root / "b.json")]
    if how == "configs":
        value, needle = rng.choice([(typo(rng, "rti-hpipm"), None), ("", "--configs"), (",", "--configs")])
        return Case([*base, "--configs", value], needle or value)
    if how == "steps":
        return Case([*base, "--steps", rng.choice(["0", "-1", "1.5", "x"])], "--steps")
    if how == "duration":
        return Case([*base, "--duration", bad_number(rng)], "--duration")
    if how == "states":
        path, needle = ctx.bad_path(suffix=".npz")
        return Case([*base, "--states", path], needle)
    if how == "out":
        return Case([*base[:-2], "--out", str(ctx.plain / "b.json")], UNWRITABLE)
    if how == "loop-scenario":
        bad = typo(rng, rng.choice(SCENARIOS))
        return Case(["bench", "--loop", "--scenario", bad, "--loop-duration", "1", "--repeats", "1"], bad)
    if how == "loop-controller":
        bad = typo(rng, rng.choice(CONTROLLERS))
        args = ["bench", "--loop", "--scenario", "wall", "--controller", bad, "--loop-duration", "1", "--repeats", "1"]
        return Case(args, bad)
    bad = typo(rng, "acados")
    return Case([*base, "--peer", bad], bad)


def f_worlds(rng, ctx):
    how = rng.choice(["kind", "number", "base", "out", "fly"])
    base = ["worlds", "generate", "--kind", "boxes", "--out", str(ctx.root / "w")]
    if how == "kind":
        bad = typo(rng, "pillars")
        return Case([*base, "--kind", bad], bad)
    if how == "number":
        flag = rng.choice(["--count", "--pois", "--max-tries", "--seed"])
        bad = rng.choice(["-1", "x", "1.5"] + (["0"] if flag != "--seed" else []))  # seed 0 is a seed
        return Case([*base, flag, bad], flag)
    if how == "base":
        bad = rng.choice([typo(rng, "conglomerate"), ctx.bad_path()[0]])
        return Case([*base, "--base", bad], Path(bad).name)
    if how == "out":
        return Case([*base[:-1], ctx.unwritable()], UNWRITABLE)
    args = ["worlds", "fly", "--out", str(ctx.root / "f"), "--kind", "boxes", "--count", "1", "--duration", "1"]
    flag, value = rng.choice(
        [("--jobs", "0"), ("--count", "-1"), ("--duration", "nan"), ("--controller", typo(rng, "tsp"))]
    )
    return Case([*args, flag, value], value if flag == "--controller" else flag)


def f_robustness(rng, ctx):
    base = ["robustness", "wall", "--controllers", "hover", "--kinds", "wind", "--duration", "1", "--quiet"]
    base += ["--out", str(ctx.root / "r")]
    how = rng.choice(["scenario", "controllers", "kinds", "levels", "jobs", "set", "out", "duration"])
    if how == "scenario":
        bad = rng.choice([typo(rng, rng.choice(SCENARIOS)), ctx.bad_path()[0]])
        return Case([base[0], bad, *base[2:]], Path(bad).name)
    if how == "controllers":
        value, needle = bad_controller_list(rng)
        return Case([*base, "--controllers", value], needle)
    if how == "kinds":
        bad = rng.choice([typo(rng, "wind"), "", ",", "wind,,noise", junk(rng)])
        return Case([*base, "--kinds", bad], bad.strip(",") or "--kinds")
    if how == "levels":
        bad = rng.choice(["x", "-1", "nan", "", ",", "1,,x", "inf", "1e999"])
        return Case([*base, "--levels", bad], ("--levels", "level"))
    if how == "jobs":
        return Case([*base, "--jobs", rng.choice(["0", "-1", "x"])], "--jobs")
    if how == "set":
        item, needle = rng.choice(
            [
                (f"hover.{typo(rng, 'tolerance_m')}=0.1", None),
                ('hover.tolerance_m="x"', "tolerance_m"),
                (f"{typo(rng, 'hover')}.tolerance_m=0.1", None),
                ("hover", "hover"),
                ("heat.rate_factor=0.1", "heat"),
            ]
        )
        if needle is None:
            needle = next(p for p in re.split(r"[.=]", item) if p not in ("hover", "tolerance_m", "0", "1"))
        return Case([*base, "--set", item], needle)
    if how == "out":
        return Case([*base[:-1], ctx.unwritable()], UNWRITABLE)
    return Case([*base, "--duration", bad_number(rng)], "--duration")


def weird(rng: random.Random) -> str:
    """A string no one types on purpose: a NUL byte, 5000 characters, unicode, blanks, a dash."""
    return rng.choice(["a\x00b", "x" * 5000, "wäll", "  ", "-", "\t", "../../..", "~nobody/x", "$HOME", "é" * 300])


def f_weird(rng, ctx):
    """A weird string as a name (scenario, controller, key, submission) or as an output path (where
    only a NUL byte or a name too long are wrong: a folder may be called '  ' or 'wäll')."""
    where = rng.choice(["name", "path"])
    w = weird(rng) if where == "name" else rng.choice(["a\x00b", "x" * 5000, "é" * 300])
    if where == "name":
        argv, needle = rng.choice(
            [
                (["run", w, *RUN, *_out(ctx)], "scenario"),
                (["run", "wall", "--controller", w, "--duration", "1", *_out(ctx)], "controller"),
                (["run", "wall", *RUN, *_out(ctx), "--set", f"{w}=1"], ("parameter", "--set")),
                (["figures", w], "run"),
                (["compare", w, "--controllers", "hover", "--duration", "1", *_out(ctx)], "scenario"),
                (["sweep", "wall", "--grid", f"{w}=1,2", "--duration", "1", *_out(ctx)], "--grid"),
                (["grade", w], "submission"),
            ]
        )
    else:
        argv, needle = rng.choice(
            [
                (["run", "wall", *RUN, "--out", w], "--out"),
                (["run", "wall", *RUN, *_out(ctx), "--record", w + ".gif"], "--record"),
                (["worlds", "generate", "--kind", "boxes", "--out", w], "--out"),
                (["sweep", "wall", "--grid", "heat.rate_factor=0.01", "--duration", "1", "--out", w], "--out"),
            ]
        )
    needles = (needle,) if isinstance(needle, str) else needle
    return Case(argv, (*needles, w.strip()[:20] or needles[0], "folder", "file", "name", "NUL byte"))


def f_set_values(rng, ctx):
    """--set values of TOML's odd kinds: dates, times, inline tables, booleans, nested arrays."""
    key = rng.choice([*SET_KEYS, "controller.hover.tolerance_m", "controller.tsp.entry"])
    value = rng.choice(["1979-05-27", "07:32:00", "{a = 1}", "true", "[[1, 2], [3]]", '"unterminated', "[1,", "0.1.2"])
    flown = key.split(".")[1] if key.startswith("controller.") else "hover"
    args = ["run", "wall", "--controller", flown, "--duration", "1", "--no-figures", "--quiet", *_out(ctx)]
    return Case([*args, "--set", f"{key}={value}"], key.rpartition(".")[2])


def f_figures_meta(rng, ctx):
    """A run folder whose meta.json is JSON of the wrong shape."""
    folder = ctx.root / "run"
    folder.mkdir()
    (folder / "trajectory.npz").write_bytes(b"PK\x05\x06" + b"\x00" * 18)  # an empty zip
    (folder / "meta.json").write_text(rng.choice(["[]", "1", '{"scenario": 3}', '{"version": null}', "null"]))
    return Case(["figures", str(folder)], ("meta.json", "trajectory.npz"))


def f_sweep_conflicts(rng, ctx):
    base = ["sweep", "wall", "--controller", "hover", "--duration", "1", "--quiet", *_out(ctx)]
    argv, needle = rng.choice(
        [
            ([*base, "--grid", "heat.rate_factor=0.01", "--grid", "heat.rate_factor=0.02"], "heat.rate_factor"),
            (
                [*base, "--grid", "heat.rate_factor=0.01", "--random", "heat.rate_factor=0.01:0.02", "--samples", "2"],
                "heat.rate_factor",
            ),
            ([*base, "--grid", "controller=", "--grid", "heat.rate_factor=0.01"], "controller"),
            ([*base, "--grid", "layout=-1"], "layout"),
            ([*base, "--jobs", "2", "--scheduler", "tcp://127.0.0.1:1", "--grid", "heat.rate_factor=0.01"], "--jobs"),
            ([*base], "--grid"),
            ([*base, "--set", "heat.rate_factor=0.05", "--grid", "heat.rate_factor=0.01,0.02"], "heat.rate_factor"),
            ([*base, "--grid", "controller=tsp,greedy"], "--controller"),
            ([*base, "--grid", "heat.rate_factor=0.01", "--set", "mpc.steps=10", "--set", "mpc.steps=12"], "mpc.steps"),
        ]
    )
    return Case(argv, needle)


def f_conflicts(rng, ctx):
    """Flags that contradict each other, or one that means nothing without another."""
    out = _out(ctx)
    argv, needle = rng.choice(
        [
            (["compare", "wall", "--controllers", "hover", "--duration", "1", "--force", *out], "--force"),
            (
                [
                    "compare",
                    "wall",
                    "--controllers",
                    "hover",
                    "--duration",
                    "1",
                    "--jobs",
                    "2",
                    "--scheduler",
                    "tcp://h:1",
                    *out,
                ],
                "--jobs",
            ),
            (
                ["run", "wall", *RUN, *out, "--set", "heat.rate_factor=0.1", "--set", "heat.rate_factor=0.2"],
                "heat.rate_factor",
            ),
            (["run", "wall", "--controller", "tsp", "--solver", "ipopt", "--duration", "1", *out], "--solver"),
            (["bench", "--peer", "acados", "--scaling", "--out", str(ctx.root / "b.json")], "--peer"),
            (["reproduce", "--set", "mpc.steps=10", "--set", "mpc.steps=11", *out], "mpc.steps"),
        ]
    )
    return Case(argv, needle)


def f_list(rng, ctx):
    bad = rng.choice(["--all", typo(rng, "--quiet"), "extra", "-x"])
    return Case(["list", bad], bad)


def f_top(rng, ctx):
    if rng.random() < 0.2:
        return Case(rng.choice([[], ["--debug"]]), "command")  # no sub-command at all
    bad = typo(rng, rng.choice(["run", "list", "compare", "sweep", "figures", "reproduce", "bench", "robustness"]))
    return Case([bad], bad)


FAMILIES: dict[str, Callable[[random.Random, Ctx], Case]] = {
    name[2:]: f for name, f in globals().items() if name.startswith("f_") and callable(f)
}
CASES_PER_SEED = len(FAMILIES) + 6


def draw(seed: int, index: int, root: Path) -> tuple[str, Case]:
    """Case `index` of `seed`: the families in a seeded order, each at least once per seed."""
    order = sorted(FAMILIES)
    random.Random(seed).shuffle(order)
    rng = random.Random(f"{seed}-{index}")
    family = order[index] if index < len(order) else rng.choice(order)
    return family, FAMILIES[family](rng, Ctx(root, rng))


# --- the check --------------------------------------------------------------------------------
class CaseTimeout(BaseException):
    """A case ran past CASE_TIMEOUT_S: its bad input was not refused at validation."""


def _tree(root: Path) -> set[str]:
    return {str(p.relative_to(root)) for p in root.rglob("*")} if root.exists() else set()


def _checkout_state() -> dict[str, float]:
    """The modification times of what a stray write would touch in the checkout."""
    out = {}
    for sub in ("runs", "worlds", "lessons"):
        folder = REPO / sub
        out[sub] = folder.stat().st_mtime if folder.exists() else -1.0
    out["."] = REPO.stat().st_mtime
    return out


class CaseFlew(BaseException):
    """A case reached sandbox.loop.run: its bad input was not refused before the flight."""


def no_flight(*args, **kwargs):
    raise CaseFlew("the command started a flight: the bad input was not refused before it")


def check_case(case: Case, root: Path, capsys) -> None:
    before, checkout = _tree(root), _checkout_state()

    def alarm(signum, frame):
        raise CaseTimeout(f"still running after {CASE_TIMEOUT_S} s: {case.argv}")

    previous = signal.signal(signal.SIGALRM, alarm)
    signal.alarm(CASE_TIMEOUT_S)
    try:
        status = main(case.argv)
    finally:
        signal.alarm(0)
        signal.signal(signal.SIGALRM, previous)
    captured = capsys.readouterr()
    lines = [line for line in captured.err.splitlines() if line.strip()]
    errors = [line for line in lines if line.startswith("recon: error: ")]
    assert "Traceback" not in captured.err, captured.err
    assert status == EXIT_USER_ERROR, f"exit {status} for {case.argv}:\n{captured.err}"
    assert len(errors) == 1, f"{case.argv}:\n{captured.err}"
    others = [line for line in lines if line not in errors and not line.startswith("recon: warning: ")]
    assert not others, f"{case.argv}: more than the error line on stderr:\n{captured.err}"
    needles = (case.needle,) if isinstance(case.needle, str) else case.needle
    assert any(n.lower() in errors[0].lower() for n in needles), f"{needles} not named in: {errors[0]}"
    assert _tree(root) == before, f"{case.argv} wrote {sorted(_tree(root) - before)}"
    assert _checkout_state() == checkout, f"{case.argv} wrote into the checkout"


@pytest.mark.parametrize("seed", FUZZ_SEEDS)
@pytest.mark.parametrize("index", range(CASES_PER_SEED))
def test_a_bad_input_is_refused_in_one_line(seed, index, tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    monkeypatch.delenv("RECON_DEBUG", raising=False)
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.setattr("sandbox.loop.run", no_flight)  # every check happens before the flight
    _, case = draw(seed, index, tmp_path)
    check_case(case, tmp_path, capsys)


def test_every_command_has_a_family(tmp_path):
    """A new sub-command without bad inputs drawn for it fails here."""
    from sandbox.cli import build_parser

    sub = next(a for a in build_parser()._actions if a.dest == "command")
    covered = set()
    for seed in range(6):
        for i in range(CASES_PER_SEED):
            (tmp_path / f"{seed}-{i}").mkdir()
            covered.update(draw(seed, i, tmp_path / f"{seed}-{i}")[1].argv[:1])
    assert set(sub.choices) <= covered, sorted(set(sub.choices) - covered)


def test_the_draw_is_seeded(tmp_path):
    """The same seed and index draw the same case (a failure's test id replays it)."""
    for index in range(CASES_PER_SEED):
        roots = [tmp_path / f"a{index}", tmp_path / f"b{index}"]
        for root in roots:
            root.mkdir()
        (fa, a), (fb, b) = (draw(3, index, root) for root in roots)
        assert fa == fb and [x.replace(str(roots[1]), str(roots[0])) for x in b.argv] == a.argv


# --- the settings tables, through the registry -------------------------------------------------
def _settings_schema() -> dict[str, dict[str, object]]:
    """{controller name: {key: annotation}}: the keys a scenario's [controller.NAME] table may
    hold, from the constructors' signatures and the settings classes, as the registry checks them."""
    import typing

    from sandbox.control.baselines import Greedy, GreedyArrival, TSPTour
    from sandbox.control.compensation import CompensationSettings
    from sandbox.control.linear_mpc import LinearMPC, LinearMPCSettings
    from sandbox.control.lqr import HoldPosition, WaypointTracker
    from sandbox.control.nmpc import NMPCSettings
    from sandbox.control.safety import SafetySettings
    from sandbox.control.scp_mpc import SCPSettings
    from sandbox.options import keyword_parameters

    def of(cls) -> dict[str, object]:
        if dataclasses.is_dataclass(cls):
            hints = typing.get_type_hints(cls)
            return {f.name: hints[f.name] for f in dataclasses.fields(cls) if f.init}
        params, _ = keyword_parameters(cls)
        hints = {}
        for klass in reversed(cls.__mro__[:-1]):
            if "__init__" in vars(klass):
                hints.update(typing.get_type_hints(klass.__init__))
        return {name: hints.get(name) for name in params}

    schema = {
        "nmpc": of(NMPCSettings),
        "linear_mpc": {**of(LinearMPCSettings), **{k: v for k, v in of(LinearMPC).items() if k == "tolerance_m"}},
        "scp_mpc": of(SCPSettings),
        "baseline": of(WaypointTracker),
        "hover": of(HoldPosition),
        "tsp": of(TSPTour),
        "greedy": of(Greedy),
        "greedy-arrival": of(GreedyArrival),
    }
    schema["safe-tsp"] = {**schema["tsp"], **{f"safety.{k}": v for k, v in of(SafetySettings).items()}}
    schema["comp-hover"] = {**schema["hover"], **{f"compensation.{k}": v for k, v in of(CompensationSettings).items()}}
    return schema


def _wrong_value(annotation: object):
    """A value of the wrong type for `annotation` (None: cannot tell, skip the key)."""
    import typing

    if annotation is None:
        return None
    parts = set(typing.get_args(annotation)) | {annotation}
    origin = typing.get_origin(annotation)
    if parts & {float, int} and bool not in parts:
        return "1.0"  # a quoted number
    if bool in parts:
        return "yes"
    if origin is typing.Literal or str in parts:
        return 12345
    if origin is tuple or tuple in parts or any(typing.get_origin(p) is tuple for p in parts):
        return "x"
    if any(isinstance(p, type) and dataclasses.is_dataclass(p) for p in parts):
        return 7  # not a table
    return None


@pytest.mark.parametrize("seed", FUZZ_SEEDS)
def test_a_bad_settings_table_is_refused_naming_its_key(seed):
    """make_controller(name, table) with one key misspelt, of the wrong type, or a table given as a
    number: ValueError naming the key, for every registered controller (and safe-/comp- layers)."""
    from sandbox.control.registry import make_controller

    schema = _settings_schema()
    rng = random.Random(seed)
    checked = 0
    for name, keys in sorted(schema.items()):
        for _ in range(4):
            key = rng.choice(sorted(keys))
            *parents, leaf = key.split(".")
            how = rng.choice(["typo", "type", "type"])
            value = _wrong_value(keys[key])
            if how == "typo" or value is None:
                siblings = {k.rpartition(".")[2] for k in keys if k.rpartition(".")[0] == ".".join(parents)}
                leaf, value = typo(rng, leaf), 1
                while leaf in siblings:  # a near miss that is another real key (qf_xi -> q_xi)
                    leaf = typo(rng, leaf)
            table: dict = {}
            inner = table
            for part in parents:
                inner = inner.setdefault(part, {})
            inner[leaf] = value
            with pytest.raises(ValueError, match=re.escape(leaf)) as err:
                make_controller(name, table)
            assert "\n" not in str(err.value), f"{name} {table}: {err.value}"
            checked += 1
        for nested in ("safety", "compensation"):
            if any(k.startswith(nested + ".") for k in keys):
                with pytest.raises(ValueError, match=nested):
                    make_controller(name, {nested: rng.choice([3, "x", 1.5])})
    assert checked == 4 * len(schema)
