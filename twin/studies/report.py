"""``twin reproduce``: every experiment, then ``report.md``, ``results.json`` and the figures (``figures``,
like Figs. 6b, 8-14; PNG, and SVG on request).

Experiments run one after the other, each with its runs in parallel (``twin.sweep``), into a staging folder
``DIR.partial`` beside the output folder ``DIR``: after each experiment its ``results.json`` and ``report.md``
are rewritten atomically (temporary file, then rename), unfinished experiments showing as "not run". Only a
complete reproduce replaces ``DIR`` (two renames), so an interrupted one leaves the previous complete report
intact and keeps the experiments that finished in ``DIR.partial``. A lock (``.DIR.lock`` beside it) refuses a
second reproduce into the same ``DIR`` while one runs. ``report.md`` sets each twin number beside the paper's,
with their ratio where the paper's number is visible and "withheld" where the paper withholds it; its header
and ``results.json`` record the version, the commit, the seed and every parameter override.
"""
from __future__ import annotations

import fcntl
import json
import os
import re
import shutil
import time
from concurrent.futures import Executor
from contextlib import contextmanager
from pathlib import Path
from typing import Any, Callable, Iterator

from controllers.errors import ConfigError
from twin import resources
from twin.studies.calibration import FIT_ROWS
from twin.version import provenance
from twin.studies.experiments import EXPERIMENTS, ExperimentResult, design, fixed_overrides
from twin.studies.figures import write_figures
from twin.studies.loop_analysis import write_convergence_figure

ORDER = ["identify", "table1", "step", "resolution", "gain-sweep", "random-path", "ablation", "loop-margins",
         "phase-lag"]


def _atomic_write(path: Path, text: str) -> None:
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(text)
    os.replace(tmp, path)


def _um(v: float | None) -> str:
    return "—" if v is None else f"{v * 1e6:.4g}"


def _nm(v: float | None) -> str:
    return "—" if v is None else f"{v * 1e9:.3g}"


def _ratio(twin: float | None, paper: float | None) -> str:
    if paper is None:
        return "withheld"
    if twin is None:
        return "—"
    return f"{twin / paper:.2f}"


def _table(header: list[str], rows: list[list[str]]) -> list[str]:
    """A Markdown table; every row has the header's number of cells."""
    return (["| " + " | ".join(header) + " |", "|" + " --- |" * len(header)]
            + ["| " + " | ".join(row) + " |" for row in rows] + [""])


def _config(row: dict) -> str:
    return "coil + e-coil" if row["ecoil"] else "coil"


FITTED, VALIDATED, PREDICTED = "fitted", "validated", "predicted (withheld)"


def _table1_status(row: dict) -> str:
    """Which set a Table 1 number belongs to (docs/design.md, Calibration protocol): the 1 Hz coil-only rows are
    fitted, the 5 and 10 Hz coil-only rows validate, the e-coil column is the paper's withheld result."""
    if row["ecoil"]:
        return PREDICTED
    return FITTED if (row["amplitude_m"], row["frequency_hz"]) in FIT_ROWS else VALIDATED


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
    return out + _table(["target (full-length runs at calibration)", "set", "twin", "paper", "ratio"], rows)


def _design(d: dict) -> list[str]:
    return _table(["quantity", "twin", "paper", "ratio", "note"],
                  [[k, f"{v['twin']:.4g}", "—" if v["paper"] is None else f"{v['paper']:g}",
                    "—" if v["paper"] is None else _ratio(v["twin"], v["paper"]), v["note"]] for k, v in d["values"].items()])


def _identify(d: dict) -> list[str]:
    p, tf = d["paper"], d["transfer_function"]
    keys = [("m_kg", "m (kg)"), ("c_N_s_per_m", "c (N s/m)"), ("k_N_per_m", "k (N/m)"),
            ("natural_frequency_hz", "natural frequency (Hz)"), ("fit_percent", "fit (%)")]
    return _table(["quantity", "twin", "paper", "ratio", "set"],
                  [[label, f"{d[k]:.4g}", f"{p[k]:g}", f"{d[k] / p[k]:.3f}", FITTED] for k, label in keys]) + [
        "The plant is not the identified model (head 0.089 kg and the intermediate stage on the flexures' measured "
        "1652.5 N/m, with wires, and the measured force table; docs/design.md, D11): this is the paper's "
        "identification run on it. Its m is the plant's effective mass (the head plus a quarter of the "
        "intermediate stage); the paper's 0.085 kg, which the controller keeps, is below its own actual 0.089 kg.",
        "",
        f"Twin TF = {tf['b0']:.2f} / (s^2 + {tf['a1']:.1f} s + {tf['a0']:.0f}); paper Eq. 5 = 11.76 / "
        f"(s^2 + 108.7 s + 18720). {d['eq5_note']}.", "",
        "The twin's points are the sampled response (encoder over commanded force), so they carry the zero-order "
        "hold's half-sample delay (18 deg at 100 Hz) and the second mode's approach; the curve is the fitted "
        "continuous m, c, k.", "", "![Bode](fig8_bode.png)", ""]


def _table1(d: dict) -> list[str]:
    by_row: dict[tuple[float, float], dict[bool, dict]] = {}
    for r in d["rows"]:
        by_row.setdefault((r["amplitude_m"], r["frequency_hz"]), {})[r["ecoil"]] = r
    rows = []
    for (a, f), runs in by_row.items():
        coil, both = runs.get(False), runs.get(True)
        kp = (coil or both)["kp"]
        coil_cells = (["not run"] * 7 if coil is None else
                      [_um(coil["rmse_m"]), _um(coil["paper_rmse_m"]), _ratio(coil["rmse_m"], coil["paper_rmse_m"]),
                       _um(coil["maxe_m"]), _um(coil["paper_maxe_m"]), _ratio(coil["maxe_m"], coil["paper_maxe_m"]),
                       _table1_status(coil)])
        both_cells = (["not run"] * 5 if both is None else
                      [_um(both["rmse_m"]), "withheld", _um(both["maxe_m"]), "withheld", _table1_status(both)])
        rows.append([f"{a * 1e3:g}", f"{f:g}", f"{kp:g}", *coil_cells, *both_cells])
    header = ["stroke (mm)", "f (Hz)", "Kp", "RMSE coil (um) twin", "paper", "ratio", "MAXE coil (um) twin", "paper",
              "ratio", "coil set", "RMSE coil+e-coil (um) twin", "paper", "MAXE coil+e-coil (um) twin", "paper",
              "e-coil set"]
    spread = "; ".join(
        f"{r['amplitude_m'] * 1e3:g} mm {r['frequency_hz']:g} Hz {r['maxe_range_m'][0] / r['paper_maxe_m']:.2f}-"
        f"{r['maxe_range_m'][1] / r['paper_maxe_m']:.2f}" for r in d["rows"] if not r["ecoil"])
    return _table(header, rows) + [
        f"RMSE/MAXE over [{d['window_start_s']:g}, {d['duration_s']:g}] s, over {d['code_phases']} sines (the RMSE "
        "of all their samples, the median of their MAXE) whose amplitudes, a whole number of encoder counts apart, "
        "spread the turning points' force over one DAC1 code (docs/design.md, Experiments and metrics); the figure "
        "shows the first of them."
        + (f" Coil-only MAXE of a single run over the paper's, min-max over these sines: {spread}." if spread else ""),
        "",
        "![Table 1 errors](fig9_10_table1.png)", ""]


def _step(d: dict) -> list[str]:
    return _table(["configuration", "twin error band (nm)", "paper", "ratio", "set"],
                  [[_config(r), f"+-{_nm(r['error_band_m'])}", f"+-{_nm(r['paper_error_band_m'])}",
                    _ratio(r["error_band_m"], r["paper_error_band_m"]), VALIDATED] for r in d["rows"]]) + [
        f"Band: 99 % of |e| from {d['settled_from_s']:g} s on, the median over {d['code_phases']} steps whose ends "
        "spread the holding force over one DAC1 code (range: "
        + "; ".join(f"{_config(r)} {_nm(r['error_band_range_m'][0])}-{_nm(r['error_band_range_m'][1])} nm"
                    for r in d["rows"]) + "; docs/design.md, Experiments and metrics). The figure shows the "
        "first of them.", "", "![step](fig11_step.png)", ""]


def _resolution(d: dict) -> list[str]:
    return _table(["configuration", "twin resolution (nm)", "paper", "ratio", "set", "twin 10 nm staircase RMSE (nm)"],
                  [[_config(r), _nm(r["resolution_m"]), _nm(r["paper_resolution_m"]),
                    _ratio(r["resolution_m"], r["paper_resolution_m"]), FITTED, _nm(r["rmse_m"])]
                   for r in d["rows"]]) + [
        f"A height counts as resolved when at least half of {d['code_phases']} staircases, whose bases spread the "
        "holding force over one DAC1 code, resolve it; the RMSE is pooled over them, the figure the first staircase. "
        "Staircases resolved, by height: " + "; ".join(_config(r) + " " + ", ".join(
            f"{_nm(h['step_height_m'])} nm {round(h['resolved_fraction'] * d['code_phases'])}" for h in d["heights"]
            if h["ecoil"] == r["ecoil"] and h["step_height_m"] <= 100e-9) for r in d["rows"])
        + f" (of {d['code_phases']}).", "",
        "![resolution](fig12_resolution.png)", ""]


def _gain_sweep(d: dict) -> list[str]:
    best = min(d["rows"], key=lambda r: r["rmse_m"])
    low, high = best["rmse_range_m"]
    alike = [f"{r['gain']:g}" for r in d["rows"] if r is not best and low <= r["rmse_m"] <= high]
    return _table(["A", "twin RMSE (nm)", "range over code phases (nm)", "paper"],
                  [[f"{r['gain']:g}", _nm(r["rmse_m"]), "-".join(_nm(v) for v in r["rmse_range_m"]), "withheld"]
                   for r in d["rows"]]) + [
        f"RMSE: of all samples of {d['code_phases']} staircases whose bases spread the holding force over one DAC1 "
        f"code. Lowest at A = {best['gain']:g} ({_nm(best['rmse_m'])} nm); the values at A = "
        f"{', '.join(alike) or 'none'} lie inside its range over the code phases ({_nm(low)}-{_nm(high)} nm), so "
        f"this study cannot tell them from it. {d['note']}.", "", "![gain sweep](fig13_gain_sweep.png)", ""]


def _random_path(d: dict) -> list[str]:
    return _table(["configuration", "twin RMSE (um)", "twin MAXE (um)", "paper"],
                  [[_config(r), _um(r["rmse_m"]), _um(r["maxe_m"]), "withheld"] for r in d["rows"]]) + [
        f"Path: {d['path']}.", "", "![random path](fig14_random_path.png)", ""]


def _ablation(d: dict) -> list[str]:
    return _table(["force-to-current", "RMSE twin (um)", "paper", "ratio", "MAXE twin (um)", "paper", "ratio", "set"],
                  [["on" if r["force_to_current"] else "off", _um(r["rmse_m"]), _um(r["paper_rmse_m"]),
                    _ratio(r["rmse_m"], r["paper_rmse_m"]), _um(r["maxe_m"]), _um(r["paper_maxe_m"]),
                    _ratio(r["maxe_m"], r["paper_maxe_m"]), FITTED] for r in d["rows"]]) + ["![ablation](fig6b_ablation.png)", ""]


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
    return _table(["f (Hz)", "stroke (mm)", "coil RMSE twin (%)", "paper", "coil MAXE twin (%)", "paper",
                   "coil+e-coil RMSE twin (%)", "paper", "coil+e-coil MAXE twin (%)", "paper"], out) + [
        "Improvement over Yang et al. (2022), 100 (1 - twin / Yang); Yang's errors follow from the paper's Table 1 "
        "coil-only values and Table 3's coil column.", ""]


def _table2(results: dict) -> list[str]:
    resolution = next((r["resolution_m"] for r in results["resolution"]["rows"] if r["ecoil"]), None)
    fn = results["identify"]["natural_frequency_hz"]
    stroke_mm = 10.0
    share = "—" if resolution is None else f"{resolution / (stroke_mm * 1e-3) * 100:.4f}"
    return _table(["reference", "stroke (mm)", "resolution (nm)", "percentage of stroke (%)", "natural frequency (Hz)"],
                  [["this work (paper)", "10", "10", "0.0001", "22.45"],
                   ["this work (twin)", f"{stroke_mm:g}", _nm(resolution), share, f"{fn:.2f}"]])


def _opt(v: float | None, fmt: str) -> str:
    return "—" if v is None else format(v, fmt)


def _loop_margins(d: dict) -> list[str]:
    return _table(["Kp", "configuration", "phase margin (deg)", "gain margin (dB)", "peak abs(S)", "bandwidth (Hz)",
                   "model: PM / GM / peak abs(S)"],
                  [[f"{r['kp']:g}", _config(r), _opt(r["phase_margin_deg"], ".1f"), _opt(r["gain_margin_db"], ".1f"),
                    f"{r['sensitivity_peak']:.2f}", _opt(r["bandwidth_hz"], ".0f"),
                    f"{_opt(r['analytic']['phase_margin_deg'], '.1f')} / {_opt(r['analytic']['gain_margin_db'], '.1f')}"
                    f" / {r['analytic']['sensitivity_peak']:.2f}"] for r in d["rows"]]) + [
        "Measured with a multisine at the plant input (`twin analyze loop`); the model is the controller's "
        "analytic discrete loop. Bandwidth: first frequency where abs(S) reaches -3 dB.", ""]


def _phase_lag(d: dict) -> list[str]:
    by_ref: dict[str, dict[str, dict]] = {}
    for r in d["rows"]:
        by_ref.setdefault(r["reference"], {})[r["controller"]] = r
    rows = []
    for ref, rs in by_ref.items():
        pid, zp, ilc = rs["pid"], rs["zpetc"], rs["ilc"]
        rows.append([ref, f"{pid['kp']:g}", _nm(pid["rmse_m"]), _nm(pid["maxe_m"]), _nm(zp["rmse_m"]), _nm(zp["maxe_m"]),
                     _nm(ilc["rmse_m"]), _nm(ilc["maxe_m"]), f"{pid['rmse_m'] / ilc['rmse_m']:.1f}"])
    return _table(["reference", "Kp", "PID RMSE (nm)", "MAXE", "ZPETC RMSE (nm)", "MAXE", "ILC RMSE (nm)", "MAXE",
                   "PID / ILC"], rows) + [
        f"E-coil on; RMSE/MAXE over [{d['window_start_s']:g}, {d['duration_s']:g}] s; ILC after up to {d['trials']} "
        "trials (its last one).", "", "![ILC convergence](fig_phase_lag_ilc.png)", ""]


SECTIONS = [
    ("design", "Design equations (Sec. 2.1-2.3)", _design),
    ("identify", "System identification (Sec. 4.1, Fig. 8)", _identify),
    ("table1", "Table 1: sinusoidal tracking (Sec. 4.2, Figs. 9-10)", _table1),
    ("step", "5 mm step as a 0.0625 m/s ramp (Sec. 4.3, Fig. 11)", _step),
    ("resolution", "Resolution (Sec. 4.4, Fig. 12)", _resolution),
    ("gain-sweep", "Amplification factor A (Sec. 4.4, Fig. 13)", _gain_sweep),
    ("random-path", "Random path (Sec. 4.5, Fig. 14)", _random_path),
    ("ablation", "Force-to-current ablation (Sec. 3.2, Fig. 6b): 2.5 mm, 1 Hz, e-coil on", _ablation),
    ("loop-margins", "Beyond the paper: loop margins of the paper's PID configurations", _loop_margins),
    ("phase-lag", "Beyond the paper: automatic phase-lag compensation (Sec. 5.3's future work)", _phase_lag),
]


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
    done = sum(1 for name in ORDER if results.get(name))
    out = ["# Twin vs paper: reproduction report", "",
           f"stage twin {prov.get('version', '?')}, commit {prov.get('commit') or 'unknown'}; seed "
           f"{results.get('seed', 0)} (every run's noise).", ""]
    if done < len(ORDER):
        out += [f"**Incomplete**: {done} of {len(ORDER)} experiments finished; the others show \"not run\".", ""]
    out += [f"{'Quick' if quick else 'Full'} run, {elapsed_s:.0f} s. {_parameters_line(results)}; ratio = twin / "
           "paper; \"withheld\" = the paper withholds the number. No run here uses a ramp-in (`--ramp-in`): the references "
           "start as the paper's do (the sines at full speed from rest, the step's ramp at 0.0625 m/s, the random "
           "path with its own 0.5 s fade-in); each metrics window excludes the start-up, and each figure shows the "
           "start-up apart from the window.", ""]
    out += ["## Calibration: fit set, validation set, predictions", "",
            "Each compared number is marked: **fitted** (the calibration saw it), **validated** (it never did) or "
            "**predicted** (the paper withholds it; the twin's number is its prediction).", ""] + _calibration_summary()
    for key, title, render in SECTIONS:
        out += [f"## {title}", ""] + (render(results[key]) if results.get(key) else ["not run", ""])
    out += ["## Table 2: comparison with previous works (this work's row)", ""]
    out += _table2(results) if results.get("resolution") and results.get("identify") else ["not run", ""]
    out += ["## Table 3: sinusoidal tracking against Yang et al. (2022)", ""]
    out += _table3(results["table1"]) if results.get("table1") else ["not run", ""]
    return "\n".join(out)


def render_section(name: str, data: dict) -> str:
    """One experiment's section of the report (``twin experiment NAME --out DIR`` writes it as NAME.md)."""
    key, title, render = next(sec for sec in SECTIONS if sec[0] == name)
    return "\n".join([f"## {title}", ""] + render(data))


def write_experiment(result: ExperimentResult, out_dir: Path, *, svg: bool = False) -> list[Path]:
    """``NAME.json``, ``NAME.md`` and the figures of one experiment in ``out_dir``; returns the files written."""
    out_dir.mkdir(parents=True, exist_ok=True)
    data = {"provenance": provenance(), **result.data}
    paths = [out_dir / f"{result.name}.json", out_dir / f"{result.name}.md"]
    _atomic_write(paths[0], json.dumps(data, indent=1))
    _atomic_write(paths[1], render_section(result.name, result.data) + "\n")
    return paths + write_figures(result.name, result, out_dir, svg=svg)


def reproduce(out_dir: Path, *, quick: bool, workers: int | None = None, executor: Executor | None = None,
              progress_enabled: bool = True, overrides: dict[str, Any] | None = None, seed: int = 0,
              svg: bool = False, on_result: Callable[[ExperimentResult], None] | None = None) -> dict:
    """Run every experiment into ``DIR.partial``, then put it in place of ``out_dir``; returns the results.

    ``executor`` (e.g. a Dask cluster's) runs every sweep instead of a local pool of ``workers``;
    ``overrides`` (dotted parameter keys) apply to every experiment that uses them (``overrides_not_applied``
    in the results lists the others); ``seed`` seeds every run's noise; ``svg`` adds SVG figures to the PNGs;
    ``on_result`` sees each experiment's result as it finishes (the CLI streams it to Rerun). A folder that
    holds other files than a report's, or one another reproduce is writing, is a ``ConfigError``.
    """
    from twin.progress import Progress
    out_dir = Path(out_dir).resolve()  # "." or "x/.." has no name to build DIR.partial and the lock from
    overrides = dict(overrides or {})
    with _locked(out_dir) as staging:
        start = time.monotonic()
        results: dict[str, Any] = {
            "provenance": provenance(), "quick": quick, "seed": seed, "overrides": overrides,
            "overrides_not_applied": {n: list(f) for n in ORDER if (f := fixed_overrides(n, overrides))},
            "design": design().data}

        def flush() -> None:
            _atomic_write(staging / "results.json", json.dumps(results, indent=1))
            _atomic_write(staging / "report.md", render_markdown(results, quick=quick,
                                                                 elapsed_s=time.monotonic() - start))

        flush()
        for i, name in enumerate(ORDER, start=1):
            label = f"reproduce [{i}/{len(ORDER)}] {name}"
            applied = {k: v for k, v in overrides.items() if k not in results["overrides_not_applied"].get(name, [])}
            result = EXPERIMENTS[name](quick=quick, workers=workers, executor=executor, overrides=applied, seed=seed,
                                       progress=Progress(label, enabled=progress_enabled))
            results[name] = result.data
            write_figures(name, result, staging, svg=svg)
            if name == "phase-lag":
                for suffix in (".png", ".svg") if svg else (".png",):
                    write_convergence_figure(result.data, staging / f"fig_phase_lag_ilc{suffix}")
            flush()
            if on_result is not None:
                on_result(result)
        _swap_in(staging, out_dir)
    return results


def staging_folder(out_dir: Path) -> Path:
    """Where ``reproduce`` builds the report for ``out_dir`` (and leaves the finished experiments if interrupted)."""
    return out_dir.with_name(out_dir.name + ".partial")


_REPORT_FILES = re.compile(r"(report\.md|results\.json)(\.tmp)?|fig[\w.-]*\.(png|svg)")  # what reproduce writes


def check_report_folder(out_dir: Path) -> None:
    """Refuse an ``out_dir`` that is a file or holds files a reproduce did not write (it replaces the folder)."""
    if out_dir.exists() and not out_dir.is_dir():
        raise ConfigError(f"--out {out_dir} is a file; give a folder for the report")
    here = Path.cwd().resolve()
    if out_dir.resolve() in (here, *here.parents):
        raise ConfigError(f"--out {out_dir} is the current folder or holds it, which a complete reproduce would "
                          "replace; give a new folder, e.g. --out report")
    if out_dir.is_dir():
        foreign = sorted(p.name for p in out_dir.iterdir() if not (p.is_file() and _REPORT_FILES.fullmatch(p.name)))
        if foreign:
            raise ConfigError(f"--out {out_dir} holds {', '.join(foreign[:3])}{', ...' if len(foreign) > 3 else ''}, "
                              "which twin reproduce did not write; a complete reproduce replaces the whole folder: "
                              "give an empty or new folder")


@contextmanager
def _locked(out_dir: Path) -> Iterator[Path]:
    """Hold the lock of ``out_dir`` and yield an empty staging folder; refuse a folder that is not a report's."""
    check_report_folder(out_dir)  # before the lock file is written beside it; again under the lock, below
    try:
        out_dir.parent.mkdir(parents=True, exist_ok=True)
        lock = open(out_dir.with_name(f".{out_dir.name}.lock"), "a")
    except OSError as exc:
        raise ConfigError(f"--out {out_dir}: cannot write there ({exc.strerror})") from None
    with lock:
        try:  # a POSIX record lock: released when this process ends, however it ends, and not held by its
            fcntl.lockf(lock, fcntl.LOCK_EX | fcntl.LOCK_NB)  # forked workers (flock's would outlive it there)
        except (BlockingIOError, PermissionError):
            raise ConfigError(f"another twin reproduce is writing {out_dir}; wait for it to finish or give "
                              "another --out") from None
        previous = _previous(out_dir)
        if not out_dir.exists() and previous.is_dir():  # a swap interrupted between its two renames
            previous.rename(out_dir)
        check_report_folder(out_dir)
        staging = staging_folder(out_dir)
        shutil.rmtree(staging, ignore_errors=True)  # what an earlier interrupted reproduce left
        staging.mkdir()
        yield staging


def _previous(out_dir: Path) -> Path:
    return out_dir.with_name(f".{out_dir.name}.previous")


def _swap_in(staging: Path, out_dir: Path) -> None:
    """Put the complete ``staging`` folder in place of ``out_dir``: at every instant one complete report exists
    (``out_dir``, or between the two renames its previous version, which ``_locked`` restores)."""
    previous = _previous(out_dir)
    shutil.rmtree(previous, ignore_errors=True)
    if out_dir.exists():
        out_dir.rename(previous)
    staging.rename(out_dir)
    shutil.rmtree(previous, ignore_errors=True)
