"""Shared scaffolding of the experiments' runs: the sweep of a list of Scenarios, the DAC1 code phases every
quantization-limited metric is taken over, and how a metric is pooled over them (RMSE in m: pooled; MAXE and
error bands in m: the median).
"""
from __future__ import annotations

from dataclasses import replace
from typing import Any, Callable

import numpy as np

from controllers.errors import ConfigError
from twin.experiments.catalog import Context
from twin.params import TwinParams
from twin.sim.api import RunResult
from twin.sim.scenario import Scenario
from twin.sim.sweep import SweepOutcome, sweep
from twin.studies.design import min_open_loop_step

# runs per metric, spread over one DAC1 code (code_phase_offsets). 64 because a median over 16 still moved by up
# to 7.8 % (a MAXE) or a whole height (the coil resolution) between interleaved sets of 16 phases at one
# physics step; over 64, every metric the report shows is within 2 % of its value at a 1e-5 s step
# (docs/design.md, D12).
CODE_PHASES, CODE_PHASES_QUICK = 64, 4


def run_all(configs: list[Scenario], context: Context) -> list[SweepOutcome]:
    """Every Scenario through ``twin.sweep`` with the context's executor, workers and progress; a failed run
    is a ConfigError naming it."""
    outcomes = sweep(configs, executor=context.executor, workers=context.workers, progress=context.progress)
    failed = [o for o in outcomes if not o.ok]
    if failed:
        raise ConfigError("; ".join(f"{o.config.label or o.config.trajectory.name}: {o.error}" for o in failed))
    return outcomes


def code_phase_offsets(quick: bool, overrides: dict | None = None, count: int | None = None) -> list[float]:
    """Position offsets (m, >= 0) that spread the holding force evenly over one DAC1 code.

    At standstill the coil-only loop dithers between the two DAC1 codes around the force it needs, and the
    dither's pattern, so the error band and the stairs' scatter, depends on where that force falls between
    two codes: a nuisance the paper's single run sampled once. A sine's MAXE, set where the quantization's
    pattern peaks, is as much a single draw (one run's 0.5 mm 1 Hz MAXE lies anywhere in -13 % ... +27 % of the
    median). One code is Eq. 2's step with the controller's k and average Kf (20 V / 2^16 x 0.4217 A/V x
    13.5 N/A / 1691 N/m = 1.03 um with the paper's values); each offset is a whole number of encoder counts, so
    that the reference stays on the encoder's grid. Table 1, the step, the resolution and the gain sweep run at
    each offset and pool the RMSE, and take the median of the MAXE and the error band (docs/design.md,
    Experiments and metrics). ``count`` replaces the number of phases (the design studies take fewer).
    """
    p = TwinParams.default().with_overrides(overrides)
    code_m = min_open_loop_step(p.control.model_stiffness_N_per_m, p.control.average_N_per_A,
                                p.drive.transconductance_A_per_V, p.dac.bits, p.dac.half_range_V)
    count_m = p.encoder.resolution_m
    n = count or (CODE_PHASES_QUICK if quick else CODE_PHASES)
    return [round(code_m * j / n / count_m) * count_m for j in range(n)]


def over_phases(items: list, scenario: Callable[[Any, int, float], Scenario], context: Context
                ) -> list[tuple[Any, list[tuple[Scenario, RunResult]]]]:
    """Run ``scenario(item, phase, offset)`` for every item at every code phase of ``context`` (one sweep);
    each item with its (scenario, result) pairs, phase 0 first. Phase j runs on the scenario's seed + j: a
    single measurement like the paper's samples the code phase and the noise's realisation (d1-d7, the floor's
    vibration) at once, so the spread over phases is that of both."""
    offsets = code_phase_offsets(context.quick, dict(context.overrides))
    configs = [_own_noise(scenario(item, j, offset), j) for item in items for j, offset in enumerate(offsets)]
    outcomes = run_all(configs, context)
    n = len(offsets)
    return [(item, [(configs[i * n + j], outcomes[i * n + j].result) for j in range(n)])
            for i, item in enumerate(items)]


def _own_noise(config: Scenario, phase: int) -> Scenario:
    return replace(config, seed=config.seed + phase) if phase else config


def phase_count(context: Context) -> int:
    return CODE_PHASES_QUICK if context.quick else CODE_PHASES


def phase_label(label: str, phase: int) -> str:
    return label + (f" phase {phase}" if phase else "")


def median_range(values: list[float]) -> tuple[float, list[float]]:
    """An extreme-value metric (MAXE, error band) over the code phases: their median, and their min-max."""
    return float(np.median(values)), [min(values), max(values)]


def pooled_range(rmse_values: list[float]) -> tuple[float, list[float]]:
    """An RMSE over the code phases: the RMSE of all their windows' samples together (the windows are equally
    long), and their min-max. Unlike a median it uses every phase's value, so a wide spread (a 10 nm staircase's
    RMSE ranges over a factor 4 at A = 1) still gives a number that a finer physics step leaves alone."""
    return float(np.sqrt(np.mean(np.square(rmse_values)))), [min(rmse_values), max(rmse_values)]


def first(runs: list[tuple[Scenario, RunResult]]) -> tuple[str, RunResult]:
    """The phase-0 run, which the figures show: (label, result)."""
    return runs[0][0].label, runs[0][1]


def config_name(ecoil: bool) -> str:
    """A run label's configuration word."""
    return "coil+ecoil" if ecoil else "coil"
