"""The 5 mm step as a 0.0625 m/s ramp (Sec. 4.3, Fig. 11): the error band (m), the half-width that holds 99 %
of the error samples from 0.5 s after the ramp to the end (the "main error band" of Fig. 11), the median over
steps whose ends spread the holding force over one DAC1 code (``code_phase_offsets``). Validation set.
"""
from __future__ import annotations

import numpy as np

from twin.experiments.catalog import VALIDATED, Context, Experiment, register
from twin.experiments.panels import CONFIG_COLOR, WINDOW_SHADE, config_label, finish, symmetric_limits, window
from twin.experiments.phases import config_name, first, median_range, over_phases, phase_count, phase_label
from twin.experiments.result import ExperimentResult
from twin.experiments.sections import config, nm, ratio, table
from twin.sim.loop import Trace
from twin.sim.scenario import Scenario
from twin.sim.trajectories import Step
from twin.viz.plots import new_figure, settings_caption

PAPER_BAND_M = {False: 50e-9, True: 10e-9}  # Sec. 4.3, Fig. 11


def error_band(trace: Trace, start_s: float, fraction: float = 0.99) -> float:
    """Half-width (m) holding ``fraction`` of |e| samples after ``start_s``."""
    e = trace.error_m[trace.t_s >= start_s]
    return float(np.quantile(np.abs(e), fraction))


def run(context: Context) -> ExperimentResult:
    duration = 1.5 if context.quick else 3.0
    settle = Step().ramp_end_s + 0.5  # the paper's 5 mm at 0.0625 m/s; the offsets shorten it by < 1 um
    ov = context.overrides_key()

    def ramp(ec: bool, j: int, offset: float) -> Scenario:
        return Scenario(Step(height=Step().height - offset), duration, ecoil=ec, seed=context.seed, kp=context.kp,
                        transient_s=settle, overrides=ov, label=phase_label(f"step {config_name(ec)}", j))

    rows: list[dict] = []
    result = ExperimentResult("step", {"rows": rows, "settled_from_s": settle, "duration_s": duration,
                                       "code_phases": phase_count(context)})
    for ec, runs in over_phases([False, True], ramp, context):
        bands = [error_band(r.trace, settle) for _, r in runs]
        band, band_range = median_range(bands)
        result.phase_values.update({(len(rows), "error_band_m"): bands,
                                    (len(rows), "rmse_m"): [r.rmse for _, r in runs],
                                    (len(rows), "maxe_m"): [r.maxe for _, r in runs]})
        label, shown = first(runs)
        rows.append({"ecoil": ec, "error_band_m": band, "error_band_range_m": band_range,
                     "rmse_m": shown.rmse, "maxe_m": shown.maxe, "paper_error_band_m": PAPER_BAND_M[ec],
                     "overspeed_samples": sum(e.samples for e in shown.events if e.kind == "encoder_overspeed")})
        result.keep(label, shown)
    return result


def render(d: dict) -> list[str]:
    return table(["configuration", "twin error band (nm)", "paper", "ratio", "set"],
                 [[config(r), f"+-{nm(r['error_band_m'])}", f"+-{nm(r['paper_error_band_m'])}",
                   ratio(r["error_band_m"], r["paper_error_band_m"]), VALIDATED] for r in d["rows"]]) + [
        f"Band: 99 % of |e| from {d['settled_from_s']:g} s on, the median over {d['code_phases']} steps whose ends "
        "spread the holding force over one DAC1 code (range: "
        + "; ".join(f"{config(r)} {nm(r['error_band_range_m'][0])}-{nm(r['error_band_range_m'][1])} nm"
                    for r in d["rows"]) + "; docs/design.md, Experiments and metrics). The figure shows the "
        "first of them.", "", "![step](fig11_step.png)", ""]


def draw(result: ExperimentResult, status: str | None = None) -> dict[str, object]:
    """Fig. 11: position, the whole run's error and the band window with the twin's and the paper's bands."""
    caption = settings_caption(list(result.settings.values()), status)
    data, settle = result.data, result.data["settled_from_s"]
    fig = new_figure((9, 8.2))
    a1, a2, a3 = fig.subplots(3, 1)
    shown = next(iter(result.traces.values()))
    a1.plot(shown.t_s, shown.reference_m * 1e3, "k--", lw=1, label="reference r (0.0625 m/s ramp)")
    peaks = []
    for (label, tr), row in zip(result.traces.items(), data["rows"]):
        st = result.settings[label]
        color = CONFIG_COLOR[st["ecoil"]]
        inside = window(tr, settle)
        a1.plot(tr.t_s, tr.measured_m * 1e3, lw=0.8, color=color, label=f"measured, {config_label(st)}")
        a2.plot(tr.t_s, tr.error_m * 1e6, lw=0.6, color=color, label=config_label(st))
        a3.plot(tr.t_s[inside], tr.error_m[inside] * 1e9, lw=0.6, color=color)
        band, paper = row["error_band_m"] * 1e9, row["paper_error_band_m"] * 1e9
        for sign in (1, -1):
            a3.axhline(sign * band, color=color, lw=1.2, label=f"twin band {config_label(st)}: +-{band:.3g} nm"
                       if sign > 0 else None)
            a3.axhline(sign * paper, color=color, lw=1.0, ls="--",
                       label=f"paper band {config_label(st)}: +-{paper:g} nm" if sign > 0 else None)
        peaks += [float(np.max(np.abs(tr.error_m[inside]))), row["paper_error_band_m"]]
    a2.axvspan(settle, data["duration_s"], **WINDOW_SHADE, label="band window")
    symmetric_limits(a3, *peaks, scale=1e9)
    a1.set_ylabel("position (mm)")
    a2.set_ylabel("e (um)")
    a3.set_ylabel("e (nm)")
    a3.set_xlabel("t (s)")
    a2.set_title("whole run: the ramp's start and end set this scale", fontsize=8)
    a3.set_title(f"band window [{settle:g}, {data['duration_s']:g}] s, the first of {data['code_phases']} code "
                 "phases (nothing clipped); the twin's band holds 99 % of |e|, median over the phases", fontsize=8)
    for ax in (a1, a2):
        ax.legend(fontsize=7, loc="best")
    a3.legend(fontsize=7, loc="upper right", ncol=2)
    finish(fig, "Fig. 11: the 5 mm step as a 0.0625 m/s ramp", caption)
    return {"fig11_step": fig}


EXPERIMENT = register(Experiment(
    "step", "The 5 mm step as a 0.0625 m/s ramp: the 99 % error band after settling (Sec. 4.3, Fig. 11)",
    run, order=30, title="5 mm step as a 0.0625 m/s ramp (Sec. 4.3, Fig. 11)", render=render, draw=draw,
    sweeping=True, role=lambda row: VALIDATED))
