"""The grading server and its children: `python -I -B -m sandbox.grading.child LESSON SOCKET_FD [SEED]`.

The server (a "zygote", one per lesson, seed and busy worker, started by `isolation`) imports
the trusted modules once: the lesson's graders, their preloads, and the modules the lesson's own
file imports (NumPy, CVXPY, CasADi, matplotlib, the library); and it computes the graders'
shared references for SEED (`Exercise.references`: a child would otherwise compute them again
for every submission, though the parent judges against its own). Then, for each request that comes
on SOCKET_FD (a JSON request with three descriptors: the result pipe, stdout, stderr), it forks
a fresh child that grades one submission, and reports the child's pid and, when it has reaped
it, its exit status. The server never runs student code; each child runs exactly one
submission and dies. A child begins from the server's state, so it pays no import time.

Order of events in a child, right after the fork: its own session (and process group), every
descriptor of the server closed (the server's socket above all: a child that could send requests could ask
for a child without guards), OS limits (resource.setrlimit: CPU seconds, address space, file
size, no core files, process count), the unprivileged user (`Limits.run_as`), its own folder
and environment, a SIGKILL when the server dies; then the audit hook and the tripwire; only
then the student's file. The child writes JSON lines to the result pipe:

    {"kind": "ready"}                       limits set, trusted modules imported
    {"kind": "loaded"}                      the submission's definitions ran
    {"kind": "begin", "exercise": name}     for each exercise:
    {"kind": "function", "module": ..., "file": ...}     where its function comes from
    {"kind": "value", "value": ...}         one `ctx.call`/`ctx.run` result (plain data)
    {"kind": "error", "where": "load"|"missing"|"run", "message": ...}
    {"kind": "end", "tripped": [...]}       library solutions it called
    {"kind": "done"}

Nothing in here decides a grade: the parent judges the values.

Server <-> grader messages (one JSON object per SOCK_SEQPACKET datagram):
grader -> server: {"kind": "fork", "request": {...}} with 3 descriptors; {"kind": "kill"};
{"kind": "clone"} with 1 descriptor (a socket: a copy of the server serves it and says
"ready" on it; asked of an idle server only);
server -> grader: {"kind": "ready", "pid": ...}, {"kind": "started", "pid": ...},
{"kind": "exit", "code": N, "cpu_s": S} (N < 0: killed by signal -N, as subprocess reports it;
S: the child's CPU seconds).
"""

from __future__ import annotations

import json
import os
import resource
import sys

#: Largest request datagram the server accepts (a request is a few hundred bytes).
MAX_REQUEST_BYTES = 1 << 20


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
    # after the hard one); _cpu_budget moves the soft limit before each exercise. A forked child
    # starts at 0 CPU seconds (fork resets them), so the budget is the child's own.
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


_PRCTL = None  # libc's prctl, looked up in the server (ctypes is refused to the student)


def _load_prctl() -> None:
    global _PRCTL
    try:
        import ctypes

        _PRCTL = ctypes.CDLL(None, use_errno=True).prctl
    except (OSError, AttributeError):
        _PRCTL = None


def _die_with_parent(parent_pid: int) -> None:
    """Linux: SIGKILL this process when its parent (the server) exits. Set after the change of
    user: the kernel clears the setting when the credentials change."""
    if _PRCTL is not None:
        try:
            _PRCTL(1, 9)  # PR_SET_PDEATHSIG, SIGKILL
        except OSError:
            pass
    if parent_pid and os.getppid() != parent_pid:  # the parent died before prctl
        os._exit(1)


def _drop_privileges(request: dict) -> None:
    """Become the unprivileged user the grader chose (root only); refuse to go on otherwise."""
    if request.get("uid") is None:
        return
    uid, gid = int(request["uid"]), int(request["gid"])
    os.setgroups([])
    os.setgid(gid)
    os.setuid(uid)
    if os.getuid() != uid or os.geteuid() != uid:
        raise OSError(f"could not become uid {uid}")


def trusted_modules(lesson_id: str) -> tuple[list[str], list[str]]:
    """The modules the server imports for `lesson_id`: required (the grading machinery, the
    lesson's graders and their preloads) and optional (the top-level imports of the lesson's own
    file: what every submission imports, so its children find them loaded)."""
    from sandbox.grading import grader

    required = [
        "sandbox.grading.runtime",  # lessons import it
        "sandbox.grading.guard",
        "sandbox.grading.harness",
        "sandbox.grading.loader",
        grader.GRADER_MODULES[lesson_id],
        *(m for e in grader.exercises_for(lesson_id) for m in e.preload),
    ]
    return list(dict.fromkeys(required)), [m for m in _lesson_imports(lesson_id) if m not in required]


def _lesson_imports(lesson_id: str) -> list[str]:
    """The absolute imports at the top level of the lesson's reference file (parsed, not run)."""
    import ast

    from sandbox.grading.export import LESSONS_DIR

    path = LESSONS_DIR / f"{lesson_id}.py"
    try:
        tree = ast.parse(path.read_text())
    except (OSError, SyntaxError, ValueError):  # no lessons folder installed: the graders suffice
        return []
    names: list[str] = []
    for node in tree.body:
        if isinstance(node, ast.Import):
            names += [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom) and node.module and not node.level:
            names.append(node.module)
            names += [f"{node.module}.{a.name}" for a in node.names]  # submodules (tried, see _import)
    return names


def _import_optional(names: list[str]) -> None:
    import importlib

    for name in names:
        parent, _, attr = name.rpartition(".")
        if parent and parent in sys.modules and hasattr(sys.modules[parent], attr):
            continue  # `from module import name`: a name, not a submodule
        try:
            importlib.import_module(name)
        except ImportError:  # not a module, or not installed: the student's own import meets it
            pass


# ---- the server ------------------------------------------------------------------------------
def serve(lesson_id: str, sock_fd: int, seed: int | None = None) -> int:
    import gc
    import importlib
    import socket

    from sandbox.grading import grader

    sock = socket.socket(fileno=sock_fd)
    required, optional = trusted_modules(lesson_id)
    for name in required:
        importlib.import_module(name)
    _import_optional(optional)
    grader.prepare_references(lesson_id, seed)  # before the forks: every child starts with them
    _load_prctl()
    gc.collect()
    gc.freeze()  # the children's garbage collector leaves the server's objects alone (fewer copied pages)

    return _serve_loop(sock)


def _serve_loop(sock) -> int:
    """Say ready, then fork a child per request until the grader's end of `sock` closes."""
    import socket

    def send(kind: str, **fields) -> None:
        sock.send(json.dumps({"kind": kind, **fields}).encode())

    usage = resource.getrusage(resource.RUSAGE_SELF)  # the start-up's CPU seconds (`timing`)
    send("ready", pid=os.getpid(), modules=len(sys.modules), cpu_s=usage.ru_utime + usage.ru_stime)
    while True:
        msg, fds, _flags, _addr = socket.recv_fds(sock, MAX_REQUEST_BYTES, 3)
        if not msg:  # the grader is gone
            return 0
        try:
            kind = json.loads(msg).get("kind")
        except ValueError:
            kind = None
        if kind == "clone" and len(fds) == 1:
            _clone(sock, fds[0])
            continue
        if kind != "fork" or len(fds) != 3:  # a "kill" for a child already reaped, or junk
            for fd in fds:
                os.close(fd)
            continue
        request = json.loads(msg)["request"]
        sys.stdout.flush()
        sys.stderr.flush()
        pid = os.fork()
        if pid == 0:
            _child(request, sock, *fds)  # never returns
        for fd in fds:
            os.close(fd)
        send("started", pid=pid)
        code, cpu_s, gone = _watch(sock, pid)
        if gone:
            return 0
        send("exit", code=code, cpu_s=cpu_s)


def _clone(sock, their_fd: int) -> None:
    """A second server, this one's copy (its imports and references done), serving the socket
    `their_fd`: forked twice, so that it is nobody's child here (init reaps it) and lives on
    its own: it ends when the grader's end of its socket closes, as this one does. Asked for
    between two children only (the grader clones an idle server), never while a child runs."""
    import socket

    sys.stdout.flush()
    sys.stderr.flush()
    pid = os.fork()
    if pid == 0:
        code = 1
        try:
            if os.fork() != 0:
                os._exit(0)  # the intermediate: reaped below; the clone is orphaned at once
            sock.close()
            os.setsid()  # a session of its own, as the first server's (`start_new_session`)
            code = _serve_loop(socket.socket(fileno=their_fd))
        finally:
            os._exit(code)
    os.close(their_fd)
    os.waitpid(pid, 0)


def _watch(sock, pid: int) -> tuple[int, float, bool]:
    """Wait for the child `pid` to exit, or for the grader's "kill" (or its end: EOF); kill the
    child's process group, reap it; its exit code, its CPU seconds (with the descendants it
    reaped) and whether the grader is gone."""
    import select
    import signal

    gone = False
    try:
        pidfd = os.pidfd_open(pid)
    except (AttributeError, OSError):
        pidfd = None
    try:
        while True:
            watched = [sock] if pidfd is None else [sock, pidfd]
            ready, _, _ = select.select(watched, [], [], 0.05 if pidfd is None else None)
            if pidfd is not None and pidfd in ready:
                break
            if pidfd is None and os.waitid(os.P_PID, pid, os.WEXITED | os.WNOHANG | os.WNOWAIT) is not None:
                break
            if sock in ready:
                msg = sock.recv(MAX_REQUEST_BYTES)
                if not msg:
                    gone = True
                    break
                try:
                    if json.loads(msg).get("kind") == "kill":
                        break
                except ValueError:
                    pass
    finally:
        if pidfd is not None:
            os.close(pidfd)
    # the child is not reaped yet, so its pid (and group) cannot have been reused; the group
    # does not exist yet when the kill comes before the child's setsid: then the child alone
    for kill in (os.killpg, os.kill):
        try:
            kill(pid, signal.SIGKILL)
        except OSError:
            pass
    _, status, usage = os.wait4(pid, 0)
    return os.waitstatus_to_exitcode(status), usage.ru_utime + usage.ru_stime, gone


def _child(request: dict, sock, result_fd: int, out_fd: int, err_fd: int) -> None:
    """In the forked child: shed the server, take the limits, grade, exit (never returns)."""
    code = 1
    try:
        import fcntl

        sock.close()
        # a session of its own: its own process group (killed as one), no controlling terminal
        # (nothing to inject keystrokes into), and, where the kernel schedules by session
        # (autogroup), a CPU share of its own like any other session's
        os.setsid()
        # out of the way first (a received descriptor may be 1, 2 or 3), then onto 1, 2, 3
        result_fd, out_fd, err_fd = (fcntl.fcntl(fd, fcntl.F_DUPFD, 64) for fd in (result_fd, out_fd, err_fd))
        os.dup2(out_fd, 1)
        os.dup2(err_fd, 2)
        os.dup2(result_fd, 3)
        os.closerange(4, resource.getrlimit(resource.RLIMIT_NOFILE)[0])  # every other descriptor of the server
        set_limits(request)
        _drop_privileges(request)
        os.chdir(request["workdir"])
        os.environ.clear()
        os.environ.update(request["env"])
        import tempfile

        tempfile.tempdir = None  # TMPDIR is the child's folder now
        _die_with_parent(int(request["server_pid"]))
        out = os.fdopen(3, "w", buffering=1)
        code = run(request, out)
    except BaseException:  # noqa: BLE001 - the machinery failed before the student's code: say why on stderr
        import traceback

        traceback.print_exc()
    finally:
        try:
            sys.stdout.flush()
            sys.stderr.flush()
        finally:
            os._exit(code)  # no interpreter teardown (atexit handlers a submission may have registered)


def run(request: dict, out) -> int:
    """Grade the requested exercises of one submission; results as JSON lines on `out`."""

    token = request.get("token")

    def send(kind: str, **fields) -> None:
        out.write(json.dumps({"kind": kind, **fields, "t": token}) + "\n")
        out.flush()

    # ---- trusted imports (already done in the server: these are look-ups) --------------------
    import importlib
    from pathlib import Path

    from sandbox.grading import grader as grading
    from sandbox.grading.guard import Integrity, install_audit_hook, install_tripwire, readable_roots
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
    mpl = sys.modules.get("matplotlib")
    caches = [mpl.get_cachedir()] if mpl is not None and hasattr(mpl, "get_cachedir") else []
    seal = install_audit_hook(
        request["workdir"],
        [*request.get("unreadable", ()), *(s for s in sources if s)],
        readable_roots(request["workdir"], [*caches, *request.get("readable", ())]),
    )
    _hide_the_grader()
    integrity = Integrity()  # after the tripwire's wraps, before the student's code
    try:
        seal.on = True  # from here on the student's code may run: no frames, no object lists
        # (the machinery's names are handed over: after the hiding they cannot be imported)
        tools = {
            "Collect": Collect,
            "StopCollecting": StopCollecting,
            "LessonLoadError": LessonLoadError,
            "check": integrity.check,
        }
        return _grade(request, send, path, display, exercises, wire, seal, load_lesson, tools)
    finally:
        seal.on = False


def _hide_the_grader() -> None:
    """Take the grading machinery out of the student's reach: out of sys.modules (an import of
    it then reads its source, which the hook refuses) and out of the package's attributes, so
    that neither the graders (their reference functions, their unwrapped library imports) nor
    the harness (the shared references computed before the fork) can be imported. The running
    code keeps them (its functions hold their modules' globals); the lessons' runtime stays."""
    import types

    package = sys.modules.get("sandbox.grading")
    for name in [m for m in sys.modules if m.startswith("sandbox.grading.") and m != "sandbox.grading.runtime"]:
        del sys.modules[name]
        if package is not None and hasattr(package, name.rsplit(".", 1)[1]):
            delattr(package, name.rsplit(".", 1)[1])
    sys.modules["__main__"] = types.ModuleType("__main__")  # this module, when run with -m


def _grade(request: dict, send, path, display: str, exercises, wire, seal, load_lesson, tools: dict) -> int:
    """The student's file, then its exercises (the hook sealed: see `run`)."""
    import errno
    import traceback

    Collect, StopCollecting, LessonLoadError = tools["Collect"], tools["StopCollecting"], tools["LessonLoadError"]
    check = tools["check"]

    def describe(exc: BaseException) -> str:
        with seal.unsealed():  # the traceback's frames: trusted code reads them
            return _describe(exc)

    def _describe(exc: BaseException) -> str:
        if isinstance(exc, SystemExit):
            return f"called sys.exit({exc.code!r}): the grader runs your functions, do not exit"
        if isinstance(exc, MemoryError):
            return f"ran out of memory (MemoryError; the limit is {request['memory_mb']} MB)"
        tb = traceback.extract_tb(exc.__traceback__)
        if isinstance(exc, NotImplementedError) and tb and tb[-1].filename == str(path):
            return f"not done yet (NotImplementedError: {exc})"  # the stub's own raise, not a library's
        if isinstance(exc, OSError) and exc.errno == errno.EFBIG:  # Python ignores SIGXFSZ: write() fails
            return (
                f"wrote more than the file-size limit of {request['file_mb']} MiB (printing megabytes, "
                "or writing a huge file?)"
            )
        frames = [f for f in tb if f.filename == str(path)]
        where = f" (line {frames[-1].lineno}: {frames[-1].line})" if frames else ""
        return f"raised {type(exc).__name__}: {str(exc)[:500]}{where}"

    # ---- the student's file ------------------------------------------------------------------
    try:
        lesson = load_lesson(path)
    except LessonLoadError as exc:
        send("error", where="load", message=str(exc).replace(str(path), display))
        return 0
    except BaseException as exc:  # noqa: BLE001 - SystemExit, KeyboardInterrupt of the file's definitions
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
        ctx = Collect(wire.student(fn), lambda value: send("value", value=value), request.get("seed"), check)
        try:
            for _probe in exercise.grade(ctx):  # the child's probes are not trusted: thrown away
                pass
        except StopCollecting:
            pass
        except BaseException as exc:  # noqa: BLE001 - SystemExit too: the student's code may raise anything
            # an exception of the student's code, or of the judging code on the student's output
            # (the parent meets the latter again by itself): either way this exercise ends here
            send("error", where="run", message=describe(exc).replace(str(path), display))
        try:  # a patched library: the reason, whatever else happened (the last error sent wins)
            check()
        except BaseException as exc:  # noqa: BLE001 - (Refused)
            send("error", where="run", message=describe(exc).replace(str(path), display))
        send("end", tripped=[h for h in wire.hits if h in exercise.forbidden])
    send("done")
    return 0


def _cpu_budget(seconds: float) -> None:
    """Move the soft RLIMIT_CPU to the CPU time used so far + `seconds` (the hard limit, the
    total for every exercise, stays: a student raising the soft limit gains nothing beyond it)."""
    usage = resource.getrusage(resource.RUSAGE_SELF)
    hard = resource.getrlimit(resource.RLIMIT_CPU)[1]
    want = int(usage.ru_utime + usage.ru_stime + seconds + 0.999)
    if hard != resource.RLIM_INFINITY:
        want = min(want, hard)
    try:
        resource.setrlimit(resource.RLIMIT_CPU, (want, hard))
    except (ValueError, OSError):
        pass


if __name__ == "__main__":
    code = 2
    try:
        code = serve(sys.argv[1], int(sys.argv[2]), int(sys.argv[3]) if len(sys.argv) > 3 else None)
    finally:
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(code)
