"""Parallel sweeps: many independent closed-loop runs on a process pool or any ``concurrent.futures.Executor``.

``sweep(configs)`` runs each ``RunConfig`` (picklable: parameter overrides, trajectory and run options) in a
worker and returns one ``SweepOutcome`` per config, in input order. A run that fails (bad input, divergence)
is reported with its config and error while the others finish. The default executor is a
``ProcessPoolExecutor`` with one worker per core (at most the number of configs); pass ``executor=`` to use
another, e.g. ``dask.distributed.Client(...).get_executor()`` or a Ray executor, unchanged.
``workers=1`` runs serially in this process (the results are bit-identical to the parallel ones: each run
draws from its own seeded generator).

Each worker keeps a cache of compiled twins keyed by the overrides, so a sweep over gains or trajectories
compiles the model once per worker.
"""
from __future__ import annotations

import os
import traceback
from concurrent.futures import Executor, ProcessPoolExecutor, as_completed
from dataclasses import dataclass, field
from typing import Any, Callable, Sequence

from controllers.errors import ConfigError
from twin.sim.api import RunResult, Twin
from twin.sim.trajectories import Trajectory


@dataclass(frozen=True)
class RunConfig:
    """One run of a sweep: ``overrides`` are dotted parameter keys (see ``TwinParams.with_overrides``)."""

    trajectory: Trajectory
    duration: float
    ecoil: bool = True
    seed: int = 0
    kp: float | None = None
    gain_A: float | None = None
    force_to_current: bool | None = None
    transient_s: float | None = None
    overrides: tuple[tuple[str, Any], ...] = ()
    label: str = ""
    controller: Any = None  # a name ("pid", "zpetc", "ilc") or a picklable factory (see Twin.run)
    iterations: int | None = None  # trials of a learning controller


@dataclass
class SweepOutcome:
    """A config and either its result or the error that stopped it."""

    config: RunConfig
    result: RunResult | None = None
    error: str | None = None
    details: str = field(default="", repr=False)

    @property
    def ok(self) -> bool:
        return self.result is not None


_TWINS: dict[tuple, Twin] = {}


def _twin_for(overrides: tuple[tuple[str, Any], ...]) -> Twin:
    if overrides not in _TWINS:
        _TWINS[overrides] = Twin(**dict(overrides)) if overrides else Twin()
    return _TWINS[overrides]


def run_config(config: RunConfig) -> SweepOutcome:
    """Run one config (in whatever process calls it); never raises for a failing run."""
    try:
        twin = _twin_for(config.overrides)
        result = twin.run(config.trajectory, duration=config.duration, ecoil=config.ecoil, seed=config.seed,
                          kp=config.kp, gain_A=config.gain_A, force_to_current=config.force_to_current,
                          transient_s=config.transient_s, controller=config.controller,
                          iterations=config.iterations)
        return SweepOutcome(config, result)
    except ConfigError as exc:
        return SweepOutcome(config, None, str(exc))
    except Exception as exc:  # a bug or a MuJoCo failure: keep the other runs, report this one fully
        return SweepOutcome(config, None, f"{type(exc).__name__}: {exc}", traceback.format_exc())


def default_workers(n_configs: int) -> int:
    return max(1, min(n_configs, os.cpu_count() or 1))


def sweep(configs: Sequence[RunConfig], *, executor: Executor | None = None, workers: int | None = None,
          progress: Callable[[float], None] | None = None) -> list[SweepOutcome]:
    """Run ``configs`` and return their outcomes in input order."""
    configs = list(configs)
    if not configs:
        return []
    outcomes: list[SweepOutcome | None] = [None] * len(configs)
    n = workers if workers is not None else default_workers(len(configs))
    if executor is None and n <= 1:
        for i, cfg in enumerate(configs):
            outcomes[i] = run_config(cfg)
            if progress:
                progress((i + 1) / len(configs))
        return outcomes  # type: ignore[return-value]
    own = executor is None
    pool = executor or ProcessPoolExecutor(max_workers=n)
    try:
        futures = {pool.submit(run_config, cfg): i for i, cfg in enumerate(configs)}
        for done, fut in enumerate(as_completed(futures), start=1):
            i = futures[fut]
            try:
                outcomes[i] = fut.result()
            except Exception as exc:  # the worker itself died
                outcomes[i] = SweepOutcome(configs[i], None, f"{type(exc).__name__}: {exc}")
            if progress:
                progress(done / len(configs))
    finally:
        if own:
            pool.shutdown(wait=True, cancel_futures=True)
    return outcomes  # type: ignore[return-value]
