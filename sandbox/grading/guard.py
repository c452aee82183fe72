"""What the student's code may not do: the audit hook, the library tripwire, the import check.

- `install_audit_hook(workdir, readonly_dirs)`: in the child, before the student's file is
  loaded. Refuses (PermissionError) starting processes (os.system, subprocess, exec, spawn,
  fork), sockets, ctypes loading/symbol lookup/raw memory, signals to other processes, opening
  a file for writing (and removing, renaming, linking, chmod...) outside `workdir`, and reading
  the solution files (`readonly_dirs`: the lessons folder, the graders). An audit hook cannot
  be removed, but C code (a C extension, ctypes loaded before the hook) does not go through it:
  see docs/instructors.md for what is and is not enforced.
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
        "webbrowser.open",
        "urllib.Request",
    }
)
#: Modules whose (re)loading is refused: a fresh _posixsubprocess would bring back fork_exec.
REFUSED_IMPORTS = frozenset({"_posixsubprocess"})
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
_WRITE_FLAGS = os.O_WRONLY | os.O_RDWR | os.O_CREAT | os.O_TRUNC | os.O_APPEND


def _inside(path, root: str) -> bool:
    try:
        full = os.path.realpath(os.fsdecode(path))
    except (TypeError, ValueError):
        return False
    return full == root or full.startswith(root + os.sep)


def install_audit_hook(workdir: str | Path, unreadable: Iterable[str | Path] = ()) -> None:
    """Refuse, from now on in this process, what the module docstring lists."""
    root = os.path.realpath(workdir)
    hidden = tuple(os.path.realpath(p) for p in unreadable)

    def hook(event: str, args: tuple) -> None:
        if event == "import" and args and args[0] in REFUSED_IMPORTS:
            raise PermissionError(f"not allowed while grading: importing {args[0]} (starting processes)")
        if event in REFUSED_EVENTS:
            raise PermissionError(f"not allowed while grading: {event} (the grader runs your functions only)")
        if event == "open":
            path, mode, flags = (*tuple(args), None, None, None)[:3]
            if isinstance(path, int):  # an existing descriptor (os.fdopen): only reading
                if isinstance(mode, str) and any(c in mode for c in "wax+"):
                    raise PermissionError("not allowed while grading: writing to a file descriptor")
                return
            writing = (isinstance(mode, str) and any(c in mode for c in "wax+")) or (
                isinstance(flags, int) and flags & _WRITE_FLAGS
            )
            if writing and not _inside(path, root):
                raise PermissionError(
                    f"not allowed while grading: writing {os.fsdecode(path)!r} outside the submission's folder"
                )
            if hidden and any(_inside(path, h) for h in hidden):
                raise PermissionError(f"not allowed while grading: reading {os.fsdecode(path)!r} (solutions)")
            return
        positions = PATH_EVENTS.get(event)
        if positions:
            for i in positions:
                if (
                    i < len(args)
                    and args[i] is not None
                    and not isinstance(args[i], int)
                    and not _inside(args[i], root)
                ):
                    raise PermissionError(
                        f"not allowed while grading: {event} on {os.fsdecode(args[i])!r} outside "
                        f"the submission's folder"
                    )

    # subprocess's C helper starts processes without an audit event: disarm it (modules hold the
    # module, not the function), and refuse loading a fresh copy of it (the "import" event)
    try:
        import _posixsubprocess as helper
    except ImportError:  # not POSIX
        helper = None  # type: ignore[assignment]
    if helper is not None:

        def refused(*a, **k):
            raise PermissionError("not allowed while grading: starting a process")

        helper.fork_exec = refused
    sys.addaudithook(hook)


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

        wrapped.__wrapped__ = fn  # type: ignore[attr-defined]
        return wrapped

    def _wrap(self, name: str, target):
        wire = self

        def tripped(*args, **kwargs):
            if wire.depth > 0 and name not in wire.hits:
                wire.hits.append(name)
            return target(*args, **kwargs)

        return tripped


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


__all__ = ["install_audit_hook", "install_tripwire", "forbidden_uses", "Tripwire", "REFUSED_EVENTS"]
