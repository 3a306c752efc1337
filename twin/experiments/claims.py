"""Shared scaffolding of the design-claim studies (dac2-bits, single-dac, drive-deadband, micro-coil):
a grid of hardware *cells* (each a set of parameter overrides and a configuration), each measured on the
resolution's staircases and on Table 1 sines, at the code phases of the cell's own DAC1 (m offsets over one code).

A cell's resolution (m) is the smallest tried staircase height resolved at at least half of its code phases
(``resolution.staircase_resolved``, the paper's criterion); its 10 nm staircase RMSE is pooled over them, with
their min-max. ``DESIGN_PHASES`` phases (``DESIGN_PHASES_QUICK`` with --quick): fewer than the paper's 64, since a
design study's answer is a comparison between cells measured on the same phases; every answer carries its spread.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from twin.experiments.catalog import Context
from twin.experiments.phases import code_phase_offsets, median_range, phase_label, pooled_range, run_all
from twin.experiments.resolution import protocol, staircase_resolved, stairs, stairs_duration
from twin.experiments.sections import nm
from twin.sim.api import RunResult
from twin.sim.scenario import Scenario
from twin.sim.trajectories import Sine, Step
from twin.experiments.step import error_band
from twin.experiments.table1 import paper_kp

DESIGN_PHASES, DESIGN_PHASES_QUICK = 8, 4
TEN_NM = 10e-9
STEP_SETTLED_S = Step().ramp_end_s + 0.5  # the step experiment's band: from 0.5 s after the ramp


@dataclass(frozen=True)
class Cell:
    """One hardware choice: its run-label ``name``, the ``overrides`` (dotted keys) it sets, the e-coil on or off,
    and the JSON keys that describe it in its rows."""

    name: str
    overrides: dict[str, Any]
    ecoil: bool
    keys: dict[str, Any] = field(default_factory=dict)
    seed: int | None = None  # the runs' seed (a DAC's DNL realisation); None: the context's


def phases(context: Context) -> int:
    return DESIGN_PHASES_QUICK if context.quick else DESIGN_PHASES


def measure(cells: list[Cell], context: Context, *, heights: tuple[float, ...] = (),
            sines: tuple[tuple[float, float], ...] = (), step: bool = False, keep: tuple[str, ...] = (),
            count: int | None = None) -> dict[str, dict]:
    """Every cell on the staircases of ``heights`` (m) and the sines ``sines`` ((amplitude m, frequency Hz), the
    paper's Kp per frequency) and, with ``step``, the 5 mm step (Sec. 4.3), at its ``count`` (default
    ``phases(context)``) code phases, in one sweep. Per cell name: ``resolution_m`` (None: no height resolved),
    ``resolved_fraction`` per height, ``rmse_m``/``rmse_range_m`` of the 10 nm staircase, per sine ``sines[(a, f)]``
    its pooled RMSE, median MAXE and their ranges, ``error_band_m``/``error_band_range_m`` of the step; ``runs``
    holds the phase-0 runs whose labels start with one of ``keep``."""
    configs = [c for cell in cells for c in _scenarios(cell, context, heights, sines, step, count)]
    outcomes = run_all([c[3] for c in configs], context)
    grouped: dict[tuple[str, str, Any], list[tuple[Scenario, RunResult]]] = {}
    for (cell, kind, what, sc), outcome in zip(configs, outcomes):
        grouped.setdefault((cell.name, kind, what), []).append((sc, outcome.result))
    return {cell.name: _cell_metrics(cell, grouped, heights, sines, step, keep) for cell in cells}


def _scenarios(cell: Cell, context: Context, heights: tuple[float, ...], sines: tuple[tuple[float, float], ...],
               step: bool, count: int | None) -> list[tuple[Cell, str, Any, Scenario]]:
    """The cell's runs at each code phase: (cell, kind, what, scenario), kind "stairs", "sine" or "step"."""
    overrides = tuple(sorted({**dict(context.overrides), **cell.overrides}.items()))
    offsets = code_phase_offsets(context.quick, dict(overrides), count or phases(context))
    seed = context.seed if cell.seed is None else cell.seed
    dwell = protocol(context).staircase_dwell_s
    out: list[tuple[Cell, str, Any, Scenario]] = []
    for j, offset in enumerate(offsets):
        for h in heights:
            st = stairs(h, context.quick, dwell, offset)
            out.append((cell, "stairs", h, Scenario(
                st, stairs_duration(st), ecoil=cell.ecoil, seed=seed, kp=context.kp,
                transient_s=st.start, overrides=overrides, label=phase_label(f"{h * 1e9:g} nm {cell.name}", j))))
        for a, f in sines:
            out.append((cell, "sine", (a, f), Scenario(
                Sine(amplitude=a - offset, frequency=f), 2.0 if context.quick else 5.0, ecoil=cell.ecoil,
                seed=seed, kp=paper_kp(f), transient_s=1.0, overrides=overrides,
                label=phase_label(f"{a * 1e3:g} mm {f:g} Hz {cell.name}", j))))
        if step:
            out.append((cell, "step", None, Scenario(
                Step(height=Step().height - offset), 1.5 if context.quick else 3.0, ecoil=cell.ecoil, seed=seed,
                kp=context.kp, transient_s=STEP_SETTLED_S, overrides=overrides,
                label=phase_label(f"step {cell.name}", j))))
    return out


def _cell_metrics(cell: Cell, grouped: dict, heights: tuple[float, ...], sines: tuple[tuple[float, float], ...],
                  step: bool, keep: tuple[str, ...]) -> dict[str, Any]:
    """One cell's metrics over its code phases (see ``measure``)."""
    m: dict[str, Any] = {"sines": {}, "runs": {}, "resolved_fraction": {}}
    for h in heights:
        runs = grouped[(cell.name, "stairs", h)]
        judged = [staircase_resolved(r.trace, sc.trajectory)[0] for sc, r in runs]
        m["resolved_fraction"][h] = sum(judged) / len(judged)
        if h == TEN_NM:
            m["rmse_m"], m["rmse_range_m"] = pooled_range([r.rmse for _, r in runs])
    if heights:
        m["resolution_m"] = next((h for h in sorted(heights) if m["resolved_fraction"][h] >= 0.5), None)
    for a, f in sines:
        runs = grouped[(cell.name, "sine", (a, f))]
        rmse, rmse_range = pooled_range([r.rmse for _, r in runs])
        maxe, maxe_range = median_range([r.maxe for _, r in runs])
        m["sines"][(a, f)] = {"rmse_m": rmse, "rmse_range_m": rmse_range, "maxe_m": maxe, "maxe_range_m": maxe_range}
    if step:
        m["error_band_m"], m["error_band_range_m"] = median_range(
            [error_band(r.trace, STEP_SETTLED_S) for _, r in grouped[(cell.name, "step", None)]])
    for (name, _, _), runs in grouped.items():
        sc, r = runs[0]
        if name == cell.name and keep and sc.label.startswith(keep):
            m["runs"][sc.label] = r
    return m


def resolution_text(value: float | None, heights: tuple[float, ...]) -> str:
    """A resolution for the report: its height in nm, or "> largest tried"."""
    return f"> {nm(max(heights))}" if value is None else nm(value)
