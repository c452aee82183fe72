"""Batch grading: student ids, one record per submission (a syntax error too), the gradebook, the
command line's exit statuses. Lesson 8's graders are used: their children start in about a second."""

import csv
import json
import random
from pathlib import Path

import pytest

from sandbox.cli import main
from sandbox.grading.batch import (
    find_submissions,
    grade_batch,
    gradebook_rows,
    gradescope_results,
    student_id_for,
    write_gradebook,
)
from sandbox.grading.export import LESSONS_DIR
from sandbox.grading.isolation import Limits
from sandbox.grading.regions import student_version

SOLUTION = (LESSONS_DIR / "08_arena.py").read_text()
LIMITS = Limits(wall_s=20.0)


def course(tmp_path: Path) -> Path:
    """submissions/<student>/08_arena.py: a solution, a stub, a wrong answer, a syntax error."""
    root = tmp_path / "submissions"
    files = {
        "ada": SOLUTION,
        "ben": student_version(SOLUTION),
        "cy": SOLUTION.replace("if armed and d < radius_m:", "if armed and d <= radius_m:"),
        "dee": SOLUTION.replace("def l_max_auto(", "def l_max_auto(("),
    }
    for who, text in files.items():
        (root / who).mkdir(parents=True)
        (root / who / "08_arena.py").write_text(text)
    return root


def test_student_ids_come_from_the_folder_or_the_file(tmp_path):
    assert student_id_for(Path("submissions/alice/03_linear_mpc.py")) == "alice"
    assert student_id_for(Path("submissions/alice.py"), "file") == "alice"
    assert student_id_for(Path("x/alice.py"), "auto", siblings=3) == "alice"  # several in one folder: the stem
    with pytest.raises(ValueError, match="folder, file"):
        student_id_for(Path("a.py"), "email")
    root = course(tmp_path)
    subs = find_submissions([root])
    assert [s.student_id for s in subs] == ["ada", "ben", "cy", "dee"]
    flat = tmp_path / "flat"
    flat.mkdir()
    for who in ("p", "q"):
        (flat / f"{who}.py").write_text(SOLUTION)
    assert [s.student_id for s in find_submissions(sorted(flat.iterdir()))] == ["p", "q"]
    with pytest.raises(ValueError, match="names one submission"):
        find_submissions(sorted(flat.iterdir()), student_id="x")
    with pytest.raises(ValueError, match="not found"):
        find_submissions([tmp_path / "nope.py"])


def test_every_submission_gets_a_record_and_a_gradebook_row(tmp_path):
    subs = find_submissions([course(tmp_path)])
    seen = []
    reports = grade_batch(subs, jobs=2, limits=LIMITS, progress=lambda d, t, r: seen.append((d, t, r.student_id)))
    assert [r.student_id for r in reports] == ["ada", "ben", "cy", "dee"]  # input order, whatever finished first
    assert sorted(d for d, _, _ in seen) == [1, 2, 3, 4] and all(t == 4 for _, t, _ in seen)
    by = {r.student_id: r for r in reports}
    assert (by["ada"].score, by["ada"].status) == (3, "pass")
    assert by["ben"].score == 0 and by["ben"].status == "fail" and by["ben"].ran
    assert {e.status for e in by["ben"].results} == {"not_done"}
    assert by["cy"].score == 1 and [e.name for e in by["cy"].results if not e.passed] == ["visit_starts"]
    assert by["dee"].status == "syntax" and not by["dee"].ran and "08_arena.py:" in by["dee"].results[0].error
    header, _rows = gradebook_rows(reports)
    assert header[:4] == ["student", "lesson", "l_max_auto", "visit_starts"]
    path = write_gradebook(reports, tmp_path / "book.csv")
    table = list(csv.DictReader(path.open()))
    assert [(r["student"], r["l_max_auto"], r["visit_starts"], r["points"], r["max"], r["status"]) for r in table] == [
        ("ada", "1", "2", "3", "3", "pass"),
        ("ben", "0", "0", "0", "3", "fail"),
        ("cy", "1", "0", "1", "3", "fail"),
        ("dee", "0", "0", "0", "3", "syntax"),
    ]
    assert "visit_starts" in table[2]["reason"] and float(table[0]["seconds"]) > 0
    gs = gradescope_results(by["cy"])
    assert gs["score"] == 1 and gs["max_score"] == 3 and [t["status"] for t in gs["tests"]] == ["passed", "failed"]


@pytest.mark.slow
def test_cli_batch_records_gradebook_and_exit_status(tmp_path, capsys):
    root = course(tmp_path)
    out = tmp_path / "out"
    code = main(
        ["grade", *map(str, sorted(root.glob("*/08_arena.py"))), "-j", "2", "--out", str(out), "--time-limit", "20"]
    )
    captured = capsys.readouterr()
    assert code == 3  # dee's file does not parse: a submission did not run
    assert captured.err.count("[") >= 4 and "[4/4]" in captured.err  # one progress line per submission
    records = sorted(out.glob("*.json"))
    assert [p.name for p in records] == [
        "ada__08_arena.json",
        "ben__08_arena.json",
        "cy__08_arena.json",
        "dee__08_arena.json",
    ]
    dee = json.loads(records[3].read_text())
    assert dee["student"] == "dee" and dee["status"] == "syntax" and dee["score"] == 0
    assert (out / "gradebook.csv").is_file() and "4 submissions: 1 full marks, 1 did not run" in captured.out
    # without the broken file: everyone ran, some lost points -> 1; a single full-marks file -> 0
    assert main(["grade", str(root / "ada"), str(root / "cy"), "--time-limit", "20"]) == 1
    capsys.readouterr()
    assert main(["grade", str(root / "ada" / "08_arena.py"), "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["student"] == "ada"
    assert main(["grade", str(root / "ada" / "08_arena.py"), "--time-limit", "-1"]) == 2
    assert main(["grade", str(root / "ada" / "08_arena.py"), "--jobs", "0"]) == 2
    assert main(["grade", str(root), "--gradescope", str(tmp_path / "r.json")]) == 2  # needs a single submission
    assert main(["grade", str(root / "cy" / "08_arena.py"), "--gradescope", str(tmp_path / "r.json")]) == 1
    assert json.loads((tmp_path / "r.json").read_text())["score"] == 1


def test_a_notebook_is_graded_like_its_py(tmp_path):
    """The .ipynb's code cells are joined as py:percent cells; markdown and magics are dropped."""
    cells = [{"cell_type": "markdown", "source": ["# lesson 8\n"], "metadata": {}}]
    for i, chunk in enumerate(SOLUTION.split("\n# %%")):
        chunk = chunk if i == 0 else "# %%" + chunk  # each cell keeps its marker line
        cells.append(
            {
                "cell_type": "code",
                "source": chunk.splitlines(keepends=True),
                "metadata": {},
                "outputs": [],
                "execution_count": None,
            }
        )
    cells.append(
        {
            "cell_type": "code",
            "source": ["%matplotlib inline\n"],
            "metadata": {},
            "outputs": [],
            "execution_count": None,
        }
    )
    nb = tmp_path / "ada" / "08_arena.ipynb"
    nb.parent.mkdir()
    nb.write_text(json.dumps({"cells": cells, "metadata": {}, "nbformat": 4, "nbformat_minor": 5}))
    (report,) = grade_batch(find_submissions([nb]), limits=LIMITS)
    assert report.student_id == "ada" and report.score == report.max_score == 3, report.text()


def test_a_renamed_function_is_missing_and_broken_markers_do_not_stop_grading(tmp_path):
    text = SOLUTION.replace("def visit_starts(", "def visit_start(").replace("# END EXERCISE", "#END EXERCISE", 1)
    (tmp_path / "eve").mkdir()
    (tmp_path / "eve" / "08_arena.py").write_text(text)
    (report,) = grade_batch(find_submissions([tmp_path / "eve"]), limits=LIMITS)
    by = {e.name: e for e in report.results}
    assert by["l_max_auto"].passed  # the markers are malformed, the function is still graded
    assert by["visit_starts"].status == "missing" and "do not rename it" in by["visit_starts"].error
    assert any("exercise markers" in p for p in report.problems) and report.ran and report.status == "fail"


#: Plausible wrong edits of lesson 8's solution (old, new): each loses one exercise.
WRONG_EDITS = [
    ("if armed and d < radius_m:", "if armed and d <= radius_m:"),
    ("elif not armed and d > rearm_m:", "elif not armed and d > radius_m:"),
    ("starts, armed = [], True", "starts, armed = [], False"),
    ("np.maximum(xy[:, 0], lx - xy[:, 0])", "np.minimum(xy[:, 0], lx - xy[:, 0])"),
    ("np.hypot(dx, dy)", "dx + dy"),
    ("lx, ly = map_size_m", "ly, lx = map_size_m"),
]


def seeded_course(root: Path, seed: int, n: int) -> dict[str, str]:
    """n submissions drawn with the seed: correct, stub or wrong (one edit of WRONG_EDITS);
    returns each student's kind."""
    rng = random.Random(seed)
    kinds = {}
    for i in range(n):
        kind = ("correct", "stub", "wrong")[i % 3] if i < 3 else rng.choice(("correct", "stub", "wrong"))
        text = SOLUTION if kind == "correct" else student_version(SOLUTION) if kind == "stub" else None
        if text is None:
            old, new = rng.choice(WRONG_EDITS)
            assert old in SOLUTION
            text = SOLUTION.replace(old, new, 1)
        who = f"s{i:02d}_{rng.randrange(1000):03d}"
        (root / who).mkdir(parents=True)
        (root / who / "08_arena.py").write_text(text)
        kinds[who] = kind
    return kinds


@pytest.mark.slow
def test_parallel_scores_equal_serial_scores_on_a_seeded_family(tmp_path):
    """-j 2 (two grading servers, children forked in parallel) gives the serial gradebook, cell
    for cell, and those are the right scores: correct full marks, stub 0, wrong short."""
    kinds = seeded_course(tmp_path / "subs", seed=13, n=7)
    subs = find_submissions([tmp_path / "subs"])
    books = {}
    for jobs in (1, 2):
        header, rows = gradebook_rows(grade_batch(subs, jobs=jobs, limits=LIMITS))
        books[jobs] = [{k: row.get(k) for k in header if k not in ("seconds", "file")} for row in rows]
    assert books[2] == books[1]
    for row in books[1]:
        kind = kinds[row["student"]]
        if kind == "correct":
            assert row["points"] == row["max"] == 3 and row["status"] == "pass", row
        elif kind == "stub":
            assert row["points"] == 0 and row["status"] == "fail", row
        else:
            assert 0 < row["points"] < row["max"] and row["status"] == "fail", row


def test_a_server_forks_each_submission_from_a_clean_state(tmp_path):
    """Two submissions in a row on one grading server: the first patches NumPy and the library
    at import, the second (the solution) still gets full marks; the server is the same one."""
    from sandbox.grading import isolation

    patched = SOLUTION.replace(
        'LESSON_ID = "08_arena"',
        'LESSON_ID = "08_arena"\n\n\nclass _Patch:\n    import numpy\n    import sandbox.metrics\n'
        "    numpy.hypot = numpy.add\n    numpy.maximum = numpy.minimum\n"
        "    sandbox.metrics.visit_starts = lambda *a, **k: []\n",
        1,
    )
    for who, text in (("mallory", patched), ("ada", SOLUTION)):
        (tmp_path / who).mkdir()
        (tmp_path / who / "08_arena.py").write_text(text)
    isolation.shutdown_servers()
    servers = []
    reports = []
    for who in ("mallory", "ada"):
        (report,) = grade_batch(find_submissions([tmp_path / who]), jobs=1, limits=LIMITS)
        reports.append(report)
        servers.append([s.pid for s in isolation._IDLE if s.lesson_id == "08_arena"])
    assert servers[0] == servers[1] and len(servers[0]) == 1  # one server served both
    assert reports[0].score < reports[0].max_score  # the patched NumPy broke its own answers...
    assert reports[1].score == reports[1].max_score, reports[1].text()  # ...not the next child's


def _record(report) -> list:
    return [
        (e.name, e.status, e.earned, e.error, [(p.name, p.passed, p.detail) for p in e.probes]) for e in report.results
    ] + [report.status, report.score, report.problems]


def test_the_last_submissions_one_child_per_exercise_get_the_one_child_records(tmp_path):
    """With two workers the last two submissions are graded one exercise per child (so the
    workers finish together): their records equal those of one child per submission, for a
    right, a wrong, a stub and an exit in the first exercise, and each had two children."""
    from sandbox.grading import timing
    from sandbox.grading.batch import grade_one

    texts = {
        "a_right": SOLUTION,
        "b_wrong": SOLUTION.replace(*WRONG_EDITS[3], 1),
        "c_stub": student_version(SOLUTION),
        "d_exits": SOLUTION.replace(
            "    # BEGIN EXERCISE l_max_auto\n", "    # BEGIN EXERCISE l_max_auto\n    __import__('os')._exit(0)\n", 1
        ),
    }
    for who, text in texts.items():
        (tmp_path / who).mkdir()
        (tmp_path / who / "08_arena.py").write_text(text)
    subs = find_submissions([tmp_path])
    for pair in ((0, 1), (2, 3)):  # each pair last in a batch of two workers
        chosen = [subs[i] for i in pair]
        with timing.recording() as rec:
            batch = grade_batch(chosen, jobs=2, limits=LIMITS)
        children = {}
        for e in rec.events:
            if e.phase == "collect":
                children[e.who] = children.get(e.who, 0) + 1
        assert all(n >= 2 for n in children.values()) and len(children) == 2, children
        for sub, report in zip(chosen, batch, strict=True):
            assert _record(report) == _record(grade_one(sub, LIMITS)), sub.student_id
    by = {r.student_id: r for r in grade_batch(subs, jobs=2, limits=LIMITS)}
    assert by["a_right"].score == 3 and by["c_stub"].score == 0
    assert by["d_exits"].results[0].status == "exit" and by["d_exits"].results[1].passed
