"""Benchmark batch grading: N generated lesson-3 submissions, serial against `--jobs J`.

    python -m sandbox.grading.benchmark --n 20 --jobs 2

Builds N submissions in a temporary folder from the lesson's solution (the solution, the
exported stub, and plausible wrong edits, in turn), grades them with one worker, then with J,
and prints both wall times, their ratio, the machine's load average, and whether the two
gradebooks agree score for score. Figures belong in docs/instructors.md, not in tests.
"""

from __future__ import annotations

import argparse
import os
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


def _children_cpu_s() -> float:
    import resource

    ru = resource.getrusage(resource.RUSAGE_CHILDREN)
    return ru.ru_utime + ru.ru_stime


def main(argv=None) -> int:
    from sandbox.grading.batch import find_submissions, grade_batch, gradebook_rows
    from sandbox.grading.isolation import Limits

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=20, help="submissions (default 20)")
    ap.add_argument("--jobs", type=int, default=2, help="parallel workers of the second run (default 2)")
    args = ap.parse_args(argv)
    with tempfile.TemporaryDirectory(prefix="recon-grade-bench-") as tmp:
        subs = find_submissions(make_submissions(Path(tmp), args.n))
        results = {}
        for jobs in (1, args.jobs):
            load = os.getloadavg()[0]
            cpu0 = _children_cpu_s()
            t0 = time.perf_counter()
            reports = grade_batch(subs, jobs=jobs, limits=Limits())
            results[jobs] = (time.perf_counter() - t0, load, gradebook_rows(reports)[1])
            print(
                f"jobs {jobs}: {results[jobs][0]:.1f} s for {args.n} submissions, children's CPU "
                f"{_children_cpu_s() - cpu0:.1f} s (load average {load:.1f} at the start)",
                flush=True,
            )
    serial, parallel = results[1][0], results[args.jobs][0]
    same = [(r["student"], r["points"]) for r in results[1][2]] == [
        (r["student"], r["points"]) for r in results[args.jobs][2]
    ]
    print(
        f"ratio jobs {args.jobs} / serial: {parallel / serial:.2f}; gradebooks {'agree' if same else 'DIFFER'} "
        f"score for score; {os.cpu_count()} cores"
    )
    return 0 if same else 1


if __name__ == "__main__":
    raise SystemExit(main())
