"""What the student's code may not do: the audit hook, the library tripwire, the import check.

- `install_audit_hook(workdir, unreadable, readable)`: in the child, before the student's file
  is loaded. Refuses (PermissionError) starting processes (os.system, subprocess, exec, spawn,
  fork), sockets, ctypes loading/symbol lookup/raw memory, signals to other processes, opening
  a file for writing (and removing, renaming, linking, chmod...) outside `workdir`, reading the
  solution files (`unreadable`: the lessons folder, the graders, their bytecode too), reading
  anything outside `readable` (the Python installation, the package, system folders: not other
  students' files, not the grader's), another process's /proc files (the grader's memory), and
  the introspection that reaches the grader's own objects in this process (frames, tracebacks'
  frames, the garbage collector's object lists, trace functions): the child computes the
  references too, in the grader's frames. An audit hook cannot be removed, but C code (a C
  extension, ctypes loaded before the hook) does not go through it: see docs/instructors.md.
- `install_tripwire(dotted_names)`: in the child, wraps the library functions that solve an
  exercise; a call while the student's function runs is recorded (`tripped()`), and the
  exercise is refused. The child is not trusted, so this is a second line behind:
- `forbidden_uses(source, function, names)`: in the parent, on the submission's text: the
  exercise function refers to (or the file imports under the exercise's name) a library object
  that solves the exercise.
"""

from __future__ import annotations

import ast
import importlib
import os
import sys
import types
from collections.abc import Iterable
from pathlib import Path

#: Audit events refused outright (processes, network, ctypes, signals).
REFUSED_EVENTS = frozenset(
    {
        "os.system",
        "os.exec",
        "os.spawn",
        "os.posix_spawn",
        "os.fork",
        "os.forkpty",
        "os.startfile",
        "subprocess.Popen",
        "pty.spawn",
        "os.kill",
        "os.killpg",
        "signal.pthread_kill",
        "socket.__new__",
        "socket.connect",
        "socket.bind",
        "socket.getaddrinfo",
        "socket.sendto",
        "ctypes.dlopen",
        "ctypes.dlsym",
        "ctypes.dlsym/handle",
        "ctypes.cdata",
        "ctypes.cdata/buffer",
        "ctypes.addressof",
        "ctypes.string_at",
        "ctypes.wstring_at",
        "ctypes.call_function",
        "sys._current_frames",
        "sys.addaudithook",  # a hook of the student's would be handed the events' frames and objects
        "cpython.PyInterpreterState_New",  # a sub-interpreter runs without this interpreter's hook
        "resource.prlimit",  # another process's limits (as root: the grader's, to crash it)
        "webbrowser.open",
        "urllib.Request",
    }
)
#: Modules whose (re)loading is refused: a fresh _posixsubprocess would bring back fork_exec, a
#: fresh _signal, _thread, posix or _imp their unguarded functions; _sqlite3 (ATTACH DATABASE),
#: readline (write_history_file) and _posixshmem write files from C, without an audit event.
REFUSED_IMPORTS = frozenset(
    {"_posixsubprocess", "_signal", "_thread", "posix", "_imp", "_sqlite3", "readline", "_posixshmem"}
)
#: Prefixes of modules refused outright: CPython's test helpers (`_testcapi` runs code in a
#: sub-interpreter, pokes at memory) and its experimental `_xxsubinterpreters`.
REFUSED_IMPORT_PREFIXES = ("_test", "_xx")
#: Audit events that change the file system: the argument positions holding a path.
PATH_EVENTS = {
    "os.remove": (0,),
    "os.rmdir": (0,),
    "os.mkdir": (0,),
    "os.rename": (0, 1),
    "os.replace": (0, 1),
    "os.link": (0, 1),
    "os.symlink": (1,),
    "os.truncate": (0,),
    "os.chmod": (0,),
    "os.chown": (0,),
    "os.chflags": (0,),
    "os.lchflags": (0,),
    "os.lchown": (0,),
    "os.utime": (0,),
    "os.mkfifo": (0,),
    "os.mknod": (0,),
    "shutil.rmtree": (0,),
    "shutil.copyfile": (1,),
    "shutil.copymode": (1,),
    "shutil.copystat": (1,),
    "shutil.copytree": (1,),
    "shutil.move": (0, 1),
    "shutil.chown": (0,),
    "os.setxattr": (0,),
    "os.removexattr": (0,),
}
#: For those events, the argument position of the folder descriptor (dir_fd) each path is
#: relative to: the hook resolves such a path in that folder, not in the current one.
DIR_FD_OF = {
    "os.remove": {0: 1},
    "os.rmdir": {0: 1},
    "os.mkdir": {0: 2},
    "os.rename": {0: 2, 1: 3},
    "os.replace": {0: 2, 1: 3},
    "os.link": {0: 2, 1: 3},
    "os.symlink": {1: 2},
    "os.chmod": {0: 2},
    "os.chown": {0: 3},
    "os.utime": {0: 3},
    "os.mkfifo": {0: 2},
}


def _at(path, dir_fd=None):
    """`path` as the kernel will find it: relative to the folder of `dir_fd` when one is given
    (CPython's events pass -1 for none), the file of a descriptor when `path` is one."""
    try:
        if isinstance(path, int):
            return os.readlink(f"/proc/self/fd/{path}")
        if dir_fd is None or dir_fd == -1 or os.path.isabs(os.fsdecode(path)):
            return path
        return os.path.join(os.readlink(f"/proc/self/fd/{dir_fd}"), os.fsdecode(path))
    except (OSError, TypeError, ValueError):
        return "/proc/unknown-descriptor"  # not inside any folder: refused where that matters


_WRITE_FLAGS = os.O_WRONLY | os.O_RDWR | os.O_CREAT | os.O_TRUNC | os.O_APPEND
#: Audit events that hand out the interpreter's frames or its every object: from a frame, the
#: grader's locals (the references the child computes too) and the harness are one f_back away.
INTROSPECTION_EVENTS = frozenset(
    {
        "_thread.start_new_thread",  # (3.13's event; 3.11 has none: see _guard_signal_handlers)
        "sys._getframe",
        "sys._getframemodulename",
        "sys._current_exceptions",
        "sys.settrace",
        "sys.setprofile",
        "gc.get_objects",
        "gc.get_referrers",
        "gc.get_referents",
    }
)
#: Attributes whose reading is audited ("object.__getattr__") and that give a frame.
FRAME_ATTRIBUTES = frozenset({"tb_frame", "gi_frame", "cr_frame", "ag_frame"})
#: System folders every process reads (libraries, fonts, locale, CPU facts); see `readable_roots`.
SYSTEM_READABLE = ("/usr", "/lib", "/lib32", "/lib64", "/bin", "/etc", "/sys", "/opt")
#: The devices a child may read: not /dev as a whole (as root, /dev/sda holds every file's bytes).
DEVICES_READABLE = ("/dev/null", "/dev/zero", "/dev/random", "/dev/urandom", "/dev/full")


class Refused(PermissionError, ValueError):
    """What the audit hook raises. Also a ValueError: `sys._getframe` raises ValueError when
    the stack is not deep enough, so the standard library's callers (namedtuple, typing,
    logging, enum) fall back as they do then, instead of failing a correct submission."""


def readable_roots(workdir: str | Path, extra: Iterable[str | Path] = ()) -> list[str]:
    """The folders a child may read: its own, the Python installation (sys.prefix, every
    folder on sys.path, the folders of the imported top-level packages), the package and its
    worlds, the system folders (`SYSTEM_READABLE`, `DEVICES_READABLE`) and `extra`."""
    import sandbox

    roots = [str(workdir), sys.prefix, sys.base_prefix, sys.exec_prefix, *SYSTEM_READABLE, *DEVICES_READABLE, *extra]
    roots += [p for p in sys.path if p and os.path.isabs(p)]
    roots += list(getattr(sandbox, "__path__", []))
    # what the folders on sys.path link to, as real paths (a venv reading another's packages
    # through a .pth folder of symlinks), and the folders the imported top-level packages live in
    for folder in [p for p in sys.path if p and os.path.isabs(p)]:
        try:
            with os.scandir(folder) as entries:
                roots += [os.path.realpath(e.path) for e in entries if e.is_symlink()]
        except OSError:  # a zip, a folder that does not exist
            continue
    for name, module in list(sys.modules.items()):
        file = getattr(module, "__file__", None)
        if "." not in name and isinstance(file, str) and os.path.isabs(file):
            roots.append(os.path.dirname(file))
    try:  # the shipped worlds (a clone's top-level worlds/, outside the package)
        from sandbox.resources import worlds_dir

        roots.append(str(worlds_dir()))
    except (ImportError, OSError, ValueError):  # a broken install: the scenario loader says so itself
        pass
    return sorted({os.path.realpath(r) for r in roots})


def _inside(path, root: str) -> bool:
    try:
        full = os.path.realpath(os.fsdecode(path))
    except (TypeError, ValueError):
        return False
    return full == root or full.startswith(root + os.sep)


def _bytecode_prefix(path: str) -> str | None:
    """`folder/__pycache__/name.` for a hidden `folder/name.py`: its compiled copy is it too."""
    folder, name = os.path.split(path)
    stem, ext = os.path.splitext(name)
    return os.path.join(folder, "__pycache__", stem + ".") if ext == ".py" else None


class Seal:
    """The switch of the hook's introspection refusals (`install_audit_hook` returns it): on
    while the student's code may run; the child's trusted code opens it briefly (`unsealed`)
    to describe an exception. Held in the child's locals only: frames and the garbage
    collector's lists, the only ways to reach it, are what it refuses."""

    def __init__(self) -> None:
        self.on = False

    def unsealed(self):
        import contextlib

        @contextlib.contextmanager
        def opened():
            was, self.on = self.on, False
            try:
                yield
            finally:
                self.on = was

        return opened()


#: Files and folders a child may create or write in its folder (each at most RLIMIT_FSIZE).
MAX_WRITTEN_FILES = 64
#: Audit events that create a path: the position of the path created.
CREATING_EVENTS = {"os.mkdir": 0, "os.symlink": 1, "os.link": 1, "os.mkfifo": 0, "os.mknod": 0}
#: Raw memory: read as bytes, it holds every object of the process (the references included).
RAW_MEMORY = ("/dev/mem", "/dev/kmem", "/dev/port", "/proc/kcore")


def _other_process(full: str) -> bool:
    """A /proc/<pid> path of another process (its memory, environment, descriptors), or any
    process's raw memory (/proc/<pid>/mem, its own too: the child computes references)."""
    if full in RAW_MEMORY:
        return True
    if not full.startswith("/proc/"):
        return False
    first, _, rest = full[len("/proc/") :].partition(os.sep)
    if not first.isdigit():
        return False
    if int(first) != os.getpid():
        return True
    # its own raw memory, and its descriptors reopened by name (its result pipe's /proc/self/fd/3
    # opened for reading would read the grader's lines)
    parts = rest.split(os.sep)
    return parts[-1] in ("mem", "pagemap") or "fd" in parts or "map_files" in parts


def install_audit_hook(
    workdir: str | Path, unreadable: Iterable[str | Path] = (), readable: Iterable[str | Path] | None = None
) -> Seal:
    """Refuse, from now on in this process, what the module docstring lists.

    readable: the only folders reading is allowed in (None: everywhere but `unreadable`).
    Returns the `Seal` of the introspection refusals, off: the caller turns it on before the
    student's code runs.
    """
    root = os.path.realpath(workdir)
    hidden = tuple(os.path.realpath(p) for p in unreadable)
    compiled = tuple(b for b in map(_bytecode_prefix, hidden) if b)
    allowed = None if readable is None else tuple(os.path.realpath(p) for p in readable)
    seal = Seal()
    # code that may look at frames: the library's own files (cvxpy's warn reads its caller's
    # frame), never the child's folder (the submission) nor code without a file ("<string>")
    trusted = tuple(a for a in (allowed or ()) if not _inside(a, root) and not _inside(root, a))
    inside_hook = [False]

    def untrusted_on_stack() -> bool:
        """True when a frame of the submission (or of code with no file of the installation)
        is on the stack: the frames (or objects) asked for could reach it."""
        if readable is None:
            return True
        if inside_hook[0]:  # the hook's own look at the stack below raises the event again
            return False
        inside_hook[0] = True
        try:
            frame: types.FrameType | None = sys._getframe(1)
            while frame is not None:
                name = frame.f_code.co_filename
                if not (name.startswith("<frozen ") or any(name.startswith(t + os.sep) for t in trusted)):
                    return True
                frame = frame.f_back
            return False
        finally:
            inside_hook[0] = False

    written: set[str] = set()

    def count_written(path) -> None:
        """RLIMIT_FSIZE caps each file; this caps their number (a disk filled 64 MiB at a time)."""
        try:
            written.add(os.path.realpath(os.fsdecode(path)))
        except (TypeError, ValueError):
            return
        if len(written) > MAX_WRITTEN_FILES:
            raise Refused(
                f"not allowed while grading: writing more than {MAX_WRITTEN_FILES} files or folders "
                "(the grader runs your functions: they need none)"
            )

    def refuse_read(path) -> str | None:
        try:
            full = os.path.realpath(os.fsdecode(path))
        except (TypeError, ValueError):
            return None
        if any(_inside(full, h) for h in hidden) or any(full.startswith(b) for b in compiled):
            return f"reading {full!r} (solutions and graders)"
        if _other_process(full):
            return f"reading {full!r} (another process's files, or raw memory)"
        if allowed is not None and not full.startswith("/proc/") and not any(_inside(full, a) for a in allowed):
            return f"reading {full!r} (outside the Python installation and the submission's folder)"
        return None

    def hook(event: str, args: tuple) -> None:
        if (
            event == "import"
            and args
            and (args[0] in REFUSED_IMPORTS or str(args[0]).startswith(REFUSED_IMPORT_PREFIXES))
        ):
            raise Refused(f"not allowed while grading: importing {args[0]} afresh (it would undo a guard)")
        if event in REFUSED_EVENTS:
            raise Refused(f"not allowed while grading: {event} (the grader runs your functions only)")
        if (
            seal.on
            and (
                event in INTROSPECTION_EVENTS
                or (event == "object.__getattr__" and len(args) > 1 and args[1] in FRAME_ATTRIBUTES)
            )
            and untrusted_on_stack()
        ):
            what = args[1] if event == "object.__getattr__" else event
            why = (
                "a thread (it could change the library between the grader's checks)"
                if event.startswith("_thread")
                else "the grader's frames and objects are not yours to read"
            )
            raise Refused(f"not allowed while grading: {what} ({why})")
        if event == "open":
            path, mode, flags = (*tuple(args), None, None, None)[:3]
            if isinstance(path, int):  # an existing descriptor (os.fdopen): only reading
                if isinstance(mode, str) and any(c in mode for c in "wax+"):
                    raise Refused("not allowed while grading: writing to a file descriptor")
                return
            writing = (isinstance(mode, str) and any(c in mode for c in "wax+")) or (
                isinstance(flags, int) and flags & _WRITE_FLAGS
            )
            if writing and not _inside(path, root):
                raise Refused(
                    f"not allowed while grading: writing {os.fsdecode(path)!r} outside the submission's folder"
                )
            if writing:
                count_written(path)
            unreadable_why = refuse_read(path)
            if unreadable_why:
                raise Refused(f"not allowed while grading: {unreadable_why}")
            return
        created = CREATING_EVENTS.get(event)
        if created is not None and created < len(args) and not isinstance(args[created], int):
            count_written(args[created])
        positions = PATH_EVENTS.get(event)
        if positions:
            dir_fds = DIR_FD_OF.get(event, {})
            for i in positions:
                if i >= len(args) or args[i] is None:
                    continue
                dir_fd = args[dir_fds[i]] if i in dir_fds and dir_fds[i] < len(args) else None
                target = _at(args[i], dir_fd)
                if not _inside(target, root):
                    raise Refused(
                        f"not allowed while grading: {event} on {os.fsdecode(target)!r} outside the submission's folder"
                    )

    # subprocess's C helper starts processes without an audit event: disarm it (modules hold the
    # module, not the function), and refuse loading a fresh copy of it (the "import" event)
    try:
        import _posixsubprocess as helper
    except ImportError:  # not POSIX
        helper = None  # type: ignore[assignment]
    if helper is not None:

        def refused(*a, **k):
            raise Refused("not allowed while grading: starting a process")

        helper.fork_exec = refused

    def installed(path) -> bool:
        """A file of the installation (not the child's folder, not elsewhere)."""
        try:
            full = os.path.realpath(os.fsdecode(path))
        except (TypeError, ValueError):
            return False
        return readable is None or any(_inside(full, t) for t in trusted)

    _guard_signal_handlers(seal, untrusted_on_stack, installed)
    sys.addaudithook(hook)
    return seal


#: Library functions that load native code or write files from C (no audit event), refused
#: while the submission is on the stack: a shared library written into the child's folder
#: would run outside every guard; PyBullet's saveWorld writes a Python file where it is told.
NATIVE_LOADERS = (
    "casadi.external",
    "pybullet.loadPlugin",
    "pybullet.saveWorld",
    "pybullet.saveBullet",
    "pybullet.startStateLogging",
)


def _guard_signal_handlers(seal: Seal, untrusted_on_stack, installed) -> None:
    """A Python signal handler is called with the frame it interrupted (the grader's, with its
    references in its locals): refuse the student's (SIG_IGN and SIG_DFL stay allowed); and
    `signal.pidfd_send_signal`, and starting a thread. There is no audit event for any of them
    (in Python 3.11): the functions are replaced, in every module that holds them."""
    import _signal  # type: ignore[import-not-found]
    import signal

    def guard(original):
        def guarded(signalnum, handler):
            if callable(handler) and seal.on and untrusted_on_stack():
                raise Refused(
                    "not allowed while grading: a Python signal handler (it would be handed the grader's frames)"
                )
            return original(signalnum, handler)

        return _opaque(guarded)  # (a closure would hand out the original)

    # the Python wrapper (enums to ints) calls _signal.signal: both guarded
    replaced = {id(signal.signal): guard(signal.signal), id(_signal.signal): guard(_signal.signal)}
    if hasattr(_signal, "pidfd_send_signal"):  # no audit event: os.pidfd_open(pid), then this, kills it
        send = _signal.pidfd_send_signal

        def pidfd_guarded(*args, **kwargs):
            if seal.on and untrusted_on_stack():
                raise Refused("not allowed while grading: signal.pidfd_send_signal (signals to other processes)")
            return send(*args, **kwargs)

        replaced[id(send)] = _opaque(pidfd_guarded)
    # os.open(path, flags, dir_fd=fd): the "open" event has the path, not the folder it is
    # relative to; the hook would judge "grading/x.py" as inside the child's folder. The guard
    # opens the full path instead (shutil.rmtree's descriptors in the child's folder still work)
    posix_open = os.open

    def open_guarded(path, flags, mode=0o777, *, dir_fd=None):
        if dir_fd is None:
            return posix_open(path, flags, mode)
        # opened by its full path: the "open" event then judges the file the kernel would open
        return posix_open(_at(path, dir_fd), flags, mode)

    replaced[id(posix_open)] = _opaque(open_guarded)
    # os.mknod: no audit event either; as root, a disk's node in the child's own folder would
    # read as a file of that folder (the solutions' bytes)
    # os.mkfifo: no audit event either; as root, a FIFO named sitecustomize.py in site-packages
    # would hang every later Python start (the grader's) reading it
    for name in ("mknod", "mkfifo"):
        function = getattr(os, name, None)
        if function is not None:

            def refused_node(*args, _name=name, **kwargs):
                raise Refused(f"not allowed while grading: os.{_name} (device nodes and FIFOs)")

            replaced[id(function)] = _opaque(refused_node)
    # another process's scheduling (no audit event): as root, the grader reniced to 19 or
    # pinned to one core would make the batch's other submissions run out of time
    for name, pid_at in (
        ("setpriority", 1),
        ("sched_setaffinity", 0),
        ("sched_setscheduler", 0),
        ("sched_setparam", 0),
    ):
        function = getattr(os, name, None)
        if function is None:
            continue

        def own_only(*args, _f=function, _at=pid_at, _name=name, **kwargs):
            pid = args[_at] if len(args) > _at else 0
            if pid not in (0, os.getpid()) and seal.on and untrusted_on_stack():
                raise Refused(f"not allowed while grading: os.{_name} of another process")
            return _f(*args, **kwargs)

        replaced[id(function)] = _opaque(own_only)
    # threads: no audit event either in 3.11; one could patch and unpatch the library between
    # two integrity checks
    import _thread

    for name in ("start_new_thread", "start_new", "start_joinable_thread"):
        start = getattr(_thread, name, None)
        if start is not None and id(start) not in replaced:

            def thread_guarded(*args, _start=start, **kwargs):
                if seal.on and untrusted_on_stack():
                    raise Refused(
                        "not allowed while grading: a thread (it could change the library between the grader's checks)"
                    )
                return _start(*args, **kwargs)

            replaced[id(start)] = _opaque(thread_guarded)
    # native code: an extension module from outside the installation (written into the child's
    # folder, then imported by its path), and the libraries' own loaders
    import _imp

    create_dynamic = _imp.create_dynamic

    def create_guarded(spec, *args, **kwargs):
        origin = getattr(spec, "origin", None)
        if seal.on and not installed(origin) and untrusted_on_stack():
            raise Refused(f"not allowed while grading: loading native code from {origin!r} (a C extension of yours)")
        return create_dynamic(spec, *args, **kwargs)

    replaced[id(create_dynamic)] = _opaque(create_guarded)
    for dotted in NATIVE_LOADERS:
        module_name, _, attr = dotted.rpartition(".")
        loader = getattr(sys.modules.get(module_name), attr, None)
        if loader is None:
            continue

        def loader_refused(*args, _f=loader, _name=dotted, **kwargs):
            if seal.on and untrusted_on_stack():
                raise Refused(f"not allowed while grading: {_name} (native code, or files written from C)")
            return _f(*args, **kwargs)

        replaced[id(loader)] = _opaque(loader_refused)
    # every module holding one of them (`from signal import signal`; the Python wrapper's
    # `__wrapped__` is the C function: it must not stay reachable from a module either)
    for module in list(sys.modules.values()):
        d = getattr(module, "__dict__", None)
        if isinstance(d, dict):
            for name, value in list(d.items()):
                if id(value) in replaced and callable(value):
                    d[name] = replaced[id(value)]


# -- the library's implementations of the exercises -------------------------------------------
class Tripwire:
    """Counts calls of wrapped library objects made while the student's function runs."""

    def __init__(self):
        self.depth = 0
        self.hits: list[str] = []

    def student(self, fn):
        """`fn` wrapped so that the tripwire knows when the student's code is running."""

        def wrapped(*args, **kwargs):
            self.depth += 1
            try:
                return fn(*args, **kwargs)
            finally:
                self.depth -= 1

        return _opaque(wrapped)

    def _wrap(self, name: str, target):
        wire = self

        def tripped(*args, **kwargs):
            if wire.depth > 0 and name not in wire.hits:
                wire.hits.append(name)
            return target(*args, **kwargs)

        return _opaque(tripped)


#: Top-level packages whose functions and classes the child's library computations rely on.
INTEGRITY_ROOTS = (
    "sandbox",
    "numpy",
    "scipy",
    "cvxpy",
    "clarabel",
    "casadi",
    "pybullet",
    "matplotlib",
    "builtins",
    "json",
    "math",
)


class Integrity:
    """The identity of every callable (function, class, NumPy dispatcher, ufunc) of the trusted
    packages' modules (`INTEGRITY_ROOTS`, the grading modules excepted), and of every
    function, static/class method and property of their classes, taken before the student's
    file runs; `check()` raises Refused naming the first one replaced or deleted since (added
    names are not checked: imports add them).

    The child computes some values with the library (a solve with the student's block, a
    closed loop, a DPP flag); a student who replaced the library's functions (`is_dpp`, a
    class's `solve`, `numpy.allclose`, `builtins.abs`) would have the library compute what
    the grader checks. Checked before and after each such computation and at each exercise's
    end (`harness.Collect`), so a patch that is still in place when the library runs is found;
    one that puts the original back within the same computation is not (docs/instructors.md).
    """

    def __init__(self, roots: Iterable[str] = INTEGRITY_ROOTS):
        import types

        roots = tuple(roots)
        plain = (types.FunctionType, types.BuiltinFunctionType, type, types.ModuleType)  # (a package's submodules)
        _callable = callable
        members = (types.FunctionType, staticmethod, classmethod, property)
        self._entries: list[tuple[str, dict, tuple, tuple]] = []
        seen: set[int] = set()
        # sys.modules itself (the dict the import system uses, whatever `sys.modules` is later):
        # a module replaced there is what the grader's run-time imports would get
        trusted = {
            n: m
            for n, m in sys.modules.items()
            if m is not None and n.split(".")[0] in roots and not n.startswith("sandbox.grading")
        }
        self._add("sys.modules", sys.modules, tuple(trusted))
        for name, module in trusted.items():
            d = getattr(module, "__dict__", None)
            if not isinstance(d, dict):
                continue
            # functions, classes, and any other callable (NumPy's functions are dispatcher
            # objects, its ufuncs C objects): what a patch replaces
            keys = tuple(k for k, v in d.items() if isinstance(v, plain) or _callable(v))
            self._add(name, d, keys)
            for k in keys:
                cls = d[k]
                owner = getattr(cls, "__module__", None)
                if not isinstance(cls, type) or id(cls) in seen or not isinstance(owner, str):
                    continue
                if owner.split(".")[0] not in roots or owner.startswith("sandbox.grading"):
                    continue
                seen.add(id(cls))
                cd = cls.__dict__
                ck = tuple(m for m, v in cd.items() if isinstance(v, members))
                self._add(f"{owner}.{cls.__qualname__}", cd, ck)

    def _add(self, where: str, d, keys: tuple) -> None:
        self._entries.append((where, d, keys, tuple(d[k] for k in keys)))

    def check(self, _zip=zip) -> None:
        """Raise Refused when a snapshotted function or class is no longer the one it was: by
        identity (`==` would ask a replacement's `__eq__`); no builtin is looked up at call
        time (the student may have replaced them). (A loop: measured faster than C `map`s
        over the 3 000 small dicts.)"""
        for where, d, keys, values in self._entries:
            get = d.get
            for k, v in _zip(keys, values, strict=True):
                if get(k) is not v:
                    raise Refused(
                        f"not allowed while grading: your code replaced {where}.{k} (monkeypatching the "
                        "library, NumPy or builtins changes what the grader computes); leave them as they are"
                    )


def _opaque(fn):
    """`fn` behind a C wrapper that does not show it: a Python wrapper's `__closure__` would
    hand the student the tripwire (to reset) and the unwrapped library function (to call).
    An uncached `lru_cache` wrapper calls `fn` and exposes it only to the garbage collector's
    `get_referents`, which the audit hook refuses. It binds as a method, like a function."""
    import functools

    return functools._lru_cache_wrapper(fn, 0, False, functools._CacheInfo)  # type: ignore[call-arg]


def _resolve(dotted: str):
    """(owner, attribute, object) for 'package.module.Name' or 'package.module.Class.method'."""
    parts = dotted.split(".")
    for cut in range(len(parts) - 1, 0, -1):
        try:
            owner = importlib.import_module(".".join(parts[:cut]))
        except ImportError:
            continue
        for attr in parts[cut:-1]:
            owner = getattr(owner, attr)
        return owner, parts[-1], getattr(owner, parts[-1])
    raise ImportError(dotted)


def install_tripwire(dotted_names: Iterable[str]) -> Tripwire:
    """Wrap each named library object (functions, static methods, classes via __init__)."""
    wire = Tripwire()
    for dotted in dotted_names:
        owner, attr, obj = _resolve(dotted)
        if isinstance(obj, type):
            init = obj.__init__  # type: ignore[misc]
            obj.__init__ = wire._wrap(dotted, init)  # type: ignore[misc]
        elif isinstance(owner, type):
            raw = owner.__dict__.get(attr)
            wrapped = wire._wrap(dotted, obj)
            setattr(
                owner,
                attr,
                staticmethod(wrapped)
                if isinstance(raw, staticmethod)
                else classmethod(wire._wrap(dotted, raw.__func__))
                if isinstance(raw, classmethod)
                else wrapped,
            )
        else:
            wrapped = wire._wrap(dotted, obj)
            setattr(owner, attr, wrapped)
            # modules that imported the name before the wrap (from x import f) hold the original
            for module in list(sys.modules.values()):
                if (
                    module is not None
                    and getattr(module, attr, None) is obj
                    and getattr(module, "__name__", "").startswith("sandbox.")
                    and not getattr(module, "__name__", "").startswith("sandbox.grading")
                ):
                    setattr(module, attr, wrapped)
    return wire


def forbidden_uses(source: str, function: str, dotted_names: Iterable[str]) -> list[str]:
    """Why the submission's `function` uses the library's solution of its exercise (or [])."""
    try:
        tree = ast.parse(source)
    except SyntaxError:
        return []
    targets = {d.split(".")[-1]: d for d in dotted_names}
    if not targets:
        return []
    # local names bound by imports: alias -> the imported name
    imported: dict[str, str] = {}
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom):
            for a in node.names:
                imported[a.asname or a.name] = a.name
    found: list[str] = []

    def note(name: str, how: str):
        line = f"{targets[name]} ({how})"
        if line not in found:
            found.append(line)

    for node in tree.body:  # the exercise's name bound to the library's object at top level
        if isinstance(node, ast.ImportFrom):
            for a in node.names:
                if (a.asname or a.name) == function and a.name in targets:
                    note(a.name, f"imported as {function}")
        elif isinstance(node, ast.Assign) and any(isinstance(t, ast.Name) and t.id == function for t in node.targets):
            for sub in ast.walk(node.value):
                name = (
                    sub.attr
                    if isinstance(sub, ast.Attribute)
                    else imported.get(sub.id)
                    if isinstance(sub, ast.Name)
                    else None
                )
                if name in targets:
                    note(name, f"assigned to {function}")
    defs = [n for n in tree.body if isinstance(n, (ast.FunctionDef, ast.AsyncFunctionDef)) and n.name == function]
    for fdef in defs:
        for sub in ast.walk(fdef):
            if isinstance(sub, ast.Attribute) and sub.attr in targets:
                note(sub.attr, f"used in {function}")
            elif isinstance(sub, ast.Name) and imported.get(sub.id) in targets and sub.id != function:
                note(imported[sub.id], f"used in {function} as {sub.id}")
            elif isinstance(sub, ast.ImportFrom):
                for a in sub.names:
                    if a.name in targets:
                        note(a.name, f"imported in {function}")
            elif isinstance(sub, ast.Constant) and isinstance(sub.value, str) and sub.value in targets:
                note(sub.value, f"named in a string in {function}")
    return found


__all__ = [
    "install_audit_hook",
    "install_tripwire",
    "forbidden_uses",
    "readable_roots",
    "Tripwire",
    "Integrity",
    "Seal",
    "Refused",
    "REFUSED_EVENTS",
    "INTROSPECTION_EVENTS",
]
