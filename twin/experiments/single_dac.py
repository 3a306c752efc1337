"""A higher-resolution single DAC instead of the e-coil (Sec. 2.3: 18-20 bit DACs "can suffer from INL and DNL
noise up to four LSBs, which can make them perform worse than lower-resolution DACs"): DAC1 at 16/18/20 bits
with INL (bow, peak) = DNL (rms per code) = 0, 1 or 4 LSB, no e-coil, several seeded DNL realisations, against
the paper's 16-bit DAC + e-coil: the resolution (m) and Table 1's 0.5 mm 1 Hz row (RMSE, MAXE in m).
"""
from __future__ import annotations

import numpy as np

from twin.experiments.catalog import PREDICTED, Context, Experiment, register
from twin.experiments.claims import Cell, measure, resolution_text
from twin.experiments.panels import CONFIG_COLOR, finish
from twin.experiments.phases import pooled_range
from twin.experiments.result import ExperimentResult
from twin.experiments.sections import nm, table
from twin.experiments.table1 import PAPER_KP
from twin.viz.plots import new_figure

BITS, QUICK_BITS = (16, 18, 20), (16, 20)
LEVELS_LSB, QUICK_LEVELS_LSB = (0.0, 1.0, 4.0), (0.0, 4.0)
REALISATIONS, QUICK_REALISATIONS = 3, 2  # seeds per cell: each draws its own DNL (and noise)
PHASES = 4  # code phases per realisation: the realisations spread the answer too
HEIGHTS_M, QUICK_HEIGHTS_M = (10e-9, 20e-9, 50e-9), (10e-9, 50e-9)
SINE = (0.5e-3, 1.0)  # Table 1's first row


def run(context: Context) -> ExperimentResult:
    quick = context.quick
    seeds = [context.seed + k for k in range(QUICK_REALISATIONS if quick else REALISATIONS)]
    designs = [(b, lsb, False) for b in (QUICK_BITS if quick else BITS) for lsb in (QUICK_LEVELS_LSB if quick
                                                                                   else LEVELS_LSB)]
    designs.append((16, 0.0, True))  # the paper's: 16-bit DACs + the e-coil
    heights = QUICK_HEIGHTS_M if quick else HEIGHTS_M
    cells = {(b, lsb, ec, s): Cell(f"{b} bit {lsb:g} LSB {'coil+ecoil' if ec else 'coil'} seed {s}",
                                   {"dac.bits": b, "dac.inl_lsb": lsb, "dac.dnl_lsb": lsb}, ec, seed=s)
             for b, lsb, ec in designs for s in seeds}
    measured = measure(list(cells.values()), context, heights=heights, sines=(SINE,), count=PHASES)
    rows = []
    for b, lsb, ec in designs:
        m = [measured[cells[(b, lsb, ec, s)].name] for s in seeds]
        resolutions = [x["resolution_m"] for x in m]
        known = [r for r in resolutions if r is not None]
        sine = [x["sines"][SINE] for x in m]
        rows.append({"bits": b, "inl_lsb": lsb, "dnl_lsb": lsb, "ecoil": ec,
                     "resolution_m": float(np.median(known)) if len(known) > len(resolutions) / 2 else None,
                     "resolution_by_seed_m": resolutions,
                     "rmse_10nm_m": pooled_range([x["rmse_m"] for x in m])[0],
                     "rmse_10nm_range_m": [min(x["rmse_range_m"][0] for x in m), max(x["rmse_range_m"][1] for x in m)],
                     "sine_rmse_m": pooled_range([x["rmse_m"] for x in sine])[0],
                     "sine_rmse_range_m": [min(x["rmse_range_m"][0] for x in sine), max(x["rmse_range_m"][1] for x in sine)],
                     "sine_maxe_m": float(np.median([x["maxe_m"] for x in sine])),
                     "sine_maxe_range_m": [min(x["maxe_range_m"][0] for x in sine), max(x["maxe_range_m"][1] for x in sine)]})
    return ExperimentResult("single-dac", {"rows": rows, "heights_m": list(heights), "seeds": seeds,
                                           "code_phases": PHASES, "sine": list(SINE)})


def _verdict(d: dict) -> str:
    base = next(r for r in d["rows"] if r["ecoil"])
    name = lambda r: f"{r['bits']} bit {r['inl_lsb']:g} LSB"  # noqa: E731
    better = [r for r in d["rows"] if not r["ecoil"] and r["sine_rmse_m"] < base["sine_rmse_range_m"][0]
              and (r["resolution_m"] or 1) <= (base["resolution_m"] or 1)]
    worse = [name(r) for r in d["rows"] if not r["ecoil"]
             and ((r["resolution_m"] or 1) > (base["resolution_m"] or 1) or r["sine_rmse_m"] > base["sine_rmse_range_m"][1])]
    return (f"against the 16-bit DAC + e-coil (resolution {resolution_text(base['resolution_m'], tuple(d['heights_m']))}"
            f" nm, 0.5 mm 1 Hz RMSE {nm(base['sine_rmse_m'])} nm, range {nm(base['sine_rmse_range_m'][0])}-"
            f"{nm(base['sine_rmse_range_m'][1])} nm over {len(d['seeds'])} seeds x {d['code_phases']} code phases), "
            f"a single DAC is worse at {', '.join(worse) or 'none'}; better on both at "
            f"{', '.join(name(r) for r in better) or 'none'}")


def render(d: dict) -> list[str]:
    hs = tuple(d["heights_m"])
    return [f"Answer: {_verdict(d)}. Predicted (the paper states the claim, measures no single DAC).", ""] + table(
        ["DAC1 bits", "INL = DNL (LSB)", "e-coil", "resolution (nm)", "per seed (nm)", "10 nm RMSE (nm)",
         "0.5 mm 1 Hz RMSE (nm)", "range", "MAXE (nm)", "range"],
        [[str(r["bits"]), f"{r['inl_lsb']:g}", "yes" if r["ecoil"] else "no", resolution_text(r["resolution_m"], hs),
          ", ".join(resolution_text(v, hs) for v in r["resolution_by_seed_m"]), nm(r["rmse_10nm_m"]),
          nm(r["sine_rmse_m"]), "-".join(nm(v) for v in r["sine_rmse_range_m"]), nm(r["sine_maxe_m"]),
          "-".join(nm(v) for v in r["sine_maxe_range_m"])] for r in d["rows"]]) + [
        f"INL: a bow peaking at mid-scale; DNL: a normal error per code (rms), drawn from each run's seed "
        f"({', '.join(map(str, d['seeds']))}). Each seed runs {d['code_phases']} code phases; a resolution is the "
        "median over the seeds.", "", "![single DAC](fig_single_dac.png)", ""]


def draw(result: ExperimentResult, status: str | None = None) -> dict[str, object]:
    """Table 1's 0.5 mm 1 Hz RMSE and the 10 nm staircase RMSE against INL/DNL, one line per DAC1 resolution, the
    16-bit + e-coil band across."""
    d = result.data
    fig = new_figure((10, 4.2))
    axes = fig.subplots(1, 2)
    base = next(r for r in d["rows"] if r["ecoil"])
    for ax, key, what in ((axes[0], "sine", "0.5 mm 1 Hz sine RMSE (nm)"), (axes[1], "rmse_10nm", "10 nm staircase RMSE (nm)")):
        value, band = (f"{key}_rmse_m", f"{key}_rmse_range_m") if key == "sine" else ("rmse_10nm_m", "rmse_10nm_range_m")
        for i, b in enumerate(sorted({r["bits"] for r in d["rows"] if not r["ecoil"]})):
            rows = [r for r in d["rows"] if r["bits"] == b and not r["ecoil"]]
            x = [r["inl_lsb"] for r in rows]
            ax.errorbar(x, [r[value] * 1e9 for r in rows], fmt="o-", color=f"C{i + 2}", capsize=3,
                        yerr=np.array([[r[value] - r[band][0], r[band][1] - r[value]] for r in rows]).T * 1e9,
                        label=f"single {b}-bit DAC, no e-coil")
        ax.axhspan(base[band][0] * 1e9, base[band][1] * 1e9, color=CONFIG_COLOR[True], alpha=0.25,
                   label="16-bit DAC + e-coil (range)")
        ax.axhline(base[value] * 1e9, color=CONFIG_COLOR[True], lw=1.2)
        ax.set_xlabel("INL = DNL (LSB)")
        ax.set_ylabel(what)
        ax.set_yscale("log")
        ax.legend(fontsize=7)
    finish(fig, "A single 16/18/20-bit DAC with INL/DNL vs the 16-bit DAC + e-coil (Sec. 2.3)",
           f"bars: min-max over {len(d['seeds'])} DNL seeds x {d['code_phases']} code phases" + (f"; {status}" if status else ""))
    return {"fig_single_dac": fig}


EXPERIMENT = register(Experiment(
    "single-dac", "A single 16/18/20-bit DAC with 0-4 LSB INL/DNL vs the 16-bit DAC + e-coil (Sec. 2.3)", run,
    order=101, title="Design claim: a higher-resolution single DAC (Sec. 2.3)", render=render, draw=draw,
    fixed={"control.kp": PAPER_KP, "dac.bits": "it sweeps DAC1's bits", "dac.inl_lsb": "it sweeps INL/DNL",
           "dac.dnl_lsb": "it sweeps INL/DNL"}, sweeping=True, role=lambda row: PREDICTED, design_claim=True))
