"""Table 1 (Sec. 4.2, Figs. 9-10): sines 0.5-5 mm at 1-10 Hz, RMSE/MAXE (m) of e = y - r after the first
second (the integrator's start-up), the paper's Kp per frequency, with and without the electronic coil.

Each number is taken over sines whose amplitudes, reduced by whole encoder counts, spread the turning points'
force over one DAC1 code (``code_phase_offsets``): the RMSE pooled over their windows, the MAXE their median;
``rmse_range_m`` and ``maxe_range_m`` give their min-max. Calibration roles: the 1 Hz coil-only rows are
fitted, the 5 and 10 Hz coil-only rows validate, the e-coil column is the paper's withheld result.
"""
from __future__ import annotations

import numpy as np

from controllers.errors import ConfigError
from twin.experiments.catalog import FITTED, PREDICTED, VALIDATED, Context, Experiment, register
from twin.experiments.panels import (CONFIG_COLOR, WINDOW_SHADE, config_label, finish, maxe_interval, row_of,
                                    symmetric_limits, window)
from twin.experiments.phases import config_name, first, median_range, over_phases, phase_count, phase_label, pooled_range
from twin.experiments.result import ExperimentResult
from twin.experiments.sections import ratio, table, um
from twin.sim.scenario import Scenario
from twin.sim.trajectories import Sine
from twin.viz.plots import error_scale, new_figure, settings_caption

ROWS = [(0.5e-3, 1.0), (0.5e-3, 5.0), (0.5e-3, 10.0), (1.0e-3, 1.0), (2.5e-3, 1.0), (5.0e-3, 1.0)]
PAPER_COIL_ONLY_UM = {(0.5e-3, 1.0): (0.119, 0.394), (0.5e-3, 5.0): (0.280, 0.547),
                      (0.5e-3, 10.0): (1.280, 2.010), (1.0e-3, 1.0): (0.166, 0.555),
                      (2.5e-3, 1.0): (0.357, 0.889), (5.0e-3, 1.0): (0.732, 1.700)}
FIT_ROWS = [(a, f) for a, f in ROWS if f == 1.0]
VALIDATION_ROWS = [(a, f) for a, f in ROWS if f != 1.0]
PAPER_KP_BY_FREQUENCY_HZ = {1.0: 15.0, 5.0: 125.0, 10.0: 175.0}  # Sec. 4.2
PAPER_KP = "it uses the paper's Kp per sine frequency (15 at 1 Hz, 125 at 5 Hz, 175 at 10 Hz; Sec. 4.2)"


def paper_kp(frequency_hz: float) -> float:
    """Kp the paper used for a sine of this frequency (15 at 1 Hz, 125 at 5 Hz, 175 at 10 Hz, Sec. 4.2).

    Between the listed frequencies the next higher listed value applies; beyond 10 Hz, 175.
    """
    for f in sorted(PAPER_KP_BY_FREQUENCY_HZ):
        if frequency_hz <= f + 1e-9:
            return PAPER_KP_BY_FREQUENCY_HZ[f]
    return PAPER_KP_BY_FREQUENCY_HZ[max(PAPER_KP_BY_FREQUENCY_HZ)]


def run(context: Context, *, rows: list[tuple[float, float]] | None = None,
        ecoil: tuple[bool, ...] = (False, True)) -> ExperimentResult:
    """Table 1's rows ((amplitude m, frequency Hz), default all six) in the configurations ``ecoil``."""
    rows = ROWS if rows is None else list(rows)
    unknown = [row for row in rows if row not in PAPER_COIL_ONLY_UM]
    if unknown or not rows:
        raise ConfigError(f"table1 rows must be among Table 1's (amplitude m, frequency Hz) {ROWS}, got "
                          f"{unknown or 'none'}")
    duration = 2.0 if context.quick else 5.0
    ov = context.overrides_key()

    def sine(row: tuple[float, float, bool], j: int, offset: float) -> Scenario:
        a, f, ec = row
        return Scenario(Sine(amplitude=a - offset, frequency=f), duration, ecoil=ec, seed=context.seed,
                        kp=paper_kp(f), transient_s=1.0, overrides=ov,
                        label=phase_label(f"{a * 1e3:g} mm {f:g} Hz {config_name(ec)}", j))

    out_rows: list[dict] = []
    result = ExperimentResult("table1", {"rows": out_rows, "duration_s": duration, "window_start_s": 1.0,
                                         "code_phases": phase_count(context)})
    for (a, f, ec), runs in over_phases([(a, f, ec) for a, f in rows for ec in ecoil], sine, context):
        rmse, rmse_range = pooled_range([r.rmse for _, r in runs])
        maxe, maxe_range = median_range([r.maxe for _, r in runs])
        paper = PAPER_COIL_ONLY_UM[(a, f)]
        out_rows.append({"amplitude_m": a, "frequency_hz": f, "ecoil": ec, "kp": runs[0][0].kp,
                         "rmse_m": rmse, "maxe_m": maxe, "rmse_range_m": rmse_range, "maxe_range_m": maxe_range,
                         "paper_rmse_m": None if ec else paper[0] * 1e-6,
                         "paper_maxe_m": None if ec else paper[1] * 1e-6})
        result.keep(*first(runs))
        result.phase_values.update({(len(out_rows) - 1, "rmse_m"): [r.rmse for _, r in runs],
                                    (len(out_rows) - 1, "maxe_m"): [r.maxe for _, r in runs]})
    return result


def role(row: dict) -> str:
    """A row's place in the calibration (docs/design.md, Calibration protocol)."""
    if row["ecoil"]:
        return PREDICTED
    return FITTED if (row["amplitude_m"], row["frequency_hz"]) in FIT_ROWS else VALIDATED


def render(d: dict) -> list[str]:
    by_row: dict[tuple[float, float], dict[bool, dict]] = {}
    for r in d["rows"]:
        by_row.setdefault((r["amplitude_m"], r["frequency_hz"]), {})[r["ecoil"]] = r
    rows = []
    for (a, f), runs in by_row.items():
        coil, both = runs.get(False), runs.get(True)
        kp = (coil or both)["kp"]
        coil_cells = (["not run"] * 7 if coil is None else
                      [um(coil["rmse_m"]), um(coil["paper_rmse_m"]), ratio(coil["rmse_m"], coil["paper_rmse_m"]),
                       um(coil["maxe_m"]), um(coil["paper_maxe_m"]), ratio(coil["maxe_m"], coil["paper_maxe_m"]),
                       role(coil)])
        both_cells = (["not run"] * 5 if both is None else
                      [um(both["rmse_m"]), "withheld", um(both["maxe_m"]), "withheld", role(both)])
        rows.append([f"{a * 1e3:g}", f"{f:g}", f"{kp:g}", *coil_cells, *both_cells])
    header = ["stroke (mm)", "f (Hz)", "Kp", "RMSE coil (um) twin", "paper", "ratio", "MAXE coil (um) twin", "paper",
              "ratio", "coil set", "RMSE coil+e-coil (um) twin", "paper", "MAXE coil+e-coil (um) twin", "paper",
              "e-coil set"]
    spread = "; ".join(
        f"{r['amplitude_m'] * 1e3:g} mm {r['frequency_hz']:g} Hz {r['maxe_range_m'][0] / r['paper_maxe_m']:.2f}-"
        f"{r['maxe_range_m'][1] / r['paper_maxe_m']:.2f}" for r in d["rows"] if not r["ecoil"])
    return table(header, rows) + [
        f"RMSE/MAXE over [{d['window_start_s']:g}, {d['duration_s']:g}] s, over {d['code_phases']} sines (the RMSE "
        "of all their samples, the median of their MAXE) whose amplitudes, a whole number of encoder counts apart, "
        "spread the turning points' force over one DAC1 code (docs/design.md, Experiments and metrics); the figure "
        "shows the first of them."
        + (f" Coil-only MAXE of a single run over the paper's, min-max over these sines: {spread}." if spread else ""),
        "",
        "![Table 1 errors](fig9_10_table1.png)", ""]


def draw(result: ExperimentResult, status: str | None = None) -> dict[str, object]:
    """Figs. 9-10: each row's whole run and its metrics window, coil and coil + e-coil in one panel."""
    caption = settings_caption(list(result.settings.values()), status)
    data, start = result.data, result.data["window_start_s"]
    rows: dict[tuple[float, float], list[str]] = {}
    for label, st in result.settings.items():
        rows.setdefault((st["trajectory"]["amplitude"], st["trajectory"]["frequency"]), []).append(label)
    paper = {row: maxe_um * 1e-6 for row, (_, maxe_um) in PAPER_COIL_ONLY_UM.items()}
    fig = new_figure((11.5, 2.05 * len(rows) + 1.0))
    axes = fig.subplots(len(rows), 2, gridspec_kw={"width_ratios": [1, 2.4]}, squeeze=False)
    for (left, right), ((amp, freq), labels) in zip(axes, rows.items()):
        inside = {lab: window(result.traces[lab], start) for lab in labels}
        win_peak = max(np.max(np.abs(result.traces[lab].error_m[inside[lab]])) for lab in labels)
        scale, unit = error_scale(np.array([win_peak, paper[(amp, freq)]]))
        for lab in labels:
            tr, st = result.traces[lab], result.settings[lab]
            color = CONFIG_COLOR[st["ecoil"]]
            left.plot(tr.t_s, tr.error_m * 1e6, lw=0.6, color=color)
            right.plot(tr.t_s[inside[lab]], tr.error_m[inside[lab]] * scale, lw=0.6, color=color,
                       label=f"{config_label(st)}: RMSE {st['rmse_m'] * scale:.4g}, MAXE {st['maxe_m'] * scale:.4g} {unit}")
        left.axvspan(start, data["duration_s"], **WINDOW_SHADE)
        left.set_ylabel("e (um)")
        kp = result.settings[labels[0]]["kp"]
        left.set_title(f"{amp * 1e3:g} mm, {freq:g} Hz, Kp {kp:g}: whole run", fontsize=8)
        p = paper[(amp, freq)]
        bands = [maxe_interval(right, row_of(data["rows"], amplitude_m=amp, frequency_hz=freq, ecoil=st["ecoil"]),
                               scale, CONFIG_COLOR[st["ecoil"]], config_label(st))
                 for st in (result.settings[lab] for lab in labels)]
        right.axhline(p * scale, color="k", ls="--", lw=0.8, label=f"paper MAXE, coil: +-{p * scale:.4g} {unit}")
        right.axhline(-p * scale, color="k", ls="--", lw=0.8)
        symmetric_limits(right, win_peak, p, *bands, scale=scale)
        right.set_ylabel(f"e ({unit})")
        right.set_title(f"metrics window [{start:g}, {data['duration_s']:g}] s (shaded on the left)", fontsize=8)
        right.legend(fontsize=6.5, loc="upper right", ncol=3)
    axes[-1][0].set_xlabel("t (s)")
    axes[-1][1].set_xlabel("t (s)")
    finish(fig, "Figs. 9-10: tracking error of the Table 1 sines, coil (blue) vs coil + e-coil (orange); the first "
                f"of {data['code_phases']} code phases (the table's numbers: RMSE pooled, MAXE median)", caption)
    return {"fig9_10_table1": fig}


EXPERIMENT = register(Experiment(
    "table1", "Table 1: sines 0.5-5 mm at 1-10 Hz, RMSE/MAXE after 1 s, coil vs coil + e-coil (Sec. 4.2, Figs. 9-10)",
    run, order=20, title="Table 1: sinusoidal tracking (Sec. 4.2, Figs. 9-10)", render=render, draw=draw,
    fixed={"control.kp": PAPER_KP + "; for another Kp run 'twin run sine --kp ...'"}, sweeping=True, role=role))
