"""The design equations of Sec. 2.1-2.3 (Eq. 1-3, the coil design) next to the paper's values: computed, no
runs; ``twin design`` and the report's first section."""
from __future__ import annotations

from twin.experiments.catalog import Context, Experiment, register
from twin.experiments.result import ExperimentResult
from twin.experiments.sections import ratio, table
from twin.studies.design import design_values


def run(context: Context | None = None) -> ExperimentResult:
    return ExperimentResult("design", {"values": design_values()})


def summary_lines(result: ExperimentResult) -> list[str]:
    return [f"{k:40s} twin {v['twin']:.5g} {v['unit']:6s} paper {v['paper'] if v['paper'] is not None else '-'}"
            f"  ({v['note']})" for k, v in result.data["values"].items()]


def render(d: dict) -> list[str]:
    return table(["quantity", "twin", "paper", "ratio", "note"],
                 [[k, f"{v['twin']:.4g}", "—" if v["paper"] is None else f"{v['paper']:g}",
                   "—" if v["paper"] is None else ratio(v["twin"], v["paper"]), v["note"]]
                  for k, v in d["values"].items()])


EXPERIMENT = register(Experiment(
    "design", "The design equations of Sec. 2.1-2.3 next to the paper's values", run, order=0,
    title="Design equations (Sec. 2.1-2.3)", render=render, summary_lines=summary_lines, listed=False))
