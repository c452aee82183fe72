"""Sweeps: many independent cases (flights) run serially, on a local Dask cluster or on an existing
Dask scheduler, with the same results whichever runs them.

A sweep is a list of :class:`Case` (data: a label, a module-level function and its arguments, so
that it pickles to another process or machine) handed to a :class:`Runner`. Every runner returns
one :class:`CaseResult` per case, in the order of the cases, whatever order they finished in:

- :class:`SerialRunner` calls the functions one after another in this process (no Dask at all);
- :class:`DaskRunner` submits them to a Dask cluster: a :class:`distributed.LocalCluster` of
  `n_workers` processes with one thread each, started and closed by the runner, or an existing
  scheduler given by address (``tcp://host:8786``), which the runner connects to and leaves
  running.

:func:`make_runner` picks one from the command line's ``--jobs N`` and ``--scheduler ADDR``.

A case whose function raises (or whose worker dies) is a :class:`CaseResult` with `error` set and
`value` None: the other cases go on, and the caller reports it as that case's FAILED row. The
flights of this package are deterministic (fixed seeds, one thread per worker), so a case's value
does not depend on the runner; wall-clock measures inside a value (solve times) do.

:class:`CaseProgress` draws the progress over cases: a bar redrawn in place with ``\\r`` on a
terminal, plain lines elsewhere (one per case, or one per tenth of the sweep for long sweeps).

Dask (``pip install 'recon-sandbox[sweep]'``) is imported only by :class:`DaskRunner`.
"""

from __future__ import annotations

import contextlib
import dataclasses
import math
import os
import re
import socket
import sys
import threading
import time
import tomllib
import uuid
import warnings
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any, Protocol

#: What the progress callback receives: (cases done, cases in all, the result just finished).
ProgressFn = Callable[[int, int, "CaseResult"], None]


@dataclass(frozen=True)
class Case:
    """One independent unit of a sweep.

    Attributes
    ----------
    label : str
        A name unique within the sweep, shown by the progress and in the results.
    fn : callable
        A module-level function (it is pickled by reference to reach a worker process).
    args : tuple
        Positional arguments of `fn` (picklable).
    kwargs : dict
        Keyword arguments of `fn` (picklable).
    kind : str
        Cases of one kind take a wall time about proportional to their `size` (e.g. the
        controller's name: an NMPC flight costs several baseline flights). The Dask runner learns
        each kind's time per unit of size from its finished cases and starts the longest
        predicted case first, so that the sweep does not end on one long case while the other
        workers idle; it never changes what a case computes.
    size : float
        The case's size in its kind's unit (e.g. the simulated seconds), > 0.
    """

    label: str
    fn: Callable[..., Any]
    args: tuple = ()
    kwargs: dict[str, Any] = field(default_factory=dict)
    kind: str = ""
    size: float = 1.0

    def __post_init__(self) -> None:
        if not (isinstance(self.size, (int, float)) and math.isfinite(self.size) and self.size > 0):
            raise ValueError(f"case '{self.label}': size must be a finite number > 0, got {self.size!r}")


@dataclass
class CaseResult:
    """What running a :class:`Case` gave.

    Attributes
    ----------
    label : str
        The case's label.
    value : object or None
        What the case's function returned (None when it raised).
    error : str or None
        ``"ExceptionType: message"`` when the function raised or its worker died, else None.
    wall_s : float
        Wall-clock time of the function call, s (measured where it ran).
    warnings : list of (category, message)
        The warnings the call raised, each once, in order (a Dask worker's would otherwise stay in
        the worker's log); the runner warns them again in the calling process (`rewarn`).
    cpu_s : float
        CPU time of the thread that ran the call, s (what the case costs on an idle core: unlike
        `wall_s` it does not grow when other processes share the core).
    worker : str
        Where it ran: ``host:pid``.
    started_s : float
        When the call started, s since the epoch (`time.time()` where it ran).
    """

    label: str
    value: Any = None
    error: str | None = None
    wall_s: float = 0.0
    warnings: list[tuple[type[Warning], str]] = field(default_factory=list)
    cpu_s: float = 0.0
    worker: str = ""
    started_s: float = 0.0

    @property
    def ok(self) -> bool:
        """True when the case's function returned."""
        return self.error is None


def run_case(case: Case) -> CaseResult:
    """Call one case's function and catch what it raises (runs inside a worker, or in this process).

    Parameters
    ----------
    case : Case
        The case.

    Returns
    -------
    CaseResult
        Its value, or its error as ``"Type: message"``; the wall time either way.
    """
    started, t0, c0 = time.time(), time.perf_counter(), time.thread_time()
    with warnings.catch_warnings(record=True) as caught, one_blas_thread():
        warnings.simplefilter("always")
        try:
            value = case.fn(*case.args, **case.kwargs)
            error = None
        except Exception as exc:  # noqa: BLE001 - a failing case is that case's row, never the end of the sweep
            value, error = None, f"{type(exc).__name__}: {exc}"
    wall, cpu = time.perf_counter() - t0, time.thread_time() - c0
    seen: list[tuple[type[Warning], str]] = []
    for w in caught:
        item = (w.category, str(w.message))
        if item not in seen:
            seen.append(item)
    return CaseResult(case.label, value, error, wall, seen, cpu, f"{socket.gethostname()}:{os.getpid()}", started)


def one_blas_thread() -> contextlib.AbstractContextManager:
    """A context in which OpenBLAS, MKL and OpenMP run one thread (threadpoolctl), in the calling
    process too.

    A flight is single-threaded: its BLAS calls are small, and a BLAS pool of one thread per core
    only spins beside it (measured in docs/sweeps.md: about 0.04 s of CPU per baseline flight of
    60 s on another core). In a Dask worker the nanny already sets OMP, MKL and OpenBLAS to one
    thread; this makes the serial run the same, so that a flight computes the same whatever runs
    it and a serial run does not occupy a second core. Without threadpoolctl installed it does
    nothing.
    """
    try:
        from threadpoolctl import threadpool_limits  # type: ignore[import-untyped]
    except ImportError:
        return contextlib.nullcontext()
    return threadpool_limits(limits=1)


def rewarn(result: CaseResult) -> None:
    """Warn, in this process, what the case's call warned where it ran (the CLI prints each text
    once per command, sandbox/cli/common.py `show_warning`)."""
    for category, message in result.warnings:
        warnings.warn(message, category, stacklevel=2)


class RunnerError(RuntimeError):
    """A runner could not run the cases (a local cluster that did not start); its message says why."""


class Runner(Protocol):
    """What runs a sweep: `map` the cases to results, in the cases' order."""

    #: A short description for logs and reports, e.g. "serial" or "dask LocalCluster, 2 workers".
    description: str

    def map(self, cases: Sequence[Case], progress: ProgressFn | None = None) -> list[CaseResult]:
        """Run every case; `progress(done, total, result)` after each one finishes."""
        ...

    def close(self) -> None:
        """Release what the runner holds (a local cluster is shut down; a remote one is left)."""
        ...

    def __enter__(self) -> Runner: ...

    def __exit__(self, *exc) -> None: ...


def _check_labels(cases: Sequence[Case]) -> None:
    seen: set[str] = set()
    for case in cases:
        if case.label in seen:
            raise ValueError(f"two cases of the sweep are labelled '{case.label}'; labels must be unique")
        seen.add(case.label)


@dataclass
class MapTiming:
    """Where the time of one `Runner.map` went (printed by `recon compare` and `recon sweep`).

    Attributes
    ----------
    runner : str
        The runner's description.
    slots : int
        Cases that can run at once (worker threads; 1 for the serial runner).
    startup_s : float
        Wall time of the runner's start (the local cluster up and every worker's imports) that the
        caller waited for, s: all of it, or for a cluster started in the background what was left
        when the first `map` was called; 0 for the serial runner, an existing scheduler and later
        maps.
    wall_s : float
        Wall time of the `map` call, s.
    cases : int
        Cases run.
    case_wall_s : float
        Sum of the cases' wall times, s.
    case_cpu_s : float
        Sum of the cases' CPU times (the thread that ran each), s: what the cases cost on idle
        cores.
    first_start_s : float
        From the call to the first case's start, s (sending it, a cold worker).
    tail_s : float
        From the first worker's last case's end to the last case's end, s: the time the sweep
        ran on fewer workers than it has because no case was left.
    """

    runner: str
    slots: int
    startup_s: float
    wall_s: float
    cases: int
    case_wall_s: float
    case_cpu_s: float
    first_start_s: float
    tail_s: float

    @property
    def overhead_s(self) -> float:
        """The map's wall time not explained by its cases spread over the slots: wall - case wall / slots, s."""
        return self.wall_s - self.case_wall_s / max(self.slots, 1)

    @property
    def idle_cores_s(self) -> float:
        """The map's wall time predicted on `slots` idle cores, s: the start-up, the first start, and
        the cases' CPU with the tail's idle workers, (case CPU + (slots - 1) tail) / slots."""
        n = max(self.slots, 1)
        return self.startup_s + self.first_start_s + (self.case_cpu_s + (n - 1) * self.tail_s) / n

    def line(self) -> str:
        """One line: the cases' wall and CPU, the start-up, the tail and the idle-core prediction."""
        cores = f"{self.slots} idle core" + ("s" if self.slots > 1 else "")
        return (
            f"runner: {self.runner}: {self.cases} cases in {self.wall_s:.1f} s (+ {self.startup_s:.1f} s start-up); "
            f"cases' wall {self.case_wall_s:.1f} s, CPU {self.case_cpu_s:.1f} s; "
            f"first start {self.first_start_s:.2f} s, tail {self.tail_s:.2f} s; "
            f"on {cores}: about {self.idle_cores_s:.1f} s"
        )

    def as_dict(self) -> dict[str, Any]:
        """The fields and the two derived figures (for the JSON outputs)."""
        return {**dataclasses.asdict(self), "overhead_s": self.overhead_s, "idle_cores_s": self.idle_cores_s}


def map_timing(
    runner: str, slots: int, startup_s: float, t0_epoch: float, wall_s: float, results: Sequence[CaseResult]
) -> MapTiming:
    """The :class:`MapTiming` of results that a map started at `t0_epoch` (time.time()) returned
    after `wall_s` (the workers' clocks are taken to agree with this one's: one machine, or NTP)."""
    ran = [r for r in results if r.started_s > 0]
    ends: dict[str, float] = {}
    for r in ran:
        ends[r.worker] = max(ends.get(r.worker, 0.0), r.started_s + r.wall_s)
    first = min((r.started_s for r in ran), default=t0_epoch) - t0_epoch
    tail = max(ends.values()) - min(ends.values()) if len(ends) == slots > 1 else 0.0
    return MapTiming(
        runner,
        slots,
        startup_s,
        wall_s,
        len(results),
        sum(r.wall_s for r in results),
        sum(r.cpu_s for r in results),
        max(first, 0.0),
        tail,
    )


class SerialRunner:
    """Run the cases one after another in this process (``--jobs 1``, no Dask)."""

    description = "serial"

    def __init__(self) -> None:
        #: The :class:`MapTiming` of the last `map` (None before the first).
        self.last_timing: MapTiming | None = None

    def map(self, cases: Sequence[Case], progress: ProgressFn | None = None) -> list[CaseResult]:
        """Run every case in order; see :class:`Runner`."""
        _check_labels(cases)
        t0, t0_epoch = time.perf_counter(), time.time()
        results = []
        for case in cases:
            results.append(run_case(case))
            rewarn(results[-1])
            if progress is not None:
                progress(len(results), len(cases), results[-1])
        self.last_timing = map_timing(self.description, 1, 0.0, t0_epoch, time.perf_counter() - t0, results)
        return results

    def close(self) -> None:
        """Nothing to release."""

    def __enter__(self) -> SerialRunner:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


class CostModel:
    """Predicts how long a case will take from the finished cases of its kind (:class:`Case`
    `kind`, `size`): the kind's mean wall time per unit of size times the case's size.

    `order_key` ranks the cases still to start, the first to start first: one case of every
    kind not started yet (to learn its time, in the cases' order), then the longest predicted. A
    kind whose first cases are still running is predicted from the longest-running of them: at
    least its time so far per unit of size (a lower bound, so that a long kind is recognised
    before its first case ends).
    """

    def __init__(self) -> None:
        self._sum: dict[str, float] = {}
        self._n: dict[str, int] = {}
        self._running: dict[str, dict[int, tuple[float, float]]] = {}  # kind -> {key: (sent at, size)}

    def started(self, key: int, case: Case, now: float | None = None) -> None:
        """Note that case `key` (unique among the running ones) was sent at `now` (perf_counter, s)."""
        t = time.perf_counter() if now is None else now
        self._running.setdefault(case.kind, {})[key] = (t, case.size)

    def finished(self, key: int, case: Case, result: CaseResult) -> None:
        """Learn from a finished case (a raising one tells nothing about its kind)."""
        self._running.get(case.kind, {}).pop(key, None)
        if result.ok and result.wall_s > 0:
            self._sum[case.kind] = self._sum.get(case.kind, 0.0) + result.wall_s / case.size
            self._n[case.kind] = self._n.get(case.kind, 0) + 1

    def rate(self, kind: str) -> float | None:
        """Wall time per unit of size of the kind, s (None before one of its cases finished)."""
        n = self._n.get(kind)
        return self._sum[kind] / n if n else None

    def predict(self, case: Case, now: float | None = None) -> float:
        """The case's predicted wall time, s (inf for a kind never started)."""
        rate = self.rate(case.kind)
        if rate is None:
            running = self._running.get(case.kind)
            if case.kind not in self._running:
                return math.inf
            t = time.perf_counter() if now is None else now
            rate = max(((t - sent) / size for sent, size in (running or {}).values()), default=0.0)
        return rate * case.size

    def order_key(self, index: int, case: Case, now: float | None = None) -> tuple[float, int]:
        """Sort key of a case to start (smaller first): the longest predicted, then the cases' order."""
        return (-self.predict(case, now), index)


#: Dask settings of the local cluster for CPU-bound cases of one thread each, whose cores the
#: cluster's own housekeeping would otherwise share (the measured costs are in docs/sweeps.md,
#: "Where the parallel run lost"): the worker's statistical profiler walks the running thread's
#: stack (CPU and the GIL taken from the flight, for a dashboard nobody reads here), and every
#: server's event-loop watchdog, system monitor and memory monitor tick at intervals set longer
#: here. worker-saturation 1.0: a worker
#: is sent a case when its thread is free, the others wait at the scheduler in the order `map`
#: chose. The nanny's environment of a new worker keeps OMP, MKL and OpenBLAS at one thread but
#: drops Dask's MALLOC_TRIM_THRESHOLD_=65536: setting it turns off glibc's adaptive mmap threshold,
#: so that every array above 128 KiB is mapped and unmapped anew (page faults in every flight).
LOCAL_CLUSTER_CONFIG: dict[str, Any] = {
    "distributed.nanny.pre-spawn-environ": {"OMP_NUM_THREADS": 1, "MKL_NUM_THREADS": 1, "OPENBLAS_NUM_THREADS": 1},
    "distributed.worker.profile.enabled": False,
    "distributed.admin.tick.interval": "1s",
    "distributed.admin.system-monitor.interval": "2s",
    "distributed.worker.memory.monitor-interval": "1s",
    "distributed.scheduler.worker-saturation": 1.0,
}


def warm_worker(modules: Sequence[str]) -> float:
    """Import `modules` in this (worker) process, PyBullet first without its banner; the wall time, s.

    Run on every worker when a :class:`DaskRunner` starts, so that the first case of each worker
    does not pay the imports (a module that cannot be imported is left to the case, whose error
    then says why).
    """
    import importlib

    t0 = time.perf_counter()
    with contextlib.suppress(ImportError):
        from sandbox.cli.common import import_pybullet_quietly

        import_pybullet_quietly()
    for name in modules:
        with contextlib.suppress(ImportError):
            importlib.import_module(name)
    return time.perf_counter() - t0


#: What a worker imports when the runner starts (`warm_worker`): the modules a flight of
#: sandbox.compare.fly_case loads (the controllers', CasADi's and the planner's SciPy parts among
#: them), so that a worker's first case does not pay for them.
WARM_MODULES = (
    "sandbox.compare",
    "sandbox.loop",
    "sandbox.verdict",
    "sandbox.cli.plugins",
    "sandbox.planning",
    "sandbox.control.registry",
    "sandbox.control.baselines",
    "sandbox.control.nmpc",
    "sandbox.control.hpipm_solver",
)


class DaskRunner:
    """Run the cases on Dask: a local cluster of processes, or an existing scheduler.

    Parameters
    ----------
    n_workers : int, optional
        Worker processes of the local cluster (one thread each); default: the machine's cores.
        Ignored with `scheduler`.
    scheduler : str, optional
        Address of a running Dask scheduler (``tcp://host:8786``); its workers must have this
        package installed. The runner connects to it and leaves it running when closed.
    timeout_s : float
        How long to wait for the scheduler (or the local cluster) to answer, s.
    warm : sequence of str
        Modules every worker of the local cluster imports when it starts (`warm_worker`); () for
        none.
    background : bool
        Start the local cluster in a thread and return at once, so that the workers start while
        the caller prepares its cases; `map`, `client` and `close` wait for it, and a cluster that
        did not start raises :class:`RunnerError` there.

    Raises
    ------
    RuntimeError
        When Dask is not installed (install the ``sweep`` extra) or the scheduler cannot be
        reached.

    Notes
    -----
    `map` keeps one case more than the cluster has threads in Dask's hands and sends the next
    when one finishes, chosen by a :class:`CostModel` (the longest predicted first), so the
    sweep's last minutes are short cases on every worker, not one long case on one.
    """

    def __init__(
        self,
        n_workers: int | None = None,
        scheduler: str | None = None,
        timeout_s: float = 30.0,
        warm: Sequence[str] = WARM_MODULES,
        background: bool = False,
    ):
        import importlib.util

        # found here, so that a missing Dask is said at once; imported where the cluster starts (in
        # the background thread, beside the command's own set-up)
        if any(importlib.util.find_spec(m) is None for m in ("dask", "distributed")):
            raise RuntimeError(
                "parallel sweeps need Dask: pip install 'recon-sandbox[sweep]' (or dask[distributed]); "
                "--jobs 1 runs serially without it"
            )
        if n_workers is not None and not (isinstance(n_workers, int) and n_workers >= 1):
            raise ValueError(f"n_workers must be a positive integer, got {n_workers!r}")
        self._cluster: Any = None
        self._background = background
        self._client: Any = None
        self._error: BaseException | None = None
        self._starter: threading.Thread | None = None
        #: The :class:`MapTiming` of the last `map` (None before the first).
        self.last_timing: MapTiming | None = None
        #: Wall time of the start (the cluster up, the workers' imports), s; 0 on an existing scheduler.
        self.startup_s = 0.0
        self._maps = 0
        if scheduler is not None:
            from distributed import Client

            try:
                self._client = Client(scheduler, timeout=timeout_s)
            except (OSError, TimeoutError) as exc:
                raise RuntimeError(f"cannot reach the Dask scheduler at '{scheduler}': {exc}") from exc
            workers = len(self._client.scheduler_info().get("workers", {}))
            # its workers are not warmed: they outlive the command, and need not import this package
            # to be reached (a case that cannot be unpickled there is that case's error)
            self.description = f"dask scheduler {scheduler}, {workers} workers"
            return
        n = n_workers or os.cpu_count() or 1
        self.description = f"dask LocalCluster, {n} worker processes"
        if background:
            # the workers start (spawn, import Dask and the package) while this process prepares the
            # cases; `map`, `client` and `close` wait for them
            self._starter = threading.Thread(target=self._start_local, args=(n, timeout_s, tuple(warm)), daemon=True)
            self._starter.start()
        else:
            self._start_local(n, timeout_s, tuple(warm))
            self._raise_start_error()

    def _start_local(self, n: int, timeout_s: float, warm: tuple[str, ...]) -> None:
        import dask
        from distributed import Client, LocalCluster

        t0 = time.perf_counter()
        try:
            # processes, one thread each: PyBullet's client and the solvers' compiled code keep state
            # per process, and one thread per flight is what a serial run uses (no oversubscription);
            # the nanny passes the configuration to the workers it spawns
            with dask.config.set(LOCAL_CLUSTER_CONFIG):
                self._cluster = LocalCluster(
                    n_workers=n,
                    threads_per_worker=1,
                    processes=True,
                    host="127.0.0.1",  # one machine: the scheduler and workers listen on loopback only
                    dashboard_address=":0",  # a free port (the scheduler's HTTP server always runs)
                    silence_logs=40,  # logging.ERROR: the cluster's chatter stays out of the command's output
                )
                self._client = Client(self._cluster, timeout=timeout_s)
            if warm:
                self._client.run(warm_worker, warm)
        except Exception as exc:  # noqa: BLE001 - said by the first call that needs the cluster
            self._error = exc
        self.startup_s = time.perf_counter() - t0

    def _raise_start_error(self) -> None:
        if self._starter is not None:
            self._starter.join()
            self._starter = None
        if self._error is not None:
            raise RunnerError(
                f"the local Dask cluster did not start: {type(self._error).__name__}: {self._error}"
            ) from self._error

    @property
    def client(self) -> Any:
        """The Dask client (waits for a local cluster started in the background)."""
        self._raise_start_error()
        return self._client

    def slots(self) -> int:
        """Threads of the cluster's workers now (at least 1)."""
        return max(sum(self.client.nthreads().values()), 1)

    def map(self, cases: Sequence[Case], progress: ProgressFn | None = None) -> list[CaseResult]:
        """Run every case, the longest predicted first; the results in the cases' order (see
        :class:`Runner` and the class's notes).

        A case whose worker died (Dask retries it elsewhere first) gets the error Dask gives.
        """
        from distributed import as_completed

        _check_labels(cases)
        w0 = time.perf_counter()
        self._raise_start_error()  # a cluster started in the background: wait for it here
        waited = time.perf_counter() - w0
        t0, t0_epoch = time.perf_counter(), time.time()
        # pure=False: two equal cases are still two flights (Dask would otherwise share the key)
        batch = uuid.uuid4().hex[:12]
        model = CostModel()
        pending = list(range(len(cases)))
        results: list[CaseResult | None] = [None] * len(cases)
        slots = self.slots()
        running = as_completed()
        index: dict[Any, int] = {}  # future key -> case index

        def send() -> None:
            nonlocal slots
            if self._cluster is None:  # an existing scheduler's workers may come and go
                slots = self.slots()
            # one case more than there are threads: a worker that finishes finds its next case at
            # the scheduler, not after a round trip through this process
            while pending and running.count() < slots + 1:
                now = time.perf_counter()
                pending.sort(key=lambda i: model.order_key(i, cases[i], now))
                i = pending.pop(0)
                model.started(i, cases[i], now)
                future = self.client.submit(run_case, cases[i], pure=False, key=f"recon-{batch}-{i}")
                index[future.key] = i
                running.add(future)

        send()
        done = 0
        for future in running:
            i = index.pop(future.key)
            try:
                result = future.result()
            except Exception as exc:  # noqa: BLE001 - the worker died or the result could not travel: its row
                result = CaseResult(cases[i].label, None, f"{type(exc).__name__}: {exc}", 0.0)
            model.finished(i, cases[i], result)
            future.release()
            send()
            rewarn(result)
            results[i] = result
            done += 1
            if progress is not None:
                progress(done, len(cases), result)
        out = [r for r in results if r is not None]
        # the first map pays the start: all of it, or what was left of it when the cases were ready
        startup = 0.0 if self._maps else waited if self._background else self.startup_s
        self._maps += 1
        self.last_timing = map_timing(self.description, slots, startup, t0_epoch, time.perf_counter() - t0, out)
        return out

    def close(self) -> None:
        """Close the client; shut the local cluster down (a remote scheduler is left running)."""
        if self._starter is not None:
            self._starter.join()
            self._starter = None
        if self._client is not None:
            self._client.close()
        if self._cluster is not None:
            self._cluster.close()
            self._cluster = None

    def __enter__(self) -> DaskRunner:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def make_runner(jobs: int = 1, scheduler: str | None = None, background: bool = False) -> SerialRunner | DaskRunner:
    """The runner the command line asks for.

    Parameters
    ----------
    jobs : int
        1 (default): serial, no Dask; N > 1: a local Dask cluster of N worker processes.
    scheduler : str, optional
        An existing Dask scheduler's address (``tcp://host:port``); then `jobs` must be 1 (its
        workers fly the runs).
    background : bool
        Start a local cluster in the background (:class:`DaskRunner`).

    Returns
    -------
    SerialRunner or DaskRunner
        Use it as a context manager, or call `close()`.

    Raises
    ------
    ValueError
        For `jobs` < 1, `jobs` > 1 with a scheduler, or a scheduler address without a scheme
        (``tcp://``, ``tls://``, ...).
    """
    if not (isinstance(jobs, int) and jobs >= 1):
        raise ValueError(f"--jobs must be a positive whole number, got {jobs!r}")
    if scheduler is not None and jobs != 1:
        raise ValueError(
            f"--jobs {jobs} and --scheduler {scheduler} exclude each other: --jobs starts a local cluster, "
            "--scheduler uses the workers of an existing one; give one of them"
        )
    if scheduler is not None:
        if "://" not in scheduler or not scheduler.split("://", 1)[1]:
            raise ValueError(f"--scheduler needs an address like tcp://host:8786, got '{scheduler}'")
        return DaskRunner(scheduler=scheduler)
    return SerialRunner() if jobs == 1 else DaskRunner(n_workers=jobs, background=background)


class CaseProgress:
    """Progress over the cases of a sweep, on a stream (stderr by default).

    On a terminal: one bar redrawn in place with ``\\r`` (done/total, the last case, its result,
    the wall time). Elsewhere (a file, a pipe, a CI log): plain lines, no ``\\r``: one per case
    when the sweep has at most `per_case_max` cases, else one per tenth of the sweep.

    Parameters
    ----------
    stream : text stream, optional
        Where to write (default sys.stderr).
    describe : callable, optional
        ``describe(result) -> str``: the text for a finished case (default: "ok" or its error).
    live : bool, optional
        Force the in-place bar (True) or the plain lines (False); default: whether the stream is a
        terminal (and TERM is not "dumb").
    per_case_max : int
        Up to this many cases, one plain line per case.
    width : int
        Characters of the bar.
    """

    def __init__(
        self,
        stream=None,
        describe: Callable[[CaseResult], str] | None = None,
        live: bool | None = None,
        per_case_max: int = 50,
        width: int = 24,
    ):
        self.stream = sys.stderr if stream is None else stream
        self.describe = describe or (lambda r: "ok" if r.ok else f"FAILED ({r.error})")
        if live is None:
            isatty = getattr(self.stream, "isatty", None)
            live = bool(isatty and isatty()) and os.environ.get("TERM", "") != "dumb"
        self.live = live
        self.per_case_max, self.width = per_case_max, width
        self.t0 = time.perf_counter()
        self._next_tenth = 1

    def __call__(self, done: int, total: int, result: CaseResult) -> None:
        """A :class:`ProgressFn`: show the case just finished."""
        self.show(done, total, result.label, self.describe(result), result.wall_s)

    def show(self, done: int, total: int, label: str, text: str, wall_s: float) -> None:
        """Show that case `label` finished with `text` in `wall_s` s, `done` of `total`."""
        wall = time.perf_counter() - self.t0
        what = f"{label} {text} ({wall_s:.1f} s)"
        if self.live:
            filled = int(self.width * done / max(total, 1))
            bar = "#" * filled + "-" * (self.width - filled)
            # \x1b[K clears what a longer previous line left on the right
            self.stream.write(f"\r[{bar}] {done}/{total}  wall {wall:6.1f} s  {what}\x1b[K")
            if done == total:
                self.stream.write("\n")
        elif total <= self.per_case_max:
            self.stream.write(f"[{done:>{len(str(total))}}/{total}] {what}  wall {wall:.1f} s\n")
        else:
            if done < total and done * 10 < self._next_tenth * total:
                return
            self._next_tenth = done * 10 // total + 1
            self.stream.write(f"{100 * done / total:3.0f}% [{done}/{total}] last: {what}  wall {wall:.1f} s\n")
        self.stream.flush()


# ================================================================================================
# Grid and random specifications (`recon sweep --grid KEY=v1,v2 --random KEY=lo:hi`)
# ================================================================================================
#: Keys that are not parameters: `layout` (own, or random layout k of the --seed, as in
#: `recon compare --random-layouts`) and `controller` (a registry name or module:Class).
SPECIAL_KEYS = ("layout", "controller")
#: A parameter key as `--set` takes it: section.field (letters, digits, _ and dots)
_KEY = re.compile(r"^[A-Za-z_][A-Za-z0-9_]*(\.[A-Za-z_][A-Za-z0-9_]*)+$")
#: The most cases a grid may make (a typo like 1:1e6 should not start a week of flights)
MAX_CASES = 100_000


@dataclass(frozen=True)
class Axis:
    """One key of a sweep with its values.

    Attributes
    ----------
    key : str
        A `--set` key (section.field), or "layout" / "controller".
    values : tuple
        The values of a grid axis, in the given order (read as TOML values, a bare word as a
        string); empty for a random axis.
    low, high : float or None
        The interval [low, high) of a random axis (uniform); None for a grid axis.
    """

    key: str
    values: tuple = ()
    low: float | None = None
    high: float | None = None

    @property
    def random(self) -> bool:
        """True for a random axis (KEY=lo:hi)."""
        return self.low is not None


def _check_key(key: str, flag: str, spec: str) -> str:
    key = key.strip()
    if not key:
        raise ValueError(f"{flag} needs KEY=..., the key is empty in '{spec}'")
    if key not in SPECIAL_KEYS and not _KEY.match(key):
        raise ValueError(
            f"{flag}: '{key}' is not a parameter key like heat.rate_factor (section.field, as --set takes) "
            f"nor one of: {', '.join(SPECIAL_KEYS)}"
        )
    return key


def _split_top(text: str, flag: str, spec: str) -> list[str]:
    """Split at the commas outside brackets ("[0, 5],[0, 6]" is two values)."""
    parts: list[str] = []
    cur: list[str] = []
    depth = 0
    for ch in text:
        if ch in "[{":
            depth += 1
        elif ch in "]}":
            depth -= 1
            if depth < 0:
                raise ValueError(f"{flag}: unbalanced brackets in '{spec}'")
        if ch == "," and depth == 0:
            parts.append("".join(cur))
            cur = []
        else:
            cur.append(ch)
    if depth != 0:
        raise ValueError(f"{flag}: unbalanced brackets in '{spec}'")
    parts.append("".join(cur))
    return parts


def _value(raw: str) -> Any:
    try:
        return tomllib.loads(f"v = {raw}")["v"]
    except tomllib.TOMLDecodeError:
        return raw  # a bare word (a controller's name, "own"): the scenario check says if it is wrong


def parse_grid(spec: str) -> Axis:
    """Read ``KEY=v1,v2,...`` (the values as TOML values; commas inside brackets are kept).

    Raises
    ------
    ValueError
        Saying what is wrong: no '=', a bad key, no value, an empty or repeated value, unbalanced
        brackets, a non-finite number, a layout that is not "own" or a whole number >= 0.
    """
    flag = "--grid"
    key, sep, rest = spec.partition("=")
    if not sep:
        raise ValueError(f"{flag} needs KEY=v1,v2,..., got '{spec}'")
    key = _check_key(key, flag, spec)
    if not rest.strip():
        raise ValueError(f"{flag} {key}: no values after '='; give KEY=v1,v2,...")
    values = []
    for raw in _split_top(rest, flag, spec):
        if not raw.strip():
            raise ValueError(f"{flag} {key}: an empty value in '{rest}' (two commas, or one at an end)")
        v = _value(raw.strip())
        if isinstance(v, float) and not math.isfinite(v):
            raise ValueError(f"{flag} {key}: values must be finite, got '{raw.strip()}'")
        if key == "layout" and not (v == "own" or (isinstance(v, int) and not isinstance(v, bool) and v >= 0)):
            raise ValueError(f"{flag} layout: a value is 'own' or a layout number >= 0, got '{raw.strip()}'")
        if v in values:
            raise ValueError(f"{flag} {key}: the value '{raw.strip()}' is given twice")
        values.append(v)
    return Axis(key, tuple(values))


def parse_random(spec: str) -> Axis:
    """Read ``KEY=lo:hi``: a value drawn uniformly in [lo, hi) for each sample.

    Raises
    ------
    ValueError
        Saying what is wrong: no '=' or ':', a bad key, lo or hi not a finite number, lo >= hi,
        or a key that takes no number range (layout, controller: use --grid).
    """
    flag = "--random"
    key, sep, rest = spec.partition("=")
    if not sep:
        raise ValueError(f"{flag} needs KEY=lo:hi, got '{spec}'")
    key = _check_key(key, flag, spec)
    if key in SPECIAL_KEYS:
        raise ValueError(f"{flag}: '{key}' takes no number range; give its values with --grid {key}=...")
    lo_text, colon, hi_text = rest.partition(":")
    if not colon or ":" in hi_text:
        raise ValueError(f"{flag} {key}: needs one range lo:hi, got '{rest}'")
    bounds = []
    for text in (lo_text, hi_text):
        try:
            v = float(text)
        except ValueError:
            raise ValueError(f"{flag} {key}: '{text.strip()}' is not a number (KEY=lo:hi)") from None
        if not math.isfinite(v):
            raise ValueError(f"{flag} {key}: the range must be finite, got '{text.strip()}'")
        bounds.append(v)
    if not bounds[0] < bounds[1]:
        raise ValueError(f"{flag} {key}: needs lo < hi, got {bounds[0]:g}:{bounds[1]:g}")
    return Axis(key, (), bounds[0], bounds[1])


def sweep_points(
    grid: Sequence[str] = (), ranges: Sequence[str] = (), samples: int | None = None, seed: int = 0
) -> tuple[list[Axis], list[dict[str, Any]]]:
    """The axes and the points (one dict {key: value} per case) of a grid or a random search.

    Parameters
    ----------
    grid : sequence of str
        ``KEY=v1,v2,...`` specs: every combination (the first key varies slowest).
    ranges : sequence of str
        ``KEY=lo:hi`` specs: `samples` points, each key uniform in its range, drawn with numpy's
        default_rng(seed); grid keys given too are crossed with every sample.
    samples : int, optional
        How many random points (required with `random`, refused without).
    seed : int
        Seed of the random points.

    Raises
    ------
    ValueError
        For a bad spec (see `parse_grid`, `parse_random`), a key given twice, no axis at all,
        `samples` missing, < 1 or given without --random, or more than MAX_CASES points.
    """
    import itertools

    import numpy as np

    axes = [parse_grid(g) for g in grid] + [parse_random(r) for r in ranges]
    if not axes:
        raise ValueError("name what to sweep: --grid KEY=v1,v2,... or --random KEY=lo:hi --samples N")
    keys = [a.key for a in axes]
    for k in keys:
        if keys.count(k) > 1:
            raise ValueError(f"the key '{k}' is swept twice; give it once")
    rand = [a for a in axes if a.random]
    if rand and samples is None:
        raise ValueError("--random needs --samples N (how many points to draw)")
    if not rand and samples is not None:
        raise ValueError("--samples is for --random KEY=lo:hi; a grid's points are its combinations")
    if samples is not None and not (isinstance(samples, int) and not isinstance(samples, bool) and samples >= 1):
        raise ValueError(f"--samples must be a whole number >= 1, got {samples!r}")
    n = math.prod(len(a.values) for a in axes if not a.random) * (samples or 1)
    if n > MAX_CASES:
        raise ValueError(f"the sweep makes {n} cases, more than {MAX_CASES}; use fewer values or samples")
    combos = [
        dict(zip([a.key for a in axes if not a.random], c, strict=True))
        for c in itertools.product(*[a.values for a in axes if not a.random])
    ]
    if not rand:
        return axes, combos
    rng = np.random.default_rng(seed)
    draws = rng.uniform(
        [float(a.low or 0.0) for a in rand], [float(a.high or 0.0) for a in rand], size=(samples or 1, len(rand))
    )
    points = [
        {**combo, **{a.key: round(float(v), 9) for a, v in zip(rand, row, strict=True)}}
        for row in draws
        for combo in combos
    ]
    return axes, points


# ================================================================================================
# A parameter sweep of flights (`recon sweep`)
# ================================================================================================
#: Metrics of a row besides sandbox.metrics.METRICS: "contacts" (contact steps) and "failed"
#: (1 for a FAILED row, 0 otherwise)
EXTRA_METRICS = {"contacts": "contact_steps", "failed": None}


@dataclass
class SweepRow:
    """One case of a sweep: its point, what it flew and what it measured.

    Attributes
    ----------
    point : dict
        The swept keys' values of this case.
    record : sandbox.compare.RunRecord
        The run (metrics, verdict, error, wall time); `record.status` is "ok", "failed", "error"
        or "no patrol".
    """

    point: dict[str, Any]
    record: Any

    @property
    def failed(self) -> bool:
        """True when the run raised or FAILED its verdict (never a ranked value)."""
        return self.record.status in ("failed", "error")

    def value(self, metric: str) -> float:
        """The row's `metric` (NaN when it is missing or the row is not ranked; "failed" is 0/1)."""
        if metric == "failed":
            return float(self.failed)
        if self.record.status != "ok":
            return float("nan")
        v = self.record.metrics.get(EXTRA_METRICS.get(metric) or metric)
        return float("nan") if v is None else float(v)

    def status_text(self) -> str:
        """ "ok", "FAILED (contact, ...)", "FAILED (error: ...)" or "no patrol"."""
        rec = self.record
        if rec.status == "error":
            return f"FAILED (error: {rec.error})"
        return "ok" if rec.status == "ok" else rec.label


@dataclass
class Sweep:
    """The cases of a sweep and their results.

    Attributes
    ----------
    axes : list of Axis
        What was swept.
    rows : list of SweepRow
        One per case, in the order of the points.
    settings : dict
        The scenario, controller, duration, seed, overrides and runner used.
    """

    axes: list[Axis]
    rows: list[SweepRow]
    settings: dict[str, Any]
    #: Where the runner's time went (:class:`MapTiming`; None for a runner without it)
    timing: MapTiming | None = None

    def markdown(self, metric: str = "J") -> str:
        """The table: one row per case (its keys, status, the metric, wall time)."""
        from sandbox.metrics import format_value

        keys = [a.key for a in self.axes]
        s = self.settings
        lines = [
            "# Sweep",
            "",
            (
                f"Scenario {s['scenario']}, controller {s['controller']}, {s['duration_s']:g} s per run, "
                f"seed {s['seed']}; runner: {s['runner']}. A FAILED row (its verdict, or the run raised) has no "
                f"{metric}."
            ),
            "",
            "| " + " | ".join(["#", *keys, "status", metric, "wall [s]"]) + " |",
            "|" + "|".join("---" for _ in range(len(keys) + 4)) + "|",
        ]
        for i, row in enumerate(self.rows):
            v = row.value(metric)
            cells = [
                str(i),
                *(str(row.point[k]) for k in keys),
                row.status_text(),
                format_value(v),
                f"{row.record.wall_s:.1f}",
            ]
            lines.append("| " + " | ".join(cells) + " |")
        failed = sum(r.failed for r in self.rows)
        lines += ["", f"{len(self.rows) - failed} of {len(self.rows)} cases passed, {failed} FAILED."]
        return "\n".join(lines) + "\n"

    def to_json(self) -> dict[str, Any]:
        """Settings, axes and every row (point, status, metrics, verdict, error, wall time)."""
        from sandbox.metrics import jsonable

        return jsonable(
            {
                "settings": self.settings,
                "axes": [dataclasses.asdict(a) for a in self.axes],
                "rows": [
                    {
                        "point": r.point,
                        "status": r.record.status,
                        "failed": r.failed,
                        "scenario": r.record.scenario,
                        "controller": r.record.controller,
                        "metrics": r.record.metrics,
                        "verdict": r.record.verdict,
                        "no_patrol": r.record.no_patrol,
                        "error": r.record.error,
                        "wall_s": r.record.wall_s,
                        "cpu_s": r.record.cpu_s,
                    }
                    for r in self.rows
                ],
                # wall-clock measures of the runner, like the rows' wall_s
                "timing": None if self.timing is None else self.timing.as_dict(),
            }
        )


def check_metric(metric: str) -> str:
    """`metric` if a sweep can show it (a sandbox.metrics key, "contacts" or "failed"); else
    ValueError listing the choices."""
    from sandbox.metrics import METRICS

    choices = [m.key for m in METRICS] + list(EXTRA_METRICS)
    if metric not in choices:
        raise ValueError(f"unknown metric '{metric}'; choose one of: {', '.join(choices)}")
    return metric


def sweep_scenarios(
    scenario: str,
    points: Sequence[dict[str, Any]],
    overrides: dict[str, Any] | None = None,
    seed: int = 0,
) -> list[Any]:
    """The scenario of every point, loaded here (a bad key or value is refused before any flight).

    Parameters
    ----------
    scenario : str
        A scenario name or TOML path.
    points : sequence of dict
        From `sweep_points`; the "controller" key is not applied here, "layout" picks the
        scenario's own POIs ("own") or random layout k of `seed` (sandbox.compare.random_layouts).
    overrides : dict, optional
        `--set` changes for every point (a point's keys win).
    seed : int
        Seed of the random layouts.

    Raises
    ------
    sandbox.scenario.ScenarioError
        Naming the file, the key and the fix (an unknown key, a value out of range).
    """
    from sandbox.compare import random_layouts
    from sandbox.scenario import load_scenario

    out = []
    for point in points:
        params = {k: v for k, v in point.items() if k not in SPECIAL_KEYS}
        sc = load_scenario(scenario, {**(overrides or {}), **params})
        layout = point.get("layout", "own")
        if layout != "own":
            sc = random_layouts(sc, int(layout) + 1, seed)[int(layout)]
        out.append(sc)
    return out


def run_sweep(
    scenario: str,
    grid: Sequence[str] = (),
    ranges: Sequence[str] = (),
    samples: int | None = None,
    seed: int = 0,
    controller: str | None = None,
    duration_s: float | None = None,
    overrides: dict[str, Any] | None = None,
    visit_radius_m: float = 1.0,
    runner: Runner | None = None,
    progress: Callable[[int, int, SweepRow], None] | None = None,
) -> Sweep:
    """Fly `scenario` at every point of a grid or random search; returns the :class:`Sweep`.

    Parameters
    ----------
    scenario : str
        Scenario name or TOML path.
    grid, ranges, samples, seed
        As in `sweep_points`; `seed` also seeds every run and the random layouts.
    controller : str, optional
        Default: the scenario's [controller] name (a "controller" grid key wins).
    duration_s : float, optional
        Simulated time per run, s (default: the scenario's duration_s).
    overrides : dict, optional
        `--set` changes for every case (applied before the point's).
    visit_radius_m : float
        Visit radius of the metrics, m.
    runner : Runner, optional
        Default: a :class:`SerialRunner`.
    progress : callable, optional
        ``progress(done, total, row)`` as each case finishes.

    Raises
    ------
    ValueError
        For a bad spec, key or value (before anything flies).
    """
    from sandbox.cli.plugins import spec_label
    from sandbox.compare import RunRecord, check_controllers, fly_case

    axes, points = sweep_points(grid, ranges, samples, seed)
    scenarios = sweep_scenarios(scenario, points, overrides, seed)
    names = [
        str(p.get("controller") or controller or sc.controller.get("name", "baseline"))
        for p, sc in zip(points, scenarios, strict=True)
    ]
    usable, unavailable = check_controllers(sorted(set(names)))
    if unavailable:
        raise ValueError("; ".join(unavailable.values()))
    durations = [sc.duration_s if duration_s is None else float(duration_s) for sc in scenarios]
    for d, sc in zip(durations, scenarios, strict=True):
        if not d >= sc.params.sim.control_period_s:
            raise ValueError(
                f"the duration must hold one control period ({sc.params.sim.control_period_s:g} s), got {d:g}"
            )
    cases = [
        Case(
            f"case {i:0{len(str(len(points)))}d}",
            fly_case,
            (sc, name, d, seed, visit_radius_m, False),
            kind=name,  # a controller's flights cost about the same per simulated second
            size=d,
        )
        for i, (sc, name, d) in enumerate(zip(scenarios, names, durations, strict=True))
    ]
    rows = [
        SweepRow(
            p,
            RunRecord(
                "sweep",
                sc.name,
                None if p.get("layout", "own") == "own" else int(p["layout"]),
                name,
                [list(q.xy_m) for q in sc.pois],
            ),
        )
        for p, sc, name in zip(points, scenarios, names, strict=True)
    ]
    order = {c.label: i for i, c in enumerate(cases)}

    def fill(result: CaseResult) -> SweepRow:
        row = rows[order[result.label]]
        row.record.wall_s, row.record.cpu_s = result.wall_s, result.cpu_s
        if result.error is not None:
            row.record.error = result.error
        else:
            rec = row.record
            rec.metrics, rec.plan, rec.verdict, rec.no_patrol = (
                result.value[k] for k in ("metrics", "plan", "verdict", "no_patrol")
            )
        return row

    def on_case(done: int, total: int, result: CaseResult) -> None:
        row = fill(result)
        if progress is not None:
            progress(done, total, row)

    active = SerialRunner() if runner is None else runner
    try:
        for result in active.map(cases, on_case):
            fill(result)
    finally:
        if runner is None:
            active.close()
    settings = {
        "scenario": scenario,
        "controller": controller or ",".join(sorted(set(names))),
        "controllers": [spec_label(n) for n in usable],
        "duration_s": durations[0] if len(set(durations)) == 1 else durations,
        "seed": seed,
        "samples": samples,
        "grid": list(grid),
        "random": list(ranges),
        "overrides": dict(overrides or {}),
        "visit_radius_m": visit_radius_m,
        "runner": active.description,
    }
    return Sweep(axes, rows, settings, getattr(active, "last_timing", None))


__all__ = [
    "Case",
    "CaseResult",
    "run_case",
    "Runner",
    "RunnerError",
    "MapTiming",
    "map_timing",
    "CostModel",
    "one_blas_thread",
    "SerialRunner",
    "DaskRunner",
    "make_runner",
    "CaseProgress",
    "Axis",
    "parse_grid",
    "parse_random",
    "sweep_points",
    "SweepRow",
    "Sweep",
    "check_metric",
    "sweep_scenarios",
    "run_sweep",
]
