"""The reproduction report's Markdown: the header (version, commit, seed, overrides), the calibration's fit and
validation scores, each catalog experiment's section (``Experiment.render``), and the two tables that draw on
several experiments (Table 2: this work's row; Table 3: against Yang et al. 2022). Each twin number stands
beside the paper's, with their ratio where the paper's number is visible and "withheld" where it is not.
"""
from __future__ import annotations

import json
from typing import Any

from twin import resources
import twin.experiments.catalog as registry
from twin.experiments.catalog import FITTED, VALIDATED, Experiment
from twin.experiments.sections import nm, table
from twin.report import intervals


def _calibration_summary() -> list[str]:
    """The calibration's two scores and its per-target ratios, from ``calibration.json``."""
    path = resources.assets_dir() / "calibration.json"
    if not path.is_file():
        return ["no calibration.json: run `twin calibrate`", ""]
    cal = json.loads(path.read_text())
    out = [f"Fit set: mean squared log-ratio twin/paper {cal['fit_cost_mean_sq_log_ratio']:.4f} over "
           f"{len(cal['fit_targets'])} targets; validation set (never fitted): "
           f"{cal['validation_cost_mean_sq_log_ratio']:.4f} over {len(cal['validation_targets'])} targets "
           "(0 is a perfect match; 0.05 is a typical factor of 1.25). Calibrated values: "
           + ", ".join(f"`{k}` = {v:.4g}" for k, v in cal["values"].items()) + ".", ""]
    if cal.get("at_bounds"):
        out += ["On their bounds: " + ", ".join(f"`{k}`" for k in cal["at_bounds"]) + ".", ""]
    rows = [[t["target"], FITTED, f"{t['twin']:.4g}", f"{t['paper']:.4g}", f"{t['ratio']:.2f}"]
            for t in cal["fit_targets"]]
    rows += [[t["target"], VALIDATED, f"{t['twin']:.4g}", f"{t['paper']:.4g}", f"{t['ratio']:.2f}"]
             for t in cal["validation_targets"]]
    return out + table(["target (full-length runs at calibration)", "set", "twin", "paper", "ratio"], rows)


# Table 3's "improvement by this work" over Yang et al. (2022), coil column (%): with Table 1's coil-only values
# it gives Yang's own errors, value / (1 - improvement), against which the twin's errors are compared
PAPER_TABLE3_COIL_PERCENT = {(0.5e-3, 5.0): (48.7, 42.3), (0.5e-3, 10.0): (23.9, 17.4), (1.0e-3, 1.0): (20.0, 33.7),
                             (5.0e-3, 1.0): (52.5, 35.8)}


def _improvement(value: float, reference: float) -> str:
    return f"{100 * (1 - value / reference):.1f}"


def _table3(results: dict) -> list[str]:
    rows = {(r["amplitude_m"], r["frequency_hz"], r["ecoil"]): r for r in results["rows"]}
    out = []
    for (a, f), (imp_rmse, imp_maxe) in PAPER_TABLE3_COIL_PERCENT.items():
        coil, both = rows[(a, f, False)], rows[(a, f, True)]
        yang_rmse = coil["paper_rmse_m"] / (1 - imp_rmse / 100)
        yang_maxe = coil["paper_maxe_m"] / (1 - imp_maxe / 100)
        out.append([f"{f:g}", f"{a * 1e3:g}", _improvement(coil["rmse_m"], yang_rmse), f"{imp_rmse:g}",
                    _improvement(coil["maxe_m"], yang_maxe), f"{imp_maxe:g}", _improvement(both["rmse_m"], yang_rmse),
                    "withheld", _improvement(both["maxe_m"], yang_maxe), "withheld"])
    return table(["f (Hz)", "stroke (mm)", "coil RMSE twin (%)", "paper", "coil MAXE twin (%)", "paper",
                   "coil+e-coil RMSE twin (%)", "paper", "coil+e-coil MAXE twin (%)", "paper"], out) + [
        "Improvement over Yang et al. (2022), 100 (1 - twin / Yang); Yang's errors follow from the paper's Table 1 "
        "coil-only values and Table 3's coil column.", ""]


def _table2(results: dict) -> list[str]:
    resolution = next((r["resolution_m"] for r in results["resolution"]["rows"] if r["ecoil"]), None)
    fn = results["identify"]["natural_frequency_hz"]
    stroke_mm = 10.0
    share = "—" if resolution is None else f"{resolution / (stroke_mm * 1e-3) * 100:.4f}"
    return table(["reference", "stroke (mm)", "resolution (nm)", "percentage of stroke (%)", "natural frequency (Hz)"],
                  [["this work (paper)", "10", "10", "0.0001", "22.45"],
                   ["this work (twin)", f"{stroke_mm:g}", nm(resolution), share, f"{fn:.2f}"]])


def _parameters_line(results: dict[str, Any]) -> str:
    """The header's account of the parameter set: the calibrated one, or it with the run's overrides."""
    overrides = results.get("overrides") or {}
    if not overrides:
        return ("Twin numbers come from the physics and the one calibrated parameter set "
                "(`assets/calibrated.toml`), without overrides")
    given = ", ".join(f"`{k}` = {v!r}" for k, v in overrides.items())
    unused = results.get("overrides_not_applied") or {}
    where = ", ".join(f"{', '.join(f'`{k}`' for k in keys)} in {name}" for name, keys in unused.items())
    return (f"Twin numbers come from the physics and the calibrated parameter set (`assets/calibrated.toml`) with "
            f"the overrides {given}" + (f", not applied where an experiment sets the parameter itself or never uses "
                                        f"it: {where}" if where else "")
            + "; the fitted/validated marks refer to the calibrated set without overrides")


def render_markdown(results: dict[str, dict], *, quick: bool, elapsed_s: float) -> str:
    """The report's text from the results (a dict of experiment name -> data); missing ones show "not run"."""
    prov = results.get("provenance") or {}
    order = registry.report_order(True) if results.get("design_claims") else registry.report_order()
    done = sum(1 for name in order if results.get(name))
    out = ["# Twin vs paper: reproduction report", "",
           f"stage twin {prov.get('version', '?')}, commit {prov.get('commit') or 'unknown'}; seed "
           f"{results.get('seed', 0)} (every run's noise).", ""]
    if done < len(order):
        out += [f"**Incomplete**: {done} of {len(order)} experiments finished; the others show \"not run\".", ""]
    out += [f"{'Quick' if quick else 'Full'} run, {elapsed_s:.0f} s. {_parameters_line(results)}; ratio = twin / "
           "paper; \"withheld\" = the paper withholds the number. No run here uses a ramp-in (`--ramp-in`): the references "
           "start as the paper's do (the sines at full speed from rest, the step's ramp at 0.0625 m/s, the random "
           "path with its own 0.5 s fade-in); each metrics window excludes the start-up, and each figure shows the "
           "start-up apart from the window.", ""]
    out += ["## Calibration: fit set, validation set, predictions", "",
            "Each compared number is marked: **fitted** (the calibration saw it), **validated** (it never did) or "
            "**predicted** (the paper withholds it; the twin's number is its prediction).", ""] + _calibration_summary()
    for exp in (e for e in registry.catalog().values() if e.in_report and (e.name in order or e.name == "design")):
        out += [f"## {exp.title}", ""] + (exp.render(results[exp.name]) if results.get(exp.name) else ["not run", ""])
    out += ["## Prediction intervals (90 %)", ""] + intervals.render(results)
    out += ["## Table 2: comparison with previous works (this work's row)", ""]
    out += _table2(results) if results.get("resolution") and results.get("identify") else ["not run", ""]
    out += ["## Table 3: sinusoidal tracking against Yang et al. (2022)", ""]
    out += _table3(results["table1"]) if results.get("table1") else ["not run", ""]
    return "\n".join(out)


def render_section(experiment: Experiment, result) -> str:
    """One experiment's section (``twin experiment NAME --out DIR`` writes it as NAME.md): its report section,
    or, for a study outside the report, its summary lines."""
    if experiment.render is not None:
        return "\n".join([f"## {experiment.title}", ""] + experiment.render(result.data))
    return "\n".join([f"## {experiment.name}", ""] + experiment.summary_lines(result))
