"""Parallel sweeps: many independent closed-loop runs on a process pool or any ``concurrent.futures.Executor``.

``sweep(configs)`` runs each ``Scenario`` (picklable: trajectory, run options and parameter overrides;
``RunConfig`` is its older name) in a worker and returns one ``SweepOutcome`` per config, in input order. A run
that fails (bad input, divergence) is reported with its config and error while the others finish. The default
executor is a ``ProcessPoolExecutor`` with one worker per core (at most the number of configs); pass
``executor=`` to use another, e.g. a Dask cluster's (``twin.sim.cluster.dask_executor``) or a Ray executor,
unchanged. ``workers=1`` runs serially in this process (the results are bit-identical to the parallel ones:
each run draws from its own seeded generator).

``keep_traces=False`` returns summaries only (``SweepOutcome.summary``: metrics, settings, events; no trace),
built in the worker, so a study of thousands of runs neither ships nor holds thousands of traces.

A worker that dies (a crashed process, a lost Dask worker) fails the runs it held without a result; those runs
are retried once, each in a process of its own (on the own pool) or on the given executor, and reported as
failed if they fail again; the study completes either way.

Each worker keeps one default twin, whose variants (``Twin.variant``) are compiled once per distinct
overrides, so a sweep over gains or trajectories compiles the model once per worker; the own pool's workers
fork from this process after it built its default twin, so they start with it (where processes fork).

The own pool's workers die with this process (``_worker_init``: on Linux ``PR_SET_PDEATHSIG``), so that no
orphan outlives a killed study holding its pipes and lock; ``twin.sim.termination`` (the CLI's) turns SIGTERM
into what Ctrl-C does: the workers stopped, ``KeyboardInterrupt`` in the main thread, which the sweep raises as
``SweepInterrupted`` with the outcomes that finished (a Monte Carlo study keeps them).
"""
from __future__ import annotations

import contextlib
import ctypes
import functools
import multiprocessing
import os
import signal
import sys
import threading
import traceback
import weakref
from concurrent.futures import Executor, Future, ProcessPoolExecutor, ThreadPoolExecutor, as_completed
from dataclasses import dataclass, field
from typing import Any, Callable, Sequence

from controllers.errors import ConfigError
from twin.sim.api import RunResult, Twin
from twin.sim.scenario import Scenario

RunConfig = Scenario  # the name sweeps used before scenarios were the one description of a run
WORKER_DIED = "worker died"  # the error prefix of a run whose worker was lost twice


@dataclass
class SweepOutcome:
    """A config and either its result (or, without traces, its summary) or the error that stopped it."""

    config: Scenario
    result: RunResult | None = None
    error: str | None = None
    details: str = field(default="", repr=False)
    summary: dict[str, Any] | None = None  # RunResult.to_json() of a successful run

    @property
    def ok(self) -> bool:
        return self.error is None


_TWIN: list[Twin] = []  # this process's default twin, built at its first run
# Runs share the process-wide MuJoCo callback (twin.plant.actuator): one run at a time per process, also when
# an executor runs tasks in threads (a Dask worker with several threads)
_RUN_LOCK = threading.Lock()


def run_config(config: Scenario, keep_trace: bool = True) -> SweepOutcome:
    """Run one scenario (in whatever process calls it); never raises for a failing run."""
    try:
        with _RUN_LOCK:
            result = _default_twin().run(config)
        return SweepOutcome(config, result if keep_trace else None, summary=result.to_json())
    except ConfigError as exc:
        return SweepOutcome(config, None, str(exc))
    except Exception as exc:  # a bug or a MuJoCo failure: keep the other runs, report this one fully
        return SweepOutcome(config, None, f"{type(exc).__name__}: {exc}", traceback.format_exc())


def _default_twin() -> Twin:
    """This process's default twin (the caller holds ``_RUN_LOCK``)."""
    if not _TWIN:
        _TWIN.append(Twin())
    return _TWIN[0]


def default_workers(n_configs: int) -> int:
    return max(1, min(n_configs, os.cpu_count() or 1))


def sweep(configs: Sequence[Scenario], *, executor: Executor | None = None, workers: int | None = None,
          progress: Callable[[float], None] | None = None, keep_traces: bool = True) -> list[SweepOutcome]:
    """Run ``configs`` and return their outcomes in input order.

    ``progress`` is called with the fraction done; if it has a ``runs(done, total, failed)`` method
    (``twin.progress.Progress``), that is called instead, with the failures so far. Ctrl-C raises
    ``SweepInterrupted``, a ``KeyboardInterrupt`` holding the outcomes that finished.
    """
    if isinstance(configs, (Scenario, str, bytes)) or not hasattr(configs, "__iter__"):
        raise ConfigError(f"sweep takes a list of Scenarios, got {type(configs).__name__}; give "
                          "[Scenario(Sine(...), 3.0), ...]")
    configs = list(configs)
    for i, cfg in enumerate(configs):
        if not isinstance(cfg, Scenario):
            raise ConfigError(f"sweep: configs[{i}] is {type(cfg).__name__} {cfg!r:.40}, not a Scenario; give "
                              "Scenario(trajectory, duration, ...) for each run")
    if workers is not None and (isinstance(workers, bool) or not isinstance(workers, int) or workers < 1):
        raise ConfigError(f"workers must be a whole number >= 1 (1: serial in this process), got {workers!r}; "
                          "or None for one per core")
    if not configs:
        return []
    outcomes: list[SweepOutcome | None] = [None] * len(configs)
    try:
        _fill(outcomes, configs, executor, workers if workers is not None else default_workers(len(configs)),
              functools.partial(run_config, keep_trace=keep_traces), _reporter(progress, len(configs)))
    except KeyboardInterrupt:
        raise SweepInterrupted(outcomes) from None
    return outcomes  # type: ignore[return-value]


class SweepInterrupted(KeyboardInterrupt):
    """Ctrl-C (or SIGTERM, ``twin.sim.termination``) stopped a sweep: ``outcomes`` holds the finished runs'
    outcomes in input order, None for the runs that did not finish."""

    def __init__(self, outcomes: list[SweepOutcome | None]) -> None:
        super().__init__()  # no message: the CLI says "interrupted", or what a study kept
        self.outcomes = outcomes


def _fill(outcomes: list[SweepOutcome | None], configs: list[Scenario], executor: Executor | None, n: int,
          task: Callable[[Scenario], SweepOutcome], report: Callable[[SweepOutcome], None]) -> None:
    """Run every config, serially when there is no executor and ``n`` <= 1 workers, else on ``executor`` or a
    pool of ``n``; each outcome goes into ``outcomes`` as it finishes."""
    if executor is None and n <= 1:
        for i, cfg in enumerate(configs):
            outcomes[i] = task(cfg)
            report(outcomes[i])
        return
    if executor is None and multiprocessing.get_start_method() == "fork":  # built before the pool forks, so
        with _RUN_LOCK:  # that every worker starts with it compiled
            _default_twin()
    lost = _collect(executor or _process_pool(n), executor is None, task, configs,
                    range(len(configs)), outcomes, report, final=False)
    if lost:  # once more, each in a fresh process of its own (a run that kills its worker harms no other)
        retry = executor or _IsolatedProcesses(min(n, len(lost)))
        _collect(retry, executor is None, task, configs, lost, outcomes, report, final=True)


def _collect(pool: Executor, own: bool, task: Callable[[Scenario], SweepOutcome], configs: list[Scenario],
             indices: Sequence[int], outcomes: list[SweepOutcome | None], report: Callable[[SweepOutcome], None],
             *, final: bool) -> list[int]:
    """Run ``configs[i]`` for ``i`` in ``indices`` on ``pool``; fill ``outcomes``; return the runs whose worker
    died (recorded as failed when ``final``)."""
    lost = []
    try:
        futures = {pool.submit(task, configs[i]): i for i in indices}
        for fut in as_completed(futures):
            i = futures[fut]
            try:
                outcomes[i] = fut.result()
            except Exception as exc:  # run_config never raises: the worker itself was lost
                if not final:
                    lost.append(i)
                    continue
                outcomes[i] = SweepOutcome(configs[i], None, f"{WORKER_DIED} twice ({type(exc).__name__}: {exc})")
            report(outcomes[i])
    except BaseException:  # Ctrl-C, SIGTERM (twin.sim.termination), a bug: no run of ours may go on
        if own:
            stop_pools()
        raise
    finally:
        if own:
            pool.shutdown(wait=True, cancel_futures=True)
    return sorted(lost)


class _IsolatedProcesses(Executor):
    """Runs each task in a fresh single-worker process pool, ``workers`` at a time."""

    def __init__(self, workers: int) -> None:
        self._threads = ThreadPoolExecutor(max_workers=workers)

    def submit(self, fn: Callable, /, *args: Any, **kwargs: Any) -> Future:
        return self._threads.submit(_in_own_process, fn, *args, **kwargs)

    def shutdown(self, wait: bool = True, *, cancel_futures: bool = False) -> None:
        self._threads.shutdown(wait=wait, cancel_futures=cancel_futures)


def _in_own_process(fn: Callable, *args: Any, **kwargs: Any) -> Any:
    with _process_pool(1) as pool:
        return pool.submit(fn, *args, **kwargs).result()


_POOLS: weakref.WeakSet[ProcessPoolExecutor] = weakref.WeakSet()  # the pools this process started, alive


def _process_pool(workers: int) -> ProcessPoolExecutor:
    pool = ProcessPoolExecutor(max_workers=workers, initializer=_worker_init, initargs=(os.getpid(),))
    _POOLS.add(pool)
    return pool


def stop_pools() -> None:
    """Kill the workers of every pool this process started, and let each pool's manager thread end.

    A worker killed while it sends a result leaves part of a message in the result pipe, and the manager
    thread would wait for the rest for ever (with it ``shutdown(wait=True)`` and the interpreter's exit, which
    joins it): closing this process's write end of that pipe, the last one once the workers are dead, turns
    the wait into an end of file, i.e. a broken pool. (``ProcessPoolExecutor`` has no public way before
    Python 3.14's ``kill_workers``; hence its ``_processes`` and ``_result_queue``.)"""
    for pool in list(_POOLS):
        for proc in list((getattr(pool, "_processes", None) or {}).values()):
            with contextlib.suppress(Exception):
                proc.kill()
        with contextlib.suppress(Exception):
            pool._result_queue._writer.close()


_PR_SET_PDEATHSIG = 1  # <linux/prctl.h>


def _worker_init(parent_pid: int) -> None:
    """A pool worker dies with its parent (SIGKILL from the kernel, on Linux: prctl(PR_SET_PDEATHSIG)), takes
    SIGTERM's default action (a forked worker inherits the parent's handler) and exits at once if the parent
    is already gone. (The death signal follows the thread that forked the worker: the pools' submitting
    threads outlive their workers.)"""
    signal.signal(signal.SIGTERM, signal.SIG_DFL)
    if sys.platform.startswith("linux"):
        with contextlib.suppress(OSError, AttributeError):
            libc = ctypes.CDLL(None, use_errno=True)
            libc.prctl(_PR_SET_PDEATHSIG, signal.SIGKILL, 0, 0, 0)
    if os.getppid() != parent_pid:  # the parent died before the death signal was armed
        os._exit(1)


def _reporter(progress: Callable[[float], None] | None, total: int) -> Callable[[SweepOutcome], None]:
    """A callback per finished run that forwards the count (and failures) to ``progress``."""
    state = {"done": 0, "failed": 0}
    runs = getattr(progress, "runs", None)

    def report(outcome: SweepOutcome) -> None:
        state["done"] += 1
        state["failed"] += not outcome.ok
        if runs is not None:
            runs(state["done"], total, state["failed"])
        elif progress is not None:
            progress(state["done"] / total)
    return report
