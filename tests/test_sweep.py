"""Sweeps (sandbox/sweep.py, `recon sweep`, `recon compare --jobs`): a local Dask cluster gives the
serial results exactly, the grid/random specs refuse bad input with a message, a failing case is
its FAILED row, the progress fits its stream, and run folders are claimed as `recon run` claims
them (--save-runs, `recon reproduce`)."""

from __future__ import annotations

import dataclasses
import io
import json
import os
import re
import subprocess
import sys
import textwrap
import warnings

import numpy as np
import pytest

from sandbox.sweep import (
    MAX_CASES,
    Case,
    CaseProgress,
    SerialRunner,
    make_runner,
    parse_grid,
    parse_random,
    run_sweep,
    sweep_points,
)

#: metrics that are wall-clock measures (solve times): they differ between any two runs
TIMING = {"solve_ms_median", "solve_ms_p95", "solve_ms_max"}


def _square(x: float) -> float:
    return x * x


def _boom(x: float) -> float:
    raise ValueError(f"case {x} cannot be flown")


def _flown(sweep) -> list[tuple]:
    """What a sweep measured, timing aside: (point, status, metrics, verdict) per row."""
    return [
        (r.point, r.record.status, {k: v for k, v in r.record.metrics.items() if k not in TIMING}, r.record.verdict)
        for r in sweep.rows
    ]


# --- runners ------------------------------------------------------------------------------------


def test_the_serial_runner_keeps_the_order_and_makes_a_raising_case_its_own_row():
    cases = [Case(f"c{i}", _boom if i == 2 else _square, (float(i),)) for i in range(5)]
    seen = []
    results = SerialRunner().map(cases, lambda done, total, r: seen.append((done, total, r.label)))
    assert [r.label for r in results] == ["c0", "c1", "c2", "c3", "c4"]
    assert [r.value for r in results] == [0.0, 1.0, None, 9.0, 16.0]
    assert results[2].error == "ValueError: case 2.0 cannot be flown" and not results[2].ok
    assert all(r.ok for i, r in enumerate(results) if i != 2)
    assert seen == [(i + 1, 5, f"c{i}") for i in range(5)]


def _warns(x: float) -> float:
    import warnings

    for _ in range(3):  # the same text three times: one record
        warnings.warn(f"case {x} is slow", RuntimeWarning, stacklevel=1)
    warnings.warn("another text", UserWarning, stacklevel=1)
    return x


def test_a_cases_warnings_travel_with_its_result_once_and_are_warned_again_in_the_caller():
    """A Dask worker's warnings would stay in its log: run_case returns them with the result
    (each text once, with its category) and the runner warns them in the calling process."""
    import warnings

    from sandbox.sweep import rewarn, run_case

    result = run_case(Case("w", _warns, (2.0,)))
    assert result.value == 2.0 and result.warnings == [
        (RuntimeWarning, "case 2.0 is slow"),
        (UserWarning, "another text"),
    ]
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        rewarn(result)
        SerialRunner().map([Case("w", _warns, (1.0,))])
    assert [(w.category, str(w.message)) for w in caught] == [
        (RuntimeWarning, "case 2.0 is slow"),
        (UserWarning, "another text"),
        (RuntimeWarning, "case 1.0 is slow"),
        (UserWarning, "another text"),
    ]


def test_labels_must_be_unique():
    with pytest.raises(ValueError, match="two cases of the sweep are labelled 'a'; labels must be unique"):
        SerialRunner().map([Case("a", _square, (1.0,)), Case("a", _square, (2.0,))])


@pytest.mark.parametrize(
    ("jobs", "scheduler", "message"),
    [
        (0, None, "--jobs must be a positive whole number, got 0"),
        (1.5, None, "--jobs must be a positive whole number, got 1.5"),
        (1, "localhost:8786", "--scheduler needs an address like tcp://host:8786, got 'localhost:8786'"),
        (1, "tcp://", "--scheduler needs an address like tcp://host:8786, got 'tcp://'"),
    ],
)
def test_make_runner_refuses_bad_jobs_and_addresses(jobs, scheduler, message):
    with pytest.raises(ValueError, match=re.escape(message)):
        make_runner(jobs, scheduler)


def test_jobs_1_needs_no_dask():
    runner = make_runner(1)
    assert isinstance(runner, SerialRunner) and runner.description == "serial"


def _worker_settings() -> tuple:
    import dask

    return (
        dask.config.get("distributed.worker.profile.enabled"),
        os.environ.get("MALLOC_TRIM_THRESHOLD_"),
        os.environ.get("OPENBLAS_NUM_THREADS"),
        os.environ.get("OMP_NUM_THREADS"),
        f"{dask.utils.parse_timedelta(dask.config.get('distributed.admin.tick.interval')):.1f}s",
    )


@pytest.mark.slow
def test_a_local_dask_cluster_gives_the_serial_sweep_exactly():
    """Two worker processes, one thread each: the flights are seeded, so every metric (solve
    times aside), every verdict and the order of the rows equal the serial run's; a raising case
    is its row on the cluster too."""
    pytest.importorskip("distributed")
    from sandbox.sweep import DaskRunner

    spec = {
        "scenario": "wall",
        "grid": ["controller=tsp,hover", "heat.rate_factor=0.1,0.2", "layout=own,1"],
        "duration_s": 3.0,
        "seed": 3,
    }
    serial = run_sweep(**spec)
    with DaskRunner(n_workers=2) as runner:
        assert runner.description == "dask LocalCluster, 2 worker processes"
        assert len(runner.client.scheduler_info()["workers"]) == 2
        pids = set(runner.client.run(os.getpid).values())
        assert len(pids) == 2 and os.getpid() not in pids  # processes, not threads of this one
        # the CPU-bound configuration reached the workers (sweep.LOCAL_CLUSTER_CONFIG)
        seen = set(runner.client.run(_worker_settings).values())
        assert seen == {(False, None, "1", "1", "1.0s")}
        parallel = run_sweep(**spec, runner=runner)
        raising = runner.map([Case("ok", _square, (3.0,)), Case("bad", _boom, (1.0,))])
        with warnings.catch_warnings(record=True) as caught:  # a worker's warnings, warned here
            warnings.simplefilter("always")
            warned = runner.map([Case("w", _warns, (5.0,))])
        assert [(w.category, str(w.message)) for w in caught] == warned[0].warnings
        assert warned[0].warnings == [(RuntimeWarning, "case 5.0 is slow"), (UserWarning, "another text")]
    assert len(serial.rows) == 8 and all(r.record.status == "ok" for r in serial.rows)
    assert _flown(parallel) == _flown(serial)
    assert len({json.dumps(f[2], sort_keys=True) for f in _flown(serial)}) == 8  # the cases differ
    assert parallel.settings["runner"] == "dask LocalCluster, 2 worker processes"
    assert [(r.label, r.value, r.error) for r in raising] == [
        ("ok", 9.0, None),
        ("bad", None, "ValueError: case 1.0 cannot be flown"),
    ]


@pytest.mark.slow
def test_the_cluster_learns_which_cases_are_long_and_starts_them_first():
    """Cases of two kinds, interleaved, one 10 times longer per unit of size: after one of each
    (and the case sent with them before anything finished), every long case starts before the
    short ones left, and the results come back in the cases' order with their timing."""
    pytest.importorskip("distributed")
    from sandbox.sweep import DaskRunner

    cases = [
        Case(f"{kind}{i}", _nap, (rate * 2.0,), kind=kind, size=2.0)
        for i in range(6)
        for kind, rate in (("short", 0.01), ("long", 0.1))
    ]
    with DaskRunner(n_workers=2, warm=()) as runner:
        results = runner.map(cases)
        timing = runner.last_timing
    assert [r.label for r in results] == [c.label for c in cases] and all(r.ok for r in results)
    by_start = [r.label for r in sorted(results, key=lambda r: r.started_s)]
    later = by_start[3:]
    assert later == sorted(later, key=lambda label: not label.startswith("long"))
    assert timing is not None and timing.cases == 12 and timing.slots == 2
    assert len({r.worker for r in results}) == 2 and timing.case_wall_s >= 6 * 0.2 + 6 * 0.02
    assert timing.startup_s > 0 and timing.tail_s >= 0


@pytest.mark.slow
def test_worlds_fly_on_the_cluster_gives_the_serial_rows(tmp_path):
    """`recon worlds fly --jobs 2` (worldgen.fly_family) on the sweep runner: the same rows, in
    the same order, as --jobs 1 (timing aside)."""
    pytest.importorskip("distributed")
    from sandbox import worldgen

    def rows(jobs):
        found = worldgen.fly_family(
            tmp_path / f"j{jobs}", seeds=[0], kinds=["pillars"], duration_s=3.0, controllers=("tsp", "hover"), jobs=jobs
        )
        return [{k: v for k, v in r.items() if k not in TIMING | {"wall_s", "solve_ms_p95"}} for r in found]

    serial = rows(1)
    assert [r["controller"] for r in serial] == ["tsp", "hover"] and all(np.isfinite(r["J"]) for r in serial)
    assert rows(2) == serial


# --- scheduling and accounting (the parallel run's figures: docs/sweeps.md) ---------------------


def _nap(s: float) -> float:
    import time

    time.sleep(s)
    return s


def test_the_cost_model_starts_one_case_of_each_new_kind_then_the_longest_predicted():
    """One case of every kind not started yet goes first (in the cases' order), to learn its time;
    then the longest predicted (the kind's wall time per unit of size times the case's size), ties
    in the cases' order; a kind still running its first case is at least its time so far; a
    raising case teaches nothing."""
    from sandbox.sweep import CaseResult, CostModel

    rng = np.random.default_rng(4)
    kinds = [str(k) for k in rng.choice(["nmpc", "tsp", "hover"], 30)]
    sizes = [float(x) for x in rng.uniform(10.0, 60.0, 30)]
    cases = [Case(f"c{i}", _square, (1.0,), kind=k, size=x) for i, (k, x) in enumerate(zip(kinds, sizes, strict=True))]
    rate = {"nmpc": 0.06, "tsp": 0.015, "hover": 0.012}  # wall time per simulated second, s
    model = CostModel()
    pending, started = list(range(30)), []
    while pending:  # one worker: each case finishes before the next starts
        pending.sort(key=lambda i: model.order_key(i, cases[i], 0.0))
        i = pending.pop(0)
        model.started(i, cases[i], 0.0)
        started.append(i)
        model.finished(i, cases[i], CaseResult(cases[i].label, wall_s=rate[kinds[i]] * sizes[i]))
    first = [kinds.index(k) for k in ("nmpc", "tsp", "hover")]
    assert started[:3] == sorted(first)
    rest = [rate[kinds[i]] * sizes[i] for i in started[3:]]
    assert rest == sorted(rest, reverse=True)
    assert model.rate("nmpc") == pytest.approx(0.06) and model.rate("unseen") is None
    model.finished(0, cases[0], CaseResult("c0", error="ValueError: x", wall_s=100.0))
    assert model.rate(kinds[0]) == pytest.approx(rate[kinds[0]])

    running = CostModel()  # a kind whose first case runs since t = 0 s, size 20: at t = 3 s, >= 0.15 s/unit
    a, b = Case("a", _square, kind="slow", size=20.0), Case("b", _square, kind="slow", size=40.0)
    running.started(0, a, 0.0)
    assert (
        running.predict(b, 3.0) == pytest.approx(6.0) and running.predict(Case("c", _square, kind="new"), 3.0) == np.inf
    )


@pytest.mark.parametrize("size", [0.0, -1.0, float("nan"), float("inf"), "10"])
def test_a_case_refuses_a_size_that_is_not_a_positive_number(size):
    with pytest.raises(ValueError, match=re.escape(f"case 'x': size must be a finite number > 0, got {size!r}")):
        Case("x", _square, (1.0,), size=size)


def test_the_timing_accounts_for_the_cases_the_first_start_and_the_tail():
    """Two workers: a starts at 0.5 s and ends at 4 s, b ends at 6 s: the tail is 2 s; the
    prediction on idle cores is startup + first start + (case CPU + tail) / 2."""
    from sandbox.sweep import CaseResult, map_timing

    t0 = 1000.0
    results = [
        CaseResult("1", 1, wall_s=1.5, cpu_s=1.0, worker="h:a", started_s=t0 + 0.5),
        CaseResult("2", 1, wall_s=2.0, cpu_s=2.0, worker="h:a", started_s=t0 + 2.0),
        CaseResult("3", 1, wall_s=5.0, cpu_s=4.0, worker="h:b", started_s=t0 + 1.0),
    ]
    t = map_timing("test", 2, 1.5, t0, 6.5, results)
    assert (t.cases, t.case_wall_s, t.case_cpu_s) == (3, 8.5, 7.0)
    assert t.first_start_s == pytest.approx(0.5) and t.tail_s == pytest.approx(2.0)
    assert t.idle_cores_s == pytest.approx(1.5 + 0.5 + (7.0 + 2.0) / 2)
    assert t.overhead_s == pytest.approx(6.5 - 8.5 / 2)
    assert set(t.as_dict()) >= {"case_cpu_s", "tail_s", "idle_cores_s", "overhead_s"}
    assert "3 cases in 6.5 s (+ 1.5 s start-up)" in t.line() and "about 6.5 s" in t.line()
    serial = map_timing("serial", 1, 0.0, t0, 8.6, results)
    assert serial.tail_s == 0.0 and serial.idle_cores_s == pytest.approx(0.5 + 7.0)


def _blas_threads() -> list[int]:
    from threadpoolctl import threadpool_info

    return [lib["num_threads"] for lib in threadpool_info() if lib["internal_api"] in ("openblas", "mkl")]


def test_a_case_runs_with_one_blas_thread_in_the_serial_runner_too():
    """The serial run's flights are single-threaded like the workers' (no BLAS pool spinning on the
    other core); the process's setting is restored after the case."""
    pytest.importorskip("threadpoolctl")
    import numpy  # noqa: F401 - its BLAS is what threadpoolctl finds

    outside = _blas_threads()
    [inside] = SerialRunner().map([Case("blas", _blas_threads)])
    assert inside.value and set(inside.value) == {1}
    assert _blas_threads() == outside
    assert inside.cpu_s >= 0.0 and inside.worker.endswith(f":{os.getpid()}") and inside.started_s > 0


# --- the grid and random specs -----------------------------------------------------------------

#: (how to spoil a spec, the message it must give): `make(rng)` returns (flag, spec)
_WORD = "abcdefghij"


def _key(rng) -> str:
    return "".join(rng.choice(list(_WORD), 4)) + "." + "".join(rng.choice(list(_WORD), 5))


def _num(rng) -> str:
    return f"{rng.uniform(-5, 5):.3f}"


BAD_SPECS = {
    "no '='": (lambda r: ("grid", _key(r) + ":" + _num(r)), r"--grid needs KEY=v1,v2,\.\.\., got '"),
    "empty key": (lambda r: ("grid", "=" + _num(r)), r"--grid needs KEY=\.\.\., the key is empty in '="),
    "key without a section": (
        lambda r: ("grid", "".join(r.choice(list(_WORD), 5)) + "=" + _num(r)),
        (
            r"--grid: '[a-j]+' is not a parameter key like heat\.rate_factor \(section\.field, as --set takes\) "
            r"nor one of: layout, controller"
        ),
    ),
    "key with a space": (
        lambda r: ("random", _key(r).replace(".", ". ") + "=0:1"),
        r"--random: '[a-j]+\. [a-j]+' is not a parameter key",
    ),
    "no values": (lambda r: ("grid", _key(r) + "= "), r"--grid [a-j.]+: no values after '='; give KEY=v1,v2,\.\.\."),
    "empty value": (
        lambda r: ("grid", _key(r) + "=" + _num(r) + ",," + _num(r)),
        r"--grid [a-j.]+: an empty value in '.*' \(two commas, or one at an end\)",
    ),
    "trailing comma": (lambda r: ("grid", _key(r) + "=" + _num(r) + ","), r"an empty value in '.*'"),
    "repeated value": (
        lambda r: ("grid", (lambda k, v: f"{k}={v},{_num(r)},{v}")(_key(r), _num(r))),
        r"--grid [a-j.]+: the value '-?[0-9.]+' is given twice",
    ),
    "unbalanced bracket": (lambda r: ("grid", _key(r) + "=[" + _num(r) + ", 1"), r"--grid: unbalanced brackets in '"),
    "closing bracket": (lambda r: ("grid", _key(r) + "=" + _num(r) + "]"), r"--grid: unbalanced brackets in '"),
    "non-finite grid value": (
        lambda r: ("grid", _key(r) + "=1," + str(r.choice(["inf", "nan", "-inf"]))),
        r"values must be finite",
    ),
    "negative layout": (
        lambda r: ("grid", f"layout=own,{-int(r.integers(1, 9))}"),
        r"--grid layout: a value is 'own' or a layout number >= 0, got '-[0-9]'",
    ),
    "fractional layout": (
        lambda r: ("grid", f"layout={r.uniform(0.1, 0.9):.2f}"),
        r"a value is 'own' or a layout number",
    ),
    "random without ':'": (
        lambda r: ("random", _key(r) + "=" + _num(r)),
        r"--random [a-j.]+: needs one range lo:hi, got '",
    ),
    "random with two ':'": (lambda r: ("random", _key(r) + "=0:1:2"), r"needs one range lo:hi, got '0:1:2'"),
    "random lo not a number": (
        lambda r: ("random", _key(r) + "=" + "".join(r.choice(list(_WORD), 3)) + ":1"),
        r"--random [a-j.]+: '[a-j]+' is not a number \(KEY=lo:hi\)",
    ),
    "random hi empty": (lambda r: ("random", _key(r) + "=0:"), r"'' is not a number \(KEY=lo:hi\)"),
    "random lo >= hi": (
        lambda r: ("random", (lambda a: f"{_key(r)}={a + r.uniform(0, 3):.3f}:{a:.3f}")(r.uniform(-5, 5))),
        r"--random [a-j.]+: needs lo < hi, got ",
    ),
    "random infinite": (lambda r: ("random", _key(r) + "=0:inf"), r"the range must be finite, got 'inf'"),
    "random layout": (
        lambda r: ("random", f"{r.choice(['layout', 'controller'])}=0:3"),
        r"--random: '(layout|controller)' takes no number range; give its values with --grid",
    ),
}


@pytest.mark.parametrize("kind", sorted(BAD_SPECS))
def test_every_kind_of_bad_spec_is_refused_with_its_message(kind):
    """A seeded family: 25 specs of each kind, each refused with the kind's own message."""
    make, message = BAD_SPECS[kind]
    rng = np.random.default_rng([16, sorted(BAD_SPECS).index(kind)])
    for _ in range(25):
        flag, spec = make(rng)
        parse = parse_grid if flag == "grid" else parse_random
        with pytest.raises(ValueError, match=message):
            parse(spec)


def test_good_specs_read_back_their_values():
    rng = np.random.default_rng(7)
    for _ in range(50):
        key = _key(rng)
        values = sorted({round(float(v), 3) for v in rng.uniform(-5, 5, rng.integers(1, 6))})
        axis = parse_grid(f"{key}={','.join(f'{v:g}' for v in values)}")
        assert axis.key == key and list(axis.values) == values and not axis.random
        lo, hi = sorted(float(v) for v in rng.uniform(-5, 5, 2))
        rand = parse_random(f"{key}={lo!r}:{hi!r}")
        assert (rand.low, rand.high) == (lo, hi) and rand.random
    assert parse_grid("bounds.x_m=[0, 5],[0, 6]").values == ([0, 5], [0, 6])
    assert parse_grid("controller=tsp,greedy").values == ("tsp", "greedy")
    assert parse_grid("layout=own,0,3").values == ("own", 0, 3)


@pytest.mark.parametrize(
    ("grid", "ranges", "samples", "message"),
    [
        ([], [], None, "name what to sweep: --grid KEY=v1,v2,... or --random KEY=lo:hi --samples N"),
        (["a.b=1,2", "a.b=3"], [], None, "the key 'a.b' is swept twice; give it once"),
        (["a.b=1,2"], ["a.b=0:1"], 3, "the key 'a.b' is swept twice; give it once"),
        ([], ["a.b=0:1"], None, "--random needs --samples N (how many points to draw)"),
        (["a.b=1,2"], [], 4, "--samples is for --random KEY=lo:hi; a grid's points are its combinations"),
        ([], ["a.b=0:1"], 0, "--samples must be a whole number >= 1, got 0"),
        (
            [f"s{i}.k={','.join(str(v) for v in range(11))}" for i in range(5)],
            [],
            None,
            f"the sweep makes 161051 cases, more than {MAX_CASES}; use fewer values or samples",
        ),
    ],
)
def test_a_sweep_that_cannot_be_made_says_why(grid, ranges, samples, message):
    with pytest.raises(ValueError, match=re.escape(message)):
        sweep_points(grid, ranges, samples)


def test_grid_points_are_every_combination_and_random_points_are_seeded_in_range():
    _, points = sweep_points(["a.b=1,2,3", "layout=own,0"])
    assert points == [{"a.b": v, "layout": lay} for v in (1, 2, 3) for lay in ("own", 0)]
    _, one = sweep_points(["layout=own,0"], ["a.b=-1:2", "c.d=10:20"], samples=40, seed=5)
    _, two = sweep_points(["layout=own,0"], ["a.b=-1:2", "c.d=10:20"], samples=40, seed=5)
    _, other = sweep_points(["layout=own,0"], ["a.b=-1:2", "c.d=10:20"], samples=40, seed=6)
    assert one == two and one != other and len(one) == 80
    ab, cd = np.array([p["a.b"] for p in one]), np.array([p["c.d"] for p in one])
    assert ab.min() >= -1 and ab.max() < 2 and cd.min() >= 10 and cd.max() < 20
    assert ab.std() > 0.5  # spread over the range, not one value


def test_a_bad_key_or_value_is_refused_before_anything_flies():
    from sandbox.scenario import ScenarioError

    with pytest.raises(ScenarioError, match=r"heat\.no_such_key"):
        run_sweep("wall", ["heat.no_such_key=1,2"], duration_s=1.0)
    with pytest.raises(ValueError, match="unknown controller 'warp'"):
        run_sweep("wall", ["controller=hover,warp"], duration_s=1.0)


# --- a failing case is a FAILED row -------------------------------------------------------------


def _broken_controller(tmp_path) -> str:
    path = tmp_path / "broken.py"
    path.write_text(
        textwrap.dedent(
            """
            class Broken:
                info = {}

                def __init__(self, settings=None):
                    raise RuntimeError("this controller cannot be built")

                def reset(self, scenario):
                    pass

                def act(self, obs):
                    pass
            """
        )
    )
    return f"{path}:Broken"


def test_a_failing_case_is_a_failed_row_and_the_others_fly(tmp_path, capsys):
    from sandbox.cli import main

    broken = _broken_controller(tmp_path)
    out = tmp_path / "sw"
    status = main(
        ["sweep", "wall", "--grid", f"controller=hover,{broken}", "--duration", "1", "--quiet", "--out", str(out)]
    )
    err = capsys.readouterr().err
    assert status == 1
    assert "recon sweep: 1 of 2 cases FAILED (0 their verdict, 1 raised; see" in err
    rows = json.loads((out / "sweep.json").read_text())["rows"]
    assert [r["status"] for r in rows] == ["ok", "error"] and [r["failed"] for r in rows] == [False, True]
    assert rows[1]["error"] == "RuntimeError: this controller cannot be built" and rows[1]["metrics"] == {}
    assert np.isfinite(rows[0]["metrics"]["J"])
    table = (out / "sweep.md").read_text()
    assert "| FAILED (error: RuntimeError: this controller cannot be built) | - |" in table
    assert "1 of 2 cases passed, 1 FAILED." in table
    assert (out / "sweep.png").stat().st_size > 0


def test_the_heat_map_marks_failed_cells_and_never_draws_them_as_values(tmp_path):
    from sandbox.compare import RunRecord
    from sandbox.plots.sweep import sweep_figure
    from sandbox.sweep import Sweep, SweepRow

    axes, points = sweep_points(["a.b=1,2", "c.d=3,4,5"])
    rows = []
    for i, p in enumerate(points):
        rec = RunRecord("sweep", "s", None, "c", [])
        if i == 4:
            rec.error = "RuntimeError: x"
        else:
            rec.metrics, rec.verdict = {"J": float(i)}, {"ok": True}
        rows.append(SweepRow(p, rec))
    sweep = Sweep(axes, rows, {"scenario": "s", "controller": "c"})
    fig = sweep_figure(sweep, "J")
    [ax] = [a for a in fig.axes if a.get_xlabel()]
    image = ax.get_images()[0].get_array()
    assert image.shape == (2, 3) and bool(image.mask[1, 1]) and image[0, 2] == 2.0
    texts = [t.get_text() for t in ax.texts]
    assert texts.count("FAILED") == 1 and "4" not in texts
    assert [r.value("failed") for r in rows] == [0, 0, 0, 0, 1, 0]


# --- progress -------------------------------------------------------------------------------------


class _Terminal(io.StringIO):
    def isatty(self):
        return True


def test_case_progress_is_a_bar_on_a_terminal_and_plain_lines_elsewhere():
    results = [Case(f"c{i}", _square, (float(i),)) for i in range(120)]
    done = SerialRunner().map(results)
    for total, expected in ((12, 12), (120, 10)):
        plain, tty = io.StringIO(), _Terminal()
        for stream in (plain, tty):
            bar = CaseProgress(stream)
            for i, r in enumerate(done[:total]):
                bar(i + 1, total, r)
        lines = plain.getvalue().splitlines()
        assert "\r" not in plain.getvalue() and len(lines) == expected
        assert lines[-1].startswith(f"[{total}/{total}]" if total == 12 else f"100% [{total}/{total}]")
        assert tty.getvalue().count("\r") == total and tty.getvalue().count("\n") == 1


# --- run folders claimed as `recon run` claims them ----------------------------------------------


def _live_pid():
    return subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)"])


def test_compare_save_runs_refuses_a_folder_with_a_run_unless_forced(tmp_path, capsys):
    from sandbox.cli import main

    out = tmp_path / "cmp"
    args = ["compare", "wall", "--controllers", "hover", "--duration", "1", "--save-runs", "--quiet", "--out", str(out)]
    assert main(args) == 0
    run_dir = out / "runs" / "wall" / "hover"
    first = (run_dir / "meta.json").read_text()
    capsys.readouterr()
    assert main(args) == 2
    err = [line for line in capsys.readouterr().err.splitlines() if "warning" not in line]  # the world check's
    assert err == [
        (
            f"recon: error: '{run_dir}' already holds a run (trajectory.npz, trajectory.csv, meta.json); pass --force "
            "to replace it (its log and figures are removed first), or choose another --out"
        )
    ]
    (run_dir / "trajectory.csv").write_text("stale")
    assert main([*args, "--force"]) == 0
    assert (run_dir / "trajectory.csv").read_text() != "stale" and (run_dir / "meta.json").read_text() != ""
    assert json.loads(first)["scenario"]["name"] == "wall"
    assert not (run_dir / ".recon.lock").exists()


def test_a_second_writer_is_refused_by_compare_and_reproduce_even_with_force(tmp_path, capsys):
    from sandbox.cli import main

    holder = _live_pid()
    try:
        cmp_dir = tmp_path / "cmp" / "runs" / "wall" / "hover"
        rep_dir = tmp_path / "rep" / "conglomerate"
        for d in (cmp_dir, rep_dir):
            d.mkdir(parents=True)
            (d / ".recon.lock").write_text(f"{holder.pid}\n")
        cmp = ["compare", "wall", "--controllers", "hover", "--duration", "1", "--save-runs", "--force", "--quiet"]
        for argv, d in (
            ([*cmp, "--out", str(tmp_path / "cmp")], cmp_dir),
            (["reproduce", "--duration", "1", "--quiet", "--force", "--out", str(tmp_path / "rep")], rep_dir),
        ):
            capsys.readouterr()
            assert main(argv) == 2
            err = [line for line in capsys.readouterr().err.splitlines() if "warning" not in line]
            assert err == [
                (
                    f"recon: error: another recon process (pid {holder.pid}) is writing into '{d}'; wait for it "
                    f"or choose another --out (remove {d / '.recon.lock'} if that process is gone)"
                )
            ]
            assert (d / ".recon.lock").read_text().strip() == str(holder.pid)  # the holder's lock is kept
            assert not (d / "meta.json").exists()
        assert not (tmp_path / "rep" / "claims.md").exists()  # refused before flying anything
    finally:
        holder.kill()
        holder.wait()


def test_reproduce_refuses_an_earlier_run_unless_forced(tmp_path):
    from sandbox.log import RunDirError
    from sandbox.reproduce import reproduce

    out = tmp_path / "rep"
    _, dirs = reproduce(out, controller="hover", duration_s=1.0, scenarios=("wall",))
    assert set(dirs) == {"wall"} and (out / "wall" / "meta.json").is_file()
    with pytest.raises(RunDirError, match=r"already holds a run .*pass --force to replace it"):
        reproduce(out, controller="hover", duration_s=1.0, scenarios=("wall",))
    (out / "wall" / "path.png").write_bytes(b"stale")
    _, dirs = reproduce(out, controller="hover", duration_s=1.0, scenarios=("wall",), force=True)
    assert (out / "wall" / "path.png").read_bytes() != b"stale" and not (out / "wall" / ".recon.lock").exists()


# --- the study of docs/paper-behaviour.md on the runner ------------------------------------------


def test_the_study_runs_its_points_as_cases_and_a_raising_point_is_failed_and_retried(tmp_path, monkeypatch, capsys):
    """sandbox.study.run_sweeps: every point not yet in the data file is a case; a point that
    raises is printed as FAILED and left out (the next run flies it again); the file ends in the
    sweeps' order."""
    from sandbox import study

    points = [study.Point("s", "conglomerate", f"p{i}", params={"heat.rate_factor": 0.01 * i}) for i in range(4)]
    monkeypatch.setattr(study, "SWEEPS", {"s": points})

    def fake_measure(p):
        if p.label == "p2":
            raise RuntimeError("the solver diverged")
        return {
            "scenario": p.scenario,
            "params": p.params,
            "nmpc": p.nmpc,
            "k_dec_scale": p.k_dec_scale,
            "duration_s": p.duration_s,
            "label": p.label,
            "escape_s": 10.0 * int(p.label[1]),
        }

    monkeypatch.setattr(study, "measure", fake_measure)
    data = tmp_path / "study.json"
    assert study.run_sweeps(["s"], data) == 1
    out = capsys.readouterr().out
    assert "[3/4] s: p2 #2: FAILED (RuntimeError: the solver diverged)" in out
    assert [r["label"] for r in json.loads(data.read_text())] == ["p0", "p1", "p3"]
    flown = []

    def healed(p):
        flown.append(p.label)
        return {**fake_measure(dataclasses.replace(p, label="p0")), "label": p.label}

    monkeypatch.setattr(study, "measure", healed)
    assert study.run_sweeps(["s"], data) == 0  # only p2 is flown again, and lands in its place
    assert flown == ["p2"] and [r["label"] for r in json.loads(data.read_text())] == ["p0", "p1", "p2", "p3"]


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["--grid", "heat.rate_factor=0.1,,0.2"], "--grid heat.rate_factor: an empty value in '0.1,,0.2'"),
        (["--random", "heat.rate_factor=0.2:0.1", "--samples", "3"], "needs lo < hi, got 0.2:0.1"),
        (["--random", "heat.rate_factor=0:1"], "--random needs --samples N"),
        (["--grid", "heat.no_such=1,2"], "heat.no_such"),
        (["--grid", "heat.rate_factor=0.1", "--metric", "speed"], "unknown metric 'speed'; choose one of: J, "),
        (["--grid", "heat.rate_factor=0.1", "--jobs", "0"], "--jobs must be in [1, 1024], got 0"),
        (["--grid", "heat.rate_factor=0.1", "--scheduler", "nowhere"], "--scheduler needs an address like tcp://"),
        ([], "name what to sweep: --grid KEY=v1,v2,... or --random KEY=lo:hi --samples N"),
    ],
)
def test_recon_sweep_turns_a_bad_spec_into_one_line_and_status_2(argv, message, tmp_path, capsys):
    from sandbox.cli import main

    assert main(["sweep", "wall", "--out", str(tmp_path / "sw"), *argv]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("recon: error: ") and message in err
    assert not (tmp_path / "sw" / "sweep.json").exists()


def test_a_local_cluster_that_does_not_start_in_the_background_is_one_line_and_status_2(tmp_path, capsys, monkeypatch):
    """`--jobs N` starts the cluster while the command loads its cases: a cluster that cannot
    start is said when the cases are ready, as one line (RunnerError), never a traceback."""
    distributed = pytest.importorskip("distributed")
    from sandbox.cli import main
    from sandbox.sweep import DaskRunner, RunnerError

    def no_cluster(**kwargs):
        raise OSError("no free port on 127.0.0.1")

    monkeypatch.setattr(distributed, "LocalCluster", no_cluster)
    runner = DaskRunner(n_workers=2, background=True)
    with pytest.raises(
        RunnerError, match=r"^the local Dask cluster did not start: OSError: no free port on 127\.0\.0\.1$"
    ):
        runner.map([Case("a", _square, (1.0,))])
    runner.close()
    for argv in (
        ["compare", "wall", "--controllers", "hover", "--duration", "1", "--jobs", "2"],
        [
            "sweep",
            "wall",
            "--controller",
            "hover",
            "--grid",
            "heat.rate_factor=0.1,0.2",
            "--duration",
            "1",
            "--jobs",
            "2",
        ],
    ):
        assert main([*argv, "--out", str(tmp_path / argv[0])]) == 2
        err = capsys.readouterr().err  # after the world check's warnings about wall's POIs, if any
        assert "Traceback" not in err
        assert (
            err.splitlines()[-1]
            == "recon: error: the local Dask cluster did not start: OSError: no free port on 127.0.0.1"
        )
        assert err.count("recon: error") == 1


def test_an_existing_scheduler_runs_the_cases_in_order_and_is_left_running():
    """`--scheduler ADDR`: the runner connects as a client, sends the cases as its workers free up
    (their number asked again as cases finish), returns them in order and leaves the cluster."""
    pytest.importorskip("distributed")
    from distributed import Client, LocalCluster

    from sandbox.sweep import DaskRunner

    with LocalCluster(
        n_workers=2, threads_per_worker=1, processes=False, protocol="tcp://", host="127.0.0.1", dashboard_address=":0"
    ) as cl:
        runner = DaskRunner(scheduler=cl.scheduler_address)
        assert runner.description == f"dask scheduler {cl.scheduler_address}, 2 workers"
        cases = [Case(f"c{i}", _boom if i == 3 else _square, (float(i),), kind="sq") for i in range(7)]
        results = runner.map(cases)
        runner.close()
        assert [r.label for r in results] == [c.label for c in cases]
        assert [r.value for r in results] == [0.0, 1.0, 4.0, None, 16.0, 25.0, 36.0]
        assert results[3].error == "ValueError: case 3.0 cannot be flown"
        assert runner.last_timing is not None and runner.last_timing.startup_s == 0.0
        with Client(cl) as still:  # the cluster outlives the runner
            assert len(still.scheduler_info()["workers"]) == 2
