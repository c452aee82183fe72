"""Where a batch's time goes (`timing`, the benchmark's --profile): the recorder's arithmetic on
known intervals, and what a real isolated batch records (lesson 8: its children start fast)."""

from pathlib import Path

import pytest

from sandbox.grading import timing
from sandbox.grading.batch import find_submissions, grade_batch
from sandbox.grading.export import LESSONS_DIR
from sandbox.grading.isolation import Limits
from sandbox.grading.regions import student_version


def test_concurrency_adds_up_the_overlaps_of_known_intervals():
    rec = timing.Recorder(started_s=0.0)
    # children alive over [1, 4] and [2, 6], a judging over [4, 5] (another phase: not counted)
    for who, start, end in (("a", 1.0, 4.0), ("b", 2.0, 6.0)):
        rec.add(timing.Event(who, "collect", start, end - start, cpu_s=0.5))
    rec.add(timing.Event("a", "judge", 4.0, 1.0))
    alive = rec.concurrency("collect", until_s=8.0)
    assert alive == pytest.approx({0: 1.0 + 2.0, 1: 1.0 + 2.0, 2: 2.0})
    assert sum(alive.values()) == pytest.approx(8.0)
    phases = rec.phases()
    assert phases["collect"] == (2, pytest.approx(7.0), pytest.approx(1.0))
    assert phases["judge"] == (1, pytest.approx(1.0), None)


def test_nothing_is_recorded_outside_a_recording_and_recordings_do_not_nest():
    timing.note("x", "parse", 0.0, 1.0)  # no recording: nothing happens
    with timing.span("x", "parse"):
        pass
    with timing.recording() as rec:
        with pytest.raises(RuntimeError, match="already active"):
            with timing.recording():
                pass
        with timing.span("x", "parse"):
            sum(range(10000))
    assert [(e.who, e.phase) for e in rec.events] == [("x", "parse")]
    assert rec.events[0].wall_s > 0 and rec.events[0].cpu_s is not None
    assert not timing.active()


def test_an_isolated_batch_records_each_phase_of_each_submission(tmp_path: Path):
    solution = (LESSONS_DIR / "08_arena.py").read_text()
    for who, text in (("ada", solution), ("ben", student_version(solution))):
        (tmp_path / who).mkdir()
        (tmp_path / who / "08_arena.py").write_text(text)
    subs = find_submissions([tmp_path])
    with timing.recording() as rec:
        reports = grade_batch(subs, jobs=1, limits=Limits(wall_s=20.0))
    assert [r.score for r in reports] == [3, 0]
    phases = rec.phases()
    for name in ("parse", "server wait", "copy + fork", "child setup", "child load", "collect", "reap", "judge"):
        assert name in phases, name
    assert phases["collect"][0] == 2  # one child per submission (no exercise killed one)
    assert phases["child exercise"][0] == 4 and phases["judge"][0] == 4  # two exercises each
    _count, _wall, child_cpu = phases["collect"]
    assert child_cpu is not None and child_cpu > 0  # reaped by the server with wait4
    # the children's phases lie within their collect intervals
    collects = {e.who: e for e in rec.events if e.phase == "collect"}
    for e in rec.events:
        if e.phase.startswith("child "):
            c = collects[e.who]
            assert c.start_s - 1e-6 <= e.start_s and e.start_s + e.wall_s <= c.start_s + c.wall_s + 1e-6


def test_prepared_references_are_the_ones_the_graders_use(monkeypatch):
    """`prepare_references` computes, per seed, exactly what the lesson-3 graders then take from
    `ctx.shared` (the same objects: nothing is computed again), and the solution still passes."""
    from sandbox.grading import harness, lesson03
    from sandbox.grading.grader import grade_file, prepare_references

    monkeypatch.setattr(harness, "_SHARED", {})
    prepare_references("03_linear_mpc", seed=5)
    keys = sorted(k for k in harness._SHARED)
    assert keys == [("lesson03 reference solutions", 5), ("lesson03 weights", 5)]
    before = {k: id(v) for k, v in harness._SHARED.items()}
    draws = []
    real = lesson03._probe_states
    monkeypatch.setattr(lesson03, "_probe_states", lambda rng, n=3: draws.append(n) or real(rng, n))
    report = grade_file(LESSONS_DIR / "03_linear_mpc.py", isolate=False, limits=Limits(seed=5))
    assert report.score == report.max_score, report.text()
    assert {k: id(v) for k, v in harness._SHARED.items() if k in before} == before
    # no other reference was added for this seed; the judge's inputs (`ctx.setup`) were
    assert sorted(harness._SHARED) == sorted([*keys, ("lesson03 setup", 5)])
    # the probe states are drawn by the graders (collect and judge of both exercises), never
    # again by a reference: 2 exercises x 2 halves
    assert len(draws) == 4
    prepare_references("03_linear_mpc", seed=6)  # another seed: its own references
    assert len(harness._SHARED) == 5


def test_the_graders_inputs_are_built_once_in_the_judge_and_afresh_in_the_child(monkeypatch):
    """`ctx.setup`: the judge (Replay) builds the inputs once per seed; the child (Collect)
    builds them at every call, since the student's code is handed them and may change them."""
    from sandbox.grading import harness

    monkeypatch.setattr(harness, "_SHARED", {})
    built = []

    def build():
        built.append(1)
        return [0.0, 1.0]

    judge = harness.Replay([], None)
    first = judge.setup("inputs", build)
    assert judge.setup("inputs", build) is first and len(built) == 1
    assert harness.Replay([], None, seed=3).setup("inputs", build) is not first and len(built) == 2
    child = harness.Collect(lambda: None, lambda value: None)
    a = child.setup("inputs", build)
    a[0] = 99.0  # what a student's code may do to what it is handed
    b = child.setup("inputs", build)
    assert b == [0.0, 1.0] and b is not a and len(built) == 4
    assert first == [0.0, 1.0]  # the judge's copy untouched
