"""Benchmark batch grading: N generated lesson-3 submissions, serial against `--jobs J`.

    python -m sandbox.grading.benchmark --n 20 --jobs 2

Builds N submissions in a temporary folder from the lesson's solution (the solution, the
exported stub, and plausible wrong edits, in turn), grades them with one worker, then with J,
R times interleaved (`--repeat`, default 3: on a shared machine the load changes between runs),
and prints each run's wall time (the gradebook CSV written included), CPU seconds (the
children's, as their servers reaped them; the servers' start-ups; the grader's), load average
and the cores the children got (their CPU seconds per second of the run, and per second of
each child's life: on a shared machine the load average does not say how the load falls on
the cores, this does), then the median and spread of each, the ratio of the medians, and whether every
gradebook CSV agrees score for score. `--profile` adds, for each run, where its wall time went
(`timing`: per phase, count, wall and CPU seconds; how long 0, 1, 2... children were alive; the
first child, the tail). Figures belong in docs/instructors.md, not in tests.
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

#: Plausible wrong edits of lesson 3's solution (old, new), applied one per submission.
EDITS = [
    ("Ad @ X[:, :N]", "Ad.T @ X[:, :N]"),
    (" + np.outer(c, np.ones(N))", ""),
    ("+ Bd @ U", "- Bd @ U"),
    ("L.T @ err[:, N]", "L @ err[:, N]"),
    ("(U - np.outer(u_ref, np.ones(N)))", "U"),
]


def make_submissions(root: Path, n: int) -> list[Path]:
    from sandbox.grading.export import LESSONS_DIR
    from sandbox.grading.regions import student_version

    solution = (LESSONS_DIR / "03_linear_mpc.py").read_text()
    variants = [solution, student_version(solution)] + [solution.replace(a, b, 1) for a, b in EDITS]
    paths = []
    for i in range(n):
        folder = root / f"student{i:03d}"
        folder.mkdir(parents=True)
        path = folder / "03_linear_mpc.py"
        path.write_text(variants[i % len(variants)])
        paths.append(path)
    return paths


def _cpu_s(who: int) -> float:
    import resource

    ru = resource.getrusage(who)
    return ru.ru_utime + ru.ru_stime


def _say(text: str) -> None:
    """One line of the benchmark's report on stdout (a command-line tool: printing is its job)."""
    sys.stdout.write(text + "\n")
    sys.stdout.flush()


def _median(xs: list[float]) -> float:
    s = sorted(xs)
    return s[len(s) // 2] if len(s) % 2 else 0.5 * (s[len(s) // 2 - 1] + s[len(s) // 2])


def _csv_scores(path: Path) -> list[tuple[str, ...]]:
    """Each row of a gradebook CSV without its timing column (seconds): what must agree."""
    import csv

    with open(path, newline="") as fh:
        return [tuple(v for k, v in row.items() if k != "seconds") for row in csv.DictReader(fh)]


def _grade_once(subs, jobs: int, out: Path) -> dict:
    """One batch with `jobs` workers and its gradebook CSV at `out`: wall seconds, the load at
    the start, CPU seconds of the grader (the judging) and of the children (as their servers
    reaped them: a copied server is not the grader's child, so the grader's own rusage of its
    children misses it and its children) and of the servers' start-ups, the CSV's rows, and
    the timing recording (`timing`)."""
    import resource

    from sandbox.grading import isolation, timing
    from sandbox.grading.batch import grade_batch, write_gradebook

    load = os.getloadavg()[0]
    cpu_self = _cpu_s(resource.RUSAGE_SELF)
    with timing.recording() as rec:
        t0 = time.perf_counter()
        reports = grade_batch(subs, jobs=jobs, limits=isolation.Limits())
        with timing.span("", "gradebook"):
            write_gradebook(reports, out)
        wall = time.perf_counter() - t0
    isolation.shutdown_servers()  # each run starts its own servers; their CPU is counted once reaped
    phases = rec.phases()
    return {
        "wall": wall,
        "load": load,
        "parent_cpu": _cpu_s(resource.RUSAGE_SELF) - cpu_self,
        "children_cpu": phases.get("collect", (0, 0.0, None))[2] or 0.0,
        "children_wall": phases.get("collect", (0, 0.0, None))[1],
        "servers_cpu": phases.get("server start", (0, 0.0, None))[2] or 0.0,
        "scores": _csv_scores(out),
        "profile": rec,
    }


def _profile_lines(rec, wall: float, jobs: int) -> list[str]:
    """Where one run's wall time went (see `timing`)."""
    lines = [f"  {'phase':<16}{'count':>6}{'wall s':>9}{'CPU s':>8}"]
    for phase, (n, phase_wall, cpu) in rec.phases().items():
        cpu_text = f"{cpu:8.1f}" if cpu is not None else f"{'-':>8}"
        lines.append(f"  {phase:<16}{n:>6}{phase_wall:>9.1f}{cpu_text}")
    end = rec.started_s + wall
    alive = rec.concurrency("collect", until_s=end)
    lines.append(
        "  children alive: "
        + ", ".join(f"{k} for {alive[k]:.1f} s" for k in sorted(alive))
        + f" (of {wall:.1f} s; {jobs} worker(s))"
    )
    starts = sorted(e.start_s for e in rec.events if e.phase == "collect")
    ends = sorted(e.start_s + e.wall_s for e in rec.events if e.phase == "collect")
    if ends:
        # the start (no child until a server is ready) and the tail (the last child alone, once
        # the other worker has nothing left to take): what no ordering of the middle fills
        alone = ends[-1] - ends[-2] if len(ends) > 1 else ends[-1] - starts[-1]
        lines.append(
            f"  first child after {starts[0] - rec.started_s:.1f} s; the last child alone for the last "
            f"{alone:.1f} s; after the last child's end {end - ends[-1]:.1f} s"
        )
    per_sub: dict[str, float] = {}
    for e in rec.events:
        if e.phase == "collect":
            per_sub[e.who] = per_sub.get(e.who, 0.0) + e.wall_s
    times = sorted(per_sub.values(), reverse=True)
    if times:
        lines.append(
            f"  per submission (collect): longest {times[0]:.2f} s, shortest {times[-1]:.2f} s, "
            f"sum {sum(times):.1f} s over {len(times)}"
        )
    return lines


def main(argv=None) -> int:
    from sandbox.grading.batch import find_submissions

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=20, help="submissions (default 20)")
    ap.add_argument("--jobs", type=int, default=2, help="parallel workers of the second run (default 2)")
    ap.add_argument(
        "--repeat", type=int, default=3, help="repetitions of each, interleaved serial / parallel (default 3)"
    )
    ap.add_argument(
        "--profile", action="store_true", help="print where each run's wall time went (phases, children alive)"
    )
    args = ap.parse_args(argv)
    if args.n < 1 or args.jobs < 2 or args.repeat < 1:
        ap.error("--n and --repeat must be at least 1, --jobs at least 2")
    runs: dict[int, list[dict]] = {1: [], args.jobs: []}
    with tempfile.TemporaryDirectory(prefix="recon-grade-bench-") as tmp:
        subs = find_submissions(make_submissions(Path(tmp), args.n))
        for rep in range(args.repeat):
            for jobs in (1, args.jobs):  # interleaved: a change of the machine's load hits both
                r = _grade_once(subs, jobs, Path(tmp) / f"gradebook-{rep}-{jobs}.csv")
                runs[jobs].append(r)
                _say(
                    f"run {rep + 1}, jobs {jobs}: {r['wall']:.1f} s for {args.n} submissions; CPU: children "
                    f"{r['children_cpu']:.1f} s, servers' start {r['servers_cpu']:.1f} s, grader "
                    f"{r['parent_cpu']:.1f} s (load average {r['load']:.1f} at the start); the children had "
                    f"{r['children_cpu'] / r['wall']:.2f} cores on average, "
                    f"{r['children_cpu'] / max(r['children_wall'], 1e-9):.2f} each"
                )
                if args.profile:
                    for line in _profile_lines(r["profile"], r["wall"], jobs):
                        _say(line)
    serial, parallel = runs[1], runs[args.jobs]
    same = all(r["scores"] == serial[0]["scores"] for r in serial + parallel)
    for jobs, rs in runs.items():
        walls = [r["wall"] for r in rs]
        _say(
            f"jobs {jobs}: median {_median(walls):.1f} s (min {min(walls):.1f}, max {max(walls):.1f}) over "
            f"{len(rs)} runs; load {min(r['load'] for r in rs):.1f}-{max(r['load'] for r in rs):.1f}"
        )
    pairs = [p["wall"] / s["wall"] for s, p in zip(serial, parallel, strict=True)]
    ratio = _median([r["wall"] for r in parallel]) / _median([r["wall"] for r in serial])
    _say(
        f"ratio jobs {args.jobs} / serial: {ratio:.2f} (medians; run by run "
        f"{', '.join(f'{x:.2f}' for x in pairs)}); gradebooks "
        f"{'agree' if same else 'DIFFER'} score for score (CSV) over all runs; {os.cpu_count()} cores"
    )
    return 0 if same else 1


if __name__ == "__main__":
    raise SystemExit(main())
