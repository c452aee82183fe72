"""Run one exercise of a submission in a child process, under OS limits; collect its values.

    limits = Limits(wall_s=60, cpu_s=60, memory_mb=2048)
    outcomes = run_in_child(path, "03_linear_mpc", ["dynamics_constraints", "tracking_cost"], limits)
    outcomes["tracking_cost"].values, .error     # plain data for the parent's judge; why it stopped

One child collects a submission's exercises one after the other (each with its own wall-clock
and CPU seconds); when it dies inside one, that exercise fails with the reason and the
exercises after it are collected again, each in a child of its own, so a crash costs only the
exercise that caused it.

The children are forked by a grading server (`GradingServer`: `sandbox/grading/child.py`), one
per lesson and busy worker, kept in a small pool: it imports the trusted modules once, so a
child pays no start-up (about 3 CPU seconds a lesson-3 submission used to spend on imports and
a fresh matplotlib cache). Each child gets its own session, its own temporary folder holding a
copy of the submission, a minimal environment, none of the server's descriptors, and, when the
grader runs as root, an unprivileged user (`Limits.run_as`, default "nobody"), so the OS itself
refuses writes outside that folder and enforces the process-count limit (root ignores
RLIMIT_NPROC). When the wall-clock limit passes, the grader has the server SIGKILL the child's
whole process group (the server reaps it afterwards, so the pid is never another process's):
the student's code cannot catch it.
"""

from __future__ import annotations

import atexit
import json
import os
import pwd
import select
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO

from sandbox.grading import timing
from sandbox.grading.harness import MAX_MESSAGE_CHARS

_GRADING_DIR = Path(__file__).resolve().parent


@dataclass(frozen=True)
class Limits:
    """Limits of one exercise's child process (each field is checked by `validate`).

    wall_s: wall-clock seconds before the parent kills the child (SIGKILL to its group).
    cpu_s: CPU seconds (RLIMIT_CPU: SIGXCPU, then SIGKILL one second later); None: wall_s.
    memory_mb: address space (RLIMIT_AS), in MiB; NumPy + CVXPY + CasADi need about 500.
    file_mb: largest file the child may write (RLIMIT_FSIZE), in MiB.
    nproc: processes of the child's user (RLIMIT_NPROC; enforced for non-root users only).
    run_as: user to run the child as when the grader is root ("auto": "nobody" if it exists;
        None: stay root, so only the audit hook guards the file system).
    workdir_root: where the per-child temporary folders go (None: the system's temp folder).
    seed: seed of the probes' random streams (None: the published probes).
    """

    wall_s: float = 60.0
    cpu_s: float | None = None
    memory_mb: int = 2048
    file_mb: int = 64
    nproc: int = 256
    run_as: str | None = "auto"
    workdir_root: str | None = None
    seed: int | None = None

    def validate(self) -> Limits:
        for name in ("wall_s", "memory_mb", "file_mb", "nproc"):
            value = getattr(self, name)
            if not isinstance(value, (int, float)) or isinstance(value, bool) or value <= 0:
                raise ValueError(f"Limits.{name} must be a positive number, got {value!r}")
        if self.cpu_s is not None and (isinstance(self.cpu_s, bool) or not self.cpu_s > 0):
            raise ValueError(f"Limits.cpu_s must be positive or None (= wall_s), got {self.cpu_s!r}")
        if self.memory_mb < 256:
            raise ValueError(
                f"Limits.memory_mb must be at least 256 (Python with NumPy needs ~150 MB), got {self.memory_mb}"
            )
        if self.run_as not in (None, "auto"):
            try:
                pwd.getpwnam(self.run_as)
            except KeyError:
                raise ValueError(
                    f"Limits.run_as: no user {self.run_as!r} on this machine; use 'auto', None or an existing user"
                ) from None
        return self

    @property
    def cpu_limit_s(self) -> float:
        return self.cpu_s if self.cpu_s is not None else self.wall_s

    def user(self) -> pwd.struct_passwd | None:
        """The unprivileged user the child runs as (None: the grader's own user).

        "auto" drops to "nobody" only when that user can reach the interpreter and the package
        (every folder on the way searchable by others): a Python under /root (mode 700) cannot
        be run by nobody, and the child then stays root, guarded by the audit hook only.
        """
        if os.geteuid() != 0 or self.run_as is None:
            return None
        try:
            user = pwd.getpwnam("nobody" if self.run_as == "auto" else self.run_as)
        except KeyError:
            return None
        blocked = [p for p in (os.path.realpath(sys.executable), str(_GRADING_DIR)) if not _reachable_by_others(p)]
        if blocked:
            if self.run_as == "auto":
                return None
            raise ValueError(
                f"Limits.run_as={self.run_as!r}: that user cannot reach {blocked[0]} (a folder on the "
                "way is not searchable by others); install the course's Python where other users "
                "can run it, or pass run_as=None"
            )
        return user


def _reachable_by_others(path: str) -> bool:
    """Every folder on the way to `path` has o+x and the path itself o+r."""
    import stat

    p = Path(path)
    try:
        if not p.stat().st_mode & stat.S_IROTH:
            return False
        return all(q.stat().st_mode & stat.S_IXOTH for q in p.parents)
    except OSError:
        return False


@dataclass
class ChildOutcome:
    """What came back for one exercise: the values in order, and why it stopped if not cleanly."""

    values: list = field(default_factory=list)
    error: str | None = None  # the student's exception, a kill, an exit...
    load_error: bool = False  # the file could not be loaded (every exercise fails the same way)
    module: str = ""  # the exercise function's module (child-reported)
    tripped: list = field(default_factory=list)  # library solutions called by the student's code
    finished: bool = False  # the child said "end" for this exercise
    seconds: float = 0.0
    exit_status: int | None = None
    stderr_tail: str = ""


def _child_env(workdir: str) -> dict:
    env = {
        "PATH": "/usr/bin:/bin",
        "HOME": workdir,
        "TMPDIR": workdir,
        "MPLBACKEND": "Agg",
        "MPLCONFIGDIR": os.path.join(workdir, ".matplotlib"),
        "RECON_LESSON_TEST": "1",
        "LANG": "C.UTF-8",
    }
    for var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
        env[var] = "1"  # one core per worker: `--jobs` decides the parallelism
    return env


def _server_env(folder: str) -> dict:
    """A child's environment, with the grader's own matplotlib cache: the server imports
    matplotlib once for its children, and a font cache in its empty folder would be built
    again at every server start (0.12 CPU s of ~1.7). The children keep their own folder."""
    env = _child_env(folder)
    cache = os.environ.get("MPLCONFIGDIR") or os.path.join(
        os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache"), "matplotlib"
    )
    try:
        os.makedirs(cache, exist_ok=True)
        usable = os.access(cache, os.W_OK | os.X_OK)
    except OSError:
        usable = False
    if usable:
        env["MPLCONFIGDIR"] = cache
    return env


def run_in_child(
    path: str | Path, lesson_id: str, exercises: list[str], limits: Limits, unreadable: tuple[str, ...] | None = None
) -> dict[str, ChildOutcome]:
    """Collect `exercises` of the submission at `path`, in order, in one fresh child process
    (forked by the lesson's grading server, see `GradingServer`).

    Returns an outcome for each exercise the child began (all of them when the file itself
    failed to load); an exercise missing from the result was not reached because the child died
    in an earlier one: grade it in a child of its own.
    """
    from sandbox.grading.export import LESSONS_DIR

    limits = limits.validate()
    path = Path(path)
    who = str(path)
    user = limits.user()
    import secrets

    token = secrets.token_hex(16)  # on every message of the child: lines the student forges lack it
    run = _Run(list(exercises), limits, token)
    try:
        with timing.span(who, "server wait"):
            server = _acquire(lesson_id, limits)
    except ServerError as exc:
        run.close(None, str(exc), False)  # "failed to start": every exercise fails alike
        return run.outcomes
    t_copy = time.perf_counter()
    workdir = tempfile.mkdtemp(prefix="recon-grade-", dir=limits.workdir_root)
    healthy = False
    try:
        copy = Path(workdir) / path.name
        shutil.copyfile(path, copy)
        request = {
            "lesson": lesson_id,
            "exercises": list(exercises),
            "file": str(copy),
            "display_name": path.name,
            "workdir": workdir,
            "env": _child_env(workdir),
            "seed": limits.seed,
            "cpu_s": limits.cpu_limit_s,
            "memory_mb": limits.memory_mb,
            "file_mb": limits.file_mb,
            "nproc": limits.nproc,
            "uid": None if user is None else user.pw_uid,
            "gid": None if user is None else user.pw_gid,
            "server_pid": server.pid,
            "token": token,
            "unreadable": list(unreadable if unreadable is not None else (str(LESSONS_DIR), str(_GRADING_DIR))),
        }
        if user is not None:
            for p in (workdir, copy):
                os.chown(p, user.pw_uid, user.pw_gid)
        read_fd, write_fd = os.pipe()
        # stdout and stderr: unnamed files of the grader's (the child gets their descriptors only)
        with tempfile.TemporaryFile() as out, tempfile.TemporaryFile() as err:
            run.restart_clock()  # the wall clock starts with the child, not with the wait for a server
            try:
                proc = server.fork(request, (write_fd, out.fileno(), err.fileno()))
            except ServerError as exc:
                os.close(read_fd)
                run.close(None, str(exc), False)
                return run.outcomes
            finally:
                os.close(write_fd)
            t_forked = time.perf_counter()
            timing.note(who, "copy + fork", t_copy, t_forked)
            c_read = time.thread_time()
            killed = run.collect(proc, read_fd)
            timing.note(who, "grader reads", t_forked, time.perf_counter(), time.thread_time() - c_read)
            healthy = proc.returncode is not None and not server.broken
            run.close(proc.returncode, _tail(err), killed)
            if timing.active():
                run.note_timing(who, t_forked, proc.cpu_s)
    finally:
        t_clean = time.perf_counter()
        shutil.rmtree(workdir, ignore_errors=True)
        _release(server, healthy)
        timing.note(who, "cleanup", t_clean, time.perf_counter())
    return run.outcomes


class ServerError(RuntimeError):
    """The grading server did not start, or stopped answering (the message says what it printed)."""


_EOF = object()  # the other end of the socket is closed


class GradingServer:
    """One `python -m sandbox.grading.child LESSON FD` process: the trusted imports of a lesson
    done once, then a fork per submission (`fork`), each child reaped by the server, which
    reports its exit status. The grader talks to it over a Unix socket pair (SOCK_SEQPACKET: one
    JSON message per datagram, descriptors passed with SCM_RIGHTS). It serves one child at a
    time; `_acquire` keeps a pool of them (one per busy worker), each for one lesson and seed
    (its children start with that seed's references)."""

    def __init__(
        self, lesson_id: str, start_timeout_s: float, seed: int | None = None, origin: GradingServer | None = None
    ):
        self.lesson_id, self.seed = lesson_id, seed
        self.broken = False
        self.proc: subprocess.Popen | None = None
        self.pidfd: int | None = None  # a clone's (it is not our child: no Popen to wait on)
        self.folder = tempfile.mkdtemp(prefix="recon-grade-server-")  # its HOME and cwd
        self.log: IO[bytes] = tempfile.TemporaryFile() if origin is None else _reopen(origin.log)
        self.sock, theirs = socket.socketpair(socket.AF_UNIX, socket.SOCK_SEQPACKET)
        t_start = time.perf_counter()
        if origin is not None:
            self._clone_of(origin, theirs, start_timeout_s, t_start)
            return
        try:
            self.proc = subprocess.Popen(
                [
                    sys.executable,
                    "-I",
                    "-B",
                    "-m",
                    "sandbox.grading.child",
                    lesson_id,
                    str(theirs.fileno()),
                    *([] if seed is None else [str(int(seed))]),  # the seed of its references
                ],
                cwd=self.folder,
                env=_server_env(self.folder),
                stdin=subprocess.DEVNULL,
                stdout=self.log,
                stderr=self.log,
                pass_fds=(theirs.fileno(),),
                start_new_session=True,  # a Ctrl-C of the grader reaches it as the socket's end, not as SIGINT
                close_fds=True,
            )
        except OSError as exc:
            self.close()
            raise ServerError(f"the grading server for lesson {lesson_id} could not be started: {exc}") from None
        finally:
            theirs.close()
        msg = self._receive(start_timeout_s)
        if not isinstance(msg, dict) or msg.get("kind") != "ready":
            why = "did not answer" if msg is None else "stopped"
            tail = self.stderr_tail()
            self.close()
            raise ServerError(
                f"the grading server for lesson {lesson_id} {why} within {start_timeout_s:g} s of its start: {tail}"
            )
        self.pid = int(msg["pid"])
        timing.note("", "server start", t_start, time.perf_counter(), _number(msg.get("cpu_s")))

    def _clone_of(self, origin: GradingServer, theirs: socket.socket, timeout_s: float, t_start: float) -> None:
        """Become the handle of a copy of the idle server `origin` (see `clone`)."""
        try:
            origin._send({"kind": "clone"}, (theirs.fileno(),))
        except ServerError:
            self.close()
            raise
        finally:
            theirs.close()
        msg = self._receive(timeout_s)
        try:
            if not isinstance(msg, dict) or msg.get("kind") != "ready":
                raise OSError("no answer" if msg is None else "it stopped")
            self.pid = int(msg["pid"])
            self.pidfd = os.pidfd_open(self.pid)  # alive and waiting on us: the pid is its own
        except (OSError, AttributeError, ValueError) as exc:
            self.close()
            raise ServerError(f"the grading server for lesson {self.lesson_id} could not be copied: {exc}") from None
        timing.note("", "server clone", t_start, time.perf_counter())

    def clone(self, start_timeout_s: float = 60.0) -> GradingServer:
        """A second server for the same lesson and seed, forked from this idle one with its
        imports and references done (milliseconds, against the seconds of a start): the
        server forks it twice, so it is no process's child but init's, lives on its own, and
        ends as a server does, when its socket closes. Raises ServerError."""
        return GradingServer(self.lesson_id, start_timeout_s, self.seed, origin=self)

    def alive(self) -> bool:
        if self.broken:
            return False
        if self.proc is not None:
            return self.proc.poll() is None
        return self.pidfd is not None and not select.select([self.pidfd], [], [], 0)[0]

    def _receive(self, timeout_s: float):
        """The next message (a dict), None after `timeout_s`, `_EOF` when the server is gone."""
        try:
            ready, _, _ = select.select([self.sock], [], [], max(0.0, timeout_s))
            if not ready:
                return None
            data = self.sock.recv(1 << 16)
        except OSError:
            data = b""
        if not data:
            self.broken = True
            return _EOF
        try:
            msg = json.loads(data)
        except ValueError:
            msg = None
        if not isinstance(msg, dict):
            self.broken = True
            return _EOF
        return msg

    def _send(self, msg: dict, fds: tuple[int, ...] = ()) -> None:
        try:
            socket.send_fds(self.sock, [json.dumps(msg).encode()], list(fds))
        except OSError as exc:
            self.broken = True
            raise ServerError(f"the grading server for lesson {self.lesson_id} stopped: {exc}") from None

    def fork(self, request: dict, fds: tuple[int, int, int]) -> ForkedChild:
        """A child for `request`, given (result pipe, stdout, stderr); it starts at once."""
        self._send({"kind": "fork", "request": request}, fds)
        msg = self._receive(60.0)
        if not isinstance(msg, dict) or msg.get("kind") != "started":
            self.broken = True
            raise ServerError(
                f"the grading server for lesson {self.lesson_id} did not fork a child: {self.stderr_tail()}"
            )
        return ForkedChild(self, int(msg["pid"]))

    def stderr_tail(self, n: int = 1000) -> str:
        return _tail(self.log, n)

    def close(self) -> None:
        """End the server (its children die with it: SIGKILL at its exit) and remove its folder."""
        self.broken = True
        try:
            self.sock.close()  # the server reads the end of the socket and exits
        except OSError:
            pass
        proc = getattr(self, "proc", None)
        if proc is not None:
            try:
                proc.wait(timeout=5)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()
        pidfd = getattr(self, "pidfd", None)
        if pidfd is not None:  # a clone: wait for its exit through its pidfd, else kill it
            self.pidfd = None
            try:
                if not select.select([pidfd], [], [], 5.0)[0]:
                    signal.pidfd_send_signal(pidfd, signal.SIGKILL)
            except OSError:
                pass
            finally:
                os.close(pidfd)
        shutil.rmtree(self.folder, ignore_errors=True)
        self.log.close()


class ForkedChild:
    """The grader's handle on a child forked by a `GradingServer` (like a Popen: `pid`,
    `poll()`, `returncode`; negative: killed by that signal)."""

    def __init__(self, server: GradingServer, pid: int):
        self.server, self.pid = server, pid
        self.returncode: int | None = None
        self.cpu_s: float | None = None  # the child's CPU seconds, as the server reaped them

    def _take(self, msg) -> None:
        if msg is _EOF:  # the server died; the child got SIGKILL with it
            self.returncode = -signal.SIGKILL
        elif isinstance(msg, dict) and msg.get("kind") == "exit":
            self.returncode = int(msg.get("code", -signal.SIGKILL))
            self.cpu_s = _number(msg.get("cpu_s"))

    def poll(self) -> int | None:
        if self.returncode is None:
            self._take(self.server._receive(0.0))
        return self.returncode

    def kill(self, timeout_s: float = 10.0) -> None:
        t0 = time.perf_counter()
        try:
            self._kill(timeout_s)
        finally:
            timing.note("", "reap", t0, time.perf_counter())

    def _kill(self, timeout_s: float) -> None:
        """SIGKILL the child's process group (done by the server, which has not reaped it yet, so
        the pid cannot be another process's) and wait for its exit status."""
        if self.returncode is not None:
            return
        try:
            self.server._send({"kind": "kill"})
        except ServerError:
            self.returncode = -signal.SIGKILL
            return
        deadline = time.monotonic() + timeout_s
        while self.returncode is None:
            msg = self.server._receive(deadline - time.monotonic())
            if msg is None:  # no answer: end the server, and the child with it
                self.server.close()
                self.returncode = -signal.SIGKILL
                return
            self._take(msg)


#: Idle grading servers kept for the next submissions (each holds its lesson's imports, a few
#: hundred MB); the least recently used beyond this are ended.
MAX_IDLE_SERVERS = 4
_POOL_LOCK = threading.Lock()
_IDLE: list[GradingServer] = []


_STARTING: dict[tuple, threading.Event] = {}  # (lesson, seed) -> set when its server has started
_WAITING: dict[tuple, int] = {}  # (lesson, seed) -> workers waiting for that server


def _take_idle(key: tuple) -> GradingServer | None:
    """An idle live server for (lesson, seed), out of the pool (call with _POOL_LOCK held)."""
    for server in reversed(_IDLE):
        if (server.lesson_id, server.seed) == key:
            _IDLE.remove(server)
            if server.alive():
                return server
            server.close()
            break
    return None


def _acquire(lesson_id: str, limits: Limits) -> GradingServer:
    """An idle server for the lesson and seed, or a new one. Workers that ask while one is
    starting wait for it: it is then copied for each of them (`GradingServer.clone`), so a
    batch of N workers imports once, not N times at once on the same cores; a worker whose
    copy fails starts a server of its own."""
    key = (lesson_id, limits.seed)
    # a loaded machine takes its time over the imports; a broken install fails within this
    timeout_s = max(120.0, limits.wall_s)
    with _POOL_LOCK:
        server = _take_idle(key)
        if server is not None:
            return server
        event = _STARTING.get(key)
        starter = event is None
        if event is None:
            event = _STARTING[key] = threading.Event()
        else:
            _WAITING[key] = _WAITING.get(key, 0) + 1
    if not starter:
        event.wait()
        with _POOL_LOCK:
            _WAITING[key] -= 1
            server = _take_idle(key)
        return server if server is not None else GradingServer(lesson_id, timeout_s, limits.seed)
    try:
        server = GradingServer(lesson_id, timeout_s, limits.seed)
        with _POOL_LOCK:
            wanted = _WAITING.get(key, 0)
        copies = []
        for _ in range(wanted):
            try:
                copies.append(server.clone(timeout_s))
            except ServerError:
                break
        with _POOL_LOCK:
            _IDLE.extend(copies)
        return server
    finally:
        with _POOL_LOCK:
            del _STARTING[key]
        event.set()


def _release(server: GradingServer, healthy: bool) -> None:
    if not (healthy and server.alive()):
        server.close()
        return
    with _POOL_LOCK:
        _IDLE.append(server)
        excess = _IDLE[:-MAX_IDLE_SERVERS]
        del _IDLE[:-MAX_IDLE_SERVERS]
    for old in excess:
        old.close()


def shutdown_servers() -> None:
    """End every idle grading server (at exit; a benchmark between runs)."""
    with _POOL_LOCK:
        servers = list(_IDLE)
        _IDLE.clear()
    for server in servers:
        server.close()


atexit.register(shutdown_servers)


class _Run:
    """The parent's view of one child: which phase it is in, each exercise's outcome."""

    def __init__(self, exercises: list[str], limits: Limits, token: str | None = None):
        self.exercises, self.limits = exercises, limits
        self.outcomes: dict[str, ChildOutcome] = {}
        self.current: ChildOutcome | None = None  # the exercise being collected
        self.phase = "start"  # start -> ready -> loaded -> done
        self.load_failure: str | None = None
        self.started = self.phase_start = time.monotonic()
        self.malformed: str | None = None
        self.token = token  # the child's messages carry it ("t"); None: not checked
        self.marks: list[tuple[str, float]] = []  # (message kind, perf_counter at its arrival): `timing`

    def restart_clock(self) -> None:
        self.started = self.phase_start = time.monotonic()

    # -- messages ------------------------------------------------------------------------------
    def handle(self, line: bytes) -> bool:
        """Take one message; True when the child is done (the rest is not read)."""
        try:
            msg = json.loads(line)
            kind = msg["kind"]
        except (ValueError, KeyError, TypeError, RecursionError):  # (a forged line nested 10^5 deep)
            self.malformed = "sent a malformed message to the grader (wrote to its channel?)"
            return True
        if self.token is not None and msg.get("t") != self.token:
            # the student's code wrote to the channel: the trusted code's lines carry the token,
            # which lives only where the student cannot look (the frames, the raw memory)
            self.malformed = "a message on the grader's channel was not the grader's (your code wrote to it?)"
            return True
        cur = self.current
        self.marks.append((str(kind), time.perf_counter()))
        if kind == "ready":
            self.phase = "ready"
        elif kind == "loaded":
            self.phase = "loaded"
        elif kind == "begin":
            name = str(msg.get("exercise"))
            if name not in self.exercises or name in self.outcomes:
                self.malformed = "sent a message about an exercise it was not asked for"
                return True
            self.current = self.outcomes[name] = ChildOutcome()
            self.phase_start = time.monotonic()
        elif kind == "function" and cur is not None:
            cur.module = str(msg.get("module", ""))
        elif kind == "value" and cur is not None:
            cur.values.append(msg.get("value"))
        elif kind == "error":
            text = str(msg.get("message", "failed"))[:2000]
            if msg.get("where") == "load" or cur is None:
                self.load_failure = text
            else:
                cur.error = text
        elif kind == "end" and cur is not None:
            cur.tripped = [str(t) for t in msg.get("tripped", [])][:20]
            cur.finished = True
            cur.seconds = time.monotonic() - self.phase_start
            self.current = None
        elif kind == "done":
            self.phase = "done"
            return True
        return False

    def collect(self, proc: ForkedChild, fd: int):
        """Read until the child closes the pipe or says done; the wall clock restarts at each
        exercise. Returns True when killed at the wall-clock limit, None for a flood."""
        buffer, total = b"", 0
        killed: bool | None = False
        try:
            while True:
                remaining = self.phase_start + self.limits.wall_s - time.monotonic()
                if remaining <= 0:
                    killed = True
                    break
                ready, _, _ = select.select([fd], [], [], min(remaining, 0.5))
                if not ready:
                    if proc.poll() is not None:  # exited; a grandchild may hold the pipe: read briefly
                        ready, _, _ = select.select([fd], [], [], 0.2)
                        if not ready:
                            break
                    continue
                chunk = os.read(fd, 1 << 16)
                if not chunk:
                    break
                total += len(chunk)
                if total > MAX_MESSAGE_CHARS:
                    self.malformed = f"sent more than {MAX_MESSAGE_CHARS / 1e6:g} MB of results (returned huge arrays?)"
                    killed = None
                    break
                buffer += chunk
                *lines, buffer = buffer.split(b"\n")
                if any(self.handle(line) for line in lines):
                    break
        finally:
            os.close(fd)
        proc.kill()  # the whole process group, whatever it left behind
        return killed

    def note_timing(self, who: str, forked_s: float, cpu_s: float | None) -> None:
        """The child's phases as the grader saw its messages arrive (`timing`)."""
        previous = begin = forked_s
        for kind, when in self.marks:
            if kind == "ready":
                timing.note(who, "child setup", forked_s, when)
            elif kind == "loaded":
                timing.note(who, "child load", previous, when)
            elif kind == "begin":
                begin = when
            elif kind == "end":
                timing.note(who, "child exercise", begin, when)
            previous = when
        timing.note(who, "collect", forked_s, previous, cpu_s)

    def close(self, code: int | None, stderr_tail: str, killed) -> None:
        """Name the reason of an abnormal end, on the exercise (or the loading) it hit."""
        if self.phase == "done" and self.malformed is None:
            return
        loading = self.phase != "loaded" or (self.load_failure is not None)
        if self.load_failure is not None:
            why = self.load_failure
        elif self.malformed is not None:
            why = self.malformed
        elif killed is True:
            where = (
                "while loading your file (top-level code: imports, class bodies, default arguments)"
                if self.current is None
                else "while running the exercise"
            )
            why = (
                f"killed after the wall-clock limit of {self.limits.wall_s:g} s {where}: an endless loop, "
                "or far too slow"
            )
        else:
            why = _describe_exit(
                code,
                self.limits,
                self.current is None and loading,
                stderr_tail,
                time.monotonic() - self.phase_start,
                self.phase != "start",
            )
        if self.current is not None:  # died inside an exercise: that one fails, the rest are re-run
            self.current.error = self.current.error or why
            self.current.exit_status, self.current.stderr_tail = code, stderr_tail
            self.current.seconds = time.monotonic() - self.phase_start
        elif self.phase != "loaded" or self.load_failure is not None:  # the file never loaded: all fail alike
            for name in self.exercises:
                if name not in self.outcomes:
                    self.outcomes[name] = ChildOutcome(
                        error=why,
                        load_error=True,
                        exit_status=code,
                        stderr_tail=stderr_tail,
                        seconds=time.monotonic() - self.started,
                    )
        # (between exercises: the ones not begun are simply absent; grade_file re-runs them)


def _describe_exit(
    code: int | None, limits: Limits, loading: bool, stderr_tail: str, seconds: float, started: bool
) -> str:
    where = "while loading your file" if loading else "before the exercise finished"
    if code is not None and code < 0:
        sig = -code
        if sig == signal.SIGXCPU or (sig == signal.SIGKILL and seconds >= 0.9 * limits.cpu_limit_s):
            return f"killed {where}: used more than the CPU-time limit of {limits.cpu_limit_s:g} s"
        if sig == signal.SIGSEGV:
            return f"crashed {where} (segmentation fault; ran out of memory in C code, or a broken extension)"
        if sig == signal.SIGXFSZ:
            return (
                f"the grading process was killed {where}: it wrote more than the file-size limit of "
                f"{limits.file_mb} MiB (printing megabytes, or writing a huge file?)"
            )
        name = signal.Signals(sig).name if sig in signal.Signals._value2member_map_ else str(sig)
        return f"the grading process was killed by {name} {where}"
    if "MemoryError" in stderr_tail:
        return f"ran out of memory {where} (the limit is {limits.memory_mb} MB)"
    if not started:
        return f"the grader's child process failed to start (exit status {code}): {stderr_tail[-300:]}"
    return (
        f"the grading process exited with status {code} {where}: sys.exit() or os._exit() in your code? "
        "The grader calls your functions; they must return"
    )


def _number(value) -> float | None:
    return float(value) if isinstance(value, (int, float)) and not isinstance(value, bool) else None


def _reopen(fh: IO[bytes]) -> IO[bytes]:
    """A second handle on the open file `fh`, with its own offset (a clone's log is its
    origin's: they share stdout and stderr)."""
    try:
        return open(f"/proc/self/fd/{fh.fileno()}", "rb")  # closed with the server
    except OSError:
        return os.fdopen(os.dup(fh.fileno()), "rb")


def _tail(fh, n: int = 2000) -> str:
    """The last `n` bytes of an open binary file, as text."""
    try:
        fh.flush()
        fh.seek(0, os.SEEK_END)
        fh.seek(max(0, fh.tell() - n))
        return fh.read().decode("utf-8", "replace")
    except (OSError, ValueError):
        return ""


__all__ = ["Limits", "ChildOutcome", "run_in_child", "GradingServer", "ForkedChild", "ServerError", "shutdown_servers"]
