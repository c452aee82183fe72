"""Lesson tooling: the lessons' run-time switches, exercise regions, export and autograding.

- runtime.py: TEST_MODE (RECON_LESSON_TEST=1), the GUI switch, figure output for lessons;
- regions.py: `# BEGIN EXERCISE name` / `# END EXERCISE` regions and the student version;
- loader.py: load a lesson's functions without running the lesson;
- probes.py, grader.py: behavioural probes, per-exercise results, the score;
- lesson01.py ... lesson05.py: the graders of each lesson (EXERCISES);
- export.py: write the student versions of the lessons;
- commands.py: `recon lessons export DIR` and `recon grade LESSON_FILE`.
"""
