"""The package as a user installs it: the wheel carries the data, declares what it imports, and
its commands work from a folder outside the clone.

The slow test builds the wheel offline (`pip wheel --no-build-isolation --no-index`, with the
setuptools of this environment: the dev extra pins setuptools >= 70.1, which builds wheels
without the separate `wheel` package) and installs it into a fresh venv without pip's index. The
venv has no system site-packages; its runtime dependencies are the declared ones only: the
closure of the wheel's Requires-Dist over this environment's distributions, each linked into a
folder the venv reads through a .pth file (no network, no download: nothing is fetched, and a
dependency the wheel does not declare is absent).
"""

from __future__ import annotations

import ast
import json
import os
import shutil
import subprocess
import sys
import tomllib
import zipfile
from email.parser import Parser
from importlib import metadata
from pathlib import Path

import pytest

from sandbox.resources import DataNotFound, data_dir, lessons_dir, worlds_dir

ROOT = Path(__file__).resolve().parents[1]
PYPROJECT = tomllib.loads((ROOT / "pyproject.toml").read_text())
# Modules the code imports only inside a try (optional extras), with the feature they serve
OPTIONAL_IMPORTS = {
    "imageio_ffmpeg": ".mp4 recording",
    "IPython": "figures inline in a notebook",
    # the acados peer's runner runs in its own virtualenv (`make acados`), never in the project's
    "acados": "recon bench --peer acados",
}
# Sub-packages that need an extra: what only they import must be declared in that extra
EXTRA_OF_FOLDER = {"sandbox/envs/": "gym", "sandbox/widgets.py": "notebook", "sandbox/sweep.py": "sweep"}


def _declared(extra: str | None = None) -> set[str]:
    """The distributions of [project] dependencies, or of one optional extra."""
    from packaging.requirements import Requirement
    from packaging.utils import canonicalize_name

    reqs = (
        PYPROJECT["project"]["dependencies"] if extra is None else PYPROJECT["project"]["optional-dependencies"][extra]
    )
    return {canonicalize_name(Requirement(r).name) for r in reqs}


def _third_party_imports() -> dict[str, list[str]]:
    """Top-level module -> the files importing it, over sandbox/ and lessons/ (stdlib left out)."""
    found: dict[str, str] = {}
    for path in sorted([*ROOT.glob("sandbox/**/*.py"), *ROOT.glob("lessons/*.py")]):
        for node in ast.walk(ast.parse(path.read_text())):
            names = (
                [a.name for a in node.names]
                if isinstance(node, ast.Import)
                else [node.module]
                if isinstance(node, ast.ImportFrom) and node.level == 0 and node.module
                else []
            )
            for name in names:
                top = name.split(".")[0]
                if top not in sys.stdlib_module_names and top != "sandbox":
                    found.setdefault(top, []).append(str(path.relative_to(ROOT)))
    return {m: sorted(set(files)) for m, files in found.items()}


def test_every_imported_distribution_is_declared():
    from packaging.utils import canonicalize_name

    owners = metadata.packages_distributions()
    declared = _declared()
    missing = {}
    for module, where in _third_party_imports().items():
        if module in OPTIONAL_IMPORTS:
            continue
        dists = {canonicalize_name(d) for d in owners.get(module, [module])}
        for file in where:  # each importer needs it declared: in its extra, or for everyone
            extra = next((e for folder, e in EXTRA_OF_FOLDER.items() if file.startswith(folder)), None)
            if not dists & (declared if extra is None else declared | _declared(extra)):
                missing[module] = file
    assert not missing, f"imported but not in [project] dependencies: {missing}"
    assert "scipy" in declared  # imported directly (LQR, planning); it used to come only through cvxpy


def test_the_listed_packages_are_the_package_folders():
    listed = set(PYPROJECT["tool"]["setuptools"]["packages"])
    on_disk = {".".join(p.parent.relative_to(ROOT).parts) for p in ROOT.glob("sandbox/**/__init__.py")}
    mapped = set(PYPROJECT["tool"]["setuptools"]["package-dir"])
    assert listed - mapped == on_disk, "pyproject's [tool.setuptools] packages must list every sandbox/ sub-package"
    assert {PYPROJECT["tool"]["setuptools"]["package-dir"][m] for m in mapped} == {"worlds", "lessons"}


def test_data_is_found_from_the_clone():
    assert worlds_dir() == (ROOT / "worlds").resolve()
    assert lessons_dir() == (ROOT / "lessons").resolve()
    assert (worlds_dir() / "bench_states.npz").is_file()
    with pytest.raises(ValueError, match="unknown data folder 'maps'; choose one of: worlds, lessons"):
        data_dir("maps")


def test_a_missing_data_folder_names_both_places(monkeypatch, tmp_path):
    import sandbox.resources as res

    monkeypatch.setattr(res, "_candidates", lambda name: [tmp_path / "a" / name, tmp_path / name])
    with pytest.raises(DataNotFound, match=r"worlds/ folder is missing \(looked in .*a/worlds and .*reinstall"):
        worlds_dir()


def test_license_is_mit_and_shipped():
    text = (ROOT / "LICENSE").read_text()
    assert text.startswith("MIT License") and PYPROJECT["project"]["license"] == {"text": "MIT"}
    assert PYPROJECT["tool"]["setuptools"]["license-files"] == ["LICENSE"]


# --- the wheel, installed ----------------------------------------------------------------------


def _closure(requirements: list[str]) -> list[metadata.Distribution]:
    """The distributions of this environment that `requirements` pull in, recursively (no extras)."""
    from packaging.requirements import Requirement
    from packaging.utils import canonicalize_name

    seen: dict[str, metadata.Distribution] = {}
    todo = list(requirements)
    while todo:
        req = Requirement(todo.pop())
        if req.marker is not None and not req.marker.evaluate({"extra": ""}):
            continue
        name = canonicalize_name(req.name)
        if name in seen:
            continue
        dist = metadata.distribution(name)  # PackageNotFoundError: not installed here
        assert dist.version in req.specifier or not req.specifier, f"{name} {dist.version} does not satisfy {req}"
        seen[name] = dist
        todo += dist.requires or []
    return list(seen.values())


def _link_distributions(dists: list[metadata.Distribution], folder: Path) -> None:
    """Link each distribution's top-level files and folders (packages, .libs, .dist-info) into folder."""
    folder.mkdir()
    for dist in dists:
        base = Path(str(dist.locate_file("")))
        for top in {Path(str(f)).parts[0] for f in dist.files or []}:
            if top in ("..", "__pycache__") or (folder / top).exists() or not (base / top).exists():
                continue
            (folder / top).symlink_to(base / top)


def _run(cmd: list[str], cwd: Path, env: dict[str, str], timeout: float = 300) -> subprocess.CompletedProcess:
    return subprocess.run(cmd, cwd=cwd, env=env, capture_output=True, text=True, timeout=timeout)


@pytest.fixture(scope="module")
def installed(tmp_path_factory):
    """(venv bin folder, a working folder outside the clone, the environment) of an installed wheel."""
    try:
        import setuptools
        from packaging.version import Version
    except ImportError:
        pytest.skip("setuptools and packaging are needed to build the wheel offline (pip install -e '.[dev]')")
    if Version(setuptools.__version__) < Version("70.1"):
        pytest.skip(
            f"setuptools {setuptools.__version__} < 70.1 cannot build the wheel without the `wheel` "
            "package; pip install -e '.[dev]' installs a newer one"
        )
    tmp = tmp_path_factory.mktemp("wheel")
    src = tmp / "src"  # a copy: building in the clone would leave build/ and *.egg-info there
    shutil.copytree(
        ROOT,
        src,
        ignore=shutil.ignore_patterns(
            ".git", ".venv", "build", "runs", "*.egg-info", "__pycache__", ".pytest_cache", "dist"
        ),
    )
    env = {k: v for k, v in os.environ.items() if not k.startswith(("PYTHON", "VIRTUAL_ENV", "RECON_"))}
    env |= {"HOME": str(tmp / "home"), "MPLBACKEND": "Agg", "PIP_NO_INDEX": "1", "PIP_NO_INPUT": "1"}
    (tmp / "home").mkdir()
    built = _run(
        [
            sys.executable,
            "-m",
            "pip",
            "wheel",
            "--no-build-isolation",
            "--no-deps",
            "--no-index",
            "-w",
            str(tmp / "dist"),
            str(src),
        ],
        tmp,
        env,
    )
    assert built.returncode == 0, built.stderr[-3000:]
    (wheel,) = (tmp / "dist").glob("recon_sandbox-*.whl")
    with zipfile.ZipFile(wheel) as zf:
        names = set(zf.namelist())
        meta = Parser().parsestr(zf.read(next(n for n in names if n.endswith(".dist-info/METADATA"))).decode())
    data = {
        str(p.relative_to(ROOT)).replace("worlds/", "sandbox/worlds/").replace("lessons/", "sandbox/lessons/")
        for p in [*ROOT.glob("worlds/*"), *ROOT.glob("lessons/*")]
        if p.is_file()
    }
    assert not data - names, f"the wheel misses {sorted(data - names)}"
    assert any(n.endswith("dist-info/licenses/LICENSE") for n in names)

    venv = tmp / "venv"
    subprocess.run([sys.executable, "-m", "venv", "--without-pip", str(venv)], check=True)
    done = _run(
        [
            sys.executable,
            "-m",
            "pip",
            "--python",
            str(venv / "bin" / "python"),
            "install",
            "--no-deps",
            "--no-index",
            str(wheel),
        ],
        tmp,
        env,
    )
    assert done.returncode == 0, done.stderr[-3000:]
    requires = meta.get_all("Requires-Dist") or []
    _link_distributions(_closure(requires), tmp / "deps")
    site = next((venv / "lib").glob("python3*/site-packages"))
    (site / "_runtime_deps.pth").write_text(f"{tmp / 'deps'}\n")
    work = tmp / "user"
    work.mkdir()
    return venv / "bin", work, env


@pytest.mark.slow
def test_wheel_runs_from_outside_the_clone(installed):
    bin_dir, work, env = installed
    recon = str(bin_dir / "recon")
    script = "import sandbox, sandbox.resources as r; print(sandbox.__file__, r.worlds_dir(), r.lessons_dir())"
    where = _run([str(bin_dir / "python"), "-c", script], work, env)
    assert where.returncode == 0, where.stderr
    package, worlds, lessons = where.stdout.split()
    assert Path(package).is_relative_to(bin_dir.parent) and not Path(package).is_relative_to(ROOT)
    assert Path(worlds) == Path(package).parent / "worlds" and Path(lessons) == Path(package).parent / "lessons"

    listed = _run([recon, "list"], work, env)
    assert listed.returncode == 0, listed.stderr
    names = [line.split()[0] for line in listed.stdout.splitlines()]
    assert names == sorted(p.stem for p in ROOT.glob("worlds/*.toml"))

    flown = _run([recon, "run", "conglomerate", "--duration", "2", "--out", "runs/c", "--quiet"], work, env)
    assert flown.returncode == 0, flown.stderr[-3000:]
    assert "Traceback" not in flown.stderr
    import numpy as np

    with np.load(work / "runs" / "c" / "trajectory.npz") as log:
        assert len(log["t_s"]) == 41 and log["t_s"][-1] == pytest.approx(2.0)
    meta = json.loads((work / "runs" / "c" / "meta.json").read_text())
    assert meta["versions"]["recon-sandbox"] == PYPROJECT["project"]["version"]
    assert (work / "runs" / "c" / "path.png").is_file()

    exported = _run([recon, "lessons", "export", "student"], work, env)
    assert exported.returncode == 0, exported.stderr
    shipped = sorted(p.name for p in ROOT.glob("lessons/*"))
    assert sorted(p.name for p in (work / "student").iterdir()) == shipped
    assert (work / "student" / "03_linear_mpc.py").read_text() != (ROOT / "lessons" / "03_linear_mpc.py").read_text()

    for lesson in sorted(Path(lessons).glob("[0-9][0-9]_*.py")):  # the reference solutions, as installed
        graded = _run([recon, "grade", str(lesson), "--json"], work, env)
        assert graded.returncode == 0, f"{lesson.name}: {graded.stdout[-2000:]} {graded.stderr[-2000:]}"
        report = json.loads(graded.stdout)
        assert report["score"] == report["max_score"] > 0, f"{lesson.name}: {report}"
