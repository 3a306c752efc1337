"""What ``twin reproduce`` and ``twin experiment NAME --out DIR`` write: every experiment of the catalog's
report, then ``report.md``, ``results.json`` and the figures (like Figs. 6b, 8-14; PNG, and SVG on request),
or one experiment's ``NAME.json``, ``NAME.md`` and figures.

``reproduce`` runs the experiments one after the other, each with its runs in parallel (``twin.sweep``), into
the staging folder of ``twin.report.folder``: after each experiment ``results.json`` and ``report.md`` are
rewritten atomically, unfinished experiments showing as "not run"; only a complete reproduce replaces the
output folder. ``report.md``'s header and ``results.json`` record the version, the commit, the seed and every
parameter override.
"""
from __future__ import annotations

import json
import time
from concurrent.futures import Executor
from pathlib import Path
from typing import Any, Callable

from controllers.errors import ConfigError
import twin.experiments.catalog as registry
from twin.experiments.catalog import Context, Experiment
from twin.experiments.result import ExperimentResult
from twin.report import intervals
from twin.report.folder import atomic_write, locked, swap_in
from twin.report.markdown import render_markdown, render_section
from twin.studies.uncertainty import min_draws
from twin.version import provenance
from twin.viz.plots import save_figure


def write_figures(experiment: Experiment, result: ExperimentResult, out_dir: Path, *, svg: bool = False,
                  status: str | None = None) -> list[Path]:
    """The experiment's figures written to ``out_dir`` as PNG, and SVG when ``svg``; returns the files written.
    ``status`` (e.g. "fitted", "validated", "predicted") is added to the captions."""
    if experiment.draw is None:
        return []
    suffixes = [".png", ".svg"] if svg else [".png"]
    return [save_figure(fig, out_dir / f"{stem}{suffix}")
            for stem, fig in experiment.draw(result, status).items() for suffix in suffixes]


def write_experiment(result: ExperimentResult, out_dir: Path, *, svg: bool = False) -> list[Path]:
    """``NAME.json``, ``NAME.md``, the figures and, for a study that kept them, ``traces/*.npz`` of one
    experiment in ``out_dir``; returns the files written."""
    experiment = registry.get(result.name)
    out_dir.mkdir(parents=True, exist_ok=True)
    paths = [out_dir / f"{result.name}.json", out_dir / f"{result.name}.md"]
    atomic_write(paths[0], json.dumps({"provenance": provenance(), **result.data}, indent=1))
    atomic_write(paths[1], render_section(experiment, result) + "\n")
    paths += write_figures(experiment, result, out_dir, svg=svg)
    if experiment.writes_traces and result.traces:
        (out_dir / "traces").mkdir(exist_ok=True)
        for label, trace in result.traces.items():
            path = out_dir / "traces" / (label.replace(" ", "_") + ".npz")
            trace.save(path, result.settings[label])
            paths.append(path)
    return paths


def not_applied(overrides: dict[str, Any]) -> dict[str, list[str]]:
    """Per report experiment, the overrides it sets itself or never uses (``overrides_not_applied``)."""
    experiments = registry.catalog()
    return {n: list(f) for n in registry.report_order() if (f := experiments[n].fixed_overrides(overrides))}


def reproduce(out_dir: Path, *, quick: bool, workers: int | None = None, executor: Executor | None = None,
              progress_enabled: bool = True, overrides: dict[str, Any] | None = None, seed: int = 0,
              svg: bool = False, on_result: Callable[[ExperimentResult], None] | None = None,
              design_claims: bool = False, draws: int | None = None) -> dict:
    """Run every experiment of the report into ``DIR.partial``, then put it in place of ``out_dir``; returns the
    results.

    ``executor`` (e.g. a Dask cluster's) runs every sweep instead of a local pool of ``workers``;
    ``overrides`` (dotted parameter keys) apply to every experiment that uses them (``overrides_not_applied``
    in the results lists the others); ``seed`` seeds every run's noise; ``svg`` adds SVG figures to the PNGs;
    ``on_result`` sees each experiment's result as it finishes (the CLI streams it to Rerun); ``design_claims``
    adds the design-claim studies (``--design``; results.json then says ``"design_claims": true``); ``draws`` adds
    the 90 % intervals from that many draws of the calibration's uncertainty (``twin.report.intervals``). A folder that
    holds other files than a report's, or one another reproduce is writing, is a ``ConfigError``.
    """
    from twin.progress import Progress
    out_dir = Path(out_dir).resolve()  # "." or "x/.." has no name to build DIR.partial and the lock from
    overrides = dict(overrides or {})
    experiments = registry.catalog()
    order = registry.report_order(True) if design_claims else registry.report_order()
    if draws is not None and draws < min_draws():  # refused before the hours of runs, not after
        raise ConfigError(f"--draws {draws}: a 90 % interval needs at least {min_draws()} draws")
    kept: dict[str, ExperimentResult] = {}
    with locked(out_dir) as staging:
        start = time.monotonic()
        results: dict[str, Any] = {
            "provenance": provenance(), "quick": quick, "seed": seed, "overrides": overrides,
            "overrides_not_applied": not_applied(overrides), "design": experiments["design"]().data}
        if design_claims:
            results["design_claims"] = True

        def flush() -> None:
            atomic_write(staging / "results.json", json.dumps(results, indent=1))
            atomic_write(staging / "report.md", render_markdown(results, quick=quick,
                                                                elapsed_s=time.monotonic() - start))

        flush()
        for i, name in enumerate(order, start=1):
            experiment = experiments[name]
            applied = {k: v for k, v in overrides.items() if k not in experiment.fixed}
            context = Context(quick=quick, overrides=applied, seed=seed, executor=executor, workers=workers,
                              progress=Progress(f"reproduce [{i}/{len(order)}] {name}", enabled=progress_enabled))
            result = experiment(context)
            results[name] = result.data
            if name in intervals.EXPERIMENTS:
                kept[name] = result
            write_figures(experiment, result, staging, svg=svg)
            flush()
            if on_result is not None:
                on_result(result)
        if draws is not None:
            results["uncertainty"] = intervals.uncertainty_pass(
                results, kept, draws, quick=quick, seed=seed, overrides=overrides, executor=executor,
                workers=workers, progress_enabled=progress_enabled)
            for name, result in kept.items():  # again, with the intervals' error bars
                write_figures(experiments[name], result, staging, svg=svg)
            flush()
        swap_in(staging, out_dir)
    return results
