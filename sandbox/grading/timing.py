"""Where a batch's wall time goes: per-phase timings of the grader, its servers and children.

    with timing.recording() as rec:
        grade_batch(subs, jobs=2)
    rec.phases()        # {phase: (count, wall seconds, CPU seconds)}
    rec.concurrency()   # seconds during which 0, 1, 2... children were alive

Off unless a `recording()` is active (then `span` and `note` cost a clock read); the benchmark
turns it on with `--profile`. Phases (wall seconds as the grader sees them; CPU seconds of the
process or thread that did the work):

- grader: "parse" (read and parse the file, find its regions), "import check" (the AST
  check for the library's own solutions), "server wait" (acquiring a
  grading server, its start-up included), "copy + fork" (the child's folder and the fork
  round trip), "collect" (fork to the child's last message; CPU: the child's, descendants
  included, as the server reaped it), "grader reads" (the same interval; CPU: the grader's
  thread reading the child's messages), "reap" (killing its group, the exit
  status), "cleanup" (its folder, the server back to the pool), "judge" (replaying an exercise
  against the references: its CPU is the worker thread's);
- server: "server start" (CPU: the server's own, imports included);
- child (times of its messages' arrival): "child setup" (fork to "ready": limits, user,
  guards), "child load" (the student's definitions), "child exercise" (each exercise, "begin"
  to "end").
"""

from __future__ import annotations

import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field


@dataclass(frozen=True)
class Event:
    """One timed phase: who (a submission's file, or ""), what, when (perf_counter seconds),
    how long, and the CPU seconds spent in it (None: not measured)."""

    who: str
    phase: str
    start_s: float
    wall_s: float
    cpu_s: float | None = None


@dataclass
class Recorder:
    events: list[Event] = field(default_factory=list)
    lock: threading.Lock = field(default_factory=threading.Lock)
    started_s: float = field(default_factory=time.perf_counter)

    def add(self, event: Event) -> None:
        with self.lock:
            self.events.append(event)

    def phases(self) -> dict[str, tuple[int, float, float | None]]:
        """Per phase, in first-seen order: count, total wall seconds, total CPU seconds."""
        out: dict[str, tuple[int, float, float | None]] = {}
        for e in self.events:
            n, wall, cpu = out.get(e.phase, (0, 0.0, None))
            if e.cpu_s is not None:
                cpu = (cpu or 0.0) + e.cpu_s
            out[e.phase] = (n + 1, wall + e.wall_s, cpu)
        return out

    def concurrency(self, phase: str = "collect", until_s: float | None = None) -> dict[int, float]:
        """Seconds (from the recording's start to `until_s`, default the last event's end)
        during which k intervals of `phase` overlapped, for each k."""
        edges = []
        for e in self.events:
            if e.phase == phase:
                edges += [(e.start_s, 1), (e.start_s + e.wall_s, -1)]
        end = until_s if until_s is not None else max((e.start_s + e.wall_s for e in self.events), default=0.0)
        edges.sort()
        out: dict[int, float] = {}
        level, t = 0, self.started_s
        for when, step in [*edges, (end, 0)]:
            when = min(max(when, self.started_s), end)
            out[level] = out.get(level, 0.0) + max(0.0, when - t)
            t, level = when, level + step
        return out


_ACTIVE: Recorder | None = None


@contextmanager
def recording() -> Iterator[Recorder]:
    """Record every phase of the grading done inside the block (one recording at a time)."""
    global _ACTIVE
    if _ACTIVE is not None:
        raise RuntimeError("a timing recording is already active; end it first")
    rec = _ACTIVE = Recorder()
    try:
        yield rec
    finally:
        _ACTIVE = None


def active() -> bool:
    return _ACTIVE is not None


def note(who: str, phase: str, start_s: float, end_s: float, cpu_s: float | None = None) -> None:
    """Record a phase timed by the caller (perf_counter seconds)."""
    rec = _ACTIVE
    if rec is not None:
        rec.add(Event(who, phase, start_s, end_s - start_s, cpu_s))


@contextmanager
def span(who: str, phase: str) -> Iterator[None]:
    """Time the block: wall seconds, and the CPU seconds of the calling thread."""
    rec = _ACTIVE
    if rec is None:
        yield
        return
    t0, c0 = time.perf_counter(), time.thread_time()
    try:
        yield
    finally:
        rec.add(Event(who, phase, t0, time.perf_counter() - t0, time.thread_time() - c0))


__all__ = ["Event", "Recorder", "recording", "active", "note", "span"]
