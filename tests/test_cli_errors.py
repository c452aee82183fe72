"""Every user error is one line on stderr and exit status 2, never a traceback (issue 11).

One table: each bad input with the specific message it must get. Inputs that need files (a
scenario TOML, a broken run folder) are built in a temporary folder by a named recipe; none of
them flies (every check happens before the flight), so the table runs in seconds.
"""

from __future__ import annotations

import json
import re
import shutil
import zipfile
from pathlib import Path

import numpy as np
import pytest

from sandbox.cli import main
from sandbox.cli.common import EXIT_USER_ERROR
from sandbox.scenario import WORLDS_DIR

CONTROLLER_PY = """
import numpy as np
from sandbox.control.base import ControllerInfo

class Hover:
    name = "my-hover"
    def __init__(self):
        self.info = ControllerInfo()
    def reset(self, scenario):
        self.mg = scenario.params.drone.hover_thrust_n
    def act(self, obs):
        return np.array([self.mg, 0.0, 0.0, 0.0])

class NoAct:
    def reset(self, scenario):
        pass
"""


def _scenario(tmp: Path, name: str, edit) -> str:
    """obstacle.toml with absolute URDF paths, edited by edit(text) -> text, written to tmp/name."""
    text = (WORLDS_DIR / "obstacle.toml").read_text()
    text = text.replace('"box.urdf"', f'"{WORLDS_DIR / "box.urdf"}"')
    text = text.replace('"floor_10x10.urdf"', f'"{WORLDS_DIR / "floor_10x10.urdf"}"')
    path = tmp / name
    path.write_text(edit(text))
    return str(path)


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory) -> Path:
    """A real, short run folder (baseline on wall, 1 s) to break in different ways."""
    out = tmp_path_factory.mktemp("good") / "run"
    assert (
        main(
            ["run", "wall", "--controller", "baseline", "--duration", "1", "--no-figures", "--quiet", "--out", str(out)]
        )
        == 0
    )
    return out


def _broken(run_dir: Path, tmp: Path, how: str) -> str:
    out = tmp / f"broken_{how}"
    shutil.copytree(run_dir, out)
    npz, meta = out / "trajectory.npz", out / "meta.json"
    if how == "truncated":
        data = npz.read_bytes()
        npz.write_bytes(data[: len(data) // 2])
    elif how == "random":
        npz.write_bytes(np.random.default_rng(0).bytes(4096))
    elif how == "empty_meta":
        meta.write_text("")
    elif how == "no_cost":
        with np.load(npz) as z:
            arrays = {k: z[k] for k in z.files if k != "cost"}
        np.savez(npz, **arrays)
    elif how == "poi_count":
        m = json.loads(meta.read_text())
        m["scenario"]["pois"] = m["scenario"]["pois"][:3]
        meta.write_text(json.dumps(m))
    elif how == "not_zip_member":
        with zipfile.ZipFile(npz, "w") as zf:
            zf.writestr("t_s.npy", b"not an array")
    return str(out)


# (id, argv with {tmp} / {scenario:NAME:old=>new} / {broken:HOW} / {ctrl} placeholders, message regex)
CASES = [
    ("duration-nan", ["run", "wall", "--duration", "nan"], r"--duration needs a positive finite number, got 'nan'"),
    ("duration-inf", ["run", "wall", "--duration", "inf"], r"--duration needs a positive finite number, got 'inf'"),
    ("duration-zero", ["run", "wall", "--duration", "0"], r"--duration must be positive, got 0"),
    ("duration-negative", ["run", "wall", "--duration", "-3"], r"--duration must be positive, got -3"),
    ("duration-word", ["run", "wall", "--duration", "long"], r"--duration needs a positive finite number, got 'long'"),
    (
        "duration-below-period",
        ["run", "wall", "--duration", "0.01"],
        r"--duration must be at least one control period \(0\.05 s, sim\.control_period_s\), got 0\.01",
    ),
    ("seed-negative", ["run", "wall", "--seed", "-1"], r"--seed must be in \[0, 4294967295\], got -1"),
    ("seed-fraction", ["run", "wall", "--seed", "1.5"], r"--seed needs a whole number in \[0, 4294967295\], got '1.5'"),
    ("seed-huge", ["run", "wall", "--seed", "1e12"], r"--seed must be in \[0, 4294967295\], got 1e12"),
    (
        "set-steps-fraction",
        ["run", "wall", "--set", "mpc.steps=2.5"],
        r"parameter 'mpc\.steps' needs a whole number like 30, got 2\.5",
    ),
    (
        "set-mass-nan",
        ["run", "wall", "--set", "drone.mass_kg=nan"],
        r"parameter 'drone\.mass_kg' must be finite, got nan",
    ),
    (
        "set-mass-inf",
        ["run", "wall", "--set", "drone.mass_kg=inf"],
        r"parameter 'drone\.mass_kg' must be finite, got inf",
    ),
    (
        "set-word-keeps-quotes",
        ["run", "wall", "--set", "heat.rate_factor=abc"],
        r"parameter 'heat\.rate_factor' needs a value like 0\.02, got 'abc'$",
    ),
    ("set-negative-rate", ["run", "wall", "--set", "heat.rate_factor=-1"], r"heat\.rate_factor must be positive"),
    ("set-unknown-key", ["run", "wall", "--set", "heat.rate_facto=0.1"], r"unknown parameter 'heat\.rate_facto'"),
    ("set-no-equals", ["run", "wall", "--set", "mpc.steps"], r"--set needs section\.key=value, got 'mpc\.steps'"),
    ("set-bounds-order", ["run", "wall", "--set", "bounds.z_m=[3, 1]"], r"bounds\.z_m needs lower < upper"),
    ("set-bounds-nan", ["run", "wall", "--set", "bounds.z_m=[1, nan]"], r"parameter 'bounds\.z_m' must be finite"),
    ("set-steps-zero", ["run", "wall", "--set", "mpc.steps=0"], r"mpc\.steps at least 1"),
    (
        "toml-nan-param",
        ["run", "{scenario:nan.toml:[controller]\n=>[params.heat]\nrate_factor = nan\n\n[controller]\n}"],
        r"params\.heat\.rate_factor: parameter 'heat\.rate_factor' must be finite, got nan",
    ),
    (
        "toml-nan-duration",
        ["run", "{scenario:dur.toml:duration_s = 120.0=>duration_s = nan}"],
        r"duration_s: must be a finite number, got nan",
    ),
    (
        "toml-inf-poi",
        ["run", "{scenario:poi.toml:k_inc = 1.0=>k_inc = inf}"],
        r"k_inc: must be a finite number, got inf",
    ),
    ("toml-syntax", ["run", "{scenario:syntax.toml:[map]=>[map}"], r"TOML syntax error"),
    ("toml-missing-mesh", ["run", "{mesh}"], r"<visual> mesh 'missing\.obj' not found"),
    ("scenario-unknown", ["run", "nowhere"], r"unknown scenario 'nowhere'"),
    ("scenario-file-missing", ["run", "{tmp}/nope.toml"], r"nope\.toml: scenario file not found"),
    ("controller-unknown", ["run", "wall", "--controller", "magic"], r"unknown controller 'magic'; choose one of: "),
    (
        "controller-no-module",
        ["run", "wall", "--controller", "no_such_mod:Thing"],
        r"--controller 'no_such_mod:Thing': no module named 'no_such_mod'",
    ),
    ("controller-no-file", ["run", "wall", "--controller", "{tmp}/absent.py:Thing"], r"file not found: .*absent\.py"),
    (
        "controller-no-class",
        ["run", "wall", "--controller", "{ctrl}:Missing"],
        r"has no class 'Missing' \(classes there: Hover, NoAct\)",
    ),
    ("controller-no-act", ["run", "wall", "--controller", "{ctrl}:NoAct"], r"class NoAct has no act\(\)"),
    (
        "controller-bad-spec",
        ["run", "wall", "--controller", "mod:1x"],
        r"expected module:Class or path/to/file\.py:Class",
    ),
    ("solver-unknown", ["run", "wall", "--controller", "nmpc", "--solver", "fast"], r"unknown --solver 'fast'"),
    (
        "solver-not-nmpc",
        ["run", "wall", "--controller", "baseline", "--solver", "ipopt"],
        r"--solver applies to the nmpc controller only \(or safe-nmpc\), not 'baseline'",
    ),
    ("record-suffix", ["run", "wall", "--record", "{tmp}/x.avi"], r"--record needs a \.gif or \.mp4 file name"),
    (
        "record-unwritable",
        ["run", "wall", "--record", "/proc/recon/x.gif"],
        r"--record '/proc/recon/x\.gif': cannot write",
    ),
    ("record-mp4-no-ffmpeg", ["run", "wall", "--record", "{tmp}/x.mp4"], r"--record \.mp4 needs ffmpeg"),
    ("gui-no-display", ["run", "wall", "--gui"], r"--gui needs a display.*--record FILE\.gif.*xvfb-run"),
    (
        "out-holds-a-run",
        ["run", "wall", "--controller", "baseline", "--out", "{run}"],
        r"already holds a run \(trajectory\.npz, trajectory\.csv, meta\.json\); pass --force to replace it",
    ),
    (
        "out-unwritable",
        ["run", "wall", "--out", "/proc/recon_run"],
        r"cannot write to the output folder '/proc/recon_run'",
    ),
    ("figures-not-a-run", ["figures", "{tmp}"], r"is not a run folder: it needs trajectory\.npz and meta\.json"),
    ("figures-truncated", ["figures", "{broken:truncated}"], r"trajectory\.npz: not a readable \.npz log .*truncated"),
    ("figures-random-bytes", ["figures", "{broken:random}"], r"trajectory\.npz: not a readable \.npz log"),
    ("figures-bad-member", ["figures", "{broken:not_zip_member}"], r"trajectory\.npz: "),
    ("figures-empty-meta", ["figures", "{broken:empty_meta}"], r"meta\.json: not valid JSON \(the file is empty\)"),
    ("figures-no-cost", ["figures", "{broken:no_cost}"], r"trajectory\.npz: no 'cost' array\(s\)"),
    (
        "figures-poi-count",
        ["figures", "{broken:poi_count}"],
        r"'heat' has shape \(\d+, 5\), but meta\.json lists 3 POIs: the log and meta\.json are from different runs",
    ),
    ("compare-duration-nan", ["compare", "wall", "--duration", "nan"], r"--duration needs a positive finite number"),
    ("compare-seed-negative", ["compare", "wall", "--seed", "-2"], r"--seed must be in \[0, 4294967295\]"),
    (
        "compare-layouts-fraction",
        ["compare", "wall", "--random-layouts", "1.5"],
        r"--random-layouts needs a whole number",
    ),
    ("reproduce-duration-inf", ["reproduce", "--duration", "inf"], r"--duration needs a positive finite number"),
    ("bench-steps-zero", ["bench", "--steps", "0"], r"--steps must be >= 1, got 0"),
    ("unknown-flag", ["run", "wall", "--fly-fast"], r"unrecognized arguments: --fly-fast"),
    ("grade-missing-file", ["grade", "{tmp}/07_nothing.py"], r"submission not found: .*07_nothing\.py"),
    (
        "set-nmpc-unknown-field",
        ["run", "wall", "--set", 'controller.nmpc.cost_to_goo="none"'],
        (
            r"--set controller\.nmpc\.cost_to_goo: bad settings for controller 'nmpc': unknown setting 'cost_to_goo' "
            r"\(did you mean 'cost_to_go'\?\); known: preset, xy_pull, .*, cost_to_go, "
        ),
    ),
    (
        "toml-nmpc-unknown-field",
        ["run", '{scenario:ctg.toml:[controller]\n=>[controller.nmpc]\ncost_to_goo = "none"\n\n[controller]\n}'],
        r"bad settings for controller 'nmpc': unknown setting 'cost_to_goo' \(did you mean 'cost_to_go'\?\); known: ",
    ),
    (
        "toml-nmpc-wrong-type",
        ["run", '{scenario:mi.toml:[controller]\n=>[controller.nmpc]\nmax_iter = "many"\n\n[controller]\n}'],
        r"NMPCSettings\.max_iter must be an integer >= 0, got 'many'",
    ),
    (
        "set-controller-not-flown",
        ["run", "wall", "--controller", "hover", "--set", 'controller.tsp.entri="nearest"'],
        (
            r"--set controller\.tsp\.entri: bad settings for controller 'tsp': unknown setting 'entri' "
            r"\(did you mean 'entry'\?\); known: speed_m_s, accel_m_s2, inflation_m, entry, horizon_s, tolerance_m$"
        ),
    ),
    (
        "set-baseline-wrong-type",
        ["run", "wall", "--controller", "tsp", "--set", 'controller.tsp.accel_m_s2="fast"'],
        r"bad settings for controller 'tsp': setting 'accel_m_s2' must be a finite number, got 'fast'$",
    ),
    (
        "toml-controller-name",
        ["run", '{scenario:cn.toml:name = "nmpc"=>name = "nmcp"}'],
        r"unknown controller 'nmcp' \(did you mean 'nmpc'\?\); choose one of: ",
    ),
    ("toml-folder", ["run", "{tmp}"], r"is a folder; give a scenario \.toml file"),
    ("duration-dash-dash", ["run", "wall", "--duration=--"], r"--duration expected a value, got '--'"),
    ("nul-byte", ["run", "wall\x00"], r"the argument 'wall\\x00' holds a NUL byte"),
    (
        "compare-jobs-and-scheduler",
        ["compare", "wall", "--jobs", "2", "--scheduler", "tcp://127.0.0.1:1", "--out", "{tmp}/c"],
        r"--jobs 2 and --scheduler tcp://127\.0\.0\.1:1 exclude each other",
    ),
    ("set-physics-hz-huge", ["run", "wall", "--set", "sim.physics_hz=1e308"], r"sim\.physics_hz must be in \[240, "),
    ("set-mpc-steps-huge", ["run", "wall", "--set", "mpc.steps=100000000"], r"mpc\.steps must be at most \d+"),
    ("set-horizon-huge", ["run", "wall", "--set", "mpc.horizon_s=1e300"], r"mpc\.horizon_s must be at most \d+ s"),
    ("set-twice", ["run", "wall", "--set", "mpc.steps=10", "--set", "mpc.steps=12"], r"--set mpc\.steps given twice"),
    (
        "compare-empty-name",
        ["compare", "wall", "--controllers", "tsp,,hover"],
        r"--controllers 'tsp,,hover' has an empty",
    ),
    ("compare-force-alone", ["compare", "wall", "--force"], r"--force replaces the run logs --save-runs writes"),
    (
        "sweep-axis-and-set",
        ["sweep", "wall", "--grid", "mpc.steps=10,20", "--set", "mpc.steps=5", "--out", "{tmp}/c"],
        r"--grid mpc\.steps sweeps a key that --set mpc\.steps=\.\.\. fixes",
    ),
    ("bench-configs-empty", ["bench", "--configs", ""], r"--configs needs at least one name"),
    (
        "command-unknown",
        ["runn", "wall"],
        r"^recon: error: no command 'recon runn' \(did you mean 'run'\?\); the commands: list, run, figures, ",
    ),
    (
        "command-unknown-nested",
        ["worlds", "make"],
        r"no command 'recon worlds make'; the commands: generate, list-kinds, fly \(see recon worlds --help\)$",
    ),
    ("command-missing", [], r"^recon: error: recon needs a command: list, run, figures, "),
    (
        "command-missing-nested",
        ["lessons"],
        r"recon lessons needs a command: list, export \(see recon lessons --help\)$",
    ),
    (
        "choice-unknown",
        ["worlds", "generate", "--kind", "corridors", "--out", "{tmp}/c"],
        r"--kind 'corridors' is not one of: boxes, walls, corridor, .*, all \(did you mean 'corridor'\?\)",
    ),
    (
        "reproduce-bad-controller-writes-nothing",
        ["reproduce", "--controller", "tsq", "--out", "{tmp}/r"],
        r"unknown controller 'tsq'",
    ),
]


def _expand(arg: str, tmp: Path, run_dir: Path) -> str:
    if arg.startswith("{scenario:"):
        name, _, rest = arg[len("{scenario:") : -1].partition(":")
        old, _, new = rest.partition("=>")
        assert old in (WORLDS_DIR / "obstacle.toml").read_text(), old
        return _scenario(tmp, name, lambda text: text.replace(old, new, 1))
    if arg == "{mesh}":
        urdf = tmp / "box_mesh.urdf"
        urdf.write_text(
            (WORLDS_DIR / "box.urdf")
            .read_text()
            .replace("<visual>", '<visual><geometry><mesh filename="missing.obj"/></geometry></visual><visual>', 1)
        )
        return _scenario(tmp, "mesh.toml", lambda text: text.replace(f'"{WORLDS_DIR / "box.urdf"}"', f'"{urdf}"'))
    if arg.startswith("{broken:"):
        return _broken(run_dir, tmp, arg[len("{broken:") : -1])
    if "{ctrl}" in arg:
        path = tmp / "my_controllers.py"
        path.write_text(CONTROLLER_PY)
        return arg.replace("{ctrl}", str(path))
    return arg.replace("{tmp}", str(tmp)).replace("{run}", str(run_dir))


@pytest.mark.parametrize("argv, pattern", [c[1:] for c in CASES], ids=[c[0] for c in CASES])
def test_bad_input_is_one_line_and_exit_2(argv, pattern, run_dir, tmp_path, capsys, monkeypatch):
    import sandbox.plots.animate as animate

    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    monkeypatch.delenv("RECON_DEBUG", raising=False)
    monkeypatch.setattr(animate, "_ffmpeg", lambda: None)  # a machine without ffmpeg
    monkeypatch.chdir(tmp_path)
    args = [_expand(a, tmp_path, run_dir) for a in argv]
    status = main(args)
    captured = capsys.readouterr()
    lines = captured.err.strip().splitlines()
    assert status == EXIT_USER_ERROR, captured.err
    assert len(lines) == 1, captured.err
    assert lines[0].startswith("recon: error: ") and "Traceback" not in captured.err
    assert re.search(pattern, lines[0]), lines[0]
    assert not (tmp_path / "runs").exists()  # refused before anything was written
    assert not (tmp_path / "c").exists() and not (tmp_path / "r").exists()  # no --out folder left behind


def test_the_table_is_long_enough():
    assert len(CASES) >= 30 and len({c[0] for c in CASES}) == len(CASES)


def test_debug_shows_the_traceback(capsys, monkeypatch):
    monkeypatch.delenv("RECON_DEBUG", raising=False)
    assert main(["--debug", "run", "wall", "--set", "drone.mass_kg=nan"]) == 2
    err = capsys.readouterr().err
    assert "Traceback (most recent call last)" in err and err.strip().splitlines()[-1].startswith("recon: error: ")
    monkeypatch.setenv("RECON_DEBUG", "1")
    assert main(["run", "wall", "--set", "drone.mass_kg=nan"]) == 2
    assert "Traceback (most recent call last)" in capsys.readouterr().err


def test_a_library_error_reaching_main_is_one_line(monkeypatch, capsys):
    """A ValueError, OSError or KeyError raised by library code a command calls: one line that
    names the kind and how to see the traceback."""
    import sandbox.scenario as scenario

    for exc, text in (
        (ValueError("bad value"), "bad value (ValueError; --debug"),
        (OSError(28, "No space left on device", "runs/x"), "No space left on device: runs/x (OSError"),
        (KeyError("no such key"), "no such key (KeyError"),
    ):

        def boom(*_args, exc=exc):
            raise exc

        monkeypatch.setattr(scenario, "list_scenarios", boom)
        assert main(["list"]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and err[0] == f"recon: error: {text}" + err[0].partition(text)[2]


def test_help_lists_controllers_solvers_and_scenarios(capsys):
    from sandbox.cli.run import SOLVER_HELP
    from sandbox.control.nmpc import SOLVERS
    from sandbox.control.registry import CONTROLLERS

    assert main(["run", "--help"]) == 0
    text = " ".join(capsys.readouterr().out.split())
    for name in [*CONTROLLERS, *(p.stem for p in WORLDS_DIR.glob("*.toml"))]:
        assert name in text, name
    assert sorted(s.split(" ")[0] for s in SOLVER_HELP.split(", ")) == sorted(SOLVERS)
    assert "module:Class" in text and "--force" in text


def test_the_usage_line_names_the_command_once(capsys):
    """`recon --help` starts with COMMAND, not the eleven names in braces; they follow, one a line."""
    assert main(["--help"]) == 0
    out = capsys.readouterr().out
    assert out.startswith("usage: recon [-h] [--version] [--debug] COMMAND ...\n"), out.splitlines()[0]
    listed = [line.split()[0] for line in out.splitlines() if line.startswith("    ") and line.split()]
    assert {"list", "run", "figures", "compare", "sweep", "grade", "bench", "worlds"} <= set(listed)


def test_version(capsys):
    from importlib import metadata

    assert main(["--version"]) == 0
    assert capsys.readouterr().out.startswith(f"recon-sandbox {metadata.version('recon-sandbox')}")


def test_version_with_a_bad_hpipm_choice_is_one_line(monkeypatch, capsys):
    from sandbox.control import hpipm_lib

    # as in a new process: once an earlier test has loaded an HPIPM, describe() names that one
    monkeypatch.setattr(hpipm_lib, "_LOADED", None)
    monkeypatch.setenv("RECON_HPIPM", "bogus")
    assert main(["--version"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "RECON_HPIPM='bogus' is not one of auto, optimised, bundled" in err, err


def test_numeric_flags_of_every_command_are_checked():
    """Every float/int flag any command declares is refused when not finite (the Parser swaps in
    a checked type), so a new command cannot forget it."""
    import argparse

    from sandbox.cli.common import Number
    from sandbox.cli.main import build_parser

    parser = build_parser()
    seen = []

    def walk(p: argparse.ArgumentParser):
        for action in p._actions:
            if isinstance(action, argparse._SubParsersAction):
                for sub in action.choices.values():
                    walk(sub)
            elif action.type is not None and action.type not in (str,):
                seen.append((p.prog, action.dest, action.type))

    walk(parser)
    assert seen and all(isinstance(t, Number) for _, _, t in seen), [s for s in seen if not isinstance(s[2], Number)]
    assert {d for _, d, _ in seen} >= {"duration", "seed", "random_layouts", "steps"}


@pytest.mark.parametrize(
    ("number", "text", "message"),
    [
        ({}, "nan", "needs a finite number, got 'nan'"),
        ({"integer": True}, "1.5", "needs a whole number, got '1.5'"),
        ({"lo": 0, "lo_open": True}, "inf", "needs a positive finite number, got 'inf'"),
        ({"lo": 1, "hi": 9, "integer": True}, "10", "must be in [1, 9], got 10"),
    ],
)
def test_a_number_flag_names_what_it_needs(number, text, message):
    """The message of a refused number says what is wanted once (a flag without a range read
    "needs a finite number finite")."""
    import argparse

    from sandbox.cli.common import Number

    with pytest.raises(argparse.ArgumentTypeError) as err:
        Number(**number)(text)
    assert str(err.value) == message


def test_an_untested_casadi_is_a_loud_warning(monkeypatch):
    """The NMPC's default solver needs a tested CasADi; on another one the run warns and names the
    slower solver it falls back to (the controller itself falls back silently)."""
    from types import SimpleNamespace

    from sandbox.cli.run import solver_warning
    from sandbox.control import hpipm_solver

    nmpc = SimpleNamespace(settings=SimpleNamespace(solver="rti-hpipm-direct"))
    monkeypatch.setattr(hpipm_solver, "available", lambda: True)
    assert solver_warning(nmpc) is None
    monkeypatch.setattr(hpipm_solver, "available", lambda: False)
    text = solver_warning(nmpc)
    assert text.startswith("the NMPC's default solver rti-hpipm-direct is tested on CasADi 3.8.2 only")
    assert "falls back to rti-hpipm" in text and "slower" in text
    assert solver_warning(SimpleNamespace(settings=SimpleNamespace(solver="ipopt"))) is None
    assert solver_warning(SimpleNamespace()) is None  # not an NMPC


def test_library_warnings_print_as_one_line_once(monkeypatch, capsys):
    """A warning raised by the library during a command (e.g. RealTimeWarning) reads
    `recon: warning: ...` on one line, without Python's file:line prefix, and is not repeated."""
    import importlib
    import warnings

    cli_main = importlib.import_module("sandbox.cli.main")  # the module (sandbox.cli.main is also the function)

    def warns(args):
        for _ in range(3):
            warnings.warn("the solve takes 61 ms,\nmore than the 50 ms period", RuntimeWarning, stacklevel=1)
        warnings.warn("another one", UserWarning, stacklevel=1)

    monkeypatch.setattr(cli_main, "_installed_data_defaults", warns)
    assert cli_main.main(["list"]) == 0
    err = capsys.readouterr().err.splitlines()
    assert err == [
        "recon: warning: the solve takes 61 ms,; more than the 50 ms period",
        "recon: warning: another one",
    ], err


def test_a_refused_command_removes_the_folders_it_created_only(tmp_path):
    from sandbox.cli.common import CLIError, output_folder

    kept = tmp_path / "kept"
    kept.mkdir()
    with pytest.raises(CLIError), output_folder(kept / "a" / "b"):
        assert (kept / "a" / "b").is_dir()
        raise CLIError("a bad input found after the folder was made")
    assert kept.is_dir() and not (kept / "a").exists()  # what existed before stays
    with pytest.raises(CLIError), output_folder(kept / "c") as out:
        (out / "result.md").write_text("written")
        raise CLIError("refused after writing")
    assert (kept / "c" / "result.md").exists()  # a folder holding output is never removed


def test_comma_lists_and_repeated_sets():
    from sandbox.cli.common import CLIError, parse_set, split_list

    assert split_list(" tsp, hover ,tsp", "--controllers", "tsp") == ["tsp", "hover"]
    for bad, message in [("", "needs at least one name"), (" , ", "needs at least one name"), ("a,,b", "empty name")]:
        with pytest.raises(CLIError, match=message):
            split_list(bad, "--controllers", "tsp")
    assert parse_set(["mpc.steps=10", "mpc.steps=10"]) == {"mpc.steps": 10}  # the same value twice is no conflict
    with pytest.raises(CLIError, match=r"^--set mpc\.steps given twice \(10, then 12\): give each key once$"):
        parse_set(["mpc.steps=10", "mpc.steps=12"])
