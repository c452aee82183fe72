"""The run log round-trips, and the `recon` command answers users with one clear line."""

import csv
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from sandbox.cli import main, parse_set
from sandbox.control.lqr import WaypointTracker
from sandbox.log import load_run, save_run
from sandbox.loop import run
from sandbox.model.layout import STATE_NAMES, S
from sandbox.scenario import load_scenario


@pytest.fixture(scope="module")
def short_run():
    return run(load_scenario("wall"), WaypointTracker(), duration_s=3.0, seed=3)


def test_run_log_round_trip(short_run, tmp_path):
    save_run(short_run, tmp_path)
    back = load_run(tmp_path)
    for name in short_run.ARRAYS:
        np.testing.assert_array_equal(getattr(back, name), getattr(short_run, name))
    meta = json.loads((tmp_path / "meta.json").read_text())
    assert meta["seed"] == 3 and meta["scenario"]["name"] == "wall"
    assert meta["params"]["heat"]["rate_factor"] == short_run.meta["params"]["heat"]["rate_factor"]
    assert {"numpy", "pybullet", "casadi", "cvxpy"} <= set(meta["versions"])
    with open(tmp_path / "trajectory.csv") as fh:
        rows = list(csv.reader(fh))
    header = rows[0]
    assert header[:13] == ["t_s", *STATE_NAMES]
    assert {"xi_P1", "d_front_m", "d_right_m", "cmd_fz_n", "app_tau_psi_n_m", "contact"} <= set(header)
    assert len(rows) - 1 == len(short_run.t_s) == 61  # 3 s at 50 ms, plus the final state
    assert float(rows[-1][header.index("x_m")]) == pytest.approx(short_run.state[-1, S.X], rel=1e-8)


def test_log_records_the_rays(short_run):
    """In `wall` the drone starts at x = 1 facing +x: the front ray sees the wall face at x = 4.9."""
    d_front0 = short_run.distances_m[0, 0]
    assert d_front0 == pytest.approx(4.9 - short_run.state[0, S.X], abs=0.01)


def test_parse_set_reads_toml_values():
    assert parse_set(["heat.rate_factor=0.1", "bounds.x_m=[0, 5]", "heat.gaussian_normalised=false"]) == {
        "heat.rate_factor": 0.1,
        "bounds.x_m": [0, 5],
        "heat.gaussian_normalised": False,
    }


@pytest.mark.parametrize(
    "argv, needle",
    [
        (["run", "nowhere"], "unknown scenario 'nowhere'"),
        (["run", "wall", "--set", "heat.rate_facto=0.1"], "unknown parameter 'heat.rate_facto'"),
        (["run", "wall", "--set", "heat.rate_factor=fast"], "heat.rate_factor"),
        (["run", "wall", "--set", "heat.sigma_min_m=5"], "must not exceed"),
        (["run", "wall", "--set", "rate_factor"], "--set needs section.key=value"),
        (["run", "wall", "--controller", "magic"], "unknown controller 'magic'"),
        (["run", "wall", "--duration", "-1"], "--duration must be positive"),
        (["figures", "/nonexistent/run"], "is not a run folder"),
    ],
)
def test_cli_errors_are_one_line(argv, needle, capsys):
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert needle in err
    assert len(err.splitlines()) == 1 and "Traceback" not in err


def test_cli_unwritable_output(tmp_path, capsys):
    blocker = tmp_path / "file.txt"
    blocker.write_text("x")
    assert main(["run", "wall", "--duration", "0.1", "--out", str(blocker / "sub")]) == 2
    assert "cannot write to the output folder" in capsys.readouterr().err


def test_cli_run_writes_log_figures_and_summary(tmp_path, capsys):
    out = tmp_path / "run"
    assert main(["run", "distributed", "--duration", "4", "--out", str(out), "--quiet"]) == 0
    text = capsys.readouterr().out
    assert "solve time: median" in text and "constraints on the plant trajectory" in text
    summary = text.splitlines()
    # the scenario's default (safe-nmpc) flies behind the safety layer: the verdict line says what it did
    line = "VERDICT: OK (safety layer: 0 filter steps, 0 recovery steps in 0 recoveries)"
    assert summary[summary.index(line) - 1].startswith("  f_z [N]")  # the summary's last line
    recorded = json.loads((out / "meta.json").read_text())["verdict"]
    assert recorded.pop("shield")["inner"] == 80  # 4 s: every step passed through
    assert recorded == {"ok": True, "reasons": [], "codes": [], "first_failure_s": None, "label": "OK"}
    for name in ("trajectory.npz", "trajectory.csv", "meta.json", "path.png", "path.svg", "heat.png", "cost.png"):
        assert (out / name).stat().st_size > 0, name
    (out / "path.png").unlink()
    assert main(["figures", str(out)]) == 0
    assert (out / "path.png").exists()


def test_python_dash_m_lists_the_scenarios():
    res = subprocess.run([sys.executable, "-m", "sandbox", "list"], capture_output=True, text=True, check=True)
    names = [line.split()[0] for line in res.stdout.splitlines() if line.strip()]
    assert names == ["arena", "conglomerate", "distributed", "obstacle", "wall"]


def test_animation_gif_has_one_frame_per_stride(short_run, tmp_path):
    """3 s of log at 4x real time and 10 fps: 0.4 s of log per frame -> a frame every 8 rows."""
    from PIL import Image

    from sandbox.plots.animate import animate_run

    path = animate_run(short_run, tmp_path / "flight.gif", fps=10, speedup=4.0)
    with Image.open(path) as im:
        assert im.n_frames == len(range(0, len(short_run.t_s), 8))
    with pytest.raises(ValueError, match=r"\.gif or \.mp4"):
        animate_run(short_run, tmp_path / "flight.avi")


# --- run folders that survive (issue 11) ----------------------------------------------------------


def _recon(*args: str, cwd=None) -> subprocess.Popen:
    """`python -m sandbox ARGS` with stderr piped: not a terminal, so progress comes as plain lines."""
    import os

    env = {k: v for k, v in os.environ.items() if k != "RECON_DEBUG"} | {"MPLBACKEND": "Agg"}
    return subprocess.Popen(
        [sys.executable, "-m", "sandbox", *args],
        cwd=cwd,
        env=env,
        text=True,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
    )


@pytest.mark.slow
@pytest.mark.parametrize("signame, reason", [("SIGINT", "interrupted (SIGINT)"), ("SIGTERM", "terminated (SIGTERM)")])
def test_a_run_interrupted_halfway_keeps_its_log_and_figures_draw_it(tmp_path, capsys, signame, reason):
    import signal

    out = tmp_path / "run"
    planned = 20.0
    proc = _recon("run", "obstacle", "--controller", "baseline", "--duration", f"{planned:g}", "--out", str(out))
    seen = []
    for line in proc.stderr:  # plain progress lines: " 10%  t= ...", one per tenth
        seen.append(line)
        if line.lstrip().startswith("50%"):
            proc.send_signal(getattr(signal, signame))
            break
    rest = proc.communicate(timeout=120)
    assert proc.returncode == 130, "".join(seen) + rest[1]
    assert all("\r" not in line for line in seen)  # not a terminal: no carriage returns
    assert "Traceback" not in rest[1] and f"recon: {reason} at t = " in rest[1]
    meta = json.loads((out / "meta.json").read_text())
    partial = meta["partial"]
    assert partial["reason"] == reason and partial["planned_s"] == pytest.approx(planned)
    dt = meta["params"]["sim"]["control_period_s"]
    assert planned / 2 - dt <= partial["flown_s"] < planned  # the last row is t_k of the last command held
    data = load_run(out)
    assert len(data.t_s) == round(partial["flown_s"] / dt) + 1  # every row flown, up to the interruption
    assert np.all(np.isfinite(data.state)) and np.all(np.isfinite(data.u_cmd))
    assert (out / "path.png").is_file() and not (out / ".recon.lock").exists()

    (out / "path.png").unlink()
    capsys.readouterr()
    assert main(["figures", str(out)]) == 0
    assert (out / "path.png").is_file()
    assert "a partial log" in capsys.readouterr().err
    from sandbox.plots.run import run_figures

    figs = run_figures(data)
    notes = [t.get_text() for fig in figs.values() for t in fig.texts]
    import matplotlib.pyplot as plt

    for fig in figs.values():
        plt.close(fig)
    assert len(notes) == len(figs) and all(n.startswith(f"PARTIAL LOG: {reason} at t = ") for n in notes)


@pytest.mark.slow
def test_two_runs_into_one_folder_cannot_mix(tmp_path, capsys):
    out = tmp_path / "shared"
    first = _recon("run", "obstacle", "--controller", "baseline", "--duration", "15", "--seed", "1", "--out", str(out))
    for line in first.stderr:  # wait until it flies (and so holds the lock)
        if line.lstrip().startswith("10%"):
            break
    assert (out / ".recon.lock").read_text().strip() == str(first.pid)
    # a second writer is refused while the first flies, even with --force
    assert main(["run", "distributed", "--duration", "1", "--seed", "2", "--out", str(out), "--force", "--quiet"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    expected = (
        f"recon: error: another recon process (pid {first.pid}) is writing into '{out}'; wait for it or "
        f"choose another --out (remove {out / '.recon.lock'} if that process is gone)"
    )
    assert err == [expected]
    first.communicate(timeout=300)
    assert first.returncode == 0
    meta = json.loads((out / "meta.json").read_text())
    assert meta["seed"] == 1 and meta["scenario"]["name"] == "obstacle" and (out / "distances.png").is_file()
    assert not (out / ".recon.lock").exists()
    # once it is done: refused without --force, replaced whole with it (no figure of the old run left)
    assert main(["run", "distributed", "--duration", "1", "--out", str(out), "--quiet"]) == 2
    assert "already holds a run" in capsys.readouterr().err
    assert main(["run", "distributed", "--duration", "1", "--seed", "2", "--out", str(out), "--quiet", "--force"]) == 0
    meta = json.loads((out / "meta.json").read_text())
    assert meta["seed"] == 2 and meta["scenario"]["name"] == "distributed"
    assert not (out / "distances.png").exists()  # distributed has no obstacles: that figure was the old run's
    assert len(load_run(out).t_s) == 21


def test_a_stale_lock_is_taken_over(tmp_path):
    from sandbox.log import claim_run_dir

    dead = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True, text=True)
    (tmp_path / ".recon.lock").write_text(dead.stdout)
    with claim_run_dir(tmp_path) as out:
        assert (out / ".recon.lock").read_text().strip() != dead.stdout.strip()
    assert not (tmp_path / ".recon.lock").exists()


def test_a_scenario_name_cannot_leave_the_output_root(tmp_path, monkeypatch, capsys):
    from sandbox.scenario import WORLDS_DIR

    text = (WORLDS_DIR / "distributed.toml").read_text()
    assert 'name = "distributed"' in text
    world = tmp_path / "evil.toml"
    text = text.replace('"floor_10x10.urdf"', f'"{WORLDS_DIR / "floor_10x10.urdf"}"')
    world.write_text(text.replace('name = "distributed"', 'name = "../../escaped"', 1))
    cwd = tmp_path / "a" / "b"
    cwd.mkdir(parents=True)
    monkeypatch.chdir(cwd)
    assert main(["run", str(world), "--controller", "hover", "--duration", "0.1", "--quiet", "--no-figures"]) == 0
    made = [p.relative_to(tmp_path) for p in tmp_path.rglob("meta.json")]
    assert made == [Path("a/b/runs/___escaped_hover/meta.json")]


def test_meta_records_the_code_version(short_run):
    from importlib import metadata

    from sandbox.log import git_commit

    versions = short_run.meta["versions"]
    assert versions["recon-sandbox"] == metadata.version("recon-sandbox")
    head = subprocess.run(
        ["git", "-C", str(Path(__file__).parents[1]), "rev-parse", "HEAD"], capture_output=True, text=True
    )
    if head.returncode != 0:
        assert "git_commit" not in versions and git_commit() is None
    else:
        assert versions["git_commit"].removesuffix("+dirty") == head.stdout.strip()


def test_progress_is_a_live_bar_on_a_terminal_and_lines_elsewhere():
    import io

    from sandbox.cli import Progress

    class Terminal(io.StringIO):
        def isatty(self):
            return True

    row = {"t_s": 1.0, "heat_sum": 2.0, "solve_time_s": 0.001, "fallbacks": 0}
    plain, tty = io.StringIO(), Terminal()
    for stream in (plain, tty):
        progress = Progress(stream, min_interval_s=0.0)
        for k in range(1, 201):
            progress(k, 200, row)
    lines = plain.getvalue().splitlines()
    assert len(lines) == 10 and "\r" not in plain.getvalue()
    assert [line.split("%")[0].strip() for line in lines] == [str(10 * i) for i in range(1, 11)]
    assert tty.getvalue().count("\r") == 200 and tty.getvalue().endswith("\n")


def test_run_drops_a_half_written_row():
    from sandbox.log import RunRecorder

    rec = RunRecorder(1, 1)
    rec.record(0.0, np.zeros(12), np.zeros(4), np.zeros(4), False, [0.1], [1.0], False)
    rec.rows["t_s"].append(np.array(0.05))  # interrupted after the first append of the next row
    data = rec.finish()
    assert len(data.t_s) == 1 and data.state.shape == (1, 12)


def test_a_users_controller_flies_from_a_file(tmp_path, monkeypatch, capsys):
    """The README's 10-line controller: a class in the user's own file, no package edited."""
    path = tmp_path / "my_controller.py"
    path.write_text(
        "import numpy as np\n\n\n"
        "class Hover:\n"
        '    """Hold the start: thrust m g, no torque."""\n\n'
        '    name = "my-hover"\n\n'
        "    def reset(self, scenario):\n"
        "        self.mg = scenario.params.drone.hover_thrust_n\n\n"
        "    def act(self, obs):\n"
        "        return np.array([self.mg, 0.0, 0.0, 0.0])\n"
    )
    monkeypatch.chdir(tmp_path)
    assert (
        main(["run", "distributed", "--controller", f"{path}:Hover", "--duration", "2", "--quiet", "--no-figures"]) == 0
    )
    meta = json.loads((tmp_path / "runs" / "distributed_Hover" / "meta.json").read_text())
    data = load_run(tmp_path / "runs" / "distributed_Hover")
    assert meta["controller"] == "my-hover" and meta["verdict"]["ok"]
    assert np.allclose(data.u_cmd[:-1, 0], load_scenario("distributed").params.drone.hover_thrust_n)
    capsys.readouterr()
    out = tmp_path / "cmp"
    assert (
        main(
            [
                "compare",
                "distributed",
                "--controllers",
                f"hover,{path}:Hover",
                "--duration",
                "2",
                "--quiet",
                "--out",
                str(out),
            ]
        )
        == 0
    )
    table = json.loads((out / "compare.json").read_text())
    assert table["controllers"] == ["hover", f"{path}:Hover"]


def test_figures_warns_about_a_log_of_another_version(short_run, tmp_path, capsys):
    save_run(short_run, tmp_path)
    meta = json.loads((tmp_path / "meta.json").read_text())
    meta["versions"]["recon-sandbox"] = "0.0.1"
    (tmp_path / "meta.json").write_text(json.dumps(meta))
    assert main(["figures", str(tmp_path)]) == 0
    from importlib import metadata

    current = metadata.version("recon-sandbox")
    expected = f"recon: warning: the log was written by recon-sandbox 0.0.1, this is {current}: figures may differ"
    assert capsys.readouterr().err.strip().splitlines() == [expected]
