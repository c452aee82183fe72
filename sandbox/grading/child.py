"""The grading child: `python -I -B -m sandbox.grading.child REQUEST_JSON RESULT_FD`.

Runs the requested exercises of one submission, one after the other, and writes JSON lines to
the descriptor RESULT_FD:

    {"kind": "ready"}                       limits set, trusted modules imported
    {"kind": "loaded"}                      the submission's definitions ran
    {"kind": "begin", "exercise": name}     for each exercise:
    {"kind": "function", "module": ..., "file": ...}     where its function comes from
    {"kind": "value", "value": ...}         one `ctx.call`/`ctx.run` result (plain data)
    {"kind": "error", "where": "load"|"missing"|"run", "message": ...}
    {"kind": "end", "tripped": [...]}       library solutions it called
    {"kind": "done"}

Order of events: OS limits (resource.setrlimit: CPU seconds, address space, file size, no core
files, process count) first, before any import; then the trusted imports (the grader of the
lesson, its libraries); then the audit hook and the tripwire; only then the student's file.
Nothing in here decides a grade: the parent judges the values.
"""

from __future__ import annotations

import json
import os
import resource
import sys


def _limit(which: int, soft: int) -> None:
    try:
        hard = resource.getrlimit(which)[1]
        if hard != resource.RLIM_INFINITY:
            soft = min(soft, hard)
        resource.setrlimit(which, (soft, soft))
    except (ValueError, OSError):  # a limit this platform refuses: the parent's wall clock remains
        pass


def set_limits(request: dict) -> None:
    # CPU: the loading plus every exercise's own seconds (SIGXCPU at the soft limit, SIGKILL 1 s
    # after the hard one); _cpu_budget moves the soft limit before each exercise
    n, cpu = len(request["exercises"]), max(1, int(request["cpu_s"] + 0.999))
    try:  # soft: the loading's seconds; hard: all the phases' seconds + 1 (then SIGKILL)
        resource.setrlimit(resource.RLIMIT_CPU, (cpu, cpu * (n + 1) + 1))
    except (ValueError, OSError):  # the parent's wall clock remains
        pass
    _limit(resource.RLIMIT_AS, int(request["memory_mb"]) * 1024 * 1024)
    _limit(resource.RLIMIT_FSIZE, int(request["file_mb"]) * 1024 * 1024)
    _limit(resource.RLIMIT_CORE, 0)
    if hasattr(resource, "RLIMIT_NPROC") and request.get("nproc"):
        _limit(resource.RLIMIT_NPROC, int(request["nproc"]))


def _die_with_parent(parent_pid: int) -> None:
    """Linux: SIGKILL this process when the grader's thread that started it exits (a grader
    stopped with Ctrl-C leaves no child behind, even one sleeping without using CPU)."""
    try:
        import ctypes  # before the audit hook, which refuses ctypes to the student

        ctypes.CDLL(None, use_errno=True).prctl(1, 9)  # PR_SET_PDEATHSIG, SIGKILL
    except (OSError, AttributeError):
        pass
    if parent_pid and os.getppid() != parent_pid:  # the parent died before prctl
        os._exit(1)


def main(argv: list[str]) -> int:
    with open(argv[0]) as fh:
        request = json.load(fh)
    set_limits(request)
    _die_with_parent(int(request.get("parent_pid", 0)))
    out = os.fdopen(int(argv[1]), "w", buffering=1)

    def send(kind: str, **fields) -> None:
        out.write(json.dumps({"kind": kind, **fields}) + "\n")
        out.flush()

    # ---- trusted imports (before the student's code can touch anything) ----------------------
    import importlib
    import traceback
    from pathlib import Path

    from sandbox.grading import grader as grading
    from sandbox.grading.guard import install_audit_hook, install_tripwire
    from sandbox.grading.harness import Collect, StopCollecting
    from sandbox.grading.loader import LessonLoadError, load_lesson

    by_name = {e.name: e for e in grading.exercises_for(request["lesson"])}
    exercises = [by_name[name] for name in request["exercises"]]
    forbidden = sorted({d for e in exercises for d in e.forbidden})
    for module in ("sandbox.grading.runtime", *{m for e in exercises for m in e.preload}):  # lessons import runtime
        importlib.import_module(module)
    path = Path(request["file"])
    display = request.get("display_name", path.name)
    send("ready")

    wire = install_tripwire(forbidden)
    # the source files of the library objects that solve these exercises are not to be read either
    sources = [
        getattr(sys.modules.get(d.rsplit(".", 1)[0]) or sys.modules.get(d.rsplit(".", 2)[0]), "__file__", None)
        for d in forbidden
    ]
    install_audit_hook(request["workdir"], [*request.get("unreadable", ()), *(s for s in sources if s)])

    def describe(exc: BaseException) -> str:
        if isinstance(exc, SystemExit):
            return f"called sys.exit({exc.code!r}): the grader runs your functions, do not exit"
        if isinstance(exc, MemoryError):
            return f"ran out of memory (MemoryError; the limit is {request['memory_mb']} MB)"
        if isinstance(exc, NotImplementedError):
            return f"not done yet (NotImplementedError: {exc})"
        frames = [f for f in traceback.extract_tb(exc.__traceback__) if f.filename == str(path)]
        where = f" (line {frames[-1].lineno}: {frames[-1].line})" if frames else ""
        return f"raised {type(exc).__name__}: {str(exc)[:500]}{where}"

    # ---- the student's file ------------------------------------------------------------------
    try:
        lesson = load_lesson(path)
    except LessonLoadError as exc:
        send("error", where="load", message=str(exc).replace(str(path), display))
        return 0
    except BaseException as exc:  # SystemExit, KeyboardInterrupt raised by the file's definitions
        send("error", where="load", message=f"defining the lesson's functions failed: {describe(exc)}")
        return 0
    send("loaded")

    # ---- the exercises, one after the other --------------------------------------------------
    for exercise in exercises:
        _cpu_budget(request["cpu_s"])  # each exercise gets its own CPU seconds (within the hard total)
        send("begin", exercise=exercise.name)
        fn = lesson.function(exercise.name)
        if fn is None:
            send(
                "error",
                where="missing",
                message=f"function '{exercise.name}' not found in {display} (do not rename it)",
            )
            send("end", tripped=[])
            continue
        code = getattr(fn, "__code__", None)
        send("function", module=str(getattr(fn, "__module__", "")), file=str(getattr(code, "co_filename", "")))
        wire.hits.clear()
        ctx = Collect(wire.student(fn), lambda value: send("value", value=value), seed=request.get("seed"))
        try:
            for _probe in exercise.grade(ctx):  # the child's probes are not trusted: thrown away
                pass
        except StopCollecting:
            pass
        except BaseException as exc:
            # an exception of the student's code, or of the judging code on the student's output
            # (the parent meets the latter again by itself): either way this exercise ends here
            send("error", where="run", message=describe(exc).replace(str(path), display))
        send("end", tripped=[h for h in wire.hits if h in exercise.forbidden])
    send("done")
    return 0


def _cpu_budget(seconds: float) -> None:
    """Move the soft RLIMIT_CPU to the CPU time used so far + `seconds` (the hard limit, the
    total for every exercise, stays: a student raising the soft limit gains nothing beyond it)."""
    usage = resource.getrusage(resource.RUSAGE_SELF)
    soft, hard = resource.getrlimit(resource.RLIMIT_CPU)
    want = int(usage.ru_utime + usage.ru_stime + seconds + 0.999)
    if hard != resource.RLIM_INFINITY:
        want = min(want, hard)
    try:
        resource.setrlimit(resource.RLIMIT_CPU, (want, hard))
    except (ValueError, OSError):
        pass


if __name__ == "__main__":
    code = main(sys.argv[1:])
    sys.stdout.flush()
    os._exit(code)  # skip interpreter teardown (atexit handlers a submission may have registered)
