"""The catalog of experiments: what the CLI, ``twin reproduce``, the report, the figures and the calibration
know of each experiment, registered once by the experiment's own module.

An ``Experiment`` names its runs (``run(context, **options)`` returning an ``ExperimentResult``), its one-line
summary, its typed ``Option``s (with units and ranges, from which the CLI builds its flags), the parameters it
fixes (``fixed``: dotted key -> why; ``control.kp`` there also refuses ``--kp``), its report section and
figures, and its role in the calibration (``role(row)``: fitted / validated / predicted). ``Context`` carries
what every experiment receives (quick, overrides, seed, Kp, the executor, workers, progress). ``catalog()``
imports every module of ``twin.experiments`` once and returns the registered experiments in report order.
"""
from __future__ import annotations

import importlib
import pkgutil
from concurrent.futures import Executor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Mapping

from controllers.errors import ConfigError
from twin.experiments.result import ExperimentResult
from twin.experiments.sections import row_lines

# roles of a compared number in the calibration (docs/design.md, Calibration protocol)
FITTED, VALIDATED, PREDICTED = "fitted", "validated", "predicted (withheld)"


@dataclass(frozen=True)
class Context:
    """What every experiment receives: shorter runs (``quick``; same physics), dotted parameter ``overrides``,
    the noise ``seed`` of every run, the PID ``kp`` where the experiment lets it vary (None: the parameter set's),
    and how its runs are executed (an ``executor`` such as a Dask cluster's, else a local pool of ``workers``)
    and reported (``progress``)."""

    quick: bool = False
    overrides: Mapping[str, Any] = field(default_factory=dict)
    seed: int = 0
    kp: float | None = None
    executor: Executor | None = None
    workers: int | None = None
    progress: Callable | None = None

    def overrides_key(self) -> tuple[tuple[str, Any], ...]:
        """The overrides as a Scenario stores them: sorted (key, value) pairs."""
        return tuple(sorted(self.overrides.items()))


@dataclass(frozen=True)
class Option:
    """An experiment's own option: its keyword ``name`` (the CLI flag is ``--name`` with hyphens, or ``flag``),
    ``kind`` ("count", "length", "choice", "flag", "path" or "names": a repeatable name), its help text (with
    the unit and default), ``choices`` for a choice, and ``low`` for a count. One ``Option`` object may serve
    several experiments (e.g. ``--tolerances``); the CLI declares it once."""

    name: str
    kind: str
    help: str
    choices: tuple[str, ...] = ()
    low: int = 1
    flag: str | None = None

    @property
    def cli_flag(self) -> str:
        return self.flag or "--" + self.name.replace("_", "-")


@dataclass(frozen=True)
class Experiment:
    """One experiment, as the rest of the program sees it (see the module docstring)."""

    name: str
    summary: str
    run: Callable[..., ExperimentResult]
    order: int  # position in ``twin reproduce`` and the report
    title: str | None = None  # the report section's heading; None: not in ``twin reproduce``'s report
    render: Callable[[dict], list[str]] | None = None  # the section's Markdown lines from the result's data
    draw: Callable[[ExperimentResult, str | None], dict[str, Any]] | None = None  # figures by file stem
    summary_lines: Callable[[ExperimentResult], list[str]] = row_lines  # the CLI's text
    options: tuple[Option, ...] = ()
    fixed: Mapping[str, str] = field(default_factory=dict)
    sweeping: bool = False  # its runs go through twin.sweep, so --scheduler can send them to a cluster
    listed: bool = True  # in ``twin experiment --list`` (the design equations are ``twin design``)
    writes_traces: bool = False  # ``--out`` also writes every kept trace (a study's --keep-traces)
    role: Callable[[dict], str] | None = None  # a result row's place in the calibration
    design_claim: bool = False  # a study of the paper's design claims: in ``twin reproduce --design`` only

    @property
    def in_report(self) -> bool:
        return self.title is not None

    def fixed_overrides(self, overrides: Mapping[str, Any] | None) -> dict[str, str]:
        """The keys of ``overrides`` this experiment sets itself or never uses (they would change nothing),
        each with why."""
        return {k: self.fixed[k] for k in (overrides or {}) if k in self.fixed}

    def check_kp(self, kp: float | None) -> None:
        """Refuse a Kp where the experiment fixes ``control.kp`` (the one table of what it fixes)."""
        if kp is not None and "control.kp" in self.fixed:
            raise ConfigError(f"{self.name} does not take --kp: {self.fixed['control.kp']}")

    def __call__(self, context: Context | None = None, **options: Any) -> ExperimentResult:
        context = context or Context()
        self.check_kp(context.kp)
        return self.run(context, **options)


def why_fixed(fixed: Mapping[str, str]) -> str:
    """The reasons of ``Experiment.fixed_overrides``, each once."""
    return "; ".join(dict.fromkeys(fixed.values()))


_REGISTRY: dict[str, Experiment] = {}


def register(experiment: Experiment) -> Experiment:
    """Add ``experiment`` to the catalog (each experiment module calls this once, at import)."""
    if experiment.name in _REGISTRY:
        raise ValueError(f"experiment {experiment.name!r} is registered twice")
    _REGISTRY[experiment.name] = experiment
    return experiment


_SCAFFOLDING = {"catalog", "result", "phases", "sections", "panels", "claims"}  # modules of the package that are no experiment


def catalog() -> dict[str, Experiment]:
    """Every registered experiment by name, in report order (importing each experiment module once)."""
    for info in pkgutil.iter_modules([str(Path(__file__).parent)]):
        if info.name not in _SCAFFOLDING:
            importlib.import_module(f"twin.experiments.{info.name}")
    return dict(sorted(_REGISTRY.items(), key=lambda item: item[1].order))


def get(name: str) -> Experiment:
    """The experiment ``name``, or a ConfigError listing the names."""
    experiments = catalog()
    if name not in experiments:
        raise ConfigError(f"no experiment {name!r}; one of {', '.join(listed())}")
    return experiments[name]


def listed() -> list[str]:
    """The names ``twin experiment`` takes, sorted."""
    return sorted(n for n, e in catalog().items() if e.listed)


def report_order(design_claims: bool = False) -> list[str]:
    """The experiments ``twin reproduce`` runs, in order (the design equations come first, computed); the
    design-claim studies only with ``design_claims`` (``twin reproduce --design``)."""
    return [n for n, e in catalog().items() if e.in_report and e.name != "design"
            and (design_claims or not e.design_claim)]


def experiment_list() -> list[str]:
    """One line per listed experiment: its name and summary (``twin experiment --list``)."""
    experiments = catalog()
    return [f"{name:12s} {experiments[name].summary}" for name in listed()]
