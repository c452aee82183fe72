"""Lesson tooling: the lessons' run-time switches, exercise regions, export and autograding.

- runtime.py: TEST_MODE (RECON_LESSON_TEST=1), the GUI switch, figure output for lessons;
- regions.py: `# BEGIN EXERCISE name` / `# END EXERCISE` regions and the student version;
- loader.py: load a lesson's functions (.py or .ipynb) without running the lesson;
- probes.py: one behavioural check each (`check`, `close` with layout names), with a hint;
- harness.py: the two halves of a grader, collect (child) and judge (parent), and plain data;
- isolation.py, child.py, guard.py: a pre-forked grading server per lesson that forks one
  guarded child per submission (OS limits, the audit hook, the library-solution checks);
- grader.py: per-exercise results, statuses, the report and the score;
- batch.py: many submissions, student ids, parallel workers, records, the gradebook;
- lesson01.py ... lesson08.py: the graders of each lesson (EXERCISES);
- export.py: write the student versions of the lessons;
- commands.py: `recon lessons ...` and `recon grade SUBMISSION...`;
- benchmark.py: serial against parallel batch grading (figures in docs/instructors.md).
"""
