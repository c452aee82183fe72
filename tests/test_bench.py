"""`recon bench` (sandbox/bench/): the quick version runs and writes its JSON; bad options fail
with one clear line. No timing is asserted: the figures are what the benchmark prints."""

from __future__ import annotations

import json

import numpy as np
import pytest

from sandbox.bench import CONFIGS, STATES_PATH, format_table, load_states
from sandbox.cli import main


def test_recorded_states_cover_the_five_scenarios():
    segs = load_states()
    assert {s.scenario for s in segs} == {"conglomerate", "distributed", "wall", "obstacle", "arena"}
    assert sum(len(s.t_s) for s in segs) >= 200 + len(segs)  # >= 200 warm steps
    for s in segs:
        assert s.state.shape == (len(s.t_s), 12) and np.all(np.isfinite(s.state))
        assert np.allclose(np.diff(s.t_s), s.t_s[1] - s.t_s[0])  # consecutive control steps


def test_interleaved_bench_keeps_each_configuration_own_warm_start(monkeypatch):
    """bench interleaves the configurations window by window; each controller must still see
    only its own history: its agreement with IPOPT is the one of the two measured alone."""
    from sandbox import bench as bench_mod
    from sandbox.bench import measure

    segs = load_states()[:3]
    alone = {
        label: bench_mod.measure_config(label, *CONFIGS[label], segs, 3, None).u0
        for label in (bench_mod.REFERENCE, "rti-hpipm")
    }
    monkeypatch.setattr(measure, "load_states", lambda path=None: segs)  # what bench() reads
    result = bench_mod.bench(configs=[bench_mod.REFERENCE, "rti-hpipm"], steps_per_segment=3, closed_loop_s=None)
    runs = {c["label"]: c for c in result["configs"]}
    assert all(c["error"] is None for c in runs.values())
    du = np.abs(np.asarray(alone["rti-hpipm"]) - np.asarray(alone[bench_mod.REFERENCE])).max(axis=1)
    assert np.isclose(runs["rti-hpipm"]["agreement"]["du0_max"], du.max(), rtol=0, atol=1e-9)
    assert runs[bench_mod.REFERENCE]["agreement"]["du0_max"] == 0.0


def test_bench_quick_writes_json(tmp_path, capsys):
    out = tmp_path / "bench.json"
    rc = main(
        [
            "bench",
            "--quick",
            "--no-closed-loop",
            "--steps",
            "3",
            "--quiet",
            "--out",
            str(out),
            "--cache-dir",
            str(tmp_path / "cache"),
        ]
    )
    assert rc == 0
    result = json.loads(out.read_text())
    assert result["reference"] == "ipopt"
    labels = [c["label"] for c in result["configs"]]
    assert labels == ["ipopt", "rti-hpipm-direct"]
    for c in result["configs"]:
        assert c["error"] is None and c["failures"] == 0
        lat = c["latency"]
        assert set(lat) == {"median_ms", "p95_ms", "max_ms", "n_steps", "cpu_median_ms", "cpu_p95_ms"}
        assert lat["n_steps"] > 0 and 0 < lat["cpu_median_ms"] and c["cpu_speedup_vs_ipopt"] > 0
        assert {"du0_max", "dcost_rel_max"} <= set(c["agreement"])
        assert {"build_s", "rss_increase_mb", "python_peak_mb", "compiled_from_cache"} <= set(c["build"])
        assert c["speedup_vs_ipopt"] > 0 and c["solver_used"] in ("ipopt", "rti-hpipm-direct", "rti-hpipm")
    rti = result["configs"][1]
    assert rti["build"]["compiled"] is True and rti["build"]["compiled_from_cache"] is False  # fresh cache
    printed = capsys.readouterr().out
    assert "rti-hpipm-direct" in printed and "json:" in printed
    from sandbox.control import hpipm_lib

    assert result["hpipm"] == hpipm_lib.describe() and f"HPIPM: {result['hpipm']}" in printed


@pytest.mark.slow
def test_bench_quick_with_closed_loop(tmp_path):
    out = tmp_path / "bench.json"
    assert main(["bench", "--quick", "--steps", "3", "--duration", "3", "--quiet", "--out", str(out)]) == 0
    result = json.loads(out.read_text())
    for c in result["configs"]:
        cl = c["closed_loop"]
        assert {"wall_s", "rtf", "mean_summed_heat", "fallbacks", "bounds_broken", "heat_vs_ipopt"} <= set(cl)
        assert cl["fallbacks"] == 0 and cl["bounds_broken"] == []
        assert cl["verdict"]["ok"], cl["verdict"]
    assert "held" in format_table(result)


@pytest.mark.parametrize(
    "argv, message",
    [
        (["bench", "--configs", "ipopt,acados"], "unknown --configs acados"),
        (["bench", "--configs", ","], "--configs needs at least one name"),
        (["bench", "--steps", "1"], "--steps must be at least 2"),
        (["bench", "--duration", "-1"], "--duration must be positive"),
        (["bench", "--states", "/nonexistent/states.npz", "--no-closed-loop"], "no bench states"),
    ],
)
def test_bad_options_give_one_line(argv, message, capsys, tmp_path):
    rc = main([*argv, "--out", str(tmp_path / "b.json")])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and message in err[0]


def test_run_solver_option_is_checked(capsys):
    rc = main(["run", "conglomerate", "--solver", "acados", "--duration", "0.1"])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and "unknown --solver 'acados'" in err[-1] and "rti-hpipm" in err[-1]


def test_configs_are_named_settings():
    from sandbox.control.nmpc import NMPCSettings

    for changes, description in CONFIGS.values():
        NMPCSettings(**changes)  # every configuration is a valid settings change
        assert description
    assert STATES_PATH.name == "bench_states.npz"


def test_a_failed_closed_loop_reads_failed_in_the_table():
    """A closed loop whose bounds held but which FAILED its verdict (a fallback cascade) must not
    read "held"."""
    verdict = {
        "ok": False,
        "reasons": ["fallback cascade: 40 consecutive fallbacks from 2 s"],
        "codes": ["fallback-cascade"],
        "first_failure_s": 2.0,
        "label": "FAILED (fallback-cascade)",
    }
    cl = {
        "wall_s": 1.0,
        "rtf": 2.0,
        "mean_summed_heat": 1.0,
        "fallbacks": 40,
        "bounds_broken": [],
        "heat_vs_ipopt": 0.0,
        "verdict": verdict,
    }
    row = {
        "label": "rti-x",
        "error": None,
        "latency": {"median_ms": 1.0, "p95_ms": 2.0, "max_ms": 3.0},
        "speedup_vs_ipopt": 5.0,
        "failures": 0,
        "agreement": {"du0_max": 1e-3, "dcost_rel_max": 1e-3},
        "closed_loop": cl,
        "build": {"build_s": 1.0, "rss_increase_mb": 3.0},
    }
    result = {
        "n_states": 10,
        "n_segments": 2,
        "closed_loop_s": 10,
        "reference": "ipopt",
        "configs": [row],
        "peak_rss_mb": 100,
    }
    lines = format_table(result).splitlines()
    [line] = [s for s in lines if s.startswith("rti-x ")]
    assert " 40 FAILED " in line and "held" not in line
    assert "rti-x: closed loop FAILED (fallback-cascade): fallback cascade: 40 consecutive fallbacks from 2 s" in lines
    verdict.update(ok=True, reasons=[], codes=[], label="OK")
    assert " held " in format_table(result)


def test_scaling_table_says_which_configurations_miss_the_period():
    from sandbox.bench.report import format_scaling

    rows = [
        {"config": "rti-hpipm-direct", "n_pois": 5, "steps": 30, "nz": 21, "median_ms": 1.4, "p95_ms": 2.0}
        | {"failures": 0, "build_cold_s": 3.0, "build_cached_s": 0.3, "period_ms": 50.0},
        {"config": "rti-hpipm-direct", "n_pois": 100, "steps": 30, "nz": 116, "median_ms": 61.0, "p95_ms": 70.0}
        | {"failures": 0, "build_cold_s": 40.0, "build_cached_s": 0.5, "period_ms": 50.0},
        {"config": "kinematic-rti", "n_pois": 5, "steps": 30, "nz": 12, "median_ms": 1.0, "p95_ms": 1.1}
        | {"failures": 0, "build_cold_s": 0.1, "build_cached_s": 0.05},
        {"config": "ipopt", "n_pois": 100, "steps": 30, "nz": 116, "median_ms": 300.0, "p95_ms": 400.0}
        | {"failures": 0, "build_cold_s": 9.0, "build_cached_s": float("nan"), "period_ms": 50.0},
    ]
    lines = format_scaling(rows).splitlines()
    assert lines[1].split()[-1] == "yes" and lines[2].split()[-1] == "NO" and lines[3].split()[-1] == "-"
    assert lines[2].split()[8:10] == ["40.00", "0.50"] and lines[4].split()[8:10] == ["9.00", "-"]
    assert lines[2].split()[4] == "100"  # no qp_heats in the row: every heat in the QP
    [period] = [s for s in lines if s.startswith("cannot run in real time")]
    assert "rti-hpipm-direct at 100 POIs, N = 30" in period and "ipopt at 100 POIs" in period
    assert "5 POIs" not in period
    # the targets concern the default only: its 100-POI median and cold build, not IPOPT's
    assert lines[-1] == (
        "misses the targets of issue 16: rti-hpipm-direct at 100 POIs, N = 30: median 61.0 ms > 12 ms; "
        "rti-hpipm-direct at 100 POIs, N = 30: cold build 40.0 s > 5 s"
    )
    rows[1] |= {"median_ms": 11.0, "build_cold_s": 4.0}
    assert not any(s.startswith("misses the targets") for s in format_scaling(rows).splitlines())


def test_scaling_writes_where_out_says(tmp_path, monkeypatch, capsys):
    """`--scaling --out FILE` writes FILE (it wrote scaling.json beside FILE) and the figure
    beside it with FILE's stem; the measurement itself is replaced by two fixed rows here."""
    from sandbox.bench import command

    rows = [
        {"config": "rti-hpipm-direct", "n_pois": n, "steps": 30, "nz": 16 + n, "median_ms": 1.0 * n, "p95_ms": 2.0 * n}
        | {"failures": 0, "build_cold_s": 1.0, "build_cached_s": 0.1, "period_ms": 50.0}
        for n in (5, 10)
    ]
    monkeypatch.setattr(command, "scaling", lambda configs, cache_dir=None, progress=None: rows)
    out = tmp_path / "sub" / "my_scaling.json"
    out.parent.mkdir()
    assert main(["bench", "--scaling", "--configs", "rti-hpipm-direct", "--quiet", "--out", str(out)]) == 0
    assert json.loads(out.read_text()) == rows
    assert sorted(p.name for p in out.parent.iterdir()) == ["my_scaling.json", "my_scaling.png", "my_scaling.svg"]
    assert f"json: {out}" in capsys.readouterr().out


def test_bench_progress_writes_plain_lines_when_not_a_terminal():
    """Into a file or a CI log the bench's bar is a line when the work starts and one per tenth of
    it, never a \\r redraw."""
    import io

    from sandbox.bench.command import _bar

    stream = io.StringIO()
    progress = _bar("states", stream=stream)
    for i in range(1, 301):
        progress(i, 300, f"state {i}")
    text = stream.getvalue()
    assert "\r" not in text
    lines = text.splitlines()
    assert len(lines) == 11, lines
    assert lines[0].startswith("states: 1/300 state 1") and lines[-1].startswith("states: 300/300 state 300"), lines

    class Terminal(io.StringIO):
        def isatty(self):
            return True

    tty = Terminal()
    progress = _bar("states", stream=tty)
    for i in range(1, 4):
        progress(i, 3, "x")
    assert tty.getvalue().startswith("\rstates [") and tty.getvalue().endswith("\n")
